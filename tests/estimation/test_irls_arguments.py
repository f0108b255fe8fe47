"""IRLS/LLS arguments: the estimation table's rules, and the choice of backend."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from tests.estimation.oracle import irls_loop
from vmj.errors import ParameterError, VmjError
from vmj.estimation import _loop
from vmj.estimation import params as estimation_params
from vmj.estimation.irls import irls, lls
from vmj.estimation.norms import Norm
from vmj.estimation.params import NUMBA_MIN_WORK, numba_available

K, N, M = 60, 4, 16


def linear_stack(
    rng: np.random.Generator, b: int, k: int = K
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Noise-free neighbourhoods of ``b`` queries on ``ds = J dq`` (one J per query)."""
    J = rng.normal(0.0, 300.0, size=(b, M, N))
    dQ = rng.normal(0.0, 0.05, size=(b, k, N))
    return dQ, np.einsum("bmn,bkn->bkm", J, dQ), J


def test_bad_arguments_raise_vmj_error() -> None:
    dQ, dS, _ = linear_stack(np.random.default_rng(15), b=2)
    with pytest.raises(VmjError, match="unknown norm"):
        irls(dQ, dS, "tukey")
    # the options follow the estimation table (vmj.estimation.params)
    with pytest.raises(ParameterError, match=r"^init must be one of centred, literal, ones"):
        irls(dQ, dS, "gm", init="median")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"^scale must be one of fixed, residual"):
        irls(dQ, dS, "gm", scale="mad")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"^backend must be one of auto, numpy, numba"):
        irls(dQ, dS, "gm", backend="cuda")  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"^max_iter must be an integer >= 1, got 0"):
        irls(dQ, dS, "gm", max_iter=0)
    with pytest.raises(ParameterError, match=r"^max_iter must be an integer"):
        irls(dQ, dS, "gm", max_iter=2.5)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match=r"^tol must be a finite number >= 0, got -0.001"):
        irls(dQ, dS, "gm", tol=-1e-3)
    with pytest.raises(ParameterError, match=r"^tol"):
        irls_loop(dQ, dS, "gm", tol=float("nan"))
    assert irls(dQ, dS, "gm", tol=0.0, max_iter=3).iterations.max() <= 3  # tol = 0 is allowed
    with pytest.raises(VmjError, match="stacks"):
        irls(dQ, dS[:, :-1], "gm")
    with pytest.raises(VmjError, match="valid"):
        irls(dQ, dS, "gm", valid=np.ones((2, K)))  # type: ignore[arg-type]
    with pytest.raises(VmjError, match="J0"):
        irls(dQ, dS, "gm", J0=np.zeros((2, N, M)))

    class Custom(Norm):
        def weights(self, z: object) -> np.ndarray:
            return np.ones_like(np.asarray(z, dtype=float))

    with pytest.raises(VmjError, match="numba"):
        irls(dQ, dS, Custom(), backend="numba")
    # auto falls back to numpy for a norm the kernel does not know
    fit = irls(dQ, dS, Custom(), backend="auto")
    np.testing.assert_allclose(fit.J, lls(dQ, dS).J, rtol=1e-10)


def test_importing_irls_does_not_import_the_kernel() -> None:
    code = "import sys, vmj.estimation.irls; print('numba' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
    assert numba_available()


def test_auto_backend_follows_the_work_rule() -> None:
    """A small one-shot batch with backend="auto" runs in numpy: numba is not even imported."""
    small = (
        "import sys, numpy as np; from vmj.estimation.irls import irls;"
        "r = np.random.default_rng(0); dQ = r.normal(size=(10, 30, 4));"
        "dS = dQ @ r.normal(size=(4, 6)); f = irls(dQ, dS, 'gm');"
        "print('numba' in sys.modules, bool(f.ok.all()))"
    )
    out = subprocess.run([sys.executable, "-c", small], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]
    assert NUMBA_MIN_WORK > 10 * 30


def test_auto_backend_switches_to_numba_at_the_threshold(monkeypatch: pytest.MonkeyPatch) -> None:
    dQ, dS, J = linear_stack(np.random.default_rng(16), b=10, k=30)

    def no_numpy(*args: object, **kwargs: object) -> None:
        raise AssertionError("the numpy backend ran")

    monkeypatch.setattr(_loop, "run", no_numpy)
    monkeypatch.setattr(estimation_params, "NUMBA_MIN_WORK", 10 * 30)
    fit = irls(dQ, dS, "gm")  # work = B * K = 300: numba
    np.testing.assert_allclose(fit.J, J, rtol=1e-9)
    monkeypatch.setattr(estimation_params, "NUMBA_MIN_WORK", 10 * 30 + 1)
    with pytest.raises(AssertionError, match="numpy backend ran"):
        irls(dQ, dS, "gm")

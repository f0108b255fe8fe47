"""The one IRLS core: every registered norm on both backends, the registries, the config."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.errors import VmjError
from vmj.estimation.irls import irls, resolve, run
from vmj.estimation.layouts import LAYOUTS
from vmj.estimation.norms import NORMS, Norm
from vmj.estimation.params import INITS, METHODS, WEIGHTINGS
from vmj.estimation.starts import STARTS

kernel = pytest.importorskip("vmj.estimation._kernel")

#: many points of z, around 0, each norm's tuning constants and far out
Z = np.unique(
    np.concatenate(
        [
            np.linspace(-60.0, 60.0, 4001),
            np.geomspace(1e-9, 1e6, 400),
            -np.geomspace(1e-9, 1e6, 400),
            [0.0, 1.0, 1.345, 2.3849, 4.6851, 1e-6, 2e-6],
        ]
    )
)


def _stack(
    rng: np.random.Generator, b: int = 30, k: int = 60, n: int = 4, m: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    dQ = rng.normal(size=(b, k, n)) * 0.05
    J = rng.normal(size=(b, m, n)) * 50
    dS = np.einsum("bmn,bkn->bkm", J, dQ) + rng.normal(0, 0.5, (b, k, m))
    bad = rng.random((b, k, m // 2)) < 0.25  # a quarter of the markers mistracked
    dS.reshape(b, k, m // 2, 2)[bad] += rng.normal(0, 40, (int(bad.sum()), 2))
    return dQ, dS


def test_the_registries_derive_the_names() -> None:
    assert ("lls", *(f"irls-{name}" for name in NORMS)) == METHODS
    assert tuple(STARTS) == INITS
    assert tuple(LAYOUTS) == WEIGHTINGS
    for name, norm in NORMS.items():
        assert norm.name == name
        assert norm.label  # reports name estimators by their norm's label


@pytest.mark.parametrize("name", list(NORMS))
def test_compiled_weights_equal_the_norms_weights(name: str) -> None:
    norm = NORMS[name]
    assert type(norm).KERNEL_CODE in kernel.KERNEL_CODES
    got = kernel.weights(type(norm).KERNEL_CODE, norm.kernel_params()[0], Z)
    np.testing.assert_allclose(got, norm.weights(Z), rtol=1e-13, atol=0.0)


@pytest.mark.parametrize("name", list(NORMS))
@pytest.mark.parametrize("weighting", ["pair", "marker"])
def test_both_backends_give_the_same_jacobians(name: str, weighting: str) -> None:
    dQ, dS = _stack(np.random.default_rng(3))
    a = irls(dQ, dS, name, backend="numpy", weighting=weighting)  # type: ignore[arg-type]
    b = irls(dQ, dS, name, backend="numba", weighting=weighting)  # type: ignore[arg-type]
    np.testing.assert_allclose(b.J, a.J, rtol=1e-9, atol=1e-9 * np.abs(a.J).max())
    np.testing.assert_array_equal(b.status, a.status)
    np.testing.assert_array_equal(b.iterations, a.iterations)


class Welsch(Norm):
    """A norm added "the obvious way" with a kernel code the kernel does not know."""

    name = "welsch"
    label = "Welsch"
    KERNEL_CODE = 6

    def weights(self, z: object) -> np.ndarray:
        z = np.asarray(z, dtype=np.float64)
        return np.exp(-((z / 2.9846) ** 2))


def test_a_code_the_kernel_does_not_know_is_an_error_not_another_norm() -> None:
    dQ, dS = _stack(np.random.default_rng(4))
    assert 6 not in kernel.KERNEL_CODES
    assert np.isnan(kernel.weights(6, 1.0, Z)).all()  # never silently Cauchy
    with pytest.raises(VmjError, match="numba backend does not know the norm Welsch"):
        irls(dQ, dS, Welsch(), backend="numba")
    fit = irls(dQ, dS, Welsch(), backend="numpy")
    assert fit.ok.all()


def test_a_numpy_only_norm_runs_on_numpy_under_auto() -> None:
    class NumpyOnly(Welsch):
        KERNEL_CODE = -1

    dQ, dS = _stack(np.random.default_rng(5))
    assert resolve(NumpyOnly(), backend="auto", online=True).backend == "numpy"
    with pytest.raises(VmjError, match="numba backend does not know"):
        resolve(NumpyOnly(), backend="numba")
    np.testing.assert_array_equal(
        irls(dQ, dS, NumpyOnly(), backend="auto").J, irls(dQ, dS, Welsch(), backend="numpy").J
    )


def test_the_config_is_resolved_once_and_run_checks_no_option() -> None:
    dQ, dS = _stack(np.random.default_rng(6))
    cfg = resolve("bw", weighting="marker", backend="numpy", max_iter=7)
    assert cfg.backend == "numpy" and cfg.layout is LAYOUTS["marker"] and cfg.max_iter == 7
    with pytest.raises(AttributeError):
        cfg.tol = 1.0  # type: ignore[misc]
    np.testing.assert_array_equal(
        run(cfg, dQ, dS).J, irls(dQ, dS, "bw", weighting="marker", backend="numpy", max_iter=7).J
    )
    with pytest.raises(VmjError, match="max_iter"):
        resolve("bw", max_iter=0)


@pytest.mark.parametrize("weighting", ["pair", "marker", "feature"])
@pytest.mark.parametrize("init", ["centred", "literal", "ones", "ransac"])
def test_every_start_feeds_the_same_loop_on_both_backends(weighting: str, init: str) -> None:
    dQ, dS = _stack(np.random.default_rng(7), b=12)
    a = irls(dQ, dS, "gm", init=init, weighting=weighting, backend="numpy", seed=2)  # type: ignore[arg-type]
    b = irls(dQ, dS, "gm", init=init, weighting=weighting, backend="numba", seed=2)  # type: ignore[arg-type]
    np.testing.assert_allclose(b.J, a.J, rtol=1e-9, atol=1e-9 * np.nanmax(np.abs(a.J)))
    np.testing.assert_array_equal(b.iterations, a.iterations)


@pytest.mark.parametrize("weighting", ["pair", "marker", "feature"])
@pytest.mark.parametrize("init", ["centred", "literal", "ones", "warm"])
def test_each_compiled_start_equals_its_numpy_start(weighting: str, init: str) -> None:
    # one iteration: the weights of the only solve are the start's, so is the scale
    dQ, dS = _stack(np.random.default_rng(8), b=20)
    J0 = None
    if init == "warm":
        J0 = irls(dQ, dS, "gm", backend="numpy").J + 0.5
        init = "centred"
    for scale in ("fixed", "residual"):
        kw = {"init": init, "weighting": weighting, "scale": scale, "max_iter": 1, "J0": J0}
        a = irls(dQ, dS, "bw", backend="numpy", **kw)  # type: ignore[arg-type]
        b = irls(dQ, dS, "bw", backend="numba", **kw)  # type: ignore[arg-type]
        np.testing.assert_allclose(b.weights, a.weights, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(b.sigma, a.sigma, rtol=1e-12)
        np.testing.assert_array_equal(b.flags, a.flags)


@pytest.mark.parametrize(
    "params",
    [
        {"k": 60},
        {"k": None, "radius": 0.5},
        {"k": 60, "weighting": "marker"},
        {"k": 60, "init": "literal", "scale": "residual"},
        {"k": 60, "init": "ransac", "seed": 3},
    ],
)
def test_predict_by_reference_is_the_stacks_fit_bit_for_bit(params: dict[str, object]) -> None:
    # the compiled predict forms the differences itself; the sweep and vmj estimate fit the
    # stacks: the same bytes, so the commands and the library agree
    from vmj.estimation.estimator import LocalJacobianEstimator
    from vmj.estimation.irls import differences

    rng = np.random.default_rng(9)
    Q = rng.uniform(-1, 1, (800, 4))
    A = rng.normal(size=(8, 4)) * 40
    S = np.sin(Q) @ A.T + rng.normal(0, 0.5, (800, 8))
    S[rng.random(800) < 0.3] += 50
    q = rng.uniform(-1, 1, (50, 4))
    s = np.sin(q) @ A.T
    est = LocalJacobianEstimator("irls-gm", backend="numba", **params).fit(Q, S)  # type: ignore[arg-type]
    fit = est.predict(q, s)
    idx, valid = est.neighbours(q)
    safe = np.where(valid, idx, 0)
    dQ, dS = differences(q, s, Q[safe], S[safe])
    ref = est.fit_stacks(dQ, dS, valid)
    for name in ("J", "weights", "sigma", "cond", "iterations", "status", "flags"):
        np.testing.assert_array_equal(getattr(fit, name), getattr(ref, name), err_msg=name)
    J0 = np.nan_to_num(fit.J) + 0.1
    np.testing.assert_array_equal(est.predict(q, s, J0=J0).J, est.fit_stacks(dQ, dS, valid, J0).J)


def test_a_difference_that_overflows_is_a_status_by_reference() -> None:
    from vmj.estimation.estimator import LocalJacobianEstimator

    rng = np.random.default_rng(10)
    Q = rng.uniform(-1, 1, (200, 4))
    S = rng.normal(size=(200, 8))
    S[0] = 1.7e308
    est = LocalJacobianEstimator("irls-gm", k=200, backend="numba").fit(Q, S)
    fit = est.predict(Q[:3], np.full((3, 8), -1.7e308))
    assert list(fit.status_names()) == ["non_finite"] * 3
    assert np.isnan(fit.J).all()


@pytest.mark.parametrize("grid", [False, True])
def test_the_compiled_candidate_search_gives_the_same_neighbours(grid: bool) -> None:
    # exhaustive small searches: candidates from the compiled kernel, ranked the canonical
    # way, equal the numpy search bit for bit, ties (a grid memory, duplicated rows) included
    from vmj.estimation.neighbours import GrowingIndex

    rng = np.random.default_rng(11)
    for trial in range(8):
        n = int(rng.integers(5, 2500))
        pts = rng.integers(-3, 4, (n, 4)).astype(float) if grid else rng.uniform(-1, 1, (n, 4))
        pts[: n // 10] = pts[n // 10 : 2 * (n // 10)]  # duplicated rows
        q = np.vstack([pts[:5], rng.uniform(-1, 1, (40, 4))])
        index = GrowingIndex(4, capacity=max(1024, n))
        index.extend(pts)
        index.rebuild()
        for k in sorted({1, int(rng.integers(1, n + 1)), n}):
            a_idx, a_d = index.knn(q, k)
            b_idx, b_d = index.knn(q, k, compiled=True)
            np.testing.assert_array_equal(b_idx, a_idx, err_msg=f"trial {trial} k {k}")
            np.testing.assert_array_equal(b_d, a_d)

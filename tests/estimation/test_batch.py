"""The driver of ``vmj estimate``: through the estimator, shared neighbours, chunks, rules."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from vmj._types import Array
from vmj.errors import ParameterError, VmjError
from vmj.estimation import batch
from vmj.estimation.batch import EstimateOptions, check_options, run, summary
from vmj.estimation.estimator import LocalJacobianEstimator


def problem(
    seed: int, P: int = 1200, B: int = 70, N: int = 4, M: int = 8
) -> tuple[Array, Array, Array, Array, Array]:
    """A linear memory with noise and 25 % outliers; queries on the model and their J."""
    rng = np.random.default_rng(seed)
    J = rng.normal(0, 100, size=(M, N))
    Q = rng.uniform(-1, 1, size=(P, N))
    S = Q @ J.T + rng.normal(0, 1.0, size=(P, M))
    out = rng.random(P) < 0.25
    S[out] += rng.normal(0, 60, size=(int(out.sum()), M))
    q_c = rng.uniform(-0.7, 0.7, size=(B, N))
    return Q, S, q_c, q_c @ J.T, np.broadcast_to(J, (B, M, N)).copy()


def test_results_equal_one_estimator_per_method_and_k() -> None:
    Q, S, q_c, s_c, J = problem(0)
    opts = EstimateOptions(methods=("lls", "irls-gm", "irls-bw"), ks=(30, 90), backend="numpy")
    res = run(opts, Q, S, q_c, s_c, J)
    B = len(q_c)
    assert len(res.method) == 6 * B
    assert res.method[:B] == ["lls"] * B and res.k[B : 2 * B].tolist() == [90] * B
    assert res.query.tolist() == list(range(B)) * 6
    for i, (method, k) in enumerate([(m, k) for m in opts.methods for k in opts.ks]):
        sel = slice(i * B, (i + 1) * B)
        ref = LocalJacobianEstimator(method, k=k, backend="numpy").fit(Q, S).predict(q_c, s_c)
        np.testing.assert_array_equal(res.fit.J[sel], ref.J)
        np.testing.assert_array_equal(res.fit.iterations[sel], ref.iterations)
        np.testing.assert_array_equal(res.fit.neighbours[sel, :k], ref.neighbours)  # type: ignore[index]
        assert (res.fit.neighbours[sel, k:] == -1).all()  # type: ignore[index]
        assert res.error is not None
        np.testing.assert_array_equal(res.error[sel], np.linalg.norm(ref.J - J, axis=(1, 2)))
    rows = {(r["estimator"], r["k"]): r for r in summary(res)}
    assert rows["irls-gm", 90]["median_error"] < 0.5 * rows["lls", 90]["median_error"]
    assert rows["lls", 30]["median_iterations"] == 1.0 and rows["lls", 30]["queries"] == B


def test_chunks_and_progress_do_not_change_results(monkeypatch: pytest.MonkeyPatch) -> None:
    Q, S, q_c, s_c, J = problem(1, B=50)
    opts = EstimateOptions(methods=("irls-gm",), ks=(40,), backend="numpy")
    whole = run(opts, Q, S, q_c, s_c, J)
    monkeypatch.setattr(batch, "CHUNK", 16)
    steps: list[int] = []
    chunked = run(opts, Q, S, q_c, s_c, J, progress=steps.append)
    assert steps == [16, 16, 16, 2]
    cols_a, cols_b = whole.columns(True), chunked.columns(True)
    assert list(cols_a) == list(cols_b) and "J_7_3" in cols_a
    for name, col in cols_a.items():
        np.testing.assert_array_equal(col, cols_b[name], name)


def test_radius_mode_has_k_minus_one_and_varying_sizes() -> None:
    Q, S, q_c, s_c, _ = problem(2, B=20)
    res = run(EstimateOptions(methods=("lls",), ks=(), radius=0.4), Q, S, q_c, s_c)
    assert set(res.k.tolist()) == {-1} and res.error is None
    counts = res.columns(False)["n_neighbours"]
    assert counts.min() >= 4 and len(set(counts.tolist())) > 1
    ref = LocalJacobianEstimator("lls", k=None, radius=0.4).fit(Q, S).predict(q_c, s_c)
    np.testing.assert_array_equal(res.fit.J, ref.J)


def test_auto_backend_is_resolved_once_for_the_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    Q, S, q_c, s_c, _ = problem(3, B=30)
    seen: list[tuple[str, int, bool]] = []

    def resolve(backend: str, work: int, *, online: bool = False) -> str:
        seen.append((backend, work, online))
        return "numpy"

    monkeypatch.setattr(batch, "resolve_backend", resolve)
    run(EstimateOptions(methods=("irls-gm", "irls-bw"), ks=(20, 50)), Q, S, q_c, s_c)
    assert seen == [("auto", 30 * 50, False)]  # queries x the widest neighbourhood


def test_options_follow_the_estimator_rules() -> None:
    ok: dict[str, Any] = {"methods": ("lls",), "ks": (10,)}
    check_options(EstimateOptions(**ok), 4, 100)
    check_options(EstimateOptions(**ok | {"tol": 0.0}), 4, 100)  # the table: tol >= 0
    cases: list[tuple[dict[str, Any], type[Exception], str]] = [
        ({"methods": ("irls-magic",)}, ParameterError, "method must be one of"),
        ({"ks": (3,)}, ParameterError, "k must be at least 4"),
        ({"ks": (10, 101)}, ParameterError, "k must be at most 100"),
        ({"ks": (0,)}, ParameterError, "k must be an integer >= 1"),
        ({"ks": ()}, VmjError, "exactly one of k"),
        ({"ks": (10,), "radius": 0.5}, VmjError, "exactly one of k"),
        ({"ks": (), "radius": -1.0}, ParameterError, "radius must be a finite number > 0"),
        ({"tol": -1.0}, ParameterError, "tol must be"),
        ({"max_iter": 0}, ParameterError, "max_iter must be"),
        ({"init": "magic"}, ParameterError, "init must be one of"),
        ({"scale": "magic"}, ParameterError, "scale must be one of"),
        ({"backend": "magic"}, ParameterError, "backend must be one of"),
        ({"methods": ()}, VmjError, "at least one estimator"),
    ]
    for change, kind, message in cases:
        with pytest.raises(kind, match=message):
            check_options(EstimateOptions(**ok | change), 4, 100)


def test_data_shapes_are_checked_before_anything_runs() -> None:
    Q, S, q_c, s_c, J = problem(4, B=5)
    opts = EstimateOptions(methods=("lls",), ks=(10,))
    with pytest.raises(VmjError, match="N=4 joints but the queries have N=3"):
        run(opts, Q, S, q_c[:, :3], s_c)
    with pytest.raises(VmjError, match="M=8 features but the queries have M=7"):
        run(opts, Q, S, q_c, s_c[:, :7])
    with pytest.raises(VmjError, match="reference Jacobians"):
        run(opts, Q, S, q_c, s_c, J[:, :, :3])
    with pytest.raises(ParameterError, match="at most 1200"):
        run(EstimateOptions(methods=("lls",), ks=(1201,)), Q, S, q_c, s_c)

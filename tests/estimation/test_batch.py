"""The driver of ``vmj estimate``: through the estimator, shared neighbours, chunks, rules."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from vmj._types import Array
from vmj.errors import ParameterError, VmjError
from vmj.estimation import batch
from vmj.estimation.batch import (
    CLEAN,
    Corruption,
    EstimateOptions,
    check_options,
    memory_corruption,
    run,
    summary,
)
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.kselect import CANDIDATES, HELD_OUT, candidates, select_k
from vmj.estimation.metrics import frobenius_error, rel_error, worst_direction_error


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
    # every start runs on both backends: the one rule's answer holds for ransac too
    monkeypatch.setattr(batch, "resolve_backend", lambda *a, **k: "numba")
    opts = EstimateOptions(methods=("irls-gm",), ks=(20,), init="ransac")
    ref = LocalJacobianEstimator("irls-gm", k=20, init="ransac", backend="numba")
    np.testing.assert_array_equal(
        run(opts, Q, S, q_c, s_c).fit.J, ref.fit(Q, S).predict(q_c, s_c).J
    )


def test_options_follow_the_estimator_rules() -> None:
    ok: dict[str, Any] = {"methods": ("lls",), "ks": (10,)}
    check_options(EstimateOptions(**ok), 4, 100)
    zero_tol: dict[str, Any] = ok | {"tol": 0.0}
    check_options(EstimateOptions(**zero_tol), 4, 100)  # the table: tol >= 0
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


# ------------------------------------------------------------------ error measures


def test_error_measures_agree_with_an_independent_computation() -> None:
    rng = np.random.default_rng(7)
    J_ref = rng.normal(0, 100, size=(30, 6, 3))
    J_ref[:, :, 2] *= 0.01  # a weak direction, as in the default scene
    J_hat = J_ref + rng.normal(0, 2, size=J_ref.shape)
    fro = frobenius_error(J_hat, J_ref)
    rel = rel_error(J_hat, J_ref)
    worst = worst_direction_error(J_hat, J_ref)
    for b in range(30):
        D = J_hat[b] - J_ref[b]
        assert fro[b] == pytest.approx(np.sqrt(np.sum(D**2)), rel=1e-12)
        assert rel[b] == pytest.approx(np.sqrt(np.sum(D**2) / np.sum(J_ref[b] ** 2)), rel=1e-12)
        lam, V = np.linalg.eigh(J_ref[b].T @ J_ref[b])  # v_i, sigma_i^2 of J_ref
        ratios = [np.linalg.norm(D @ V[:, i]) / np.sqrt(lam[i]) for i in range(3)]
        assert worst[b] == pytest.approx(max(ratios), rel=1e-9)
    # the weak direction dominates: far above the relative Frobenius error
    assert np.median(worst) > 20 * np.median(rel)


def test_error_measures_edge_cases() -> None:
    J = np.ones((3, 2, 2))
    J_hat = J.copy()
    J_hat[1, 0, 0] = np.nan
    zero = np.zeros((3, 2, 2))
    np.testing.assert_array_equal(rel_error(J, J), np.zeros(3))
    assert np.isnan(rel_error(J_hat, J)[1]) and np.isnan(worst_direction_error(J_hat, J)[1])
    # J_ref = [[1, 1], [1, 1]] has one singular value 2 along (1, 1)/sqrt 2; the zero one is out
    assert worst_direction_error(J + 0.5, J)[0] == pytest.approx(0.5 * np.sqrt(2) * np.sqrt(2) / 2)
    assert np.isnan(rel_error(J, zero)).all() and np.isnan(worst_direction_error(J, zero)).all()
    with pytest.raises(ValueError, match="stacks alike"):
        rel_error(J, J[:, :1])


def test_results_carry_the_new_error_columns_and_corruption() -> None:
    Q, S, q_c, s_c, J = problem(5, B=20)
    res = run(EstimateOptions(methods=("lls", "irls-gm"), ks=(40,)), Q, S, q_c, s_c, J)
    cols = res.columns(False, Corruption("swap", 0.25, 2, 9))
    assert list(cols)[3:6] == ["error", "rel_error", "worst_direction_error"]
    assert list(cols)[-4:] == [
        "corruption_type",
        "corruption_fraction",
        "corruption_markers",
        "corruption_seed",
    ]
    np.testing.assert_array_equal(cols["rel_error"], rel_error(res.fit.J, np.tile(J, (2, 1, 1))))
    assert set(cols["corruption_type"]) == {"swap"} and set(cols["corruption_seed"]) == {9}
    clean = res.columns(False)
    assert set(clean["corruption_type"]) == {"none"} and set(clean["corruption_markers"]) == {0}
    assert set(clean["corruption_seed"]) == {-1} and set(clean["corruption_fraction"]) == {0.0}
    row = summary(res)[1]
    assert (
        row["estimator"] == "irls-gm"
        and row["status_counts"]["ok"] == row["queries"] - row["not_ok"]
    )
    gm = res.error[20:]  # type: ignore[index]
    assert row["p95_error"] == pytest.approx(np.percentile(gm, 95))
    assert row["mean_rel_error"] == pytest.approx(float(np.mean(cols["rel_error"][20:])))


def test_memory_corruption_from_provenance() -> None:
    assert memory_corruption({}) == CLEAN == Corruption("none", 0.0, 0, -1)
    collect = {"step": "collect", "command": ["vmj"]}
    occl = {"step": "corrupt", "type": "occlusion", "fraction": 0.3, "seed": 3}
    assert memory_corruption({"steps": [collect]}) == CLEAN
    assert memory_corruption({"steps": [collect, occl]}) == Corruption("occlusion", 0.3, 1, 3)
    frame = {"step": "corrupt", "type": "frame", "fraction": 0.1, "seed": 5, "markers": None}
    two = occl | {"type": "swap", "markers": 2, "seed": 4}
    assert memory_corruption({"steps": [collect, frame]}) == Corruption("frame", 0.1, -1, 5)
    got = memory_corruption({"steps": [collect, occl, two]})
    assert got.type == "occlusion+swap" and got.fraction == pytest.approx(0.6)
    assert (got.markers, got.seed) == (2, 4)
    for bad in ({"steps": "x"}, [1], {"steps": [occl | {"fraction": "a lot"}]}):
        with pytest.raises(VmjError, match="provenance"):
            memory_corruption(bad)


# ------------------------------------------------------------------ k = auto


def curved(
    seed: int, P: int, noise: float, B: int = 60
) -> tuple[Array, Array, Array, Array, Array]:
    """s = A q + c (q^2) features with exact J at the queries; noise on the memory only."""
    rng = np.random.default_rng(seed)
    N, M = 3, 6
    A = rng.normal(0, 100, size=(M, N))
    C = rng.normal(0, 400, size=(M, N))
    Q = rng.uniform(-1, 1, size=(P, N))
    S = Q @ A.T + (Q**2) @ C.T + rng.normal(0, noise, size=(P, M))
    q_c = rng.uniform(-0.6, 0.6, size=(B, N))
    s_c = q_c @ A.T + (q_c**2) @ C.T
    J = A[None] + 2 * C[None] * q_c[:, None, :]
    return Q, S, q_c, s_c, J


def test_k_auto_follows_the_bias_variance_trade_off() -> None:
    # curved and noise-free: the smallest K; linear (C = 0 in effect) and noisy: the largest
    Q, S, q_c, s_c, J = curved(0, 2000, 0.0)
    res = run(EstimateOptions(methods=("lls",), ks=(), k_auto=True), Q, S, q_c, s_c, J)
    assert set(res.k.tolist()) == {25} and res.k_choice is not None
    losses = res.k_choice["lls"]["losses"]
    assert list(losses) == ["25", "50", "100", "200", "400"]
    assert losses["25"] < losses["50"] < losses["400"]
    Q, S, q_c, s_c, J = problem(0, P=1200)
    res = run(EstimateOptions(methods=("lls", "irls-gm"), ks=(), k_auto=True), Q, S, q_c, s_c, J)
    assert set(res.k.tolist()) == {400}
    fixed = {
        k: np.mean(run(EstimateOptions(methods=("irls-gm",), ks=(k,)), Q, S, q_c, s_c, J).error)  # type: ignore[arg-type]
        for k in CANDIDATES
    }
    assert fixed[400] == min(fixed.values())


def test_k_auto_loss_equals_a_plain_computation() -> None:
    Q, S, *_ = curved(1, 300, 1.0)
    choice = select_k({"method": "lls"}, Q, S)
    assert tuple(int(k) for k in choice.losses) == (25, 50, 100, 200)  # 400 > P - 9: left out
    v = np.sort(np.random.default_rng(0).choice(300, size=200, replace=False))
    for K in (25, 100):
        med = []
        for i in v:
            order = np.argsort(np.linalg.norm(Q - Q[i], axis=1), kind="stable")
            order = order[order != i]
            held, rest = order[:HELD_OUT], order[HELD_OUT : HELD_OUT + K]
            Jv = np.linalg.lstsq(Q[rest] - Q[i], S[rest] - S[i], rcond=None)[0].T
            r = [
                np.linalg.norm((S[a] - S[b]) - Jv @ (Q[a] - Q[b]))
                for x, a in enumerate(held)
                for b in held[x + 1 :]
            ]
            med.append(np.median(r))
        assert choice.losses[K] == pytest.approx(np.mean(med), rel=1e-7)


def test_k_auto_is_deterministic_and_checked() -> None:
    Q, S, q_c, s_c, J = curved(2, 200, 1.0, B=10)
    opts = EstimateOptions(methods=("irls-bw",), ks=(), k_auto=True, backend="numpy")
    a, b = run(opts, Q, S, q_c, s_c, J), run(opts, Q, S, q_c, s_c, J)
    for name, col in a.columns(True).items():
        np.testing.assert_array_equal(col, b.columns(True)[name], name)
    assert a.k_choice == b.k_choice
    with pytest.raises(ParameterError, match="k=auto takes no other k and no radius"):
        check_options(EstimateOptions(ks=(100,), k_auto=True), 3, 500)
    with pytest.raises(ParameterError, match="k=auto takes no other k"):
        check_options(EstimateOptions(ks=(), radius=0.2, k_auto=True), 3, 500)
    with pytest.raises(VmjError, match="k=auto needs a memory of at least 34 pairs"):
        run(opts, Q[:33], S[:33], q_c, s_c, J)
    assert candidates(30, 1000) == (50, 100, 200, 400) and candidates(4, 60) == (25, 50)


# ------------------------------------------------------------------ weighting, ransac start


def test_weighting_and_ransac_reach_the_estimator() -> None:
    Q, S, q_c, s_c, J = problem(6, P=600, B=12)
    for weighting, init in (("marker", "centred"), ("feature", "ransac"), ("pair", "ransac")):
        opts = EstimateOptions(
            methods=("lls", "irls-gm"), ks=(40, 80), weighting=weighting, init=init, seed=5
        )
        res = run(opts, Q, S, q_c, s_c, J)
        for i, (method, k) in enumerate([(m, k) for m in opts.methods for k in opts.ks]):
            est = LocalJacobianEstimator(method, k=k, weighting=weighting, init=init, seed=5)
            ref = est.fit(Q, S).predict(q_c, s_c)
            sel = slice(12 * i, 12 * (i + 1))
            np.testing.assert_array_equal(res.fit.J[sel], ref.J)
            if res.fit.rows_ok is not None:
                want = ref.rows_ok if ref.rows_ok is not None else np.ones((12, 8), dtype=bool)
                np.testing.assert_array_equal(res.fit.rows_ok[sel], want)
    assert EstimateOptions(weighting="marker", seed=3).to_dict()["weighting"] == "marker"
    for change, message in (({"weighting": "magic"}, "weighting must be one of"),
                            ({"seed": -1}, "seed must be")):  # fmt: skip
        with pytest.raises(ParameterError, match=message):
            check_options(EstimateOptions(methods=("irls-gm",), ks=(10,), **change), 4, 100)


def test_given_neighbourhoods_and_joint_differences_give_the_same_numbers() -> None:
    Q, S, q_c, s_c, J = problem(4)
    opts = EstimateOptions(methods=("lls", "irls-bw"), ks=(20, 45), backend="numpy")
    idx, valid = batch.search(opts, Q, S, q_c)
    dq = batch.joint_differences(Q, q_c, idx, valid)
    assert dq.shape == (len(q_c), 45, 4)
    np.testing.assert_array_equal(dq[3, 7], q_c[3] - Q[idx[3, 7]])
    own = run(opts, Q, S, q_c, s_c, J)
    for given in ((idx, valid), batch.Neighbourhoods(idx, valid, dq)):
        res = run(opts, Q, S, q_c, s_c, J, neighbours=given)
        np.testing.assert_array_equal(res.fit.J, own.fit.J)
        np.testing.assert_array_equal(res.fit.neighbours, own.fit.neighbours)
        assert res.error is not None and own.error is not None
        assert res.error.tobytes() == own.error.tobytes()
    # stale joint differences are used as given: the numbers follow them
    moved = run(opts, Q, S, q_c, s_c, J, neighbours=batch.Neighbourhoods(idx, valid, dq * 2))
    assert not np.array_equal(moved.fit.J, own.fit.J)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda i, v, d: (i[:, :30], v[:, :30], None), "neighbours has 30 columns but k = 45"),
        (lambda i, v, d: (i[1:], v[1:], None), r"neighbours must be \(idx, valid\) of shape"),
        (lambda i, v, d: (i + 5000, v, None), "neighbours must index the memory's 1200 pairs"),
        (lambda i, v, d: (i, v, d[:, :, :3]), "joint differences are"),
    ],
)
def test_bad_given_neighbourhoods_are_refused(edit: Any, message: str) -> None:
    Q, S, q_c, s_c, _ = problem(5)
    opts = EstimateOptions(methods=("lls",), ks=(45,))
    idx, valid = batch.search(opts, Q, S, q_c)
    dq = batch.joint_differences(Q, q_c, idx, valid)
    with pytest.raises(VmjError, match=message):
        run(opts, Q, S, q_c, s_c, neighbours=batch.Neighbourhoods(*edit(idx, valid, dq)))


def test_queries_with_nan_are_refused() -> None:
    Q, S, q_c, s_c, _ = problem(6)
    s_c[2, 1] = np.nan
    with pytest.raises(VmjError, match="s_c contains NaN or infinite values"):
        run(EstimateOptions(methods=("lls",), ks=(30,)), Q, S, q_c, s_c)

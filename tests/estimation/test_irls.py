"""LLS and IRLS kernels: exact recovery, batched == per-query, backends, robustness,
degenerate neighbourhoods reported per query."""

from __future__ import annotations

import numpy as np
import pytest

from tests.estimation.oracle import irls_loop
from vmj.errors import VmjError
from vmj.estimation.irls import differences, irls, lls, mad_scale
from vmj.estimation.norms import NORMS, GemanMcClure, TukeyBiweight
from vmj.estimation.result import STATUS_NAMES, Fit, Status

B, K, N, M = 12, 60, 4, 16
BACKENDS = ["numpy", "numba"]


def linear_stack(
    rng: np.random.Generator, b: int = B, k: int = K, n: int = N, m: int = M, noise: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Queries and neighbours on s = J q + c (one J per query); returns dQ, dS, J."""
    J = rng.normal(0.0, 300.0, size=(b, m, n))
    c = rng.uniform(0, 640, size=(b, 1, m))
    q_c = rng.uniform(-1, 1, size=(b, n))
    q_nb = q_c[:, None, :] + rng.normal(0.0, 0.05, size=(b, k, n))
    s_nb = np.einsum("bmn,bkn->bkm", J, q_nb) + c + rng.normal(0.0, noise, size=(b, k, m))
    s_c = np.einsum("bmn,bn->bm", J, q_c) + c[:, 0]
    dQ, dS = differences(q_c, s_c, q_nb, s_nb)
    return dQ, dS, J


def add_outliers(
    rng: np.random.Generator, dS: np.ndarray, frac: float
) -> tuple[np.ndarray, np.ndarray]:
    """Corrupt a fraction of neighbours: half Type-1 (one marker's (u, v) -> 0 in s_k,
    i.e. ds gains s_c's (u, v) there), half Type-2 (one marker moved 100 px)."""
    dS = dS.copy()
    b, k, m = dS.shape
    mask = np.zeros((b, k), dtype=bool)
    for i in range(b):
        idx = rng.choice(k, round(frac * k), replace=False)
        mask[i, idx] = True
        half = len(idx) // 2
        for j in idx[:half]:  # Type-1: s_k marker set to (0, 0): ds_k = s_c - 0 there
            mk = rng.integers(0, m // 2)
            dS[i, j, 2 * mk : 2 * mk + 2] += rng.uniform(150, 500, size=2)
        for j in idx[half:]:  # Type-2: marker moved by 100 px
            mk = rng.integers(0, m // 2)
            a = rng.uniform(0, 2 * np.pi)
            dS[i, j, 2 * mk : 2 * mk + 2] -= 100.0 * np.array([np.cos(a), np.sin(a)])
    return dS, mask


def assert_same_fit(a: Fit, b: Fit, rtol: float = 1e-9) -> None:
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.flags, b.flags)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    np.testing.assert_array_equal(a.converged, b.converged)
    np.testing.assert_array_equal(a.rank, b.rank)
    np.testing.assert_array_equal(a.n_inliers, b.n_inliers)
    scale = np.abs(np.nan_to_num(b.J)).max(axis=(1, 2), keepdims=True)
    scale[scale == 0] = 1.0
    # normal equations: an ill-conditioned query (flagged) keeps only ~1e-16 cond**2 accuracy
    ill = b.cond > 1e4
    np.testing.assert_allclose(
        a.J[~ill] / scale[~ill], b.J[~ill] / scale[~ill], rtol=0, atol=rtol, equal_nan=True
    )
    np.testing.assert_allclose(a.J[ill] / scale[ill], b.J[ill] / scale[ill], rtol=0, atol=1e-2)
    # residual scale: sigma is a median of residual norms, ~30x more sensitive than J
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=10 * rtol, equal_nan=True)
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-7, atol=1e-8 * a.weights.max())
    finite = np.isfinite(b.cond)
    np.testing.assert_array_equal(finite, np.isfinite(a.cond))
    np.testing.assert_allclose(a.cond[finite & ~ill], b.cond[finite & ~ill], rtol=1e-6)
    np.testing.assert_allclose(a.cond[finite & ill], b.cond[finite & ill], rtol=1e-3)


# ----------------------------------------------------------------------------- basics


def test_differences_follow_the_paper() -> None:
    q_c = np.array([[1.0, 2.0]])
    s_c = np.array([[10.0]])
    q_nb = np.array([[[0.5, 2.0], [1.0, 1.0]]])
    s_nb = np.array([[[9.0], [12.0]]])
    dQ, dS = differences(q_c, s_c, q_nb, s_nb)
    np.testing.assert_array_equal(dQ, [[[0.5, 0.0], [0.0, 1.0]]])
    np.testing.assert_array_equal(dS, [[[1.0], [-2.0]]])
    with pytest.raises(VmjError):
        differences(q_c, s_c, q_nb[0], s_nb)


def test_mad_scale_matches_eq7() -> None:
    x = np.array([[1.0, 2.0, 3.0, 4.0, 100.0, 7.0], [5.0, 1.0, 2.0, 9.0, 3.0, 4.0]])
    valid = np.array([[True] * 5 + [False], [True] * 6])
    sigma, med, zero = mad_scale(x, valid)
    for i in range(2):
        v = x[i][valid[i]]
        assert med[i] == np.median(v)
        assert sigma[i] == pytest.approx(1.4826 * np.median(np.abs(v - np.median(v))), rel=1e-15)
    assert sigma[0] == pytest.approx(1.4826)  # med 3, deviations (2, 1, 0, 1, 97)
    assert not zero.any()


def test_mad_scale_zero_fallbacks() -> None:
    x = np.array([[0.0] * 6 + [3.0, 4.0], [2.0] * 8])
    sigma, _, zero = mad_scale(x, np.ones_like(x, dtype=bool))
    assert zero.tolist() == [True, True]
    assert sigma[0] == pytest.approx(1.2533 * 7.0 / 8.0)  # mean |x - 0|
    assert sigma[1] == 1.0  # all equal: no scale information


@pytest.mark.parametrize("method", ["lls", *NORMS])
@pytest.mark.parametrize("backend", BACKENDS)
def test_exact_recovery_noise_free(method: str, backend: str) -> None:
    dQ, dS, J = linear_stack(np.random.default_rng(1))
    fit = lls(dQ, dS) if method == "lls" else irls(dQ, dS, NORMS[method], backend=backend)  # type: ignore[arg-type]
    rel = np.linalg.norm(fit.J - J, axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
    assert rel.max() < 1e-9
    assert fit.converged.all()
    assert (fit.status == Status.OK).all()
    assert fit.J.shape == (B, M, N) and fit.status.dtype == np.int8
    assert (fit.n_inliers == K).all()


@pytest.mark.parametrize("scale", ["fixed", "residual"])
@pytest.mark.parametrize("init", ["centred", "literal", "ones"])
def test_exact_recovery_for_every_init_and_scale(init: str, scale: str) -> None:
    dQ, dS, J = linear_stack(np.random.default_rng(2))
    fit = irls(dQ, dS, "gm", init=init, scale=scale, backend="numpy")  # type: ignore[arg-type]
    assert np.abs(fit.J - J).max() / np.abs(J).max() < 1e-9


def test_lls_equals_lstsq_per_query_with_mask() -> None:
    rng = np.random.default_rng(3)
    dQ, dS, _ = linear_stack(rng, noise=2.0)
    valid = rng.random((B, K)) < 0.7
    dQ[~valid] = 1e6  # padded garbage must not matter
    fit = lls(dQ, dS, valid=valid)
    for b in range(B):
        ref = np.linalg.lstsq(dQ[b][valid[b]], dS[b][valid[b]], rcond=None)[0].T
        np.testing.assert_allclose(fit.J[b], ref, rtol=1e-10, atol=1e-9)
    np.testing.assert_array_equal(fit.n_inliers, valid.sum(axis=1))


# ----------------------------------------------------------------------------- oracle agreement


def _hard_batch(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Noisy data with varying outlier fractions, so queries converge at different steps."""
    rng = np.random.default_rng(seed)
    dQ, dS, _ = linear_stack(rng, b=16, k=80, noise=1.0)
    for i in range(16):
        sub, _ = add_outliers(rng, dS[i : i + 1], frac=0.025 * i)
        dS[i] = sub[0]
    return dQ, dS


@pytest.mark.parametrize("key", ["gm", "bw"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_batched_equals_per_query_loop(key: str, backend: str) -> None:
    dQ, dS = _hard_batch(4)
    fit = irls(dQ, dS, key, backend=backend, tol=1e-10)  # type: ignore[arg-type]
    ref = irls_loop(dQ, dS, key, tol=1e-10)
    assert np.unique(ref.iterations).size > 2, "queries should converge at different steps"
    assert_same_fit(fit, ref, rtol=1e-8)
    # and each query alone gives the same as in the batch
    for b in (0, 7, 15):
        one = irls(dQ[b : b + 1], dS[b : b + 1], key, backend=backend, tol=1e-10)  # type: ignore[arg-type]
        tol = 1e-12 * np.abs(fit.J[b]).max()
        np.testing.assert_allclose(one.J[0], fit.J[b], rtol=1e-12, atol=tol)
        assert one.iterations[0] == fit.iterations[b]


def test_chunking_does_not_change_results() -> None:
    dQ, dS = _hard_batch(5)
    a = irls(dQ, dS, "gm", backend="numpy", chunk=3)
    b = irls(dQ, dS, "gm", backend="numpy", chunk=1000)
    assert_same_fit(a, b, rtol=1e-12)


@pytest.mark.parametrize("key", list(NORMS))
@pytest.mark.parametrize("init", ["centred", "literal", "ones"])
@pytest.mark.parametrize("scale", ["fixed", "residual"])
def test_numba_equals_numpy(key: str, init: str, scale: str) -> None:
    dQ, dS = _hard_batch(6)
    kw = {"init": init, "scale": scale, "max_iter": 30}
    a = irls(dQ, dS, key, backend="numba", **kw)  # type: ignore[arg-type]
    b = irls(dQ, dS, key, backend="numpy", **kw)  # type: ignore[arg-type]
    assert_same_fit(a, b)


@pytest.mark.parametrize("scale", ["fixed", "residual"])
def test_warm_start_all_backends(scale: str) -> None:
    rng = np.random.default_rng(7)
    dQ, dS, J = linear_stack(rng)
    fits = [
        irls(dQ, dS, "gm", J0=J, scale=scale, backend="numba"),  # type: ignore[arg-type]
        irls(dQ, dS, "gm", J0=J, scale=scale, backend="numpy"),  # type: ignore[arg-type]
        irls_loop(dQ, dS, "gm", J0=J, scale=scale),  # type: ignore[arg-type]
    ]
    for f in fits:
        # the fixed point is already J0: one solve reproduces it and stops
        assert (f.iterations == 1).all() and f.converged.all()
        assert np.abs(f.J - J).max() / np.abs(J).max() < 1e-9
    dQ, dS = _hard_batch(8)
    J0 = lls(dQ, dS).J
    a = irls(dQ, dS, "bw", J0=J0, scale=scale, backend="numba")  # type: ignore[arg-type]
    b = irls(dQ, dS, "bw", J0=J0, scale=scale, backend="numpy")  # type: ignore[arg-type]
    c = irls_loop(dQ, dS, "bw", J0=J0, scale=scale)  # type: ignore[arg-type]
    assert_same_fit(a, b)
    assert_same_fit(b, c, rtol=1e-8)


def test_max_iter_caps_and_reports_non_convergence() -> None:
    dQ, dS = _hard_batch(9)
    fit = irls(dQ, dS, "gm", max_iter=2, tol=1e-14, backend="numpy")
    assert (fit.iterations == 2).all()
    assert not fit.converged.any()
    assert (fit.status == Status.OK).all()  # non-convergence is not a status


def test_one_iteration_keeps_initial_weights_literal_vs_centred() -> None:
    """The literal eq. (8) rule on uncentred norms keeps fewer neighbours than the centred one."""
    rng = np.random.default_rng(10)
    dQ, dS, _ = linear_stack(rng, b=4, k=200)
    lit = irls(dQ, dS, "ls", init="literal", max_iter=1, backend="numpy")
    cen = irls(dQ, dS, "ls", init="centred", max_iter=1, backend="numpy")
    x = np.linalg.norm(dS, axis=2)
    sigma, med, _ = mad_scale(x, np.ones_like(x, dtype=bool))
    np.testing.assert_array_equal(lit.weights, (x <= 2.5 * sigma[:, None]).astype(float))
    np.testing.assert_array_equal(cen.weights, (np.abs(x - med[:, None]) <= 2.5 * sigma[:, None]))
    assert (lit.weights.sum(axis=1) < cen.weights.sum(axis=1)).all()


# ----------------------------------------------------------------------------- robustness


def test_gm_resists_30_percent_outliers_lls_does_not() -> None:
    rng = np.random.default_rng(11)
    dQ, dS, J = linear_stack(rng, b=40, k=200, noise=0.5)
    dS_bad, mask = add_outliers(rng, dS, frac=0.3)

    def err(fit: Fit) -> float:
        return float(np.mean(np.linalg.norm(fit.J - J, axis=(1, 2))))

    clean_lls, clean_gm = err(lls(dQ, dS)), err(irls(dQ, dS, "gm"))
    bad_lls, bad_gm = err(lls(dQ, dS_bad)), err(irls(dQ, dS_bad, "gm"))
    assert clean_gm < 1.2 * clean_lls  # no price on clean data
    # measured: clean 5.8 for both; with outliers GM 13.3 (2.3x), LLS 528 (91x), |J| 2400
    assert bad_gm < 3.0 * clean_gm  # GM stays near its clean value
    assert bad_lls > 30.0 * clean_lls  # LLS is ruined
    assert bad_gm < 0.05 * bad_lls
    gm = irls(dQ, dS_bad, "gm")
    # the outliers are the neighbours GM down-weights
    inl = gm.weights >= GemanMcClure().inlier_weight()
    assert (inl == ~mask).mean() > 0.97


# ----------------------------------------------------------------------------- degenerate cases


def _mixed_batch() -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
    """Six good queries with one degenerate query of each kind slotted between them."""
    rng = np.random.default_rng(12)
    k = 200
    dQ, dS, J = linear_stack(rng, b=14, k=k, noise=0.3)
    valid = np.ones((14, k), dtype=bool)
    rows: dict[str, int] = {}
    # 1: fewer valid neighbours than N
    valid[1, 3:] = False
    rows["too_few_neighbours"] = 1
    # 3: all neighbours on a line through q_c: rank 1
    d = rng.normal(size=N)
    t = rng.normal(0, 0.05, size=k)
    dQ[3] = t[:, None] * d[None, :]
    dS[3] = dQ[3] @ J[3].T
    rows["rank_deficient"] = 3
    # 5: nearly on a line: cond ~ 1e5
    dQ[5] = t[:, None] * d[None, :] + rng.normal(0, 0.05e-5, size=(k, N))
    dS[5] = dQ[5] @ J[5].T
    rows["ill_conditioned"] = 5
    # 7: parked arm: 150 of 200 neighbours identical to the query -> MAD of ||ds|| = 0
    dQ[7, :150] = 0.0
    dS[7, :150] = 0.0
    dS[7, 150:] = dQ[7, 150:] @ J[7].T
    rows["zero_scale"] = 7
    # 9: every ||ds_k|| in a narrow band far from 0 (neighbours on a thin shell, J a scaled
    # isometry): the literal rule x_k <= 2.5 sigma keeps nobody
    J[9] = 300.0 * np.linalg.qr(rng.normal(size=(M, N)))[0]
    u = rng.normal(size=(k, N))
    radii = 0.05 * rng.uniform(1.0, 1.02, size=(k, 1))
    dQ[9] = radii * u / np.linalg.norm(u, axis=1, keepdims=True)
    dS[9] = dQ[9] @ J[9].T
    rows["init_degenerate"] = 9
    # 11: ||ds_k|| all equal (tiny MAD), data inconsistent with any linear model
    v = rng.normal(size=(k, M))
    dS[11] = 100.0 * v / np.linalg.norm(v, axis=1, keepdims=True)
    dS[11] *= 1.0 + 1e-6 * rng.normal(size=(k, 1))
    rows["all_weights_zero"] = 11
    # 13: a NaN in a valid neighbour
    dS[13, 17, 3] = np.nan
    rows["non_finite"] = 13
    return dQ, dS, valid, rows


@pytest.mark.parametrize("backend", [*BACKENDS, "loop"])
def test_degenerate_queries_get_their_status_and_do_not_disturb_others(backend: str) -> None:
    dQ, dS, valid, rows = _mixed_batch()
    # the affine-offset query would not be degenerate with the centred rule: use literal
    kw = {"valid": valid, "init": "literal"}
    run = irls_loop if backend == "loop" else irls
    extra = {} if backend == "loop" else {"backend": backend}
    fit = run(dQ, dS, TukeyBiweight(), **kw, **extra)  # type: ignore[arg-type]
    names = fit.status_names()
    for name, row in rows.items():
        assert names[row] == name, (name, names)
    good = [i for i in range(len(dQ)) if i not in rows.values()]
    assert all(names[i] == "ok" for i in good)
    alone = run(dQ[good], dS[good], TukeyBiweight(), valid=valid[good], init="literal", **extra)  # type: ignore[arg-type]
    np.testing.assert_allclose(fit.J[good], alone.J, rtol=1e-12, atol=1e-9)
    np.testing.assert_array_equal(fit.iterations[good], alone.iterations)

    # what each degenerate query returns
    r = rows
    i = r["too_few_neighbours"]
    assert np.isnan(fit.J[i]).all() and fit.iterations[i] == 0
    assert np.isnan(fit.J[r["non_finite"]]).all() and not fit.converged[r["non_finite"]]
    assert fit.rank[r["rank_deficient"]] == 1 and np.isinf(fit.cond[r["rank_deficient"]])
    i = r["rank_deficient"]  # min-norm solution: J d d^T / |d|^2 of the true J
    ref = np.linalg.lstsq(dQ[i], dS[i], rcond=1e-7)[0].T
    np.testing.assert_allclose(fit.J[i], ref, rtol=1e-8, atol=1e-8 * np.abs(ref).max())
    assert fit.cond[r["ill_conditioned"]] > 1e4 and np.isfinite(fit.J[r["ill_conditioned"]]).all()
    i = r["zero_scale"]
    assert fit.sigma[i] > 0  # the fallback scale (mean absolute deviation)
    x = np.linalg.norm(dS[i], axis=1)
    assert fit.sigma[i] == pytest.approx(1.2533 * np.mean(np.abs(x - np.median(x))))
    i = r["init_degenerate"]
    assert fit.flags[i] & (1 << Status.INIT_DEGENERATE)
    i = r["all_weights_zero"]
    assert not fit.converged[i] and np.isfinite(fit.J[i]).all() and fit.n_inliers[i] > 0


def test_zero_scale_still_recovers_the_jacobian() -> None:
    rng = np.random.default_rng(13)
    dQ, dS, J = linear_stack(rng, b=3, k=200)
    dQ[:, :150] = 0.0
    dS[:, :150] = 0.0
    for backend in BACKENDS:
        fit = irls(dQ, dS, "gm", backend=backend)  # type: ignore[arg-type]
        assert (fit.status == Status.ZERO_SCALE).all()
        assert np.abs(fit.J - J).max() / np.abs(J).max() < 1e-9


def test_init_degenerate_falls_back_to_all_ones() -> None:
    dQ, dS, _, rows = _mixed_batch()
    i = rows["init_degenerate"]
    fit = irls(dQ[i : i + 1], dS[i : i + 1], "ls", init="literal", max_iter=1, backend="numpy")
    assert fit.status_names() == ["init_degenerate"]
    np.testing.assert_array_equal(fit.weights, 1.0)


def test_all_weights_zero_keeps_the_previous_jacobian() -> None:
    dQ, dS, _, rows = _mixed_batch()
    i = rows["all_weights_zero"]
    one = irls(dQ[i : i + 1], dS[i : i + 1], "bw", max_iter=1, backend="numpy")
    full = irls(dQ[i : i + 1], dS[i : i + 1], "bw", backend="numpy")
    assert full.status_names() == ["all_weights_zero"]
    assert full.iterations[0] == 1
    np.testing.assert_array_equal(full.J, one.J)


def test_too_few_neighbours_in_lls_and_statuses_are_named() -> None:
    dQ, dS, _ = linear_stack(np.random.default_rng(14), b=2)
    valid = np.ones((2, K), dtype=bool)
    valid[0, 2:] = False
    fit = lls(dQ, dS, valid=valid)
    assert fit.status_names() == ["too_few_neighbours", "ok"]
    assert np.isnan(fit.J[0]).all() and np.isfinite(fit.J[1]).all()
    assert STATUS_NAMES[0] == "ok" and STATUS_NAMES[int(Status.RANK_DEFICIENT)] == "rank_deficient"
    assert len(set(STATUS_NAMES.values())) == len(Status)


@pytest.mark.parametrize("key", ["gm", "bw", "l1"])
@pytest.mark.parametrize("init", ["centred", "literal"])
def test_numba_equals_numpy_on_degenerate_batch(key: str, init: str) -> None:
    dQ, dS, valid, _ = _mixed_batch()
    a = irls(dQ, dS, key, valid=valid, init=init, backend="numba")  # type: ignore[arg-type]
    b = irls(dQ, dS, key, valid=valid, init=init, backend="numpy")  # type: ignore[arg-type]
    assert_same_fit(a, b)

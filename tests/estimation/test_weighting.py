"""Marker and feature weighting: exact recovery, the per-block reference, rows_ok, errors."""

from __future__ import annotations

import numpy as np
import pytest

from tests.estimation.oracle import irls_loop
from vmj.errors import ParameterError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.irls import irls, lls
from vmj.estimation.result import PRECEDENCE, STATUS_NAMES, Status

from .test_irls import add_outliers, linear_stack

INITS = ["centred", "literal", "ones", "ransac"]


def block_reference(
    dQ: np.ndarray, dS: np.ndarray, norm: str, d: int, **kw: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A plain loop over blocks: the per-query reference IRLS on each block's columns.

    Returns J (B, M, N), the iterations (B, L) and n_inliers (B, L) of the blocks."""
    B, _K, N = dQ.shape
    M = dS.shape[2]
    J = np.zeros((B, M, N))
    its, n_in = [], []
    for lo in range(0, M, d):
        fit = irls_loop(dQ, dS[:, :, lo : lo + d], norm, **kw)  # type: ignore[arg-type]
        J[:, lo : lo + d] = fit.J
        its.append(fit.iterations)
        n_in.append(fit.n_inliers)
    return J, np.stack(its, axis=1), np.stack(n_in, axis=1)


@pytest.mark.parametrize("weighting", ["pair", "marker", "feature"])
@pytest.mark.parametrize("init", INITS)
@pytest.mark.parametrize("shape", [(4, 16), (6, 10), (3, 7)])
def test_noise_free_linear_data_is_recovered_exactly(
    weighting: str, init: str, shape: tuple[int, int]
) -> None:
    n, m = shape
    if weighting == "marker" and m % 2:
        pytest.skip("marker weighting needs an even M")
    rng = np.random.default_rng(3)
    dQ, dS, J = linear_stack(rng, b=6, k=40, n=n, m=m)
    fit = irls(dQ, dS, "gm", weighting=weighting, init=init, backend="numpy")  # type: ignore[arg-type]
    np.testing.assert_allclose(fit.J, J, rtol=0, atol=1e-9 * np.abs(J).max())
    # ransac: the exact fit has scale 0; literal: the uncentred cut may keep fewer than N
    assert set(fit.status_names()) <= {"ok", "zero_scale", "init_degenerate"}
    if weighting == "pair":
        assert fit.rows_ok is None
    else:
        assert fit.rows_ok is not None and fit.rows_ok.shape == (6, m) and fit.rows_ok.all()


@pytest.mark.parametrize(("weighting", "d"), [("marker", 2), ("feature", 1)])
@pytest.mark.parametrize("norm", ["gm", "bw", "huber"])
@pytest.mark.parametrize("scale", ["fixed", "residual"])
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_each_block_equals_the_reference_loop_on_its_columns(
    weighting: str, d: int, norm: str, scale: str, backend: str
) -> None:
    rng = np.random.default_rng(11)
    dQ, dS, _ = linear_stack(rng, b=3, k=60, noise=1.0)  # 3 queries: each its own check
    dS, _ = add_outliers(rng, dS, 0.4)
    fit = irls(dQ, dS, norm, weighting=weighting, scale=scale, backend=backend)  # type: ignore[arg-type]
    J, its, n_in = block_reference(dQ, dS, norm, d, scale=scale)
    assert fit.rows_ok is not None and fit.rows_ok.all()
    np.testing.assert_allclose(fit.J, J, rtol=0, atol=1e-8 * np.abs(J).max())
    np.testing.assert_array_equal(fit.iterations, its.max(axis=1))
    np.testing.assert_array_equal(fit.n_inliers, n_in.min(axis=1))


def test_marker_weighting_with_a_warm_start_equals_the_reference() -> None:
    rng = np.random.default_rng(12)
    dQ, dS, J = linear_stack(rng, b=5, k=50, noise=0.5)
    dS, _ = add_outliers(rng, dS, 0.3)
    J0 = J + rng.normal(0, 5.0, J.shape)
    fit = irls(dQ, dS, "gm", weighting="marker", J0=J0, backend="numpy")
    Jr = np.concatenate(
        [irls_loop(dQ, dS[:, :, i : i + 2], "gm", J0=J0[:, i : i + 2]).J for i in range(0, 16, 2)],
        axis=1,
    )
    np.testing.assert_allclose(fit.J, Jr, rtol=0, atol=1e-8 * np.abs(Jr).max())


def test_permuting_markers_permutes_the_rows_of_j() -> None:
    rng = np.random.default_rng(5)
    dQ, dS, _ = linear_stack(rng, b=6, k=80, noise=1.0)
    dS, _ = add_outliers(rng, dS, 0.5)
    perm = rng.permutation(8)
    cols = np.stack([2 * perm, 2 * perm + 1], axis=1).reshape(-1)
    for init in ("centred", "ransac"):
        a = irls(dQ, dS, "gm", weighting="marker", init=init)
        b = irls(dQ, dS[:, :, cols], "gm", weighting="marker", init=init)
        np.testing.assert_allclose(b.J, a.J[:, cols], rtol=0, atol=1e-10 * np.abs(a.J).max())
        np.testing.assert_array_equal(b.status, a.status)
        np.testing.assert_array_equal(b.iterations, a.iterations)


def test_one_bad_marker_in_90_percent_of_rows_other_n_and_m() -> None:
    """A random linear map N = 6, M = 10: marker weighting ignores the bad marker."""
    rng = np.random.default_rng(8)
    dQ, dS, J = linear_stack(rng, b=20, k=150, n=6, m=10, noise=1.0)
    bad = dS.copy()
    for b in range(20):
        rows = rng.choice(150, 135, replace=False)
        mk = rng.integers(0, 5, size=135)
        bad[b, rows, 2 * mk] += rng.uniform(150, 400, 135)
        bad[b, rows, 2 * mk + 1] -= rng.uniform(150, 400, 135)

    def err(fit_J: np.ndarray) -> float:
        return float(np.mean(np.linalg.norm(fit_J - J, axis=(1, 2))))

    clean = err(irls(dQ, dS, "gm").J)
    marker = err(irls(dQ, bad, "gm", weighting="marker").J)
    pair = err(irls(dQ, bad, "gm").J)
    assert marker <= 1.5 * clean
    assert pair > 5.0 * clean  # the paper's pair weighting breaks down here


def test_a_marker_lost_in_most_neighbours_is_not_estimated() -> None:
    rng = np.random.default_rng(9)
    dQ, dS, J = linear_stack(rng, b=4, k=50, noise=0.5)
    bad = dS.copy()
    bad[0, 3:, 2:4] = np.array([310.0, 240.0])  # marker 1 lost (s_k = 0) in 47 of 50
    bad[2, :, 10:12] = np.array([120.0, 90.0])  # marker 5 lost in every neighbour
    for backend in ("numpy", "numba"):
        fit = irls(dQ, bad, "gm", weighting="marker", backend=backend)
        assert fit.rows_ok is not None
        expect = np.ones((4, 16), dtype=bool)
        expect[0, 2:4] = False
        expect[2, 10:12] = False
        np.testing.assert_array_equal(fit.rows_ok, expect)
        assert fit.status_names() == ["rows_unestimated", "ok", "rows_unestimated", "ok"]
        assert np.isnan(fit.J[~expect]).all()
        np.testing.assert_allclose(fit.J[expect], J[expect], rtol=0, atol=0.02 * np.abs(J).max())


def test_rows_unestimated_is_a_documented_status() -> None:
    assert STATUS_NAMES[8] == "rows_unestimated" == Status(8).name.lower()
    assert PRECEDENCE.index(Status.ROWS_UNESTIMATED) == 2


@pytest.mark.parametrize("weighting", ["pair", "marker"])
@pytest.mark.parametrize("method", ["lls", "irls-gm"])
@pytest.mark.parametrize("init", ["centred", "ransac"])
def test_an_empty_neighbourhood_is_a_status_not_an_exception(
    weighting: str, method: str, init: str
) -> None:
    rng = np.random.default_rng(2)
    Q = rng.uniform(-1, 1, (300, 4))
    S = Q @ rng.normal(0, 100, (4, 8))
    est = LocalJacobianEstimator(method, k=None, radius=1e-9, weighting=weighting, init=init)
    q = np.vstack([Q[:2] + 0.5, [[9.0, 9.0, 9.0, 9.0]]])
    fit = est.fit(Q, S).predict(q, S[:3])
    assert fit.J.shape == (3, 8, 4) and np.isnan(fit.J).all()
    assert fit.status_names() == ["too_few_neighbours"] * 3
    assert (fit.iterations == 0).all() and not fit.converged.any()
    direct = irls(np.zeros((2, 0, 4)), np.zeros((2, 0, 8)), "gm", weighting="marker")
    assert direct.status_names() == ["too_few_neighbours"] * 2
    assert (
        lls(np.zeros((2, 0, 4)), np.zeros((2, 0, 8))).status_names() == ["too_few_neighbours"] * 2
    )


def test_weighting_parameter_errors() -> None:
    rng = np.random.default_rng(4)
    dQ, dS, _ = linear_stack(rng, b=2, k=20, m=7)
    with pytest.raises(ParameterError, match=r"^weighting must be 'pair' or 'feature' for 7") as e:
        irls(dQ, dS, "gm", weighting="marker")
    assert e.value.param == "weighting"
    with pytest.raises(ParameterError, match=r"^weighting must be one of pair, marker, feature"):
        irls(dQ, dS, "gm", weighting="rows")  # type: ignore[arg-type]
    Q = rng.uniform(-1, 1, (50, 4))
    S = rng.normal(size=(50, 7))
    with pytest.raises(ParameterError, match="weighting"):
        LocalJacobianEstimator(k=10, weighting="marker").fit(Q, S)
    # lls accepts and ignores the weighting
    a = LocalJacobianEstimator("lls", k=10, weighting="marker").fit(Q, S).predict(Q[:3], S[:3])
    b = LocalJacobianEstimator("lls", k=10).fit(Q, S).predict(Q[:3], S[:3])
    np.testing.assert_array_equal(a.J, b.J)
    assert a.rows_ok is None


def test_estimator_params_round_trip_with_weighting_and_seed() -> None:
    est = LocalJacobianEstimator(weighting="marker", init="ransac", seed=7)
    assert est.get_params()["weighting"] == "marker" and est.get_params()["seed"] == 7
    assert est.set_params(weighting="feature", seed=8) is est
    assert (est.weighting, est.seed) == ("feature", 8)
    twin = type(est)(**est.get_params())
    assert twin.get_params() == est.get_params()
    base = pytest.importorskip("sklearn.base")
    clone = base.clone(est)
    assert clone is not est and clone.get_params() == est.get_params()


@pytest.mark.slow
def test_issue_floors_on_the_wam_scene() -> None:
    """Issue 8's setting, 300 queries: P = 2000, K = 200, 1 px noise, IRLS-GM."""
    from vmj.data.outliers import KINDS, corrupt_fraction
    from vmj.sim.babble import CollectOptions, collect
    from vmj.sim.scene import default_scene

    scene = default_scene()
    mem = collect(scene, CollectOptions(n=2000, seed=1, noise_px=1.0))
    qry = collect(scene, CollectOptions(n=300, seed=2, reference="exact"))
    Q, S, V = mem["q"], mem["s"], mem["visible"]

    def err(S_mem: np.ndarray, weighting: str = "pair", init: str = "centred") -> float:
        est = LocalJacobianEstimator(k=200, weighting=weighting, init=init).fit(Q, S_mem)
        fit = est.predict(qry["q"], qry["s"])
        return float(np.mean(np.linalg.norm(fit.J - qry["J"], axis=(1, 2))))

    def corrupt(kind: str, frac: float, markers: int = 1) -> np.ndarray:
        rng = np.random.default_rng(3)
        return corrupt_fraction(S, V, frac, KINDS[kind], rng, markers=markers).s

    clean = err(S)
    assert err(S, "marker") <= 1.1 * clean
    assert err(S, init="ransac") <= 1.1 * clean
    for kind in ("occlusion", "mistracking"):
        assert err(corrupt(kind, 0.9), "marker") <= 1.5 * clean
        assert err(corrupt(kind, 0.4, 2), "marker") <= 1.5 * clean
    assert err(corrupt("frame", 0.6), init="ransac") <= 2.0 * clean


def _normal_matrices(rng: np.random.Generator, n: int = 4) -> np.ndarray:
    """Normal matrices ``A^T A`` with condition numbers of ``A`` from 1 to 1e9, and
    exactly singular ones (a zero column of ``A``)."""
    G = []
    for c in (1.0, 1e2, 1e4, 1e6, 1e7, 1e8, 1e9):
        U, _ = np.linalg.qr(rng.normal(size=(20, n)))
        V, _ = np.linalg.qr(rng.normal(size=(n, n)))
        A = U @ np.diag(np.geomspace(1.0, 1.0 / c, n)) @ V.T
        G.append(A.T @ A)
    A = rng.normal(size=(20, n))
    A[:, 1] = 0.0
    G.append(A.T @ A)
    return np.stack(G)


@pytest.mark.parametrize("singular", [False, True])
def test_the_block_solve_equals_the_eigen_pseudo_inverse(singular: bool) -> None:
    """The inverse where tr(G) tr(G^-1) proves no eigenvalue is cut, the eigen
    pseudo-inverse elsewhere (and for a whole stack holding an exactly singular G)."""
    from vmj.estimation.layouts import _solve_small, solve_normal
    from vmj.estimation.result import RCOND

    rng = np.random.default_rng(21)
    G = _normal_matrices(rng)
    if not singular:
        G = G[:-1]
    R = rng.normal(size=(G.shape[0], 4, 2))
    X = _solve_small(G, R, RCOND)
    Jt, rank, _cond = solve_normal(G, R, RCOND)
    expect = np.swapaxes(Jt, 1, 2)
    for i in range(G.shape[0]):  # to rounding: cond(G)^2 * eps relative at most
        scale = np.abs(expect[i]).max()
        c2 = np.linalg.cond(G[i]) if rank[i] == 4 else 1.0
        np.testing.assert_allclose(X[i], expect[i], rtol=0, atol=1e-15 * max(c2, 1.0) * scale)
    if singular:
        # the min-norm solution: nothing along the unseen joint
        assert rank[-1] == 3 and np.abs(X[-1][1]).max() < 1e-12 * np.abs(X[-1]).max()


def test_block_rank_and_cond_are_those_of_the_last_solve() -> None:
    """rank/cond come from the final weights: equal to the weighted dQ's, per block."""
    rng = np.random.default_rng(22)
    dQ, dS, _ = linear_stack(rng, b=4, k=40, noise=1.0)
    near = 1e-5 * np.abs(dQ[1]).max() * rng.normal(size=40)
    dQ[1, :, 3] = dQ[1, :, 0] + near  # one ill-conditioned neighbourhood (cond ~ 1e5)
    dQ[2, :, 3] = 0.0  # one rank-deficient one
    for backend in ("numpy", "numba"):
        fit = irls(dQ, dS, "gm", weighting="marker", backend=backend)
        raw = irls(dQ, dS[:, :, 4:6], "gm", backend=backend)  # block 2 on its own
        np.testing.assert_array_equal(fit.rank, [4, 4, 3, 4])
        assert fit.status_names()[2] == "rank_deficient"
        assert fit.status_names()[1] == "ill_conditioned"
        for b in (0, 1, 3):
            w = np.sqrt(raw.weights[b])[:, None]
            np.testing.assert_allclose(raw.cond[b], np.linalg.cond(w * dQ[b]), rtol=1e-5)
        for b, tol in ((0, 1e-8), (1, 1e-4), (2, 1e-8), (3, 1e-8)):  # cond^2 eps at b = 1
            Jr = raw.J[b]
            np.testing.assert_allclose(fit.J[b, 4:6], Jr, rtol=0, atol=tol * np.abs(Jr).max())

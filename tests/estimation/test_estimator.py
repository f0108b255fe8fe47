"""LocalJacobianEstimator: validation, exact recovery, memory growth, the WAM scene."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.estimation.irls import Status
from vmj.errors import VmjError
from vmj.estimation.estimator import METHODS, LocalJacobianEstimator, method_norm, parse_methods
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.scene import default_scene


def linear_memory(
    rng: np.random.Generator, P: int = 800, N: int = 6, M: int = 10
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    J = rng.normal(0, 200, size=(M, N))
    c = rng.uniform(0, 600, size=M)
    Q = rng.uniform(-1, 1, size=(P, N))
    return Q, Q @ J.T + c, J, c


@pytest.mark.parametrize("method", METHODS)
def test_six_dof_linear_model_is_recovered_exactly(method: str) -> None:
    rng = np.random.default_rng(0)
    Q, S, J, c = linear_memory(rng)
    est = LocalJacobianEstimator(method=method, k=60).fit(Q, S)
    assert (est.n_joints_, est.n_features_, est.memory_size_) == (6, 10, 800)
    q_c = rng.uniform(-0.8, 0.8, size=(25, 6))
    fit = est.predict(q_c, q_c @ J.T + c)
    assert fit.J.shape == (25, 10, 6)
    assert np.abs(fit.J - J).max() / np.abs(J).max() < 1e-9
    assert (fit.status == Status.OK).all() and fit.converged.all()
    assert fit.neighbours is not None and fit.neighbours.shape == (25, 60)


def test_radius_mode_and_padding() -> None:
    rng = np.random.default_rng(1)
    Q, S, J, c = linear_memory(rng, P=3000, N=3, M=4)
    q_c = rng.uniform(-0.5, 0.5, size=(10, 3))
    q_c[0] = 5.0  # far from the memory: an empty ball
    est = LocalJacobianEstimator(method="irls-gm", k=None, radius=0.3).fit(Q, S)
    fit = est.predict(q_c, q_c @ J.T + c)
    assert fit.status_names()[0] == "too_few_neighbours" and np.isnan(fit.J[0]).all()
    assert (fit.status[1:] == Status.OK).all()
    assert np.abs(fit.J[1:] - J).max() / np.abs(J).max() < 1e-9
    assert fit.neighbours is not None
    d = np.linalg.norm(Q[np.maximum(fit.neighbours, 0)] - q_c[:, None, :], axis=2)
    inside = fit.neighbours >= 0
    assert (d[inside] < 0.3).all()
    counts = inside.sum(axis=1)
    assert counts[0] == 0 and len(set(counts[1:].tolist())) > 1  # varying sizes


def test_exclude_self_drops_the_query_point() -> None:
    rng = np.random.default_rng(2)
    Q, S, _, _ = linear_memory(rng, P=500, N=4, M=6)
    est = LocalJacobianEstimator(method="lls", k=30, exclude_self=True).fit(Q, S)
    fit = est.predict(Q[:5], S[:5])
    assert fit.neighbours is not None
    for b in range(5):
        assert b not in fit.neighbours[b]
        assert len(set(fit.neighbours[b].tolist())) == 30
    plain = LocalJacobianEstimator(method="lls", k=30).fit(Q, S).predict(Q[:5], S[:5])
    assert plain.neighbours is not None
    assert (plain.neighbours[:, 0] == np.arange(5)).all()
    radius = LocalJacobianEstimator(method="lls", k=None, radius=0.6, exclude_self=True).fit(Q, S)
    rfit = radius.predict(Q[:5], S[:5])
    assert rfit.neighbours is not None
    for b in range(5):
        assert b not in rfit.neighbours[b]


def test_partial_fit_equals_fit_on_the_whole_memory() -> None:
    rng = np.random.default_rng(3)
    Q, S, J, c = linear_memory(rng, P=2600, N=4, M=8)
    S = S + rng.normal(0, 1.0, size=S.shape)
    whole = LocalJacobianEstimator(k=40).fit(Q, S)
    grown = LocalJacobianEstimator(k=40).fit(Q[:300], S[:300])
    for i in range(300, 2600):
        grown.partial_fit(Q[i], S[i])  # one pair a step, as in the servo loop
    fresh = LocalJacobianEstimator(k=40).partial_fit(Q[:2000], S[:2000])
    fresh.partial_fit(Q[2000:], S[2000:])
    q_c = rng.uniform(-0.9, 0.9, size=(20, 4))
    s_c = q_c @ J.T + c
    ref = whole.predict(q_c, s_c)
    for est in (grown, fresh):
        assert est.memory_size_ == 2600
        np.testing.assert_array_equal(est.memory_q_, Q)
        np.testing.assert_array_equal(est.memory_s_, S)
        fit = est.predict(q_c, s_c)
        assert fit.neighbours is not None and ref.neighbours is not None
        np.testing.assert_array_equal(fit.neighbours, ref.neighbours)
        np.testing.assert_allclose(fit.J, ref.J, rtol=1e-12)


def test_warm_start_through_predict() -> None:
    rng = np.random.default_rng(4)
    Q, S, J, c = linear_memory(rng, N=4, M=8)
    est = LocalJacobianEstimator(k=50).fit(Q, S)
    q_c = rng.uniform(-0.5, 0.5, size=(3, 4))
    fit = est.predict(q_c, q_c @ J.T + c, J0=np.broadcast_to(J, (3, 8, 4)))
    assert (fit.iterations == 1).all()
    with pytest.raises(VmjError, match="J0"):
        est.predict(q_c, q_c @ J.T + c, J0=np.zeros((3, 4, 8)))


def test_wam_scene_gm_resists_30_percent_outliers() -> None:
    """The paper's setting: WAM + 8 markers, P = 2000, K = 200, 30 % Type-1/Type-2 outliers."""
    rng = np.random.default_rng(5)
    scene = default_scene()
    lo, hi = scene.region
    Q = rng.uniform(lo, hi, size=(2000, 4))
    S, _ = geometric_features(scene, Q, noise_px=0.5, rng=rng)
    q_c = rng.uniform(lo + 0.25 * (hi - lo), hi - 0.25 * (hi - lo), size=(30, 4))
    s_c, _ = geometric_features(scene, q_c)
    J_ref = exact_jacobian(scene, q_c)
    bad = S.copy()
    idx = rng.choice(2000, 600, replace=False)
    for n, p in enumerate(idx):
        mk = rng.integers(0, 8)
        if n % 2 == 0:  # Type-1: lost marker -> (0, 0)
            bad[p, 2 * mk : 2 * mk + 2] = 0.0
        else:  # Type-2: mistracked marker moved 100 px
            a = rng.uniform(0, 2 * np.pi)
            bad[p, 2 * mk : 2 * mk + 2] += 100.0 * np.array([np.cos(a), np.sin(a)])

    def err(method: str, memory: np.ndarray) -> float:
        fit = LocalJacobianEstimator(method=method, k=200).fit(Q, memory).predict(q_c, s_c)
        return float(np.mean(np.linalg.norm(fit.J - J_ref, axis=(1, 2))))

    clean_lls, clean_gm = err("lls", S), err("irls-gm", S)
    bad_lls, bad_gm, bad_bw = err("lls", bad), err("irls-gm", bad), err("irls-bw", bad)
    # measured: clean 32 (|J_ref| about 8,500); 30 %: GM 67, BW 350, LLS 1,600
    assert clean_gm < 1.1 * clean_lls
    assert bad_gm < 3.0 * clean_gm
    assert bad_lls > 20.0 * clean_lls
    assert bad_gm < bad_bw < bad_lls  # the paper's ranking (Fig. 5-6)


def test_validation_errors() -> None:
    rng = np.random.default_rng(6)
    Q, S, _, _ = linear_memory(rng, P=100, N=4, M=6)
    cases = [
        (LocalJacobianEstimator(method="irls-tukey"), "unknown method"),
        (LocalJacobianEstimator(k=3), "k >= 4"),
        (LocalJacobianEstimator(k=101), "only 100"),
        (LocalJacobianEstimator(k=None, radius=-1.0), "radius"),
        (LocalJacobianEstimator(k=None, radius=0.0), "radius"),
        (LocalJacobianEstimator(k=10, radius=0.5), "exactly one"),
        (LocalJacobianEstimator(k=None, radius=None), "exactly one"),
        (LocalJacobianEstimator(init="median"), "init"),
        (LocalJacobianEstimator(scale="mad"), "scale"),
        (LocalJacobianEstimator(backend="gpu"), "backend"),
        (LocalJacobianEstimator(max_iter=0), "max_iter"),
    ]
    for est, match in cases:
        with pytest.raises(VmjError, match=match):
            est.fit(Q, S)
    est = LocalJacobianEstimator(k=10)
    with pytest.raises(VmjError, match="fit"):
        est.predict(Q[:2], S[:2])
    with pytest.raises(VmjError, match="rows"):
        est.fit(Q, S[:-1])
    bad = S.copy()
    bad[3, 2] = np.nan
    with pytest.raises(VmjError, match="NaN"):
        est.fit(Q, bad)
    est.fit(Q, S)
    with pytest.raises(VmjError, match="columns"):
        est.predict(Q[:2, :3], S[:2])
    with pytest.raises(VmjError, match="columns"):
        est.predict(Q[:2], S[:2, :5])
    with pytest.raises(VmjError, match="NaN"):
        est.predict(np.full((1, 4), np.inf), S[:1])
    with pytest.raises(VmjError, match="rows"):
        est.predict(Q[:2], S[:3])
    with pytest.raises(VmjError, match="columns"):
        est.partial_fit(Q[:1], S[:1, :2])
    # parameters are stored unchanged
    e = LocalJacobianEstimator(method="lls", k=17, tol=1e-3)
    assert (e.method, e.k, e.radius, e.tol) == ("lls", 17, None, 1e-3)
    assert "k=17" in repr(e)


def test_parse_methods() -> None:
    assert parse_methods("lls,irls-gm,irls-bw") == ["lls", "irls-gm", "irls-bw"]
    assert parse_methods(" LLS , irls-gm,,irls-gm ") == ["lls", "irls-gm"]
    with pytest.raises(VmjError, match="unknown method 'irls-tukey'"):
        parse_methods("lls,irls-tukey")
    with pytest.raises(VmjError, match="no method"):
        parse_methods(" , ")
    assert method_norm("lls") is None
    gm = method_norm("irls-gm")
    assert gm is not None and gm.name == "gm"

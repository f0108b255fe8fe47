"""LocalJacobianEstimator: validation, exact recovery, memory growth, the WAM scene."""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np
import pytest

from vmj.errors import ParameterError, VmjError
from vmj.estimation.estimator import METHODS, LocalJacobianEstimator, method_norm
from vmj.estimation.params import KCappedWarning
from vmj.estimation.result import Status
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
        (LocalJacobianEstimator(method="irls-tukey"), "method must be one of lls"),
        (LocalJacobianEstimator(k=3), "k must be at least 4, the number of joints"),
        (LocalJacobianEstimator(k=0), "k must be an integer >= 1"),
        (LocalJacobianEstimator(k=None, radius=-1.0), "radius must be a finite number > 0"),
        (LocalJacobianEstimator(k=None, radius=0.0), "radius must be a finite number > 0"),
        (LocalJacobianEstimator(k=10, radius=0.5), "exactly one"),
        (LocalJacobianEstimator(k=None, radius=None), "exactly one"),
        (LocalJacobianEstimator(init="median"), "init must be one of"),
        (LocalJacobianEstimator(scale="mad"), "scale must be one of"),
        (LocalJacobianEstimator(backend="gpu"), "backend must be one of"),
        (LocalJacobianEstimator(max_iter=0), "max_iter must be an integer >= 1"),
        (LocalJacobianEstimator(tol=-1.0), "tol must be a finite number >= 0"),
        (LocalJacobianEstimator(exclude_self=None), "exclude_self must be"),  # type: ignore[arg-type]
    ]
    for est, match in cases:
        with pytest.raises(VmjError, match=match):
            est.fit(Q, S)
        with pytest.raises(VmjError, match=match):
            LocalJacobianEstimator(**est.get_params()).partial_fit(Q, S)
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


def test_a_growing_memory_is_checked_against_k_when_it_predicts() -> None:
    rng = np.random.default_rng(7)
    Q, S, _, _ = linear_memory(rng, P=40, N=4, M=6)
    est = LocalJacobianEstimator(k=30).partial_fit(Q[:20], S[:20])  # may grow to k
    with pytest.warns(KCappedWarning, match="k=30 is more than the 20 pairs"):
        fit = est.predict(Q[:1], S[:1])  # the whole memory, while it is smaller than k
    assert fit.neighbours.shape == (1, 20)  # type: ignore[union-attr]
    est.partial_fit(Q[20:], S[20:])
    assert est.predict(Q[:1], S[:1]).neighbours.shape == (1, 30)  # type: ignore[union-attr]


def test_method_norm_maps_each_method_name_to_its_norm() -> None:
    assert method_norm("lls") is None
    gm = method_norm("irls-gm")
    assert gm is not None and gm.name == "gm"
    assert [type(method_norm(m)).__name__ for m in METHODS[1:]] == [
        "LeastSquares",
        "L1",
        "Huber",
        "TukeyBiweight",
        "GemanMcClure",
        "Cauchy",
    ]
    with pytest.raises(ParameterError, match="method must be one of"):
        method_norm("gm")  # the estimator's name, not the norm's key


# ----------------------------------------------------------------------------- parameters

DEFAULTS: dict[str, Any] = {
    "method": "irls-gm",
    "k": 200,
    "radius": None,
    "tol": 1e-6,
    "max_iter": 100,
    "init": "centred",
    "scale": "fixed",
    "backend": "auto",
    "exclude_self": False,
    "weighting": "pair",
    "seed": 0,
    "model": "linear",
}


def test_get_params_come_from_the_signature() -> None:
    assert LocalJacobianEstimator().get_params() == DEFAULTS
    assert list(LocalJacobianEstimator().get_params(deep=False)) == list(
        inspect.signature(LocalJacobianEstimator).parameters
    )
    est = LocalJacobianEstimator("lls", k=None, radius=0.3, exclude_self=True)
    assert est.get_params() == DEFAULTS | {
        "method": "lls",
        "k": None,
        "radius": 0.3,
        "exclude_self": True,
    }
    assert repr(est) == (
        "LocalJacobianEstimator(method='lls', k=None, radius=0.3, tol=1e-06, max_iter=100, "
        "init='centred', scale='fixed', backend='auto', exclude_self=True, "
        "weighting='pair', seed=0, model='linear')"
    )

    class Wider(LocalJacobianEstimator):
        def __init__(self, method: str = "lls", k: int | None = 10, extra: int = 3) -> None:
            super().__init__(method=method, k=k)
            self.extra = extra

    assert Wider().get_params() == {"method": "lls", "k": 10, "extra": 3}
    assert repr(Wider()).startswith("Wider(method='lls'")


def test_set_params_returns_self_refuses_unknown_names_and_is_checked_when_used() -> None:
    rng = np.random.default_rng(8)
    Q, S, J, c = linear_memory(rng, P=300, N=4, M=6)
    est = LocalJacobianEstimator(k=50).fit(Q, S)
    assert est.set_params(method="lls", k=20) is est
    assert (est.method, est.k) == ("lls", 20)
    q_c = rng.uniform(-0.5, 0.5, size=(3, 4))
    fit = est.predict(q_c, q_c @ J.T + c)
    assert fit.neighbours is not None and fit.neighbours.shape == (3, 20)
    assert fit.iterations.tolist() == [1, 1, 1]  # LLS: one solve
    with pytest.raises(VmjError, match="unknown parameter 'K' of LocalJacobianEstimator"):
        est.set_params(K=10)
    with pytest.raises(VmjError, match="unknown parameters 'a', 'b'"):
        est.set_params(a=1, b=2)
    assert est.k == 20  # nothing was set by the refused call
    est.set_params(k=2)  # accepted now, refused where it is used
    with pytest.raises(ParameterError, match="k must be at least 4"):
        est.predict(q_c, q_c @ J.T + c)
    est.set_params(k=None, radius=0.0)
    with pytest.raises(ParameterError, match="radius"):
        est.neighbours(q_c)


def test_sklearn_clone_round_trips() -> None:
    base = pytest.importorskip("sklearn.base")
    rng = np.random.default_rng(9)
    Q, S, _, _ = linear_memory(rng, P=200, N=4, M=6)
    est = LocalJacobianEstimator("irls-bw", k=None, radius=0.7, tol=1e-8, backend="numpy")
    est.fit(Q, S)
    twin = base.clone(est)
    assert type(twin) is LocalJacobianEstimator and twin is not est
    assert twin.get_params() == est.get_params()
    assert not hasattr(twin, "index_")  # a clone is unfitted
    assert repr(twin) == repr(est)
    changed = base.clone(est).set_params(method="lls")
    assert changed.method == "lls" and est.method == "irls-bw"


# ----------------------------------------------------------------------------- neighbours


def test_predict_with_precomputed_neighbours_equals_predict() -> None:
    rng = np.random.default_rng(10)
    Q, S, J, c = linear_memory(rng, P=1500, N=4, M=8)
    S = S + rng.normal(0, 2.0, size=S.shape)
    S[rng.random(1500) < 0.25, :2] = 0.0  # lost markers
    q_c = rng.uniform(-0.8, 0.8, size=(40, 4))
    s_c = q_c @ J.T + c
    wide = LocalJacobianEstimator(k=120).fit(Q, S)
    idx, valid = wide.neighbours(q_c)
    for method in ("lls", "irls-gm", "irls-bw"):
        for k in (30, 120):
            est = wide.set_params(method=method, k=k)
            ref = est.predict(q_c, s_c)
            got = est.predict(q_c, s_c, neighbours=(idx[:, :k], valid[:, :k]))
            for name in ("J", "iterations", "status", "sigma", "weights", "cond", "neighbours"):
                np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), name)
    ball = LocalJacobianEstimator("irls-gm", k=None, radius=0.35).fit(Q, S)
    b_idx, b_valid = ball.neighbours(q_c)
    assert len(set(b_valid.sum(axis=1).tolist())) > 1  # varying neighbourhood sizes
    ref = ball.predict(q_c, s_c)
    got = ball.predict(q_c, s_c, neighbours=(b_idx, b_valid))
    np.testing.assert_array_equal(got.J, ref.J)
    np.testing.assert_array_equal(got.neighbours, ref.neighbours)


def test_fit_stacks_equals_predict() -> None:
    """The kernel step on stacks formed outside (a sweep shares them) is predict's."""
    from vmj.estimation.irls import differences

    rng = np.random.default_rng(12)
    Q, S, J, c = linear_memory(rng, P=800, N=4, M=8)
    S = S + rng.normal(0, 2.0, size=S.shape)
    S[rng.random(800) < 0.3, 2:4] += 60.0  # mistracked marker
    q_c = rng.uniform(-0.8, 0.8, size=(30, 4))
    s_c = q_c @ J.T + c
    for params in ({"method": "lls"}, {"method": "irls-gm", "weighting": "marker"},
                   {"method": "irls-bw", "init": "ransac", "seed": 4}):  # fmt: skip
        est = LocalJacobianEstimator(k=60, **params).fit(Q, S)
        ref = est.predict(q_c, s_c)
        idx, valid = est.neighbours(q_c)
        safe = np.where(valid, idx, 0)
        dQ, dS = differences(q_c, s_c, Q[safe], S[safe])
        unfitted = LocalJacobianEstimator(k=60, **params)  # needs no memory
        got = unfitted.fit_stacks(dQ, dS, valid)
        for name in ("J", "iterations", "status", "sigma", "weights", "cond", "flags"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), name)
    with pytest.raises(ParameterError):
        LocalJacobianEstimator(k=60, tol=-1.0).fit_stacks(dQ, dS, valid)


def test_precomputed_neighbours_are_checked() -> None:
    rng = np.random.default_rng(11)
    Q, S, _, _ = linear_memory(rng, P=100, N=4, M=6)
    est = LocalJacobianEstimator(k=10).fit(Q, S)
    idx, valid = est.neighbours(Q[:3])
    for nb, match in [
        ((idx[:2], valid[:2]), "shape"),
        ((idx, valid[:, :5]), "shape"),
        ((idx[:, :5], valid[:, :5]), "5 columns but k = 10"),
        ((idx.astype(float), valid), "integer"),
        ((idx, valid.astype(int)), "boolean"),
        ((np.where(valid, 100, 0), valid), "100 pairs"),
        ((np.full_like(idx, -1), valid), "100 pairs"),
    ]:
        with pytest.raises(VmjError, match=match):
            est.predict(Q[:3], S[:3], neighbours=nb)
    masked = np.where(np.arange(10) < 5, idx, -1)  # padded entries may hold anything
    fit = est.predict(Q[:3], S[:3], neighbours=(masked, masked >= 0))
    assert (fit.neighbours == masked).all()  # type: ignore[union-attr]

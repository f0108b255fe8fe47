"""The ransac start: trial count, subsets, determinism, robustness, backend rule, floors."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.errors import ParameterError
from vmj.estimation import _ransac
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.irls import irls

from .test_irls import linear_stack


def frame_outliers(rng: np.random.Generator, dS: np.ndarray, frac: float) -> np.ndarray:
    """Whole-frame outliers: every feature pair of a neighbour moved by one 100 px shift."""
    bad = dS.copy()
    b, k, _m = dS.shape
    for i in range(b):
        rows = rng.choice(k, round(frac * k), replace=False)
        a = rng.uniform(0, 2 * np.pi, rows.size)
        bad[i, rows, 0::2] += 100.0 * np.cos(a)[:, None]
        bad[i, rows, 1::2] += 100.0 * np.sin(a)[:, None]
    return bad


def test_trial_count_rule() -> None:
    assert [_ransac.n_trials(n) for n in (1, 2, 4, 5, 6, 9)] == [7, 17, 72, 146, 200, 200]
    # 72 trials of 4 at 50 % outliers: at least one clean subset with probability >= 0.99
    assert 1 - (1 - 0.5**4) ** 72 >= 0.99 > 1 - (1 - 0.5**4) ** 71


def test_subsets_are_distinct_valid_neighbours() -> None:
    rng = np.random.default_rng(0)
    valid = rng.random((30, 40)) < 0.5
    valid[:, :6] = True
    u = rng.random((30, 50, 4))
    cols = _ransac._subsets(u, valid)
    assert cols.shape == (30, 50, 4)
    assert np.take_along_axis(valid, cols.reshape(30, -1), 1).all()
    s = np.sort(cols, axis=2)
    assert (np.diff(s, axis=2) > 0).all()
    # every valid neighbour of a query gets drawn at some point
    big = _ransac._subsets(rng.random((30, 2000, 4)), valid)
    for b in range(30):
        assert set(np.unique(big[b])) == set(np.flatnonzero(valid[b]))


def test_same_seed_same_fit_other_seed_other_start() -> None:
    rng = np.random.default_rng(1)
    dQ, dS, _ = linear_stack(rng, b=10, k=80, noise=1.0)
    dS = frame_outliers(rng, dS, 0.5)
    a = irls(dQ, dS, "gm", init="ransac", seed=3)
    b = irls(dQ, dS, "gm", init="ransac", seed=3)
    c = irls(dQ, dS, "gm", init="ransac", seed=4)
    for name in ("J", "weights", "sigma", "iterations", "status"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.sigma, c.sigma)  # other subsets, other best trial and scale


def test_a_query_start_does_not_depend_on_the_batch() -> None:
    rng = np.random.default_rng(2)
    dQ, dS, _ = linear_stack(rng, b=12, k=60, noise=1.0)
    dS = frame_outliers(rng, dS, 0.4)
    for weighting in ("pair", "marker"):
        whole = irls(dQ, dS, "gm", init="ransac", weighting=weighting, chunk=5)
        order = rng.permutation(12)
        part = irls(dQ[order], dS[order], "gm", init="ransac", weighting=weighting)
        np.testing.assert_array_equal(part.J, whole.J[order])


def test_ransac_start_holds_60_percent_frame_outliers_other_n_and_m() -> None:
    rng = np.random.default_rng(3)
    dQ, dS, J = linear_stack(rng, b=30, k=200, n=6, m=10, noise=1.0)
    bad = frame_outliers(rng, dS, 0.6)

    def err(fit_J: np.ndarray) -> float:
        return float(np.mean(np.linalg.norm(fit_J - J, axis=(1, 2))))

    clean = err(irls(dQ, dS, "gm").J)
    start = err(irls(dQ, bad, "gm", init="ransac").J)
    assert start <= 2.0 * clean
    assert err(irls(dQ, dS, "gm", init="ransac").J) <= 1.1 * clean


def test_the_seed_rule_and_the_estimator() -> None:
    rng = np.random.default_rng(5)
    Q = rng.uniform(-1, 1, (400, 4))
    S = Q @ rng.normal(0, 100, (4, 8))
    with pytest.raises(ParameterError, match=r"^seed must be an integer >= 0"):
        irls(np.zeros((1, 5, 4)), np.zeros((1, 5, 8)), "gm", init="ransac", seed=-1)
    est = LocalJacobianEstimator(k=40, init="ransac", seed=9).fit(Q, S)
    fit = est.predict(Q[:5] + 0.01, S[:5])
    twin = LocalJacobianEstimator(**est.get_params()).fit(Q, S).predict(Q[:5] + 0.01, S[:5])
    np.testing.assert_array_equal(fit.J, twin.J)


def test_the_reference_loop_refuses_the_ransac_start() -> None:
    from tests.estimation.oracle import irls_loop
    from vmj.errors import VmjError

    with pytest.raises(VmjError, match="no ransac start"):
        irls_loop(np.zeros((1, 5, 4)), np.zeros((1, 5, 8)), "gm", init="ransac")


def test_the_ransac_start_feeds_both_backends_alike() -> None:
    rng = np.random.default_rng(12)
    dQ = rng.normal(size=(40, 60, 4)) * 0.05
    J = rng.normal(size=(40, 8, 4)) * 50
    dS = np.einsum("bmn,bkn->bkm", J, dQ) + rng.normal(0, 0.5, (40, 60, 8))
    dS = frame_outliers(rng, dS, 0.5)
    for weighting in ("pair", "marker"):
        a = irls(dQ, dS, "gm", init="ransac", backend="numpy", weighting=weighting, seed=4)
        b = irls(dQ, dS, "gm", init="ransac", backend="numba", weighting=weighting, seed=4)
        np.testing.assert_allclose(b.J, a.J, rtol=1e-9, atol=1e-9)
        np.testing.assert_array_equal(b.iterations, a.iterations)
        np.testing.assert_array_equal(b.status, a.status)


def test_the_consensus_refit_keeps_the_ransac_breakdown(monkeypatch: pytest.MonkeyPatch) -> None:
    """60 % of the memory's rows with one occluded marker: the ransac start's scale, from
    its best minimal subset, is wide there; the refit's cut must come from the IRLS fit's
    own residuals, or outliers enter the least-squares refit (it was then 2x worse than
    IRLS from the same start).  With the refit, ransac beats the centred start."""
    from vmj.data.outliers import KINDS, corrupt_fraction
    from vmj.estimation import irls as irls_module
    from vmj.estimation.metrics import frobenius_error
    from vmj.sim.babble import CollectOptions, collect
    from vmj.sim.scene import default_scene

    scene = default_scene()
    mem = collect(scene, CollectOptions(n=2000, seed=1, noise_px=1.0))
    qry = collect(scene, CollectOptions(n=20, seed=101, noise_px=1.0, reference="exact"))
    S = corrupt_fraction(
        mem["s"], mem["visible"], 0.6, KINDS["occlusion"], np.random.default_rng(8)
    ).s

    def err(init: str) -> float:
        est = LocalJacobianEstimator("irls-gm", k=200, init=init).fit(mem["q"], S)
        return float(np.mean(frobenius_error(est.predict(qry["q"], qry["s"]).J, qry["J"])))

    refit, centred = err("ransac"), err("centred")
    monkeypatch.setattr(irls_module, "_refit", lambda p, cfg, out: out)
    no_refit = err("ransac")
    assert refit < 0.95 * no_refit
    assert refit < 0.5 * centred


@pytest.mark.parametrize(
    ("noise", "n", "m"), [(0.5, 4, 16), (1.0, 3, 10), (2.0, 3, 6), (0.5, 7, 16), (1.0, 5, 12)]
)
def test_on_clean_data_the_ransac_start_is_as_good_and_as_quick_as_the_centred(
    noise: float, n: int, m: int
) -> None:
    """No outliers: IRLS from the ransac start is within 1.1x of the centred start's error
    and takes about its iterations (its scale is eq. 7 on the start's consensus set, not
    the minimal subset's tight one: that cost 1.17x and 14 iterations instead of 3)."""
    rng = np.random.default_rng(40 + n + m)
    dQ, dS, J = linear_stack(rng, b=20, k=200, n=n, m=m, noise=noise)
    centred, ransac = irls(dQ, dS, "gm"), irls(dQ, dS, "gm", init="ransac")

    def err(fit_J: np.ndarray) -> float:
        return float(np.mean(np.linalg.norm(fit_J - J, axis=(1, 2))))

    assert err(ransac.J) <= 1.1 * err(centred.J)
    assert np.median(ransac.iterations) <= np.median(centred.iterations) + 2


def test_on_noise_free_data_the_ransac_start_recovers_j_exactly() -> None:
    rng = np.random.default_rng(47)
    dQ, dS, J = linear_stack(rng, b=10, k=100, n=3, m=10, noise=0.0)
    fit = irls(dQ, dS, "gm", init="ransac")
    np.testing.assert_allclose(fit.J, J, rtol=0, atol=1e-8 * np.abs(J).max())
    assert fit.iterations.max() <= 3

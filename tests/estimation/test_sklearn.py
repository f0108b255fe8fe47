"""scikit-learn's conventions: its own checks, GridSearchCV over k, predict(X), score."""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

from vmj.errors import NotFittedError, VmjError
from vmj.estimation._sklearn import SCORE_NEIGHBOURS, held_out_loss
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.params import KCappedWarning
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene

sklearn = pytest.importorskip("sklearn", minversion="1.6")

DOC = Path(__file__).resolve().parents[2] / "docs" / "estimation.md"

#: the checks that contradict the (q, s) -> J contract by design (reasons in docs/estimation.md)
EXPECTED_FAILURES = {
    "check_fit_score_takes_y": "fit(Q, S) names the memory after the paper, not (X, y)",
    "check_non_transformer_estimators_n_iter": "max_iter bounds each predict's IRLS, not fit",
    "check_fit2d_1sample": "a memory of one pair breaks the k rule, which the error names",
}


@pytest.mark.slow  # about 10 s: scikit-learn's ~50 checks, each a fit and an IRLS predict
def test_check_estimator_fails_only_the_listed_checks() -> None:
    from sklearn.utils.estimator_checks import check_estimator

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # not a BaseEstimator subclass; skipped checks
        results = check_estimator(  # the defaults, as they are (k capped to small memories)
            LocalJacobianEstimator(), expected_failed_checks=EXPECTED_FAILURES, on_fail=None
        )
    failed = {r["check_name"] for r in results if r["status"] == "failed"}
    xfailed = {r["check_name"] for r in results if r["status"] == "xfail"}
    assert failed == set()
    assert xfailed == set(EXPECTED_FAILURES)  # each still fails: none listed for nothing
    assert len(results) > 40 and len(EXPECTED_FAILURES) <= 5


def test_a_memory_smaller_than_k_is_used_whole_with_one_warning(scene: Scene) -> None:
    Q, S = _memory(scene, 30, 8)
    q, s = _memory(scene, 5, 9)
    est = LocalJacobianEstimator()  # k = 200
    with pytest.warns(KCappedWarning, match=r"^k=200 is more than the 30 pairs of the memory"):
        est.fit(Q, S)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once, not at every predict
        J = est.predict(q, s).J
        est.partial_fit(q[:1], s[:1])
        est.predict(q, s)
    assert est.k == 200  # the parameter is never changed
    ref = LocalJacobianEstimator(k=30).fit(Q, S).predict(q, s).J
    np.testing.assert_array_equal(J, ref)


def test_a_standard_scaler_in_a_pipeline_gives_j_per_standardised_unit() -> None:
    """The documented rule: J_rad = J_z / scaler.scale_ (exact on affine data)."""
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    rng = np.random.default_rng(12)
    A, b = rng.normal(size=(6, 3)), rng.normal(size=6)
    Q = rng.uniform(-1.0, 1.0, size=(80, 3)) * np.array([0.1, 1.0, 3.0])
    S = Q @ A.T + b
    pipe = make_pipeline(StandardScaler(), LocalJacobianEstimator("lls", k=20)).fit(Q, S)
    scaler, est = pipe[0], pipe[-1]
    J_z = est.predict(scaler.transform(Q[:5]), S[:5]).J
    np.testing.assert_allclose(J_z / scaler.scale_, np.broadcast_to(A, J_z.shape), atol=1e-9)
    np.testing.assert_allclose(pipe.predict(Q[:5]), S[:5], atol=1e-9)  # predict(X): features


def test_the_expected_failures_are_documented() -> None:
    text = DOC.read_text()
    listed = set(re.findall(r"^\| `(check_\w+)` \|", text, flags=re.MULTILINE))
    assert listed == set(EXPECTED_FAILURES)


def _memory(scene: Scene, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = scene.region
    Q = np.random.default_rng(seed).uniform(lo, hi, size=(n, lo.size))
    return Q, geometric_features(scene, Q)[0]


def test_grid_search_over_k_runs_without_a_scorer(scene: Scene) -> None:
    from sklearn.model_selection import GridSearchCV, KFold, cross_val_score

    Q, S = _memory(scene, 600, 4)
    noisy = S + np.random.default_rng(5).normal(0.0, 1.0, S.shape)
    grid = GridSearchCV(LocalJacobianEstimator(), {"k": [10, 40, 160]}, cv=KFold(3))
    grid.fit(Q, noisy)
    scores = grid.cv_results_["mean_test_score"]
    assert np.all(scores < 0) and np.all(np.isfinite(scores))
    # with pixel noise, 10 neighbours fit the noise: a larger k scores better
    assert grid.best_params_["k"] in (40, 160) and scores[0] < max(scores)
    cv = cross_val_score(LocalJacobianEstimator(k=40), Q, noisy, cv=KFold(3))
    np.testing.assert_allclose(cv.mean(), scores[1], rtol=1e-12)


def test_affine_data_is_recovered_exactly() -> None:
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 3))
    b = rng.normal(size=6)
    Q = rng.uniform(-1, 1, size=(200, 3))
    S = Q @ A.T + b
    est = LocalJacobianEstimator(k=20).fit(Q, S)
    q = rng.uniform(-0.5, 0.5, size=(15, 3))
    np.testing.assert_allclose(est.predict(q), q @ A.T + b, atol=1e-9)
    assert est.score(q, q @ A.T + b) == pytest.approx(0.0, abs=1e-9)
    assert est.n_features_in_ == 3
    one = LocalJacobianEstimator("lls", k=20).fit(Q, S[:, 0])  # a 1-D target
    assert one.predict(q).shape == (15,)


def test_score_is_minus_the_held_out_loss_computed_by_hand() -> None:
    rng = np.random.default_rng(1)
    Q = rng.uniform(-1, 1, size=(100, 2))
    S = np.column_stack([np.sin(Q[:, 0]), Q[:, 1] ** 2])
    est = LocalJacobianEstimator("lls", k=10).fit(Q[:80], S[:80])
    Qt, St = Q[80:], S[80:]
    J = est.predict(Qt, St).J
    by_hand = []
    for v in range(20):
        d = np.linalg.norm(Qt - Qt[v], axis=1)
        d[v] = np.inf
        near = np.argsort(d, kind="stable")[:SCORE_NEIGHBOURS]
        r = [
            np.linalg.norm((St[a] - St[b]) - J[v] @ (Qt[a] - Qt[b])) / np.linalg.norm(Qt[a] - Qt[b])
            for i, a in enumerate(near)
            for b in near[i + 1 :]
        ]
        by_hand.append(np.median(r))
    assert held_out_loss(J, Qt, St) == pytest.approx(np.mean(by_hand), rel=1e-12)
    assert est.score(Qt, St) == pytest.approx(-np.mean(by_hand), rel=1e-12)


def test_the_loss_is_a_wrong_js_error_per_radian_despite_a_mistracked_pair() -> None:
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 3))
    Q = rng.uniform(-1, 1, size=(60, 3))
    S = Q @ A.T
    U = np.linalg.qr(rng.normal(size=(6, 3)))[0]  # orthonormal columns: ||U dq|| = ||dq||
    wrong = np.broadcast_to(A + 0.25 * U, (60, 6, 3))
    # every difference, near or far, is off by 0.25 px per radian of its joint step
    assert held_out_loss(wrong, Q, S) == pytest.approx(0.25, rel=1e-12)
    bad = S.copy()
    bad[7, 0] += 100.0  # one mistracked pair spoils 4 of each neighbour's 10 differences
    assert held_out_loss(wrong, Q, bad) == pytest.approx(0.25, rel=1e-12)
    assert held_out_loss(np.broadcast_to(A, (60, 6, 3)), Q, bad) == pytest.approx(0, abs=1e-12)
    twin = np.vstack([Q, Q[:1]])  # two pairs at the same joints: no direction, left out
    assert held_out_loss(
        np.broadcast_to(A + 0.25 * U, (61, 6, 3)), twin, twin @ A.T
    ) == pytest.approx(0.25, rel=1e-12)


def test_not_fitted_is_both_errors() -> None:
    from sklearn.exceptions import NotFittedError as SklearnNotFitted

    est = LocalJacobianEstimator()
    with pytest.raises(NotFittedError) as info:
        est.predict(np.zeros((1, 2)))
    assert isinstance(info.value, SklearnNotFitted) and isinstance(info.value, VmjError)
    assert not hasattr(est, "memory_size_")
    with pytest.raises(VmjError, match="X has 1 features, but LocalJacobianEstimator is expecting"):
        LocalJacobianEstimator(k=3).fit(
            np.zeros((5, 2)) + np.arange(5)[:, None], np.zeros((5, 2))
        ).predict(np.zeros((2, 1)))

"""The one-query path (vmj.estimation.one.predict_one) is predict's answer, field for field."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from vmj.errors import VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.one import predict_one
from vmj.estimation.result import Fit


def _same(a: Fit, b: Fit) -> None:
    for f in dataclasses.fields(Fit):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if x is None or y is None:
            assert x is None and y is None, f.name
            continue
        assert (x.dtype, x.shape) == (y.dtype, y.shape), f.name
        assert np.array_equal(x, y, equal_nan=True), f.name


def _memory(P: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-1.0, 1.0, (P, 7))
    A = rng.normal(size=(16, 7))
    S = Q @ A.T + 0.01 * rng.normal(size=(P, 16))
    S[rng.random(P) < 0.2] += 40.0  # mistracked pairs
    Q[5], S[5] = Q[7], S[7]  # two rows at the same joints: a tie, ranked by row
    return Q, S, A


def test_one_query_is_predict_with_the_tree_the_buffer_and_warm_starts() -> None:
    Q, S, A = _memory(5000)  # a k-d tree (more rows than an exhaustive search takes)
    est = LocalJacobianEstimator("irls-gm", k=40, backend="numba").fit(Q, S)
    rng = np.random.default_rng(1)
    J0 = None
    for t in range(24):
        q = Q[7].copy() if t == 0 else rng.uniform(-1.0, 1.0, 7)  # a query at a stored row
        s = q @ A.T
        full = est.predict(q[None], s[None], J0=None if J0 is None else J0[None])
        _same(predict_one(est, q, s, J0), full)
        J0 = full.J[0] if t % 3 else None
        est.partial_fit(q[None], s[None])  # the buffer's rows are candidates too
    assert est.index_.size > est.index_.n_tree and est._kept["one"][1] is not None


def test_estimators_off_the_path_and_changed_parameters_take_predicts_answer() -> None:
    Q, S, A = _memory(600)  # an exhaustive search
    q = np.full(7, 0.1)
    s = q @ A.T
    for params in ({"method": "lls"}, {"exclude_self": True}, {"backend": "numpy"}):
        est = LocalJacobianEstimator(**{"k": 30, "backend": "numba", **params}).fit(Q, S)  # type: ignore[arg-type]
        _same(predict_one(est, q, s), est.predict(q[None], s[None]))
        assert est._kept["one"][1] is None  # off the path: predict itself
    est = LocalJacobianEstimator("irls-huber", k=30, backend="numba").fit(Q, S)
    _same(predict_one(est, q, s), est.predict(q[None], s[None]))
    est.max_iter = 1  # set directly (scikit-learn's way): the plan follows
    one = predict_one(est, q, s)
    assert int(one.iterations[0]) == 1
    _same(
        one,
        LocalJacobianEstimator("irls-huber", k=30, backend="numba", max_iter=1)
        .fit(Q, S)
        .predict(q[None], s[None]),
    )
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        small = LocalJacobianEstimator("irls-gm", k=50, backend="numba").fit(Q[:20], S[:20])
        _same(predict_one(small, q, s), small.predict(q[None], s[None]))  # k capped to 20
    assert any("more than the 20 pairs" in str(w.message) for w in caught)


def test_a_bad_warm_start_is_predicts_error() -> None:
    Q, S, A = _memory(600)
    est = LocalJacobianEstimator("irls-gm", k=30, backend="numba").fit(Q, S)
    q = np.zeros(7)
    bad = np.zeros((16, 7))
    bad[3, 2] = np.nan
    with pytest.raises(VmjError, match="J0 contains NaN or infinite entries"):
        predict_one(est, q, q @ A.T, bad)
    with pytest.raises(VmjError, match=r"J0 must be \(1, 16, 7\), got \(1, 7, 16\)"):
        predict_one(est, q, q @ A.T, np.zeros((7, 16)))
    with pytest.raises(VmjError, match="s_c contains NaN or infinite values"):
        predict_one(est, q, np.full(16, np.inf))

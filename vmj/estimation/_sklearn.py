"""scikit-learn's conventions for :class:`~vmj.estimation.estimator.LocalJacobianEstimator`,
with scikit-learn optional (imported only when it is already loaded, or asked for).

- :func:`as_rows`: the one check of input arrays (sparse, complex, non-numeric refused).
- :func:`not_fitted`: the error of an estimator used before ``fit``: a
  :class:`vmj.errors.NotFittedError` (a ``VmjError`` and an ``AttributeError``, as
  scikit-learn's), and also scikit-learn's own ``NotFittedError`` when scikit-learn is
  loaded (so its checks, ``check_is_fitted`` and user code catching either see it).
- :func:`capped_k`: a memory smaller than ``k`` is used whole (``min(k, P)``
  neighbours, ``k`` itself unchanged), with one :class:`KCappedWarning` per estimator.
- :func:`tags`: ``__sklearn_tags__`` (a multi-output regressor: ``X = Q``, ``y = S``).
- :func:`predict_features`: ``predict(X)``, the features the local linear model predicts.
- :func:`score` and :func:`held_out_loss`: the score, a held-out feature-difference
  prediction error per radian: for each held-out pair ``v``, the Jacobian at
  ``(q_v, s_v)`` from the memory predicts the differences between ``v``'s
  ``SCORE_NEIGHBOURS`` nearest other held-out pairs, ``r = (s_a - s_b) - J_v (q_a - q_b)``;
  the median of ``||r|| / ||q_a - q_b||`` per ``v``, averaged.  The nearest pairs, and
  the error per radian rather than per pair, shrink the share in the loss of the
  curvature between far pairs, which favours the smoother, larger K (with 8 neighbours
  and the error per pair, the exact J scored worse than many estimates); ``v``'s own
  features stay out of its differences (the linear model's J is anchored on them, so
  differences from them would not be held out); one mistracked pair among the
  neighbours spoils 4 of the 10 differences, under the median.
"""

from __future__ import annotations

import sys
import warnings
from typing import Any

import numpy as np

from vmj._types import Array, IntArray
from vmj.errors import NotFittedError, VmjError
from vmj.estimation.neighbours import GrowingIndex
from vmj.estimation.params import KCappedWarning

__all__ = [
    "SCORE_NEIGHBOURS",
    "InputTypeError",
    "KCappedWarning",
    "as_rows",
    "capped_k",
    "check_queries",
    "check_width",
    "held_out_loss",
    "neighbour_pairs",
    "not_fitted",
    "predict_features",
    "score",
    "tags",
]

#: nearest other held-out pairs whose differences a held-out pair's Jacobian predicts
#: (5: one mistracked pair among them spoils 4 of their 10 differences, under the median)
SCORE_NEIGHBOURS = 5


def capped_k(est: Any, n_rows: int | None) -> int:
    """The ``k`` of ``est`` against a memory of ``n_rows`` pairs: ``min(k, n_rows)`` (an
    empty or still unknown memory keeps ``k``), warned once per estimator."""
    k = int(est.k)
    if not n_rows or k <= n_rows:
        return k
    if getattr(est, "_k_capped", None) is None:
        warnings.warn(
            f"k={k} is more than the {n_rows} pairs of the memory: every pair is a neighbour "
            "(k is min(k, memory size) while the memory is smaller)",
            KCappedWarning,
            stacklevel=4,
        )
        est._k_capped = n_rows
    return n_rows


class InputTypeError(VmjError, TypeError):
    """An array that is not numbers (also a ``TypeError``, Python's and NumPy's way)."""


def as_rows(a: Any, what: str, width: int | None = None) -> Array:
    """``a`` as finite float64 rows ``(B, width)`` (one 1-D row of ``width`` allowed); a
    sparse, complex or non-numeric array is refused with scikit-learn's words."""
    fast = type(a) is np.ndarray and a.dtype == np.float64 and a.ndim == 2  # rows already
    arr = a if fast else _as_float_array(a, what)
    if arr.ndim == 1 and width is not None and arr.shape[0] == width:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise VmjError(f"{what} must be a 2-D array of rows, got shape {arr.shape}.")
    if width is not None and arr.shape[1] != width:
        raise VmjError(f"{what} has {arr.shape[1]} columns but the memory has {width}.")
    if not np.isfinite(arr).all():
        raise VmjError(f"{what} contains NaN or infinite values.")
    return arr


def _as_float_array(a: Any, what: str) -> Array:
    """``a`` as a float64 array; a sparse, complex or non-numeric one refused."""
    if hasattr(a, "toarray") and hasattr(a, "nnz"):  # a scipy.sparse matrix or array
        raise VmjError(f"{what}: sparse input is not supported; pass a dense array.")
    try:
        arr = np.asarray(a)
        if arr.dtype.kind == "c":
            raise VmjError(f"{what}: Complex data not supported (expected real numbers).")
        out: Array = np.asarray(arr, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, VmjError):
            raise
        raise InputTypeError(f"{what} must be a numeric array ({exc}).") from None
    return out


_BOTH: list[type[NotFittedError]] = []


def not_fitted(message: str) -> NotFittedError:
    """The not-fitted error: scikit-learn's too when scikit-learn is loaded."""
    if "sklearn" not in sys.modules:
        return NotFittedError(message)
    if not _BOTH:
        from sklearn.exceptions import NotFittedError as SklearnNotFitted

        _BOTH.append(type("NotFittedError", (NotFittedError, SklearnNotFitted), {}))
    return _BOTH[0](message)


def tags(estimator: Any) -> Any:
    """scikit-learn's ``Tags`` of the estimator: a regressor of ``y = S`` (one or more
    features) on ``X = Q``; NaN refused (a lost marker is a 0 with its visibility)."""
    from sklearn.utils import InputTags, RegressorTags, Tags, TargetTags

    return Tags(
        estimator_type="regressor",
        target_tags=TargetTags(required=True, multi_output=True, single_output=True),
        # the score is a negated pixel error, not an R^2: the checks' R^2 floors do not apply
        regressor_tags=RegressorTags(poor_score=True),
        input_tags=InputTags(allow_nan=False),
    )


def neighbour_pairs(Q: Array, n: int) -> tuple[IntArray, IntArray]:
    """For each row of ``Q`` its ``n`` nearest other rows ``(P, n)`` (ties by index), and
    the pairs ``(a, b)`` of positions among them (``a < b``)."""
    index = GrowingIndex(Q.shape[1])
    index.extend(Q)
    idx, _ = index.knn(Q, n + 1)
    rows = np.arange(Q.shape[0])
    is_self = idx == rows[:, None]
    drop = np.where(is_self.any(axis=1), is_self.argmax(axis=1), n)
    keep = np.ones(idx.shape, dtype=bool)
    keep[rows, drop] = False
    a, b = np.triu_indices(n, 1)
    near: IntArray = idx[keep].reshape(Q.shape[0], n)
    return near, np.stack([a, b]).astype(np.int64)


def held_out_loss(J: Array, Q: Array, S: Array) -> float:
    """The held-out loss (px/rad) of the Jacobians ``J`` ``(P, M, N)`` at the pairs ``(Q, S)``.

    Per pair ``v``: the median over the differences ``a < b`` of its nearest other pairs
    of ``||(s_a - s_b) - J_v (q_a - q_b)|| / ||q_a - q_b||``; the mean over the pairs.  Two
    pairs at the same joints carry no direction and are left out.  Needs at least 3 pairs
    (two others to form one difference).
    """
    P = Q.shape[0]
    if P < 3:
        raise VmjError(f"scoring needs at least 3 held-out pairs, got {P}")
    idx, (a, b) = neighbour_pairs(Q, min(SCORE_NEIGHBOURS, P - 1))
    dq = Q[idx[:, a]] - Q[idx[:, b]]  # (P, pairs, N)
    ds = S[idx[:, a]] - S[idx[:, b]]  # (P, pairs, M)
    step = np.linalg.norm(dq, axis=2)
    r = np.linalg.norm(ds - np.einsum("vmn,vpn->vpm", J, dq), axis=2)
    per_rad = np.where(step > 0, r / np.where(step > 0, step, 1.0), np.nan)
    has = ~np.all(np.isnan(per_rad), axis=1)
    per_point = np.full(P, np.nan)
    per_point[has] = np.nanmedian(per_rad[has], axis=1)
    finite = per_point[np.isfinite(per_point)]
    return float(finite.mean()) if finite.size else float("inf")


def check_width(est: Any, X: Any) -> None:
    """Rows of ``X`` as wide as the memory's joints (scikit-learn's message)."""
    width = np.shape(X)[-1]
    if width != est.n_joints_:
        raise VmjError(
            f"X has {width} features, but {type(est).__name__} is expecting "
            f"{est.n_joints_} features as input."
        )


def check_queries(est: Any, X: Any) -> Array:
    """Query rows ``X`` ``(B, N)`` of a fitted estimator, checked (scikit-learn's messages)."""
    est._check_fitted()
    X = X if hasattr(X, "toarray") else np.asarray(X)
    if np.ndim(X) != 2:
        raise VmjError(
            f"Expected a 2-D array of query rows, got {np.ndim(X)}-D: Reshape your data "
            "(one row a query: X.reshape(1, -1) for one)."
        )
    check_width(est, X)
    rows: Array = as_rows(X, "X", est.n_joints_)
    return rows


def predict_features(est: Any, q_c: Array) -> Array:
    """The features at ``q_c`` ``(B, N)`` that ``est``'s local linear model predicts.

    The Jacobian is estimated at the nearest memory pair ``(q_n, s_n)``; each of the
    ``k`` neighbours of ``q_c`` predicts ``s_i + J (q_c - q_i)``, and the prediction is
    their median (an outlier pair among them does not move it).  ``(B, M)``, or ``(B,)``
    after a fit on a 1-D ``S``.
    """
    q_c = check_queries(est, q_c)
    est._check_params(est.n_joints_, est.index_.size, est.n_features_)
    idx, valid = est._neighbours(q_c, est._knn_config(q_c.shape[0]))
    nearest, _ = est.index_.knn(q_c, 1)
    Q, S = est.index_.data, est.memory_s_
    a = nearest[:, 0]
    J = est.predict(Q[a], S[a]).J
    safe = np.where(valid, idx, a[:, None])  # an empty radius ball: the nearest pair
    pred = S[safe] + np.einsum("bmn,bkn->bkm", J, q_c[:, None, :] - Q[safe])
    pred[~(valid | ~valid.any(axis=1, keepdims=True))] = np.nan
    out: Array = np.nanmedian(pred, axis=1) if pred.shape[1] else S[a]
    return out[:, 0] if getattr(est, "_s_1d", False) else out


def score(est: Any, X: Array, y: Array) -> float:
    """Minus :func:`held_out_loss` of ``est``'s Jacobians at the pairs ``(X = Q, y = S)``.

    The Jacobian at each pair is estimated from the memory and predicts the differences
    between that pair's nearest other pairs of ``(X, y)``, the error per radian of their
    joint step (px/rad; greater is better); the memory should not hold them.
    """
    Q = check_queries(est, X)
    S = np.asarray(y, dtype=np.float64)
    S = as_rows(S[:, None] if S.ndim == 1 else S, "y", est.n_features_)
    if S.shape[0] != Q.shape[0]:
        raise VmjError(f"X has {Q.shape[0]} rows but y has {S.shape[0]}.")
    return -held_out_loss(est.predict(Q, S).J, Q, S)

"""The compiled candidate search of small k-nearest searches (numba, ``cache=True``).

For every query, the rows of a small memory whose squared distance is at most the
``kk``-th smallest (times ``1 + SEARCH_SLACK``, so that near-ties at the boundary are all
kept), in increasing row order.  The caller ranks them the one canonical way
(:mod:`vmj.estimation.neighbours`), so the neighbours are exactly an exhaustive numpy
search's.  Used by the compiled backend only; imported when first used.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from vmj._types import Array
from vmj.estimation.result import SEARCH_SLACK

__all__ = ["candidates"]


@njit(cache=True, inline="always")
def _d2(pts: Array, q_c: Array, b: int, p: int) -> float:  # pragma: no cover - compiled
    acc = 0.0
    for n in range(pts.shape[1]):
        diff = q_c[b, n] - pts[p, n]
        acc += diff * diff
    return acc


@njit(cache=True)
def _select(a: Array, j: int) -> float:  # pragma: no cover - compiled
    """The ``j``-th smallest (0-based) of ``a``, by an in-place quickselect (Hoare
    partition, median-of-three pivot); ``a`` is reordered."""
    lo, hi = 0, a.shape[0] - 1
    while lo < hi:
        mid = (lo + hi) // 2
        x, y, z = a[lo], a[mid], a[hi]
        pivot = max(min(x, y), min(max(x, y), z))
        i, k = lo, hi
        while i <= k:
            while a[i] < pivot:
                i += 1
            while a[k] > pivot:
                k -= 1
            if i <= k:
                a[i], a[k] = a[k], a[i]
                i += 1
                k -= 1
        if j <= k:
            hi = k
        elif j >= i:
            lo = i
        else:
            break
    out: float = a[j]
    return out


@njit(cache=True, parallel=True)
def _thresholds(
    pts: Array, q_c: Array, kk: int, thr: Array, count: NDArray[np.int64]
) -> None:  # pragma: no cover - compiled
    P = pts.shape[0]
    for b in prange(q_c.shape[0]):
        d2 = np.empty(P)
        for p in range(P):
            d2[p] = _d2(pts, q_c, b, p)
        t = _select(d2, kk - 1)  # reorders d2: the counting below needs only its values
        t = t + SEARCH_SLACK * t
        c = 0
        for p in range(P):
            if d2[p] <= t:
                c += 1
        thr[b] = t
        count[b] = c


@njit(cache=True, parallel=True)
def _collect(
    pts: Array, q_c: Array, thr: Array, out: NDArray[np.int64]
) -> None:  # pragma: no cover
    for b in prange(q_c.shape[0]):
        j = 0
        for p in range(pts.shape[0]):
            if _d2(pts, q_c, b, p) <= thr[b]:
                out[b, j] = p
                j += 1


def candidates(pts: Array, q_c: Array, kk: int) -> NDArray[np.int64]:
    """``(B, W)`` candidate rows (ascending, padded with -1), ``W >= kk``, holding the
    ``kk`` nearest rows of every query and every row tied with the ``kk``-th."""
    pts = np.ascontiguousarray(pts, dtype=np.float64)
    q_c = np.ascontiguousarray(q_c, dtype=np.float64)
    B = q_c.shape[0]
    thr = np.empty(B)
    count = np.empty(B, dtype=np.int64)
    _thresholds(pts, q_c, int(kk), thr, count)
    out = np.full((B, int(count.max(initial=kk))), -1, dtype=np.int64)
    _collect(pts, q_c, thr, out)
    return out

"""The compiled one-query path (numba, ``cache=True``): a servo frame's estimate in one call.

One query's k nearest neighbours chosen from its candidates (the canonical distances
computed in numpy by :mod:`vmj.estimation.neighbours`: ranked by distance, then row, as
``np.lexsort``), then :func:`vmj.estimation._kernel.query` on them (the batch kernel's
own body: the same bits), then :func:`vmj.estimation.result.finish`'s flags, status
and inliers of one solved query.  Used by :mod:`vmj.estimation.one` only; imported
when first used.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

from vmj._types import Array
from vmj.estimation._kernel import MemArgs, OutArgs, StartArgs, query
from vmj.estimation._kernel_block import Cfg
from vmj.estimation.result import (
    F_ILL_CONDITIONED,
    F_NON_FINITE,
    F_RANK_DEFICIENT,
    F_TOO_FEW,
    PRECEDENCE,
)

__all__ = ["PRECEDENCE_CODES", "estimate"]

#: the statuses in :data:`~vmj.estimation.result.PRECEDENCE`'s order, as the kernel's ints
PRECEDENCE_CODES = np.array([int(s) for s in PRECEDENCE], dtype=np.int64)


@njit(cache=True)
def _nearest(cand: NDArray[np.int64], dist: Array, k: int, idx: NDArray[np.int64]) -> None:
    """The ``k`` candidates of smallest ``(dist, cand)``, in that order, into ``idx``
    ``(1, k)`` (``np.lexsort((cand, dist))[:k]``: ties of distance by row)."""
    order = np.argsort(dist)
    C = order.shape[0]
    i = 0
    while i < k:
        j = i + 1
        while j < C and dist[order[j]] == dist[order[i]]:
            j += 1
        for a in range(i + 1, j):  # a run of equal distances: by row (insertion sort)
            x = order[a]
            b = a - 1
            while b >= i and cand[order[b]] > cand[x]:
                order[b + 1] = order[b]
                b -= 1
            order[b + 1] = x
        i = j
    for j in range(k):
        idx[0, j] = cand[order[j]]


@njit(cache=True)
def estimate(
    cand: NDArray[np.int64],
    dist: Array,
    mem: MemArgs,
    start: StartArgs,
    cfg: Cfg,
    out: OutArgs,
    finish: tuple[float, float, NDArray[np.int64]],
) -> tuple[int, int, int]:  # pragma: no cover - compiled
    """One query: its neighbours (into ``mem``'s ``idx`` ``(1, K)``), the IRLS loop (into
    ``out``, one block: pair weighting), and ``(flags, status, n_inliers)`` as
    :func:`~vmj.estimation.result.finish` has them; ``status`` -1 when the query was not
    solved (a non-finite difference), which the caller hands to the batch path."""
    idx = mem[4]
    K = idx.shape[1]
    _nearest(cand, dist, K, idx)
    valid = np.ones((1, K), dtype=np.bool_)
    e1 = np.zeros((1, 1, 1))
    query((e1, e1, valid, np.zeros(1, dtype=np.bool_)), mem, True, start, cfg, out, 0)
    J_out, flags_out, cond_out, rank_out, w_out = out[0], out[3], out[5], out[6], out[7]
    N = J_out.shape[2]
    flags = flags_out[0, 0]
    if flags & (F_NON_FINITE | F_TOO_FEW):
        return flags, -1, 0
    if rank_out[0, 0] < N:
        flags |= F_RANK_DEFICIENT
    elif rank_out[0, 0] == N and cond_out[0, 0] > finish[1]:
        flags |= F_ILL_CONDITIONED
    status = 0
    for code in finish[2]:
        if flags & (1 << code):
            status = code
            break
    n_in = 0
    for j in range(K):
        if w_out[0, 0, j] >= finish[0]:
            n_in += 1
    return flags, status, n_in

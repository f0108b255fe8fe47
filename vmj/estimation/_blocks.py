"""Marker and feature weighting: each block of rows of J is its own IRLS problem.

With ``weighting="marker"`` a block is one marker's two rows ``(u, v)`` of J (``d = 2``,
``L = M / 2`` blocks), with ``"feature"`` one row (``d = 1``, ``L = M``).  A block's
rows solve their own weighted least squares with one weight per (neighbour, block),
from the norm of that block's residual; its scale (eq. 7) and initial weights (eq. 8)
are those of the paper computed on that block's ``ds``; it stops by the paper's rule
on its own rows.  So block ``l`` of query ``b`` is exactly the pair-weighted problem on
the columns of that block, and the blocks of a chunk of queries run as ``B * L`` such
problems through the same kernels (numpy or numba), ``dQ`` repeated per block.

:func:`merge` turns the per-block results into one :class:`~vmj.estimation.result.Fit`
per query: a block with fewer than :func:`min_inliers` ``= 2 N`` effective inliers
(``n_inliers``, the neighbours with weight at least ``norm.inlier_weight()``) is not
estimated: its rows of J are NaN, ``rows_ok`` is False there and the query gets
``ROWS_UNESTIMATED``.  Why ``2 N`` and not ``N + 1``: any ``N`` neighbours are fitted
exactly by some J, so a block whose few good neighbours are joined by a few corrupted
ones fitted exactly (a marker lost in all but 3 of 50 neighbours, N = 4) still shows
``N + 1`` small residuals; ``2 N`` asks for ``N`` inliers beyond an exact fit.
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.estimation.result import F_ROWS_UNESTIMATED, Fit, status_from_flags

__all__ = ["block_width", "merge", "min_inliers", "split"]


def min_inliers(n_joints: int) -> int:
    """Effective inliers a block needs to be estimated: ``2 N``."""
    return 2 * n_joints


def block_width(weighting: str, n_features: int) -> int:
    """Rows of J per block: ``M`` (pair), 2 (marker), 1 (feature)."""
    return {"pair": n_features, "marker": 2, "feature": 1}[weighting]


def split(
    dQ: Array, dS: Array, valid: BoolArray, skip: BoolArray, J0: Array | None, d: int
) -> tuple[Array, Array, BoolArray, BoolArray, Array | None]:
    """The ``B * L`` block problems (block ``l`` of query ``b`` at ``b * L + l``)."""
    B, K, N = dQ.shape
    M = dS.shape[2]
    L = M // d
    bQ = np.repeat(dQ, L, axis=0)
    bS = np.ascontiguousarray(np.swapaxes(dS.reshape(B, K, L, d), 1, 2).reshape(B * L, K, d))
    bJ0 = None if J0 is None else np.ascontiguousarray(J0.reshape(B * L, d, N))
    return bQ, bS, np.repeat(valid, L, axis=0), np.repeat(skip, L), bJ0


def merge(fb: Fit, B: int, L: int, d: int, flags0: IntArray, skip: BoolArray) -> Fit:
    """One :class:`Fit` per query from the :class:`Fit` of its ``L`` blocks (module doc)."""
    N = fb.J.shape[2]
    M = L * d
    n_in = fb.n_inliers.reshape(B, L)
    ok = ~skip[:, None] & (n_in >= min_inliers(N))
    rows_ok = np.repeat(ok, d, axis=1)
    J = fb.J.reshape(B, M, N).copy()
    J[~rows_ok] = np.nan
    bflags = np.where(ok, fb.flags.reshape(B, L), 0)
    flags = flags0 | np.bitwise_or.reduce(bflags, axis=1, initial=0)
    flags[~skip & ~ok.all(axis=1)] |= F_ROWS_UNESTIMATED
    any_ok = ok.any(axis=1)
    n_ok = np.maximum(ok.sum(axis=1), 1)
    K = fb.weights.shape[1]
    w = np.where(ok[..., None], fb.weights.reshape(B, L, K), 0.0).sum(axis=1) / n_ok[:, None]
    cond = np.where(ok, fb.cond.reshape(B, L), -np.inf).max(axis=1, initial=-np.inf)
    rank = np.where(ok, fb.rank.reshape(B, L), N).min(axis=1, initial=N)
    n_inliers = np.where(ok, n_in, np.iinfo(np.int64).max).min(axis=1)
    return Fit(
        J=J,
        iterations=fb.iterations.reshape(B, L).max(axis=1, initial=0).astype(np.int64),
        converged=np.asarray(
            any_ok & np.where(ok, fb.converged.reshape(B, L), True).all(axis=1), dtype=bool
        ),
        status=status_from_flags(flags),
        sigma=np.median(fb.sigma.reshape(B, L), axis=1) if L else np.full(B, np.nan),
        n_inliers=np.where(any_ok, n_inliers, 0).astype(np.int64),
        cond=np.where(any_ok, cond, np.nan),
        weights=w,
        flags=flags.astype(np.int64),
        rank=np.where(any_ok, rank, 0).astype(np.int64),
        rows_ok=rows_ok,
    )

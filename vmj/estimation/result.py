"""What an estimation returns: :class:`Fit`, the :class:`Status` codes, the eq. (7)/(8) constants.

Shared by the numpy loop (:mod:`vmj.estimation._loop`), the compiled kernel
(:mod:`vmj.estimation._kernel`), LLS and the ransac start.  :func:`finish` turns the
per-problem outputs of either loop (a :class:`~vmj.estimation.config.LoopOut`) into a
:class:`Fit`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray, IntArray

__all__ = [
    "COND_LIMIT",
    "F_ALL_WEIGHTS_ZERO",
    "F_ILL_CONDITIONED",
    "F_INIT_DEGENERATE",
    "F_NON_FINITE",
    "F_RANK_DEFICIENT",
    "F_ROWS_UNESTIMATED",
    "F_TOO_FEW",
    "F_ZERO_SCALE",
    "INIT_CUTOFF",
    "MAD_CONSTANT",
    "MEANAD_CONSTANT",
    "PRECEDENCE",
    "RCOND",
    "SCALE_REL_TINY",
    "SEARCH_SLACK",
    "STATUS_NAMES",
    "TINY",
    "Fit",
    "LoopOut",
    "Status",
    "concat_fits",
    "finish",
    "stack_flags",
    "status_from_flags",
]

#: B in eq. (7): 1 / Phi^-1(3/4)
MAD_CONSTANT = 1.4826
#: sqrt(pi / 2): makes the mean absolute deviation consistent for the normal (ZERO_SCALE fallback)
MEANAD_CONSTANT = 1.2533
#: the 2.5 sigma cut of eq. (8)
INIT_CUTOFF = 2.5
#: relative singular-value cutoff of the pseudo-inverse (on sqrt(W) dQ, like lstsq's rcond)
RCOND = 1e-7
#: condition number of sqrt(W) dQ above which a solved query is flagged ILL_CONDITIONED
COND_LIMIT = 1e4
#: a scale at or below this fraction of the largest valid x_k counts as zero
SCALE_REL_TINY = 1e-12
#: relative slack of an exhaustive neighbour search's distance threshold: every row within
#: rounding of the ``kk``-th smallest distance is a candidate, so that ties at the boundary
#: are all ranked the canonical way (by index), by the numpy and the compiled search alike
SEARCH_SLACK = 1e-9
#: the floor of ``||J_t||_F`` in the relative stopping rule
TINY = float(np.finfo(np.float64).tiny)


class Status(IntEnum):
    """Per-query outcome (``Fit.status``).  Non-convergence is ``Fit.converged``, not a status."""

    OK = 0
    #: the final weighted dQ has rank < N: J is the minimum-norm solution
    RANK_DEFICIENT = 1
    #: full rank but cond(sqrt(W) dQ) > cond_limit: solved, but J is unreliable
    ILL_CONDITIONED = 2
    #: the MAD scale was 0 (more than half the ||ds_k|| equal): a fallback scale was used
    ZERO_SCALE = 3
    #: the initial weights kept fewer than N neighbours: restarted from all-ones weights
    INIT_DEGENERATE = 4
    #: an iteration gave every neighbour weight 0: the previous J is kept, iteration stopped
    ALL_WEIGHTS_ZERO = 5
    #: fewer than N valid neighbours: J is NaN, no iteration
    TOO_FEW_NEIGHBOURS = 6
    #: a valid neighbour has a NaN/inf difference: J is NaN, no iteration
    NON_FINITE = 7
    #: marker/feature weighting: a block (a marker's or a feature's rows of J) has fewer
    #: than 2 N effective inliers; those rows are NaN and ``Fit.rows_ok`` is False there
    ROWS_UNESTIMATED = 8


STATUS_NAMES: dict[int, str] = {int(s): s.name.lower() for s in Status}

#: when several conditions hold, ``status`` is the first of these (all are in ``flags``)
PRECEDENCE: tuple[Status, ...] = (
    Status.NON_FINITE,
    Status.TOO_FEW_NEIGHBOURS,
    Status.ROWS_UNESTIMATED,
    Status.ALL_WEIGHTS_ZERO,
    Status.RANK_DEFICIENT,
    Status.ILL_CONDITIONED,
    Status.ZERO_SCALE,
    Status.INIT_DEGENERATE,
)

# bit masks of Fit.flags (the kernels set the first five themselves)
F_ZERO_SCALE = 1 << int(Status.ZERO_SCALE)
F_INIT_DEGENERATE = 1 << int(Status.INIT_DEGENERATE)
F_ALL_WEIGHTS_ZERO = 1 << int(Status.ALL_WEIGHTS_ZERO)
F_TOO_FEW = 1 << int(Status.TOO_FEW_NEIGHBOURS)
F_NON_FINITE = 1 << int(Status.NON_FINITE)
F_RANK_DEFICIENT = 1 << int(Status.RANK_DEFICIENT)
F_ILL_CONDITIONED = 1 << int(Status.ILL_CONDITIONED)
F_ROWS_UNESTIMATED = 1 << int(Status.ROWS_UNESTIMATED)


class LoopOut(NamedTuple):
    """A loop's outputs per block: ``J`` ``(B, M, N)``; ``(B, L)`` iterations, converged,
    flags, sigma, cond, rank; ``weights`` ``(B, L, K)`` of the last solve."""

    J: Array
    iterations: IntArray
    converged: BoolArray
    flags: IntArray
    sigma: Array
    cond: Array
    rank: IntArray
    weights: Array


@dataclass
class Fit:
    """Per-query results of :func:`~vmj.estimation.irls.lls` / :func:`~vmj.estimation.irls.irls`.

    ``weights`` are the weights of the last weighted least-squares solve (the
    ``W`` for which ``J`` is the solution); ``cond`` is the condition number of
    ``sqrt(W) dQ`` of that solve (``inf`` when rank deficient); ``n_inliers`` counts
    valid neighbours with ``weights >= norm.inlier_weight()`` (``0.5 * weights(0)``).
    ``flags`` has bit ``1 << code`` set for every :class:`Status` condition met;
    ``status`` is the most severe one (:data:`PRECEDENCE`).  ``neighbours`` holds the
    memory indices used (-1 where padded) when an estimator filled it.

    ``rows_ok`` ``(B, M)`` is set by the marker and feature weightings: False where a
    row of J could not be estimated (its block had fewer than 2 N effective inliers,
    or the whole query was skipped); those rows of ``J`` are NaN.  It is ``None`` for
    pair weighting and LLS, where every row of a solved query is estimated.
    """

    J: Array
    iterations: IntArray
    converged: BoolArray
    status: NDArray[np.int8]
    sigma: Array
    n_inliers: IntArray
    cond: Array
    weights: Array
    flags: IntArray
    rank: IntArray
    neighbours: IntArray | None = None
    rows_ok: BoolArray | None = None

    def __len__(self) -> int:
        return int(self.J.shape[0])

    @property
    def ok(self) -> BoolArray:
        """``status == OK`` per query."""
        return np.asarray(self.status == Status.OK, dtype=bool)

    def status_names(self) -> list[str]:
        """``STATUS_NAMES`` of every query's status."""
        return [STATUS_NAMES[int(s)] for s in self.status]


def stack_flags(valid: BoolArray, bad: BoolArray, n_unknowns: int) -> IntArray:
    """A stack's initial flags ``(B,)``: ``NON_FINITE`` where ``bad``, else ``TOO_FEW`` where
    fewer ``valid`` neighbours than the fit's ``n_unknowns``."""
    flags = np.zeros(len(bad), dtype=np.int64)
    flags[bad] |= F_NON_FINITE
    flags[~bad & (valid.sum(axis=1) < n_unknowns)] |= F_TOO_FEW
    return flags


def status_from_flags(flags: IntArray) -> NDArray[np.int8]:
    """Per query, the first :data:`PRECEDENCE` status whose bit is set in ``flags`` (else OK)."""
    status = np.zeros(len(flags), dtype=np.int8)
    if not flags.any():  # every query OK (a servo step's usual answer)
        return status
    assigned = np.zeros(len(flags), dtype=bool)
    for s in PRECEDENCE:
        hit = ~assigned & ((flags & (1 << int(s))) != 0)
        status[hit] = int(s)
        assigned |= hit
    return status


def finish(
    out: LoopOut, flags0: IntArray, valid: BoolArray, inlier_weight: float, cond_limit: float
) -> Fit:
    """Shared post-processing of one problem per row (``out`` with flat per-problem
    fields, ``J`` ``(n, d, N)``): the flags of the data (``flags0``) joined, rank/cond
    flags, NaN for skipped problems, status, inliers."""
    N = out.J.shape[2]
    flags = out.flags | flags0
    skipped = (flags & (F_NON_FINITE | F_TOO_FEW)) != 0
    J = out.J.copy()
    cond, sigma, weights = out.cond, out.sigma, out.weights
    if skipped.any():  # (none skipped: every problem solved, the masks below are no-ops)
        flags[skipped] &= F_NON_FINITE | F_TOO_FEW
        J[skipped] = np.nan
        cond = np.where(skipped, np.nan, out.cond)
        sigma = np.where((flags & F_NON_FINITE) != 0, np.nan, out.sigma)
        weights = np.where(skipped[:, None], 0.0, out.weights)
    solved = ~skipped
    flags[solved & (out.rank < N)] |= F_RANK_DEFICIENT
    flags[solved & (out.rank == N) & (out.cond > cond_limit)] |= F_ILL_CONDITIONED
    status = status_from_flags(flags)
    n_inliers = np.count_nonzero(valid & (weights >= inlier_weight), axis=1).astype(np.int64)
    return Fit(
        J=J,
        iterations=out.iterations.astype(np.int64),
        converged=out.converged.astype(bool),
        status=status,
        sigma=sigma.astype(np.float64),
        n_inliers=n_inliers,
        cond=cond.astype(np.float64),
        weights=weights.astype(np.float64),
        flags=flags.astype(np.int64),
        rank=out.rank.astype(np.int64),
    )


def concat_fits(fits: list[Fit], width: int | None = None) -> Fit:
    """The fits of consecutive chunks of queries as one.

    With ``width``, chunks whose neighbourhoods are narrower are padded to it (weights 0,
    neighbours -1). ``rows_ok`` is stacked (all True for a fit without one), or None when
    no fit has one; ``neighbours`` likewise (None when no fit has them).
    """
    if len(fits) == 1 and width is None:
        return fits[0]

    def pad(a: np.ndarray, fill: float) -> np.ndarray:
        if width is None:
            return a
        out = np.full((a.shape[0], width), fill, dtype=a.dtype)
        out[:, : a.shape[1]] = a
        return out

    def stack(name: str) -> np.ndarray:
        return np.concatenate([getattr(f, name) for f in fits])

    rows_ok = None
    if any(f.rows_ok is not None for f in fits):
        rows_ok = np.concatenate(
            [f.rows_ok if f.rows_ok is not None else np.ones(f.J.shape[:2], bool) for f in fits]
        )
    neighbours = None
    if any(f.neighbours is not None for f in fits):
        given = [f.neighbours for f in fits if f.neighbours is not None]
        neighbours = np.concatenate([pad(a, -1) for a in given])
    return Fit(
        J=stack("J"),
        iterations=stack("iterations"),
        converged=stack("converged"),
        status=stack("status"),
        sigma=stack("sigma"),
        n_inliers=stack("n_inliers"),
        cond=stack("cond"),
        weights=np.concatenate([pad(f.weights, 0.0) for f in fits]),
        flags=stack("flags"),
        rank=stack("rank"),
        neighbours=neighbours,
        rows_ok=rows_ok,
    )

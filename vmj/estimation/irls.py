"""Local Jacobian estimation: LLS (eq. 5) and IRLS M-estimation (eq. 6, Fig. 4).

Pure functions on stacks of neighbourhoods: ``dQ`` ``(B, K, N)`` and ``dS`` ``(B, K, M)``
hold, for each of ``B`` queries, the differences ``dq_k = q_c - q_k`` and
``ds_k = s_c - s_k`` to its ``K`` neighbours; ``valid`` ``(B, K)`` masks padded
entries (radius neighbourhoods).  The result is a :class:`Fit` with one Jacobian
``(M, N)`` per query and per-query diagnostics.  Degenerate neighbourhoods never
raise: they get a :class:`Status` code (see ``docs/estimation.md``).

Algorithm (one weight per neighbour, the standard IRLS the paper's Fig. 4 intends):

1. ``x_k = ||ds_k||``; ``sigma = 1.4826 med_k |x_k - med_j x_j|`` over valid neighbours
   (eq. 7).  ``sigma`` is fixed (``scale="fixed"``, the paper) or re-estimated from the
   residual norms every iteration (``scale="residual"``).
2. Initial binary weights (eq. 8): ``|x_k - med x| <= 2.5 sigma`` (``init="centred"``,
   default), ``x_k <= 2.5 sigma`` (``"literal"``), or all ones (``"ones"``); with a warm
   start ``J0`` the norm's weights of ``J0``'s residuals.
3. Repeat: ``J = argmin sum_k w_k ||ds_k - J dq_k||**2`` (min-norm, pseudo-inverse of
   the weighted normal equations), ``e_k = ||ds_k - J dq_k||`` (unweighted system),
   ``w_k = norm.weights(e_k / sigma)``, until ``||J_t - J_{t-1}||_F <= tol ||J_t||_F``.

Backends: ``"numpy"`` (batched normal equations, chunks of queries, converged queries
frozen), ``"numba"`` (a fused compiled kernel, ``vmj.estimation._irls_numba``, imported lazily)
and ``"auto"`` (numba if importable).  :func:`irls_loop` is a plain per-query loop over
``np.linalg.lstsq``: the reference the two are tested against.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from vmj.estimation.norms import NORMS, Norm
from vmj.errors import VmjError

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

Init = Literal["centred", "literal", "ones"]
Scale = Literal["fixed", "residual"]
Backend = Literal["auto", "numpy", "numba"]

__all__ = [
    "COND_LIMIT",
    "INIT_CUTOFF",
    "MAD_CONSTANT",
    "RCOND",
    "STATUS_NAMES",
    "Fit",
    "Status",
    "differences",
    "irls",
    "irls_loop",
    "lls",
    "mad_scale",
    "numba_available",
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
#: default number of queries per vectorised pass of the numpy backend
CHUNK = 256

_TINY = float(np.finfo(np.float64).tiny)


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


STATUS_NAMES: dict[int, str] = {int(s): s.name.lower() for s in Status}

#: when several conditions hold, ``status`` is the first of these (all are in ``flags``)
PRECEDENCE: tuple[Status, ...] = (
    Status.NON_FINITE,
    Status.TOO_FEW_NEIGHBOURS,
    Status.ALL_WEIGHTS_ZERO,
    Status.RANK_DEFICIENT,
    Status.ILL_CONDITIONED,
    Status.ZERO_SCALE,
    Status.INIT_DEGENERATE,
)

# bit masks for the flags the kernels set themselves
F_ZERO_SCALE = 1 << int(Status.ZERO_SCALE)
F_INIT_DEGENERATE = 1 << int(Status.INIT_DEGENERATE)
F_ALL_WEIGHTS_ZERO = 1 << int(Status.ALL_WEIGHTS_ZERO)
F_TOO_FEW = 1 << int(Status.TOO_FEW_NEIGHBOURS)
F_NON_FINITE = 1 << int(Status.NON_FINITE)
F_RANK_DEFICIENT = 1 << int(Status.RANK_DEFICIENT)
F_ILL_CONDITIONED = 1 << int(Status.ILL_CONDITIONED)

INIT_CODES: dict[str, int] = {"centred": 0, "literal": 1, "ones": 2}
SCALE_CODES: dict[str, int] = {"fixed": 0, "residual": 1}


@dataclass
class Fit:
    """Per-query results of :func:`lls` / :func:`irls` for ``B`` queries.

    ``weights`` are the weights of the last weighted least-squares solve (the
    ``W`` for which ``J`` is the solution); ``cond`` is the condition number of
    ``sqrt(W) dQ`` of that solve (``inf`` when rank deficient); ``n_inliers`` counts
    valid neighbours with ``weights >= norm.inlier_weight()`` (``0.5 * weights(0)``).
    ``flags`` has bit ``1 << code`` set for every :class:`Status` condition met;
    ``status`` is the most severe one (:data:`PRECEDENCE`).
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

    def __len__(self) -> int:
        return int(self.J.shape[0])

    @property
    def ok(self) -> BoolArray:
        """``status == OK`` per query."""
        return self.status == Status.OK

    def status_names(self) -> list[str]:
        """``STATUS_NAMES`` of every query's status."""
        return [STATUS_NAMES[int(s)] for s in self.status]


# --------------------------------------------------------------------------- helpers


def numba_available() -> bool:
    """Whether the compiled backend can be used (imports numba on the first call)."""
    try:
        from vmj.estimation import _irls_numba  # noqa: F401
    except ImportError:  # pragma: no cover - numba is a dependency
        return False
    return True


def differences(q_c: Array, s_c: Array, q_nb: Array, s_nb: Array) -> tuple[Array, Array]:
    """The paper's ``dq_k = q_c - q_k`` and ``ds_k = s_c - s_k``: ``(B, K, N)``, ``(B, K, M)``."""
    q_c = np.asarray(q_c, dtype=np.float64)
    s_c = np.asarray(s_c, dtype=np.float64)
    q_nb = np.asarray(q_nb, dtype=np.float64)
    s_nb = np.asarray(s_nb, dtype=np.float64)
    if q_c.ndim != 2 or s_c.ndim != 2 or q_nb.ndim != 3 or s_nb.ndim != 3:
        raise VmjError("differences needs q_c (B,N), s_c (B,M), q_nb (B,K,N) and s_nb (B,K,M).")
    if q_nb.shape[0] != q_c.shape[0] or q_nb.shape[2] != q_c.shape[1]:
        raise VmjError(f"q_nb {q_nb.shape} does not match q_c {q_c.shape}.")
    if (
        s_nb.shape[:2] != q_nb.shape[:2]
        or s_nb.shape[2] != s_c.shape[1]
        or s_c.shape[0] != q_c.shape[0]
    ):
        raise VmjError(f"s_nb {s_nb.shape} / s_c {s_c.shape} do not match q_nb {q_nb.shape}.")
    return q_c[:, None, :] - q_nb, s_c[:, None, :] - s_nb


def _masked_median(x: Array, valid: BoolArray) -> Array:
    """Row medians of ``x`` ``(B, K)`` over ``valid`` entries (NaN for an empty row).

    Sort-based so that the compiled kernel can reproduce it exactly.
    """
    n = valid.sum(axis=1)
    xs = np.sort(np.where(valid, x, np.inf), axis=1)
    lo = np.maximum((n - 1) // 2, 0)[:, None]
    hi = np.minimum(n // 2, x.shape[1] - 1)[:, None]
    med = 0.5 * (np.take_along_axis(xs, lo, 1)[:, 0] + np.take_along_axis(xs, hi, 1)[:, 0])
    return np.where(n > 0, med, np.nan)


def mad_scale(x: Array, valid: BoolArray) -> tuple[Array, Array, BoolArray]:
    """Eq. (7) per row with the ZERO_SCALE fallback: ``(sigma, med, zero)``.

    ``sigma = 1.4826 med |x - med x|`` over valid entries.  Where that is 0 (at most
    ``1e-12`` of the largest valid ``|x|``), ``zero`` is True and ``sigma`` falls back
    to ``1.2533 mean |x - med x|`` (the mean absolute deviation, consistent for the
    normal), and to ``1.0`` if that is also 0 (all ``x`` equal: no scale information).
    """
    n = valid.sum(axis=1)
    med = _masked_median(x, valid)
    dev = np.where(valid, np.abs(x - med[:, None]), 0.0)
    sigma = MAD_CONSTANT * _masked_median(dev, valid)
    xmax = np.where(valid, np.abs(x), 0.0).max(axis=1, initial=0.0)
    floor = SCALE_REL_TINY * xmax
    zero = (n > 0) & ~(sigma > floor)
    if np.any(zero):
        meanad = MEANAD_CONSTANT * dev.sum(axis=1) / np.maximum(n, 1)
        fallback = np.where(meanad > floor, meanad, 1.0)
        sigma = np.where(zero, fallback, sigma)
    return sigma, med, zero


def _check_stack(
    dQ: Array, dS: Array, valid: BoolArray | None, J0: Array | None
) -> tuple[Array, Array, BoolArray, Array | None, IntArray]:
    """Validate shapes, zero masked rows, detect non-finite valid rows.

    Returns float64 C-contiguous ``dQ``, ``dS`` with invalid and non-finite queries'
    rows set to 0, ``valid`` and the initial flags ``(B,)``.
    """
    dQ = np.asarray(dQ, dtype=np.float64)
    dS = np.asarray(dS, dtype=np.float64)
    if dQ.ndim != 3 or dS.ndim != 3 or dQ.shape[:2] != dS.shape[:2]:
        raise VmjError(f"dQ {dQ.shape} and dS {dS.shape} must be (B,K,N) and (B,K,M) stacks.")
    B, K, N = dQ.shape
    M = dS.shape[2]
    if N < 1 or M < 1:
        raise VmjError("dQ and dS need at least one joint and one feature.")
    if valid is None:
        valid = np.ones((B, K), dtype=bool)
    else:
        valid = np.asarray(valid)
        if valid.shape != (B, K) or valid.dtype != np.bool_:
            raise VmjError(
                f"valid must be a boolean ({B}, {K}) mask, got {valid.dtype} {valid.shape}."
            )
    if J0 is not None:
        J0 = np.asarray(J0, dtype=np.float64)
        if J0.shape != (B, M, N):
            raise VmjError(f"J0 must be ({B}, {M}, {N}), got {J0.shape}.")
        if not np.all(np.isfinite(J0)):
            raise VmjError("J0 contains NaN or infinite entries.")
        J0 = np.ascontiguousarray(J0)
    finite = np.isfinite(dQ).all(axis=2) & np.isfinite(dS).all(axis=2)
    bad: BoolArray = np.asarray((valid & ~finite).any(axis=1), dtype=bool)
    flags = np.zeros(B, dtype=np.int64)
    flags[bad] |= F_NON_FINITE
    n_valid = valid.sum(axis=1)
    flags[~bad & (n_valid < N)] |= F_TOO_FEW
    keep = valid & ~bad[:, None]
    if keep.all():
        dQ, dS = np.ascontiguousarray(dQ), np.ascontiguousarray(dS)
    else:  # padded or non-finite rows -> 0 (a copy; the caller's arrays are untouched)
        dQ = np.where(keep[..., None], dQ, 0.0)
        dS = np.where(keep[..., None], dS, 0.0)
    return dQ, dS, valid, J0, flags


def _resolve_norm(norm: Norm | str) -> Norm:
    if isinstance(norm, str):
        try:
            return NORMS[norm]
        except KeyError:
            raise VmjError(f"unknown norm {norm!r}; choose one of {', '.join(NORMS)}.") from None
    if not isinstance(norm, Norm):
        raise VmjError(f"norm must be a vmj.estimation.norms.Norm, got {type(norm).__name__}.")
    return norm


def _check_options(init: str, scale: str, tol: float, max_iter: int) -> None:
    if init not in INIT_CODES:
        raise VmjError(f"unknown init {init!r}; choose one of {', '.join(INIT_CODES)}.")
    if scale not in SCALE_CODES:
        raise VmjError(f"unknown scale {scale!r}; choose one of {', '.join(SCALE_CODES)}.")
    if not (np.isfinite(tol) and tol >= 0):
        raise VmjError(f"tol must be a finite number >= 0, got {tol!r}.")
    if int(max_iter) != max_iter or max_iter < 1:
        raise VmjError(f"max_iter must be an integer >= 1, got {max_iter!r}.")


def _finish(
    J: Array,
    iterations: IntArray,
    converged: BoolArray,
    flags: IntArray,
    sigma: Array,
    cond: Array,
    rank: IntArray,
    weights: Array,
    valid: BoolArray,
    inlier_weight: float,
    cond_limit: float,
    N: int,
) -> Fit:
    """Shared post-processing: rank/cond flags, NaN for skipped queries, status, inliers."""
    skipped = (flags & (F_NON_FINITE | F_TOO_FEW)) != 0
    solved = ~skipped
    flags = flags.copy()
    flags[skipped] &= F_NON_FINITE | F_TOO_FEW
    flags[solved & (rank < N)] |= F_RANK_DEFICIENT
    flags[solved & (rank == N) & (cond > cond_limit)] |= F_ILL_CONDITIONED
    J = J.copy()
    J[skipped] = np.nan
    cond = np.where(skipped, np.nan, cond)
    sigma = np.where((flags & F_NON_FINITE) != 0, np.nan, sigma)
    weights = np.where(skipped[:, None], 0.0, weights)
    status = np.zeros(len(flags), dtype=np.int8)
    assigned = np.zeros(len(flags), dtype=bool)
    for s in PRECEDENCE:
        hit = ~assigned & ((flags & (1 << int(s))) != 0)
        status[hit] = int(s)
        assigned |= hit
    n_inliers = (valid & (weights >= inlier_weight)).sum(axis=1).astype(np.int64)
    return Fit(
        J=J,
        iterations=iterations.astype(np.int64),
        converged=converged.astype(bool),
        status=status,
        sigma=sigma.astype(np.float64),
        n_inliers=n_inliers,
        cond=cond.astype(np.float64),
        weights=weights.astype(np.float64),
        flags=flags.astype(np.int64),
        rank=rank.astype(np.int64),
    )


# --------------------------------------------------------------------------- batched numpy


def _wls(dQ: Array, dS: Array, w: Array, rcond: float) -> tuple[Array, IntArray, Array]:
    """Batched weighted least squares by the normal equations and an eigen pseudo-inverse.

    ``G = dQ^T W dQ = V diag(lam) V^T``; eigenvalues ``lam_i <= rcond**2 lam_max``
    (singular values of ``sqrt(W) dQ`` at or below ``rcond`` times the largest) are
    dropped, giving the minimum-norm solution ``J^T = G^+ dQ^T W dS``.  Returns
    ``J`` ``(B, M, N)``, the rank and ``cond = sqrt(lam_max / lam_min)`` (inf if rank < N).
    """
    N = dQ.shape[2]
    A = np.swapaxes(dQ * w[..., None], 1, 2)  # (B, N, K)
    G = A @ dQ
    R = A @ dS
    lam, V = np.linalg.eigh(G)
    lmax = lam[:, -1]
    keep = lam > (rcond * rcond) * lmax[:, None]
    inv = np.divide(1.0, lam, out=np.zeros_like(lam), where=keep)
    Jt = (V * inv[:, None, :]) @ (np.swapaxes(V, 1, 2) @ R)  # (B, N, M)
    rank = keep.sum(axis=1).astype(np.int64)
    full = rank == N
    lmin = lam[:, 0]
    ratio = np.divide(lmax, lmin, out=np.full_like(lmax, np.inf), where=full)
    cond = np.sqrt(ratio)
    return np.ascontiguousarray(np.swapaxes(Jt, 1, 2)), rank, cond


def _residual_norms(dQ: Array, dS: Array, J: Array) -> Array:
    E = dS - dQ @ np.swapaxes(J, 1, 2)
    return np.sqrt(np.einsum("bkm,bkm->bk", E, E))


def _fro(A: Array) -> Array:
    return np.sqrt(np.einsum("bmn,bmn->b", A, A))


def _initial_weights(
    dQ: Array,
    dS: Array,
    valid: BoolArray,
    norm: Norm,
    init: str,
    scale: str,
    J0: Array | None,
) -> tuple[Array, Array, IntArray]:
    """Eq. (7) scale and eq. (8) (or warm-start) weights, with the fallbacks.

    Returns ``(w0, sigma, flags)``.
    """
    N = dQ.shape[2]
    x = np.sqrt(np.einsum("bkm,bkm->bk", dS, dS))
    sigma, med, zero = mad_scale(x, valid)
    flags = np.where(zero, F_ZERO_SCALE, 0).astype(np.int64)
    if J0 is not None:
        e = _residual_norms(dQ, dS, J0)
        sig = sigma
        if scale == "residual":
            sig_e, _, zero_e = mad_scale(e, valid)
            sig = np.where(zero_e, sigma, sig_e)
            sigma = sig
        w = np.where(valid, norm.weights(e / sig[:, None]), 0.0)
    elif init == "literal":
        w = (valid & (x <= INIT_CUTOFF * sigma[:, None])).astype(np.float64)
    elif init == "centred":
        w = (valid & (np.abs(x - med[:, None]) <= INIT_CUTOFF * sigma[:, None])).astype(np.float64)
    else:
        w = valid.astype(np.float64)
    kept = (valid & (w > 0)).sum(axis=1)
    degenerate = kept < N
    if np.any(degenerate):
        w = np.where(degenerate[:, None], valid.astype(np.float64), w)
        flags[degenerate] |= F_INIT_DEGENERATE
    return w, sigma, flags


def _irls_numpy_chunk(
    dQ: Array,
    dS: Array,
    valid: BoolArray,
    skip: BoolArray,
    norm: Norm,
    init: str,
    scale: str,
    tol: float,
    max_iter: int,
    J0: Array | None,
    rcond: float,
) -> tuple[Array, IntArray, BoolArray, IntArray, Array, Array, IntArray, Array]:
    B, K, N = dQ.shape
    M = dS.shape[2]
    J_out = np.zeros((B, M, N))
    it_out = np.zeros(B, dtype=np.int64)
    conv_out = np.zeros(B, dtype=bool)
    cond_out = np.full(B, np.nan)
    rank_out = np.zeros(B, dtype=np.int64)
    w0, sigma, flags = _initial_weights(dQ, dS, valid, norm, init, scale, J0)
    w_out = np.zeros((B, K))
    sigma_out = sigma.copy()

    act = np.flatnonzero(~skip)
    if act.size == 0:
        return J_out, it_out, conv_out, flags, sigma_out, cond_out, rank_out, w_out
    wdQ, wdS, wvalid = dQ[act], dS[act], valid[act]
    wsig, ww = sigma[act], w0[act]
    wJp = J0[act] if J0 is not None else np.zeros((act.size, M, N))
    live = np.ones(act.size, dtype=bool)
    for t in range(1, max_iter + 1):
        J, rank, cond = _wls(wdQ, wdS, ww, rcond)
        idx = act[live]
        J_out[idx] = J[live]
        it_out[idx] = t
        cond_out[idx] = cond[live]
        rank_out[idx] = rank[live]
        w_out[idx] = ww[live]
        sigma_out[idx] = wsig[live]
        done = _fro(J - wJp) <= tol * np.maximum(_fro(J), _TINY)
        conv_out[act[live & done]] = True
        live &= ~done
        if t == max_iter or not live.any():
            break
        e = _residual_norms(wdQ, wdS, J)
        if scale == "residual":
            sig_e, _, zero_e = mad_scale(e, wvalid)
            wsig = np.where(zero_e, wsig, sig_e)
        ww = np.where(wvalid, norm.weights(e / wsig[:, None]), 0.0)
        allzero = live & ~(ww > 0).any(axis=1)
        if allzero.any():
            flags[act[allzero]] |= F_ALL_WEIGHTS_ZERO
            live &= ~allzero
            if not live.any():
                break
        wJp = J
        if live.sum() < 0.5 * live.size:  # compact the working set
            act = act[live]
            wdQ, wdS, wvalid = wdQ[live], wdS[live], wvalid[live]
            wsig, ww, wJp = wsig[live], ww[live], wJp[live]
            live = np.ones(act.size, dtype=bool)
    return J_out, it_out, conv_out, flags, sigma_out, cond_out, rank_out, w_out


# --------------------------------------------------------------------------- public API


def lls(
    dQ: Array,
    dS: Array,
    valid: BoolArray | None = None,
    rcond: float = RCOND,
    cond_limit: float = COND_LIMIT,
) -> Fit:
    """Local least squares, eq. (5): ``J = argmin sum_k ||ds_k - J dq_k||**2`` per query.

    Batched; minimum-norm solution when rank deficient.  ``sigma`` is the eq. (7)
    scale (for information), ``iterations`` is 1, ``weights`` are 1 on valid rows.
    """
    dQ, dS, valid, _, flags = _check_stack(dQ, dS, valid, None)
    B, _, N = dQ.shape
    M = dS.shape[2]
    w = valid.astype(np.float64)
    x = np.sqrt(np.einsum("bkm,bkm->bk", dS, dS))
    sigma, _, _ = mad_scale(x, valid)
    J = np.zeros((B, M, N))
    rank = np.zeros(B, dtype=np.int64)
    cond = np.full(B, np.nan)
    for lo in range(0, B, CHUNK):
        sl = slice(lo, min(lo + CHUNK, B))
        J[sl], rank[sl], cond[sl] = _wls(dQ[sl], dS[sl], w[sl], rcond)
    skipped = (flags & (F_NON_FINITE | F_TOO_FEW)) != 0
    return _finish(
        J,
        np.where(skipped, 0, 1).astype(np.int64),
        ~skipped,
        flags,
        sigma,
        cond,
        rank,
        w,
        valid,
        0.5,
        cond_limit,
        N,
    )


def irls(
    dQ: Array,
    dS: Array,
    norm: Norm | str,
    *,
    valid: BoolArray | None = None,
    init: Init = "centred",
    scale: Scale = "fixed",
    tol: float = 1e-6,
    max_iter: int = 100,
    J0: Array | None = None,
    backend: Backend = "auto",
    rcond: float = RCOND,
    cond_limit: float = COND_LIMIT,
    chunk: int = CHUNK,
) -> Fit:
    """Robust M-estimation of one Jacobian per query by IRLS (eq. 6, Fig. 4).

    See the module docstring and ``docs/estimation.md`` for the algorithm and the
    reading of the paper it implements.  Every query is independent: the result of
    a query does not depend on the other queries of the batch.
    """
    norm = _resolve_norm(norm)
    _check_options(init, scale, tol, max_iter)
    if backend not in ("auto", "numpy", "numba"):
        raise VmjError(f"unknown backend {backend!r}; choose auto, numpy or numba.")
    dQ, dS, valid, J0, flags0 = _check_stack(dQ, dS, valid, J0)
    B, K, N = dQ.shape
    M = dS.shape[2]
    use_numba = backend == "numba" or (
        backend == "auto" and norm.KERNEL_CODE >= 0 and numba_available()
    )
    if use_numba and norm.KERNEL_CODE < 0:
        raise VmjError(f"the numba backend does not know the norm {type(norm).__name__}.")
    skip = (flags0 & (F_NON_FINITE | F_TOO_FEW)) != 0
    if use_numba:
        from vmj.estimation import _irls_numba

        J, it, conv, flags, sigma, cond, rank, w = _irls_numba.run(
            dQ, dS, valid, skip, norm, INIT_CODES[init], SCALE_CODES[scale], float(tol),
            int(max_iter), J0, float(rcond),
        )
    else:
        J = np.zeros((B, M, N))
        it = np.zeros(B, dtype=np.int64)
        conv = np.zeros(B, dtype=bool)
        flags = np.zeros(B, dtype=np.int64)
        sigma = np.zeros(B)
        cond = np.zeros(B)
        rank = np.zeros(B, dtype=np.int64)
        w = np.zeros((B, K))
        step = max(int(chunk), 1)
        for lo in range(0, B, step):
            sl = slice(lo, min(lo + step, B))
            out = _irls_numpy_chunk(
                dQ[sl], dS[sl], valid[sl], skip[sl], norm, init, scale, float(tol),
                int(max_iter), None if J0 is None else J0[sl], float(rcond),
            )
            J[sl], it[sl], conv[sl], flags[sl], sigma[sl], cond[sl], rank[sl], w[sl] = out
    return _finish(
        J, it, conv, flags | flags0, sigma, cond, rank, w, valid, norm.inlier_weight(),
        cond_limit, N,
    )


def irls_loop(
    dQ: Array,
    dS: Array,
    norm: Norm | str,
    *,
    valid: BoolArray | None = None,
    init: Init = "centred",
    scale: Scale = "fixed",
    tol: float = 1e-6,
    max_iter: int = 100,
    J0: Array | None = None,
    backend: Any = None,
    rcond: float = RCOND,
    cond_limit: float = COND_LIMIT,
) -> Fit:
    """The same algorithm as :func:`irls`, one query at a time with ``np.linalg.lstsq``.

    Written independently of the batched code (``np.median``, ``lstsq`` on
    ``sqrt(W) dQ``) as the test oracle and the benchmark baseline.  ``backend`` is
    accepted and ignored so that both functions take the same arguments.
    """
    del backend
    norm = _resolve_norm(norm)
    _check_options(init, scale, tol, max_iter)
    dQ, dS, valid, J0, flags = _check_stack(dQ, dS, valid, J0)
    B, K, N = dQ.shape
    M = dS.shape[2]
    J_out = np.zeros((B, M, N))
    it_out = np.zeros(B, dtype=np.int64)
    conv_out = np.zeros(B, dtype=bool)
    sigma_out = np.full(B, np.nan)
    cond_out = np.full(B, np.nan)
    rank_out = np.zeros(B, dtype=np.int64)
    w_out = np.zeros((B, K))

    def scale_of(v: Array) -> tuple[float, float, bool]:
        med = float(np.median(v))
        dev = np.abs(v - med)
        sig = MAD_CONSTANT * float(np.median(dev))
        floor = SCALE_REL_TINY * float(np.max(np.abs(v)))
        if sig > floor:
            return sig, med, False
        meanad = MEANAD_CONSTANT * float(np.sum(dev)) / len(v)
        return (meanad if meanad > floor else 1.0), med, True

    for b in range(B):
        v = valid[b]
        n = int(v.sum())
        if n > 0:
            sigma_out[b] = scale_of(np.linalg.norm(dS[b][v], axis=1))[0]
        if flags[b] & (F_NON_FINITE | F_TOO_FEW):
            continue
        q, s = dQ[b][v], dS[b][v]
        x = np.linalg.norm(s, axis=1)
        sig, med, zero = scale_of(x)
        if zero:
            flags[b] |= F_ZERO_SCALE
        if J0 is not None:
            e = np.linalg.norm(s - q @ J0[b].T, axis=1)
            if scale == "residual":
                sig_e, _, zero_e = scale_of(e)
                sig = sig if zero_e else sig_e
            w = norm.weights(e / sig)
        elif init == "literal":
            w = (x <= INIT_CUTOFF * sig).astype(np.float64)
        elif init == "centred":
            w = (np.abs(x - med) <= INIT_CUTOFF * sig).astype(np.float64)
        else:
            w = np.ones(n)
        if np.count_nonzero(w > 0) < N:
            w = np.ones(n)
            flags[b] |= F_INIT_DEGENERATE
        J_prev = np.zeros((M, N)) if J0 is None else J0[b]
        for t in range(1, max_iter + 1):
            sw = np.sqrt(w)[:, None]
            sol, _, rank, sv = np.linalg.lstsq(sw * q, sw * s, rcond=rcond)
            J = sol.T
            J_out[b], it_out[b], rank_out[b] = J, t, rank
            cond_out[b] = sv[0] / sv[-1] if rank == N else np.inf
            w_out[b][v] = w
            sigma_out[b] = sig
            if float(np.linalg.norm(J - J_prev)) <= tol * max(float(np.linalg.norm(J)), _TINY):
                conv_out[b] = True
                break
            if t == max_iter:
                break
            e = np.linalg.norm(s - q @ J.T, axis=1)
            if scale == "residual":
                sig_e, _, zero_e = scale_of(e)
                sig = sig if zero_e else sig_e
            w_new = norm.weights(e / sig)
            if not np.any(w_new > 0):
                flags[b] |= F_ALL_WEIGHTS_ZERO
                break
            w, J_prev = w_new, J
    return _finish(
        J_out, it_out, conv_out, flags, sigma_out, cond_out, rank_out, w_out, valid,
        norm.inlier_weight(), cond_limit, N,
    )

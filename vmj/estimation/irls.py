"""Local Jacobian estimation: LLS (eq. 5) and IRLS M-estimation (eq. 6, Fig. 4).

Pure functions on stacks of neighbourhoods: ``dQ`` ``(B, K, N)`` and ``dS`` ``(B, K, M)``
hold, for each of ``B`` queries, the differences ``dq_k = q_c - q_k`` and
``ds_k = s_c - s_k`` to its ``K`` neighbours; ``valid`` ``(B, K)`` masks padded
entries (radius neighbourhoods).  The result is a :class:`~vmj.estimation.result.Fit`
with one Jacobian ``(M, N)`` per query and per-query diagnostics.  Degenerate
neighbourhoods never raise: they get a :class:`~vmj.estimation.result.Status` code
(see ``docs/estimation.md``).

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

Backends: ``"numpy"`` (:mod:`vmj.estimation._irls_numpy`: batched normal equations,
chunks of queries, converged queries frozen), ``"numba"`` (the fused compiled kernel
:mod:`vmj.estimation._irls_numba`, imported lazily) and ``"auto"``
(:func:`vmj.estimation.params.resolve_backend` with the work ``B * K``).  The
arguments are checked against :data:`vmj.estimation.params.ESTIMATOR_CONSTRAINTS`.
:func:`vmj.estimation.reference.irls_loop` is the per-query reference both backends
are tested against.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.estimation import _irls_blocks, _irls_numpy, _ransac
from vmj.estimation._blocks import block_width, merge, split
from vmj.estimation._irls_numpy import mad_scale
from vmj.estimation.norms import NORMS, Norm
from vmj.estimation.params import ESTIMATOR_CONSTRAINTS, check_weighting, resolve_backend
from vmj.estimation.result import (
    COND_LIMIT,
    F_NON_FINITE,
    F_TOO_FEW,
    INIT_CODES,
    RCOND,
    SCALE_CODES,
    Fit,
    concat_fits,
    finish,
)
from vmj.params import validate

Init = Literal["centred", "literal", "ones", "ransac"]
Scale = Literal["fixed", "residual"]
Backend = Literal["auto", "numpy", "numba"]
Weighting = Literal["pair", "marker", "feature"]

__all__ = [
    "CHUNK",
    "Backend",
    "Init",
    "Scale",
    "Weighting",
    "check_options",
    "check_stack",
    "differences",
    "irls",
    "lls",
    "mad_scale",
    "resolve_norm",
]

#: default number of queries per vectorised pass of the numpy backend
CHUNK = 256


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


def check_stack(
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


def resolve_norm(norm: Norm | str) -> Norm:
    if isinstance(norm, str):
        try:
            return NORMS[norm]
        except KeyError:
            raise VmjError(f"unknown norm {norm!r}; choose one of {', '.join(NORMS)}.") from None
    if not isinstance(norm, Norm):
        raise VmjError(f"norm must be a vmj.estimation.norms.Norm, got {type(norm).__name__}.")
    return norm


def check_options(
    init: str,
    scale: str,
    tol: float,
    max_iter: int,
    backend: str = "numpy",
    weighting: str = "pair",
    seed: int = 0,
) -> None:
    """The IRLS options against :data:`~vmj.estimation.params.ESTIMATOR_CONSTRAINTS`."""
    validate(
        {
            "tol": tol,
            "max_iter": max_iter,
            "init": init,
            "scale": scale,
            "backend": backend,
            "weighting": weighting,
            "seed": seed,
        },
        ESTIMATOR_CONSTRAINTS,
    )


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
    dQ, dS, valid, _, flags = check_stack(dQ, dS, valid, None)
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
        J[sl], rank[sl], cond[sl] = _irls_numpy.wls(dQ[sl], dS[sl], w[sl], rcond)
    skipped = (flags & (F_NON_FINITE | F_TOO_FEW)) != 0
    return finish(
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
    weighting: Weighting = "pair",
    seed: int = 0,
) -> Fit:
    """Robust M-estimation of one Jacobian per query by IRLS (eq. 6, Fig. 4).

    See the module docstring and ``docs/estimation.md`` for the algorithm and the
    reading of the paper it implements.  Every query is independent: the result of
    a query does not depend on the other queries of the batch.  ``weighting`` =
    ``"marker"``/``"feature"`` fits each marker's (or feature's) rows of J with its own
    weights (:mod:`vmj.estimation._blocks`; ``Fit.rows_ok`` says which rows could be
    estimated); ``init="ransac"`` starts from random minimal subsets drawn from
    ``seed`` (:mod:`vmj.estimation._ransac`, numpy backend only).
    """
    norm = resolve_norm(norm)
    check_options(init, scale, tol, max_iter, backend, weighting, seed)
    dQ, dS, valid, J0, flags0 = check_stack(dQ, dS, valid, J0)
    B, K, N = dQ.shape
    M = dS.shape[2]
    check_weighting(weighting, M)
    skip = (flags0 & (F_NON_FINITE | F_TOO_FEW)) != 0
    kernel = _kernel(backend, norm, B * K, init)
    d = block_width(weighting, M)
    args = (norm, init, scale, float(tol), int(max_iter), float(rcond))
    if weighting == "pair":
        start = None if init != "ransac" else _ransac.start(dQ, dS, valid, skip, d, seed, rcond)
        out = _run(kernel, dQ, dS, valid, skip, J0, args, chunk, start)
        return _finish(out, flags0, valid, norm, cond_limit, N)
    L = M // d
    step = _block_chunk(chunk, L)
    fits = []
    for lo in range(0, max(B, 1), step):
        sl = slice(lo, min(lo + step, B))
        cQ, cS, cv, cskip = dQ[sl], dS[sl], valid[sl], skip[sl]
        cJ0 = None if J0 is None else J0[sl]
        start = None
        if init == "ransac":
            start = _ransac.start(cQ, cS, cv, cskip, d, seed, rcond)
        if kernel == "numba":
            bQ, bS, bv, bskip, bJ0 = split(cQ, cS, cv, cskip, cJ0, d)
            out = _run(kernel, bQ, bS, bv, bskip, bJ0, args, step * L, None)
        else:
            out = _irls_blocks.run(cQ, cS, cv, cskip, *args[:5], cJ0, args[5], d, start)
        fb = _finish(out, np.repeat(flags0[sl], L), np.repeat(cv, L, axis=0), norm, cond_limit, N)
        fits.append(merge(fb, cQ.shape[0], L, d, flags0[sl], cskip))
    return concat_fits(fits)


def _block_chunk(chunk: int, n_blocks: int) -> int:
    """Queries a pass for marker/feature weighting: ``chunk`` block problems' worth of
    data, ``2 * chunk / L`` queries (at least 1): a pass's arrays then stay in cache."""
    return max(1, (2 * max(int(chunk), 1)) // max(n_blocks, 1))


def _run(
    kernel: str,
    dQ: Array,
    dS: Array,
    valid: BoolArray,
    skip: BoolArray,
    J0: Array | None,
    args: tuple[Norm, str, str, float, int, float],
    chunk: int,
    start: tuple[Array, Array, IntArray] | None,
) -> tuple[Array, IntArray, BoolArray, IntArray, Array, Array, IntArray, Array]:
    """One backend run over a stack of problems: the kernel's output tuple."""
    norm, init, scale, tol, max_iter, rcond = args
    if kernel == "numba":
        from vmj.estimation import _irls_numba

        return _irls_numba.run(
            dQ,
            dS,
            valid,
            skip,
            norm,
            INIT_CODES[init],
            SCALE_CODES[scale],
            tol,
            max_iter,
            J0,
            rcond,
        )
    return _irls_numpy.run(
        dQ, dS, valid, skip, norm, init, scale, tol, max_iter, J0, rcond, chunk, start
    )


def _finish(
    out: tuple[Array, IntArray, BoolArray, IntArray, Array, Array, IntArray, Array],
    flags0: IntArray,
    valid: BoolArray,
    norm: Norm,
    cond_limit: float,
    N: int,
) -> Fit:
    J, it, conv, flags, sigma, cond, rank, w = out
    return finish(
        J,
        it,
        conv,
        flags | flags0,
        sigma,
        cond,
        rank,
        w,
        valid,
        norm.inlier_weight(),
        cond_limit,
        N,
    )


def _kernel(backend: str, norm: Norm, work: int, init: str) -> Literal["numpy", "numba"]:
    """The backend that runs: :func:`resolve_backend` (numpy for the ransac start), and
    numpy for a norm without a kernel."""
    if norm.KERNEL_CODE < 0 and init != "ransac":
        if backend == "numba":
            raise VmjError(f"the numba backend does not know the norm {type(norm).__name__}")
        return "numpy"
    return resolve_backend(backend, work, init=init)

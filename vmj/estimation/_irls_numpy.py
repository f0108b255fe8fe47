"""The batched numpy backend of IRLS, and the eq. (7) scale it and LLS share.

Queries go in chunks; all of a chunk's queries take one vectorised pass per
iteration (batched matmul and ``np.linalg.eigh`` on ``(B, N, N)``); converged queries
are frozen and the working set is compacted once fewer than half are live.  The
per-query medians are sort-based so that the compiled kernel
(:mod:`vmj.estimation._irls_numba`) reproduces them exactly.  Called through
:func:`vmj.estimation.irls.irls`, which checks the arguments.
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.estimation.norms import Norm
from vmj.estimation.result import (
    F_ALL_WEIGHTS_ZERO,
    F_INIT_DEGENERATE,
    F_ZERO_SCALE,
    INIT_CUTOFF,
    MAD_CONSTANT,
    MEANAD_CONSTANT,
    SCALE_REL_TINY,
    TINY,
)

__all__ = ["initial_weights", "mad_scale", "run", "solve_normal", "wls"]


def _masked_median(x: Array, valid: BoolArray) -> Array:
    """Row medians of ``x`` ``(B, K)`` over ``valid`` entries (NaN for an empty row).

    Sort-based so that the compiled kernel can reproduce it exactly.
    """
    n = valid.sum(axis=1)
    if x.shape[1] == 0:  # no neighbour at all (an empty radius ball)
        return np.full(x.shape[0], np.nan)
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


def wls(dQ: Array, dS: Array, w: Array, rcond: float) -> tuple[Array, IntArray, Array]:
    """Batched weighted least squares by the normal equations and an eigen pseudo-inverse.

    ``G = dQ^T W dQ = V diag(lam) V^T``; eigenvalues ``lam_i <= rcond**2 lam_max``
    (singular values of ``sqrt(W) dQ`` at or below ``rcond`` times the largest) are
    dropped, giving the minimum-norm solution ``J^T = G^+ dQ^T W dS``.  Returns
    ``J`` ``(B, M, N)``, the rank and ``cond = sqrt(lam_max / lam_min)`` (inf if rank < N).
    """
    A = np.swapaxes(dQ * w[..., None], 1, 2)  # (B, N, K)
    G = A @ dQ
    R = A @ dS
    return solve_normal(G, R, rcond)


def solve_normal(G: Array, R: Array, rcond: float) -> tuple[Array, IntArray, Array]:
    """The minimum-norm solution ``J^T = G^+ R`` of normal equations ``G`` ``(B, N, N)``,
    ``R`` ``(B, N, M)`` by the eigen pseudo-inverse of :func:`wls`: ``(J, rank, cond)``."""
    N = G.shape[2]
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
    e: Array = np.sqrt(np.einsum("bkm,bkm->bk", E, E))
    return e


def _fro(A: Array) -> Array:
    fro: Array = np.sqrt(np.einsum("bmn,bmn->b", A, A))
    return fro


def initial_weights(
    dQ: Array,
    dS: Array,
    valid: BoolArray,
    norm: Norm,
    init: str,
    scale: str,
    J0: Array | None,
    x: Array | None = None,
) -> tuple[Array, Array, IntArray]:
    """Eq. (7) scale and eq. (8) (or warm-start) weights, with the fallbacks.

    ``x`` ``(B, K)``: the norms ``||ds_k||`` when the caller has them.  Returns
    ``(w0, sigma, flags)``.
    """
    N = dQ.shape[2]
    if x is None:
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


def _chunk(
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
    start: tuple[Array, Array, IntArray] | None = None,
) -> tuple[Array, IntArray, BoolArray, IntArray, Array, Array, IntArray, Array]:
    B, K, N = dQ.shape
    M = dS.shape[2]
    J_out = np.zeros((B, M, N))
    it_out = np.zeros(B, dtype=np.int64)
    conv_out = np.zeros(B, dtype=bool)
    cond_out = np.full(B, np.nan)
    rank_out = np.zeros(B, dtype=np.int64)
    if start is None:
        w0, sigma, flags = initial_weights(dQ, dS, valid, norm, init, scale, J0)
    else:  # given initial weights and scale (the ransac start)
        w0, sigma, flags = start[0], start[1].copy(), start[2].copy()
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
        J, rank, cond = wls(wdQ, wdS, ww, rcond)
        idx = act[live]
        J_out[idx] = J[live]
        it_out[idx] = t
        cond_out[idx] = cond[live]
        rank_out[idx] = rank[live]
        w_out[idx] = ww[live]
        sigma_out[idx] = wsig[live]
        done = _fro(J - wJp) <= tol * np.maximum(_fro(J), TINY)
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


def run(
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
    chunk: int,
    start: tuple[Array, Array, IntArray] | None = None,
) -> tuple[Array, IntArray, BoolArray, IntArray, Array, Array, IntArray, Array]:
    """IRLS of every query, ``chunk`` queries a pass; returns the same tuple as the kernel.

    ``(J, iterations, converged, flags, sigma, cond, rank, w)``; ``skip`` marks the
    queries not to iterate (non-finite or too few neighbours).  ``start`` =
    ``(w0, sigma, flags)`` replaces the eq. (7)/(8) start (``init`` and ``J0`` are then
    not used): the ransac start of :mod:`vmj.estimation._ransac`.
    """
    B, K, N = dQ.shape
    M = dS.shape[2]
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
        out = _chunk(
            dQ[sl],
            dS[sl],
            valid[sl],
            skip[sl],
            norm,
            init,
            scale,
            tol,
            max_iter,
            None if J0 is None else J0[sl],
            rcond,
            None if start is None else (start[0][sl], start[1][sl], start[2][sl]),
        )
        J[sl], it[sl], conv[sl], flags[sl], sigma[sl], cond[sl], rank[sl], w[sl] = out
    return J, it, conv, flags, sigma, cond, rank, w

"""The numpy backend of marker/feature weighting: all blocks of a query in one pass.

The ``L`` blocks of a query share its ``dQ``, so their normal matrices are one
product per query, ``G_l = sum_k w_kl dq_k dq_k^T`` = ``W (L, K) @ D (K, N*N)``, and
their right-hand sides one ``dQ^T (W-weighted dS)``; the ``L`` small systems are
solved together by the eigen pseudo-inverse of
:func:`vmj.estimation._irls_numpy.solve_normal` (its products by broadcasting), and
the residuals of all blocks come from one ``dS - dQ J^T``.  Each block keeps its own
scale, weights, stopping test and flags: the algorithm is the pair IRLS of
:mod:`vmj.estimation._irls_numpy` on each block's columns (what the compiled backend
runs, block by block), reordered sums aside.  Returns the per-block tuple that
:func:`vmj.estimation._blocks.merge` reads.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.estimation._irls_numpy import initial_weights, mad_scale
from vmj.estimation.norms import Norm
from vmj.estimation.result import F_ALL_WEIGHTS_ZERO, TINY

__all__ = ["run"]

Out = tuple[Array, IntArray, BoolArray, IntArray, Array, Array, IntArray, Array]


def _block_norms(E: Array, L: int, d: int) -> Array:
    """``(B, L, K)`` norms of each block of the rows of ``E`` ``(B, K, M)``."""
    B, K, _ = E.shape
    if d == 1:
        e: Array = np.abs(np.swapaxes(E, 1, 2))
        return e
    if d == 2:
        e2 = E[:, :, 0::2] ** 2 + E[:, :, 1::2] ** 2
    else:
        e2 = (E * E).reshape(B, K, L, d).sum(axis=3)
    out: Array = np.sqrt(np.swapaxes(e2, 1, 2))
    return out


def _solve(
    dQ: Array, dS: Array, D: Array, W: Array, d: int, rcond: float
) -> tuple[Array, IntArray, Array]:
    """Every block's weighted solve: ``J`` ``(B, M, N)``, rank and cond ``(B, L)``."""
    B, K, N = dQ.shape
    M = dS.shape[2]
    L = M // d
    G = (W @ D).reshape(B * L, N, N)
    WS = (dS.reshape(B, K, L, d) * np.swapaxes(W, 1, 2)[..., None]).reshape(B, K, M)
    R = np.swapaxes(dQ, 1, 2) @ WS  # (B, N, M)
    R = np.swapaxes(R.reshape(B, N, L, d), 1, 2).reshape(B * L, N, d)
    Jb, rank, cond = _solve_small(G, R, rcond)  # (B*L, d, N)
    return Jb.reshape(B, M, N), rank.reshape(B, L), cond.reshape(B, L)


def _solve_small(G: Array, R: Array, rcond: float) -> tuple[Array, IntArray, Array]:
    """:func:`~vmj.estimation._irls_numpy.solve_normal` for many tiny systems: the same
    eigen pseudo-inverse, its products by broadcasting (numpy's stacked matmul is slow
    on ``(N, N) @ (N, d)`` matrices)."""
    N = G.shape[2]
    lam, V = np.linalg.eigh(G)
    lmax = lam[:, -1]
    keep = lam > (rcond * rcond) * lmax[:, None]
    inv = np.divide(1.0, lam, out=np.zeros_like(lam), where=keep)
    T = (V[:, :, :, None] * R[:, :, None, :]).sum(axis=1) * inv[:, :, None]  # (n, N, d)
    Jt = (V[:, :, :, None] * T[:, None, :, :]).sum(axis=2)  # (n, N, d)
    rank = keep.sum(axis=1).astype(np.int64)
    lmin = lam[:, 0]
    ratio = np.divide(lmax, lmin, out=np.full_like(lmax, np.inf), where=rank == N)
    return np.ascontiguousarray(np.swapaxes(Jt, 1, 2)), rank, np.sqrt(ratio)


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
    d: int,
    start: tuple[Array, Array, IntArray] | None,
) -> Out:
    """IRLS of the ``L = M / d`` blocks of every query; the flattened per-block tuple.

    ``(J (B*L, d, N), iterations, converged, flags, sigma, cond, rank, w (B*L, K))``,
    block ``l`` of query ``b`` at ``b * L + l``.  ``start`` as in
    :func:`vmj.estimation._irls_numpy.run` (flattened per block).
    """
    B, K, N = dQ.shape
    M = dS.shape[2]
    L = M // d
    bS = np.swapaxes(dS.reshape(B, K, L, d), 1, 2).reshape(B * L, K, d)
    bv = np.repeat(valid, L, axis=0)
    if start is None:
        bJ0 = None if J0 is None else J0.reshape(B * L, d, N)
        # dQ per block only for J0's residuals (otherwise initial_weights reads just N)
        bQ = np.repeat(dQ, L, axis=0) if J0 is not None else np.zeros((B * L, 0, N))
        w0, sig0, flags = initial_weights(bQ, bS, bv, norm, init, scale, bJ0)
    else:
        w0, sig0, flags = start[0], start[1].copy(), start[2].copy()
    J_out = np.zeros((B, M, N))
    it = np.zeros((B, L), dtype=np.int64)
    conv = np.zeros((B, L), dtype=bool)
    cond_out = np.full((B, L), np.nan)
    rank_out = np.zeros((B, L), dtype=np.int64)
    w_out = np.zeros((B, L, K))
    sig_out = sig0.reshape(B, L).copy()
    flags = flags.reshape(B, L)
    act = np.flatnonzero(~skip)
    if act.size:
        D = (dQ[:, :, :, None] * dQ[:, :, None, :]).reshape(B, K, N * N)
        s = (
            dQ[act],
            dS[act],
            D[act],
            valid[act],
            sig0.reshape(B, L)[act],
            w0.reshape(B, L, K)[act],
        )
        Jp = np.zeros((act.size, M, N)) if J0 is None else J0[act]
        outs = (J_out, it, conv, cond_out, rank_out, w_out, sig_out, flags)
        _iterate(act, s, Jp, outs, norm, scale, tol, max_iter, rcond, d)
    return (
        J_out.reshape(B * L, d, N),
        it.reshape(-1),
        conv.reshape(-1),
        flags.reshape(-1),
        sig_out.reshape(-1),
        cond_out.reshape(-1),
        rank_out.reshape(-1),
        w_out.reshape(B * L, K),
    )


def _iterate(
    act: IntArray,
    s: tuple[Any, ...],
    Jp: Array,
    outs: tuple[Any, ...],
    norm: Norm,
    scale: str,
    tol: float,
    max_iter: int,
    rcond: float,
    d: int,
) -> None:
    """Fig. 4's loop on the active queries' blocks; writes the live blocks' outputs."""
    J_out, it_out, conv_out, cond_out, rank_out, w_out, sig_out, flags = outs
    dQ, dS, D, valid, sig, W = s
    B, K, N = dQ.shape
    M = dS.shape[2]
    L = M // d
    vl = np.broadcast_to(valid[:, None, :], (B, L, K))
    live = np.ones((B, L), dtype=bool)
    for t in range(1, max_iter + 1):
        J, rank, cond = _solve(dQ, dS, D, W, d, rcond)
        rows = act[live.any(axis=1)]
        lv = live[live.any(axis=1)]
        Jb = J.reshape(B, L, d, N)
        if lv.all():  # every block of these queries is live: plain row writes
            sel = live.any(axis=1)
            J_out.reshape(-1, L, d, N)[rows] = Jb[sel]
            it_out[rows] = t
            cond_out[rows] = cond[sel]
            rank_out[rows] = rank[sel]
            w_out[rows] = W[sel]
            sig_out[rows] = sig[sel]
        else:
            qi, li = np.nonzero(live)
            r = act[qi]
            J_out.reshape(-1, L, d, N)[r, li] = Jb[qi, li]
            it_out[r, li] = t
            cond_out[r, li] = cond[qi, li]
            rank_out[r, li] = rank[qi, li]
            w_out[r, li] = W[qi, li]
            sig_out[r, li] = sig[qi, li]
        diff = (J - Jp).reshape(B, L, d * N)
        fro_d = np.sqrt(np.einsum("blj,blj->bl", diff, diff))
        Jf = J.reshape(B, L, d * N)
        fro_j = np.sqrt(np.einsum("blj,blj->bl", Jf, Jf))
        done = fro_d <= tol * np.maximum(fro_j, TINY)
        hit = live & done
        conv_out[act[np.nonzero(hit)[0]], np.nonzero(hit)[1]] = True
        live &= ~done
        if t == max_iter or not live.any():
            return
        e = _block_norms(dS - dQ @ np.swapaxes(J, 1, 2), L, d)  # (B, L, K)
        if scale == "residual":
            sig_e, _, zero_e = mad_scale(e.reshape(B * L, K), vl.reshape(B * L, K))
            sig = np.where(zero_e.reshape(B, L), sig, sig_e.reshape(B, L))
        W = np.where(vl, norm.weights(e / sig[..., None]), 0.0)
        allzero = live & ~(W > 0).any(axis=2)
        if allzero.any():
            zq, zl = np.nonzero(allzero)
            flags[act[zq], zl] |= F_ALL_WEIGHTS_ZERO
            live &= ~allzero
            if not live.any():
                return
        Jp = J
        alive = live.any(axis=1)
        if alive.sum() < 0.5 * B:  # compact the working set (queries with a live block)
            act, live, Jp = act[alive], live[alive], Jp[alive]
            dQ, dS, D, vl = dQ[alive], dS[alive], D[alive], vl[alive]
            sig, W = sig[alive], W[alive]
            B = act.size

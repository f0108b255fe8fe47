"""The numpy backend of marker/feature weighting: all blocks of a query in one pass.

The ``L`` blocks of a query share its ``dQ``, so their normal matrices are one
product per query, ``G_l = sum_k w_kl dq_k dq_k^T`` = ``W (L, K) @ D (K, N*N)``, and
their right-hand sides one ``dQ^T (W-weighted dS)``; the ``L`` small systems are
solved together, by their inverse where ``tr(G) ||G^-1||_F`` proves that the eigen
pseudo-inverse of :func:`vmj.estimation._irls_numpy.solve_normal` would keep every
eigenvalue (the same solution to rounding), by that pseudo-inverse elsewhere; the
residuals of all blocks come from one ``dS - dQ J^T``.  Each block keeps its own
scale, weights, stopping test and flags: the algorithm is the pair IRLS of
:mod:`vmj.estimation._irls_numpy` on each block's columns (what the compiled backend
runs, block by block), reordered sums aside.  A block's outputs are written when it
stops; its rank and condition number come from one eigenvalue decomposition of its
last solve's normal matrix, after the loop.  Returns the per-block tuple that
:func:`vmj.estimation._blocks.merge` reads.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.estimation._irls_numpy import initial_weights, mad_scale
from vmj.estimation.norms import Norm
from vmj.estimation.result import F_ALL_WEIGHTS_ZERO, TINY

__all__ = ["block_norms", "run"]

Out = tuple[Array, IntArray, BoolArray, IntArray, Array, Array, IntArray, Array]

#: a normal matrix solves by its inverse when ``tr(G) ||G^-1||_F`` (at least its
#: ``lam_max / lam_min``) is below ``SAFE_COND / rcond**2``: 100 times inside the
#: eigenvalue cut-off, so the inverse is the pseudo-inverse there
SAFE_COND = 1e-2


def block_norms(E: Array, L: int, d: int) -> Array:
    """``(B, L, K)`` norms of each block of the rows of ``E`` ``(B, K, M)``."""
    B, K, _ = E.shape
    if d == 1:
        e: Array = np.abs(np.swapaxes(E, 1, 2))
        return e
    if d == 2:
        e2 = E[:, :, 0::2] ** 2 + E[:, :, 1::2] ** 2
    elif L == 1:
        e2 = np.einsum("bkm,bkm->bk", E, E)[:, :, None]
    else:
        e2 = (E * E).reshape(B, K, L, d).sum(axis=3)
    out: Array = np.sqrt(np.swapaxes(e2, 1, 2))
    return out


def _solve(dQ: Array, dS: Array, D: Array, W: Array, d: int, rcond: float) -> Array:
    """Every block's weighted solve: ``J`` ``(B, M, N)``, from ``W`` ``(B, L, K)`` and
    ``D`` ``(B, K, N*N)``."""
    B, _K, N = dQ.shape
    M = dS.shape[2]
    L = M // d
    G = (W @ D).reshape(B * L, N, N)
    WS = dS * np.repeat(np.swapaxes(W, 1, 2), d, axis=2)  # (B, K, M): w_kl on block l
    Rt = (np.swapaxes(WS, 1, 2) @ dQ).reshape(B * L, d, N)  # R^T of every block, a view
    J: Array = np.swapaxes(_solve_small(G, np.swapaxes(Rt, 1, 2), rcond), 1, 2)
    return np.ascontiguousarray(J).reshape(B, M, N)


def _solve_small(G: Array, R: Array, rcond: float) -> Array:
    """``G^+ R`` for many tiny systems ``G`` ``(n, N, N)``, ``R`` ``(n, N, d)``.

    The eigen pseudo-inverse of :func:`~vmj.estimation._irls_numpy.solve_normal` keeps
    every eigenvalue of a ``G`` with ``tr(G) ||G^-1||_F < SAFE_COND / rcond**2``: that
    product bounds ``lam_max / lam_min`` from above, so there the pseudo-inverse is the
    inverse, and ``G^-1 R`` (LU) is the same solution to rounding at a fraction of the
    cost.  A nearly singular ``G`` gives a computed inverse of huge norm whatever its
    signs, so it fails the test.  The other systems (and every system of a stack with
    an exactly singular one) take the eigen pseudo-inverse.
    """
    try:
        Gi = np.linalg.inv(G)
    except np.linalg.LinAlgError:
        return _eig_solve(G, R, rcond)
    with np.errstate(over="ignore", invalid="ignore"):
        gi = np.sqrt(np.einsum("nij,nij->n", Gi, Gi))  # ||G^-1||_F >= 1 / lam_min
        bound = np.trace(G, axis1=1, axis2=2) * gi
        X: Array = Gi @ R
    slow = ~(bound < SAFE_COND / (rcond * rcond))
    if slow.any():
        X[slow] = _eig_solve(G[slow], R[slow], rcond)
    return X


def _eig_solve(G: Array, R: Array, rcond: float) -> Array:
    """The eigen pseudo-inverse of :func:`~vmj.estimation._irls_numpy.solve_normal`, its
    products by broadcasting (numpy's stacked matmul is slow on ``(N, N) @ (N, d)``)."""
    lam, V = np.linalg.eigh(G)
    keep = lam > (rcond * rcond) * lam[:, -1:]
    inv = np.divide(1.0, lam, out=np.zeros_like(lam), where=keep)
    T = (V[:, :, :, None] * R[:, :, None, :]).sum(axis=1) * inv[:, :, None]  # (n, N, d)
    X: Array = (V[:, :, :, None] * T[:, None, :, :]).sum(axis=2)  # (n, N, d)
    return X


def _diagnostics(G: Array, rcond: float) -> tuple[IntArray, Array]:
    """Rank and ``cond = sqrt(lam_max / lam_min)`` of normal matrices ``G`` ``(n, N, N)``,
    by the rule of :func:`~vmj.estimation._irls_numpy.solve_normal`."""
    N = G.shape[2]
    lam = np.linalg.eigvalsh(G)
    lmax = lam[:, -1]
    rank = (lam > (rcond * rcond) * lmax[:, None]).sum(axis=1).astype(np.int64)
    ratio = np.divide(lmax, lam[:, 0], out=np.full_like(lmax, np.inf), where=rank == N)
    return rank, np.sqrt(ratio)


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
    bv = np.repeat(valid, L, axis=0)
    if start is None:
        x = block_norms(dS, L, d).reshape(B * L, K)  # ||ds_kl|| of every block
        if J0 is None:  # initial_weights reads only N and x
            bQ, bS, bJ0 = np.zeros((B * L, 0, N)), np.zeros((B * L, K, 0)), None
        else:  # dQ and ds per block for J0's residuals
            bQ = np.repeat(dQ, L, axis=0)
            bS = np.swapaxes(dS.reshape(B, K, L, d), 1, 2).reshape(B * L, K, d)
            bJ0 = J0.reshape(B * L, d, N)
        w0, sig0, flags = initial_weights(bQ, bS, bv, norm, init, scale, bJ0, x)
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
        every = act.size == B  # no copies when every query is iterated
        s = (
            dQ if every else dQ[act],
            dS if every else dS[act],
            D if every else D[act],
            valid if every else valid[act],
            sig0.reshape(B, L)[act],
            # (B, L, K) weights held in (B, K, L) memory, as the loop's own weights are
            np.swapaxes(np.ascontiguousarray(np.swapaxes(w0.reshape(B, L, K)[act], 1, 2)), 1, 2),
        )
        Jp = np.zeros((act.size, M, N)) if J0 is None else J0[act]
        outs = (J_out, it, conv, w_out, sig_out, flags)
        _iterate(act, s, Jp, outs, norm, scale, tol, max_iter, rcond, d)
        # rank and cond of each block's last solve, from the weights it used
        G = ((w_out if every else w_out[act]) @ s[2]).reshape(act.size * L, N, N)
        rank, cond = _diagnostics(G, rcond)
        rank_out[act], cond_out[act] = rank.reshape(-1, L), cond.reshape(-1, L)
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


def _write(
    stop: BoolArray, act: IntArray, J: Array, W: Array, sig: Array, t: int, outs: tuple[Any, ...]
) -> None:
    """The outputs of the blocks that stop at solve ``t`` (``stop`` ``(B, L)``)."""
    J_out, it_out, _, w_out, sig_out, _ = outs
    B, M, N = J.shape
    L = stop.shape[1]
    qi, li = np.nonzero(stop)
    r = act[qi]
    J_out.reshape(-1, L, M // L, N)[r, li] = J.reshape(B, L, M // L, N)[qi, li]
    it_out[r, li] = t
    w_out[r, li] = W[qi, li]
    sig_out[r, li] = sig[qi, li]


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
    """Fig. 4's loop on the active queries' blocks; writes each block's outputs when it
    stops (converged, all weights zero, or the iteration cap)."""
    conv_out, flags = outs[2], outs[5]
    dQ, dS, D, valid, sig, W = s
    B, K, N = dQ.shape
    M = dS.shape[2]
    L = M // d
    masked = not valid.all()
    vl = np.broadcast_to(valid[:, None, :], (B, L, K))
    live = np.ones((B, L), dtype=bool)
    for t in range(1, max_iter + 1):
        J = _solve(dQ, dS, D, W, d, rcond)  # (B, M, N)
        diff = (J - Jp).reshape(B, L, d * N)
        Jf = J.reshape(B, L, d * N)
        fro_d = np.sqrt(np.einsum("blj,blj->bl", diff, diff))
        fro_j = np.sqrt(np.einsum("blj,blj->bl", Jf, Jf))
        hit = live & (fro_d <= tol * np.maximum(fro_j, TINY))
        qi, li = np.nonzero(hit)
        conv_out[act[qi], li] = True
        stop = hit if t < max_iter else live
        _write(stop, act, J, W, sig, t, outs)
        live &= ~stop
        if not live.any():
            return
        e = _residual_norms(dQ, dS, J, L, d)  # (B, L, K)
        W_prev, sig_prev = W, sig
        if scale == "residual":
            sig_e, _, zero_e = mad_scale(e.reshape(B * L, K), vl.reshape(B * L, K))
            sig = np.where(zero_e.reshape(B, L), sig, sig_e.reshape(B, L))
        W = norm.weights(e / sig[..., None])
        if masked:
            W = np.where(vl, W, 0.0)
        allzero = live & ~(W > 0).any(axis=2)
        if allzero.any():
            zq, zl = np.nonzero(allzero)
            flags[act[zq], zl] |= F_ALL_WEIGHTS_ZERO
            _write(allzero, act, J, W_prev, sig_prev, t, outs)
            live &= ~allzero
            if not live.any():
                return
        Jp = J
        alive = live.any(axis=1)
        if alive.sum() < 0.5 * B:  # compact the working set (queries with a live block)
            act, live, Jp = act[alive], live[alive], Jp[alive]
            dQ, dS, D, vl, valid = dQ[alive], dS[alive], D[alive], vl[alive], valid[alive]
            sig, W = sig[alive], W[alive]
            B = act.size


def _residual_norms(dQ: Array, dS: Array, J: Array, L: int, d: int) -> Array:
    """``(B, L, K)`` norms of each block of the residuals ``dS - dQ J^T``."""
    E = np.matmul(dQ, np.swapaxes(J, 1, 2))
    np.subtract(dS, E, out=E)
    return block_norms(E, L, d)

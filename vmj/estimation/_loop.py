"""The numpy IRLS loop (Fig. 4): every block of every query of a pass, batched.

One loop for every layout (:mod:`vmj.estimation.layouts`), norm, start and scale rule:

1. ``J = argmin sum_k w_kl ||ds_kl - J_l dq_k||**2`` per block (the layout's solve);
2. stop a block when ``||J_t - J_{t-1}||_F <= tol ||J_t||_F`` on its rows, or at
   ``max_iter``;
3. ``e_kl = ||ds_kl - J_l dq_k||`` (the layout's block norms); ``sigma`` re-estimated
   from them by eq. (7) under ``scale="residual"``; ``w_kl = norm.weights(e_kl / sigma_l)``;
   a block whose weights are all zero keeps its previous J and stops
   (``ALL_WEIGHTS_ZERO``).

A block's outputs are written when it stops; queries whose blocks have all stopped are
dropped from the working set once fewer than half are live.  The compiled kernel
(:mod:`vmj.estimation._kernel`) is the same algorithm, query by query.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.estimation.config import IrlsConfig, LoopOut, Problem, Start
from vmj.estimation.result import F_ALL_WEIGHTS_ZERO, TINY
from vmj.estimation.scale import mad_scale

__all__ = ["run"]


def run(p: Problem, st: Start, cfg: IrlsConfig) -> LoopOut:
    """IRLS of the ``L = M / d`` blocks of every query of ``p`` from the start ``st``."""
    dQ, dS, valid, skip = p.dQ, p.dS, p.valid, p.skip
    B, K, N = dQ.shape
    M = dS.shape[2]
    d = cfg.block_width(M)
    L = M // d
    lay = cfg.layout
    out = LoopOut(
        J=np.zeros((B, M, N)),
        iterations=np.zeros((B, L), dtype=np.int64),
        converged=np.zeros((B, L), dtype=bool),
        flags=st.flags.reshape(B, L).copy(),
        sigma=st.sigma.reshape(B, L).copy(),
        cond=np.full((B, L), np.nan),
        rank=np.zeros((B, L), dtype=np.int64),
        weights=np.zeros((B, L, K)),
    )
    act = np.flatnonzero(~skip)
    if act.size == 0:
        return out
    every = act.size == B  # no copies when every query is iterated
    D = lay.prepare(dQ)
    if D is not None and not every:
        D = D[act]
    w0 = st.w0 if every else st.w0[act]
    if lay.blocked:  # (B, L, K) weights held in (B, K, L) memory, as the loop's own are
        w0 = np.swapaxes(np.ascontiguousarray(np.swapaxes(w0, 1, 2)), 1, 2)
    work = [
        dQ if every else dQ[act],
        dS if every else dS[act],
        D,
        valid if every else valid[act],
        st.sigma[act],
        w0,
    ]
    Jp = np.zeros((act.size, M, N)) if st.J_prev is None else st.J_prev[act]
    diagnosed = _iterate(act, work, Jp, out, cfg, d)
    if not diagnosed:  # rank and cond of each block's last solve, from the weights it used
        rank, cond = lay.diagnostics(D, out.weights if every else out.weights[act], cfg.rcond)
        out.rank[act], out.cond[act] = rank, cond
    return out


def _write(
    stop: BoolArray,
    act: IntArray,
    J: Array,
    W: Array,
    sig: Array,
    diag: tuple[Any, Any],
    t: int,
    out: LoopOut,
) -> None:
    """The outputs of the blocks that stop at solve ``t`` (``stop`` ``(B, L)``)."""
    B, M, N = J.shape
    L = stop.shape[1]
    qi, li = np.nonzero(stop)
    r = act[qi]
    out.J.reshape(-1, L, M // L, N)[r, li] = J.reshape(B, L, M // L, N)[qi, li]
    out.iterations[r, li] = t
    out.weights[r, li] = W[qi, li]
    out.sigma[r, li] = sig[qi, li]
    rank, cond = diag
    if rank is not None:
        out.rank[r, li] = rank[qi, li]
        out.cond[r, li] = cond[qi, li]


def _iterate(
    act: IntArray, work: list[Any], Jp: Array, out: LoopOut, cfg: IrlsConfig, d: int
) -> bool:
    """Fig. 4's loop on the active queries' blocks; writes each block's outputs when it
    stops.  Returns whether the solves gave rank and cond (else they are computed after)."""
    dQ, dS, D, valid, sig, W = work
    lay, norm, tol, rcond = cfg.layout, cfg.norm, cfg.tol, cfg.rcond
    B, K, _N = dQ.shape
    L = dS.shape[2] // d
    masked = not valid.all()
    vl = np.broadcast_to(valid[:, None, :], (B, L, K))
    live = np.ones((B, L), dtype=bool)
    diagnosed = False
    for t in range(1, cfg.max_iter + 1):
        J, rank, cond = lay.solve(dQ, dS, D, W, d, rcond)  # (B, M, N)
        diagnosed = rank is not None
        hit = live & (lay.fro(J - Jp, L) <= tol * np.maximum(lay.fro(J, L), TINY))
        qi, li = np.nonzero(hit)
        out.converged[act[qi], li] = True
        stop = hit if t < cfg.max_iter else live
        _write(stop, act, J, W, sig, (rank, cond), t, out)
        live &= ~stop
        if not live.any():
            break
        E = np.matmul(dQ, np.swapaxes(J, 1, 2))
        np.subtract(dS, E, out=E)
        e = lay.norms(E, L, d)  # (B, L, K)
        W_prev, sig_prev = W, sig
        if cfg.scale == "residual":
            sig_e, _, zero_e = mad_scale(e.reshape(B * L, K), vl.reshape(B * L, K))
            sig = np.where(zero_e.reshape(B, L), sig, sig_e.reshape(B, L))
        W = norm.weights(e / sig[..., None])
        if masked:
            W = np.where(vl, W, 0.0)
        allzero = live & ~(W > 0).any(axis=2)
        if allzero.any():
            zq, zl = np.nonzero(allzero)
            out.flags[act[zq], zl] |= F_ALL_WEIGHTS_ZERO
            _write(allzero, act, J, W_prev, sig_prev, (rank, cond), t, out)
            live &= ~allzero
            if not live.any():
                break
        Jp = J
        alive = live.any(axis=1)
        if alive.sum() < 0.5 * B:  # compact the working set (queries with a live block)
            act, live, Jp = act[alive], live[alive], Jp[alive]
            dQ, dS, vl, valid = dQ[alive], dS[alive], vl[alive], valid[alive]
            D = None if D is None else D[alive]
            sig, W = sig[alive], W[alive]
            B = act.size
    return diagnosed

"""The compiled IRLS loop (numba, ``cache=True``): one query's blocks per parallel task.

The same algorithm as the numpy loop (:mod:`vmj.estimation._loop`), statement for
statement: the starts of :mod:`vmj.estimation.starts` that have a compiled twin
(``StartRule.kernel_code``: centred, literal, ones, warm) computed here, the others
(ransac) computed in numpy and passed in; the same medians of the scale (by selection), the
same eigenvalue pseudo-inverse of each block's weighted normal equations (here by an
in-register Jacobi eigen-solver instead of LAPACK), so the two agree to rounding. A block
is ``d`` consecutive columns of ``dS`` (``d = M`` for pair weighting). Imported only when
the compiled backend runs; the first call in a fresh environment compiles (about 10 s).

A norm reaches the kernel as its ``KERNEL_CODE`` and ``kernel_params()``: :func:`weight`
knows the codes of :data:`KERNEL_CODES`, and :func:`run` refuses any other before the
kernel starts (a norm added without a branch here runs on numpy only).
"""

from __future__ import annotations

import math
from typing import NamedTuple, TypeAlias

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from vmj._types import Array
from vmj.errors import VmjError
from vmj.estimation._kernel_block import Cfg, block, model_start, weight, x_scale
from vmj.estimation._kernel_block import start as block_start
from vmj.estimation._kernel_solve import rank_cond_t
from vmj.estimation.config import IrlsConfig, LoopOut, Problem, Start
from vmj.estimation.models import SCALE_RULES
from vmj.estimation.result import (
    F_NON_FINITE,
)
from vmj.estimation.scale import SCALES

#: the kernels' argument tuples (annotations only: numba reads none of them)
ProbArgs: TypeAlias = tuple[Array, Array, NDArray[np.bool_], NDArray[np.bool_]]
MemArgs: TypeAlias = tuple[Array, Array, Array, Array, NDArray[np.int64]]
StartArgs: TypeAlias = tuple[Array, Array, NDArray[np.int64], Array, bool]
OutArgs: TypeAlias = tuple[Array, Array, Array, Array, Array, Array, Array, Array]

__all__ = ["KERNEL_CODES", "Memory", "run", "weights"]

#: the norm codes :func:`weight` computes (least squares, L1, Huber, Tukey, GM, Cauchy)
KERNEL_CODES: tuple[int, ...] = (0, 1, 2, 3, 4, 5)


@njit(cache=True)
def _weights(code: int, p: float, z: Array, out: Array) -> None:  # pragma: no cover
    for i in range(z.shape[0]):
        out[i] = weight(code, p, z[i])


def weights(code: int, p: float, z: Array) -> Array:
    """The compiled :func:`weight` at every ``z`` (for tests against ``Norm.weights``)."""
    z = np.ascontiguousarray(z, dtype=np.float64).reshape(-1)
    out = np.empty_like(z)
    _weights(int(code), float(p), z, out)
    return out


class Memory(NamedTuple):
    """Neighbourhoods by reference: memory rows ``q`` ``(P, N)``, ``s`` ``(P, M)``, the
    queries ``q_c`` ``(B, N)``, ``s_c`` ``(B, M)`` and neighbour rows ``idx`` ``(B, K)``;
    the kernel forms ``dq_k = q_c - q_k``, ``ds_k = s_c - s_k`` itself, query by query
    (no ``(B, K, M)`` stack is made)."""

    q: Array
    s: Array
    q_c: Array
    s_c: Array
    idx: NDArray[np.int64]


@njit(cache=True)
def _gather(
    prob: ProbArgs,
    mem: MemArgs,
    by_ref: bool,
    b: int,
    Qb: Array,
    Sb: Array,
) -> bool:  # pragma: no cover - compiled
    """Query ``b``'s differences into ``Qb`` (K, N), ``Sb`` (K, M): from the stacks, or
    formed from the memory rows (``by_ref``).  Returns whether a valid one is not finite."""
    dQ, dS, valid, _ = prob
    q, s, q_c, s_c, idx = mem
    K, N = Qb.shape
    M = Sb.shape[1]
    bad = False
    for k in range(K):
        if by_ref:
            if not valid[b, k]:
                for a in range(N):
                    Qb[k, a] = 0.0
                for m in range(M):
                    Sb[k, m] = 0.0
                continue
            row = idx[b, k]
            for a in range(N):
                Qb[k, a] = q_c[b, a] - q[row, a]
                bad |= not math.isfinite(Qb[k, a])
            for m in range(M):
                Sb[k, m] = s_c[b, m] - s[row, m]
                bad |= not math.isfinite(Sb[k, m])
        else:
            for a in range(N):
                Qb[k, a] = dQ[b, k, a]
            for m in range(M):
                Sb[k, m] = dS[b, k, m]
    return bad


@njit(cache=True, parallel=True)
def _kernel(
    prob: ProbArgs,
    mem: MemArgs,
    by_ref: bool,
    start: StartArgs,
    cfg: Cfg,
    out: OutArgs,
) -> None:  # pragma: no cover - compiled
    for b in prange(prob[2].shape[0]):
        query(prob, mem, by_ref, start, cfg, out, b)


@njit(cache=True)
def query(
    prob: ProbArgs,
    mem: MemArgs,
    by_ref: bool,
    start: StartArgs,
    cfg: Cfg,
    out: OutArgs,
    b: int,
) -> None:  # pragma: no cover - compiled
    """Query ``b`` of :func:`_kernel`: its blocks' starts and loops into ``out``'s row ``b``
    (also the one-query path's, :mod:`vmj.estimation._kernel_one`)."""
    valid, skip = prob[2], prob[3]
    w0, sig0, flags0, J0, has_J0 = start
    J_out, it_out, conv_out, flags_out, sigma_out, cond_out, rank_out, w_out = out
    K = valid.shape[1]
    N, M = J_out.shape[2], J_out.shape[1]
    d = cfg.d
    L = M // d
    Qb = np.empty((K, N))
    Sb = np.empty((K, M))
    if _gather(prob, mem, by_ref, b, Qb, Sb):
        for blk in range(L):
            flags_out[b, blk] = F_NON_FINITE
        return
    vidx = np.empty(K, dtype=np.int64)
    n = 0
    for k in range(K):
        if valid[b, k]:
            vidx[n] = k
            n += 1
    work = (
        np.empty((N, N)),
        np.empty((N, d)),
        np.empty((N, d)),
        np.empty((N, N)),
        np.empty(N),
        np.empty((N, d)),
        np.zeros(K),
        np.empty(d),
        np.empty(K),
        np.zeros(K),
        np.zeros(K),
        np.empty((N, K if cfg.fast else 0)),
        np.empty((M, K if cfg.fast else 0)),
        np.empty(K if cfg.fast else 0),
        np.empty((N, K if cfg.fast else 0)),
        np.empty(K if cfg.fast else 0),
        np.empty(K if cfg.fast else 0),
    )
    if cfg.fast:  # the valid neighbours along the last axis (gram_t, residuals_t)
        XT, ST = work[11], work[12]
        for j in range(n):
            k = vidx[j]
            for a in range(N):
                XT[a, j] = Qb[k, a]
            for m in range(M):
                ST[m, j] = Sb[k, m]
    Jp = np.zeros((N, d))
    nb = (Qb, Sb, vidx, n)
    for blk in range(L):
        c0 = blk * d
        w = w_out[b, blk]
        if skip[b]:  # not iterated: the eq. (7) scale of its valid neighbours only
            if cfg.start >= 0:
                sigma_out[b, blk] = x_scale(nb, c0, d, work[10], work[8])[0] if n > 0 else math.nan
            continue
        if cfg.start >= 0:
            sig, f0 = block_start(nb, c0, cfg, J0[b], w, Jp, work)
            if cfg.fast:
                sig, f0 = model_start(nb, c0, cfg, w, Jp, sig, f0, work)
        else:
            sig, f0 = sig0[b, blk], flags0[b, blk]
            for k in range(K):
                w[k] = w0[b, blk, k]
            for a in range(N):
                for m in range(d):
                    Jp[a, m] = J0[b, c0 + m, a] if has_J0 else 0.0
        it, conv, sig, f, rank, cond = block(nb, c0, sig, cfg, w, Jp, work, J_out[b])
        if cond < 0.0:  # a Cholesky solve: rank and cond of the last solve's weights
            wc = work[13]
            for j in range(n):
                wc[j] = w[vidx[j]]
            rank, cond = rank_cond_t(work[11], n, wc, work[14], cfg.rcond, work[0], work[4])
        it_out[b, blk] = it
        conv_out[b, blk] = conv
        sigma_out[b, blk] = sig
        flags_out[b, blk] = f0 | f
        rank_out[b, blk] = rank
        cond_out[b, blk] = cond


def run(
    p: Problem, st: Start | None, cfg: IrlsConfig, start_code: int, mem: Memory | None = None
) -> LoopOut:
    """The compiled loop on ``p``: the same :class:`LoopOut` as the numpy loop.

    ``start_code`` >= 0 computes the start in the kernel (``st`` is None); -1 takes the
    weights, scale and flags of ``st`` (a start without a kernel code, e.g. ransac).  With
    ``mem`` the differences are formed from the memory rows (``p.dQ``, ``p.dS`` unused: a
    ``(B, 0, N)`` and ``(B, 0, M)`` shape suffices) and a non-finite one flags its query."""
    code = int(type(cfg.norm).KERNEL_CODE)
    if code not in KERNEL_CODES:
        raise VmjError(
            f"the numba backend does not know the norm {type(cfg.norm).__name__} "
            f"(KERNEL_CODE {code}); use backend='numpy'"
        )
    B, K = p.valid.shape
    N = p.dQ.shape[2]
    M = p.dS.shape[2]
    d = cfg.block_width(M)
    L = M // d
    given = st is not None
    out = LoopOut(
        J=np.zeros((B, M, N)),
        iterations=np.zeros((B, L), dtype=np.int64),
        converged=np.zeros((B, L), dtype=bool),
        flags=np.zeros((B, L), dtype=np.int64),
        sigma=np.full((B, L), np.nan),
        cond=np.full((B, L), np.nan),
        rank=np.zeros((B, L), dtype=np.int64),
        weights=np.zeros((B, L, K)),
    )
    J0 = p.J0 if st is None else st.J_prev
    J0a = np.zeros((B, 1, 1)) if J0 is None else np.ascontiguousarray(J0, dtype=np.float64)
    if st is not None:
        out.flags[:] = st.flags.reshape(B, L)
        out.sigma[:] = st.sigma.reshape(B, L)
        w0 = np.ascontiguousarray(st.w0, dtype=np.float64)
    else:
        w0 = np.zeros((1, 1, 1))
    kcfg = Cfg(
        code,
        float(cfg.norm.kernel_params()[0]),
        SCALES.index(cfg.scale),
        float(cfg.tol),
        int(cfg.max_iter),
        float(cfg.rcond),
        int(d),
        -1 if given else int(start_code),
        bool(cfg.joints > 0),
        SCALE_RULES.index(cfg.model.scale) if cfg.joints else 0,
        float(cfg.model.scale_factor),
    )
    e2, e1, ei = np.zeros((1, 1)), np.zeros((1, 1, 1)), np.zeros((1, 1), dtype=np.int64)
    refs = (e2, e2, e2, e2, ei) if mem is None else tuple(np.ascontiguousarray(a) for a in mem)
    _kernel(
        (
            e1 if mem is not None else np.ascontiguousarray(p.dQ),
            e1 if mem is not None else np.ascontiguousarray(p.dS),
            np.ascontiguousarray(p.valid),
            np.ascontiguousarray(p.skip),
        ),
        refs,  # type: ignore[arg-type]
        mem is not None,
        (w0, out.sigma.copy(), out.flags.copy(), J0a, J0 is not None),
        kcfg,
        tuple(out),  # type: ignore[arg-type]
    )
    return out

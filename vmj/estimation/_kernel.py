"""The compiled IRLS loop (numba, ``cache=True``): one query's blocks per parallel task.

The same algorithm as the numpy loop (:mod:`vmj.estimation._loop`), statement for
statement: the starts of :mod:`vmj.estimation.starts` that have a compiled twin
(``StartRule.kernel_code``: centred, literal, ones, warm) computed here, the others
(ransac) computed in numpy and passed in; the same sort-based medians of the scale, the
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
from typing import NamedTuple

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from vmj._types import Array
from vmj.errors import VmjError
from vmj.estimation._kernel_solve import Neighbourhood, mad, residuals, wls
from vmj.estimation.config import IrlsConfig, LoopOut, Problem, Start
from vmj.estimation.result import (
    F_ALL_WEIGHTS_ZERO,
    F_INIT_DEGENERATE,
    F_NON_FINITE,
    F_ZERO_SCALE,
    INIT_CUTOFF,
    TINY,
)
from vmj.estimation.scale import SCALES

__all__ = ["KERNEL_CODES", "Memory", "run", "weights"]

#: the norm codes :func:`weight` computes (least squares, L1, Huber, Tukey, GM, Cauchy)
KERNEL_CODES: tuple[int, ...] = (0, 1, 2, 3, 4, 5)


@njit(cache=True, inline="always")
def weight(code: int, p: float, z: float) -> float:  # pragma: no cover - compiled
    """The IRLS weight ``w(z)`` of the norm ``code`` with tuning constant ``p``; NaN for a
    code not in :data:`KERNEL_CODES` (never reached: :func:`run` refuses it first)."""
    if code == 0:  # least squares
        return 1.0
    if code == 1:  # L1
        return 1.0 / max(abs(z), p)
    if code == 2:  # Huber
        return p / max(abs(z), p)
    if code == 3:  # Tukey biweight
        u = (z / p) ** 2
        if u <= 1.0:
            return (1.0 - u) ** 2
        return 0.0
    if code == 4:  # Geman-McClure
        c2 = p * p
        d = c2 + z * z
        return 2.0 * c2 / (d * d)
    if code == 5:  # Cauchy
        return 1.0 / (1.0 + (z / p) ** 2)
    return math.nan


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


class _Cfg(NamedTuple):
    """The config as the kernel's scalars: norm code and constant, scale rule index,
    tol, max_iter, rcond, block width, start code (-1: the start's weights are given),
    and whether the block solves by Cholesky first (a richer model's design)."""

    code: int
    p: float
    scale: int
    tol: float
    max_iter: int
    rcond: float
    d: int
    start: int
    fast: bool = False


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
def _x_scale(
    nb: Neighbourhood, c0: int, d: int, x: Array, buf: Array
) -> tuple[float, float, bool]:  # pragma: no cover - compiled
    """Eq. (7) on the block norms ``x_k = ||ds_k||`` of columns ``c0 : c0 + d``."""
    Sb, vidx, n = nb[1], nb[2], nb[3]
    for j in range(n):
        k = vidx[j]
        acc = 0.0
        for m in range(d):
            acc += Sb[k, c0 + m] * Sb[k, c0 + m]
        x[k] = math.sqrt(acc)
    return mad(x, vidx, n, buf)


@njit(cache=True)
def _reweight(
    nb: Neighbourhood,
    c0: int,
    Jt: Array,
    sigma: float,
    cfg: _Cfg,
    w: Array,
    work: tuple[Array, Array, Array, Array, Array, Array, Array, Array, Array, Array, Array],
) -> tuple[float, bool]:  # pragma: no cover - compiled
    """The norm's weights ``w`` of the block's residuals under ``Jt`` (N, d); the scale
    re-estimated from them first under ``scale="residual"``.  Returns ``(sigma, any
    weight > 0)``."""
    e, r, buf = work[6], work[7], work[8]
    vidx, n = nb[2], nb[3]
    residuals(nb, c0, Jt, e, r)
    if cfg.scale == 1:
        sig_e, _, zero_e = mad(e, vidx, n, buf)
        if not zero_e:
            sigma = sig_e
    anyw = False
    for j in range(n):
        k = vidx[j]
        w[k] = weight(cfg.code, cfg.p, e[k] / sigma)
        if w[k] > 0.0:
            anyw = True
    return sigma, anyw


@njit(cache=True)
def _start(
    nb: Neighbourhood,
    c0: int,
    cfg: _Cfg,
    J0b: Array,
    w: Array,
    Jp: Array,
    work: tuple[Array, Array, Array, Array, Array, Array, Array, Array, Array, Array, Array],
) -> tuple[float, int]:  # pragma: no cover - compiled
    """A start of :data:`vmj.estimation.starts.STARTS` with a kernel code, on one block:
    ``w`` (K,) and ``Jp`` (N, d) filled; returns ``(sigma, flags)``.  Statement for
    statement :mod:`vmj.estimation.starts` (centred 0, literal 1, ones 2, warm 3)."""
    buf, x = work[8], work[10]
    vidx, n = nb[2], nb[3]
    N, d = Jp.shape
    sigma, med, zero = _x_scale(nb, c0, d, x, buf)
    flags = F_ZERO_SCALE if zero else 0
    if cfg.start == 3:  # warm: the norm's weights of J0's residuals
        for m in range(d):
            for a in range(N):
                Jp[a, m] = J0b[c0 + m, a]
        sigma, _ = _reweight(nb, c0, Jp, sigma, cfg, w, work)
    else:
        for j in range(n):
            k = vidx[j]
            if cfg.start == 1:
                w[k] = 1.0 if x[k] <= INIT_CUTOFF * sigma else 0.0
            elif cfg.start == 0:
                w[k] = 1.0 if abs(x[k] - med) <= INIT_CUTOFF * sigma else 0.0
            else:
                w[k] = 1.0
    kept = 0
    for j in range(n):
        if w[vidx[j]] > 0.0:
            kept += 1
    if kept < N:
        for j in range(n):
            w[vidx[j]] = 1.0
        flags |= F_INIT_DEGENERATE
    return sigma, flags


@njit(cache=True)
def _block(
    nb: Neighbourhood,
    c0: int,
    sigma: float,
    cfg: _Cfg,
    w: Array,
    Jp: Array,
    work: tuple[Array, Array, Array, Array, Array, Array, Array, Array, Array, Array, Array],
    J_out: Array,
) -> tuple[int, bool, float, int, int, float]:  # pragma: no cover - compiled
    """Fig. 4's loop for one block; ``w`` holds the start weights, ``Jp`` (N, d) the
    previous J.  Writes ``J_out`` (M, N) rows ``c0 : c0 + d``; ``w`` ends as the last
    solve's weights.  Returns (iterations, converged, sigma, flags, rank, cond)."""
    ws = work[:6]  # G, R, Jt, V, lam, T of the solve
    Jt, w_used = work[2], work[9]
    N, d = Jp.shape
    K = w.shape[0]
    sigma_used = sigma
    rank, cond = 0, math.nan
    for t in range(1, cfg.max_iter + 1):
        rank, cond = wls(nb, c0, w, cfg.rcond, ws, cfg.fast)
        for m in range(d):
            for a in range(N):
                J_out[c0 + m, a] = Jt[a, m]
        sigma_used = sigma
        d2 = 0.0
        n2 = 0.0
        for a in range(N):
            for m in range(d):
                dd = Jt[a, m] - Jp[a, m]
                d2 += dd * dd
                n2 += Jt[a, m] * Jt[a, m]
        if math.sqrt(d2) <= cfg.tol * max(math.sqrt(n2), TINY):
            return t, True, sigma_used, 0, rank, cond
        if t == cfg.max_iter:
            return t, False, sigma_used, 0, rank, cond
        for k in range(K):
            w_used[k] = w[k]
        sigma, anyw = _reweight(nb, c0, Jt, sigma, cfg, w, work)
        if not anyw:
            for k in range(K):
                w[k] = w_used[k]
            return t, False, sigma_used, F_ALL_WEIGHTS_ZERO, rank, cond
        for a in range(N):
            for m in range(d):
                Jp[a, m] = Jt[a, m]
    return 0, False, sigma_used, 0, rank, cond


@njit(cache=True)
def _gather(
    prob: tuple[Array, Array, NDArray[np.bool_], NDArray[np.bool_]],
    mem: tuple[Array, Array, Array, Array, NDArray[np.int64]],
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
    prob: tuple[Array, Array, NDArray[np.bool_], NDArray[np.bool_]],
    mem: tuple[Array, Array, Array, Array, NDArray[np.int64]],
    by_ref: bool,
    start: tuple[Array, Array, NDArray[np.int64], Array, bool],
    cfg: _Cfg,
    out: tuple[Array, Array, Array, Array, Array, Array, Array, Array],
) -> None:  # pragma: no cover - compiled
    valid, skip = prob[2], prob[3]
    w0, sig0, flags0, J0, has_J0 = start
    J_out, it_out, conv_out, flags_out, sigma_out, cond_out, rank_out, w_out = out
    B, K = valid.shape
    N, M = J_out.shape[2], J_out.shape[1]
    d = cfg.d
    L = M // d
    for b in prange(B):
        Qb = np.empty((K, N))
        Sb = np.empty((K, M))
        if _gather(prob, mem, by_ref, b, Qb, Sb):
            for blk in range(L):
                flags_out[b, blk] = F_NON_FINITE
            continue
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
        )
        Jp = np.zeros((N, d))
        nb = (Qb, Sb, vidx, n)
        for blk in range(L):
            c0 = blk * d
            w = w_out[b, blk]
            if skip[b]:  # not iterated: the eq. (7) scale of its valid neighbours only
                if cfg.start >= 0:
                    sigma_out[b, blk] = (
                        _x_scale(nb, c0, d, work[10], work[8])[0] if n > 0 else math.nan
                    )
                continue
            if cfg.start >= 0:
                sig, f0 = _start(nb, c0, cfg, J0[b], w, Jp, work)
            else:
                sig, f0 = sig0[b, blk], flags0[b, blk]
                for k in range(K):
                    w[k] = w0[b, blk, k]
                for a in range(N):
                    for m in range(d):
                        Jp[a, m] = J0[b, c0 + m, a] if has_J0 else 0.0
            it, conv, sig, f, rank, cond = _block(nb, c0, sig, cfg, w, Jp, work, J_out[b])
            if cond < 0.0:  # a Cholesky solve: rank and cond of the last solve's weights
                rank, cond = wls(nb, c0, w, cfg.rcond, work[:6], False)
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
    kcfg = _Cfg(
        code,
        float(cfg.norm.kernel_params()[0]),
        SCALES.index(cfg.scale),
        float(cfg.tol),
        int(cfg.max_iter),
        float(cfg.rcond),
        int(d),
        -1 if given else int(start_code),
        bool(cfg.joints > 0),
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

"""The compiled IRLS loop (numba, ``cache=True``): one query's blocks per parallel task.

The same algorithm as the numpy loop (:mod:`vmj.estimation._loop`), statement for
statement: the same start (computed in numpy by :mod:`vmj.estimation.starts` and passed
in), the same sort-based medians of the residual scale, the same eigenvalue
pseudo-inverse of each block's weighted normal equations (here by an in-register Jacobi
eigen-solver instead of LAPACK), so the two agree to rounding.  A block is ``d``
consecutive columns of ``dS`` (``d = M`` for pair weighting).  Imported only when the
compiled backend runs; the first call in a fresh environment compiles (about 10 s).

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
from vmj.estimation.config import IrlsConfig, LoopOut, Problem, Start
from vmj.estimation.result import (
    F_ALL_WEIGHTS_ZERO,
    MAD_CONSTANT,
    MEANAD_CONSTANT,
    SCALE_REL_TINY,
    TINY,
)
from vmj.estimation.scale import SCALES

__all__ = ["KERNEL_CODES", "run", "weights"]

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


@njit(cache=True)
def median_sorted(buf: Array, n: int) -> float:  # pragma: no cover - compiled
    s = np.sort(buf[:n])
    med: float = 0.5 * (s[(n - 1) // 2] + s[n // 2])
    return med


@njit(cache=True)
def mad(
    v: Array, vidx: NDArray[np.int64], n: int, buf: Array
) -> tuple[float, float, bool]:  # pragma: no cover - compiled
    """(sigma, median, zero) of v over vidx[:n], as vmj.estimation._irls_numpy.mad_scale."""
    xmax = 0.0
    for j in range(n):
        buf[j] = v[vidx[j]]
        if abs(buf[j]) > xmax:
            xmax = abs(buf[j])
    med = median_sorted(buf, n)
    total = 0.0
    for j in range(n):
        buf[j] = abs(v[vidx[j]] - med)
        total += buf[j]
    sigma = MAD_CONSTANT * median_sorted(buf, n)
    floor = SCALE_REL_TINY * xmax
    if sigma > floor:
        return sigma, med, False
    meanad = MEANAD_CONSTANT * total / n
    if meanad > floor:
        return meanad, med, True
    return 1.0, med, True


@njit(cache=True)
def jacobi_eigh(A: Array, V: Array, lam: Array) -> None:  # pragma: no cover - compiled
    """Eigen-decomposition of the small symmetric ``A`` (destroyed) by cyclic Jacobi.

    ``A = V diag(lam) V^T``; no allocation, no LAPACK call (numba's ``np.linalg.eigh``
    costs tens of microseconds a call in wrappers, more than the whole iteration).
    """
    N = A.shape[0]
    fro = 0.0
    for i in range(N):
        for j in range(N):
            fro += A[i, j] * A[i, j]
            V[i, j] = 1.0 if i == j else 0.0
    thresh = 1e-17 * math.sqrt(fro)
    for _ in range(60):
        off = 0.0
        for p in range(N):
            for q in range(p + 1, N):
                off += A[p, q] * A[p, q]
        if math.sqrt(off) <= thresh:
            break
        for p in range(N - 1):
            for q in range(p + 1, N):
                apq = A[p, q]
                if apq == 0.0:
                    continue
                tau = (A[q, q] - A[p, p]) / (2.0 * apq)
                if tau >= 0.0:
                    t = 1.0 / (tau + math.sqrt(1.0 + tau * tau))
                else:
                    t = -1.0 / (-tau + math.sqrt(1.0 + tau * tau))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = t * c
                for k in range(N):  # A <- A J
                    akp = A[k, p]
                    akq = A[k, q]
                    A[k, p] = c * akp - s * akq
                    A[k, q] = s * akp + c * akq
                for k in range(N):  # A <- J^T A
                    apk = A[p, k]
                    aqk = A[q, k]
                    A[p, k] = c * apk - s * aqk
                    A[q, k] = s * apk + c * aqk
                A[p, q] = 0.0
                A[q, p] = 0.0
                for k in range(N):  # V <- V J
                    vkp = V[k, p]
                    vkq = V[k, q]
                    V[k, p] = c * vkp - s * vkq
                    V[k, q] = s * vkp + c * vkq
    for i in range(N):
        lam[i] = A[i, i]


@njit(cache=True)
def wls(
    dQ: Array,
    dS: Array,
    c0: int,
    vidx: NDArray[np.int64],
    n: int,
    w: Array,
    rcond: float,
    G: Array,
    R: Array,
    Jt: Array,
    V: Array,
    lam: Array,
    T: Array,
) -> tuple[int, float]:  # pragma: no cover - compiled
    """Jt = J^T (N, d) of the block at columns ``c0 : c0 + d`` <- min-norm weighted LS;
    returns (rank, cond).  G, R, V, lam, T: work."""
    N = G.shape[0]
    M = R.shape[1]
    G[:, :] = 0.0
    R[:, :] = 0.0
    for j in range(n):
        k = vidx[j]
        wk = w[k]
        if wk == 0.0:
            continue
        for a in range(N):
            qa = wk * dQ[k, a]
            for c in range(a, N):
                G[a, c] += qa * dQ[k, c]
            for m in range(M):
                R[a, m] += qa * dS[k, c0 + m]
    for a in range(N):
        for c in range(a):
            G[a, c] = G[c, a]
    jacobi_eigh(G, V, lam)
    lmax = lam[0]
    lmin = lam[0]
    for i in range(1, N):
        lmax = max(lmax, lam[i])
        lmin = min(lmin, lam[i])
    cut = rcond * rcond * lmax
    rank = 0
    # T = diag(inv) V^T R  (N, d); Jt = J^T = V T  (N, d).  Inner loops run over the
    # contiguous feature axis so that they vectorise.
    for i in range(N):
        for m in range(M):
            T[i, m] = 0.0
        if lam[i] > cut:
            rank += 1
            for a in range(N):
                v = V[a, i]
                for m in range(M):
                    T[i, m] += v * R[a, m]
            inv = 1.0 / lam[i]
            for m in range(M):
                T[i, m] *= inv
    for a in range(N):
        for m in range(M):
            Jt[a, m] = 0.0
        for i in range(N):
            v = V[a, i]
            for m in range(M):
                Jt[a, m] += v * T[i, m]
    cond = math.sqrt(lmax / lmin) if rank == N else math.inf
    return rank, cond


@njit(cache=True)
def residuals(
    dQ: Array, dS: Array, c0: int, vidx: NDArray[np.int64], n: int, Jt: Array, e: Array, r: Array
) -> None:  # pragma: no cover - compiled
    """e[k] = ||ds_k - J dq_k|| on the block's columns, for the valid k; r (d,): work."""
    N, M = Jt.shape
    for j in range(n):
        k = vidx[j]
        for m in range(M):
            r[m] = dS[k, c0 + m]
        for a in range(N):
            qa = dQ[k, a]
            for m in range(M):
                r[m] -= qa * Jt[a, m]
        acc = 0.0
        for m in range(M):
            acc += r[m] * r[m]
        e[k] = math.sqrt(acc)


class _Cfg(NamedTuple):
    """The config as the kernel's scalars: norm code and constant, scale rule index,
    tol, max_iter, rcond, block width."""

    code: int
    p: float
    scale: int
    tol: float
    max_iter: int
    rcond: float
    d: int


@njit(cache=True)
def _block(
    Qb: Array,
    Sb: Array,
    c0: int,
    vidx: NDArray[np.int64],
    n: int,
    sigma: float,
    cfg: _Cfg,
    w: Array,
    Jp: Array,
    work: tuple[Array, Array, Array, Array, Array, Array, Array, Array, Array],
    J_out: Array,
) -> tuple[int, bool, float, int, int, float]:  # pragma: no cover - compiled
    """Fig. 4's loop for one block; ``w`` holds the start weights, ``Jp`` (N, d) the
    previous J.  Writes ``J_out`` (M, N) rows ``c0 : c0 + d``; ``w`` ends as the last
    solve's weights.  Returns (iterations, converged, sigma, flags, rank, cond)."""
    G, R, Jt, V, lam, T, e, r, buf = work
    N, d = Jp.shape
    K = w.shape[0]
    w_used = np.empty(K)
    sigma_used = sigma
    rank, cond = 0, math.nan
    for t in range(1, cfg.max_iter + 1):
        rank, cond = wls(Qb, Sb, c0, vidx, n, w, cfg.rcond, G, R, Jt, V, lam, T)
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
        residuals(Qb, Sb, c0, vidx, n, Jt, e, r)
        if cfg.scale == 1:
            sig_e, _, zero_e = mad(e, vidx, n, buf)
            if not zero_e:
                sigma = sig_e
        for k in range(K):
            w_used[k] = w[k]
        anyw = False
        for j in range(n):
            k = vidx[j]
            w[k] = weight(cfg.code, cfg.p, e[k] / sigma)
            if w[k] > 0.0:
                anyw = True
        if not anyw:
            for k in range(K):
                w[k] = w_used[k]
            return t, False, sigma_used, F_ALL_WEIGHTS_ZERO, rank, cond
        for a in range(N):
            for m in range(d):
                Jp[a, m] = Jt[a, m]
    return 0, False, sigma_used, 0, rank, cond


@njit(cache=True, parallel=True)
def _kernel(
    prob: tuple[Array, Array, NDArray[np.bool_], NDArray[np.bool_]],
    start: tuple[Array, Array, Array, bool],
    cfg: _Cfg,
    out: tuple[Array, Array, Array, Array, Array, Array, Array, Array],
) -> None:  # pragma: no cover - compiled
    dQ, dS, valid, skip = prob
    w0, sig0, J0, has_J0 = start
    J_out, it_out, conv_out, flags_out, sigma_out, cond_out, rank_out, w_out = out
    B, K, N = dQ.shape
    M = dS.shape[2]
    d = cfg.d
    L = M // d
    for b in prange(B):
        if skip[b]:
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
        )
        Jp = np.zeros((N, d))
        for blk in range(L):
            c0 = blk * d
            w = w_out[b, blk]
            for k in range(K):
                w[k] = w0[b, blk, k]
            for a in range(N):
                for m in range(d):
                    Jp[a, m] = J0[b, c0 + m, a] if has_J0 else 0.0
            it, conv, sig, f, rank, cond = _block(
                dQ[b], dS[b], c0, vidx, n, sig0[b, blk], cfg, w, Jp, work, J_out[b]
            )
            it_out[b, blk] = it
            conv_out[b, blk] = conv
            sigma_out[b, blk] = sig
            flags_out[b, blk] |= f
            rank_out[b, blk] = rank
            cond_out[b, blk] = cond


def run(p: Problem, st: Start, cfg: IrlsConfig) -> LoopOut:
    """The compiled loop on ``p`` from ``st``: the same :class:`LoopOut` as the numpy loop."""
    code = int(type(cfg.norm).KERNEL_CODE)
    if code not in KERNEL_CODES:
        raise VmjError(
            f"the numba backend does not know the norm {type(cfg.norm).__name__} "
            f"(KERNEL_CODE {code}); use backend='numpy'"
        )
    B, K, N = p.dQ.shape
    M = p.dS.shape[2]
    d = cfg.block_width(M)
    L = M // d
    out = LoopOut(
        J=np.zeros((B, M, N)),
        iterations=np.zeros((B, L), dtype=np.int64),
        converged=np.zeros((B, L), dtype=bool),
        flags=np.ascontiguousarray(st.flags.reshape(B, L), dtype=np.int64).copy(),
        sigma=np.ascontiguousarray(st.sigma.reshape(B, L), dtype=np.float64).copy(),
        cond=np.full((B, L), np.nan),
        rank=np.zeros((B, L), dtype=np.int64),
        weights=np.zeros((B, L, K)),
    )
    J0 = np.zeros((1, 1, 1)) if st.J_prev is None else np.ascontiguousarray(st.J_prev)
    kcfg = _Cfg(
        code,
        float(cfg.norm.kernel_params()[0]),
        SCALES.index(cfg.scale),
        float(cfg.tol),
        int(cfg.max_iter),
        float(cfg.rcond),
        int(d),
    )
    _kernel(
        (
            np.ascontiguousarray(p.dQ),
            np.ascontiguousarray(p.dS),
            np.ascontiguousarray(p.valid),
            np.ascontiguousarray(p.skip),
        ),
        (
            np.ascontiguousarray(st.w0, dtype=np.float64),
            out.sigma.copy(),
            J0,
            st.J_prev is not None,
        ),
        kcfg,
        tuple(out),  # type: ignore[arg-type]
    )
    return out

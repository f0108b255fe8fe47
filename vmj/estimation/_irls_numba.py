"""The fused compiled IRLS kernel (numba): one query's whole IRLS per parallel task.

Imported lazily by :func:`vmj.estimation.irls.irls` (``backend="numba"``/``"auto"``) so
that importing :mod:`vmj.estimation.irls` does not pay numba's import time.  The kernel is
the same algorithm as the batched numpy backend, statement for statement (same
sort-based medians, same fallbacks, same eigenvalue pseudo-inverse of the weighted
normal equations, here by an in-register Jacobi eigen-solver instead of LAPACK), so
the two agree to rounding.  ``cache=True`` keeps the compiled code
in ``__pycache__`` (the first call in a fresh environment compiles, about a few s).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from vmj._types import Array
from vmj.estimation._numba_solve import mad, residuals, weight, wls
from vmj.estimation.norms import Norm
from vmj.estimation.result import (
    F_ALL_WEIGHTS_ZERO,
    F_INIT_DEGENERATE,
    F_ZERO_SCALE,
    INIT_CUTOFF,
    TINY,
)


@njit(cache=True)
def _start(
    Qb: Array,
    Sb: Array,
    vidx: NDArray[np.int64],
    n: int,
    x: Array,
    med: float,
    sigma: float,
    code: int,
    p: float,
    init: int,
    scale: int,
    J0: Array,
    b: int,
    has_J0: bool,
    w: Array,
    e: Array,
    Jp: Array,
    r: Array,
    buf: Array,
) -> tuple[float, int]:  # pragma: no cover - compiled
    """Initial weights ``w`` (eq. 8 or from ``J0[b]``, also copied into ``Jp``).

    Returns ``(sigma, flags)``: the scale to iterate with and INIT_DEGENERATE.
    """
    N, M = Jp.shape
    flags = 0
    if has_J0:
        for m in range(M):
            for a in range(N):
                Jp[a, m] = J0[b, m, a]
        residuals(Qb, Sb, vidx, n, Jp, e, r)
        if scale == 1:
            sig_e, _, zero_e = mad(e, vidx, n, buf)
            if not zero_e:
                sigma = sig_e
        for j in range(n):
            k = vidx[j]
            w[k] = weight(code, p, e[k] / sigma)
    else:
        for j in range(n):
            k = vidx[j]
            if init == 1:
                w[k] = 1.0 if x[k] <= INIT_CUTOFF * sigma else 0.0
            elif init == 0:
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
def _iterate(
    Qb: Array,
    Sb: Array,
    vidx: NDArray[np.int64],
    n: int,
    sigma: float,
    code: int,
    p: float,
    scale: int,
    tol: float,
    max_iter: int,
    rcond: float,
    w: Array,
    e: Array,
    Jp: Array,
    r: Array,
    buf: Array,
    J_out: Array,
    cond_out: Array,
    rank_out: NDArray[np.int64],
    w_out: Array,
) -> tuple[int, bool, float, int]:  # pragma: no cover - compiled
    """Fig. 4's loop for one query; writes its rows of the ``*_out`` arrays.

    Returns ``(iterations, converged, sigma, flags)`` (ALL_WEIGHTS_ZERO).
    """
    N, M = Jp.shape
    K = w.shape[0]
    G = np.empty((N, N))
    R = np.empty((N, M))
    Jt = np.empty((N, M))
    V = np.empty((N, N))
    lam = np.empty(N)
    T = np.empty((N, M))
    sigma_used = sigma
    it = 0
    for t in range(1, max_iter + 1):
        rank, cond = wls(Qb, Sb, vidx, n, w, rcond, G, R, Jt, V, lam, T)
        for m in range(M):
            for a in range(N):
                J_out[m, a] = Jt[a, m]
        it = t
        cond_out[0] = cond
        rank_out[0] = rank
        for k in range(K):
            w_out[k] = w[k]
        sigma_used = sigma
        d2 = 0.0
        n2 = 0.0
        for a in range(N):
            for m in range(M):
                d = Jt[a, m] - Jp[a, m]
                d2 += d * d
                n2 += Jt[a, m] * Jt[a, m]
        if math.sqrt(d2) <= tol * max(math.sqrt(n2), TINY):
            return it, True, sigma_used, 0
        if t == max_iter:
            break
        residuals(Qb, Sb, vidx, n, Jt, e, r)
        if scale == 1:
            sig_e, _, zero_e = mad(e, vidx, n, buf)
            if not zero_e:
                sigma = sig_e
        anyw = False
        for j in range(n):
            k = vidx[j]
            w[k] = weight(code, p, e[k] / sigma)
            if w[k] > 0.0:
                anyw = True
        if not anyw:
            return it, False, sigma_used, F_ALL_WEIGHTS_ZERO
        for a in range(N):
            for m in range(M):
                Jp[a, m] = Jt[a, m]
    return it, False, sigma_used, 0


@njit(cache=True, parallel=True)
def _kernel(
    dQ: Array,
    dS: Array,
    valid: NDArray[np.bool_],
    skip: NDArray[np.bool_],
    code: int,
    p: float,
    init: int,
    scale: int,
    tol: float,
    max_iter: int,
    J0: Array,
    has_J0: bool,
    rcond: float,
    J_out: Array,
    it_out: NDArray[np.int64],
    conv_out: NDArray[np.bool_],
    flags_out: NDArray[np.int64],
    sigma_out: Array,
    cond_out: Array,
    rank_out: NDArray[np.int64],
    w_out: Array,
) -> None:  # pragma: no cover - compiled
    B, K, N = dQ.shape
    M = dS.shape[2]
    for b in prange(B):
        vidx = np.empty(K, dtype=np.int64)
        n = 0
        for k in range(K):
            if valid[b, k]:
                vidx[n] = k
                n += 1
        buf = np.empty(K)
        x = np.zeros(K)
        for j in range(n):
            k = vidx[j]
            acc = 0.0
            for m in range(M):
                acc += dS[b, k, m] * dS[b, k, m]
            x[k] = math.sqrt(acc)
        if n == 0:
            sigma_out[b] = math.nan
            continue
        sigma, med, zero = mad(x, vidx, n, buf)
        sigma_out[b] = sigma
        if skip[b]:
            continue
        w = np.zeros(K)
        e = np.zeros(K)
        Jp = np.zeros((N, M))  # previous J, transposed
        r = np.empty(M)
        Qb = dQ[b]
        Sb = dS[b]
        sigma, flags = _start(
            Qb, Sb, vidx, n, x, med, sigma, code, p, init, scale, J0, b, has_J0, w, e, Jp, r, buf
        )
        it, conv, sigma_used, f_iter = _iterate(
            Qb,
            Sb,
            vidx,
            n,
            sigma,
            code,
            p,
            scale,
            tol,
            max_iter,
            rcond,
            w,
            e,
            Jp,
            r,
            buf,
            J_out[b],
            cond_out[b : b + 1],
            rank_out[b : b + 1],
            w_out[b],
        )
        it_out[b] = it
        conv_out[b] = conv
        sigma_out[b] = sigma_used
        if zero:
            flags |= F_ZERO_SCALE
        flags_out[b] = flags | f_iter


def run(
    dQ: Array,
    dS: Array,
    valid: NDArray[np.bool_],
    skip: NDArray[np.bool_],
    norm: Norm,
    init: int,
    scale: int,
    tol: float,
    max_iter: int,
    J0: Array | None,
    rcond: float,
) -> tuple[
    Array,
    NDArray[np.int64],
    NDArray[np.bool_],
    NDArray[np.int64],
    Array,
    Array,
    NDArray[np.int64],
    Array,
]:
    """Run the kernel; returns ``(J, iterations, converged, flags, sigma, cond, rank, w)``."""
    B, K, N = dQ.shape
    M = dS.shape[2]
    J = np.zeros((B, M, N))
    it = np.zeros(B, dtype=np.int64)
    conv = np.zeros(B, dtype=bool)
    flags = np.zeros(B, dtype=np.int64)
    sigma = np.full(B, np.nan)
    cond = np.full(B, np.nan)
    rank = np.zeros(B, dtype=np.int64)
    w = np.zeros((B, K))
    J0a = np.zeros((1, 1, 1)) if J0 is None else np.ascontiguousarray(J0, dtype=np.float64)
    _kernel(
        np.ascontiguousarray(dQ),
        np.ascontiguousarray(dS),
        np.ascontiguousarray(valid),
        np.ascontiguousarray(skip),
        int(norm.KERNEL_CODE),
        float(norm.kernel_params()[0]),
        int(init),
        int(scale),
        float(tol),
        int(max_iter),
        J0a,
        J0 is not None,
        float(rcond),
        J,
        it,
        conv,
        flags,
        sigma,
        cond,
        rank,
        w,
    )
    return J, it, conv, flags, sigma, cond, rank, w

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

from vmj.estimation.irls import (
    F_ALL_WEIGHTS_ZERO,
    F_INIT_DEGENERATE,
    F_ZERO_SCALE,
    INIT_CUTOFF,
    MAD_CONSTANT,
    MEANAD_CONSTANT,
    SCALE_REL_TINY,
)
from vmj.estimation.norms import Norm

Array = NDArray[np.float64]

_TINY = float(np.finfo(np.float64).tiny)


@njit(cache=True, inline="always")
def _weight(code: int, p: float, z: float) -> float:  # pragma: no cover - compiled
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
    # Cauchy
    return 1.0 / (1.0 + (z / p) ** 2)


@njit(cache=True)
def _median_sorted(buf: Array, n: int) -> float:  # pragma: no cover - compiled
    s = np.sort(buf[:n])
    return 0.5 * (s[(n - 1) // 2] + s[n // 2])


@njit(cache=True)
def _mad(
    v: Array, vidx: NDArray[np.int64], n: int, buf: Array
) -> tuple[float, float, bool]:  # pragma: no cover - compiled
    """(sigma, median, zero) of v over vidx[:n], as vmj.estimation.irls.mad_scale."""
    xmax = 0.0
    for j in range(n):
        buf[j] = v[vidx[j]]
        if abs(buf[j]) > xmax:
            xmax = abs(buf[j])
    med = _median_sorted(buf, n)
    total = 0.0
    for j in range(n):
        buf[j] = abs(v[vidx[j]] - med)
        total += buf[j]
    sigma = MAD_CONSTANT * _median_sorted(buf, n)
    floor = SCALE_REL_TINY * xmax
    if sigma > floor:
        return sigma, med, False
    meanad = MEANAD_CONSTANT * total / n
    if meanad > floor:
        return meanad, med, True
    return 1.0, med, True


@njit(cache=True)
def _jacobi_eigh(A: Array, V: Array, lam: Array) -> None:  # pragma: no cover - compiled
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
def _wls(
    dQ: Array,
    dS: Array,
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
    """Jt = J^T (N, M) <- min-norm weighted LS; returns (rank, cond).  G, R, V, lam, T: work."""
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
                R[a, m] += qa * dS[k, m]
    for a in range(N):
        for c in range(a):
            G[a, c] = G[c, a]
    _jacobi_eigh(G, V, lam)
    lmax = lam[0]
    lmin = lam[0]
    for i in range(1, N):
        lmax = max(lmax, lam[i])
        lmin = min(lmin, lam[i])
    cut = rcond * rcond * lmax
    rank = 0
    # T = diag(inv) V^T R  (N, M); Jt = J^T = V T  (N, M).  Inner loops run over the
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
def _residuals(
    dQ: Array, dS: Array, vidx: NDArray[np.int64], n: int, Jt: Array, e: Array, r: Array
) -> None:  # pragma: no cover - compiled
    """e[k] = ||ds_k - J dq_k|| for the valid k; r (M,) is workspace."""
    N, M = Jt.shape
    for j in range(n):
        k = vidx[j]
        for m in range(M):
            r[m] = dS[k, m]
        for a in range(N):
            qa = dQ[k, a]
            for m in range(M):
                r[m] -= qa * Jt[a, m]
        acc = 0.0
        for m in range(M):
            acc += r[m] * r[m]
        e[k] = math.sqrt(acc)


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
        sigma, med, zero = _mad(x, vidx, n, buf)
        sigma_out[b] = sigma
        if skip[b]:
            continue
        flags = 0
        if zero:
            flags |= F_ZERO_SCALE
        w = np.zeros(K)
        e = np.zeros(K)
        Jp = np.zeros((N, M))  # previous J, transposed
        r = np.empty(M)
        Qb = dQ[b]
        Sb = dS[b]
        if has_J0:
            for m in range(M):
                for a in range(N):
                    Jp[a, m] = J0[b, m, a]
            _residuals(Qb, Sb, vidx, n, Jp, e, r)
            if scale == 1:
                sig_e, _, zero_e = _mad(e, vidx, n, buf)
                if not zero_e:
                    sigma = sig_e
            for j in range(n):
                k = vidx[j]
                w[k] = _weight(code, p, e[k] / sigma)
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
        G = np.empty((N, N))
        R = np.empty((N, M))
        Jt = np.empty((N, M))
        V = np.empty((N, N))
        lam = np.empty(N)
        T = np.empty((N, M))
        for t in range(1, max_iter + 1):
            rank, cond = _wls(Qb, Sb, vidx, n, w, rcond, G, R, Jt, V, lam, T)
            for m in range(M):
                for a in range(N):
                    J_out[b, m, a] = Jt[a, m]
            it_out[b] = t
            cond_out[b] = cond
            rank_out[b] = rank
            for k in range(K):
                w_out[b, k] = w[k]
            sigma_out[b] = sigma
            d2 = 0.0
            n2 = 0.0
            for a in range(N):
                for m in range(M):
                    d = Jt[a, m] - Jp[a, m]
                    d2 += d * d
                    n2 += Jt[a, m] * Jt[a, m]
            if math.sqrt(d2) <= tol * max(math.sqrt(n2), _TINY):
                conv_out[b] = True
                break
            if t == max_iter:
                break
            _residuals(Qb, Sb, vidx, n, Jt, e, r)
            if scale == 1:
                sig_e, _, zero_e = _mad(e, vidx, n, buf)
                if not zero_e:
                    sigma = sig_e
            anyw = False
            for j in range(n):
                k = vidx[j]
                w[k] = _weight(code, p, e[k] / sigma)
                if w[k] > 0.0:
                    anyw = True
            if not anyw:
                flags |= F_ALL_WEIGHTS_ZERO
                break
            for a in range(N):
                for m in range(M):
                    Jp[a, m] = Jt[a, m]
        flags_out[b] = flags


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

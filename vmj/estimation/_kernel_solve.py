"""The compiled kernel's small pieces (numba, ``cache=True``): the eq. (7) scale with its
fallbacks, a Jacobi eigen-solver, a block's weighted least-squares solve, residual norms.

Each reproduces its numpy counterpart (:mod:`vmj.estimation.scale`,
:mod:`vmj.estimation.layouts`) statement for statement.  Used only by
:mod:`vmj.estimation._kernel`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from vmj._types import Array
from vmj.estimation.result import MAD_CONSTANT, MEANAD_CONSTANT, SCALE_REL_TINY

__all__ = [
    "Neighbourhood",
    "Workspace",
    "chol_solve",
    "gram_t",
    "jacobi_eigh",
    "mad",
    "median_sorted",
    "rank_cond_t",
    "residuals",
    "residuals_t",
    "wls",
]

#: one query's neighbourhood in the kernel: ``dq`` (K, N), ``ds`` (K, M), the indices of
#: the valid neighbours and their count
Neighbourhood = tuple[Array, Array, NDArray[np.int64], int]
#: a block solve's buffers: G (N, N), R (N, d), Jt (N, d), V (N, N), lam (N,), T (N, d)
Workspace = tuple[Array, Array, Array, Array, Array, Array]


@njit(cache=True)
def median_sorted(buf: Array, n: int) -> float:  # pragma: no cover - compiled
    """The median of ``buf[:n]`` (finite values): the same two order statistics as a sort
    gives, found by selection (O(n))."""
    hi = n // 2
    s = np.partition(buf[:n], hi)
    lo = s[hi] if n % 2 else np.max(s[:hi])
    med: float = 0.5 * (lo + s[hi])
    return med


@njit(cache=True)
def mad(
    v: Array, vidx: NDArray[np.int64], n: int, buf: Array
) -> tuple[float, float, bool]:  # pragma: no cover - compiled
    """(sigma, median, zero) of v over vidx[:n], as vmj.estimation.scale.mad_scale."""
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


#: a Cholesky pivot at most this fraction of the largest diagonal of G breaks down
CHOL_PIVOT_REL = 1e-10


@njit(cache=True)
def chol_solve(G: Array, R: Array, Lo: Array, Jt: Array, T: Array) -> bool:  # pragma: no cover
    """``Jt = G^-1 R`` by the Cholesky factor ``Lo`` of ``G`` (``G`` kept); False (nothing
    solved) where a pivot is at most ``CHOL_PIVOT_REL`` of the largest diagonal of ``G``."""
    N = G.shape[0]
    M = R.shape[1]
    gmax = 0.0
    for i in range(N):
        gmax = max(gmax, G[i, i])
    for j in range(N):
        acc = G[j, j]
        for k in range(j):
            acc -= Lo[j, k] * Lo[j, k]
        if not acc > CHOL_PIVOT_REL * gmax:
            return False
        Lo[j, j] = math.sqrt(acc)
        for i in range(j + 1, N):
            acc = G[i, j]
            for k in range(j):
                acc -= Lo[i, k] * Lo[j, k]
            Lo[i, j] = acc / Lo[j, j]
    for i in range(N):  # T = Lo^-1 R
        for m in range(M):
            acc = R[i, m]
            for k in range(i):
                acc -= Lo[i, k] * T[k, m]
            T[i, m] = acc / Lo[i, i]
    for i in range(N - 1, -1, -1):  # Jt = Lo^-T T
        for m in range(M):
            acc = T[i, m]
            for k in range(i + 1, N):
                acc -= Lo[k, i] * Jt[k, m]
            Jt[i, m] = acc / Lo[i, i]
    return True


@njit(cache=True)
def wls(
    nb: Neighbourhood, c0: int, w: Array, rcond: float, ws: Workspace, fast: bool = False
) -> tuple[int, float]:  # pragma: no cover - compiled
    """``Jt = J^T`` (N, d) of the block at columns ``c0 : c0 + d`` of the neighbourhood
    ``nb`` <- min-norm weighted LS; returns (rank, cond).  ``ws`` = (G, R, Jt, V, lam,
    T): ``Jt`` is the answer, the rest work.  ``fast`` (a richer model's design) solves
    by Cholesky where it holds (the same solution to rounding) and returns ``(N, -1.0)``:
    the caller takes rank and cond once, from the last solve's weights."""
    dQ, dS, vidx, n = nb
    G, R, Jt, V, lam, T = ws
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
    if fast and chol_solve(G, R, V, Jt, T):
        return N, -1.0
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
    nb: Neighbourhood, c0: int, Jt: Array, e: Array, r: Array
) -> None:  # pragma: no cover - compiled
    """e[k] = ||ds_k - J dq_k|| on the block's columns, for the valid k; r (d,): work."""
    dQ, dS, vidx, n = nb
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


@njit(cache=True, fastmath=True)
def _gram_only_t(XT: Array, n: int, wc: Array, wx: Array, G: Array) -> None:  # pragma: no cover
    """``G = X^T W X`` of :func:`gram_t`; ``wx`` ends as ``W X`` (p, n)."""
    p = XT.shape[0]
    for a in range(p):
        for j in range(n):
            wx[a, j] = wc[j] * XT[a, j]
    for a in range(p):
        for c in range(a, p):
            acc = 0.0
            for j in range(n):
                acc += wx[a, j] * XT[c, j]
            G[a, c] = acc
            G[c, a] = acc


@njit(cache=True, fastmath=True)
def gram_t(
    XT: Array, ST: Array, n: int, c0: int, wc: Array, wx: Array, G: Array, R: Array
) -> None:  # pragma: no cover - compiled
    """A richer model's weighted normal equations, ``G = X^T W X`` (p, p) and ``R = X^T W
    dS`` (p, d) of columns ``c0 : c0 + d``, from the valid neighbours laid out along the
    last axis (``XT`` (p, n), ``ST`` (M, n), weights ``wc`` (n,)) so the sums over the
    neighbours vectorise; ``wx`` (p, n) is work.  Solved by :func:`chol_solve`."""
    _gram_only_t(XT, n, wc, wx, G)
    p = XT.shape[0]
    d = R.shape[1]
    for a in range(p):
        for m in range(d):
            acc = 0.0
            for j in range(n):
                acc += wx[a, j] * ST[c0 + m, j]
            R[a, m] = acc


@njit(cache=True, fastmath=True)
def residuals_t(
    XT: Array,
    ST: Array,
    vidx: NDArray[np.int64],
    n: int,
    c0: int,
    Jt: Array,
    e: Array,
    r: Array,
    acc: Array,
) -> None:  # pragma: no cover - compiled
    """:func:`residuals` on the layout of :func:`gram_t`: ``e[vidx[j]] = ||ds_j - J x_j||``
    on the block's columns; ``r``, ``acc`` (n,) work."""
    p, d = Jt.shape
    for j in range(n):
        acc[j] = 0.0
    for m in range(d):
        for j in range(n):
            r[j] = ST[c0 + m, j]
        for a in range(p):
            jam = Jt[a, m]
            for j in range(n):
                r[j] -= jam * XT[a, j]
        for j in range(n):
            acc[j] += r[j] * r[j]
    for j in range(n):
        e[vidx[j]] = math.sqrt(acc[j])


@njit(cache=True)
def rank_cond_t(
    XT: Array, n: int, wc: Array, wx: Array, rcond: float, G: Array, lam: Array
) -> tuple[int, float]:  # pragma: no cover - compiled
    """``(rank, cond)`` of a richer model's weighted normal equations ``X^T W X`` on the
    layout of :func:`gram_t`, as :func:`wls` reports them (the same rank cut; the
    eigenvalues by LAPACK: once per block, for a 10 x 10 to 35 x 35 matrix it is several
    times faster than :func:`jacobi_eigh`, and they agree to rounding)."""
    _gram_only_t(XT, n, wc, wx, G)
    N = G.shape[0]
    lam[:] = np.linalg.eigvalsh(G)
    lmax = lam[0]
    lmin = lam[0]
    for i in range(1, N):
        lmax = max(lmax, lam[i])
        lmin = min(lmin, lam[i])
    cut = rcond * rcond * lmax
    rank = 0
    for i in range(N):
        if lam[i] > cut:
            rank += 1
    cond = math.sqrt(lmax / lmin) if rank == N else math.inf
    return rank, cond

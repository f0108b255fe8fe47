"""The high-breakdown start of IRLS (``init="ransac"``): random minimal subsets, LQS scoring.

For each query, ``T`` = :func:`n_trials` random subsets of ``N`` distinct valid neighbours
are drawn; with the query itself (``dq = ds = 0``, the origin of every difference) that is
the minimal set of ``N + 1`` points of the local model, and the subset's Jacobian is its
exact solve (the minimum-norm solution if the subset is singular). Every trial is scored on
``SCORE_NEIGHBOURS`` (64) valid neighbours evenly spaced in the valid order (all of them
when fewer) by a low-coverage order statistic: the ``h``-th smallest residual norm, ``h =
max(N + 1, ceil(COVERAGE * n))`` of those ``n`` (coverage 25 %: up to 75 % outliers can be
outvoted). For marker/feature weighting the residual norm is the block's (a marker's (u,
v), or one feature), so each block picks its own best trial among the query's shared
subsets.

The best trial's residual norms ``e_k`` give the start: the scale
``sigma_r = 1.4826 * e_(h)`` and the binary weights ``w_k = [e_k <= 2.5 sigma_r]`` (the
eq. 8 cut on the residuals of the best subset), then the same cut again on the residuals
of a least-squares refit on those weights.  The scale IRLS runs with is the larger of
``sigma_r`` and eq. (7) on the neighbours the start keeps: the centred start's scale rule,
on the consensus set instead of every neighbour.  (``sigma_r`` alone, a low order
statistic of the noise, made IRLS-GM discount good neighbours: 1.17x the centred start's
error on clean data and 14 iterations instead of 3.)  A zero ``sigma_r`` (noise-free
data) falls back to the eq. (7) scale (flag ZERO_SCALE), a start keeping fewer than N
neighbours to all-ones weights (INIT_DEGENERATE), as for the other inits.

Deterministic: query ``b``'s subsets come from ``np.random.default_rng((seed, crc))``
with ``crc`` the CRC-32 of its own joint differences ``dQ`` and mask, so a query's start
depends on ``seed`` and its neighbourhood only, not on the other queries of the batch,
their order, or the order of the features.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.estimation.layouts import block_norms, wls
from vmj.estimation.result import (
    F_INIT_DEGENERATE,
    F_ZERO_SCALE,
    INIT_CUTOFF,
    MAD_CONSTANT,
    SCALE_REL_TINY,
)
from vmj.estimation.scale import mad_scale

__all__ = [
    "CONFIDENCE",
    "COVERAGE",
    "MAX_TRIALS",
    "OUTLIER_RATE",
    "SCORE_NEIGHBOURS",
    "n_trials",
    "start",
]

#: the trial count gives this probability of at least one outlier-free subset ...
CONFIDENCE = 0.99
#: ... at this fraction of outlying neighbours
OUTLIER_RATE = 0.5
#: the cap on the number of trials
MAX_TRIALS = 200
#: the order statistic that scores a trial: the ``ceil(COVERAGE * n)``-th smallest residual
COVERAGE = 0.25
#: a trial is scored on this many valid neighbours (all of them when fewer)
SCORE_NEIGHBOURS = 64
#: elements of the (queries, blocks, trials, neighbours) score array per pass
_PASS_ELEMENTS = 250_000


def n_trials(n_joints: int) -> int:
    """Subsets per query: ``ceil(log(1 - 0.99) / log(1 - 0.5**N))``, at most 200.

    72 for N = 4, 146 for N = 5, 200 (the cap: 95.6 % confidence) for N = 6.
    """
    p_good = (1.0 - OUTLIER_RATE) ** n_joints
    if p_good >= 1.0:
        return 1
    t = math.ceil(math.log(1.0 - CONFIDENCE) / math.log1p(-p_good))
    return max(1, min(MAX_TRIALS, t))


def _uniforms(dQ: Array, valid: BoolArray, seed: int, T: int) -> Array:
    """``(B, T, N)`` uniforms, each query's from its own generator (seed, CRC of its dQ)."""
    B, _, N = dQ.shape
    u = np.empty((B, T, N))
    for b in range(B):
        crc = zlib.crc32(valid[b].tobytes())
        crc = zlib.crc32(np.ascontiguousarray(dQ[b]).tobytes(), crc)
        u[b] = np.random.default_rng((int(seed), crc)).random((T, N))
    return u


def _subsets(u: Array, valid: BoolArray) -> IntArray:
    """``(B, T, N)`` column indices: N distinct valid neighbours per trial, from ``u``.

    Draw ``j`` picks uniformly among the ``n - j`` positions not yet taken (the position
    is shifted past each earlier pick, in increasing order).
    """
    B, T, N = u.shape
    n = np.maximum(valid.sum(axis=1), N)[:, None]  # queries with n < N are skipped anyway
    picks = np.empty((B, T, N), dtype=np.int64)
    for j in range(N):
        r = np.minimum(np.floor(u[..., j] * (n - j)).astype(np.int64), n - j - 1)
        prior = np.sort(picks[..., :j], axis=2)
        for i in range(j):
            r = r + (r >= prior[..., i])
        picks[..., j] = r
    order = np.argsort(~valid, axis=1, kind="stable")  # valid columns first, in order
    cols: IntArray = np.take_along_axis(
        order, np.minimum(picks, valid.shape[1] - 1).reshape(B, -1), 1
    )
    return cols.reshape(B, T, N)


def _order_stat(v: Array, h: IntArray) -> Array:
    """``v[..., k]``'s ``h``-th smallest along the last axis (``h`` broadcast on axis 0)."""
    part = np.sort(v, axis=-1)  # numpy's vectorised sort beats partition at these sizes
    idx = np.broadcast_to((h - 1).reshape((-1,) + (1,) * (v.ndim - 1)), (*v.shape[:-1], 1))
    out: Array = np.take_along_axis(part, idx, -1)[..., 0]
    return out


def _scores(dQ: Array, dS: Array, valid: BoolArray, Jt: Array, d: int, h: IntArray) -> Array:
    """``(B, L, T)`` order-statistic scores of the trial Jacobians, ``Jt`` ``(B, T, N, M)``
    (each trial's ``J^T``).

    Squared block residual norms by expansion,
    ``||ds - J dq||^2 = ||ds||^2 - 2 <J, ds dq^T> + dq^T J^T J dq``, so that the work is
    matrix products of size (trials x neighbours); only the ranking uses them.
    """
    B, K, N = dQ.shape
    T, M = Jt.shape[1], Jt.shape[3]
    L = M // d
    x2 = np.swapaxes((dS * dS).reshape(B, K, L, d).sum(axis=3), 1, 2)[:, :, None, :]
    dQt = np.swapaxes(dQ, 1, 2)  # (B, N, K)
    dSt = np.swapaxes(dS, 1, 2).reshape(B, L, 1, d, K)
    C = (dQt[:, None, :, None, :] * dSt).reshape(B, L, N * d, K)  # (l, n, j, k) order
    if L == 1:
        Jl = Jt.reshape(B, 1, T, N * d)  # a view
    else:
        Jl = np.ascontiguousarray(np.transpose(Jt.reshape(B, T, N, L, d), (0, 3, 1, 2, 4))).reshape(
            B, L, T, N * d
        )
    e2 = Jl @ C  # (B, L, T, K): <J, ds dq^T>
    e2 *= -2.0
    J5 = Jl.reshape(B, L, T, N, d)
    if d <= 2:  # J_l^T J_l (B, L, T, N, N): sums of d outer products beat tiny matmuls
        H = J5[..., :, None, 0] * J5[..., None, :, 0]
        for j in range(1, d):
            H += J5[..., :, None, j] * J5[..., None, :, j]
    else:
        H = J5 @ np.swapaxes(J5, 3, 4)
    D = dQt[:, :, None, :] * dQt[:, None, :, :]  # (B, N, N, K)
    e2 += (H.reshape(B, L * T, N * N) @ D.reshape(B, N * N, K)).reshape(B, L, T, K)
    e2 += x2
    np.maximum(e2, 0.0, out=e2)
    if not valid.all():
        e2[np.broadcast_to(~valid[:, None, None, :], e2.shape)] = np.inf
    return _order_stat(e2, h)


def _solve(sQ: Array, sS: Array, rcond: float) -> Array:
    """Exact solves ``dQ_S J^T = dS_S`` of the ``(n, N, N)`` subsets: ``J^T`` ``(n, N, M)``.

    By the inverse of each ``N x N`` subset (LU); if any subset is exactly singular,
    the minimum-norm solution of every subset instead (:func:`~vmj.estimation.layouts.wls`).
    """
    try:
        Jt: Array = np.linalg.inv(sQ) @ sS  # (n, N, M)
    except np.linalg.LinAlgError:
        J, _, _ = wls(sQ, sS, np.ones(sQ.shape[:2]), rcond)
        Jt = np.swapaxes(J, 1, 2)
    return Jt


def _rows(A: Array, idx: IntArray) -> Array:
    """``A[b, idx[b, j]]`` ``(B, J, X)`` of ``A`` ``(B, K, X)``: one ``np.take`` on flat row
    numbers (several times faster than ``take_along_axis`` here)."""
    B, K, X = A.shape
    flat = (idx + K * np.arange(B)[:, None]).reshape(-1)
    out: Array = np.take(A.reshape(B * K, X), flat, axis=0).reshape(B, idx.shape[1], X)
    return out


def _best(dQ: Array, dS: Array, valid: BoolArray, d: int, seed: int, rcond: float) -> Array:
    """``(B, M, N)``: for each block, the rows of its best trial's Jacobian."""
    B, K, N = dQ.shape
    M = dS.shape[2]
    L = M // d
    T = n_trials(N)
    cols = _subsets(_uniforms(dQ, valid, seed, T), valid)  # (B, T, N)
    flat = cols.reshape(B, T * N)
    sQ = _rows(dQ, flat).reshape(B * T, N, N)
    sS = _rows(dS, flat).reshape(B * T, N, M)
    Jt = _solve(sQ, sS, rcond).reshape(B, T, N, M)
    # score on SCORE_NEIGHBOURS valid neighbours, evenly spaced in the valid order
    n = valid.sum(axis=1)
    ks = min(SCORE_NEIGHBOURS, K)
    pos = (np.arange(ks)[None, :] * np.maximum(n, 1)[:, None]) // ks
    sc = np.take_along_axis(np.argsort(~valid, axis=1, kind="stable"), pos, 1)
    qS = _rows(dQ, sc)
    sS2 = _rows(dS, sc)
    vS = np.take_along_axis(valid, sc, 1)
    hs = np.clip(np.ceil(COVERAGE * np.minimum(n, ks)).astype(np.int64), N + 1, ks)
    best = np.empty((B, L), dtype=np.int64)
    step = max(1, _PASS_ELEMENTS // max(1, L * T * ks))
    for lo in range(0, B, step):
        sl = slice(lo, min(lo + step, B))
        best[sl] = np.argmin(_scores(qS[sl], sS2[sl], vS[sl], Jt[sl], d, hs[sl]), axis=2)
    rows = np.repeat(best, d, axis=1)  # (B, M): the trial of each row's block
    Jb: Array = Jt[np.arange(B)[:, None], rows, :, np.arange(M)[None, :]]  # (B, M, N)
    return Jb


def _block_residuals(dQ: Array, dS: Array, J: Array, d: int) -> Array:
    """``(B*L, K)`` residual norms of every block under ``J`` ``(B, M, N)``."""
    B, K, _ = dQ.shape
    L = dS.shape[2] // d
    E = np.matmul(dQ, np.swapaxes(J, 1, 2))
    np.subtract(dS, E, out=E)
    out: Array = block_norms(E, L, d).reshape(B * L, K)
    return out


def _cut(
    e: Array, v: BoolArray, h: IntArray, floor: Array, sig7: Array
) -> tuple[Array, Array, BoolArray]:
    """``sigma = 1.4826 e_(h)`` (eq. 7's ``sig7`` where that is 0) and ``w = [e <= 2.5 sigma]``."""
    if e.shape[1] == 0:
        return np.zeros(e.shape), sig7.copy(), np.zeros(e.shape[0], dtype=bool)
    sigma = MAD_CONSTANT * _order_stat(np.where(v, e, np.inf), h)
    sigma = np.where(np.isfinite(sigma), sigma, 0.0)
    zero = ~(sigma > floor)
    sigma = np.where(zero, sig7, sigma)
    w0 = (v & (e <= INIT_CUTOFF * sigma[:, None])).astype(np.float64)
    return w0, sigma, zero


def start(
    dQ: Array,
    dS: Array,
    valid: BoolArray,
    skip: BoolArray,
    d: int,
    seed: int,
    rcond: float,
) -> tuple[Array, Array, IntArray]:
    """The ransac start of every block of every query, as flattened block problems.

    ``dQ`` ``(B, K, N)``, ``dS`` ``(B, K, M)``; ``d`` is the block width (``M`` for pair
    weighting, 2 for marker, 1 for feature).  Returns ``(w0, sigma, flags)`` of the
    ``B * L`` problems (block ``l`` of query ``b`` at ``b * L + l``): ``(B*L, K)``,
    ``(B*L,)``, ``(B*L,)``.  Skipped queries get all-ones weights (they are not iterated).
    """
    B, K, N = dQ.shape
    M = dS.shape[2]
    L = M // d
    n = valid.sum(axis=1)
    h = np.minimum(np.maximum(N + 1, np.ceil(COVERAGE * n).astype(np.int64)), np.maximum(n, 1))
    run = ~skip & (n >= N) & (K >= N)
    Jb = np.zeros((B, M, N))
    if run.all():
        Jb = _best(dQ, dS, valid, d, seed, rcond)
    elif run.any():
        Jb[run] = _best(dQ[run], dS[run], valid[run], d, seed, rcond)
    x = block_norms(dS, L, d).reshape(B * L, K)
    v = np.repeat(valid, L, axis=0)
    hh = np.repeat(h, L)
    sig7, _, _ = mad_scale(x, v)
    floor = SCALE_REL_TINY * np.where(v, x, 0.0).max(axis=1, initial=0.0)
    e = _block_residuals(dQ, dS, Jb, d)
    w0, sigma, zero = _cut(e, v, hh, floor, sig7)
    # local optimisation: refit each block on its start inliers, cut again on the refit
    if L == 1:
        J1, _, _ = wls(dQ, dS, w0, rcond)
    else:
        bQ = np.repeat(dQ, L, axis=0)
        bS = np.swapaxes(dS.reshape(B, K, L, d), 1, 2).reshape(B * L, K, d)
        J1, _, _ = wls(bQ, bS, w0, rcond)
    e1 = _block_residuals(dQ, dS, J1.reshape(B, M, N), d)
    w0, sigma, zero = _cut(e1, v, hh, floor, sig7)
    # the scale IRLS runs with: eq. (7) on the consensus set (the centred start's rule on
    # the neighbours the start keeps), never below the subset's own
    inliers = v & (w0 > 0)
    kept = ~zero & (inliers.sum(axis=1) >= N)
    if kept.any():
        sig_in, _, _ = mad_scale(x[kept], inliers[kept])
        sigma[kept] = np.maximum(sigma[kept], sig_in)
    flags = np.where(zero, F_ZERO_SCALE, 0).astype(np.int64)
    degenerate = (w0 > 0).sum(axis=1) < N
    w0[degenerate] = v[degenerate]
    flags[degenerate] |= F_INIT_DEGENERATE
    off = np.repeat(~run, L)
    flags[off] = 0
    sigma[off] = sig7[off]
    return w0, sigma, flags

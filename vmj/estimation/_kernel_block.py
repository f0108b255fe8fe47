"""The compiled kernel's per-block steps (numba, ``cache=True``): a norm's weight, the
starts with a kernel code, the reweighting, a block's solve and Fig. 4's loop on one block.

Statement for statement the numpy loop's (:mod:`vmj.estimation._loop`,
:mod:`vmj.estimation.starts`); used only by :mod:`vmj.estimation._kernel`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from numba import njit

from vmj._types import Array
from vmj.estimation._kernel_solve import (
    Neighbourhood,
    chol_solve,
    gram_t,
    mad,
    median_sorted,
    residuals,
    residuals_t,
    wls,
)
from vmj.estimation.models import EXACT_FIT_REL
from vmj.estimation.result import (
    F_ALL_WEIGHTS_ZERO,
    F_INIT_DEGENERATE,
    F_ZERO_SCALE,
    INIT_CUTOFF,
    MAD_CONSTANT,
    TINY,
)

__all__ = [
    "Cfg",
    "Work",
    "block",
    "model_start",
    "reweight",
    "solve",
    "start",
    "weight",
    "x_scale",
]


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


#: a query's buffers: the block solve's six (G, R, Jt, V, lam, T), the residuals ``e``
#: (K,), ``r`` (d,), a median's ``buf`` (K,), the last weights (K,), the norms ``x``
#: (K,); for a richer model's design the valid neighbours along the last axis, ``XT``
#: (p, K) and ``ST`` (M, K), their weights ``wc`` (K,), and work ``wx`` (p, K), two (K,)
Work = tuple[
    Array, Array, Array, Array, Array, Array, Array, Array, Array, Array, Array,
    Array, Array, Array, Array, Array, Array,
]  # fmt: skip


class Cfg(NamedTuple):
    """The config as the kernel's scalars: norm code and constant, scale rule index,
    tol, max_iter, rcond, block width, start code (-1: the start's weights are given),
    whether the block solves by Cholesky first (a richer model's design), and that
    model's start-scale rule."""

    code: int
    p: float
    scale: int
    tol: float
    max_iter: int
    rcond: float
    d: int
    start: int
    fast: bool = False
    #: a richer model's start-scale rule (index in ``models.SCALE_RULES``) and its factor
    mscale: int = 0
    mfactor: float = 1.0


@njit(cache=True)
def x_scale(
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
def reweight(
    nb: Neighbourhood,
    c0: int,
    Jt: Array,
    sigma: float,
    cfg: Cfg,
    w: Array,
    work: Work,
) -> tuple[float, bool]:  # pragma: no cover - compiled
    """The norm's weights ``w`` of the block's residuals under ``Jt`` (N, d); the scale
    re-estimated from them first under ``scale="residual"``.  Returns ``(sigma, any
    weight > 0)``."""
    e, r, buf = work[6], work[7], work[8]
    vidx, n = nb[2], nb[3]
    if cfg.fast:
        residuals_t(work[11], work[12], vidx, n, c0, Jt, e, work[15], work[16])
    else:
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
def start(
    nb: Neighbourhood,
    c0: int,
    cfg: Cfg,
    J0b: Array,
    w: Array,
    Jp: Array,
    work: Work,
) -> tuple[float, int]:  # pragma: no cover - compiled
    """A start of :data:`vmj.estimation.starts.STARTS` with a kernel code, on one block:
    ``w`` (K,) and ``Jp`` (N, d) filled; returns ``(sigma, flags)``.  Statement for
    statement :mod:`vmj.estimation.starts` (centred 0, literal 1, ones 2, warm 3)."""
    buf, x = work[8], work[10]
    vidx, n = nb[2], nb[3]
    N, d = Jp.shape
    sigma, med, zero = x_scale(nb, c0, d, x, buf)
    flags = F_ZERO_SCALE if zero else 0
    if cfg.start == 3:  # warm: the norm's weights of J0's residuals
        for m in range(d):
            for a in range(N):
                Jp[a, m] = J0b[c0 + m, a]
        sigma, _ = reweight(nb, c0, Jp, sigma, cfg, w, work)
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
def solve(
    nb: Neighbourhood, c0: int, w: Array, cfg: Cfg, work: Work
) -> tuple[int, float]:  # pragma: no cover - compiled
    """The block's weighted solve into ``work[2]`` (:func:`wls`); a richer model's design
    by :func:`gram_t` and Cholesky first (``(p, -1.0)``: rank and cond are taken later),
    the eigen pseudo-inverse where a pivot breaks down."""
    if not cfg.fast:
        return wls(nb, c0, w, cfg.rcond, work[:6], False)
    vidx, n = nb[2], nb[3]
    wc = work[13]
    for j in range(n):
        wc[j] = w[vidx[j]]
    G, R, Jt, V, _, T = work[:6]
    gram_t(work[11], work[12], n, c0, wc, work[14], G, R)
    if chol_solve(G, R, V, Jt, T):
        return G.shape[0], -1.0
    return wls(nb, c0, w, cfg.rcond, work[:6], False)


@njit(cache=True)
def block(
    nb: Neighbourhood,
    c0: int,
    sigma: float,
    cfg: Cfg,
    w: Array,
    Jp: Array,
    work: Work,
    J_out: Array,
) -> tuple[int, bool, float, int, int, float]:  # pragma: no cover - compiled
    """Fig. 4's loop for one block; ``w`` holds the start weights, ``Jp`` (N, d) the
    previous J.  Writes ``J_out`` (M, N) rows ``c0 : c0 + d``; ``w`` ends as the last
    solve's weights.  Returns (iterations, converged, sigma, flags, rank, cond)."""
    Jt, w_used = work[2], work[9]
    N, d = Jp.shape
    K = w.shape[0]
    sigma_used = sigma
    rank, cond = 0, math.nan
    for t in range(1, cfg.max_iter + 1):
        rank, cond = solve(nb, c0, w, cfg, work)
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
        sigma, anyw = reweight(nb, c0, Jt, sigma, cfg, w, work)
        if not anyw:
            for k in range(K):
                w[k] = w_used[k]
            return t, False, sigma_used, F_ALL_WEIGHTS_ZERO, rank, cond
        for a in range(N):
            for m in range(d):
                Jp[a, m] = Jt[a, m]
    return 0, False, sigma_used, 0, rank, cond


@njit(cache=True)
def model_start(
    nb: Neighbourhood,
    c0: int,
    cfg: Cfg,
    w: Array,
    Jp: Array,
    sigma: float,
    flags: int,
    work: Work,
) -> tuple[float, int]:  # pragma: no cover - compiled
    """A richer model's start scale after :func:`start`, statement for statement
    :func:`vmj.estimation.starts.model_scale`: under the ``residual`` rule ``sigma =
    factor 1.4826 med_k e_k`` of the residual norms of one weighted fit of the design on
    the start's weights (of ``J0`` itself, ``Jp``, for the warm start, whose weights then
    follow), under ``mad`` eq. (7) on those ``e_k``; a zero such scale (at most
    ``EXACT_FIT_REL`` of the largest ``||ds_k||``) keeps ``sigma`` (``ZERO_SCALE``)."""
    if cfg.mscale == 0:  # the paper's rule: start() already kept p neighbours
        return sigma, flags
    vidx, n = nb[2], nb[3]
    e, buf, x = work[6], work[8], work[10]
    Jt = Jp
    if cfg.start != 3:
        solve(nb, c0, w, cfg, work)
        Jt = work[2]
    residuals_t(work[11], work[12], vidx, n, c0, Jt, e, work[15], work[16])
    if cfg.mscale == 2:
        s = mad(e, vidx, n, buf)[0]
    else:
        for j in range(n):
            buf[j] = e[vidx[j]]
        s = cfg.mfactor * MAD_CONSTANT * median_sorted(buf, n)
    xmax = 0.0
    for j in range(n):
        xmax = max(xmax, x[vidx[j]])
    if s > EXACT_FIT_REL * xmax:
        sigma = s
    else:
        flags |= F_ZERO_SCALE
    if cfg.start == 3:
        for j in range(n):
            k = vidx[j]
            w[k] = weight(cfg.code, cfg.p, e[k] / sigma)
    return sigma, flags

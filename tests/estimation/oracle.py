"""The per-query reference IRLS: the test oracle of the core and a benchmark baseline.

:func:`irls_loop` runs the algorithm of :func:`vmj.estimation.irls.irls` (pair
weighting) one query at a time with ``np.median`` and ``np.linalg.lstsq`` on
``sqrt(W) dQ``, written independently of the numpy loop and the compiled kernel so that
both can be tested against it.  It borrows only the input checks and the final
bookkeeping (:func:`~vmj.estimation.result.finish`) from vmj.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.estimation.config import LoopOut
from vmj.estimation.irls import Init, Scale, check_stack, resolve, resolve_norm
from vmj.estimation.norms import Norm
from vmj.estimation.result import (
    COND_LIMIT,
    F_ALL_WEIGHTS_ZERO,
    F_INIT_DEGENERATE,
    F_NON_FINITE,
    F_TOO_FEW,
    F_ZERO_SCALE,
    INIT_CUTOFF,
    MAD_CONSTANT,
    MEANAD_CONSTANT,
    RCOND,
    SCALE_REL_TINY,
    TINY,
    Fit,
    finish,
)

__all__ = ["brute_knn", "brute_radius", "irls_loop"]


def _scale_of(v: Array) -> tuple[float, float, bool]:
    """Eq. (7) on ``v`` with the ZERO_SCALE fallbacks: ``(sigma, median, zero)``."""
    med = float(np.median(v))
    dev = np.abs(v - med)
    sig = MAD_CONSTANT * float(np.median(dev))
    floor = SCALE_REL_TINY * float(np.max(np.abs(v)))
    if sig > floor:
        return sig, med, False
    meanad = MEANAD_CONSTANT * float(np.sum(dev)) / len(v)
    return (meanad if meanad > floor else 1.0), med, True


def _start(
    q: Array, s: Array, norm: Norm, init: str, scale: str, J0: Array | None
) -> tuple[Array, float, int]:
    """One query's initial weights (eq. 8 or from ``J0``): ``(w, sigma, flags)``."""
    N = q.shape[1]
    flags = 0
    x = np.linalg.norm(s, axis=1)
    sig, med, zero = _scale_of(x)
    if zero:
        flags |= F_ZERO_SCALE
    if J0 is not None:
        e = np.linalg.norm(s - q @ J0.T, axis=1)
        if scale == "residual":
            sig_e, _, zero_e = _scale_of(e)
            sig = sig if zero_e else sig_e
        w = norm.weights(e / sig)
    elif init == "literal":
        w = (x <= INIT_CUTOFF * sig).astype(np.float64)
    elif init == "centred":
        w = (np.abs(x - med) <= INIT_CUTOFF * sig).astype(np.float64)
    else:
        w = np.ones(len(x))
    if np.count_nonzero(w > 0) < N:
        w = np.ones(len(x))
        flags |= F_INIT_DEGENERATE
    return w, sig, flags


def _one_query(
    q: Array,
    s: Array,
    norm: Norm,
    init: str,
    scale: str,
    tol: float,
    max_iter: int,
    J0: Array | None,
    rcond: float,
) -> tuple[Array, int, bool, int, float, float, int, Array]:
    """IRLS of one query's valid neighbours: ``(J, t, converged, flags, sigma, cond, rank, w)``."""
    M, N = s.shape[1], q.shape[1]
    w, sig, flags = _start(q, s, norm, init, scale, J0)
    J_prev = np.zeros((M, N)) if J0 is None else J0
    converged = False
    for t in range(1, max_iter + 1):
        sw = np.sqrt(w)[:, None]
        sol, _, rank, sv = np.linalg.lstsq(sw * q, sw * s, rcond=rcond)
        J = np.asarray(sol.T, dtype=np.float64)
        cond = float(sv[0] / sv[-1]) if rank == N else np.inf
        out = (J, t, int(rank), cond, w, sig)
        if float(np.linalg.norm(J - J_prev)) <= tol * max(float(np.linalg.norm(J)), TINY):
            converged = True
            break
        if t == max_iter:
            break
        e = np.linalg.norm(s - q @ J.T, axis=1)
        if scale == "residual":
            sig_e, _, zero_e = _scale_of(e)
            sig = sig if zero_e else sig_e
        w_new = norm.weights(e / sig)
        if not np.any(w_new > 0):
            flags |= F_ALL_WEIGHTS_ZERO
            break
        w, J_prev = w_new, J
    J_last, t_last, rank_last, cond_last, w_last, sig_last = out
    return J_last, t_last, converged, flags, sig_last, cond_last, rank_last, w_last


def irls_loop(
    dQ: Array,
    dS: Array,
    norm: Norm | str,
    *,
    valid: BoolArray | None = None,
    init: Init = "centred",
    scale: Scale = "fixed",
    tol: float = 1e-6,
    max_iter: int = 100,
    J0: Array | None = None,
    backend: Any = None,
    rcond: float = RCOND,
    cond_limit: float = COND_LIMIT,
) -> Fit:
    """The same algorithm as :func:`~vmj.estimation.irls.irls`, one query at a time.

    ``backend`` is accepted and ignored so that both functions take the same arguments.
    """
    del backend
    norm = resolve_norm(norm)
    resolve(norm, init=init, scale=scale, tol=tol, max_iter=max_iter, backend="numpy")
    if init == "ransac":
        raise VmjError("the reference loop has no ransac start (init='ransac' is irls's own)")
    dQ, dS, valid, J0, flags = check_stack(dQ, dS, valid, J0)
    B, K, N = dQ.shape
    M = dS.shape[2]
    J_out = np.zeros((B, M, N))
    it_out = np.zeros(B, dtype=np.int64)
    conv_out = np.zeros(B, dtype=bool)
    sigma_out = np.full(B, np.nan)
    cond_out = np.full(B, np.nan)
    rank_out = np.zeros(B, dtype=np.int64)
    w_out = np.zeros((B, K))
    for b in range(B):
        v = valid[b]
        if v.any():
            sigma_out[b] = _scale_of(np.linalg.norm(dS[b][v], axis=1))[0]
        if flags[b] & (F_NON_FINITE | F_TOO_FEW):
            continue
        J, t, conv, f, sig, cond, rank, w = _one_query(
            dQ[b][v],
            dS[b][v],
            norm,
            init,
            scale,
            tol,
            max_iter,
            None if J0 is None else J0[b],
            rcond,
        )
        J_out[b], it_out[b], conv_out[b], sigma_out[b] = J, t, conv, sig
        cond_out[b], rank_out[b] = cond, rank
        w_out[b][v] = w
        flags[b] |= f
    out = LoopOut(J_out, it_out, conv_out, flags, sigma_out, cond_out, rank_out, w_out)
    return finish(out, np.zeros_like(flags), valid, norm.inlier_weight(), cond_limit)


# ---------------------------------------------------------------- neighbour search
# Exhaustive references for vmj.estimation.neighbours, written independently of its
# search (no candidates, no partition, no tree): the full distance matrix in plain numpy
# and a stable sort, so rows are ordered by (distance, index).


def _distances(pts: Array, q_c: Array) -> Array:
    """``||q_c[b] - pts[p]||`` for every query and row ``(B, P)``."""
    pts = np.asarray(pts, dtype=np.float64)
    q_c = np.atleast_2d(np.asarray(q_c, dtype=np.float64))
    dist: Array = np.sqrt(((q_c[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2))
    return dist


def brute_knn(pts: Array, q_c: Array, k: int) -> tuple[IntArray, Array]:
    """The ``k`` nearest rows of ``pts`` to each query, ``(idx, dist)`` ``(B, k)``,
    sorted by distance, ties by the lower index."""
    dist = _distances(pts, q_c)
    order = np.argsort(dist, axis=1, kind="stable")[:, :k].astype(np.int64)
    return order, np.take_along_axis(dist, order, axis=1)


def brute_radius(pts: Array, q_c: Array, r: float) -> list[IntArray]:
    """Per query, the rows in the open ball ``||q_c - q_p|| < r``, sorted by distance, ties
    by the lower index."""
    out: list[IntArray] = []
    for d in _distances(pts, q_c):
        order = np.argsort(d, kind="stable").astype(np.int64)
        out.append(order[d[order] < r])
    return out

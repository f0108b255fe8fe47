"""The per-query reference IRLS: the test oracle and the benchmark baseline.

:func:`irls_loop` runs the algorithm of :func:`vmj.estimation.irls.irls` one query at a
time with ``np.median`` and ``np.linalg.lstsq`` on ``sqrt(W) dQ``, written
independently of the batched backends so that they can be tested against it.  Not
used by vmj itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vmj._types import Array, BoolArray
from vmj.errors import VmjError
from vmj.estimation.irls import Init, Scale, check_options, check_stack, resolve_norm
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

__all__ = ["irls_loop"]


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
    check_options(init, scale, tol, max_iter)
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
    return finish(
        J_out,
        it_out,
        conv_out,
        flags,
        sigma_out,
        cond_out,
        rank_out,
        w_out,
        valid,
        norm.inlier_weight(),
        cond_limit,
        N,
    )

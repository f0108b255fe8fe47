"""Online Jacobian filters: Kalman, maximum-correntropy Kalman, Broyden variants.

Pure functions on arrays, like :mod:`vmj.servo.secant`.  Each takes the last motion
``dq = q_t - q_{t-1}`` ``(N,)`` and the feature change ``ds = s_t - s_{t-1}`` ``(M,)``.

**The Kalman filters** (Qian and Su, ICRA 2002) keep the state ``x = vec(J)`` (the
rows of ``J`` stacked, ``M N`` entries) under a random walk ``x_t = x_{t-1} + w``,
``w ~ N(0, q I)``, measured by ``ds = H x + v``, ``H = I_M (kron) dq^T``,
``v ~ N(0, diag(r))`` (``r`` per feature row).  With a per-row noise the covariance
of ``x`` stays block diagonal, one ``N x N`` block a feature row, so every filter
here holds ``P`` as ``(M, N, N)`` and costs ``O(M N^2)`` a step (a dense
``MN x MN`` update would cost ``O(M^3 N^3)``).  ``J`` row ``i`` is the state block
of row ``i``: its innovation covariance is the scalar ``dq^T P_i dq + r_i``.

- :func:`kf_update`: the Kalman filter (predict ``P + q I``, update, Joseph form).
- :func:`mckf_update`: the maximum-correntropy Kalman filter (Chen, Liu, Zhao and
  Principe, Automatica 2017; used for UVS by Ren and Li): the prior and the
  measurement are whitened by Cholesky factors ``B_p``, ``B_r``; each whitened
  residual ``e`` gets the Gaussian-kernel weight ``G(e) = exp(-e^2 / (2 sigma^2))``;
  ``P~ = B_p C_x^-1 B_p^T``, ``R~ = B_r C_y^-1 B_r^T`` give the gain, and the state is
  iterated to a fixed point (relative change ``<= tol``, at most ``max_iter``
  passes); the covariance then takes the Joseph form with the gain and the true ``R``.
- :func:`rmckf_update`: its regularised variant (the public uncalibrated-visual-
  servoing code's ``GMCKF``): only the measurement residuals are weighted,
  ``R~ = B_r (C_y + eps^2 I)^-1 B_r^T`` (``eps`` = :data:`RMCKF_EPS` keeps ``R~``
  finite for a rejected row), iterated to a fixed point as MCKF (one pass is the
  public code's).
- :func:`dynamic_broyden_update`: Piepmeier's dynamic Broyden update for a moving
  target, ``J <- J + alpha (ds - J dq - ds_target) dq^T / (dq^T dq)``, where
  ``ds_target`` is the part of ``ds`` caused by the target's own motion.

Broyden with a forgetting factor is the exponentially weighted RLS of Hosoda and
Asada, :func:`vmj.servo.secant.rls_update`.

A motion with ``||dq|| <= MIN_STEP`` (or a non-finite one) measures nothing: the
filters then only predict (``P + q I``).  A feature row with a non-finite ``ds`` (a
lost marker) is not measured this step: its block is only predicted.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray
from vmj.params import Interval, Table
from vmj.servo.secant import MIN_STEP

__all__ = [
    "FILTER_CONSTRAINTS",
    "KERNEL_FLOOR",
    "RMCKF_EPS",
    "dynamic_broyden_update",
    "kf_update",
    "mckf_update",
    "prior_blocks",
    "rmckf_update",
]

#: the regulariser of RMCKF's measurement weights (the public code's 0.001)
RMCKF_EPS = 1e-3
#: the smallest state weight of MCKF (``C_x`` is inverted: a weight of 0 would make
#: ``P~`` infinite)
KERNEL_FLOOR = 1e-12

_POSITIVE = [Interval(float, 0, None, closed="neither")]

#: the rules of the filters' parameters
FILTER_CONSTRAINTS: Table = {
    "process_noise": [Interval(float, 0, None)],
    "measurement_noise": _POSITIVE,
    "kernel_bw": _POSITIVE,
    "fpi_tol": _POSITIVE,
    "fpi_max_iter": [Interval(int, 1, None)],
}


def prior_blocks(M: int, N: int, variance: float) -> Array:
    """The initial covariance ``(M, N, N)``: ``variance * I`` for every row."""
    return np.broadcast_to(variance * np.eye(N), (M, N, N)).copy()


# the parameters are checked once, by the options (FILTER_CONSTRAINTS), not every step


def _measured(dq: Array, ds: Array) -> BoolArray | None:
    """The feature rows this motion measures; None when it measures nothing."""
    nq = float(dq @ dq)
    if not (math.isfinite(nq) and nq > MIN_STEP * MIN_STEP):
        return None
    ok: BoolArray = np.isfinite(ds)
    return ok if bool(ok.any()) else None


def _joseph(Pp: Array, K: Array, u: Array, dq: Array, r: Array) -> Array:
    """``(I - K dq^T) Pp (I - K dq^T)^T + r K K^T`` per block, expanded with
    ``u = Pp dq``: ``Pp - K u^T - u K^T + (dq^T u + r) K K^T = Pp + [K g] [g K]^T`` with
    ``g = (dq^T u + r) K / 2 - u`` (one small product a block, no N x N products)."""
    M, N = K.shape
    left, right = np.empty((M, N, 2)), np.empty((M, 2, N))
    left[:, :, 0] = right[:, 1] = K
    left[:, :, 1] = right[:, 0] = (0.5 * (u @ dq + r))[:, None] * K - u
    P: Array = np.matmul(left, right)
    P += Pp
    return P


@functools.cache
def _eye(n: int) -> Array:
    eye = np.eye(n)
    eye.flags.writeable = False
    return eye


def _inputs(
    J: Array, P: Array, dq: Array, ds: Array, q: float, r: float | Array
) -> tuple[Array, Array, Array, Array, Array]:
    """The arrays as float64, ``r`` per row, and the predicted covariance ``P + q I``."""
    J = np.asarray(J, dtype=np.float64)
    Pp = np.asarray(P, dtype=np.float64) + q * _eye(J.shape[1])
    dq = np.asarray(dq, dtype=np.float64)
    ds = np.asarray(ds, dtype=np.float64)
    if np.ndim(r) == 0:
        rr = np.full(J.shape[0], float(r))
    else:
        rr = np.asarray(r, dtype=np.float64).reshape(J.shape[0])
    return J, Pp, dq, ds, rr


def kf_update(
    J: Array, P: Array, dq: Array, ds: Array, q: float, r: float | Array
) -> tuple[Array, Array]:
    """One Kalman step of ``(J (M, N), P (M, N, N))``; returns new arrays."""
    J, Pp, dq, ds, rr = _inputs(J, P, dq, ds, q, r)
    rows = _measured(dq, ds)
    if rows is None:
        return J.copy(), Pp
    u = Pp @ dq  # (M, N)
    K = u / (u @ dq + rr)[:, None]
    y = ds - J @ dq
    if not rows.all():
        K[~rows] = 0.0
        y[~rows] = 0.0
    return J + K * y[:, None], _joseph(Pp, K, u, dq, rr)


def _kernel(e: Array, bw: float) -> Array:
    w: Array = np.exp((e * e) * (-0.5 / (bw * bw)))
    return w


def _fixed_point(
    J: Array, y: Array, gain: Callable[[Array], Array], tol: float, max_iter: int
) -> tuple[Array, Array, int]:
    """Iterate ``x = x^- + K(x) (z - H x^-)`` from ``x = x^-`` until the relative change
    is ``<= tol`` (at most ``max_iter`` passes); ``(x, K, passes)``."""
    x = K = J  # K: set by the first pass
    tiny = np.finfo(float).tiny
    norm_x = float(np.vdot(J, J))
    for n in range(1, max_iter + 1):
        K = gain(x)
        x_new = J + K * y[:, None]
        d = x_new - x
        change = math.sqrt(float(np.vdot(d, d)) / max(norm_x, tiny))
        x = x_new
        if change <= tol:
            return x, K, n
        norm_x = float(np.vdot(x, x))
    return x, K, max_iter


def _residual(J: Array, dq: Array, ds: Array, rows: BoolArray) -> tuple[Array, Array]:
    """``(z, y)``: the measurement with unmeasured rows at 0, and the prior's innovation."""
    if rows.all():
        return ds, ds - J @ dq
    z = np.where(rows, ds, 0.0)
    return z, np.where(rows, ds - J @ dq, 0.0)


def mckf_update(
    J: Array,
    P: Array,
    dq: Array,
    ds: Array,
    q: float,
    r: float | Array,
    bw: float,
    tol: float = 0.01,
    max_iter: int = 100,
) -> tuple[Array, Array, int]:
    """One maximum-correntropy Kalman step; ``(J, P, fixed-point passes)``."""
    J, Pp, dq, ds, rr = _inputs(J, P, dq, ds, q, r)
    rows = _measured(dq, ds)
    if rows is None:
        return J.copy(), Pp, 0
    u = Pp @ dq
    inv_sr = 1.0 / np.sqrt(rr)
    z, y = _residual(J, dq, ds, rows)
    on = 1.0 if z is ds else rows.astype(np.float64)  # z is ds: every row measured
    whiten: list[Any] = []  # B_p, B_p^-1, B_p^T dq: made when a pass needs them

    def gain(x: Array) -> Array:
        c_y = on * _kernel((z - x @ dq) * inv_sr, bw)  # of B_r^-1 (z - H x)
        if x is J:  # the first pass: B_p^-1 (x^- - x) = 0, every state weight is 1
            Pdq, dPd = u, u @ dq
        else:
            if not whiten:
                L = np.linalg.cholesky(Pp)  # B_p, block by block
                whiten.extend((L, np.linalg.inv(L), (dq @ L)[:, :, None]))
            L, L_inv, Ltdq = whiten
            e_x = L_inv @ (J - x)[:, :, None]  # B_p^-1 (x^- - x)
            w = Ltdq / np.maximum(_kernel(e_x, bw), KERNEL_FLOOR)
            Pdq, dPd = (L @ w)[:, :, 0], (Ltdq * w).sum(axis=(1, 2))  # P~ dq, dq^T P~ dq
        # K = P~ dq / (dq^T P~ dq + r / c_y), with c_y as a factor (c_y = 0: K = 0)
        K: Array = (c_y[:, None] * Pdq) / (c_y * dPd + rr)[:, None]
        return K

    x, K, n = _fixed_point(J, y, gain, tol, max_iter)
    return x, _joseph(Pp, K, u, dq, rr), n


def rmckf_update(
    J: Array,
    P: Array,
    dq: Array,
    ds: Array,
    q: float,
    r: float | Array,
    bw: float,
    tol: float = 0.01,
    max_iter: int = 100,
    eps: float = RMCKF_EPS,
) -> tuple[Array, Array, int]:
    """One regularised maximum-correntropy Kalman step; ``(J, P, fixed-point passes)``."""
    J, Pp, dq, ds, rr = _inputs(J, P, dq, ds, q, r)
    rows = _measured(dq, ds)
    if rows is None:
        return J.copy(), Pp, 0
    u = Pp @ dq
    dPd = u @ dq
    inv_sr = 1.0 / np.sqrt(rr)
    z, y = _residual(J, dq, ds, rows)
    on = 1.0 if z is ds else rows.astype(np.float64)  # z is ds: every row measured

    def gain(x: Array) -> Array:
        c_y = on * (_kernel((z - x @ dq) * inv_sr, bw) + eps * eps)
        K: Array = (c_y[:, None] * u) / (c_y * dPd + rr)[:, None]
        return K

    x, K, n = _fixed_point(J, y, gain, tol, max_iter)
    return x, _joseph(Pp, K, u, dq, rr), n


def dynamic_broyden_update(
    J: Array, dq: Array, ds: Array, ds_target: Array, alpha: float = 1.0
) -> Array:
    """Piepmeier's dynamic Broyden step: the secant of ``ds - ds_target`` (``(M,)``,
    the feature change the target's own motion caused); returns a new array."""
    J = np.asarray(J, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    d = np.asarray(ds, dtype=np.float64) - np.asarray(ds_target, dtype=np.float64)
    nq = float(dq @ dq)
    if not np.sqrt(nq) > MIN_STEP or not (np.all(np.isfinite(dq)) and np.all(np.isfinite(d))):
        return J.copy()
    return J + (alpha / nq) * np.outer(d - J @ dq, dq)

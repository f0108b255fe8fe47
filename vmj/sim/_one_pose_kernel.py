"""One pose's kinematics and sure-visible projection compiled (numba, ``cache=True``).

The operations of :mod:`vmj.sim.one_pose`'s float paths in their order, on float64
scalars (IEEE arithmetic, no fused multiply-adds: the same bits); imported by
:mod:`vmj.sim.one_pose` only, and only in a process that has loaded numba already.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from vmj._types import Array

__all__ = ["forward", "sure"]


@njit(cache=True)
def _times(cols: Array, t: Array, C: Array) -> None:  # pragma: no cover - compiled
    """``[R | t] @ C`` in place: ``cols[k]`` the columns of R, ``t`` (3,)."""
    a0, a1, a2 = cols[0, 0], cols[0, 1], cols[0, 2]
    b0, b1, b2 = cols[1, 0], cols[1, 1], cols[1, 2]
    c0, c1, c2 = cols[2, 0], cols[2, 1], cols[2, 2]
    t[0] = t[0] + a0 * C[0, 3] + b0 * C[1, 3] + c0 * C[2, 3]
    t[1] = t[1] + a1 * C[0, 3] + b1 * C[1, 3] + c1 * C[2, 3]
    t[2] = t[2] + a2 * C[0, 3] + b2 * C[1, 3] + c2 * C[2, 3]
    for k in range(3):
        cols[k, 0] = a0 * C[0, k] + b0 * C[1, k] + c0 * C[2, k]
        cols[k, 1] = a1 * C[0, k] + b1 * C[1, k] + c1 * C[2, k]
        cols[k, 2] = a2 * C[0, k] + b2 * C[1, k] + c2 * C[2, k]


@njit(cache=True)
def forward(
    consts: Array,
    end: Array,
    cos: Array,
    sin: Array,
    R: Array,
    t: Array,
    axes: Array,
    origins: Array,
) -> None:  # pragma: no cover - compiled
    """The chain's pose into ``R`` (3, 3) and ``t`` (3,); each joint's axis and origin
    into ``axes``, ``origins`` (N, 3) when they have rows."""
    cols = np.eye(3)
    t[:] = 0.0
    keep = axes.shape[0] > 0
    for j in range(consts.shape[0]):
        _times(cols, t, consts[j])
        if keep:
            for i in range(3):
                axes[j, i] = cols[2, i]
                origins[j, i] = t[i]
        c, s = cos[j], sin[j]
        for i in range(3):
            a, b = cols[0, i], cols[1, i]
            cols[0, i] = a * c + b * s
            cols[1, i] = b * c - a * s
    _times(cols, t, end)
    for i in range(3):
        for k in range(3):
            R[i, k] = cols[k, i]


@njit(cache=True)
def sure(
    intr: tuple[float, float, float, float, float, float, float],
    x: Array,
    y: Array,
    z: Array,
    u: Array,
    v: Array,
    ok: Array,
) -> bool:  # pragma: no cover - compiled
    """Centre pixels into ``u``, ``v`` and the sure-visible test into ``ok`` (L,) of the
    camera-frame centres ``x, y, z``; False when a marker is in doubt or at depth 0."""
    fx, fy, cx, cy, h, W, H = intr
    fxh, fyh = fx * h, fy * h
    for i in range(x.shape[0]):
        xi, yi, zi = x[i], y[i], z[i]
        if zi == 0.0:
            return False
        iz = 1.0 / zi
        ui, vi = fx * xi * iz + cx, fy * yi * iz + cy
        zh = zi - h if zi > h else math.nan
        ru, rv = fxh * (zi + abs(xi)) / (zi * zh), fyh * (zi + abs(yi)) / (zi * zh)
        good = zi > h and ui - ru >= 0 and ui + ru <= W and vi - rv >= 0 and vi + rv <= H
        if not good and zi > 0 and 0 <= ui <= W and 0 <= vi <= H:
            return False
        u[i], v[i], ok[i] = ui, vi, good
    return True

"""One pose (a servo step): its kinematics and its sure-visible projection without arrays.

:func:`forward_one` is :meth:`vmj.sim.urdf.UrdfArm._forward` of one pose and
:func:`sure_one` :func:`vmj.sim.features._project_visible`'s test of one pose, each
operation for operation the array path's (IEEE arithmetic rounds alike, so the bits are
the batch's): on Python floats, or compiled (:mod:`vmj.sim._one_pose_kernel`) in a
process that has loaded numba already (a servo loop's compiled estimator: the same
bits, without the interpreter's cost; a process without numba never imports it here).
"""

from __future__ import annotations

import sys
from types import ModuleType
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray

__all__ = ["compiled", "forward_one", "sure_one"]


def compiled() -> ModuleType | None:
    """The compiled twin when numba is loaded and importable, else None."""
    if "numba" not in sys.modules:
        return None
    try:
        from vmj.sim import _one_pose_kernel
    except ImportError:  # pragma: no cover - numba half installed
        return None
    return _one_pose_kernel


def forward_one(
    plan: tuple[Any, ...], end: tuple[list[Any], Array], q: Array, keep_axes: bool, fast: bool
) -> tuple[Array, Array, Array, Array]:
    """:meth:`UrdfArm._forward` of one pose ``q`` ``(1, N)``: ``plan`` the arm's constants
    (arrays, lists, stacked), ``end`` the end transform (lists, array); ``fast``: the
    compiled twin if there is one."""
    N = q.shape[1]
    axes = np.empty((1, N, 3)) if keep_axes else np.empty((0, 0, 3))
    origins = np.empty((1, N, 3)) if keep_axes else np.empty((0, 0, 3))
    cos, sin = np.cos(q[0]), np.sin(q[0])  # elementwise: the same values
    kernel = compiled() if fast else None
    if kernel is not None:
        R, t = np.empty((3, 3, 1)), np.empty((3, 1))
        none = np.empty((0, 3))
        ax, org = (axes[0], origins[0]) if keep_axes else (none, none)
        kernel.forward(plan[4], end[1], cos, sin, R[:, :, 0], t[:, 0], ax, org)
        return R, t, axes, origins
    cols = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    tt = [0.0, 0.0, 0.0]
    cs, sn = cos.tolist(), sin.tolist()
    for j, C in enumerate(plan[2]):
        cols, tt = _times_constant_one(cols, tt, C)
        if keep_axes:
            axes[0, j] = cols[2]
            origins[0, j] = tt
        a, b, c, s = cols[0], cols[1], cs[j], sn[j]
        cols = [[a[i] * c + b[i] * s for i in range(3)], [b[i] * c - a[i] * s for i in range(3)],
                cols[2]]  # fmt: skip
    cols, tt = _times_constant_one(cols, tt, end[0])
    R = np.ascontiguousarray(np.array(cols).T)[:, :, None]  # the batch's layout
    return R, np.array(tt)[:, None], axes, origins


def _times_constant_one(
    cols: list[list[float]], t: list[float], C: list[list[float]]
) -> tuple[list[list[float]], list[float]]:
    """``[R | t] @ C`` of one pose (:func:`vmj.sim.urdf._times_constant`)."""
    a, b, c = cols
    t = [t[i] + a[i] * C[0][3] + b[i] * C[1][3] + c[i] * C[2][3] for i in range(3)]
    new = [[a[i] * C[0][k] + b[i] * C[1][k] + c[i] * C[2][k] for i in range(3)] for k in range(3)]
    return new, t


def sure_one(
    intr: tuple[float, float, float, float, float, float, float],
    x: Array,
    y: Array,
    z: Array,
    fast: bool = True,
) -> tuple[Array, Array, BoolArray] | None:
    """Centre pixels ``u, v`` and the sure-visible test ``(1, L)`` of one pose's centres
    ``x, y, z`` ``(1, L)`` (``intr``: fx, fy, cx, cy, the half-diagonal, width - 1,
    height - 1), when no marker is in doubt and no centre is at depth 0 (None: the array
    path decides)."""
    kernel = compiled() if fast else None
    if kernel is not None:
        L = x.shape[1]
        u, v, ok = np.empty((1, L)), np.empty((1, L)), np.empty((1, L), dtype=bool)
        if kernel.sure(intr, x[0], y[0], z[0], u[0], v[0], ok[0]):
            return u, v, ok
        return None
    fx, fy, cx, cy, h, W, H = intr
    fxh, fyh = fx * h, fy * h
    us, vs, sure = [], [], []
    for xi, yi, zi in zip(x[0].tolist(), y[0].tolist(), z[0].tolist(), strict=True):
        if zi == 0.0:
            return None
        iz = 1.0 / zi
        ui, vi = fx * xi * iz + cx, fy * yi * iz + cy
        zh = zi - h if zi > h else float("nan")
        ru, rv = fxh * (zi + abs(xi)) / (zi * zh), fyh * (zi + abs(yi)) / (zi * zh)
        ok = zi > h and ui - ru >= 0 and ui + ru <= W and vi - rv >= 0 and vi + rv <= H
        if not ok and zi > 0 and 0 <= ui <= W and 0 <= vi <= H:
            return None  # the centre is in the image, a corner may not be: in doubt
        us.append(ui)
        vs.append(vi)
        sure.append(ok)
    return np.array([us]), np.array([vs]), np.array([sure], dtype=bool)

"""Vectorised standard (Spong) Denavit-Hartenberg kinematics.

Every function takes arrays and returns arrays; nothing here knows about files,
PyBullet or the command line.  Convention: ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``
with ``theta_i = q_i + offset_i``.
"""

from __future__ import annotations

import functools

import numpy as np

from vmj._types import Array

__all__ = [
    "chain",
    "dh_pose_soa",
    "dh_transforms",
    "invert_transforms",
    "matrix_to_rpy",
    "rpy_matrix",
    "transform",
    "transform_cached",
]


def dh_transforms(theta: Array, d: Array, a: Array, alpha: Array) -> Array:
    """Homogeneous DH transforms.

    ``theta`` has shape ``(P, n)``; ``d``, ``a``, ``alpha`` shape ``(n,)``.
    Returns ``(P, n, 4, 4)``.
    """
    theta = np.asarray(theta, dtype=np.float64)
    ct, st = np.cos(theta), np.sin(theta)
    ca, sa = np.cos(alpha), np.sin(alpha)
    shape = (*theta.shape, 4, 4)
    T = np.zeros(shape)
    T[..., 0, 0] = ct
    T[..., 0, 1] = -st * ca
    T[..., 0, 2] = st * sa
    T[..., 0, 3] = a * ct
    T[..., 1, 0] = st
    T[..., 1, 1] = ct * ca
    T[..., 1, 2] = -ct * sa
    T[..., 1, 3] = a * st
    T[..., 2, 1] = sa
    T[..., 2, 2] = ca
    T[..., 2, 3] = d
    T[..., 3, 3] = 1.0
    return T


def chain(transforms: Array) -> Array:
    """Cumulative products along axis -3: ``(P, n, 4, 4)`` -> frames ``(P, n + 1, 4, 4)``.

    Frame 0 (the base) is the identity; frame ``i`` is ``T_1 ... T_i``.
    """
    P, n = transforms.shape[:2]
    frames = np.empty((P, n + 1, 4, 4))
    frames[:, 0] = np.eye(4)
    for i in range(n):
        frames[:, i + 1] = frames[:, i] @ transforms[:, i]
    return frames


def invert_transforms(T: Array) -> Array:
    """Inverse of rigid transforms ``(..., 4, 4)``."""
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    inv = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    inv[..., :3, :3] = Rt
    inv[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    inv[..., 3, 3] = 1.0
    return inv


def rpy_matrix(roll: float, pitch: float, yaw: float) -> Array:
    """URDF convention: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]], dtype=np.float64)
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]], dtype=np.float64)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]], dtype=np.float64)
    return Rz @ Ry @ Rx


def transform(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> Array:
    """A 4x4 transform from a translation and URDF roll-pitch-yaw."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(*rpy)
    T[:3, 3] = xyz
    return T


def transform_cached(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> Array:
    """:func:`transform`, a copy of the one computed first for the same bits of ``xyz`` and
    ``rpy`` (the last 64 kept: a camera mount, asked for at every step)."""
    return _transform_of(np.asarray([*xyz, *rpy], dtype=np.float64).tobytes()).copy()


@functools.lru_cache(maxsize=64)
def _transform_of(key: bytes) -> Array:
    v = np.frombuffer(key)  # by the bytes: 0.0 and -0.0 are two keys
    return transform((v[0], v[1], v[2]), (v[3], v[4], v[5]))


def matrix_to_rpy(R: Array) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_matrix` (URDF roll-pitch-yaw), away from pitch = +-pi/2."""
    pitch = float(np.arcsin(-np.clip(R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def dh_pose_soa(
    theta: Array, d: Array, a: Array, alpha: Array, T_end: Array | None = None
) -> tuple[Array, Array]:
    """The end pose of a DH chain, in struct-of-arrays layout for speed.

    Returns ``R (3, 3, P)`` and ``t (3, P)`` of ``T_1 ... T_n @ T_end``.  Equal to
    ``chain(dh_transforms(...))[:, -1] @ T_end`` (a test checks it); about 5x
    faster for large ``P`` because it multiplies whole columns instead of looping
    over small 4x4 matrices.
    """
    theta = np.asarray(theta, dtype=np.float64)
    P, n = theta.shape
    R = np.zeros((3, 3, P))
    R[0, 0] = R[1, 1] = R[2, 2] = 1.0
    t = np.zeros((3, P))
    for i in range(n):
        ct, st = np.cos(theta[:, i]), np.sin(theta[:, i])
        ca, sa = float(np.cos(alpha[i])), float(np.sin(alpha[i]))
        # columns of this joint's rotation (each a P-vector or a scalar)
        c0 = (ct, st, 0.0)
        c1 = (-st * ca, ct * ca, sa)
        c2 = (st * sa, -ct * sa, ca)
        off = (a[i] * ct, a[i] * st, d[i])
        t = t + sum(R[:, j] * off[j] for j in range(3))
        R = np.stack([sum(R[:, j] * col[j] for j in range(3)) for col in (c0, c1, c2)], axis=1)
    if T_end is not None:
        t = t + np.einsum("ijp,j->ip", R, T_end[:3, 3])
        R = np.einsum("ijp,jk->ikp", R, T_end[:3, :3])
    return R, t

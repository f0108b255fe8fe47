"""The geometric feature source and the exact visual-motor Jacobian.

``s = F(q)``: pixel coordinates (u_0, v_0, u_1, v_1, ...) of the marker centres,
from vectorised forward kinematics and exact pinhole projection.  A marker is
visible when it is in front of the camera and all four of its corners project
inside the image (the condition under which the image source can detect it).
Lost markers have ``visible = False`` and both coordinates 0 (the paper's
convention for Type-1 outliers).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from vmj.base.camera import points_in_camera, project, projection_jacobian_wrt_joints
from vmj.scene import Scene

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
FeatureFn = Callable[[Array], Array]


def _in_image(uv: Array, width: int, height: int) -> BoolArray:
    finite = np.all(np.isfinite(uv), axis=-1)
    with np.errstate(invalid="ignore"):
        inside = (uv[..., 0] >= 0) & (uv[..., 0] <= width - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= height - 1)
    return finite & inside


def visibility(scene: Scene, q: Array, T_world_cam: Array | None = None) -> BoolArray:
    """``(P, L)``: marker fully in view (all four corners inside the image, in front)."""
    assert scene.markers is not None
    intr = scene.intrinsics
    T = scene.camera_poses(q) if T_world_cam is None else T_world_cam
    corners = scene.markers.corners().reshape(-1, 3)
    pc = points_in_camera(T, corners)
    uv = project(pc, intr.fx, intr.fy, intr.cx, intr.cy)
    ok = _in_image(uv, intr.width, intr.height).reshape(T.shape[0], scene.markers.n, 4)
    return np.all(ok, axis=-1)


def geometric_features(
    scene: Scene,
    q: Array,
    noise_px: float = 0.0,
    rng: np.random.Generator | None = None,
) -> tuple[Array, BoolArray]:
    """Features ``(P, 2L)`` and visibility ``(P, L)`` for joint rows ``q`` ``(P, N)``.

    Gaussian noise of standard deviation ``noise_px`` is added to visible markers
    (drawn from ``rng`` for every coordinate, visible or not, so that the noise of
    one row does not depend on which markers another row sees).
    """
    assert scene.markers is not None
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    intr = scene.intrinsics
    T = scene.camera_poses(q)
    pc = points_in_camera(T, scene.markers.centres_array)
    uv = project(pc, intr.fx, intr.fy, intr.cx, intr.cy)  # (P, L, 2)
    vis = visibility(scene, q, T)
    if noise_px > 0:
        if rng is None:
            raise ValueError("noise_px > 0 needs an rng")
        uv = uv + rng.normal(0.0, noise_px, size=uv.shape)
    uv = np.where(vis[..., None], uv, 0.0)
    return uv.reshape(q.shape[0], -1), vis


def exact_jacobian(scene: Scene, q: Array) -> Array:
    """Analytic ``J = ds/dq`` ``(P, 2L, N)`` of the noise-free geometric source.

    Rows of markers that are not visible are 0 (their features are held at 0).
    """
    assert scene.markers is not None
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    frames = scene.robot.frames(q)
    n = scene.n_joints
    axes = frames[:, :n, :3, 2]
    origins = frames[:, :n, :3, 3]
    T = frames[:, -1] @ scene.T_tool_cam
    intr = scene.intrinsics
    J = projection_jacobian_wrt_joints(T, axes, origins, scene.markers.centres_array, intr.fx, intr.fy)
    vis = visibility(scene, q, T)
    return np.where(np.repeat(vis, 2, axis=1)[..., None], J, 0.0)


def central_difference_jacobian(
    features: FeatureFn,
    q: Array,
    h: float,
) -> Array:
    """``(P, M, N)`` by orthogonal motions of each joint: ``(F(q + h e_j) - F(q - h e_j)) / 2h``.

    ``features`` maps ``(B, N)`` joint rows to ``(B, M)`` features; all ``2 N P``
    displaced configurations go through it in one call.
    """
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    P, N = q.shape
    steps = np.eye(N) * h
    plus = (q[:, None, :] + steps[None]).reshape(-1, N)
    minus = (q[:, None, :] - steps[None]).reshape(-1, N)
    s = features(np.concatenate([plus, minus]))
    M = s.shape[1]
    sp = s[: P * N].reshape(P, N, M)
    sm = s[P * N :].reshape(P, N, M)
    return np.swapaxes((sp - sm) / (2 * h), 1, 2)


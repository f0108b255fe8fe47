"""The geometric feature source and the exact visual-motor Jacobian.

``s = F(q)``: pixel coordinates (u_0, v_0, u_1, v_1, ...) of the marker centres,
from vectorised forward kinematics and exact pinhole projection.  A marker is
visible when it is in front of the camera and all four of its corners project
inside the image (the condition under which the image source can detect it).
Pixels go through the lens's radial distortion (``Intrinsics.k1, k2``; none by default).
Lost markers have ``visible = False`` and both coordinates 0 (the paper's
convention for Type-1 outliers).
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array, BoolArray, FeatureMap, FeatureSource
from vmj.errors import VmjError
from vmj.params import check
from vmj.sim.camera import (
    distort,
    distortion_jacobian,
    projection_jacobian_moving_points,
    projection_jacobian_wrt_joints,
    undistort,
)
from vmj.sim.one_pose import sure_one
from vmj.sim.scene import SOURCE_CONSTRAINTS, Intrinsics, Scene

__all__ = [
    "camera_points",
    "central_difference_jacobian",
    "exact_jacobian",
    "geometric_features",
    "lens_map",
    "lens_pixels",
    "orthogonal_motion_jacobian",
    "visibility",
]


def _in_image(u: Array, v: Array, z: Array, width: int, height: int) -> BoolArray:
    with np.errstate(invalid="ignore"):
        return (z > 0) & (u >= 0) & (u <= width - 1) & (v >= 0) & (v <= height - 1)


def camera_points(scene: Scene, q: Array, points: Array) -> tuple[Array, Array, Array]:
    """Camera-frame coordinates ``x, y, z`` ``(P, L)`` of marker points ``(L, 3)``.

    Struct-of-arrays forward kinematics and one GEMM for all poses and points.  The
    points are in the world (eye-in-hand camera) or in the tool frame (eye-to-hand).
    """
    P, L = q.shape[0], points.shape[0]
    if scene.camera == "world":
        R, t = scene.robot.pose_soa(q)  # the tool, which carries the board
        C = scene.T_world_cam
        Rc, tc = C[:3, :3].T, C[:3, 3]
        # camera <- tool: Rc (R X + t - tc) for every pose
        Rct = np.einsum("ij,jkp->pik", Rc, R)  # (P, 3, 3)
        A = np.empty((P, 3, 4))
        A[:, :, :3] = Rct
        A[:, :, 3] = (Rc @ (t - tc[:, None])).T
    else:
        R, t = scene.robot.pose_soa(q, scene.T_tool_cam)
        A = np.empty((P, 3, 4))
        A[:, :, :3] = np.transpose(R, (2, 1, 0))  # rows: camera axes in world
        A[:, :, 3] = -np.einsum("jip,jp->pi", R, t)
    Xh = np.empty((4, L))  # the points, homogeneous
    Xh[:3], Xh[3] = points.T, 1.0
    pc = (A.reshape(P * 3, 4) @ Xh).reshape(P, 3, L)
    return pc[:, 0], pc[:, 1], pc[:, 2]


def lens_pixels(intr: Intrinsics, x: Array, y: Array, z: Array) -> tuple[Array, Array]:
    """Pixels of camera-frame points (``z > 0``; ``nan`` where the division fails),
    through the lens's radial distortion (:func:`vmj.sim.camera.distort`)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        xn, yn = distort(x / z, y / z, intr.k1, intr.k2)
    return intr.fx * xn + intr.cx, intr.fy * yn + intr.cy


def lens_map(intr: Intrinsics) -> tuple[int, Array, Array]:
    """Where each pixel of the distorted image comes from in an undistorted (pinhole)
    image padded by ``pad`` px on every side: ``pad`` and the maps ``u, v`` ``(H, W)``
    (float64, for ``cv2.remap``; the padding covers the wider field a barrel lens sees)."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    x, y = undistort((u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, intr.k1, intr.k2)
    mu, mv = intr.fx * x + intr.cx, intr.fy * y + intr.cy
    out = max(-mu.min(), mu.max() - (intr.width - 1), -mv.min(), mv.max() - (intr.height - 1))
    pad = int(np.ceil(max(float(out), 0.0))) + 2
    return pad, mu + pad, mv + pad


def _project_visible(scene: Scene, q: Array) -> tuple[Array, Array, BoolArray]:
    """Centre pixels ``u, v`` ``(P, L)`` and full-marker visibility ``(P, L)``.

    A marker is visible when its centre is in front of the camera and its four
    corners project inside the image.  Projecting the corners of every marker
    would cost four times the centres, so they are projected only where the
    answer is in doubt: a corner lies within ``f h (z + |x|) / (z (z - h))`` px of
    the centre's image (``h`` the half-diagonal, ``x, y, z`` the centre in the
    camera frame), so a centre farther than that from every border is visible
    and one outside the image is not.  With lens distortion that bound does not
    hold: every centre in the image is in doubt.
    """
    assert scene.markers is not None
    intr = scene.intrinsics
    markers = scene.markers
    x, y, z = camera_points(scene, q, markers.centres_array)
    h = markers.size / np.sqrt(2.0)
    one = _sure_one(intr, float(h), x, y, z) if q.shape[0] == 1 and not intr.distorted else None
    if one is not None:
        return one
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_z = 1.0 / z
        u = intr.fx * x * inv_z + intr.cx
        v = intr.fy * y * inv_z + intr.cy
        zh = np.where(z > h, z - h, np.nan)
        ru = intr.fx * h * (z + np.abs(x)) / (z * zh)
        rv = intr.fy * h * (z + np.abs(y)) / (z * zh)
    W, H = intr.width - 1, intr.height - 1
    with np.errstate(invalid="ignore"):
        sure = (z > h) & (u - ru >= 0) & (u + ru <= W) & (v - rv >= 0) & (v + rv <= H)
    if intr.distorted:
        u, v = lens_pixels(intr, x, y, z)
        sure[:] = False
    centre_in = _in_image(u, v, z, intr.width, intr.height)
    doubt = centre_in & ~sure
    vis = sure.copy()
    rows = np.flatnonzero(doubt.any(axis=1))
    if rows.size:
        L = markers.n
        cx_, cy_, cz_ = camera_points(scene, q[rows], markers.corners().reshape(-1, 3))
        if intr.distorted:
            cu, cv = lens_pixels(intr, cx_, cy_, cz_)
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                cu = intr.fx * cx_ / cz_ + intr.cx
                cv = intr.fy * cy_ / cz_ + intr.cy
        ok = _in_image(cu, cv, cz_, intr.width, intr.height).reshape(rows.size, L, 4).all(axis=-1)
        vis[rows] = np.where(doubt[rows], ok & (z[rows] > 0), vis[rows])
    return u, v, vis


def _sure_one(
    intr: Intrinsics, h: float, x: Array, y: Array, z: Array, fast: bool = True
) -> tuple[Array, Array, BoolArray] | None:
    """:func:`_project_visible` of one pose ``(1, L)`` without arrays, the same operations
    in the same order (:func:`vmj.sim.one_pose.sure_one`; ``fast``: compiled if numba is
    loaded), when no marker is in doubt and no centre is at depth 0 (None: the array path
    decides)."""
    W, H = float(intr.width - 1), float(intr.height - 1)
    return sure_one((intr.fx, intr.fy, intr.cx, intr.cy, h, W, H), x, y, z, fast)


def _visibility_by_corners(scene: Scene, q: Array) -> BoolArray:
    """The visibility rule evaluated on every corner (the slow, obvious way; tests)."""
    assert scene.markers is not None
    intr = scene.intrinsics
    L = scene.markers.n
    x, y, z = camera_points(scene, q, scene.markers.corners().reshape(-1, 3))
    if intr.distorted:
        u, v = lens_pixels(intr, x, y, z)
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            u = intr.fx * x / z + intr.cx
            v = intr.fy * y / z + intr.cy
    _, _, zc = camera_points(scene, q, scene.markers.centres_array)
    ok = _in_image(u, v, z, intr.width, intr.height).reshape(q.shape[0], L, 4).all(axis=-1)
    return ok & (zc > 0)


def visibility(scene: Scene, q: Array) -> BoolArray:
    """``(P, L)``: marker fully in view (all four corners inside the image, in front)."""
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    return _project_visible(scene, q)[2]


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
    if type(noise_px) is not float or noise_px != 0.0:  # (0.0, noise-free, obeys the rule)
        check("noise_px", noise_px, SOURCE_CONSTRAINTS["noise_px"])
    if noise_px > 0 and rng is None:
        raise VmjError("noise_px > 0 needs a random generator")
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    u, v, vis = _project_visible(scene, q)
    P, L = vis.shape
    s = np.empty((P, 2 * L))
    s[:, 0::2] = u
    s[:, 1::2] = v
    if noise_px > 0:
        assert rng is not None
        s += rng.normal(0.0, noise_px, size=s.shape)
    s[~np.repeat(vis, 2, axis=1)] = 0.0
    return s, vis


def exact_jacobian(scene: Scene, q: Array) -> Array:
    """Analytic ``J = ds/dq`` ``(P, 2L, N)`` of the noise-free geometric source.

    The chain's geometric Jacobian (each joint's world axis and a point on it) composed
    with the projection: an eye-in-hand camera moves with the joints past world points;
    an eye-to-hand camera stands still while the board's points move with the tool.
    Rows of markers that are not visible are 0 (their features are held at 0).
    """
    assert scene.markers is not None
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    axes, origins, T_tool = scene.robot.joint_axes(q)
    intr = scene.intrinsics
    if scene.camera == "world":
        points = scene.marker_points(q, scene.markers.centres_array)
        J = projection_jacobian_moving_points(
            scene.T_world_cam, axes, origins, points, intr.fx, intr.fy
        )
    else:
        T = T_tool @ scene.T_tool_cam
        J = projection_jacobian_wrt_joints(
            T, axes, origins, scene.markers.centres_array, intr.fx, intr.fy
        )
    if intr.distorted:
        J = _through_distortion(scene, q, J)
    vis = visibility(scene, q)
    return np.where(np.repeat(vis, 2, axis=1)[..., None], J, 0.0)


def _through_distortion(scene: Scene, q: Array, J: Array) -> Array:
    """The pinhole Jacobian ``(P, 2L, N)`` composed with the lens's distortion (the chain
    rule: ``d(u_d, v_d)/dq = D d(u, v)/dq``, ``D`` of
    :func:`vmj.sim.camera.distortion_jacobian` at each marker centre)."""
    assert scene.markers is not None
    intr = scene.intrinsics
    x, y, z = camera_points(scene, q, scene.markers.centres_array)
    with np.errstate(divide="ignore", invalid="ignore"):
        uu, uv, vu, vv = distortion_jacobian(x / z, y / z, intr.k1, intr.k2, intr.fx, intr.fy)
    Ju, Jv = J[:, 0::2, :], J[:, 1::2, :]
    out = np.empty_like(J)
    out[:, 0::2, :] = uu[..., None] * Ju + uv[..., None] * Jv
    out[:, 1::2, :] = vu[..., None] * Ju + vv[..., None] * Jv
    return out


def central_difference_jacobian(features: FeatureMap, q: Array, h: float) -> Array:
    """``(P, M, N)`` by orthogonal motions of each joint: ``(F(q + h e_j) - F(q - h e_j)) / 2h``.

    ``features`` maps ``(B, N)`` joint rows to ``(B, M)`` features; all ``2 N P``
    displaced configurations go through it in one call.
    """
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    P, N = q.shape
    s = features(_displaced(q, h))
    M = s.shape[1]
    sp = s[: P * N].reshape(P, N, M)
    sm = s[P * N :].reshape(P, N, M)
    return np.swapaxes((sp - sm) / (2 * h), 1, 2)


def orthogonal_motion_jacobian(source: FeatureSource, q: Array, h: float) -> Array:
    """Reference ``J`` ``(P, M, N)`` by small orthogonal motions, as on a real arm.

    Central differences where the marker is seen at ``q + h e_j`` and ``q - h e_j``;
    a one-sided difference from ``q`` where it is seen on one side only (a marker
    leaving the view must not produce a jump of hundreds of px / h); 0 where it is
    seen on neither side (like :func:`exact_jacobian` for an invisible marker).
    """
    q = np.atleast_2d(np.asarray(q, dtype=np.float64))
    P, N = q.shape
    s_all, vis_all = source(np.concatenate([q, _displaced(q, h)]))
    L = vis_all.shape[1]
    M = s_all.shape[1]
    s0, v0 = s_all[:P], vis_all[:P]
    sp = s_all[P : P + P * N].reshape(P, N, M)
    sm = s_all[P + P * N :].reshape(P, N, M)
    vp = np.repeat(vis_all[P : P + P * N].reshape(P, N, L), 2, axis=2)
    vm = np.repeat(vis_all[P + P * N :].reshape(P, N, L), 2, axis=2)
    v0f = np.repeat(v0, 2, axis=1)[:, None, :]
    central = (sp - sm) / (2 * h)
    forward = (sp - s0[:, None, :]) / h
    backward = (s0[:, None, :] - sm) / h
    J = np.where(vp & vm, central, np.where(vp & v0f, forward, np.where(vm & v0f, backward, 0.0)))
    return np.swapaxes(J, 1, 2)


def _displaced(q: Array, h: float) -> Array:
    """``q + h e_j`` for every row and joint, then ``q - h e_j``: ``(2 N P, N)``."""
    N = q.shape[1]
    steps = np.eye(N) * h
    plus = (q[:, None, :] + steps[None]).reshape(-1, N)
    minus = (q[:, None, :] - steps[None]).reshape(-1, N)
    return np.concatenate([plus, minus])

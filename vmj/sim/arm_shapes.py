"""The arm and its gripper as the planar renderer draws them: thick segments in the image.

Each link of the chain (from one joint's point to the next, the last to the tool) and each
finger of the gripper is a segment with a radius; its image is the quadrilateral of the
two end points widened by ``radius * f / z`` at each end (a width consistent with its
depth).  Segments are cut into pieces of at most :data:`PIECE_M`; a piece on the camera's
side of the board's plane is in front of the board (drawn over it, hiding the markers its
image covers), one on the far side behind it (drawn under it).

The gripper: in eye-in-hand, two fingers rigid with the camera in the lower part of its
image (they reach towards the board below the lens, :data:`HAND_FINGERS`); in eye-to-hand,
two fingers holding the board on the tool at its left and right, standing out in front of
it by :data:`WORLD_FINGER_FRONT_M` (at an oblique view they cover the outer markers).
Pure: arrays in, arrays out.
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array, BoolArray
from vmj.sim.scene import Scene

__all__ = ["LINK_RADIUS_M", "Pieces", "arm_pieces"]

LINK_RADIUS_M = 0.04  #: the links' radius
FINGER_RADIUS_M = 0.01  #: the fingers' radius
PIECE_M = 0.05  #: the longest piece a segment is cut into
LINK_GRAY = 90
FINGER_GRAY = 50
#: eye-in-hand fingers in the camera frame (m): end points, from near the lens outwards
HAND_FINGERS = (
    ((-0.05, 0.05, 0.10), (-0.05, 0.05, 0.25)),
    ((0.05, 0.05, 0.10), (0.05, 0.05, 0.25)),
)
WORLD_FINGER_FRONT_M = 0.05  #: how far the eye-to-hand fingers stand out before the board
WORLD_FINGER_BACK_M = 0.04  #: and reach behind it


class Pieces:
    """Image quadrilaterals ``(K, 4, 2)`` (undistorted pixels), grays ``(K,)`` and
    whether each is in front of the board ``(K,)``."""

    def __init__(self, quads: Array, gray: Array, front: BoolArray) -> None:
        self.quads = quads
        self.gray = gray
        self.front = front


def _segments(scene: Scene, q: Array) -> tuple[Array, Array, Array, Array]:
    """World end points ``(K, 3)``, ``(K, 3)``, radii and grays ``(K,)`` at row ``q``."""
    qa = np.asarray(q, dtype=np.float64).reshape(1, -1)
    _, origins, T_tool = scene.robot.joint_axes(qa)
    chain = np.vstack([origins[0], T_tool[0, :3, 3]])
    a, b = chain[:-1], chain[1:]
    keep = np.linalg.norm(b - a, axis=1) > 1e-6
    a, b = a[keep], b[keep]
    radius = np.full(a.shape[0], LINK_RADIUS_M)
    if scene.camera == "hand":
        T = T_tool[0] @ scene.T_tool_cam
        fingers = np.asarray(HAND_FINGERS, dtype=np.float64)  # camera frame
    else:
        T = T_tool[0]
        fingers = _world_fingers(scene)  # tool frame
    fa = fingers[:, 0] @ T[:3, :3].T + T[:3, 3]
    fb = fingers[:, 1] @ T[:3, :3].T + T[:3, 3]
    gray = np.r_[np.full(a.shape[0], LINK_GRAY), np.full(len(fingers), FINGER_GRAY)]
    return (
        np.vstack([a, fa]),
        np.vstack([b, fb]),
        np.r_[radius, np.full(len(fingers), FINGER_RADIUS_M)],
        gray,
    )


def _world_fingers(scene: Scene) -> Array:
    """The eye-to-hand fingers ``(2, 2, 3)`` in the tool frame: beside the board's
    outermost markers along its x axis, through its plane along its normal."""
    m = scene.markers
    assert m is not None
    c = m.centres_array
    bx, by = np.asarray(m.board_x), np.asarray(m.board_y)
    normal = np.cross(bx, by)
    centre = c.mean(axis=0)
    reach = np.max(np.abs((c - centre) @ bx)) + 0.6 * m.size
    toward = -normal  # the printed side faces the camera: away from +board z
    out = []
    for side in (-1.0, 1.0):
        p = centre + side * reach * bx
        out.append([p - WORLD_FINGER_BACK_M * toward, p + WORLD_FINGER_FRONT_M * toward])
    return np.asarray(out)


def arm_pieces(scene: Scene, q: Array, board_point: Array, board_normal: Array) -> Pieces:
    """The arm's and gripper's pieces at row ``q`` seen by ``scene``'s camera.

    ``board_point``, ``board_normal``: the board's plane in the camera frame (to tell a
    piece in front of it from one behind it).  Pieces behind (or at) the camera are left
    out."""
    a, b, radius, gray = _segments(scene, q)
    n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / PIECE_M - 1e-9)).astype(int)
    frac = [np.linspace(0.0, 1.0, k + 1) for k in n]
    pa = np.vstack([a[i] + (b[i] - a[i]) * f[:-1, None] for i, f in enumerate(frac)])
    pb = np.vstack([a[i] + (b[i] - a[i]) * f[1:, None] for i, f in enumerate(frac)])
    pr = np.repeat(radius, n)
    pg = np.repeat(gray, n)
    T = scene.camera_poses(np.asarray(q, dtype=np.float64).reshape(1, -1))[0]
    Rt, t = T[:3, :3].T, T[:3, 3]
    ca, cb = (pa - t) @ Rt.T, (pb - t) @ Rt.T  # camera frame
    near = 0.01
    ok = (ca[:, 2] > near) & (cb[:, 2] > near)
    ca, cb, pr, pg = ca[ok], cb[ok], pr[ok], pg[ok]
    intr = scene.intrinsics
    f = np.array([intr.fx, intr.fy])
    c = np.array([intr.cx, intr.cy])
    ua = ca[:, :2] / ca[:, 2:] * f + c
    ub = cb[:, :2] / cb[:, 2:] * f + c
    d = ub - ua
    length = np.linalg.norm(d, axis=1, keepdims=True)
    perp = np.where(length > 1e-9, np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(length, 1e-9),
                    np.array([1.0, 0.0]))  # fmt: skip
    wa = (pr * intr.fx / ca[:, 2])[:, None]
    wb = (pr * intr.fx / cb[:, 2])[:, None]
    # a piece seen end on is a square of its width, not a line
    grow = np.where(length < np.maximum(wa, wb), np.maximum(wa, wb), 0.0)
    along = np.where(length > 1e-9, d / np.maximum(length, 1e-9), np.array([0.0, 1.0]))
    sa, sb = ua - along * grow, ub + along * grow
    quads = np.stack([sa + perp * wa, sb + perp * wb, sb - perp * wb, sa - perp * wa], axis=1)
    side = (0.5 * (ca + cb) - board_point) @ board_normal
    camera_side = (-board_point) @ board_normal
    front = np.asarray(np.sign(side) == np.sign(camera_side))
    return Pieces(quads, pg, front)

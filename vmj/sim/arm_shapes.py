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

__all__ = ["LINK_RADIUS_M", "ArmShapes", "Pieces", "arm_pieces"]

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
NEAR_M = 0.01  # a piece nearer than this to the camera plane (or behind it) is left out


class Pieces:
    """Image quadrilaterals ``(K, 4, 2)`` (undistorted pixels), grays ``(K,)`` and
    whether each is in front of the board ``(K,)``."""

    def __init__(self, quads: Array, gray: Array, front: BoolArray) -> None:
        self.quads = quads
        self.gray = gray
        self.front = front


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


class ArmShapes:
    """The pieces of ``scene``'s arm and gripper, cut once (the links are rigid: how many
    pieces each makes does not depend on the pose); :meth:`pieces` places them at a pose."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        hand = scene.camera == "hand"
        fingers = np.asarray(HAND_FINGERS, dtype=np.float64) if hand else _world_fingers(scene)
        self._fingers = fingers  # camera frame (eye-in-hand) or tool frame
        self._finger_mount = scene.T_tool_cam if hand else np.eye(4)
        a, b, _ = self._ends(np.asarray(scene.nominal, dtype=np.float64))
        length = np.linalg.norm(b - a, axis=1)
        n_links = a.shape[0] - fingers.shape[0]
        keep = length > 1e-6  # joints sharing a point make no link
        n = np.where(keep, np.maximum(1, np.ceil(length / PIECE_M - 1e-9)), 0).astype(int)
        self._index = np.repeat(np.arange(a.shape[0]), n)
        self._f0 = np.concatenate([np.arange(k) / k for k in n if k])
        self._f1 = np.concatenate([np.arange(1, k + 1) / k for k in n if k])
        is_link = self._index < n_links
        self._radius = np.where(is_link, LINK_RADIUS_M, FINGER_RADIUS_M)
        self._gray = np.where(is_link, LINK_GRAY, FINGER_GRAY)

    def _ends(self, q: Array) -> tuple[Array, Array, Array]:
        """World end points ``(K, 3)`` of the links then the fingers at row ``q``, and the
        camera's world pose."""
        qa = np.asarray(q, dtype=np.float64).reshape(1, -1)
        _, origins, T_tool = self.scene.robot.joint_axes(qa)
        chain = np.vstack([origins[0], T_tool[0, :3, 3]])
        T = T_tool[0] @ self._finger_mount
        fa = self._fingers[:, 0] @ T[:3, :3].T + T[:3, 3]
        fb = self._fingers[:, 1] @ T[:3, :3].T + T[:3, 3]
        camera = T if self.scene.camera == "hand" else self.scene.T_world_cam
        return np.vstack([chain[:-1], fa]), np.vstack([chain[1:], fb]), camera

    def pieces(self, q: Array, board_point: Array, board_normal: Array) -> Pieces:
        """The pieces at row ``q`` seen by the camera (see :func:`arm_pieces`)."""
        a, b, T = self._ends(q)
        d = b - a
        pa = a[self._index] + d[self._index] * self._f0[:, None]
        pb = a[self._index] + d[self._index] * self._f1[:, None]
        R, t = T[:3, :3], T[:3, 3]
        ca, cb = (pa - t) @ R, (pb - t) @ R  # camera frame
        ok = (ca[:, 2] > NEAR_M) & (cb[:, 2] > NEAR_M)
        ca, cb, radius, gray = ca[ok], cb[ok], self._radius[ok], self._gray[ok]
        intr = self.scene.intrinsics
        f = np.array([intr.fx, intr.fy])
        c = np.array([intr.cx, intr.cy])
        ua = ca[:, :2] / ca[:, 2:] * f + c
        ub = cb[:, :2] / cb[:, 2:] * f + c
        quads = _quads(ua, ub, radius * intr.fx / ca[:, 2], radius * intr.fx / cb[:, 2])
        side = (0.5 * (ca + cb) - board_point) @ board_normal
        camera_side = (-board_point) @ board_normal
        front = np.asarray(np.sign(side) == np.sign(camera_side))
        return Pieces(quads, gray, front)


def _quads(ua: Array, ub: Array, wa: Array, wb: Array) -> Array:
    """``(K, 4, 2)``: the image segments ``ua -> ub`` widened by ``wa``, ``wb`` px at their
    ends; a piece seen end on (shorter than its width) is grown along itself to it."""
    d = ub - ua
    length = np.linalg.norm(d, axis=1, keepdims=True)
    safe = np.maximum(length, 1e-9)
    along = np.where(length > 1e-9, d / safe, np.array([0.0, 1.0]))
    perp = np.column_stack([-along[:, 1], along[:, 0]])
    wa, wb = wa[:, None], wb[:, None]
    grow = np.where(length < np.maximum(wa, wb), np.maximum(wa, wb), 0.0)
    sa, sb = ua - along * grow, ub + along * grow
    return np.stack([sa + perp * wa, sb + perp * wb, sb - perp * wb, sa - perp * wa], axis=1)


def arm_pieces(scene: Scene, q: Array, board_point: Array, board_normal: Array) -> Pieces:
    """The arm's and gripper's pieces at row ``q`` seen by ``scene``'s camera.

    ``board_point``, ``board_normal``: the board's plane in the camera frame (to tell a
    piece in front of it from one behind it).  Pieces behind (or at) the camera are left
    out.  (:class:`ArmShapes` cuts the pieces once for many poses.)"""
    return ArmShapes(scene).pieces(q, board_point, board_normal)

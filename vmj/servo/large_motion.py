"""The ``large-motion`` task family: starts at the scale of real IBVS tasks.

A trial is drawn in the space of the *relative pose* of the board in the camera frame
(:func:`relative_pose`: eye-in-hand, the world board seen from the camera on the tool;
eye-to-hand, the board on the tool seen from the standing camera), not in joint space:

- the goal: the nominal relative pose shifted in the image by up to
  :data:`GOAL_SHIFT_PX` (x) and two thirds of it (y), turned by up to
  :data:`GOAL_ROLL_DEG` about the optical axis, its depth changed by up to
  :data:`GOAL_DEPTH`; every marker in view;
- the start, from the goal: turned by :data:`ROLL_DEG` (20-45 degrees, either way)
  about the optical axis, its depth changed by :data:`DEPTH` (20-35 %, nearer or
  farther), shifted in the image by up to :data:`SHIFT_PX`;
- each relative pose becomes joints by damped Gauss-Newton on the arm's forward
  kinematics (:func:`solve_pose`; an arm of fewer than 6 joints gets the least-squares
  pose nearest the target, so its rotation can fall short);
- a draw is kept when both poses are inside the joint limits, the goal sees every
  marker, the start sees at least half of them (and ``ceil(N / 2)``), its image error
  over the markers seen in both is in :data:`START_ERROR_PX`, and, for the
  :data:`OUT_FRACTION` of draws asked to, at least one marker is out of view at the
  start (the others see every marker; a draw of the one kind that finds none in
  ``max_tries`` tries turns to the other); no joint is more than :data:`MAX_JOINT_RAD`
  from the nominal pose, and an arm of 6 joints or more reaches both poses.  A
  marker lost in the loop stays lost until the arm brings it back into view
  (visibility is data, as in every task).

Pure: a function of the scene and the generator.
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array, BoolArray
from vmj.errors import VmjError
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene

__all__ = [
    "DEPTH",
    "GOAL_DEPTH",
    "GOAL_ROLL_DEG",
    "GOAL_SHIFT_PX",
    "IK_RESIDUAL",
    "MAX_JOINT_RAD",
    "OUT_FRACTION",
    "ROLL_DEG",
    "SHIFT_PX",
    "START_ERROR_PX",
    "draw_large_motion",
    "motion_of",
    "relative_pose",
    "solve_pose",
]

#: the start's turn about the optical axis from the goal (degrees, either sign)
ROLL_DEG = (20.0, 45.0)
#: the start's depth change from the goal (fraction, nearer or farther)
DEPTH = (0.2, 0.35)
#: the start's shift in the image from the goal (px, at most)
SHIFT_PX = 150.0
#: the goal's shift, turn and depth change from the nominal pose (at most)
GOAL_SHIFT_PX = 120.0
GOAL_ROLL_DEG = 10.0
GOAL_DEPTH = 0.1
#: the start's image error (px, over the markers seen at start and goal)
START_ERROR_PX = (200.0, 400.0)
#: the fraction of draws whose start must have a marker out of view
OUT_FRACTION = 0.5
#: no joint of start or goal further than this from the nominal pose (rad)
MAX_JOINT_RAD = 1.2
#: the largest pose residual (position in units of the depth, rotation in rad) of a
#: start or goal of an arm of 6 joints or more
IK_RESIDUAL = 1e-4
_IK_ITER = 60
_IK_TOL = 1e-10
#: an arm of fewer than 6 joints stops when an iteration improves the pose by less
_IK_STALL = 1e-3


def _board_frame(centres: Array, board_x: Array, board_y: Array) -> Array:
    T = np.eye(4)
    x = np.asarray(board_x, dtype=np.float64)
    y = np.asarray(board_y, dtype=np.float64)
    T[:3, 0], T[:3, 1], T[:3, 2] = x, y, np.cross(x, y)
    T[:3, 3] = np.asarray(centres, dtype=np.float64).mean(axis=0)
    return T


def relative_pose(scene: Scene, q: Array) -> Array:
    """The board's pose in the camera frame ``(P, 4, 4)`` at joint rows ``q`` ``(P, N)``."""
    m = scene.markers
    if m is None:
        raise VmjError("the scene has no markers")
    board = _board_frame(np.asarray(m.centres), np.asarray(m.board_x), np.asarray(m.board_y))
    tool = scene.robot.tool_pose(np.atleast_2d(q))
    if scene.camera == "hand":
        cam = tool @ scene.T_tool_cam
        out: Array = np.linalg.inv(cam) @ board
        return out
    out = np.linalg.inv(scene.T_world_cam)[None] @ tool @ board
    return out


def _rotvec(R: Array) -> Array:
    """The rotation vector of ``R`` (3, 3)."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(c))
    w: Array = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    k = 0.5 if angle < 1e-9 else angle / (2.0 * np.sin(angle))
    out: Array = w * k
    return out


def _pose_error(P: Array, target: Array, scale: float) -> Array:
    """Position (in units of ``scale`` m) and rotation-vector error ``(6,)``."""
    return np.concatenate(
        [(P[:3, 3] - target[:3, 3]) / scale, _rotvec(target[:3, :3].T @ P[:3, :3])]
    )


def solve_pose(scene: Scene, target: Array, q0: Array) -> tuple[Array, float]:
    """Joints near ``q0`` whose :func:`relative_pose` is ``target`` (damped Gauss-Newton
    with a forward-difference Jacobian, inside the joint limits); ``(q, residual)``."""
    lo, hi = scene.robot.lower_array, scene.robot.upper_array
    q_ref = np.clip(np.asarray(q0, dtype=np.float64), lo, hi)
    q = q_ref.copy()
    scale = float(abs(target[2, 3])) or 1.0
    h = 1e-7
    n = q.size
    err = np.inf
    for _ in range(_IK_ITER):
        rows = np.vstack([q, q + h * np.eye(n)])
        P = relative_pose(scene, rows)
        e0 = _pose_error(P[0], target, scale)
        last, err = err, float(np.linalg.norm(e0))
        if err < _IK_TOL or (n < 6 and err > (1.0 - _IK_STALL) * last):
            break  # reached, or (an arm short of 6 joints) no longer improving
        J = np.column_stack([(_pose_error(P[j + 1], target, scale) - e0) / h for j in range(n)])
        mu2 = 1e-6 * float(np.max(np.sum(J * J, axis=0)))
        dq = -np.linalg.solve(J.T @ J + mu2 * np.eye(n), J.T @ e0)
        if n > 6:  # the redundancy pulls back towards q0 (the null space of the pose)
            Jp = np.linalg.pinv(J, rcond=1e-8)
            dq += (np.eye(n) - Jp @ J) @ (q_ref - q)
        q = np.clip(q + dq, lo, hi)
    return q, err


def _rz(angle: float) -> Array:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _moved(scene: Scene, P: Array, roll: float, depth: float, shift: Array) -> Array:
    """``P`` turned by ``roll`` about the optical axis, its depth times ``1 + depth``
    (the image position kept), shifted by ``shift`` (px) in the image."""
    intr = scene.intrinsics
    out = np.eye(4)
    R = _rz(roll)
    t = R @ (P[:3, 3] * (1.0 + depth))
    t[0] += shift[0] * t[2] / intr.fx
    t[1] += shift[1] * t[2] / intr.fy
    out[:3, :3] = R @ P[:3, :3]
    out[:3, 3] = t
    return out


def _error(s0: Array, v0: BoolArray, s1: Array, v1: BoolArray) -> float:
    rows = np.repeat(v0 & v1, 2)
    d = s0[rows] - s1[rows]
    return float(np.sqrt(d @ d))


def _sign(rng: np.random.Generator) -> float:
    return 1.0 if rng.random() < 0.5 else -1.0


def draw_large_motion(
    scene: Scene, rng: np.random.Generator, max_tries: int = 400
) -> tuple[Array, Array]:
    """``(start, goal)`` of one large-motion trial (see the module docstring)."""
    nominal = np.asarray(scene.nominal, dtype=np.float64)
    P0 = relative_pose(scene, nominal[None])[0]
    L, N = scene.n_features // 2, scene.n_joints
    need = max(-(-L // 2), -(-N // 2))
    lo_e, hi_e = START_ERROR_PX
    first = rng.random() < OUT_FRACTION
    for attempt in range(2 * max_tries):
        want_out = first if attempt < max_tries else not first  # then the other kind
        g_shift = rng.uniform(-1, 1, 2) * np.array([GOAL_SHIFT_PX, GOAL_SHIFT_PX * 2 / 3])
        g = _moved(
            scene,
            P0,
            np.radians(GOAL_ROLL_DEG) * rng.uniform(-1, 1),
            GOAL_DEPTH * rng.uniform(-1, 1),
            g_shift,
        )
        roll = np.radians(rng.uniform(*ROLL_DEG)) * _sign(rng)
        depth = rng.uniform(*DEPTH) * _sign(rng)
        angle = rng.uniform(0, 2 * np.pi)
        shift = SHIFT_PX * np.sqrt(rng.random()) * np.array([np.cos(angle), np.sin(angle)])
        q_goal, r_goal = solve_pose(scene, g, nominal)
        P_goal = relative_pose(scene, q_goal[None])[0]
        q_start, r_start = solve_pose(scene, _moved(scene, P_goal, roll, depth, shift), q_goal)
        if N >= 6 and max(r_goal, r_start) > IK_RESIDUAL:
            continue  # the pose was not reached (a limit, or no solution near the nominal)
        if np.max(np.abs(np.stack([q_start, q_goal]) - nominal)) > MAX_JOINT_RAD:
            continue
        s, vis = geometric_features(scene, np.stack([q_start, q_goal]))
        if not vis[1].all() or int(vis[0].sum()) < need:
            continue
        if want_out == bool(vis[0].all()):
            continue
        err = _error(s[0], vis[0], s[1], vis[1])
        if lo_e <= err <= hi_e:
            return q_start, q_goal
    raise VmjError("no large-motion start/goal pair found for this arm and camera")


def motion_of(scene: Scene, start: Array, goal: Array) -> tuple[float, float]:
    """The image rotation (degrees, about the optical axis) and the relative depth change
    ``|Z_start / Z_goal - 1|`` from ``goal`` to ``start``."""
    P = relative_pose(scene, np.stack([start, goal]))
    # the turn about the optical axis: the board x axis's image direction
    a0 = np.arctan2(P[0, 1, 0], P[0, 0, 0])
    a1 = np.arctan2(P[1, 1, 0], P[1, 0, 0])
    turn = float(np.degrees(np.angle(np.exp(1j * (a0 - a1)))))
    depth = float(abs(P[0, 2, 3] / P[1, 2, 3] - 1.0))
    return abs(turn), depth

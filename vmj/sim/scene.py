"""The simulated scene: an arm of :mod:`vmj.sim.robots`, its camera, a marker board.

A :class:`Scene` is plain data (no PyBullet): the robot's kinematic model, the
camera's intrinsics and pose, the marker layout, and the babbling region (a joint
box around a nominal pose).  Two cameras (:data:`CAMERAS`): ``hand`` (eye-in-hand,
the paper's: the camera rides on the tool flange, the board stands in the world) and
``world`` (eye-to-hand: the camera stands in the world, the board rides on the tool).
:func:`build_scene` makes one from a robot preset (the WAM, ``wam4``, by default);
everything is overridable and everything goes into the provenance of the files vmj
writes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from vmj._types import Array
from vmj.errors import ParameterError, VmjError
from vmj.params import Interval, OneOf, Table, validate
from vmj.sim.camera import LENS_CONSTRAINTS, distortion_monotone, lens_distortion
from vmj.sim.kinematics import matrix_to_rpy, transform, transform_cached
from vmj.sim.robot import Arm
from vmj.sim.robots import DEFAULT_ROBOT, PRESETS, RobotPreset, robot_preset

__all__ = [
    "ARUCO_DICTIONARY",
    "CAMERAS",
    "CAMERA_HZ",
    "LENS_CONSTRAINTS",
    "SCENE_CONSTRAINTS",
    "SOURCES",
    "SOURCE_CONSTRAINTS",
    "Intrinsics",
    "Markers",
    "Scene",
    "board_markers",
    "build_scene",
    "default_scene",
    "lens_distortion",
    "tool_board",
]

#: the camera's frame rate (Hz): one control step or babbling step per frame
CAMERA_HZ = 60.0
#: feature sources: exact projection, or rendering + ArUco tracking
SOURCES = ("geometric", "image")
#: where the camera is: on the tool (eye-in-hand) or standing in the world (eye-to-hand)
CAMERAS = ("hand", "world")
#: the ArUco dictionary of the board's markers (ids 0 .. L-1)
ARUCO_DICTIONARY = "DICT_4X4_50"

#: rules (:mod:`vmj.params`) of the parameters every user of a feature source shares:
#: which source, its pixel noise (standard deviation, px), its worker processes
SOURCE_CONSTRAINTS: Table = {
    "source": [OneOf(*SOURCES)],
    "noise_px": [Interval(float, 0, None)],
    "jobs": [Interval(int, 1, None)],
}

_POSITIVE = Interval(float, 0, None, closed="neither")
#: rules of :func:`build_scene`'s camera: image size (px), focal lengths and principal
#: point (px; ``None``: the image centre), and where it is (:data:`CAMERAS`)
SCENE_CONSTRAINTS: Table = {
    "width": [Interval(int, 1, None)],
    "height": [Interval(int, 1, None)],
    "fx": [_POSITIVE],
    "fy": [_POSITIVE],
    "cx": [Interval(float, None, None), None],
    "cy": [Interval(float, None, None), None],
    "camera": [OneOf(*CAMERAS)],
}


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics, zero skew (facts sheet defaults), and the radial distortion
    ``k1, k2`` of :func:`vmj.sim.camera.distort` (0: none)."""

    width: int = 640
    height: int = 480
    fx: float = 800.0
    fy: float = 800.0
    cx: float = 320.0
    cy: float = 240.0
    k1: float = 0.0
    k2: float = 0.0

    @property
    def distorted(self) -> bool:
        return self.k1 != 0.0 or self.k2 != 0.0

    def corner_radius(self) -> float:
        """The largest normalised radius of the pinhole image's corners."""
        du = max(self.cx, self.width - 1 - self.cx) / self.fx
        dv = max(self.cy, self.height - 1 - self.cy) / self.fy
        return float(np.hypot(du, dv))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
        }
        if self.distorted:  # a lens without distortion keeps the record it had before
            out |= {"k1": self.k1, "k2": self.k2}
        return out


_WAM = PRESETS[DEFAULT_ROBOT]
#: the WAM's camera mount and board, under their names from before the robot presets
#: (scripts building a scene of their own use them; :func:`build_scene` reads the preset)
DEFAULT_MOUNT_XYZ = _WAM.mount_xyz
DEFAULT_MOUNT_RPY = _WAM.mount_rpy
DEFAULT_LAYOUT = _WAM.layout
DEFAULT_MARKER_SIZE = _WAM.marker_size
DEFAULT_BOARD_DISTANCE = _WAM.board_distance


@dataclass(frozen=True)
class Markers:
    """Square markers on a plane: centres ``(L, 3)`` and the board's axes, in the world
    (eye-in-hand camera) or in the tool frame (eye-to-hand: the board rides on the tool)."""

    centres: tuple[tuple[float, float, float], ...]
    size: float
    board_x: tuple[float, float, float]
    board_y: tuple[float, float, float]
    ids: tuple[int, ...]

    @property
    def n(self) -> int:
        return len(self.centres)

    @property
    def centres_array(self) -> Array:
        return np.asarray(self.centres, dtype=np.float64)

    def corners(self) -> Array:
        """World corners ``(L, 4, 3)`` in ArUco order: top-left, top-right, bottom-right,
        bottom-left (as seen on the board: x right, y down)."""
        c = self.centres_array[:, None, :]
        bx = np.asarray(self.board_x, dtype=np.float64)
        by = np.asarray(self.board_y, dtype=np.float64)
        h = self.size / 2
        signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
        return c + h * (signs[None, :, 0, None] * bx + signs[None, :, 1, None] * by)

    def to_dict(self, frame: str = "world") -> dict[str, Any]:
        return {
            f"centres_{frame}_m": [list(c) for c in self.centres],
            "size_m": self.size,
            "board_x": list(self.board_x),
            "board_y": list(self.board_y),
            "ids": list(self.ids),
            "dictionary": ARUCO_DICTIONARY,
        }


@dataclass(frozen=True)
class Scene:
    """A robot (no default: :func:`build_scene` makes one from a preset), its camera,
    the markers and the babbling region.

    ``camera`` is ``"hand"`` (``mount_xyz``/``mount_rpy`` place the camera in the tool
    frame, the markers are in the world) or ``"world"`` (they place the camera in the
    world, the markers are in the tool frame).
    """

    robot: Arm
    nominal: tuple[float, ...]
    intrinsics: Intrinsics = field(default_factory=Intrinsics)
    mount_xyz: tuple[float, float, float] = DEFAULT_MOUNT_XYZ
    mount_rpy: tuple[float, float, float] = DEFAULT_MOUNT_RPY
    markers: Markers | None = None
    region_lower: tuple[float, ...] = ()
    region_upper: tuple[float, ...] = ()
    camera: str = "hand"
    #: the arm's joint velocity limits (rad/s; empty: none given)
    velocity_limits: tuple[float, ...] = ()
    #: the arm's joint acceleration limits (rad/s^2; empty: none given)
    acceleration_limits: tuple[float, ...] = ()

    def step_limits(self, max_step: float) -> Array | None:
        """The largest joint step of one frame: ``min(max_step, v_max_j / CAMERA_HZ)``
        per joint, or None when ``max_step`` alone is the limit (no velocity limits, or
        none below ``max_step`` a frame: the clamp of earlier versions, bit for bit)."""
        per_frame = np.asarray(self.velocity_limits, dtype=np.float64) / CAMERA_HZ
        if not self.velocity_limits or np.all(per_frame >= max_step):
            return None
        v: Array = np.minimum(max_step, per_frame)
        return v

    @property
    def T_tool_cam(self) -> Array:
        """The camera in the tool frame (eye-in-hand only)."""
        if self.camera != "hand":
            raise VmjError("an eye-to-hand camera is not mounted on the tool")
        return transform_cached(self.mount_xyz, self.mount_rpy)

    @property
    def T_world_cam(self) -> Array:
        """The camera in the world (eye-to-hand only)."""
        if self.camera != "world":
            raise VmjError("an eye-in-hand camera moves with the tool")
        return transform_cached(self.mount_xyz, self.mount_rpy)

    @property
    def n_joints(self) -> int:
        return self.robot.n_joints

    @property
    def n_features(self) -> int:
        assert self.markers is not None
        return 2 * self.markers.n

    @property
    def region(self) -> tuple[Array, Array]:
        return np.asarray(self.region_lower), np.asarray(self.region_upper)

    def camera_poses(self, q: Array) -> Array:
        """World pose of the camera for each row of ``q``: ``(P, 4, 4)``."""
        if self.camera == "world":
            P = np.atleast_2d(q).shape[0]
            return np.repeat(self.T_world_cam[None], P, axis=0)
        return self.robot.tool_pose(q) @ self.T_tool_cam

    def marker_points(self, q: Array, points: Array) -> Array:
        """World coordinates ``(P, L, 3)`` of marker points ``(L, 3)`` (in the markers' frame)."""
        P = np.atleast_2d(q).shape[0]
        if self.camera == "hand":
            return np.repeat(points[None], P, axis=0)
        R, t = self.robot.pose_soa(np.atleast_2d(np.asarray(q, dtype=np.float64)))
        out: Array = np.einsum("ijp,lj->pli", R, points) + t.T[:, None, :]
        return out

    def with_region(self, lower: Array, upper: Array) -> Scene:
        return replace(
            self, region_lower=tuple(map(float, lower)), region_upper=tuple(map(float, upper))
        )

    def to_dict(self) -> dict[str, Any]:
        assert self.markers is not None
        hand = self.camera == "hand"
        out = {
            "robot": self.robot.to_dict(),
            "intrinsics": self.intrinsics.to_dict(),
            "camera_mount": {
                "frame": "tool" if hand else "world",
                "xyz_m": list(self.mount_xyz),
                "rpy_rad": list(self.mount_rpy),
                "optical_axis": "+z of the camera frame (OpenCV: x right, y down)",
            },
            "markers": self.markers.to_dict("world" if hand else "tool"),
            "nominal_q": list(self.nominal),
            "region": {"lower": list(self.region_lower), "upper": list(self.region_upper)},
        }
        if not hand:  # the eye-in-hand scene's record stays as it was before cameras
            out["camera"] = self.camera
        return out


def board_markers(
    robot: Arm,
    nominal: tuple[float, ...],
    mount_xyz: tuple[float, float, float],
    mount_rpy: tuple[float, float, float],
    distance: float = DEFAULT_BOARD_DISTANCE,
    layout: tuple[tuple[float, float], ...] = DEFAULT_LAYOUT,
    size: float = DEFAULT_MARKER_SIZE,
) -> Markers:
    """Markers on a board facing the camera at the nominal pose, ``distance`` away."""
    T = robot.tool_pose(np.asarray(nominal))[0] @ transform(mount_xyz, mount_rpy)
    R, t = T[:3, :3], T[:3, 3]
    centre = t + distance * R[:, 2]
    bx, by = R[:, 0], R[:, 1]
    centres = tuple(tuple(map(float, centre + x * bx + y * by)) for x, y in layout)
    return Markers(
        centres=centres,  # type: ignore[arg-type]
        size=size,
        board_x=tuple(map(float, bx)),  # type: ignore[arg-type]
        board_y=tuple(map(float, by)),  # type: ignore[arg-type]
        ids=tuple(range(len(layout))),
    )


def tool_board(
    robot: Arm,
    nominal: tuple[float, ...],
    distance: float,
    board_z: float,
    layout: tuple[tuple[float, float], ...],
    size: float,
) -> tuple[Markers, Array]:
    """Eye-to-hand: markers on a board carried by the tool (in the tool frame) and the
    world pose of the camera that faces it ``distance`` away at the nominal pose.

    The board lies in the tool's xy plane ``board_z`` out along tool z; the camera looks
    back along the board's normal, its image x axis horizontal (so the image is upright).
    """
    T = robot.tool_pose(np.asarray(nominal, dtype=np.float64))[0]
    R, t = T[:3, :3], T[:3, 3]
    normal = R[:, 2]
    centre = t + board_z * normal
    z = -normal
    up = np.array([0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    cam = np.eye(4)
    cam[:3, :3] = np.column_stack([x, y, z])
    cam[:3, 3] = centre + distance * normal
    bx, by = R.T @ x, R.T @ y  # the board's axes in the tool frame
    c_tool = np.array([0.0, 0.0, board_z])
    centres = tuple(tuple(map(float, c_tool + u * bx + v * by)) for u, v in layout)
    markers = Markers(
        centres=centres,  # type: ignore[arg-type]
        size=size,
        board_x=tuple(map(float, bx)),  # type: ignore[arg-type]
        board_y=tuple(map(float, by)),  # type: ignore[arg-type]
        ids=tuple(range(len(layout))),
    )
    return markers, cam


def default_scene(**overrides: Any) -> Scene:
    """The scene of the default robot (:func:`build_scene` with no arguments), with any
    field overridden (``intrinsics``, ``nominal``, ...).

    Overriding the nominal pose moves the arm and its babbling box, not the board.
    """
    nominal = overrides.pop("nominal", None)
    scene = build_scene(None if nominal is None else np.asarray(nominal, dtype=np.float64))
    return replace(scene, **overrides)


def _joint_vector(name: str, value: Any, n: int, *, non_negative: bool = False) -> Array:
    """``value`` as ``n`` finite float64 values (rad), each ``>= 0`` if ``non_negative``."""
    a = np.asarray(value, dtype=np.float64)
    ok = a.shape == (n,) and bool(np.all(np.isfinite(a)))
    if ok and non_negative:
        ok = bool(np.all(a >= 0))
    if not ok:
        rule = f"{n} finite values{' >= 0' if non_negative else ''} (rad, one per joint)"
        raise ParameterError(name, a.tolist() if a.ndim else float(a), rule)
    return a


def build_scene(
    nominal: Array | None = None,
    half_width: Array | None = None,
    *,
    robot: str | RobotPreset = DEFAULT_ROBOT,
    camera: str = "hand",
    width: int = 640,
    height: int = 480,
    fx: float = 800.0,
    fy: float = 800.0,
    cx: float | None = None,
    cy: float | None = None,
    k1: float = 0.0,
    k2: float = 0.0,
) -> Scene:
    """The scene of ``robot`` (a preset of :mod:`vmj.sim.robots`, or its name) with
    these intrinsics and babbling box.

    The box is ``nominal +- half_width`` (each defaulting to the preset's), clipped to
    the joint limits; a box wholly outside them is an error.  The board faces the
    camera at the preset's nominal pose, so another ``nominal`` moves the arm, not the
    board.  With ``camera="world"`` the board rides on the tool and the camera stands
    where it faces the board at the preset's nominal pose (:func:`tool_board`).
    ``k1, k2`` are the lens's radial distortion (:mod:`vmj.sim.camera`): it must be one
    to one out to twice the image's corner radius.
    """
    preset = robot_preset(robot)
    lens = {"width": width, "height": height, "fx": fx, "fy": fy, "cx": cx, "cy": cy}
    validate(lens | {"camera": camera}, SCENE_CONSTRAINTS)
    validate({"k1": k1, "k2": k2}, LENS_CONSTRAINTS)
    intr = Intrinsics(
        width=width,
        height=height,
        fx=fx,
        fy=fy,
        cx=width / 2 if cx is None else cx,
        cy=height / 2 if cy is None else cy,
        k1=float(k1),
        k2=float(k2),
    )
    if not distortion_monotone(intr.k1, intr.k2, 2.0 * intr.corner_radius()):
        raise VmjError(
            f"the distortion k1 = {k1:g}, k2 = {k2:g} folds the image over (its radius "
            "must grow out to twice the image corner's)"
        )
    model = preset.arm
    mount_xyz, mount_rpy = preset.mount_xyz, preset.mount_rpy
    if camera == "hand":
        markers = board_markers(
            model,
            preset.nominal,
            preset.mount_xyz,
            preset.mount_rpy,
            distance=preset.board_distance,
            layout=preset.layout,
            size=preset.marker_size,
        )
    else:
        markers, cam = tool_board(
            model,
            preset.nominal,
            preset.world_distance,
            preset.world_board_z,
            preset.layout,
            preset.marker_size,
        )
        mount_xyz = tuple(map(float, cam[:3, 3]))  # type: ignore[assignment]
        mount_rpy = matrix_to_rpy(cam[:3, :3])
    n = model.n_joints
    nom = _joint_vector("nominal", preset.nominal if nominal is None else nominal, n)
    given = preset.half_width if half_width is None else half_width
    half = _joint_vector("half_width", given, n, non_negative=True)
    lo, hi = nom - half, nom + half
    if np.any(hi < model.lower_array) or np.any(lo > model.upper_array):
        raise VmjError("the babbling region lies outside the joint limits")
    return Scene(
        robot=model,
        nominal=tuple(map(float, nom)),
        intrinsics=intr,
        mount_xyz=mount_xyz,
        mount_rpy=mount_rpy,
        markers=markers,
        camera=camera,
        velocity_limits=tuple(preset.velocity_limits or ()),
        acceleration_limits=tuple(preset.acceleration_limits or ()),
    ).with_region(np.maximum(lo, model.lower_array), np.minimum(hi, model.upper_array))

"""The built-in simulated scene: WAM arm, eye-in-hand camera, a board of 8 markers.

A :class:`Scene` is plain data (no PyBullet): the robot's DH model, the camera's
intrinsics and mount on the tool flange, the marker layout in the world, and the
babbling region (a joint box around a nominal pose).  Everything is overridable
and everything goes into the provenance of the files vmj writes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from vmj._types import Array
from vmj.errors import ParameterError, VmjError
from vmj.params import Interval, OneOf, Table, validate
from vmj.sim.kinematics import transform
from vmj.sim.robot import WAM4, RobotModel

__all__ = [
    "ARUCO_DICTIONARY",
    "CAMERA_HZ",
    "SCENE_CONSTRAINTS",
    "SOURCES",
    "SOURCE_CONSTRAINTS",
    "Intrinsics",
    "Markers",
    "Scene",
    "board_markers",
    "build_scene",
    "default_scene",
]

#: the camera's frame rate (Hz): one control step or babbling step per frame
CAMERA_HZ = 60.0
#: feature sources: exact projection, or rendering + ArUco tracking
SOURCES = ("geometric", "image")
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
#: point (px; ``None``: the image centre)
SCENE_CONSTRAINTS: Table = {
    "width": [Interval(int, 1, None)],
    "height": [Interval(int, 1, None)],
    "fx": [_POSITIVE],
    "fy": [_POSITIVE],
    "cx": [Interval(float, None, None), None],
    "cy": [Interval(float, None, None), None],
}


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics, no distortion, zero skew (facts sheet defaults)."""

    width: int = 640
    height: int = 480
    fx: float = 800.0
    fy: float = 800.0
    cx: float = 320.0
    cy: float = 240.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
        }


# Camera on the flange: 5 cm beside the tool axis, 3 cm out, looking along tool z,
# rotated so that image "down" is the tool x axis (world-down at the nominal pose).
DEFAULT_MOUNT_XYZ = (0.0, 0.05, 0.03)
DEFAULT_MOUNT_RPY = (0.0, 0.0, -np.pi / 2)

# Nominal pose: shoulder pitched forward, elbow bent, so the camera looks slightly
# down at a board in front of the robot.  q2 != 0 keeps joints 1 and 3 apart
# (at q2 = 0 their axes coincide and the Jacobian loses rank).
DEFAULT_NOMINAL = (0.0, 0.6, 0.0, 1.3)
DEFAULT_HALF_WIDTH = (0.06, 0.045, 0.06, 0.045)

# Marker centres on the board, in board coordinates (m): x right, y down as seen
# from the nominal pose.  Irregular on purpose; IDs are ArUco 4x4_50 ids 0..7.
# The layout is compact (about 160 x 100 px at the nominal pose) so that all eight
# markers stay in view over the whole default babbling region: 99.98 % of uniform
# samples in the box see all eight (the eye-in-hand camera turns about 1,700 px per
# radian of joint 1 or 3, so the box is small in radians but large in pixels).
DEFAULT_LAYOUT = (
    (-0.075, -0.05),
    (-0.025, -0.055),
    (0.03, -0.045),
    (0.08, -0.05),
    (-0.07, 0.045),
    (-0.02, 0.04),
    (0.025, 0.05),
    (0.075, 0.045),
)
DEFAULT_MARKER_SIZE = 0.03
DEFAULT_BOARD_DISTANCE = 0.6


@dataclass(frozen=True)
class Markers:
    """Square markers on a plane: world centres ``(L, 3)`` and the board's axes."""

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

    def to_dict(self) -> dict[str, Any]:
        return {
            "centres_world_m": [list(c) for c in self.centres],
            "size_m": self.size,
            "board_x": list(self.board_x),
            "board_y": list(self.board_y),
            "ids": list(self.ids),
            "dictionary": ARUCO_DICTIONARY,
        }


@dataclass(frozen=True)
class Scene:
    robot: RobotModel = WAM4
    intrinsics: Intrinsics = field(default_factory=Intrinsics)
    mount_xyz: tuple[float, float, float] = DEFAULT_MOUNT_XYZ
    mount_rpy: tuple[float, float, float] = DEFAULT_MOUNT_RPY
    markers: Markers | None = None
    nominal: tuple[float, ...] = DEFAULT_NOMINAL
    region_lower: tuple[float, ...] = ()
    region_upper: tuple[float, ...] = ()

    @property
    def T_tool_cam(self) -> Array:
        return transform(self.mount_xyz, self.mount_rpy)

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
        return self.robot.tool_pose(q) @ self.T_tool_cam

    def with_region(self, lower: Array, upper: Array) -> Scene:
        return replace(
            self, region_lower=tuple(map(float, lower)), region_upper=tuple(map(float, upper))
        )

    def to_dict(self) -> dict[str, Any]:
        assert self.markers is not None
        return {
            "robot": self.robot.to_dict(),
            "intrinsics": self.intrinsics.to_dict(),
            "camera_mount": {
                "frame": "tool",
                "xyz_m": list(self.mount_xyz),
                "rpy_rad": list(self.mount_rpy),
                "optical_axis": "+z of the camera frame (OpenCV: x right, y down)",
            },
            "markers": self.markers.to_dict(),
            "nominal_q": list(self.nominal),
            "region": {"lower": list(self.region_lower), "upper": list(self.region_upper)},
        }


def board_markers(
    robot: RobotModel,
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


def default_scene(**overrides: Any) -> Scene:
    """The built-in scene, with any field overridden (``intrinsics``, ``nominal``, ...).

    Markers are placed relative to the *default* nominal pose and mount, so that
    overriding the nominal pose moves the arm, not the board.
    """
    markers = board_markers(WAM4, DEFAULT_NOMINAL, DEFAULT_MOUNT_XYZ, DEFAULT_MOUNT_RPY)
    nominal = np.asarray(overrides.get("nominal", DEFAULT_NOMINAL))
    half = np.asarray(DEFAULT_HALF_WIDTH)
    scene = Scene(
        markers=markers,
        nominal=tuple(map(float, nominal)),
        region_lower=tuple(map(float, np.maximum(nominal - half, WAM4.lower_array))),
        region_upper=tuple(map(float, np.minimum(nominal + half, WAM4.upper_array))),
    )
    return replace(scene, **{k: v for k, v in overrides.items() if k != "nominal"})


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
    width: int = 640,
    height: int = 480,
    fx: float = 800.0,
    fy: float = 800.0,
    cx: float | None = None,
    cy: float | None = None,
) -> Scene:
    """The default scene with other intrinsics and another babbling box.

    The box is ``nominal +- half_width`` (each defaulting to the default scene's),
    clipped to the joint limits; a box wholly outside them is an error.
    """
    camera = {"width": width, "height": height, "fx": fx, "fy": fy, "cx": cx, "cy": cy}
    validate(camera, SCENE_CONSTRAINTS)
    intr = Intrinsics(
        width=width,
        height=height,
        fx=fx,
        fy=fy,
        cx=width / 2 if cx is None else cx,
        cy=height / 2 if cy is None else cy,
    )
    scene = default_scene(intrinsics=intr)
    if nominal is None and half_width is None:
        return scene
    n = scene.n_joints
    nom = _joint_vector("nominal", scene.nominal if nominal is None else nominal, n)
    given = DEFAULT_HALF_WIDTH if half_width is None else half_width
    half = _joint_vector("half_width", given, n, non_negative=True)
    lo, hi = nom - half, nom + half
    robot = scene.robot
    if np.any(hi < robot.lower_array) or np.any(lo > robot.upper_array):
        raise VmjError("the babbling region lies outside the joint limits")
    lo, hi = np.maximum(lo, robot.lower_array), np.minimum(hi, robot.upper_array)
    return replace(scene, nominal=tuple(map(float, nom))).with_region(lo, hi)

"""The robot presets: every simulated arm vmj knows, in one registry.

A :class:`RobotPreset` is plain data: the arm's DH model (:class:`RobotModel`, from
which the renderer generates its URDF), the nominal pose and the babbling box around
it, where the camera sits on the tool flange, and the layout of the marker board that
faces the camera at the nominal pose.  :func:`vmj.sim.scene.build_scene` turns a
preset into a :class:`vmj.sim.scene.Scene`.

Adding a robot is one entry here: its :class:`RobotModel` (if it is not in
:mod:`vmj.sim.robot`) and a :class:`RobotPreset` in :data:`PRESETS`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vmj.params import OneOf, check
from vmj.sim.robot import WAM4, RobotModel

__all__ = ["DEFAULT_ROBOT", "PRESETS", "WAM4_PRESET", "RobotPreset", "robot_names", "robot_preset"]


@dataclass(frozen=True)
class RobotPreset:
    """A simulated arm with its eye-in-hand camera and marker board.

    ``nominal`` and ``half_width`` (rad, one per joint) make the babbling box
    ``nominal +- half_width`` (clipped to the joint limits); ``mount_xyz`` (m) and
    ``mount_rpy`` (rad) place the camera in the tool frame (optical axis +z); the board
    lies ``board_distance`` (m) along the optical axis at the nominal pose, with
    square markers of side ``marker_size`` (m) centred at ``layout`` (board x right, y
    down as seen from the nominal pose, m), ArUco ids ``0 .. L-1``.
    """

    name: str
    model: RobotModel
    nominal: tuple[float, ...]
    half_width: tuple[float, ...]
    mount_xyz: tuple[float, float, float]
    mount_rpy: tuple[float, float, float]
    layout: tuple[tuple[float, float], ...]
    marker_size: float
    board_distance: float

    def __post_init__(self) -> None:
        n = self.model.n_joints
        for what in ("nominal", "half_width"):
            if len(getattr(self, what)) != n:
                raise ValueError(f"robot preset {self.name!r}: {what} needs {n} values")


#: The 4-DOF Barrett WAM of the paper.  Nominal pose: shoulder pitched forward, elbow
#: bent, so the camera looks slightly down at a board in front of the robot; q2 != 0
#: keeps joints 1 and 3 apart (at q2 = 0 their axes coincide and the Jacobian loses
#: rank).  Camera: 5 cm beside the tool axis, 3 cm out, looking along tool z, rotated
#: so that image "down" is the tool x axis (world-down at the nominal pose).  The
#: marker layout is irregular on purpose and compact (about 160 x 100 px at the nominal
#: pose), so that all eight markers stay in view over the whole babbling box: 99.98 %
#: of uniform samples in the box see all eight (the eye-in-hand camera turns about
#: 1,700 px per radian of joint 1 or 3, so the box is small in radians but large in
#: pixels).
WAM4_PRESET = RobotPreset(
    name="wam4",
    model=WAM4,
    nominal=(0.0, 0.6, 0.0, 1.3),
    half_width=(0.06, 0.045, 0.06, 0.045),
    mount_xyz=(0.0, 0.05, 0.03),
    mount_rpy=(0.0, 0.0, -np.pi / 2),
    layout=(
        (-0.075, -0.05),
        (-0.025, -0.055),
        (0.03, -0.045),
        (0.08, -0.05),
        (-0.07, 0.045),
        (-0.02, 0.04),
        (0.025, 0.05),
        (0.075, 0.045),
    ),
    marker_size=0.03,
    board_distance=0.6,
)

#: name -> preset: the robots :func:`vmj.sim.scene.build_scene` knows
PRESETS: dict[str, RobotPreset] = {p.name: p for p in (WAM4_PRESET,)}
#: the robot of a scene when none is named
DEFAULT_ROBOT = WAM4_PRESET.name


def robot_names() -> tuple[str, ...]:
    """The names of the registered presets, in registration order."""
    return tuple(PRESETS)


def robot_preset(robot: str | RobotPreset) -> RobotPreset:
    """The preset named ``robot`` (a preset itself is returned as it is).

    An unknown name is a :class:`vmj.errors.ParameterError` of ``robot`` listing the
    known names.
    """
    if isinstance(robot, RobotPreset):
        return robot
    check("robot", robot, [OneOf(*PRESETS)])
    return PRESETS[robot]

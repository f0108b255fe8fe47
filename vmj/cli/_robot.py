"""The robot options of the commands that build a scene (``--robot``, ``--base-link``,
``--tip-link``, ``--active-joints``) turned into what :func:`vmj.sim.scene.build_scene`
takes."""

from __future__ import annotations

from vmj.cli._common import split_list
from vmj.sim.robots import RobotPreset, resolve_robot

__all__ = ["scene_robot"]


def scene_robot(
    robot: str, base_link: str | None, tip_link: str | None, active_joints: str | None
) -> str | RobotPreset:
    """A preset's name, or the preset of a ``.urdf`` file's chain (checked there)."""
    joints = None if active_joints is None else tuple(split_list(active_joints, "--active-joints"))
    return resolve_robot(robot, base_link, tip_link, joints)

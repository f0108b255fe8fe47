"""A URDF arm in the PyBullet world: its own file and meshes, joints found by name.

:func:`load_urdf_arm` loads the file a :class:`vmj.sim.urdf.UrdfArm` was read from
(``useFixedBase``), puts the joints it holds at their angles, and finds the active
joints, the tip link and the links rigid with the tool (the tip and everything below
it: flange, hand, fingers), which the renderer does not draw (the eye-in-hand camera
would see them at a fixed place in its image; the eye-to-hand board is mounted there).
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array
from vmj.errors import VmjError
from vmj.sim._quiet import stdout_to_stderr
from vmj.sim.urdf import UrdfArm

with stdout_to_stderr():
    import pybullet as pb

__all__ = ["load_urdf_arm", "pose_to_pybullet"]


def load_urdf_arm(cid: int, arm: UrdfArm) -> tuple[int, dict[str, int], list[int], list[int], int]:
    """Load ``arm``'s URDF into client ``cid``: body id, link name -> index (the base is
    -1), the active joints' indices (in ``arm``'s order), the links rigid with the tool,
    the tip link's index."""
    if not arm.path:
        raise VmjError(f"the URDF of {arm.name!r} is not known: it cannot be rendered")
    with stdout_to_stderr():
        body = int(pb.loadURDF(arm.path, useFixedBase=True, physicsClientId=cid))
    if body < 0:
        raise VmjError(f"PyBullet could not load {arm.path}")
    n = pb.getNumJoints(body, physicsClientId=cid)
    info = [pb.getJointInfo(body, j, physicsClientId=cid) for j in range(n)]
    links = {pb.getBodyInfo(body, physicsClientId=cid)[0].decode(): -1}
    links |= {i[12].decode(): j for j, i in enumerate(info)}
    joints = {i[1].decode(): j for j, i in enumerate(info)}
    held = dict(zip([m.name for k, m in enumerate(arm.movable) if k not in arm.active],
                    arm.held, strict=True))  # fmt: skip
    for name, angle in held.items():
        pb.resetJointState(body, joints[name], angle, physicsClientId=cid)
    active = [joints[name] for name in arm.joint_names]
    tip = links[arm.tip_link]
    parent = {j: int(i[16]) for j, i in enumerate(info)}

    def below(j: int) -> bool:  # j is the tip or hangs from it
        while j >= 0:
            if j == tip:
                return True
            j = parent[j]
        return False

    rigid = [j for j in range(n) if below(j)]
    return body, links, active, rigid, tip


def pose_to_pybullet(T: Array) -> tuple[list[float], list[float]]:
    """A rigid transform ``(4, 4)`` as PyBullet's position and quaternion ``(x, y, z, w)``."""
    R = T[:3, :3]
    w = np.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    x = np.sqrt(max(0.0, 1.0 + R[0, 0] - R[1, 1] - R[2, 2])) / 2
    y = np.sqrt(max(0.0, 1.0 - R[0, 0] + R[1, 1] - R[2, 2])) / 2
    z = np.sqrt(max(0.0, 1.0 - R[0, 0] - R[1, 1] + R[2, 2])) / 2
    x = float(np.copysign(x, R[2, 1] - R[1, 2]))
    y = float(np.copysign(y, R[0, 2] - R[2, 0]))
    z = float(np.copysign(z, R[1, 0] - R[0, 1]))
    return [float(v) for v in T[:3, 3]], [x, y, z, float(w)]

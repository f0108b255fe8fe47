"""One pose's compiled kinematics and sure-visible projection are the float paths, bit for bit
(and those the batch's: tests/test_step_caches.py)."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.sim import features, one_pose
from vmj.sim.scene import build_scene
from vmj.sim.urdf import UrdfArm

pytest.importorskip("numba")


@pytest.mark.parametrize(("robot", "camera"), [("panda", "hand"), ("iiwa", "world")])
def test_the_compiled_pose_is_the_float_path(robot: str, camera: str) -> None:
    scene = build_scene(robot=robot, camera=camera)
    arm = scene.robot
    assert isinstance(arm, UrdfArm) and scene.markers is not None
    markers = scene.markers
    lo, hi = scene.region
    rng = np.random.default_rng(5)  # the box and three times its width: markers leave
    q = lo + (hi - lo) * np.concatenate(
        [rng.random((40, lo.size)), 3 * rng.random((40, lo.size)) - 1]
    )
    assert one_pose.compiled() is not None
    T_end = scene.T_tool_cam if camera == "hand" else None
    answered = 0
    for row in q:
        for keep in (False, True):
            args = (arm._plan, arm._end_floats(T_end), row[None, :], keep)
            fast, slow = one_pose.forward_one(*args, True), one_pose.forward_one(*args, False)
            assert all(
                a.tobytes() == b.tobytes() and a.shape == b.shape
                for a, b in zip(fast, slow, strict=True)
            )
        x, y, z = features.camera_points(scene, row[None, :], markers.centres_array)
        h = markers.size / np.sqrt(2.0)
        fast_s = features._sure_one(scene.intrinsics, h, x, y, z, True)
        slow_s = features._sure_one(scene.intrinsics, h, x, y, z, False)
        assert (fast_s is None) == (slow_s is None)
        if fast_s is not None and slow_s is not None:
            answered += 1
            assert all(
                a.tobytes() == b.tobytes() and a.dtype == b.dtype
                for a, b in zip(fast_s, slow_s, strict=True)
            )
    assert answered > 0 and (camera == "world" or answered < len(q))  # sure, and in doubt

"""Arms as their makers specify them: soft limits, per-joint velocity limits, the flange."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.servo.loop import servo
from vmj.servo.options import ServoOptions
from vmj.sim.robots import robot_preset
from vmj.sim.scene import CAMERA_HZ, build_scene


@pytest.mark.parametrize("robot", ["panda", "iiwa", "xarm6"])
@pytest.mark.parametrize("estimator", ["analytic", "broyden"])
def test_joint_velocities_never_exceed_the_limits(robot: str, estimator: str) -> None:
    """A clamp of 1 rad a frame leaves the arm's own limits to bind, on every logged step."""
    scene = build_scene(robot=robot)
    v_max = np.asarray(robot_preset(robot).velocity_limits)
    r = servo(scene, ServoOptions(estimator=estimator, seed=5, steps=40, max_step=1.0, gain=1.0))
    dq = np.column_stack([r.log[f"dq_{j}"] for j in range(scene.n_joints)])
    speed = np.abs(dq) * CAMERA_HZ  # rad/s over one frame
    assert np.all(speed <= v_max * (1 + 1e-12))
    assert np.any(speed >= v_max * (1 - 1e-9))  # the limit really bound some steps
    assert r.log["clamped"].any()


def test_scene_step_limits() -> None:
    scene = build_scene(robot="panda")
    v = 2.175 / 60
    cap = scene.step_limits(1.0)
    assert cap is not None
    np.testing.assert_allclose(cap, np.array([v] * 4 + [2.61 / 60] * 3))
    assert scene.step_limits(0.02) is None  # 0.02 rad a frame is below every joint's limit
    assert build_scene(robot="wam4").step_limits(0.02) is None  # no published limits here


def test_panda_has_the_datasheet_soft_limits() -> None:
    arm = robot_preset("panda").arm
    lo, hi = arm.lower_array, arm.upper_array
    assert (lo[3], hi[3]) == (-3.0718, -0.0698)  # joint 4, not the file's [-pi, 0]
    assert (lo[5], hi[5]) == (-0.0175, 3.7525)
    np.testing.assert_array_equal(lo[[0, 2, 4, 6]], -2.8973)
    assert lo[1] == -1.7628 and hi[1] == 1.7628


def test_iiwa_is_the_14_r820_with_its_flange() -> None:
    """The flange 0.126 m past the joint-6 axis (KUKA's drawing; the file's link 7: 0.081)."""
    arm = robot_preset("iiwa").arm
    assert arm.name == "iiwa 14 R820"
    rng = np.random.default_rng(6)
    q = rng.uniform(arm.lower_array, arm.upper_array, size=(5, 7)) * 0.5
    axes, points, T = arm.joint_axes(q)
    for i in range(5):
        d = axes[i, 5] / np.linalg.norm(axes[i, 5])
        v = T[i, :3, 3] - points[i, 5]
        assert np.linalg.norm(v - (v @ d) * d) == pytest.approx(0.126, abs=1e-12)
        # and on the joint-7 axis
        d7 = axes[i, 6] / np.linalg.norm(axes[i, 6])
        w = T[i, :3, 3] - points[i, 6]
        assert np.linalg.norm(w - (w @ d7) * d7) < 1e-12

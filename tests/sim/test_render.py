"""The PyBullet world against the numpy model: URDF, joint limits, link poses, rendering."""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest

from vmj.errors import VmjError
from vmj.sim.kinematics import invert_transforms
from vmj.sim.render import Simulation, projection_matrix, view_matrix, write_urdf
from vmj.sim.robot import WAM4, urdf
from vmj.sim.scene import Intrinsics, default_scene

# PyBullet's Bullet is built in single precision: poses agree with the float64 DH
# model to float32 round-off (measured max about 1.5e-7), not to 1e-9.
POS_TOL = 1e-6
ROT_TOL = 1e-6


@pytest.fixture(scope="module")
def sim() -> Iterator[Simulation]:
    with Simulation(default_scene()) as s:
        yield s


def _rz(theta: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(theta), np.sin(theta)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def test_sanity_poses_of_the_facts_sheet(sim: Simulation) -> None:
    tool0 = sim.link_poses(np.zeros(4))["tool"]
    np.testing.assert_allclose(tool0[:3, 3], [0.0, 0.0, 0.90], atol=POS_TOL)
    np.testing.assert_allclose(tool0[:3, :3], np.eye(3), atol=ROT_TOL)
    tool1 = sim.link_poses(np.array([0.0, 0.0, 0.0, np.pi / 2]))["tool"]
    np.testing.assert_allclose(tool1[:3, 3], [0.395, 0.0, 0.595], atol=POS_TOL)
    # base link = frame 0 = world
    np.testing.assert_allclose(sim.link_poses(np.zeros(4))["link0"], np.eye(4), atol=1e-12)


def test_pybullet_link_poses_match_numpy_fk(sim: Simulation) -> None:
    scene = sim.scene
    rng = np.random.default_rng(11)
    Q = rng.uniform(WAM4.lower_array, WAM4.upper_array, size=(50, 4))
    frames = WAM4.frames(Q)  # (P, 6, 4, 4): frames 0..4 and tool
    cams = scene.camera_poses(Q)
    worst = 0.0
    for p, q in enumerate(Q):
        poses = sim.link_poses(q)
        # link i carries DH frame i-1 turned by joint i
        for i in range(1, 5):
            expected = frames[p, i - 1] @ _rz(q[i - 1])
            worst = max(worst, float(np.abs(poses[f"link{i}"] - expected).max()))
        fixed = (("frame4", frames[p, 4]), ("tool", frames[p, 5]), ("camera", cams[p]))
        for name, expected in fixed:
            worst = max(worst, float(np.abs(poses[name] - expected).max()))
    assert worst < POS_TOL, worst
    # and they are not trivially equal: a different q gives a different camera pose
    assert np.abs(sim.camera_pose(Q[0]) - cams[1]).max() > 1e-2


def test_urdf_parses_with_revolute_joints_and_the_models_limits(sim: Simulation) -> None:
    text = urdf(WAM4, default_scene().T_tool_cam)
    root = ET.fromstring(text)
    revolute = [j for j in root.iter("joint") if j.get("type") == "revolute"]
    assert len(revolute) == WAM4.n_joints
    lo, hi = sim.joint_limits()
    np.testing.assert_allclose(lo, WAM4.lower_array, atol=1e-12)
    np.testing.assert_allclose(hi, WAM4.upper_array, atol=1e-12)
    n_rev = sum(
        pb.getJointInfo(sim.robot_id, j, physicsClientId=sim._client())[2] == pb.JOINT_REVOLUTE
        for j in range(pb.getNumJoints(sim.robot_id, physicsClientId=sim._client()))
    )
    assert n_rev == 4
    names = ["link0", "link1", "link2", "link3", "link4", "frame4", "tool", "camera"]
    assert sim.link_names == names


def test_write_urdf_loads_in_a_fresh_client(tmp_path: Path) -> None:
    path = write_urdf(default_scene(), tmp_path / "wam.urdf")
    cid = pb.connect(pb.DIRECT)
    try:
        body = pb.loadURDF(str(path), useFixedBase=True, physicsClientId=cid)
        assert pb.getNumJoints(body, physicsClientId=cid) == 7
    finally:
        pb.disconnect(physicsClientId=cid)


@pytest.mark.parametrize(
    ("joint", "value"),
    [(0, 2.6001), (1, -2.0001), (2, 2.81), (3, -0.91), (3, 3.2)],
)
def test_set_joints_outside_limits_raises(sim: Simulation, joint: int, value: float) -> None:
    q = np.zeros(4)
    q[joint] = value
    with pytest.raises(VmjError, match=f"joint {joint + 1}"):
        sim.set_joints(q)


def test_set_joints_at_the_limits_is_accepted(sim: Simulation) -> None:
    sim.set_joints(WAM4.lower_array)
    sim.set_joints(WAM4.upper_array)
    with pytest.raises(VmjError, match="4 joint angles"):
        sim.set_joints(np.zeros(3))
    with pytest.raises(VmjError, match="finite"):
        sim.set_joints(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(VmjError, match="expected one pose, got 2 rows"):
        sim.set_joints(np.zeros((2, 4)))
    sim.set_joints(np.full((1, 4), 0.5))  # one row is one pose
    np.testing.assert_allclose(
        sim.link_poses(np.full(4, 0.5))["tool"], WAM4.tool_pose(np.full(4, 0.5))[0], atol=POS_TOL
    )


@pytest.mark.parametrize("supersample", [0, 9, 2.0, -1])
def test_supersample_rule(supersample: object) -> None:
    with pytest.raises(VmjError, match=r"supersample must be an integer in \[1, 8\]"):
        Simulation(default_scene(), supersample=supersample)  # type: ignore[arg-type]


def test_view_and_projection_matrices_reproduce_the_pinhole() -> None:
    """Clip-space mapping of camera points equals TinyRenderer's pixel convention."""
    intr = Intrinsics(width=640, height=480, fx=810.0, fy=790.0, cx=321.5, cy=238.25)
    rng = np.random.default_rng(3)
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.3]
    pc = np.column_stack(
        [rng.uniform(-0.2, 0.2, 20), rng.uniform(-0.2, 0.2, 20), rng.uniform(0.3, 2.0, 20)]
    )
    pw = pc + T[:3, 3]
    clip = (projection_matrix(intr) @ view_matrix(T) @ np.column_stack([pw, np.ones(20)]).T).T
    ndc = clip[:, :3] / clip[:, 3:]
    u = intr.fx * pc[:, 0] / pc[:, 2] + intr.cx
    v = intr.fy * pc[:, 1] / pc[:, 2] + intr.cy
    # TinyRenderer: pixel i sampled at viewport x = i; rows flipped: row v <-> viewport y = H-1-v
    np.testing.assert_allclose((ndc[:, 0] + 1) * intr.width / 2, u, atol=1e-9)
    np.testing.assert_allclose(intr.height - 1 - (ndc[:, 1] + 1) * intr.height / 2, v, atol=1e-9)
    # the view matrix is the inverse camera pose with the y and z axes flipped
    np.testing.assert_allclose(view_matrix(T), np.diag([1.0, -1, -1, 1]) @ invert_transforms(T))


def test_render_is_a_grayscale_image_with_the_markers(sim: Simulation) -> None:
    scene = sim.scene
    img = sim.render(np.asarray(scene.nominal))
    assert img.dtype == np.uint8
    assert img.shape == (scene.intrinsics.height, scene.intrinsics.width)
    # flat, unlit, nearest-texel rendering without supersampling: only black and white
    assert set(np.unique(img).tolist()) <= {0, 255}
    dark = np.mean(img == 0)
    assert 0.005 < dark < 0.1  # eight 40-px markers, about half of each black
    # looking away from the board: an empty (white) image
    q_away = np.asarray(scene.nominal) + np.array([0.0, 0.3, 0.0, 0.0])
    assert np.all(sim.render(q_away) == 255)


def test_closed_simulation_refuses_work() -> None:
    s = Simulation(default_scene())
    s.close()
    s.close()  # idempotent
    with pytest.raises(VmjError, match="closed"):
        s.set_joints(np.zeros(4))


def test_simulations_are_independent_clients() -> None:
    scene = default_scene()
    with Simulation(scene) as a, Simulation(scene) as b:
        assert a._client() != b._client()
        a.set_joints(np.zeros(4))
        b.set_joints(np.full(4, 0.5))  # must not move a's arm
        tool_a = a._pose(a._link_names["tool"])
        tool_b = b._pose(b._link_names["tool"])
        np.testing.assert_allclose(tool_a[:3, 3], [0, 0, 0.9], atol=POS_TOL)
        np.testing.assert_allclose(tool_b, WAM4.tool_pose(np.full(4, 0.5))[0], atol=POS_TOL)


def test_temporary_files_are_removed_once_loaded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with Simulation(default_scene()) as s:
        assert list(tmp_path.iterdir()) == []  # URDF, OBJ quads and PNGs are gone ...
        img = s.render(np.asarray(s.scene.nominal))
    assert (img == 0).any()  # ... and the markers still render from memory

"""What the servo step keeps between calls is dropped when what it was made from changes:
one pose's kinematics and its end transform, a scene's camera mount, the estimator's
k-nearest config (each against the same quantity computed afresh); one pose's projection
on floats is the array path's, byte for byte."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.sim import features
from vmj.sim.kinematics import transform
from vmj.sim.scene import build_scene


def test_one_pose_kinematics_follows_an_end_transform_changed_in_place() -> None:
    robot = build_scene(robot="panda").robot
    q = np.linspace(-0.3, 0.4, robot.n_joints)
    T_end = transform((0.01, 0.05, 0.03), (0.1, -0.2, 0.3))
    first = robot.pose_soa(q[None, :], T_end)
    T_end[:3, 3] = (0.2, -0.1, 0.4)  # the same array, other bytes
    R, t = robot.pose_soa(q[None, :], T_end)
    R2, t2 = robot.pose_soa(np.stack([q, q]), T_end)  # the batch path: no cache
    assert np.array_equal(R[:, :, 0], R2[:, :, 0]) and np.array_equal(t[:, 0], t2[:, 0])
    assert not np.allclose(t, first[1])
    assert np.array_equal(
        robot.pose_soa(q[None, :])[1][:, 0], robot.pose_soa(np.stack([q, q]))[1][:, 0]
    )


def test_a_scene_hands_out_copies_of_its_mount() -> None:
    scene = build_scene(robot="panda")
    T = scene.T_tool_cam
    expected = transform(scene.mount_xyz, scene.mount_rpy)
    assert np.array_equal(T, expected)
    T[:3, 3] = 9.0  # a caller's copy: the scene's mount is not changed
    assert np.array_equal(scene.T_tool_cam, expected)
    world = build_scene(robot="panda", camera="world")
    assert np.array_equal(world.T_world_cam, transform(world.mount_xyz, world.mount_rpy))


def test_the_kept_config_follows_parameters_set_either_way() -> None:
    rng = np.random.default_rng(3)
    Q = rng.normal(size=(300, 4))
    S = Q @ rng.normal(size=(4, 6)) + rng.normal(scale=0.5, size=(300, 6))
    q, s = Q[:2] + 0.01, S[:2]

    def fresh(**params: object) -> LocalJacobianEstimator:
        return LocalJacobianEstimator("irls-gm", k=60, backend="numpy", **params).fit(Q, S)  # type: ignore[arg-type]

    est = fresh()
    before = dict(vars(est))
    full = est.predict(q, s)
    assert vars(est) == before  # what predict keeps, it keeps inside (check_dict_unchanged)
    est.max_iter = 1  # scikit-learn's way: an attribute set directly
    one = est.predict(q, s)
    assert np.array_equal(one.J, fresh(max_iter=1).predict(q, s).J)
    assert one.iterations.max() == 1 < full.iterations.max()
    est.set_params(max_iter=100, tol=1e-3)
    assert np.array_equal(est.predict(q, s).J, fresh(tol=1e-3).predict(q, s).J)
    assert np.array_equal(est.predict(q[:1], s[:1]).J, fresh(tol=1e-3).predict(q[:1], s[:1]).J)


@pytest.mark.parametrize("camera", ["hand", "world"])
def test_one_pose_projection_on_floats_equals_the_array_path(
    camera: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    scene = build_scene(robot="panda", camera=camera)
    lo, hi = scene.region
    rng = np.random.default_rng(11)  # the box and three times its width: markers leave
    q = lo + (hi - lo) * np.concatenate(
        [rng.random((60, lo.size)), 3 * rng.random((60, lo.size)) - 1]
    )
    real, answers = features._sure_one, []

    def counted(*args: Any) -> Any:
        answers.append(real(*args))
        return answers[-1]

    monkeypatch.setattr(features, "_sure_one", counted)
    rows = [features._project_visible(scene, q[i : i + 1]) for i in range(len(q))]
    assert sum(a is not None for a in answers) > len(q) // 2  # the float path answered
    monkeypatch.setattr(features, "_sure_one", lambda *args: None)  # the array path only
    for i, one in enumerate(rows):
        ref = features._project_visible(scene, q[i : i + 1])
        assert all(
            a.tobytes() == b.tobytes() and a.dtype == b.dtype for a, b in zip(one, ref, strict=True)
        )
    assert camera == "world" or any(not r[2].all() for r in rows)  # markers left the view

"""Servo task families: far start/goal pairs, moving goals, the scenarios of every robot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vmj.errors import VmjError
from vmj.servo.loop import servo
from vmj.servo.options import ServoOptions
from vmj.servo.scenarios import find_scenario, list_scenarios, load_scenario
from vmj.servo.tasks import FAR_BAND, MOVE_STEPS, TASKS, draw_far_pair, draw_trial
from vmj.sim.features import geometric_features
from vmj.sim.robots import robot_names
from vmj.sim.scene import build_scene


@pytest.mark.parametrize("robot", ["wam4", "panda"])
def test_far_pairs_lie_near_opposite_corners(robot: str) -> None:
    scene = build_scene(robot=robot)
    lo, hi = scene.region
    c, h = (lo + hi) / 2, (hi - lo) / 2
    rng = np.random.default_rng(0)
    for _ in range(20):
        start, goal = draw_far_pair(scene, rng)
        a, b = (start - c) / h, (goal - c) / h  # in [-1, 1] per joint
        assert np.all(np.abs(a) >= 1 - FAR_BAND - 1e-12) and np.all(np.abs(a) <= 1 + 1e-12)
        assert np.all(np.abs(b) >= 1 - FAR_BAND - 1e-12)
        assert np.all(np.sign(a) == -np.sign(b))
        assert geometric_features(scene, np.stack([start, goal]))[1].all()
    again = draw_far_pair(scene, np.random.default_rng(0))
    first = draw_far_pair(scene, np.random.default_rng(0))
    np.testing.assert_array_equal(again, first)


def test_a_moving_goal_is_a_smooth_seen_path() -> None:
    scene = build_scene(robot="panda")
    trial = draw_trial(scene, "moving-target", np.random.default_rng(3))
    path = trial.goal_path
    assert path is not None and path.shape == (MOVE_STEPS + 1, scene.n_features)
    s_goal, _ = geometric_features(scene, trial.goal)
    np.testing.assert_allclose(path[-1], s_goal[0], atol=1e-9)
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps[0] < steps[MOVE_STEPS // 2] and steps[-1] < steps[MOVE_STEPS // 2]  # a ramp
    assert np.all(path != 0.0)  # every marker seen on the way


def test_the_run_cannot_end_while_the_goal_moves() -> None:
    scene = build_scene(robot="panda")
    trial = draw_trial(scene, "moving-target", np.random.default_rng(3))
    assert trial.goal_path is not None
    opts = ServoOptions(estimator="analytic", steps=400, seed=0)
    # the arm starts on the first goal: a fixed goal would be reached at once
    first = trial.goal_path[0]
    start = None
    rng = np.random.default_rng(9)
    lo, hi = scene.region
    for _ in range(2000):  # the first goal's pose: the ramp's start (found by its features)
        q = lo + (hi - lo) * rng.random(scene.n_joints)
        if np.linalg.norm(geometric_features(scene, q)[0][0] - first) < 60:
            start = q
            break
    assert start is not None
    r = servo(scene, opts, start, trial.goal, goal_path=trial.goal_path)
    assert r.status == "converged" and r.summary["steps"] >= MOVE_STEPS
    # the arm followed the goal: it ends on the path's last goal, and half-way along the
    # ramp it is nearer the goal of that frame than the first goal is
    S = np.stack([r.log[f"s_{m}"] for m in range(scene.n_features)], axis=1)
    assert np.linalg.norm(S[-1] - trial.goal_path[-1]) < 1.0
    half = MOVE_STEPS // 2
    s_half = S[half]
    goal_half = trial.goal_path[half]
    assert np.linalg.norm(s_half - goal_half) < 0.5 * np.linalg.norm(first - goal_half)
    fixed = servo(scene, opts, start, trial.goal)
    assert fixed.status == "converged" and fixed.summary["steps"] < MOVE_STEPS


def test_an_unknown_task_is_refused(tmp_path: Path) -> None:
    with pytest.raises(VmjError, match="task must be one of"):
        draw_trial(build_scene(), "reach-near", np.random.default_rng(0))
    bad = tmp_path / "bad.toml"
    bad.write_text('task = "reach-near"\n')
    with pytest.raises(VmjError, match="task must be one of default, reach-far"):
        load_scenario(bad)
    bad.write_text("[scene]\nrobot = 3\n")
    with pytest.raises(VmjError, match=r"scene\.robot must be a string"):
        load_scenario(bad)


def test_every_robot_has_a_scenario_of_every_family() -> None:
    names = {s.name for s in list_scenarios()}
    for robot in robot_names():
        for task in TASKS[1:]:
            sc = find_scenario(f"{task}-{robot}")
            assert sc.task == task and sc.name in names
            scene = sc.scene()
            assert scene.robot == build_scene(robot=robot).robot
            assert sc.with_scene(camera="world").scene().camera == "world"


@pytest.mark.parametrize(("robot", "markers"), [("panda", 5), ("xarm6", 3)])
def test_any_even_feature_count(robot: str, markers: int) -> None:
    """A board of ``markers`` markers (M = 2 * markers): babble, estimate, servo."""
    from dataclasses import replace

    from vmj.estimation.estimator import LocalJacobianEstimator
    from vmj.sim.babble import CollectOptions, collect
    from vmj.sim.features import exact_jacobian
    from vmj.sim.robots import PRESETS

    preset = replace(PRESETS[robot], name=f"{robot}-{markers}",
                     layout=PRESETS[robot].layout[:markers])  # fmt: skip
    scene = build_scene(robot=preset, camera="world")
    data = collect(scene, CollectOptions(n=400, seed=0))
    assert data["s"].shape == (400, 2 * markers)
    q = data["q"][:5] + 1e-4
    J = exact_jacobian(scene, q)
    est = LocalJacobianEstimator("lls", k=60).fit(data["q"], data["s"])
    J_hat = est.predict(q, geometric_features(scene, q)[0]).J
    assert np.linalg.norm(J_hat - J) / np.linalg.norm(J) < 0.05
    r = servo(scene, ServoOptions(estimator="irls-gm", steps=200, seed=1),
              memory=(data["q"], data["s"]))  # fmt: skip
    assert r.status == "converged"

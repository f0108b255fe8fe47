"""The large-motion task family: real-scale starts, composed with any arm and camera."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vmj._types import Array
from vmj.errors import VmjError
from vmj.servo.large_motion import DEPTH, ROLL_DEG, START_ERROR_PX, draw_large_motion, motion_of
from vmj.servo.options import ServoOptions
from vmj.servo.scenarios import compose_scenario, find_scenario
from vmj.servo.stats import run_stats
from vmj.servo.stats_options import Condition, StatsOptions
from vmj.sim.features import geometric_features
from vmj.sim.scene import build_scene


@pytest.mark.parametrize("camera", ["hand", "world"])
def test_large_motion_draws_are_at_real_scale(camera: str) -> None:
    scene = build_scene(robot="panda", camera=camera)
    lo, hi = scene.robot.lower_array, scene.robot.upper_array
    outs = 0
    for i in range(3):
        start, goal = draw_large_motion(scene, np.random.default_rng([i, 7]))
        again = draw_large_motion(scene, np.random.default_rng([i, 7]))
        assert np.array_equal(start, again[0]) and np.array_equal(goal, again[1])
        assert np.all((start >= lo) & (start <= hi) & (goal >= lo) & (goal <= hi))
        s, vis = geometric_features(scene, np.stack([start, goal]))
        assert vis[1].all() and vis[0].sum() >= 4
        rows = np.repeat(vis[0] & vis[1], 2)
        err = float(np.linalg.norm(s[0][rows] - s[1][rows]))
        assert START_ERROR_PX[0] <= err <= START_ERROR_PX[1]
        turn, depth = motion_of(scene, start, goal)
        # a 7-joint arm reaches the drawn relative pose: the turn and depth change as drawn
        assert ROLL_DEG[0] - 1e-6 <= turn <= ROLL_DEG[1] + 1e-6
        lo_d, hi_d = DEPTH[0] / (1 + DEPTH[0]), DEPTH[1] / (1 - DEPTH[1])
        assert lo_d - 1e-6 <= depth <= hi_d + 1e-6
        outs += int(not vis[0].all())
    assert outs >= 1 or camera == "world"  # seeds 0-2 (hand): markers out of view at start


def test_family_scenarios_compose_with_robot_and_camera() -> None:
    sc = find_scenario("large-motion").with_scene(robot="iiwa", camera="world")
    scene = sc.scene()
    assert sc.task == "large-motion"
    assert scene.robot.name == "iiwa 14 R820" and scene.camera == "world"
    assert find_scenario("reach-far").with_scene(robot="xarm6").scene().n_joints == 6
    # the old names stay: the same family on the named arm
    old = find_scenario("reach-far-panda")
    assert old.task == "reach-far" and old.arm["robot"] == "panda"


def test_a_family_composed_with_an_arm_is_the_arms_own_scenario(tmp_path: Path) -> None:
    """``large-motion`` with ``wam4`` reads large-motion-wam4.toml (its memory babbled along
    the family's eye-in-hand trials), ``reach-far`` with ``wam4`` its wider region; another
    camera than the file's, no arm, or a path, compose the family file with the arm."""
    own = compose_scenario("large-motion", robot="wam4", camera="hand")
    assert own.name == "large-motion-wam4" and own.memory["task_draws"] == 100
    assert own.arm == {"robot": "wam4", "camera": "hand"}
    assert own.path == find_scenario("large-motion-wam4").path
    far = compose_scenario("reach-far", robot="wam4").region["half_width"]
    assert np.array_equal(far, [0.12, 0.09, 0.12, 0.09])
    assert "half_width" not in find_scenario("reach-far").region
    assert compose_scenario("large-motion", robot="ur5e").name == "large-motion-ur5e"
    for plain in (
        compose_scenario("large-motion", robot="wam4", camera="world"),
        compose_scenario("large-motion", camera="world"),
    ):
        assert plain.name == "large-motion" and "task_draws" not in plain.memory
    path = tmp_path / "large-motion.toml"
    path.write_text('task = "large-motion"\n')
    assert compose_scenario(str(path), robot="wam4").name == "large-motion"
    with pytest.raises(VmjError, match="unknown scenario 'large-motio'"):
        compose_scenario("large-motio", robot="wam4")


def test_stats_rows_carry_the_start_error_and_markers_out() -> None:
    scene = build_scene(robot="panda")
    opts = StatsOptions(
        trials=2, estimators=("analytic",), conditions=(Condition(),), base=ServoOptions(steps=3)
    )
    rows = run_stats(scene, None, opts, task="large-motion")
    for r in rows:
        start = np.asarray(r["start"])
        goal = np.asarray(r["goal"])
        s, vis = geometric_features(scene, np.stack([start, goal]))
        both = np.repeat(vis[0] & vis[1], 2)
        assert r["start_error_px"] == pytest.approx(np.linalg.norm(s[0][both] - s[1][both]))
        assert r["start_error_px"] >= 200
        assert r["start_markers_out"] == int((~vis[0]).sum())


def test_a_scenario_memory_box_widened_by_scale(tmp_path: Path) -> None:
    from vmj.errors import VmjError
    from vmj.servo.scenarios import load_scenario

    path = tmp_path / "wide.toml"
    path.write_text('[scene]\nrobot = "panda"\n[memory]\nn = 200\nseed = 1\nscale = 3\n')
    sc = load_scenario(path)
    pairs, _ = sc.memory_pairs()
    assert pairs is not None
    Q = pairs[0]
    lo, hi = sc.scene().region
    c, h = (lo + hi) / 2, (hi - lo) / 2
    assert np.all(np.abs(Q - c) <= 3 * h + 1e-12)
    assert np.any(np.abs(Q - c) > 1.5 * h)  # outside the region itself: the box is wider
    path.write_text("[memory]\nn = 10\nscale = 0\n")
    with pytest.raises(VmjError, match=r"memory.scale must be a number > 0"):
        load_scenario(path)


def _on_a_segment(q: Array, a: Array, b: Array, h: Array) -> bool:
    """Some ``t`` in [0, 1] with ``|q - (a + t (b - a))| <= h`` on every joint."""
    lo_t, hi_t = 0.0, 1.0
    for qj, aj, dj, hj in zip(q, a, b - a, h, strict=True):
        if dj == 0.0:
            if abs(qj - aj) > hj + 1e-12:
                return False
            continue
        t0, t1 = sorted(((qj - hj - aj) / dj, (qj + hj - aj) / dj))
        lo_t, hi_t = max(lo_t, t0 - 1e-12), min(hi_t, t1 + 1e-12)
    return lo_t <= hi_t


def test_a_memory_babbled_along_the_tasks_trials(tmp_path: Path) -> None:
    """``[memory] task_draws``: each pose lies within the box's half-widths of the joint
    path of its trial (the trials redrawn from the memory's own stream), the poses spread
    along the paths, and the provenance says so; bad values are one-line errors."""
    from vmj.errors import VmjError
    from vmj.servo.scenarios import MEMORY_TASK_STREAM, load_scenario
    from vmj.servo.tasks import draw_trial

    path = tmp_path / "along.toml"
    path.write_text('task = "reach-far"\n[memory]\nn = 60\nseed = 3\ntask_draws = 4\n')
    sc = load_scenario(path)
    pairs, record = sc.memory_pairs()
    assert pairs is not None and record["task_draws"] == 4 and pairs[0].shape == (60, 4)
    scene = sc.scene()
    lo, hi = scene.region
    h = (hi - lo) / 2
    rng = np.random.default_rng([3, MEMORY_TASK_STREAM])
    trials = [draw_trial(scene, "reach-far", rng) for _ in range(4)]
    far = 0
    for i, q in enumerate(pairs[0]):
        t = trials[i % 4]
        assert _on_a_segment(q, t.start, t.goal, h)
        far += int(not _on_a_segment(q, t.start, t.start, h))  # not all at the start
    assert far >= 30
    s, _ = geometric_features(scene, pairs[0])
    np.testing.assert_array_equal(pairs[1], s)  # what the camera sees there
    for text, message in (
        ("task_draws = -1", r"memory.task_draws must be >= 0"),
        ("task_draws = 1.5", r"memory.task_draws must be an integer"),
        ('task_draws = 2\nmode = "walk"', r"memory.task_draws babbles given poses"),
    ):
        path.write_text(f"[memory]\nn = 10\n{text}\n")
        with pytest.raises(VmjError, match=message):
            load_scenario(path)

"""ServoController: vmj servo's control law in a user's loop, from an empty memory."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np
import pytest

import vmj
from vmj.data.outliers import KINDS, corrupt_rows
from vmj.errors import ParameterError, VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.servo.controller import ServoController
from vmj.servo.loop import ServoOptions, servo
from vmj.servo.poses import draw_start_goal
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene


def _goal(scene: Scene, q: np.ndarray) -> np.ndarray:
    s, vis = geometric_features(scene, q[None, :])
    return np.where(np.repeat(vis[0], 2), s[0], np.nan)


def _true_error(scene: Scene, q: np.ndarray, goal: np.ndarray) -> float:
    s, vis = geometric_features(scene, q[None, :])
    rows = np.repeat(vis[0], 2) & np.isfinite(goal)
    return float(np.linalg.norm(s[0][rows] - goal[rows]))


def _memory(scene: Scene, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = scene.region
    Q = np.random.default_rng(seed).uniform(lo, hi, size=(n, lo.size))
    return Q, geometric_features(scene, Q)[0]


def _user_loop(
    scene: Scene, seed: int, steps: int = 300
) -> tuple[ServoController, float, list[str]]:
    """A user's loop: 20 % of the frames mistracked (one marker moved 100 px), robust."""
    rng = np.random.default_rng(seed)
    q, q_goal = draw_start_goal(scene, rng)
    goal = _goal(scene, q_goal)
    lo, hi = scene.robot.lower_array, scene.robot.upper_array
    ctl = ServoController(
        goal=goal,
        estimator=LocalJacobianEstimator("irls-gm", k=50, weighting="marker"),
        joint_limits=(lo, hi),
        control="robust",
    )
    statuses = []
    for _ in range(steps):
        s, vis = geometric_features(scene, q[None, :])
        if rng.random() < 0.2:
            s = corrupt_rows(s, vis, np.zeros(1, np.int64), KINDS["mistracking"], rng, 100.0).s
        seen = np.where(np.repeat(vis, 2, axis=1), s, np.nan)[0]
        dq = ctl.step(q, seen)
        statuses.append(str(ctl.status))
        if ctl.status in ("converged", "diverged"):
            break
        q = q + dq
        assert np.all(q >= lo) and np.all(q <= hi)
    return ctl, _true_error(scene, q, goal), statuses


def test_reaches_the_goal_from_an_empty_memory_with_mistracked_frames(scene: Scene) -> None:
    reached = 0
    for seed in range(5):
        ctl, err, statuses = _user_loop(scene, seed)
        N = scene.n_joints
        assert statuses[: 2 * N] == ["exploring"] * (2 * N)  # orthogonal moves first
        assert statuses[2 * N] == "running"
        assert ctl.memory_size == len(statuses) - 1  # every frame seen is in the memory
        assert isinstance(ctl.estimator, LocalJacobianEstimator)
        assert ctl.estimator.k == 50  # the estimator given is never changed
        reached += ctl.status == "converged" and err < 1.0
    assert reached >= 4


def test_same_commands_as_vmj_servo(scene: Scene) -> None:
    """From the same memory, start and goal, the controller's poses are vmj servo's, bit
    for bit (plain and robust control)."""
    memory = _memory(scene, 300, 5)
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(9))
    goal = _goal(scene, q_goal)
    for control in ("plain", "robust"):
        opts = ServoOptions(estimator="irls-gm", k=40, steps=60, control=control)
        res = servo(scene, opts, start=q0, goal=q_goal, memory=memory)
        est = LocalJacobianEstimator("irls-gm", k=40)
        lo, hi = scene.robot.lower_array, scene.robot.upper_array
        ctl = ServoController(
            goal=goal, estimator=est, joint_limits=(lo, hi), control=control, memory=memory
        )
        q_log = np.column_stack([res.log[f"q_{j}"] for j in range(scene.n_joints)])
        q = q0.copy()
        for row in q_log:
            np.testing.assert_array_equal(q, row)
            s, vis = geometric_features(scene, q[None, :])
            q = q + ctl.step(q, np.where(np.repeat(vis, 2, axis=1), s, np.nan)[0])
        assert res.status == ctl.status == "converged"


def test_lost_markers_hold_the_arm_and_errors_are_one_line(scene: Scene) -> None:
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(1))
    goal = _goal(scene, q_goal)
    ctl = vmj.ServoController(goal=goal)
    assert ctl.status == "exploring"
    dq = ctl.step(q0, np.full(goal.size, np.nan))  # exploring: a probe move all the same
    assert np.count_nonzero(dq) == 1
    with pytest.raises(VmjError, match="s has 3 features but the goal has 16"):
        ctl.step(q0, np.zeros(3))
    with pytest.raises(VmjError, match="q contains NaN"):
        ctl.step(np.full(4, np.nan), goal)
    with pytest.raises(ParameterError, match="gain"):
        ServoController(goal=goal, gain=-1.0)
    with pytest.raises(ParameterError, match="control"):
        ServoController(goal=goal, control="fancy")
    with pytest.raises(VmjError, match="q has 4 joints but joint_limits have 1"):
        ServoController(goal=goal, joint_limits=([0.0], [1.0])).step(q0, goal)
    few = np.full(goal.size, np.nan)
    few[:2] = 1.0
    with pytest.raises(VmjError, match="the goal has only 1 marker; at least 2 are needed"):
        ServoController(goal=few).step(q0, goal)


def test_no_goal_marker_seen_is_lost(scene: Scene) -> None:
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(2))
    goal = _goal(scene, q_goal)
    ctl = ServoController(goal=goal, memory=_memory(scene, 50, 1))
    dq = ctl.step(q0, np.full(goal.size, np.nan))
    assert ctl.status == "lost"
    np.testing.assert_array_equal(dq, np.zeros(4))
    s, _ = geometric_features(scene, q0[None, :])
    assert np.any(ctl.step(q0, s[0]) != 0) and ctl.status == "running"


def test_the_control_loop_example_of_the_docs_runs_and_prints_what_the_page_shows() -> None:
    page = (Path(__file__).resolve().parents[2] / "docs" / "your-robot.md").read_text()
    section = page.split("## 6. In your own control loop", 1)[1]
    found = re.search(r"```python\n(.*?)```\n\nprints\n\n```\n(.*?)```", section, re.DOTALL)
    assert found is not None
    code, shown = found.groups()
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "docs/your-robot.md", "exec"), {"__name__": "__doc_example__"})
    assert out.getvalue() == shown
    assert shown.startswith("converged: ")


def test_converged_holds_within_the_band_and_reengages_outside_it(scene: Scene) -> None:
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(3))
    goal = _goal(scene, q_goal)
    ctl = ServoController(goal=goal, memory=_memory(scene, 200, 2))
    np.testing.assert_array_equal(ctl.step(q_goal, goal), np.zeros(4))  # at the goal
    assert ctl.status == "converged"
    assert ctl.status.reason == "control error 0.00 px below threshold_px 1"
    near = goal.copy()
    near[0] += 1.5  # 1.5 px: inside the 2 px band
    np.testing.assert_array_equal(ctl.step(q_goal, near), np.zeros(4))
    assert ctl.status == "converged" and "within 2 px" in ctl.status.reason
    s0 = _goal(scene, q0)  # the arm pushed back to the start
    assert np.any(ctl.step(q0, s0) != 0)
    assert ctl.status == "running" and ctl.status.reason.startswith("re-engaged: control error")
    ctl.reset()
    assert ctl.status == "running" and ctl.status.reason == "reset: a new leg"

"""ServoController in a real loop: states that tell the truth, goals that change, time and
velocity, the history and the memory it learned, and one-line errors."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vmj.data import io
from vmj.errors import VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.servo.control import AdaptiveGain
from vmj.servo.controller import ServoController
from vmj.servo.loop import ServoOptions, servo
from vmj.servo.motion import limit_motion
from vmj.servo.poses import draw_start_goal
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene


def _see(scene: Scene, q: np.ndarray) -> np.ndarray:
    s, vis = geometric_features(scene, q[None, :])
    return np.where(np.repeat(vis[0], 2), s[0], np.nan)


def _memory(scene: Scene, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = scene.region
    Q = np.random.default_rng(seed).uniform(lo, hi, size=(n, lo.size))
    return Q, geometric_features(scene, Q)[0]


def _est() -> LocalJacobianEstimator:
    return LocalJacobianEstimator("irls-gm", k=40)


def _limits(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    return scene.robot.lower_array, scene.robot.upper_array


def _run(
    scene: Scene, ctl: ServoController, q: np.ndarray, frames: int, stop: tuple[str, ...]
) -> tuple[np.ndarray, list[str]]:
    statuses: list[str] = []
    for _ in range(frames):
        dq = ctl.step(q, _see(scene, q))
        statuses.append(str(ctl.status))
        if ctl.status in stop:
            break
        q = q + dq
    return q, statuses


def test_a_parked_arm_is_at_limit_within_50_frames(scene: Scene) -> None:
    """The goal lies past joint 0's upper limit: the arm parks at the limit, and says so."""
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(4))
    lo, hi = _limits(scene)
    hi = hi.copy()
    hi[0] = (q0[0] + q_goal[0]) / 2 if q_goal[0] > q0[0] else hi[0]
    lo = lo.copy()
    lo[0] = (q0[0] + q_goal[0]) / 2 if q_goal[0] < q0[0] else lo[0]
    ctl = ServoController(
        goal=_see(scene, q_goal),
        estimator=_est(),
        joint_limits=(lo, hi),
        memory=_memory(scene, 300, 1),
    )
    q = q0.copy()
    parked_at = None
    for frame in range(400):
        q = q + ctl.step(q, _see(scene, q))
        if parked_at is None and (q[0] in (lo[0], hi[0])):
            parked_at = frame
        if ctl.status in ("at_limit", "stalled"):
            break
    assert parked_at is not None
    assert ctl.status == "at_limit" and frame - parked_at <= 50
    assert ctl.status.reason.endswith("joint(s) 0 held at their limits")
    assert ctl.control_error > 5.0  # far from the goal: not converged, and not running


def test_a_lost_marker_under_plain_control_is_lost_at_once(scene: Scene) -> None:
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(5))
    ctl = ServoController(goal=_see(scene, q_goal), control="plain", memory=_memory(scene, 300, 2))
    q, _ = _run(scene, ctl, q0, 3, ())
    assert ctl.status == "running"
    s = _see(scene, q)
    s[4:6] = np.nan  # marker 2 lost
    dq = ctl.step(q, s)
    assert ctl.status == "lost" and ctl.status.reason.startswith("goal marker(s) 2 not seen")
    assert np.any(dq != 0)  # it servoes on the markers it sees
    s[:] = np.nan
    s[:2] = 300.0  # one marker left: too few rows for 4 joints, the arm is held
    np.testing.assert_array_equal(ctl.step(q, s), np.zeros(4))
    assert ctl.status == "lost" and "at least 2 are needed to control 4 joints" in ctl.status.reason


@pytest.mark.parametrize("control", ["plain", "robust"])
def test_a_push_after_convergence_is_corrected(scene: Scene, control: str) -> None:
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(6))
    goal = _see(scene, q_goal)
    ctl = ServoController(goal=goal, control=control, memory=_memory(scene, 400, 3))
    q, statuses = _run(scene, ctl, q0, 200, ("converged",))
    assert statuses[-1] == "converged"
    for _ in range(5):  # held at the goal
        q = q + ctl.step(q, _see(scene, q))
        assert ctl.status == "converged"
    pushed = q + np.array([0.0, 0.05, 0.0, 0.0])
    e_push = float(np.linalg.norm(_see(scene, pushed) - goal))
    assert e_push >= 100.0
    q, statuses = _run(scene, ctl, pushed, 200, ("converged",))
    assert statuses[0] == "running"
    assert statuses[-1] == "converged"
    assert np.linalg.norm(_see(scene, q) - goal) < 1.0


def test_set_goal_mid_run_and_a_goal_trajectory_are_reached(scene: Scene) -> None:
    rng = np.random.default_rng(7)
    q0, q_a = draw_start_goal(scene, rng)
    _, q_b = draw_start_goal(scene, rng)
    ctl = ServoController(goal=_see(scene, q_a), estimator=_est(), memory=_memory(scene, 400, 4))
    q, _ = _run(scene, ctl, q0, 5, ())
    ctl.set_goal(_see(scene, q_b))  # before the first goal is reached
    assert ctl.status == "running" and ctl.status.reason == "a new goal was set"
    q, statuses = _run(scene, ctl, q, 200, ("converged",))
    assert statuses[-1] == "converged"
    assert np.linalg.norm(_see(scene, q) - _see(scene, q_b)) < 1.0
    t = np.linspace(0.0, 1.0, 40)[:, None]
    path = np.vstack([_see(scene, q_b + w * (q_a - q_b)) for w in t])
    ctl.set_goal(path)
    q, statuses = _run(scene, ctl, q, 300, ("converged",))
    assert set(statuses[:39]) == {"running"}  # no convergence judged while it moves
    assert statuses[-1] == "converged" and len(statuses) > 39
    assert np.linalg.norm(_see(scene, q) - path[-1]) < 1.0
    np.testing.assert_array_equal(ctl.goal, path[-1])


def test_velocity_output_limits_and_the_adaptive_gain(scene: Scene) -> None:
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(8))
    goal, memory = _see(scene, q_goal), _memory(scene, 300, 5)
    dt, vmax, amax = 1 / 30, np.array([0.3, 0.2, 0.3, 0.2]), 3.0
    inc = ServoController(goal=goal, memory=memory, dt=dt)
    vel = ServoController(goal=goal, memory=memory, dt=dt, output="velocity")
    lim = ServoController(
        goal=goal, memory=memory, dt=dt, output="velocity", max_velocity=vmax, max_acceleration=amax
    )
    q, q_lim, v_prev = q0.copy(), q0.copy(), np.zeros(4)
    for _ in range(20):
        s = _see(scene, q)
        dq, v = inc.step(q, s), vel.step(q, s)
        np.testing.assert_allclose(v, dq / dt, rtol=0, atol=1e-15)  # the same law, per second
        q = q + dq
        v_lim = lim.step(q_lim, _see(scene, q_lim))
        assert np.all(np.abs(v_lim) <= vmax * (1 + 1e-12))
        assert np.all(np.abs(v_lim - v_prev) <= amax * dt * (1 + 1e-12))
        q_lim, v_prev = q_lim + v_lim * dt, v_lim
    assert lim.history()["clamped"].any()  # the limits cut some commands
    # ViSP's vpAdaptiveGain: lambda(0) = l0, lambda'(0) = -slope, lambda(inf) = linf
    assert AdaptiveGain(0.4, 0.1, 0.02).value(0.0) == pytest.approx(0.4, abs=1e-15)
    h = 1e-6
    slope = (AdaptiveGain(0.4, 0.1, 0.02).value(h) - AdaptiveGain(0.4, 0.1, 0.02).value(0.0)) / h
    assert slope == pytest.approx(-0.02, rel=1e-4)
    assert AdaptiveGain(0.4, 0.1, 0.02).value(1e6) == pytest.approx(0.1, abs=1e-15)
    assert AdaptiveGain(0.4, 0.1, 0.02).value(50.0) == pytest.approx(0.3 * math.exp(-1 / 0.3) + 0.1)
    dq, cut = limit_motion(np.array([0.02, -0.01]), 0.1, np.zeros(2), np.array([0.1, 1.0]), None)
    np.testing.assert_allclose(dq, [0.01, -0.005], rtol=1e-15)
    assert cut


def test_the_adaptive_gain_replaces_the_gain_frame_by_frame(scene: Scene) -> None:
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(9))
    goal, memory = _see(scene, q_goal), _memory(scene, 300, 6)
    const = ServoController(goal=goal, memory=memory, gain=0.3, max_step=1.0)
    flat = ServoController(goal=goal, memory=memory, adaptive_gain=(0.3, 0.3, 1.0), max_step=1.0)
    fast = ServoController(goal=goal, memory=memory, adaptive_gain=(0.6, 0.3, 0.05), max_step=1.0)
    s = _see(scene, q0)
    d_const, d_flat, d_fast = const.step(q0, s), flat.step(q0, s), fast.step(q0, s)
    np.testing.assert_array_equal(d_const, d_flat)  # at_zero == at_infinity: a constant gain
    x = float(np.max(np.abs(s - goal)))
    ratio = AdaptiveGain(0.6, 0.3, 0.05).value(x) / 0.3
    np.testing.assert_allclose(d_fast, d_const * ratio, rtol=1e-12)


def test_history_has_the_servo_log_schema_and_the_memory_is_a_memory_file(
    scene: Scene, tmp_path: Path
) -> None:
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(10))
    goal = _see(scene, q_goal)
    ctl = ServoController(goal=goal, estimator="irls-gm")
    assert ctl.memory is None
    _, statuses = _run(scene, ctl, q0, 200, ("converged",))
    cols = ctl.history()
    res = servo(scene, ServoOptions(steps=2), start=q0, goal=q_goal)
    assert list(cols) == list(res.log)
    assert {k: v.dtype for k, v in cols.items()} == {k: v.dtype for k, v in res.log.items()}
    assert len(cols["step"]) == len(statuses)
    assert list(cols["status"][:8]) == [-1] * 8  # the exploratory moves: no estimate
    np.testing.assert_allclose(cols["t"], np.arange(len(statuses)) / 60.0, rtol=1e-15)
    assert cols["control_error_px"][-1] == ctl.control_error
    est = ctl.memory
    assert est is not None and est.memory_size_ == ctl.memory_size == len(statuses) - 1
    path = tmp_path / "learned.parquet"
    ctl.save_memory(path)
    t = io.read_table(path)
    np.testing.assert_array_equal(t.q, est.memory_q_)
    np.testing.assert_array_equal(t.s, est.memory_s_)
    io.write_table(tmp_path / "log.parquet", cols, io.provenance({"step": "servo"}))


_BAD: list[tuple[str, dict[str, Any], str]] = [
    ("estimator", {"estimator": "fancy"}, "estimator 'fancy' is not a memory method; give one of"),
    ("estimator", {"estimator": 3}, "estimator must be a LocalJacobianEstimator or a method's"),
    ("joint_limits", {"joint_limits": np.ones(4)}, "got an array of shape (4,)"),
    ("joint_limits", {"joint_limits": "01"}, "joint_limits must be a pair (lower, upper)"),
    ("goal", {"goal": "abc"}, "goal must be an array of numbers (u, v of each marker"),
    ("goal", {"goal": np.full(16, np.nan)}, "the goal has no marker: every value is NaN"),
    ("goal", {"goal": np.full(15, 1.0)}, "goal must hold (u, v) pairs of each marker, got 15"),
    ("goal", {"goal": np.r_[np.inf, np.ones(15)]}, "goal contains infinite values"),
    (
        "too few",
        {"goal": np.r_[1.0, 2.0, np.full(14, np.nan)], "joint_limits": (-np.ones(4), np.ones(4))},
        "the goal has only 1 marker; at least 2 are needed to servo 4 joints",
    ),
    ("output", {"output": "torque"}, "output"),
    ("dt", {"dt": 0.0}, "dt"),
    ("max_velocity", {"max_velocity": [-1.0]}, "max_velocity must be positive finite numbers"),
    ("adaptive_gain", {"adaptive_gain": (0.1, 0.4, 1.0)}, "at_zero >= at_infinity > 0"),
    ("reengage_px", {"reengage_px": 0.5}, "reengage_px (0.5) must be at least threshold_px (1)"),
]


@pytest.mark.parametrize(("what", "kwargs", "message"), _BAD, ids=[b[0] for b in _BAD])
def test_construction_refuses_bad_values_in_one_sentence(
    what: str, kwargs: dict[str, Any], message: str
) -> None:
    args: dict[str, Any] = {"goal": np.arange(16.0) + 100.0} | kwargs
    with pytest.raises(VmjError) as info:
        ServoController(**args)
    assert message in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


@pytest.mark.parametrize(
    ("q", "s", "message"),
    [
        (
            np.zeros((2, 4)),
            None,
            "q must be one row of shape (n,) (the joint values (rad)), got shape (2, 4)",
        ),
        ([], None, "q is empty; it must hold the joint values (rad)"),
        ("0000", None, "q must be an array of numbers (the joint values (rad)), got a string"),
        (np.zeros(3), None, "q has 3 joints, the controller 4"),
        (None, "x" * 16, "s must be an array of numbers"),
        (None, np.r_[np.inf, np.ones(15)], "s contains infinite values"),
    ],
)
def test_each_step_refuses_bad_values_in_one_sentence(
    scene: Scene, q: Any, s: Any, message: str
) -> None:
    q0, q_goal = draw_start_goal(scene, np.random.default_rng(11))
    ctl = ServoController(goal=_see(scene, q_goal), estimator="lls", memory=_memory(scene, 50, 7))
    ctl.step(q0, _see(scene, q0))
    with pytest.raises(VmjError) as info:
        ctl.step(q0 if q is None else q, _see(scene, q0) if s is None else s)
    assert str(info.value) == message or message in str(info.value)

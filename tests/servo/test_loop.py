"""The closed loop (vmj.servo.loop): convergence, safety endings, outliers, legs."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.errors import ParameterError, VmjError
from vmj.estimation.params import check_k
from vmj.report.servo_plot import curve_from_table, plot_runs
from vmj.servo.loop import servo
from vmj.servo.options import ServoOptions, parse_outliers
from vmj.servo.poses import draw_start_goal
from vmj.servo.sources import AnalyticSource, Estimate
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.features import geometric_features
from vmj.sim.robot import WAM4
from vmj.sim.scene import Scene

LOG_COLUMNS = {
    "step", "t", "leg", "image_error_px", "position_error_m", "cond", "memory_size",
    "estimator", "n_inliers", "iterations", "status", "n_visible", "outlier",
}  # fmt: skip


@pytest.fixture(scope="module")
def memory(scene: Scene) -> tuple[Array, Array]:
    data = collect(scene, CollectOptions(n=500, seed=3))
    return data["q"], data["s"]


def _within_limits(scene: Scene, q: Array) -> bool:
    return bool(np.all(q >= scene.robot.lower_array) and np.all(q <= scene.robot.upper_array))


def _q(log: Mapping[str, NDArray[Any]], n: int = 4) -> Array:
    return np.column_stack([log[f"q_{j}"] for j in range(n)])


# ----------------------------------------------------------------------------- convergence


def test_analytic_loop_converges(scene: Scene) -> None:
    r = servo(scene, ServoOptions(estimator="analytic", seed=1))
    assert r.status == "converged"
    log = r.log
    assert log["image_error_px"][-1] < 1.0
    assert log["image_error_px"][0] > 100  # it really had somewhere to go
    assert log["position_error_m"][-1] < 1e-3 < log["position_error_m"][0]
    assert _within_limits(scene, _q(log))
    # s* taught by showing: the tracked features at the goal
    s_goal, _ = geometric_features(scene, r.goal[None])
    np.testing.assert_array_equal(r.s_goal, s_goal[0])


def test_log_columns(scene: Scene, memory: tuple[Array, Array]) -> None:
    before = (memory[0].copy(), memory[1].copy())
    r = servo(scene, ServoOptions(estimator="irls-gm", seed=2, steps=50), memory=memory)
    log = r.log
    # the memory given is copied, never modified
    np.testing.assert_array_equal(memory[0], before[0])
    np.testing.assert_array_equal(memory[1], before[1])
    N, M = scene.n_joints, scene.n_features
    expected = LOG_COLUMNS | {f"q_{j}" for j in range(N)} | {f"s_{i}" for i in range(M)}
    assert expected <= set(log)
    n = len(log["step"])
    assert all(len(v) == n for v in log.values())
    np.testing.assert_array_equal(log["step"], np.arange(n))
    np.testing.assert_allclose(log["t"], np.arange(n) / 60.0)
    assert set(log["estimator"]) == {"irls-gm"}
    # one row per step; the last (terminal) row has no estimate
    assert log["status"][-1] == -1 and np.all(log["status"][:-1] >= 0)
    assert np.all(log["n_inliers"][:-1] > 0) and np.all(log["n_inliers"][:-1] <= 200)
    np.testing.assert_array_equal(log["memory_size"], 500 + np.arange(n))
    # image_error_px is ||s - s*|| (all markers visible here)
    s = np.column_stack([log[f"s_{i}"] for i in range(M)])
    np.testing.assert_allclose(log["image_error_px"], np.linalg.norm(s - r.s_goal, axis=1))
    # position error: tool origins now and at the goal
    p = WAM4.tool_pose(_q(log))[:, :3, 3]
    g = WAM4.tool_pose(r.goal[None])[0, :3, 3]
    np.testing.assert_allclose(log["position_error_m"], np.linalg.norm(p - g, axis=1))
    # the written file round-trips
    assert np.all(np.isfinite(log["cond"][:-1]))


@pytest.mark.parametrize("estimator", ["irls-gm", "lls", "irls-bw", "broyden", "rls"])
def test_estimator_loop_converges_without_outliers(
    scene: Scene, memory: tuple[Array, Array], estimator: str
) -> None:
    r = servo(scene, ServoOptions(estimator=estimator, seed=4), memory=memory)
    assert r.status == "converged", r.summary
    assert r.summary["final_image_error_px"] < 1.0
    assert r.summary["initial_image_error_px"] > 100


def test_empty_memory_probes_orthogonal_motions(scene: Scene) -> None:
    r = servo(scene, ServoOptions(estimator="irls-gm", seed=5))
    assert r.summary["probing_frames"] == 2 * scene.n_joints
    assert r.log["memory_size"][0] == 2 * scene.n_joints + 1
    assert r.status == "converged"
    # a memory smaller than N + 1 is topped up the same way
    q_small = np.array([scene.nominal, scene.nominal])
    small = (q_small, geometric_features(scene, q_small)[0])
    r2 = servo(scene, ServoOptions(estimator="lls", seed=5), memory=small)
    assert r2.log["memory_size"][0] == 2 + 2 * scene.n_joints + 1
    assert r2.status == "converged"


def test_legs_put_the_arm_back(scene: Scene, memory: tuple[Array, Array]) -> None:
    r = servo(scene, ServoOptions(estimator="lls", seed=6, legs=2), memory=memory)
    assert r.status == "converged"
    assert len(r.summary["leg_steps"]) == 2
    leg = r.log["leg"]
    first = int(np.argmax(leg == 1))
    np.testing.assert_array_equal(_q(r.log)[first], r.start)
    assert r.log["image_error_px"][first - 1] < 1.0 < r.log["image_error_px"][first]


# ----------------------------------------------------------------------------- safety


def test_joint_limits_are_never_exceeded(scene: Scene) -> None:
    """Limit on joint 1 at 0.6; the goal (taught with the full arm) lies beyond it."""
    robot = replace(WAM4, upper=(2.6, 0.6, 2.8, 3.1))
    tight = replace(scene, robot=robot)
    start = np.array([0.0, 0.595, 0.0, 1.3])
    goal = np.array([0.02, 0.64, -0.02, 1.32])
    s_goal = geometric_features(scene, goal[None])[0][0]
    r = servo(
        tight,
        ServoOptions(estimator="analytic", steps=80, max_step=0.05, gain=0.8),
        start,
        goal,
        s_goal=s_goal,
    )
    q = _q(r.log)
    assert _within_limits(tight, q)
    assert q[:, 1].max() == 0.6  # it pushed right up to the limit ...
    assert r.log["limited"].any()  # ... and the limit cut the command
    assert r.status != "converged"
    # a goal outside the limits cannot be taught by showing
    with pytest.raises(VmjError, match="outside its limits"):
        servo(tight, ServoOptions(estimator="analytic"), start, goal)


def test_limits_under_aggressive_gains(scene: Scene, memory: tuple[Array, Array]) -> None:
    for seed in range(3):
        r = servo(
            scene,
            ServoOptions(estimator="lls", seed=seed, gain=3.0, max_step=0.5, steps=30),
            memory=memory,
        )
        assert _within_limits(scene, _q(r.log))


class WrongSign(AnalyticSource):
    """The exact Jacobian with its sign flipped: drives the arm away from the goal."""

    def step(self, q: Array, s_query: Array, s_seen: Array) -> Estimate:
        return Estimate(J=-super().step(q, s_query, s_seen).J)


def test_divergence_ends_the_run(scene: Scene) -> None:
    opts = ServoOptions(estimator="analytic", seed=7, max_step=0.005)
    r = servo(scene, opts, jacobian_source=WrongSign(scene))
    assert r.status == "diverged"
    e = r.log["image_error_px"]
    assert e[-1] > e[0] + 5
    assert len(e) == opts.diverge_window + 1  # caught at the first full window
    # without the detector the same run goes on until the markers are gone
    r2 = servo(scene, replace(opts, detect_divergence=False), jacobian_source=WrongSign(scene))
    assert r2.status in ("lost", "max_steps") and len(r2.log["step"]) > len(e)


def test_lost_markers_hold_the_arm(scene: Scene) -> None:
    calls = {"n": 0}

    def flaky(q: Array) -> tuple[Array, BoolArray]:
        calls["n"] += 1
        s, vis = geometric_features(scene, q)
        if calls["n"] > 6:  # goal, start, then steps 1..4 are seen; step 5 is blank
            return np.zeros_like(s), np.zeros_like(vis)
        return s, vis

    r = servo(scene, ServoOptions(estimator="analytic", seed=8), features=flaky)
    assert r.status == "lost"
    assert r.summary["steps"] == 5  # commands at steps 0..4, none at the lost frame
    assert len(r.log["step"]) == 6
    assert r.log["n_visible"][-1] == 0
    assert np.all(r.log["dq_0"][-1:] == 0) and r.log["status"][-1] == -1


def test_lost_when_the_start_sees_no_marker(scene: Scene) -> None:
    start = np.array(scene.nominal) + np.array([0.6, 0.0, 0.0, 0.0])
    assert not geometric_features(scene, start[None])[1].any()
    r = servo(scene, ServoOptions(estimator="analytic"), start, np.array(scene.nominal))
    assert r.status == "lost" and r.summary["steps"] == 0


# ----------------------------------------------------------------------------- outliers


def test_outliers_corrupt_only_the_estimators_view(
    scene: Scene, memory: tuple[Array, Array]
) -> None:
    opts = ServoOptions(
        estimator="irls-gm", seed=9, outliers=parse_outliers("occlusion:0.3@2"), steps=60
    )
    r = servo(scene, opts, memory=memory)
    # at step 2 the memory holds 500 + 2 pairs; round(0.3 * 502) of them are corrupted
    assert r.summary["corrupted_memory_rows"] == int(np.floor(0.3 * 502 + 0.5))
    flagged = r.log["outlier"][:-1]
    assert not flagged[:2].any()
    assert 0.1 < flagged[2:].mean() < 0.5
    # the log (and the control error) carry the tracked, clean features
    s = np.column_stack([r.log[f"s_{i}"] for i in range(16)])
    np.testing.assert_array_equal(s, geometric_features(scene, _q(r.log))[0])
    assert r.status == "converged"


def test_outliers_hurt_lls_more_than_irls_gm(scene: Scene) -> None:
    """The Fig. 8 effect: 30 % Type-1 outliers, a small memory from a wide babbling box."""
    nom = np.array(scene.nominal)
    half = 2 * np.array([0.06, 0.045, 0.06, 0.045])
    data = collect(scene.with_region(nom - half, nom + half), CollectOptions(n=300, seed=1))
    mem = (data["q"], data["s"])
    base = ServoOptions(
        gain=0.05, max_step=0.005, steps=400, outliers=parse_outliers("occlusion:0.3@60")
    )
    gm = servo(scene, replace(base, estimator="irls-gm", seed=0), memory=mem)
    lls = servo(scene, replace(base, estimator="lls", seed=0), memory=mem)
    assert gm.status == "converged"
    assert lls.status != "converged"
    assert lls.summary["final_position_error_m"] > 5 * gm.summary["final_position_error_m"]


def test_mistracking_run(scene: Scene, memory: tuple[Array, Array]) -> None:
    opts = ServoOptions(
        estimator="irls-gm", seed=10, outliers=parse_outliers("mistracking:0.3@0"), shift_px=100.0
    )
    r = servo(scene, opts, memory=memory)
    assert r.summary["corrupted_memory_rows"] == 150
    assert r.status == "converged"


def test_determinism(scene: Scene, memory: tuple[Array, Array]) -> None:
    opts = ServoOptions(
        estimator="irls-gm",
        seed=11,
        steps=40,
        noise_px=0.3,
        outliers=parse_outliers("occlusion:0.3@5"),
    )
    a = servo(scene, opts, memory=memory).log
    b = servo(scene, opts, memory=memory).log
    assert a.keys() == b.keys()
    for key in a:
        if a[key].dtype == object:
            assert list(a[key]) == list(b[key])
        else:
            np.testing.assert_array_equal(a[key], b[key])
    c = servo(scene, replace(opts, seed=12), memory=memory).log
    assert not np.array_equal(a["q_0"][:5], c["q_0"][:5])


def test_bad_inputs(scene: Scene) -> None:
    with pytest.raises(VmjError, match="N=3 joints"):
        servo(scene, ServoOptions(), memory=(np.zeros((10, 3)), np.zeros((10, 16))))
    with pytest.raises(VmjError, match="10 joint rows but 9 feature rows"):
        servo(scene, ServoOptions(), memory=(np.zeros((10, 4)), np.zeros((9, 16))))
    with pytest.raises(VmjError, match="NaN or inf"):
        servo(scene, ServoOptions(), memory=(np.zeros((10, 4)), np.full((10, 16), np.nan)))
    with pytest.raises(ParameterError, match=r"^estimator must be one of lls, .*, got 'magic'"):
        servo(scene, ServoOptions(estimator="magic"))
    nominal = np.array(scene.nominal)
    with pytest.raises(ParameterError, match=r"^start: expected 4 joint values, got 3"):
        servo(scene, ServoOptions(estimator="analytic"), nominal[:3], nominal)
    with pytest.raises(ParameterError, match=r"^goal: joint 2 = 2.5 rad is outside its limits"):
        servo(scene, ServoOptions(estimator="analytic"), nominal, np.array([0, 2.5, 0, 1.3]))
    with pytest.raises(ParameterError, match=r"^start: joint angles must be finite"):
        servo(scene, ServoOptions(estimator="analytic"), nominal + np.nan, nominal)
    s_goal = geometric_features(scene, nominal[None])[0][0]
    with pytest.raises(VmjError, match="the goal features have 15 values, the scene 16"):
        servo(scene, ServoOptions(estimator="analytic"), nominal, nominal, s_goal=s_goal[:15])
    blind = np.zeros(16)
    blind[:2] = s_goal[:2]  # one marker cannot fix four joints
    with pytest.raises(VmjError, match="sees only 1 of 8 markers at the goal"):
        servo(scene, ServoOptions(estimator="analytic"), nominal, nominal, s_goal=blind)


def test_start_and_goal_are_drawn_from_the_region(scene: Scene) -> None:
    lo, hi = scene.region
    a = draw_start_goal(scene, np.random.default_rng(3))
    b = draw_start_goal(scene, np.random.default_rng(3))
    for q_a, q_b in zip(a, b, strict=True):
        np.testing.assert_array_equal(q_a, q_b)
        assert np.all((lo <= q_a) & (q_a <= hi))
        assert geometric_features(scene, q_a[None])[1].all()
    assert not np.array_equal(a[0], a[1])
    # a loop without start/goal draws them from its seed's pose stream
    r = servo(scene, ServoOptions(estimator="analytic", seed=3, steps=0))
    rng_pose = np.random.default_rng(np.random.SeedSequence(3).spawn(3)[0])
    start, goal = draw_start_goal(scene, rng_pose)
    np.testing.assert_array_equal(r.start, start)
    np.testing.assert_array_equal(r.goal, goal)
    assert r.status == "max_steps" and len(r.log["step"]) == 1 and r.summary["steps"] == 0


def test_k_is_the_estimation_rule(scene: Scene) -> None:
    with pytest.raises(ParameterError) as ours:
        servo(scene, ServoOptions(estimator="lls", k=3))
    with pytest.raises(ParameterError) as theirs:
        check_k(3, scene.n_joints)
    assert str(ours.value) == str(theirs.value) and ours.value.param == "k"
    r = servo(scene, ServoOptions(estimator="lls", k=4, seed=5, steps=40))  # K = N is enough
    assert np.all(r.log["n_inliers"][:-1] == 4)
    assert r.summary["final_image_error_px"] < r.summary["initial_image_error_px"]


def test_image_source_loop(scene: Scene) -> None:
    r = servo(scene, ServoOptions(estimator="analytic", seed=1, source="image", steps=60))
    assert r.status == "converged"
    assert r.summary["final_image_error_px"] < 1.0


def test_legs_left_when_steps_run_out(scene: Scene) -> None:
    full = servo(scene, ServoOptions(estimator="analytic", seed=1, legs=2))
    first = full.summary["leg_steps"][0]
    cut = servo(scene, ServoOptions(estimator="analytic", seed=1, legs=2, steps=first))
    assert cut.summary["leg_steps"] == [first]
    assert cut.status == "max_steps"


# ----------------------------------------------------------------------------- plots


def test_plot_runs(tmp_path: Path, scene: Scene) -> None:
    r = servo(
        scene,
        ServoOptions(
            estimator="analytic", seed=1, legs=2, outliers=parse_outliers("occlusion:0.3@5")
        ),
    )
    prov = {
        "steps": [
            {"step": "servo", "options": {"outliers": ["occlusion:0.3@5"]}, "result": r.summary}
        ]
    }
    curve = curve_from_table(r.log, prov)
    assert curve.label == "analytic" and curve.outlier_times == [5 / 60.0]
    out = tmp_path / "fig.png"
    plot_runs([curve, curve_from_table(r.log, prov, label="again")], out, title="test")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(VmjError, match="not a servo run log"):
        curve_from_table({"t": np.zeros(2)}, {})

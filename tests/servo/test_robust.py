"""Robust control (vmj.servo.robust) and live measurement outliers in the loop."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.estimation.norms import NORMS
from vmj.servo.control import control_step
from vmj.servo.loop import servo
from vmj.servo.options import ServoOptions, parse_outliers
from vmj.servo.robust import marker_weights, prediction_residuals, weighted_rows
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene

N, M, L = 4, 16, 8


@pytest.fixture(scope="module")
def memory(scene: Scene) -> tuple[Array, Array]:
    """The default memory of the floors: 2,000 pairs babbled in the default box, seed 0."""
    data = collect(scene, CollectOptions(n=2000, seed=0))
    return data["q"], data["s"]


def _cols(log: Mapping[str, NDArray[Any]], name: str, n: int) -> Array:
    return np.column_stack([log[f"{name}_{i}"] for i in range(n)])


# ----------------------------------------------------------------------------- the kernel


def test_every_weight_one_is_eq4_exactly() -> None:
    rng = np.random.default_rng(0)
    J, e = rng.normal(size=(M, N)) * 300, rng.normal(size=M) * 50
    Jw, ew = weighted_rows(J, e, np.ones(L))
    assert Jw.tobytes() == J.tobytes() and ew.tobytes() == e.tobytes()
    lo, hi = -np.ones(N) * 3, np.ones(N) * 3
    plain = control_step(np.zeros(N), J, e, 0.3, 0.02, lo, hi)
    robust = control_step(np.zeros(N), Jw, ew, 0.3, 0.02, lo, hi)
    assert plain.q_next.tobytes() == robust.q_next.tobytes()
    # against an independent pseudo-inverse: dq = -gain pinv(W J) W e
    w = rng.random(L)
    Jw, ew = weighted_rows(J, e, w)
    W = np.diag(np.repeat(w, 2))
    np.testing.assert_allclose(np.linalg.pinv(Jw) @ ew, np.linalg.pinv(W @ J) @ (W @ e))


def test_weights_from_prediction_residuals() -> None:
    rng = np.random.default_rng(1)
    J, dq = rng.normal(size=(M, N)) * 300, rng.normal(size=N) * 0.01
    s_prev = rng.uniform(50, 600, size=M)
    s_now = s_prev + J @ dq + rng.normal(size=M) * 0.05
    s_now[4:6] += (60.0, 80.0)  # marker 2 mistracked by 100 px
    r = prediction_residuals(s_now, s_prev, J, dq)
    assert r[2] == pytest.approx(100.0, abs=0.5) and np.all(np.delete(r, 2) < 0.5)
    seen = np.ones(L, bool)
    seen[5] = False  # marker 5 lost now
    w = marker_weights(r, seen, np.ones(L, bool), NORMS["bw"], 1.0)
    assert w[2] == 0.0 and w[5] == 0.0  # beyond Tukey's c; lost
    assert np.all(np.delete(w, [2, 5]) > 0.97)
    # no previous frame: every seen marker weighs 1; not seen before: 0
    assert marker_weights(None, seen, None, NORMS["bw"], 1.0).tolist() == seen.tolist()
    prev = np.ones(L, bool)
    prev[0] = False
    assert marker_weights(r, seen, prev, NORMS["bw"], 1.0)[0] == 0.0


# ----------------------------------------------------------------------------- the loop


def test_robust_with_unit_weights_is_the_plain_loop(
    scene: Scene, memory: tuple[Array, Array]
) -> None:
    """A huge residual scale makes every weight exactly 1: the trajectory is eq. (4)'s."""
    for seed in (0, 1):
        plain = servo(scene, ServoOptions(seed=seed), memory=memory)
        robust = servo(
            scene, ServoOptions(seed=seed, control="robust", control_scale_px=1e12), memory=memory
        )
        assert np.all(_cols(robust.log, "weight", L) == 1.0)
        for name in ("q_0", "q_3", "dq_1", "image_error_px", "cond"):
            assert plain.log[name].tobytes() == robust.log[name].tobytes(), name


def test_clean_robust_stays_close_to_plain(scene: Scene, memory: tuple[Array, Array]) -> None:
    """Measured over 20 seeds: same steps, joints within 8e-5 rad (docs/servo.md)."""
    for seed in range(6):
        plain = servo(scene, ServoOptions(seed=seed), memory=memory)
        robust = servo(scene, ServoOptions(seed=seed, control="robust"), memory=memory)
        assert robust.status == plain.status == "converged"
        assert robust.summary["steps"] == plain.summary["steps"]
        n = len(plain.log["step"])
        dev = np.abs(_cols(robust.log, "q", N)[:n] - _cols(plain.log, "q", N)).max()
        assert dev < 1e-4
        assert _cols(robust.log, "weight", L).min() > 0.85


def test_a_permanently_lost_marker_is_ignored(scene: Scene) -> None:
    """Marker 3 is never seen after the goal was taught: robust control converges on the
    others; plain control waits for it (every goal marker must be seen)."""

    def lose_marker_3(q: Array) -> tuple[Array, BoolArray]:
        s, vis = geometric_features(scene, q)
        s[:, 6:8], vis[:, 3] = 0.0, False
        return s, vis

    rng = np.random.default_rng(4)
    lo, hi = scene.region
    start, goal = lo + (hi - lo) * rng.random((2, N))
    s_goal = geometric_features(scene, goal[None, :])[0][0]
    opts = ServoOptions(estimator="analytic", steps=150, detect_divergence=False)
    kw: dict[str, Any] = {"features": lose_marker_3, "s_goal": s_goal}
    plain = servo(scene, opts, start, goal, **kw)
    robust = servo(scene, ServoOptions(**{**opts.__dict__, "control": "robust"}), start, goal, **kw)
    assert plain.status == "max_steps"
    assert robust.status == "converged" and robust.summary["final_position_error_m"] < 1e-3
    assert np.all(robust.log["weight_3"] == 0.0)


def test_measurement_outliers_are_drawn_from_the_seed(
    scene: Scene, memory: tuple[Array, Array]
) -> None:
    live = parse_outliers("mistracking:0.3@5", "measurement_outliers")
    opts = ServoOptions(
        steps=60, measurement_outliers=live, detect_divergence=False, seed=3, threshold_px=1e-6
    )
    a = servo(scene, opts, memory=memory)
    b = servo(scene, opts, memory=memory)
    for name, col in a.log.items():
        if col.dtype != object:
            assert col.tobytes() == b.log[name].tobytes(), name
    flags = a.log["measurement_outlier"]
    assert len(flags) == 61 and not flags[:5].any() and 5 <= int(flags.sum()) <= 35
    # the draws depend on the seed and the step only: the same frames for another law
    c = servo(scene, ServoOptions(**{**opts.__dict__, "control": "robust"}), memory=memory)
    n = min(len(flags), len(c.log["step"]))
    assert np.array_equal(flags[:n], c.log["measurement_outlier"][:n])
    other = servo(scene, ServoOptions(**{**opts.__dict__, "seed": 4}), memory=memory)
    assert not np.array_equal(flags[:n], other.log["measurement_outlier"][:n])


def test_the_log_keeps_the_truth_beside_what_was_seen(
    scene: Scene, memory: tuple[Array, Array]
) -> None:
    live = parse_outliers("occlusion:0.5@0", "measurement_outliers")
    r = servo(scene, ServoOptions(steps=40, measurement_outliers=live, seed=2), memory=memory)
    q, s, seen = _cols(r.log, "q", N), _cols(r.log, "s", M), _cols(r.log, "seen_s", M)
    truth, _ = geometric_features(scene, q)
    np.testing.assert_array_equal(s, truth)  # s_* is what the camera really gives
    flags = r.log["measurement_outlier"]
    assert flags.any()
    assert np.array_equal(np.any(seen != s, axis=1), flags)
    lost = _cols(r.log, "seen_visible", L).sum(axis=1)
    assert np.all(lost[flags] == L - 1) and np.all(lost[~flags] == L)
    assert np.all(r.log["seen_error_px"][~flags] == r.log["image_error_px"][~flags])
    # the seen pair enters the memory: one new pair a command
    assert r.summary["memory_size_end"] == 2000 + r.summary["steps"]


@pytest.mark.parametrize("kind", ["mistracking", "occlusion"])
def test_floor_robust_control_under_live_outliers(
    scene: Scene, memory: tuple[Array, Array], kind: str
) -> None:
    """Issue floor: 30 % live outliers from step 0, IRLS-GM, robust: < 2 px in 400 steps
    in at least 7 of 8 seeds (measured: 8 of 8 for both kinds)."""
    live = parse_outliers(f"{kind}:0.3@0", "measurement_outliers")
    ok = 0
    for seed in range(8):
        opts = ServoOptions(seed=seed, control="robust", measurement_outliers=live)
        r = servo(scene, opts, memory=memory)
        ok += r.status == "converged" and r.summary["final_image_error_px"] < 2.0
        lo, hi = scene.robot.lower_array, scene.robot.upper_array
        q = _cols(r.log, "q", N)
        assert np.all(q >= lo) and np.all(q <= hi)
    assert ok >= 7


def test_markers_with_unestimated_rows_are_left_out(scene: Scene) -> None:
    """A Jacobian source that cannot estimate marker 1's rows (``rows_ok``): robust
    control gives that marker weight 0 in every command and still converges."""
    from vmj.servo.sources import AnalyticSource, Estimate

    class NoMarker1(AnalyticSource):
        def step(self, q: Array, s_query: Array, s_seen: Array) -> Estimate:
            est = super().step(q, s_query, s_seen)
            ok = np.ones(M, bool)
            ok[2:4] = False
            return Estimate(J=est.J, rows_ok=ok)

    r = servo(scene, ServoOptions(control="robust", seed=5), jacobian_source=NoMarker1(scene))
    commanded = r.log["status"] != -1
    assert r.status == "converged"
    assert np.all(r.log["weight_1"][commanded] == 0.0)
    assert np.all(r.log["weight_0"][commanded] > 0.5)

"""Every camera frame counts: the probing frames of Broyden, RLS and an empty memory."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.servo.loop import servo
from vmj.servo.options import ServoOptions
from vmj.servo.stats import run_stats, summarise
from vmj.servo.stats_options import Condition, StatsOptions
from vmj.sim.scene import Scene


@pytest.mark.parametrize("estimator", ["broyden", "rls", "lls", "analytic"])
def test_summary_and_log_count_the_probing_frames(scene: Scene, estimator: str) -> None:
    """Broyden, RLS and a memory estimator on an empty memory probe 2N frames first."""
    r = servo(scene, ServoOptions(estimator=estimator, seed=3, steps=60))
    n_probe = 0 if estimator == "analytic" else 2 * scene.n_joints
    s = r.summary
    assert s["probing_frames"] == n_probe
    assert s["frames"] == s["steps"] + n_probe
    assert r.log["frame"][0] == n_probe
    np.testing.assert_array_equal(r.log["frame"], n_probe + r.log["step"])
    np.testing.assert_array_equal(r.log["t"], r.log["frame"] / 60.0)


def test_servo_stats_counts_the_probing_frames(scene: Scene) -> None:
    opts = StatsOptions(
        trials=2,
        estimators=("broyden", "analytic"),
        conditions=(Condition(),),
        base=ServoOptions(steps=60),
    )
    results = run_stats(scene, None, opts)
    for r in results:
        probe = 2 * scene.n_joints if r["estimator"] == "broyden" else 0
        assert r["frames"] == r["steps"] + probe
        assert r["start_error_px"] == r["initial_image_error_px"] > 0
    rows = {row["estimator"]: row for row in summarise(results)}
    conv = [r for r in results if r["estimator"] == "broyden" and r["converged"]]
    assert conv, "the test needs a converged Broyden trial"
    assert rows["broyden"]["median_frames"] == np.median([r["frames"] for r in conv])
    assert rows["broyden"]["median_frames"] > rows["broyden"]["median_steps"]

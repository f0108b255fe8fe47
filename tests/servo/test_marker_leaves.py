"""The scenario ``marker-leaves``: markers out of the image on the way (issue 9, item 4)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from vmj._types import Array
from vmj.servo.loop import ServoResult, servo
from vmj.servo.scenarios import Scenario, find_scenario
from vmj.sim.features import geometric_features

L = 8


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return find_scenario("marker-leaves")


@pytest.fixture(scope="module")
def runs(scenario: Scenario) -> dict[str, ServoResult]:
    memory, _ = scenario.memory_pairs()
    scene = scenario.scene()
    out = {}
    for control in ("plain", "robust"):
        opts = scenario.servo_options({"control": control})
        out[control] = servo(scene, opts, scenario.poses["start"], scenario.poses["goal"], memory)
    return out


def _cols(log: dict[str, Any], name: str) -> Array:
    return np.column_stack([log[f"{name}_{i}"] for i in range(L)])


def test_the_poses_force_markers_out_of_the_image(scenario: Scenario) -> None:
    """Independent of the loop: the geometric source at the scenario's poses."""
    scene = scenario.scene()
    q = np.stack([scenario.poses["start"], scenario.poses["goal"]])
    _, vis = geometric_features(scene, q)
    assert 0 < int((~vis[0]).sum()) <= L // 2  # markers out at the start, enough to servo
    assert vis[1].all()  # the goal sees every marker
    lo, hi = scene.robot.lower_array, scene.robot.upper_array
    assert np.all(q >= lo) and np.all(q <= hi)


def test_robust_control_goes_on_with_the_others(runs: dict[str, ServoResult]) -> None:
    r = runs["robust"]
    vis = _cols(r.log, "visible").astype(bool)
    left = [i for i in range(L) if vis[0, i] and not vis[:, i].all()]
    assert left, "a marker seen at the start must leave the image on the way"
    assert not vis[0].all() and vis[-1].all()
    assert r.status == "converged"
    assert r.summary["final_image_error_px"] < 1.0
    assert r.summary["final_position_error_m"] < 2e-3
    w = _cols(r.log, "weight")
    commanded = r.log["status"] != -1
    assert np.all(w[commanded][~vis[commanded]] == 0.0)  # an unseen marker weighs 0
    # the first frame back after leaving: no prediction to judge it by, weight 0
    for i in left:
        back = np.flatnonzero(~vis[:-1, i] & vis[1:, i]) + 1
        assert back.size and np.all(w[back, i] == 0.0)
    assert r.log["image_error_px"][-1] == r.summary["final_image_error_px"]


def test_joint_limits_hold(scenario: Scenario, runs: dict[str, ServoResult]) -> None:
    robot = scenario.scene().robot
    for r in runs.values():
        q = np.column_stack([r.log[f"q_{j}"] for j in range(robot.lower_array.size)])
        assert np.all(q >= robot.lower_array) and np.all(q <= robot.upper_array)


def test_plain_control_also_leaves_the_lost_rows_out(runs: dict[str, ServoResult]) -> None:
    """Eq. (4) over the markers seen now and at the goal: plain control converges too
    (docs/servo.md says so, with the recipe's figures)."""
    r = runs["plain"]
    vis = _cols(r.log, "visible").astype(bool)
    assert r.status == "converged" and r.summary["final_image_error_px"] < 1.0
    commanded = r.log["status"] != -1
    w = _cols(r.log, "weight")
    assert np.array_equal(w[commanded] == 1.0, vis[commanded])
    assert (~vis.all(axis=1)).sum() > 1

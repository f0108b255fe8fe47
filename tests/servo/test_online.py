"""The online sources in the loop: registry, start, each filter's step, a whole run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from vmj.errors import ParameterError
from vmj.servo.filters import kf_update, mckf_update, prior_blocks
from vmj.servo.loop import servo
from vmj.servo.online import FILTER_SOURCES, OnlineSource, orthogonal_jacobian, probe_motions
from vmj.servo.options import SERVO_CONSTRAINTS, ServoOptions
from vmj.servo.registry import FILTERS, SOURCES, RegisteredSource
from vmj.servo.secant import broyden_update
from vmj.servo.sources import AnalyticSource, MemorySource, SecantSource, make_jacobian_source
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene

KINDS = {"memory": MemorySource, "exact": AnalyticSource}


def test_every_registered_name_builds_its_source(scene: Scene) -> None:
    assert set(FILTER_SOURCES) == set(FILTERS)
    for name, entry in SOURCES.items():
        src = make_jacobian_source(scene, ServoOptions(estimator=name, k=30), None)
        assert src.name == name
        if entry.kind in KINDS:
            assert isinstance(src, KINDS[entry.kind])
        else:
            assert isinstance(src, SecantSource | OnlineSource)
    rule = SERVO_CONSTRAINTS["estimator"][0]
    assert isinstance(rule, RegisteredSource)
    assert tuple(SOURCES) == rule.values


def test_a_filter_parameter_has_one_rule(scene: Scene) -> None:
    with pytest.raises(ParameterError, match=r"^kernel_bw must be a finite number > 0"):
        ServoOptions(estimator="mckf", kernel_bw=-1.0).validate(4)


def _probe(scene: Scene):  # type: ignore[no-untyped-def]
    return lambda rows: geometric_features(scene, rows)[0]


@pytest.mark.parametrize("name", FILTERS)
def test_filters_start_as_broyden_and_step_as_their_update(scene: Scene, name: str) -> None:
    opts = ServoOptions(estimator=name, process_noise=0.5, measurement_noise=2.0)
    src = make_jacobian_source(scene, opts, None)
    q0 = 0.5 * (scene.region[0] + scene.region[1])
    s0 = geometric_features(scene, q0[None])[0][0]
    assert src.start(q0, s0, _probe(scene)) == 2 * scene.n_joints
    lims = scene.robot.lower_array, scene.robot.upper_array
    plus, minus = probe_motions(q0, opts.probe_step, *lims)
    rows = geometric_features(scene, np.concatenate([plus, minus]))[0]
    N = scene.n_joints
    J0 = orthogonal_jacobian(rows[:N], rows[N:], plus, minus)
    np.testing.assert_array_equal(src.step(q0, s0, s0).J, J0)  # the first step: no motion yet
    q1 = q0 + 0.01 * np.arange(1, N + 1) / N
    s1 = geometric_features(scene, q1[None])[0][0]
    J1 = src.step(q1, s1, s1).J
    dq, ds = q1 - q0, s1 - s0
    p0 = 2.0 * 2.0 / (2 * opts.probe_step) ** 2  # the variance of a probed entry
    P0 = prior_blocks(J0.shape[0], N, p0)
    want = {
        "kf": lambda: kf_update(J0, P0, dq, ds, 0.5, 2.0)[0],
        "mckf": lambda: mckf_update(J0, P0, dq, ds, 0.5, 2.0, 20.0)[0],
        "broyden-dynamic": lambda: broyden_update(J0, dq, ds),
    }
    if name in want:
        np.testing.assert_allclose(J1, want[name](), rtol=1e-12, atol=1e-9)
    # every filter moves J towards the secant condition J dq = ds
    assert np.linalg.norm(J1 @ dq - ds) < np.linalg.norm(J0 @ dq - ds)


def test_broyden_dynamic_without_target_motion_is_broydens_run(scene: Scene) -> None:
    opts = ServoOptions(estimator="broyden", seed=12, steps=60)
    a = servo(scene, opts)
    b = servo(scene, replace(opts, estimator="broyden-dynamic"))
    np.testing.assert_array_equal(a.log["image_error_px"], b.log["image_error_px"])


@pytest.mark.parametrize("name", ["kf", "mckf", "rmckf", "broyden-forget"])
def test_filters_reach_the_goal(scene: Scene, name: str) -> None:
    r = servo(scene, ServoOptions(estimator=name, seed=4, steps=150))
    assert r.status == "converged"
    assert r.log["image_error_px"][-1] < 1.0 < r.log["image_error_px"][0]

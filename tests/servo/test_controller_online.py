"""ServoController with an online Jacobian source: the secant updates and the filters."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.errors import ParameterError, VmjError
from vmj.servo.controller import ServoController, probed_jacobian
from vmj.servo.options import ServoOptions
from vmj.servo.poses import draw_start_goal
from vmj.servo.registry import SOURCES
from vmj.servo.sources import online_source
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene


def _seen(scene: Scene, q: np.ndarray) -> np.ndarray:
    s, vis = geometric_features(scene, q[None, :])
    return np.where(np.repeat(vis[0], 2), s[0], np.nan)


@pytest.mark.parametrize("name", ["kf", "broyden"])
def test_an_online_source_explores_then_converges_on_the_wam(scene: Scene, name: str) -> None:
    q, q_goal = draw_start_goal(scene, np.random.default_rng(0))
    q0, lo, hi = q.copy(), scene.robot.lower_array, scene.robot.upper_array
    ctl = ServoController(goal=_seen(scene, q_goal), estimator=name, joint_limits=(lo, hi))
    statuses = []
    for _ in range(200):
        dq = ctl.step(q, _seen(scene, q))
        statuses.append(str(ctl.status))
        if ctl.status == "converged":
            break
        q = q + dq
    N = scene.n_joints
    assert statuses[: 2 * N] == ["exploring"] * (2 * N) and statuses[2 * N] == "running"
    assert ctl.status == "converged" and len(statuses) < 60
    assert np.linalg.norm(_seen(scene, q) - _seen(scene, q_goal)) < 1.0
    assert ctl.memory is None and ctl.memory_size == 0
    assert set(ctl.history()["estimator"]) == {name}
    # its J0 is the one vmj servo's source measures at the start (2N probing motions)
    fresh = ServoController(goal=_seen(scene, q_goal), estimator=name, joint_limits=(lo, hi))
    q = q0.copy()
    for _ in range(2 * N + 1):
        q = q + fresh.step(q, _seen(scene, q))
    src = online_source(ServoOptions(estimator=name), lo, hi)
    src.start(q0, _seen(scene, q0), lambda Q: geometric_features(scene, Q)[0])
    assert fresh.J is not None
    np.testing.assert_allclose(fresh.J, src.J, rtol=1e-12, atol=1e-9)


def test_probed_jacobian_recovers_a_linear_map_from_inexact_moves() -> None:
    rng = np.random.default_rng(4)
    J = rng.normal(size=(6, 3))
    h = 0.01
    moves = np.vstack([np.zeros(3), h * np.eye(3), -h * np.eye(3)])
    Q = 0.3 + moves + rng.normal(scale=1e-3, size=moves.shape)  # the arm did not go exactly
    np.testing.assert_allclose(probed_jacobian(Q, Q @ J.T), J, rtol=1e-10)
    with pytest.raises(VmjError, match="did not move every joint"):
        probed_jacobian(np.zeros((7, 3)), np.zeros((7, 6)))


def test_online_params_reach_the_source() -> None:
    goal = np.arange(16.0) + 100.0
    ctl = ServoController(goal, "kf", online_params={"process_noise": 0.25, "kernel_bw": 3.0})
    assert ctl.opts.estimator == "kf" and ctl.opts.process_noise == 0.25
    assert ctl.opts.kernel_bw == 3.0 and ctl.opts.measurement_noise == 1.0
    ctl.step(np.zeros(4), goal)
    assert ctl._source is not None and ctl._source.name == "kf"


def test_bad_online_choices_are_one_line_each() -> None:
    goal = np.arange(16.0) + 100.0
    online = [e.name for e in SOURCES.values() if e.kind in ("online", "plugin")]
    with pytest.raises(VmjError) as info:
        ServoController(goal, "fancy")
    msg = str(info.value)
    assert "\n" not in msg and "irls-gm" in msg
    assert f"an online source ({', '.join(online)})" in msg and "kf, mckf, rmckf" in msg
    with pytest.raises(VmjError, match="the exact J needs the simulator's scene"):
        ServoController(goal, "analytic")
    with pytest.raises(VmjError, match=r"^memory starts a memory estimator, not the online"):
        ServoController(goal, "kf", memory=(np.zeros((5, 4)), np.zeros((5, 16))))
    with pytest.raises(VmjError, match=r"^unknown online_params gain, tau; choose among alpha"):
        ServoController(goal, "kf", online_params={"tau": 1.0, "gain": 2.0})
    with pytest.raises(VmjError, match=r"^online_params are for an online source"):
        ServoController(goal, "irls-gm", online_params={"alpha": 0.5})
    with pytest.raises(ParameterError, match="process_noise"):
        ServoController(goal, "kf", online_params={"process_noise": -1.0})


def test_a_new_leg_is_no_secant_update(scene: Scene) -> None:
    # reset(): the arm was moved without servoing; as vmj servo's new leg, J is not
    # updated from that jump (the first frame after it only records the pair)
    q, q_goal = draw_start_goal(scene, np.random.default_rng(2))
    ctl = ServoController(goal=_seen(scene, q_goal), estimator="broyden")
    for _ in range(2 * scene.n_joints + 3):
        q = q + ctl.step(q, _seen(scene, q))
    J = np.array(ctl.J)
    ctl.reset()
    q_far = q + 0.05
    ctl.step(q_far, _seen(scene, q_far))
    np.testing.assert_array_equal(ctl.J, J)
    moved = q_far + ctl.step(q_far, _seen(scene, q_far))
    ctl.step(moved, _seen(scene, moved))
    assert ctl.J is not None and not np.array_equal(ctl.J, J)  # the next motion updates it

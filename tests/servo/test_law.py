"""The control law beyond eq. (4): damped least squares, the adaptive gain, the null space."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from vmj.errors import ParameterError
from vmj.servo.control import (
    AUTO_EPSILON,
    AUTO_EPSILON_TASK,
    AUTO_MU_MAX,
    RCOND,
    AdaptiveGain,
    Damping,
    LawSettings,
    clamp_step,
    control_step,
    ibvs_velocity,
    joint_limit_gradient,
    parse_adaptive_gain,
    parse_damping,
)
from vmj.servo.loop import servo
from vmj.servo.options import ServoOptions
from vmj.sim.features import exact_jacobian
from vmj.sim.scene import build_scene


def _with_singular_values(S: list[float], m: int, seed: int) -> np.ndarray:
    """An ``(m, len(S))`` matrix with the singular values ``S`` (random singular vectors)."""
    rng = np.random.default_rng(seed)
    n = len(S)
    U, _ = np.linalg.qr(rng.normal(size=(m, n)))
    V, _ = np.linalg.qr(rng.normal(size=(n, n)))
    J: np.ndarray = U @ np.diag(S) @ V.T
    return J


def _old_pinv_step(J: np.ndarray, e: np.ndarray, gain: float) -> np.ndarray:
    """eq. (4) as vmj computed it before damping existed (the reference of ``--damping 0``)."""
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    keep = RCOND * S[0] < S
    inv = np.where(keep, 1.0 / np.where(keep, S, 1.0), 0.0)
    out: np.ndarray = -gain * (Vt.T @ (inv * (U.T @ e)))
    return out


# ----------------------------------------------------------------------------- damping


@pytest.mark.parametrize("mu", [0.5, 7.0, 250.0])
def test_fixed_damping_is_dls_in_both_forms(mu: float) -> None:
    rng = np.random.default_rng(11)
    J = rng.normal(size=(16, 7)) * rng.uniform(1, 300, size=7)
    e = rng.normal(size=16) * 40
    dq, _ = ibvs_velocity(J, e, 0.7, damping=Damping(mu=mu))
    # the row form J^T (J J^T + mu^2 I)^-1 e and the column form (J^T J + mu^2 I)^-1 J^T e
    row = -0.7 * J.T @ np.linalg.solve(J @ J.T + mu * mu * np.eye(16), e)
    col = -0.7 * np.linalg.solve(J.T @ J + mu * mu * np.eye(7), J.T @ e)
    np.testing.assert_allclose(dq, row, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(dq, col, rtol=1e-10, atol=1e-14)
    # the SVD filter form sum_i sigma_i / (sigma_i^2 + mu^2) v_i u_i^T e, term by term
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    filt = sum(S[i] / (S[i] ** 2 + mu**2) * Vt[i] * (U[:, i] @ e) for i in range(7))
    np.testing.assert_allclose(dq, -0.7 * filt, rtol=1e-10, atol=1e-14)


def test_damping_zero_is_the_old_pseudo_inverse_bit_for_bit() -> None:
    rng = np.random.default_rng(12)
    for _ in range(30):
        J = rng.normal(size=(16, 7)) * rng.uniform(1, 1000, size=7)
        J[:, 6] = J[:, 5] * 1e-8  # near rank deficient too
        e = rng.normal(size=16) * 50
        dq, _ = ibvs_velocity(J, e, 0.3, damping=parse_damping("0"))
        assert np.array_equal(dq, _old_pinv_step(J, e, 0.3))
        res = control_step(
            np.zeros(7), J, e, 0.3, 0.02, -np.ones(7), np.ones(7), settings=LawSettings()
        )
        assert res.damping == 0.0 and res.gain == 0.3


@pytest.mark.parametrize(("damping", "rank"), [("auto", 6), ("auto-all", 7)])
def test_auto_damping_outside_the_singular_region_is_a_pseudo_inverse(
    damping: str, rank: int
) -> None:
    # sigma_6 = 50 and sigma_7 = 3 >= eps = 1e-3 * 1000: no damping; auto drops the
    # seventh direction (the rank-6 truncation's pseudo-inverse), auto-all keeps it
    S = [1000.0, 400.0, 200.0, 100.0, 70.0, 50.0, 3.0]
    J = _with_singular_values(S, 16, 13)
    e = np.random.default_rng(14).normal(size=16) * 30
    res = control_step(
        np.zeros(7), J, e, 0.5, 1e9, -np.full(7, 1e9), np.full(7, 1e9),
        settings=LawSettings(damping=parse_damping(damping)),
    )  # fmt: skip
    assert res.damping == 0.0
    U, s, Vt = np.linalg.svd(J)
    Jr = U[:, :rank] @ np.diag(s[:rank]) @ Vt[:rank]
    np.testing.assert_allclose(res.dq_raw, -0.5 * np.linalg.pinv(Jr) @ e, rtol=1e-9)


def test_auto_damping_in_the_singular_region_follows_the_rule() -> None:
    smax = 2000.0
    eps, mu_max = AUTO_EPSILON * smax, AUTO_MU_MAX * smax
    s6 = 0.5 * eps
    S = [smax, 900.0, 300.0, 80.0, 10.0, s6, 1e-9]
    J = _with_singular_values(S, 16, 15)
    e = np.random.default_rng(16).normal(size=16) * 30
    dq, _ = ibvs_velocity(J, e, 1.0, damping=Damping(auto=True))
    res = control_step(
        np.zeros(7), J, e, 1.0, 1e9, -np.full(7, 1e9), np.full(7, 1e9),
        settings=LawSettings(damping=Damping(auto=True)),
    )  # fmt: skip
    mu = mu_max * math.sqrt(1.0 - (s6 / eps) ** 2)  # (1 - (sigma_6 / eps)^2) mu_max^2
    assert res.damping == pytest.approx(mu, rel=1e-9)
    U, s, Vt = np.linalg.svd(J)
    U6, s6v, V6 = U[:, :6], s[:6], Vt[:6]
    ref = -(V6.T @ ((s6v / (s6v**2 + mu**2)) * (U6.T @ e)))  # DLS of the rank-6 part
    np.testing.assert_allclose(dq, ref, rtol=1e-9)
    np.testing.assert_allclose(res.dq_raw, ref, rtol=1e-9)


def test_auto_damping_keeps_every_direction_of_a_small_arm() -> None:
    """N = 4 < 6: nothing is truncated, and a well-conditioned J is not damped."""
    rng = np.random.default_rng(17)
    J = rng.normal(size=(16, 4)) * 100
    e = rng.normal(size=16)
    dq, _ = ibvs_velocity(J, e, 0.4, damping=Damping(auto=True))
    np.testing.assert_allclose(dq, -0.4 * np.linalg.pinv(J) @ e, rtol=1e-10)


@pytest.mark.parametrize(("n", "rel"), [(7, AUTO_EPSILON), (6, AUTO_EPSILON_TASK)])
def test_auto_all_in_the_singular_region_damps_every_direction(n: int, rel: float) -> None:
    # the smallest singular value sets mu (the redundancy's threshold past the 6th
    # direction, a task direction's up to it), and mu damps every direction (Wampler's form)
    smax = 2000.0
    eps, mu_max = rel * smax, AUTO_MU_MAX * smax
    s_r = 0.5 * eps
    J = _with_singular_values([*[smax, 900.0, 300.0, 80.0, 10.0, 5.0][: n - 1], s_r], 16, 15)
    e = np.random.default_rng(16).normal(size=16) * 30
    damping = parse_damping("auto-all")
    dq, _ = ibvs_velocity(J, e, 1.0, damping=damping)
    res = control_step(
        np.zeros(n), J, e, 1.0, 1e9, -np.full(n, 1e9), np.full(n, 1e9),
        settings=LawSettings(damping=damping),
    )  # fmt: skip
    mu = mu_max * math.sqrt(1.0 - (s_r / eps) ** 2)
    assert res.damping == pytest.approx(mu, rel=1e-9)
    ref = -(J.T @ np.linalg.solve(J @ J.T + mu * mu * np.eye(16), e))
    np.testing.assert_allclose(dq, ref, rtol=1e-7)
    np.testing.assert_allclose(res.dq_raw, ref, rtol=1e-7)


def test_a_weak_task_direction_of_a_6_joint_arm_is_damped_by_auto_not_by_auto_all() -> None:
    # sigma_6 = 3 px/rad at sigma_max = 6000 (the xArm6's exact J): 5e-4 sigma_max, inside
    # auto's singular region (1e-3), outside auto-all's for a task direction (1e-4)
    J = _with_singular_values([6000.0, 4000.0, 400.0, 100.0, 4.0, 3.0], 16, 18)
    e = np.random.default_rng(19).normal(size=16)
    dq, _ = ibvs_velocity(J, e, 0.3, damping=parse_damping("auto-all"))
    np.testing.assert_allclose(dq, -0.3 * np.linalg.pinv(J) @ e, rtol=1e-9)
    damped, _ = ibvs_velocity(J, e, 0.3, damping=Damping(auto=True))
    assert np.linalg.norm(damped) < 0.9 * np.linalg.norm(dq)


def test_damping_parsing_and_its_rule() -> None:
    assert parse_damping("auto") == Damping(auto=True)
    assert parse_damping("auto-all") == Damping(auto=True, keep_all=True)
    assert [str(parse_damping(x)) for x in ("auto", "auto-all", "0", "12.5")] == [
        "auto", "auto-all", "0", "12.5"
    ]  # fmt: skip
    assert parse_damping("0") == Damping()
    assert parse_damping("12.5") == Damping(mu=12.5)
    for bad in ("-1", "fast", "", "1e", "nan", "auto-"):
        with pytest.raises(
            ParameterError, match=r"^damping must be auto, auto-all or a number >= 0"
        ):
            parse_damping(bad)
    with pytest.raises(ParameterError, match=r"^damping must be auto"):
        replace(ServoOptions(), damping="none").validate(4)


# ----------------------------------------------------------------------------- adaptive gain


def test_adaptive_gain_is_vispis_formula() -> None:
    g = AdaptiveGain(4.0, 0.4, 30.0)
    assert g.value(0.0) == 4.0
    # lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf, at known points
    assert g.value(0.1) == pytest.approx(3.6 * math.exp(-30 * 0.1 / 3.6) + 0.4, rel=1e-15)
    assert g.value(1.0) == pytest.approx(3.6 * math.exp(-30 / 3.6) + 0.4, rel=1e-15)
    assert g.value(1e6) == pytest.approx(0.4, rel=1e-15)
    h = 1e-7  # the slope at zero is -l0'
    assert (g.value(h) - g.value(0.0)) / h == pytest.approx(-30.0, rel=1e-5)
    assert AdaptiveGain(0.3, 0.3, 5.0).value(17.0) == 0.3  # l0 = linf: a constant


def test_adaptive_gain_scales_the_step_by_lambda_of_the_infinity_norm() -> None:
    rng = np.random.default_rng(18)
    J = rng.normal(size=(16, 4)) * 200
    e = rng.normal(size=16) * 20
    g = parse_adaptive_gain("0.6,0.1,0.02")
    assert g == AdaptiveGain(0.6, 0.1, 0.02)
    lo, hi = -np.full(4, 1e9), np.full(4, 1e9)
    res = control_step(np.zeros(4), J, e, 99.0, 1e9, lo, hi, settings=LawSettings(adaptive=g))
    lam = g.value(float(np.max(np.abs(e))))
    assert res.gain == lam
    np.testing.assert_allclose(res.dq_raw, -lam * np.linalg.pinv(J) @ e, rtol=1e-10)


def test_adaptive_gain_parsing() -> None:
    assert parse_adaptive_gain("none") is None
    with pytest.raises(ParameterError, match=r"^adaptive_gain must be L0 >= LINF > 0"):
        parse_adaptive_gain("0.1,0.6,2")
    with pytest.raises(ParameterError, match=r"^adaptive_gain must be none or L0,LINF,SLOPE"):
        parse_adaptive_gain("0.6,0.1")
    with pytest.raises(ParameterError, match=r"^adaptive_gain must be L0 >= LINF > 0"):
        replace(ServoOptions(), adaptive_gain="0.5,0,1").validate(4)


# ----------------------------------------------------------------------------- null space


@pytest.mark.parametrize("damping", ["0", "auto", "auto-all"])
def test_null_space_step_leaves_the_primary_task_unchanged(damping: str) -> None:
    scene = build_scene(robot="panda")
    lo, hi = scene.robot.lower_array, scene.robot.upper_array
    rng = np.random.default_rng(19)
    q = (scene.region[0] + scene.region[1]) / 2  # the nominal pose: joints 4, 6 off-centre
    J = exact_jacobian(scene, q[None, :])[0]
    assert np.all(np.isfinite(J))
    e = rng.normal(size=J.shape[0]) * 30
    law = LawSettings(damping=parse_damping(damping))
    plain = control_step(q, J, e, 0.3, 1e9, lo, hi, settings=law)
    avoid = control_step(q, J, e, 0.3, 1e9, lo, hi, settings=replace(law, joint_limit_gain=5.0))
    extra = avoid.dq_raw - plain.dq_raw
    assert np.linalg.norm(extra) > 1e-3  # the secondary task moves the arm
    np.testing.assert_allclose(J @ avoid.dq_raw, J @ plain.dq_raw, rtol=0, atol=1e-12)
    grad = joint_limit_gradient(q, lo, hi)
    assert extra @ grad < 0  # towards the middle of the limits


def test_joint_limit_gradient() -> None:
    lo, hi = np.array([-2.0, 0.0, -np.inf]), np.array([2.0, 1.0, np.inf])
    q = np.array([1.0, 0.75, 3.0])
    # dH/dq_j = (q_j - c_j) / (hi_j - lo_j)^2, 0 for an unbounded joint
    np.testing.assert_array_equal(joint_limit_gradient(q, lo, hi), [1.0 / 16, 0.25, 0.0])


def test_per_joint_clamp_keeps_the_direction() -> None:
    dq = np.array([0.05, -0.01, 0.0, 0.02])
    v = np.array([0.01, 0.02, 0.02, 0.1])
    out, clamped = clamp_step(dq, v)
    assert clamped
    np.testing.assert_allclose(out, dq / 5.0)  # joint 0 is 5x over its limit
    assert np.all(np.abs(out) <= v + 1e-15)
    same, c2 = clamp_step(dq / 10, v)
    assert not c2 and np.array_equal(same, dq / 10)


def test_servo_controller_takes_the_law() -> None:
    from vmj.servo.controller import ServoController

    goal = np.arange(16, dtype=np.float64) * 10
    with pytest.raises(ParameterError, match=r"^damping must be auto, auto-all or a number"):
        ServoController(goal, damping="strong")
    with pytest.raises(ParameterError, match=r"^adaptive_gain must be L0 >= LINF > 0"):
        ServoController(goal, adaptive_gain="0.1,0.5,1")
    ctl = ServoController(goal, damping="3", adaptive_gain="0.6,0.2,0.01", joint_limit_gain=0.5)
    assert ctl.opts.law() == LawSettings(Damping(mu=3.0), AdaptiveGain(0.6, 0.2, 0.01), 0.5)


@pytest.mark.parametrize("control", ["plain", "robust"])
def test_the_loop_logs_the_law_of_every_command(control: str) -> None:
    scene = build_scene(robot="panda")
    fixed = servo(scene, ServoOptions(estimator="broyden", control=control, damping="5", steps=30))
    cmd = fixed.log["status"] != -1
    assert cmd.sum() > 5
    assert np.all(fixed.log["damping"][cmd] == 5.0) and np.all(fixed.log["gain"][cmd] == 0.3)
    assert np.isnan(fixed.log["damping"][~cmd]).all()
    adaptive = servo(
        scene,
        ServoOptions(estimator="broyden", control=control, adaptive_gain="0.6,0.1,0.005", steps=30),
    )
    cmd = adaptive.log["status"] != -1
    g = adaptive.log["gain"][cmd]
    assert np.all((g > 0.1) & (g <= 0.6)) and g[-1] > g[0]  # the gain grows as the error falls


def test_auto_damping_of_a_well_conditioned_small_arm_is_the_old_law_bit_for_bit() -> None:
    """N <= 6 and sigma_min >= eps: ``auto`` is the pseudo-inverse, to the last bit."""
    rng = np.random.default_rng(20)
    for _ in range(20):
        J = rng.normal(size=(16, 4)) * rng.uniform(50, 500, size=4)
        e = rng.normal(size=16) * 40
        dq, _ = ibvs_velocity(J, e, 0.3, damping=Damping(auto=True))
        assert np.array_equal(dq, _old_pinv_step(J, e, 0.3))

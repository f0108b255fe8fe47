"""The pure control kernels: eq. (4) step, clamp, limits, divergence, Broyden and RLS."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.servo.control import (
    DivergenceMonitor,
    clamp_step,
    control_step,
    ibvs_velocity,
    is_diverging,
)
from vmj.servo.secant import broyden_update, rls_update

# ----------------------------------------------------------------------------- eq. (4)


def test_ibvs_velocity_equals_pinv_and_cond() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        J = rng.normal(size=(16, 4)) * rng.uniform(1, 1000, size=4)
        e = rng.normal(size=16) * 50
        dq, cond = ibvs_velocity(J, e, 0.4)
        np.testing.assert_allclose(dq, -0.4 * np.linalg.pinv(J) @ e, rtol=1e-10, atol=1e-14)
        assert cond == pytest.approx(np.linalg.cond(J), rel=1e-10)


def test_ibvs_velocity_rank_deficient_is_minimum_norm() -> None:
    rng = np.random.default_rng(1)
    A = rng.normal(size=(16, 2))
    J = A @ rng.normal(size=(2, 4))  # rank 2
    e = rng.normal(size=16)
    dq, cond = ibvs_velocity(J, e, 1.0)
    np.testing.assert_allclose(dq, -np.linalg.pinv(J, rcond=1e-6) @ e, atol=1e-10)
    assert cond > 1e8
    # the step lies in the row space of J (no component in its null space)
    _, _, Vt = np.linalg.svd(J)
    assert np.abs(Vt[2:] @ dq).max() < 1e-10
    zero_dq, zero_cond = ibvs_velocity(np.zeros((16, 4)), e, 1.0)
    assert np.all(zero_dq == 0) and zero_cond == np.inf


def test_ibvs_velocity_non_finite_gives_zero_step() -> None:
    J = np.ones((16, 4))
    J[3, 2] = np.nan
    dq, cond = ibvs_velocity(J, np.ones(16), 0.5)
    assert np.all(dq == 0) and np.isnan(cond)


def test_one_step_to_goal_on_a_linear_map() -> None:
    """gain = 1, exact J of a linear map, no clamp: one step lands on the goal."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(16, 4)) * 100
    q_goal = np.array([0.1, -0.2, 0.3, 0.05])
    q = q_goal + rng.normal(size=4) * 0.01
    res = control_step(q, A, A @ q - A @ q_goal, 1.0, 1.0, -np.full(4, 3.0), np.full(4, 3.0))
    np.testing.assert_allclose(res.q_next, q_goal, atol=1e-12)
    assert not res.clamped and not res.limited


def test_clamp_scales_and_keeps_direction() -> None:
    dq = np.array([0.05, -0.01, 0.0, 0.02])
    out, clamped = clamp_step(dq, 0.02)
    assert clamped
    assert np.max(np.abs(out)) == pytest.approx(0.02)
    np.testing.assert_allclose(out / np.linalg.norm(out), dq / np.linalg.norm(dq))
    small, c2 = clamp_step(dq * 0.1, 0.02)
    assert not c2 and np.array_equal(small, dq * 0.1)


def test_control_step_never_leaves_the_limits() -> None:
    rng = np.random.default_rng(3)
    lower = np.array([-2.6, -2.0, -2.8, -0.9])
    upper = np.array([2.6, 2.0, 2.8, 3.1])
    hit = 0
    for _ in range(500):
        # start at or near a limit, huge error pushing in random directions
        q = np.where(rng.random(4) < 0.5, lower, upper) + rng.uniform(-0.01, 0.01, 4)
        q = np.clip(q, lower, upper)
        J = rng.normal(size=(16, 4)) * 300
        e = rng.normal(size=16) * 1000
        res = control_step(q, J, e, rng.uniform(0.1, 5.0), rng.uniform(0.01, 1.0), lower, upper)
        assert np.all(res.q_next >= lower) and np.all(res.q_next <= upper)
        hit += res.limited
        if res.limited:
            assert np.any((res.q_next == lower) | (res.q_next == upper))
    assert hit > 50  # the test really exercised the limits


# ----------------------------------------------------------------------------- divergence


def test_divergence_rising_rule() -> None:
    e = np.asarray(100 + 3.0 * np.arange(30), dtype=np.float64)  # a steady climb of 3 px a step
    verdicts = [is_diverging(e[: t + 1], 10, 2.0, 5.0) for t in range(30)]
    assert not any(verdicts[:10])
    assert verdicts[10]  # first step where a full window exists


def test_divergence_ignores_decrease_noise_and_plateau() -> None:
    rng = np.random.default_rng(4)
    down = 500 * 0.9 ** np.arange(60) + rng.normal(0, 0.3, 60)
    plateau = np.concatenate([500 * 0.9 ** np.arange(30), 20 + rng.normal(0, 1.0, 200)])
    for e in (down, plateau):
        assert not any(is_diverging(e[: t + 1], 10, 2.0, 5.0) for t in range(e.size))


def test_divergence_growing_oscillation_is_caught() -> None:
    t = np.arange(80)
    e = 10 * (1 + 0.5 * (-1.0) ** t) * 1.04**t  # up/down, growing: the rising rule misses it
    verdicts = [is_diverging(e[: i + 1], 10, 2.0, 5.0) for i in range(80)]
    assert any(verdicts)
    first = verdicts.index(True)
    assert np.median(e[first - 9 : first + 1]) > 2 * e[: first - 9].min() + 5


def test_short_bump_does_not_trigger() -> None:
    e = np.full(50, 50.0)
    e[20:24] = [60, 80, 70, 55]  # 4 steps up and down
    assert not any(is_diverging(e[: t + 1], 10, 2.0, 5.0) for t in range(50))


def test_monitor_equals_function() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        e = np.abs(np.cumsum(rng.normal(0, 5, 150))) + rng.uniform(0, 100)
        mon = DivergenceMonitor(10, 2.0, 5.0)
        for t in range(e.size):
            assert mon.push(float(e[t])) == is_diverging(e[: t + 1], 10, 2.0, 5.0)
    mon = DivergenceMonitor(3, 2.0, 0.0)
    for x in (1.0, 2.0, 3.0, 4.0):
        last = mon.push(x)
    assert last
    mon.reset()
    assert not mon.push(100.0)


# ----------------------------------------------------------------------------- Broyden / RLS


def test_broyden_secant_condition_and_orthogonal_directions() -> None:
    rng = np.random.default_rng(6)
    J = rng.normal(size=(16, 4))
    dq = rng.normal(size=4)
    ds = rng.normal(size=16)
    J1 = broyden_update(J, dq, ds, alpha=1.0)
    np.testing.assert_allclose(J1 @ dq, ds, atol=1e-12)
    v = rng.normal(size=4)
    v -= (v @ dq) / (dq @ dq) * dq  # orthogonal to dq
    np.testing.assert_allclose(J1 @ v, J @ v, atol=1e-12)
    J_half = broyden_update(J, dq, ds, alpha=0.5)
    np.testing.assert_allclose(J_half @ dq, 0.5 * (J @ dq + ds), atol=1e-12)
    np.testing.assert_array_equal(broyden_update(J, np.zeros(4), ds), J)
    with pytest.raises(ValueError, match=r"^alpha must be a finite number in \(0, 1\], got 0\.0"):
        broyden_update(J, dq, ds, alpha=0.0)
    with pytest.raises(ValueError, match=r"^rho must be a finite number in \(0, 1\], got 1\.5"):
        rls_update(J, np.eye(4), dq, ds, rho=1.5)


def test_broyden_learns_a_linear_map() -> None:
    rng = np.random.default_rng(7)
    A = rng.normal(size=(16, 4)) * 100
    J = np.zeros((16, 4))
    for _ in range(300):
        dq = rng.normal(size=4) * 0.01
        J = broyden_update(J, dq, A @ dq)
    np.testing.assert_allclose(J, A, rtol=1e-6, atol=1e-6)


def test_rls_equals_regularised_batch_least_squares() -> None:
    """rho = 1, P0 = I / delta: RLS = argmin sum ||ds - J dq||^2 + delta ||J - J0||_F^2."""
    rng = np.random.default_rng(8)
    M, N, T, delta = 16, 4, 40, 0.3
    J0 = rng.normal(size=(M, N))
    dQ = rng.normal(size=(T, N))
    dS = dQ @ rng.normal(size=(N, M)) + rng.normal(size=(T, M)) * 0.1
    J, P = J0.copy(), np.eye(N) / delta
    for t in range(T):
        J, P = rls_update(J, P, dQ[t], dS[t], rho=1.0)
    batch = (delta * J0 + dS.T @ dQ) @ np.linalg.inv(delta * np.eye(N) + dQ.T @ dQ)
    np.testing.assert_allclose(J, batch, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(
        P, np.linalg.inv(delta * np.eye(N) + dQ.T @ dQ), rtol=1e-8, atol=1e-12
    )


def test_rls_forgetting_tracks_a_changed_map() -> None:
    rng = np.random.default_rng(9)
    A, B = rng.normal(size=(16, 4)), rng.normal(size=(16, 4))
    J, P = np.zeros((16, 4)), np.eye(4) * 1e3
    for A_now, n in ((A, 200), (B, 200)):
        for _ in range(n):
            dq = rng.normal(size=4)
            J, P = rls_update(J, P, dq, A_now @ dq, rho=0.9)
    np.testing.assert_allclose(J, B, atol=1e-6)
    J2, P2 = rls_update(J, P, np.zeros(4), np.ones(16))
    np.testing.assert_array_equal(J2, J)
    np.testing.assert_array_equal(P2, P)

"""The time alignment kernel: interpolation, latency, gaps, lost markers."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.data.align import align, interpolate, lost_markers
from vmj.errors import ParameterError, VmjError


def test_linear_motion_is_recovered_exactly() -> None:
    t_joint = np.arange(0.0, 1.0, 0.01)
    q = np.column_stack([2.0 * t_joint + 1.0, -0.5 * t_joint])
    t = np.array([0.005, 0.333, 0.5, 0.97])
    q_t, ok = interpolate(t_joint, q, t, max_gap=0.02)
    assert ok.all()
    np.testing.assert_allclose(q_t, np.column_stack([2.0 * t + 1.0, -0.5 * t]), atol=1e-12)


def test_a_frame_at_a_sample_takes_it_and_unsorted_samples_are_sorted() -> None:
    t_joint = np.array([0.2, 0.0, 0.1])
    q = np.array([[3.0], [1.0], [7.0]])
    q_t, ok = interpolate(t_joint, q, np.array([0.1, 0.05, 0.0]), max_gap=0.1)
    assert ok.all()
    np.testing.assert_array_equal(q_t[:, 0], [7.0, 4.0, 1.0])


def test_frames_outside_or_in_a_hole_are_dropped() -> None:
    t_joint = np.array([0.0, 0.01, 0.02, 0.5, 0.51])
    q = np.arange(5.0)[:, None]
    t = np.array([-0.001, 0.015, 0.3, 0.505, 0.52])
    q_t, ok = interpolate(t_joint, q, t, max_gap=0.05)
    np.testing.assert_array_equal(ok, [False, True, False, True, False])
    np.testing.assert_allclose(q_t[ok, 0], [1.5, 3.5])
    _, ok_wide = interpolate(t_joint, q, t, max_gap=0.5)
    np.testing.assert_array_equal(ok_wide, [False, True, True, True, False])


def test_latency_shifts_frame_times_and_nan_makes_lost_markers() -> None:
    t_joint = np.arange(0.0, 1.0, 0.01)
    q = t_joint[:, None] * np.array([[1.0, 10.0]])
    s = np.array([[1.0, 2.0, 3.0, 4.0], [np.nan, 6.0, 7.0, 8.0], [9.0, 10.0, 11.0, 12.0]])
    t_frame = np.array([0.5, 0.2, 0.3])  # out of order: frames come out in time order
    a = align(t_joint, q, t_frame, s, latency=0.012)
    np.testing.assert_array_equal(a.frame, [1, 2, 0])
    np.testing.assert_allclose(a.time, [0.188, 0.288, 0.488])
    np.testing.assert_allclose(a.q, np.column_stack([a.time, 10.0 * a.time]), atol=1e-12)
    np.testing.assert_array_equal(a.visible, [[False, True], [True, True], [True, True]])
    np.testing.assert_array_equal(a.s[0], [0.0, 0.0, 7.0, 8.0])
    assert a.dropped == 0


def test_visibility_given_and_nan_are_both_lost() -> None:
    s = np.array([[1.0, 2.0, np.nan, 4.0]])
    out, vis = lost_markers(s, np.array([[False, True]]))
    np.testing.assert_array_equal(vis, [[False, False]])
    np.testing.assert_array_equal(out, [[0.0, 0.0, 0.0, 0.0]])


@pytest.mark.parametrize(
    ("t_joint", "q", "message"),
    [
        (np.array([0.0, 0.0]), np.zeros((2, 1)), "same time"),
        (np.array([0.0, np.nan]), np.zeros((2, 1)), "non-finite"),
        (np.zeros(0), np.zeros((0, 1)), "no joint samples"),
        (np.array([0.0, 1.0]), np.zeros((3, 1)), "for 2 joint times"),
    ],
)
def test_bad_joint_streams_are_one_line_errors(
    t_joint: np.ndarray, q: np.ndarray, message: str
) -> None:
    with pytest.raises(VmjError, match=message):
        interpolate(t_joint, q, np.array([0.0]), max_gap=1.0)


def test_bad_parameters_and_odd_features() -> None:
    t = np.array([0.0, 1.0])
    q = np.zeros((2, 1))
    with pytest.raises(ParameterError, match="max_gap"):
        align(t, q, t, np.zeros((2, 2)), max_gap=0.0)
    with pytest.raises(ParameterError, match="latency"):
        align(t, q, t, np.zeros((2, 2)), latency=float("nan"))
    with pytest.raises(VmjError, match="3 values a frame"):
        align(t, q, t, np.zeros((2, 3)))

"""check_joint_rows: the one joint-row check of the renderer and the image source."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.errors import VmjError
from vmj.sim.robot import WAM4, check_joint_rows


def test_a_pose_becomes_one_float64_row() -> None:
    q = check_joint_rows(WAM4, [0, 1, 0, 2])
    assert q.shape == (1, 4) and q.dtype == np.float64
    np.testing.assert_array_equal(q, [[0.0, 1.0, 0.0, 2.0]])
    rows = np.array([[0.0, 0.6, 0.0, 1.3], [0.1, 0.5, -0.1, 1.2]])
    np.testing.assert_array_equal(check_joint_rows(WAM4, rows), rows)


def test_the_limits_themselves_are_inside() -> None:
    rows = np.stack([WAM4.lower_array, WAM4.upper_array])
    np.testing.assert_array_equal(check_joint_rows(WAM4, rows), rows)


@pytest.mark.parametrize(
    ("q", "message"),
    [
        (np.zeros(3), r"expected 4 joint angles per row, got shape \(3,\)"),
        (np.zeros((2, 5)), r"expected 4 joint angles per row, got shape \(2, 5\)"),
        (np.zeros((2, 2, 4)), r"got shape \(2, 2, 4\)"),
        (np.array([0.0, np.nan, 0.0, 0.0]), r"^joint angles must be finite$"),
        (np.array([[0.0, 0.0, 0.0, 0.0], [0, 0, np.inf, 0]]), r"^row 1: joint angles must be"),
        (
            np.array([0.0, 0.0, 0.0, 3.2]),
            r"^joint 4 = 3\.2 rad is outside its limits \[-0\.9, 3\.1\]$",
        ),
        (
            np.array([[0.0, 0.6, 0.0, 1.3], [0.0, 0.6, 0.0, 1.3], [-2.7, 2.5, 0.0, 1.3]]),
            r"^row 2: joint 1 = -2\.7 rad is outside its limits \[-2\.6, 2\.6\]$",
        ),
    ],
)
def test_bad_rows_name_the_first_problem(q: np.ndarray, message: str) -> None:
    with pytest.raises(VmjError, match=message):
        check_joint_rows(WAM4, q)

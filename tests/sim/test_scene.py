"""build_scene: the camera's rules, the babbling box around a nominal pose, clipping."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from vmj.errors import ParameterError, VmjError
from vmj.sim.features import geometric_features
from vmj.sim.robot import WAM4
from vmj.sim.robots import WAM4_PRESET
from vmj.sim.scene import build_scene, default_scene


def test_no_arguments_is_the_default_scene() -> None:
    assert build_scene().to_dict() == default_scene().to_dict()


def test_the_box_is_nominal_plus_minus_half_width() -> None:
    nominal = np.array([0.1, 0.7, -0.2, 1.2])
    half = np.array([0.01, 0.02, 0.03, 0.04])
    scene = build_scene(nominal, half)
    lo, hi = scene.region
    np.testing.assert_allclose(lo, nominal - half, rtol=0, atol=1e-15)
    np.testing.assert_allclose(hi, nominal + half, rtol=0, atol=1e-15)
    assert scene.nominal == (0.1, 0.7, -0.2, 1.2)
    # only the nominal pose is given: the default half-widths
    lo, hi = build_scene(nominal).region
    np.testing.assert_allclose(hi - lo, 2 * np.array(WAM4_PRESET.half_width), atol=1e-15)
    # the board does not move with the arm's nominal pose
    assert scene.markers == default_scene().markers


def test_a_box_across_a_limit_is_clipped_to_it() -> None:
    # joint 4's upper limit is 3.1 rad; joint 1's lower limit is -2.6 rad
    scene = build_scene(np.array([-2.58, 0.6, 0.0, 3.08]), np.array([0.05, 0.05, 0.05, 0.05]))
    lo, hi = scene.region
    np.testing.assert_allclose(lo, [-2.6, 0.55, -0.05, 3.03], atol=1e-12)
    np.testing.assert_allclose(hi, [-2.53, 0.65, 0.05, 3.1], atol=1e-12)
    assert lo[0] == WAM4.lower[0] and hi[3] == WAM4.upper[3]  # exactly at the limits
    assert np.all(WAM4.within_limits(np.stack([lo, hi])))


@pytest.mark.parametrize(
    "nominal",
    [
        [9.0, 9.0, 9.0, 9.0],
        [0.0, 0.6, 0.0, 3.2],  # joint 4 only: [3.155, 3.245] lies above 3.1
        [0.0, -2.1, 0.0, 1.3],  # joint 2 only: below -2.0
    ],
)
def test_a_box_wholly_outside_the_limits_is_an_error(nominal: list[float]) -> None:
    with pytest.raises(VmjError, match="outside the joint limits"):
        build_scene(np.array(nominal))


def test_a_box_touching_a_limit_is_kept() -> None:
    # joint 4 in [3.1, 4.1]: only the limit itself remains, a box of width 0
    half = np.array([0.05, 0.05, 0.05, 0.5])
    lo, hi = build_scene(np.array([0.0, 0.6, 0.0, 3.6]), half).region
    assert lo[3] == hi[3] == 3.1


@pytest.mark.parametrize(
    ("kwargs", "param", "message"),
    [
        ({"nominal": np.zeros(3)}, "nominal", "nominal must be 4 finite values"),
        ({"nominal": np.zeros(5)}, "nominal", "got [0.0, 0.0, 0.0, 0.0, 0.0]"),
        ({"nominal": np.array([0.0, np.nan, 0.0, 1.3])}, "nominal", "finite"),
        ({"nominal": np.zeros((2, 4))}, "nominal", "4 finite values"),
        ({"half_width": np.full(4, np.inf)}, "half_width", "finite values >= 0"),
        ({"half_width": np.array([0.1, -0.01, 0.1, 0.1])}, "half_width", ">= 0"),
        ({"half_width": np.zeros(2)}, "half_width", "half_width must be 4"),
    ],
)
def test_joint_vectors_of_the_wrong_length_or_values(
    kwargs: dict[str, Any], param: str, message: str
) -> None:
    with pytest.raises(ParameterError) as info:
        build_scene(**kwargs)
    assert info.value.param == param
    assert message in str(info.value) and "(rad, one per joint)" in str(info.value)


def test_zero_half_width_is_a_single_pose() -> None:
    nominal = np.array([0.0, 0.6, 0.0, 1.3])
    lo, hi = build_scene(nominal, np.zeros(4)).region
    np.testing.assert_array_equal(lo, nominal)
    np.testing.assert_array_equal(hi, nominal)


def test_intrinsics_default_principal_point_is_the_image_centre() -> None:
    intr = build_scene(width=320, height=240, fx=400.0, fy=410.0).intrinsics
    assert (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy) == (
        320,
        240,
        400.0,
        410.0,
        160.0,
        120.0,
    )
    intr = build_scene(cx=300.5, cy=250.25).intrinsics
    assert (intr.cx, intr.cy, intr.width, intr.fx) == (300.5, 250.25, 640, 800.0)


def test_intrinsics_reach_the_projection() -> None:
    # half the focal length and half the image: every pixel coordinate halves
    small = build_scene(width=320, height=240, fx=400.0, fy=400.0)
    q = np.asarray(default_scene().nominal)
    s_full, vis_full = geometric_features(default_scene(), q)
    s_half, vis_half = geometric_features(small, q)
    assert vis_full.all() and vis_half.all()
    np.testing.assert_allclose(s_half, s_full / 2, rtol=1e-12)
    assert small.to_dict()["intrinsics"] == {
        "width": 320,
        "height": 240,
        "fx": 400.0,
        "fy": 400.0,
        "cx": 160.0,
        "cy": 120.0,
    }


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"width": 0}, "width must be an integer >= 1, got 0"),
        ({"height": -480}, "height must be an integer >= 1, got -480"),
        ({"width": 640.0}, "width must be an integer >= 1, got 640.0"),
        ({"fx": 0.0}, "fx must be a finite number > 0, got 0.0"),
        ({"fy": -800.0}, "fy must be a finite number > 0, got -800.0"),
        ({"fx": float("nan")}, "fx must be a finite number > 0, got nan"),
        ({"cx": float("inf")}, "cx must be a finite number or None, got inf"),
        ({"cy": "middle"}, "cy must be a finite number or None, got 'middle'"),
    ],
)
def test_bad_intrinsics_name_the_parameter(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ParameterError) as info:
        build_scene(**kwargs)
    assert str(info.value) == message
    assert info.value.param == next(iter(kwargs))

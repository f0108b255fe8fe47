"""Radial lens distortion: one model in the geometric source, the exact Jacobian, the
renderer's map; no distortion leaves the pinhole camera as it was."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.errors import ParameterError, VmjError
from vmj.sim.camera import distort, distortion_jacobian, undistort
from vmj.sim.features import (
    _visibility_by_corners,
    central_difference_jacobian,
    exact_jacobian,
    geometric_features,
    visibility,
)
from vmj.sim.scene import Intrinsics, Scene, build_scene


def _poses(scene: Scene, n: int, seed: int) -> np.ndarray:
    lo, hi = scene.region
    return np.random.default_rng(seed).uniform(lo, hi, (n, lo.size))


def test_undistort_inverts_distort_over_the_image() -> None:
    intr = Intrinsics()
    v, u = np.mgrid[0:480:7, 0:640:7].astype(np.float64)
    x, y = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    for k1, k2 in [(-0.3, 0.1), (0.25, -0.05), (0.1, 0.2)]:
        xd, yd = distort(x, y, k1, k2)
        xb, yb = undistort(xd, yd, k1, k2)
        assert np.max(np.abs(xb - x)) < 1e-14 and np.max(np.abs(yb - y)) < 1e-14
    # the model itself: r_d = r (1 + k1 r^2 + k2 r^4), the direction kept
    xd, yd = distort(np.array([0.3]), np.array([0.4]), 0.1, 0.2)
    assert xd[0] == pytest.approx(0.3 * (1 + 0.1 * 0.25 + 0.2 * 0.0625), abs=1e-15)
    assert yd[0] / xd[0] == pytest.approx(4 / 3, abs=1e-15)


def test_distortion_jacobian_is_the_derivative_of_distort() -> None:
    x = np.array([0.1, -0.3, 0.25])
    y = np.array([-0.2, 0.15, 0.3])
    k1, k2, fx, fy, h = -0.3, 0.1, 800.0, 760.0, 1e-7
    uu, uv, vu, vv = distortion_jacobian(x, y, k1, k2, fx, fy)
    # pixels: u = fx x + cx, so du = fx dx; the derivative by central differences
    dxu = (distort(x + h, y, k1, k2)[0] - distort(x - h, y, k1, k2)[0]) / (2 * h)
    dxv = (distort(x, y + h, k1, k2)[0] - distort(x, y - h, k1, k2)[0]) / (2 * h)
    dyu = (distort(x + h, y, k1, k2)[1] - distort(x - h, y, k1, k2)[1]) / (2 * h)
    dyv = (distort(x, y + h, k1, k2)[1] - distort(x, y - h, k1, k2)[1]) / (2 * h)
    np.testing.assert_allclose(uu, dxu, rtol=1e-8)
    np.testing.assert_allclose(uv, dxv * fx / fy, rtol=1e-7)
    np.testing.assert_allclose(vu, dyu * fy / fx, rtol=1e-7)
    np.testing.assert_allclose(vv, dyv, rtol=1e-8)


@pytest.mark.parametrize("camera", ["hand", "world"])
@pytest.mark.parametrize("robot", ["wam4", "panda"])
def test_exact_jacobian_with_distortion_equals_central_differences(camera: str, robot: str) -> None:
    scene = build_scene(robot=robot, camera=camera, k1=-0.3, k2=0.1)
    q = _poses(scene, 20, seed=3)
    J = exact_jacobian(scene, q)
    vis = np.repeat(visibility(scene, q), 2, axis=1)[..., None]
    Jc = central_difference_jacobian(lambda qq: geometric_features(scene, qq)[0], q, 1e-6)
    Jc = np.where(vis, Jc, 0.0)
    assert vis.mean() > 0.9
    assert np.max(np.abs(J - Jc)) < 1e-6 * np.max(np.abs(J))
    # and the distortion matters: the pinhole J is off by far more
    J0 = exact_jacobian(build_scene(robot=robot, camera=camera), q)
    assert np.max(np.abs(J0 - J)) > 1e-3 * np.max(np.abs(J))


def test_distorted_features_move_radially_from_the_pinhole_ones() -> None:
    k1, k2 = -0.2, 0.05
    scene = build_scene(k1=k1, k2=k2)
    pinhole = build_scene()
    q = _poses(scene, 30, seed=5)
    s, vis = geometric_features(scene, q)
    s0, _ = geometric_features(pinhole, q)
    intr = scene.intrinsics
    x = (s0[:, 0::2] - intr.cx) / intr.fx
    y = (s0[:, 1::2] - intr.cy) / intr.fy
    r2 = x * x + y * y
    d = 1 + k1 * r2 + k2 * r2 * r2
    want_u, want_v = intr.fx * x * d + intr.cx, intr.fy * y * d + intr.cy
    np.testing.assert_allclose(s[:, 0::2][vis], want_u[vis], atol=1e-9)
    np.testing.assert_allclose(s[:, 1::2][vis], want_v[vis], atol=1e-9)
    # visibility by the fast rule equals the rule on every (distorted) corner
    np.testing.assert_array_equal(visibility(scene, q), _visibility_by_corners(scene, q))


def test_barrel_distortion_keeps_markers_a_pinhole_camera_loses() -> None:
    scene = build_scene(k1=-0.3)
    pinhole = build_scene()
    lo, hi = scene.region
    q = np.random.default_rng(8).uniform(lo - 0.3, hi + 0.3, (400, lo.size))
    q = scene.robot.clip(q)
    vis, vis0 = visibility(scene, q), visibility(pinhole, q)
    np.testing.assert_array_equal(vis, _visibility_by_corners(scene, q))
    assert np.all(vis | ~vis0)  # barrel: the field widens; nothing seen is lost
    assert vis.sum() > vis0.sum()


def test_no_distortion_leaves_the_record_and_pixels_as_they_were() -> None:
    assert "k1" not in Intrinsics().to_dict() and "k2" not in build_scene().to_dict()["intrinsics"]
    assert build_scene(k1=0.1).to_dict()["intrinsics"]["k1"] == 0.1
    scene = build_scene()
    q = _poses(scene, 10, seed=2)
    s, vis = geometric_features(scene, q)
    from vmj.sim.features import camera_points

    x, y, z = camera_points(scene, q, scene.markers.centres_array)  # type: ignore[union-attr]
    # the pinhole formula, rounded exactly as before distortion existed
    np.testing.assert_array_equal(s[:, 0::2][vis], (800.0 * x * (1.0 / z) + 320.0)[vis])
    np.testing.assert_array_equal(s[:, 1::2][vis], (800.0 * y * (1.0 / z) + 240.0)[vis])


def test_bad_distortion_is_refused() -> None:
    with pytest.raises(ParameterError, match="k1 must be a finite number in"):
        build_scene(k1=1.5)
    with pytest.raises(VmjError, match="folds the image over"):
        build_scene(k1=-0.9)


def test_the_pybullet_image_source_sees_through_the_same_lens() -> None:
    from vmj.sim.image_source import ImageSource

    scene = build_scene(k1=-0.25, k2=0.05)
    q = _poses(scene, 5, seed=11)
    with ImageSource(scene) as src:
        s, vis = src.features(q)
    geo, geo_vis = geometric_features(scene, q)
    pinhole, _ = geometric_features(build_scene(), q)
    both = np.repeat(vis & geo_vis, 2, axis=1)
    assert both.mean() > 0.9
    err = np.abs(s - geo)[both]
    assert np.median(err) < 0.3 and err.max() < 1.0  # as without distortion (docs)
    assert np.abs(pinhole - geo)[both].max() > 5.0  # and the lens does move them

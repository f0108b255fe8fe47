"""Forward kinematics, camera model and the exact Jacobian of the geometric source."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.sim.features import (
    _visibility_by_corners,
    central_difference_jacobian,
    exact_jacobian,
    geometric_features,
    orthogonal_motion_jacobian,
    visibility,
)
from vmj.sim.kinematics import chain, dh_pose_soa, dh_transforms, invert_transforms
from vmj.sim.robot import WAM4
from vmj.sim.scene import Scene


def test_sanity_poses_from_the_facts_sheet() -> None:
    np.testing.assert_allclose(WAM4.tool_pose(np.zeros(4))[0, :3, 3], [0, 0, 0.90], atol=1e-12)
    q = np.array([0, 0, 0, np.pi / 2])
    np.testing.assert_allclose(WAM4.tool_pose(q)[0, :3, 3], [0.395, 0, 0.595], atol=1e-12)


def test_dh_transform_matches_its_definition(rng: np.random.Generator) -> None:
    def rz(t: float) -> np.ndarray:
        c, s = np.cos(t), np.sin(t)
        return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])

    def rx(t: float) -> np.ndarray:
        c, s = np.cos(t), np.sin(t)
        return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])

    def tr(x: float, z: float) -> np.ndarray:
        T = np.eye(4)
        T[0, 3], T[2, 3] = x, z
        return T

    th, d, a, al = rng.normal(size=4)
    expected = rz(th) @ tr(0, d) @ tr(a, 0) @ rx(al)
    got = dh_transforms(np.array([[th]]), np.array([d]), np.array([a]), np.array([al]))[0, 0]
    np.testing.assert_allclose(got, expected, atol=1e-14)


def test_soa_pose_equals_matrix_chain(rng: np.random.Generator, scene: Scene) -> None:
    q = rng.uniform(WAM4.lower_array, WAM4.upper_array, size=(200, 4))
    T_end = np.eye(4)
    T_end[2, 3] = WAM4.tool_d
    T_end = T_end @ scene.T_tool_cam
    R, t = dh_pose_soa(q, np.array(WAM4.d), np.array(WAM4.a), np.array(WAM4.alpha), T_end)
    T = (
        chain(dh_transforms(q, np.array(WAM4.d), np.array(WAM4.a), np.array(WAM4.alpha)))[:, -1]
        @ T_end
    )
    np.testing.assert_allclose(np.moveaxis(R, 2, 0), T[:, :3, :3], atol=1e-13)
    np.testing.assert_allclose(t.T, T[:, :3, 3], atol=1e-13)
    np.testing.assert_allclose(
        invert_transforms(T) @ T, np.broadcast_to(np.eye(4), T.shape), atol=1e-12
    )


def test_geometric_features_equal_an_independent_projection(
    rng: np.random.Generator, scene: Scene
) -> None:
    lo, hi = scene.region
    q = rng.uniform(lo, hi, size=(50, 4))
    s, vis = geometric_features(scene, q)
    assert scene.markers is not None
    intr = scene.intrinsics
    for p in range(q.shape[0]):
        T = WAM4.tool_pose(q[p])[0] @ scene.T_tool_cam
        for ell, X in enumerate(scene.markers.centres_array):
            xc = np.linalg.inv(T) @ np.append(X, 1.0)
            u = intr.fx * xc[0] / xc[2] + intr.cx
            v = intr.fy * xc[1] / xc[2] + intr.cy
            if vis[p, ell]:
                np.testing.assert_allclose(s[p, 2 * ell : 2 * ell + 2], [u, v], atol=1e-9)


def test_all_markers_visible_over_the_default_region(
    rng: np.random.Generator, scene: Scene
) -> None:
    lo, hi = scene.region
    vis = visibility(scene, rng.uniform(lo, hi, size=(5000, 4)))
    assert vis.all(axis=1).mean() > 0.995


def test_fast_visibility_rule_equals_corner_rule(rng: np.random.Generator, scene: Scene) -> None:
    lo, hi = scene.region
    mid, width = (lo + hi) / 2, hi - lo
    q = rng.uniform(mid - 3 * width, mid + 3 * width, size=(20000, 4))
    fast = visibility(scene, q)
    slow = _visibility_by_corners(scene, q)
    assert 0.05 < fast.mean() < 0.95  # the test region really straddles the image border
    np.testing.assert_array_equal(fast, slow)


def test_lost_markers_are_zero(rng: np.random.Generator, scene: Scene) -> None:
    lo, hi = scene.region
    q = rng.uniform(lo - 4 * (hi - lo), hi + 4 * (hi - lo), size=(2000, 4))
    s, vis = geometric_features(scene, q, noise_px=1.0, rng=rng)
    lost = ~np.repeat(vis, 2, axis=1)
    assert lost.any() and (~lost).any()
    assert np.all(s[lost] == 0.0)


def test_exact_jacobian_equals_central_differences(rng: np.random.Generator, scene: Scene) -> None:
    lo, hi = scene.region
    q = rng.uniform(lo, hi, size=(100, 4))
    J = exact_jacobian(scene, q)
    Jn = central_difference_jacobian(lambda x: geometric_features(scene, x)[0], q, 1e-6)
    assert np.abs(J).max() > 500  # px/rad: a real, non-trivial Jacobian
    np.testing.assert_allclose(J, Jn, atol=1e-5 * np.abs(J).max())


def test_orthogonal_reference_equals_exact(rng: np.random.Generator, scene: Scene) -> None:
    lo, hi = scene.region
    q = rng.uniform(lo, hi, size=(200, 4))
    J = exact_jacobian(scene, q)
    Jo = orthogonal_motion_jacobian(lambda x: geometric_features(scene, x), q, 0.005)
    rel = np.linalg.norm(J - Jo, axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
    assert rel.max() < 1e-3  # O(h^2) truncation only


def test_orthogonal_reference_is_one_sided_at_the_view_border(scene: Scene) -> None:
    # find a configuration where a marker leaves the view under a small joint motion
    q0 = np.array(scene.nominal)
    h = 0.005
    for q1 in np.linspace(q0[0], q0[0] + 0.5, 2001):
        q = q0.copy()
        q[0] = q1
        v_plus = visibility(scene, q + np.array([h, 0, 0, 0]))[0]
        v_here = visibility(scene, q)[0]
        if v_here.all() and not v_plus.all():
            break
    else:
        pytest.fail("no border configuration found")
    Jo = orthogonal_motion_jacobian(lambda x: geometric_features(scene, x), q[None], h)[0]
    J = exact_jacobian(scene, q)[0]
    # one-sided differences are O(h) accurate: no jump of u / h ~ 1e5 px/rad
    assert np.abs(Jo - J).max() < 0.02 * np.abs(J).max()

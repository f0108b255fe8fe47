"""The arm and gripper drawn by the planar renderer: where they are, and that the truth's
visibility and the image agree on which markers they hide."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.sim.arm_shapes import FINGER_GRAY, HAND_FINGERS, LINK_GRAY, arm_pieces
from vmj.sim.features import geometric_features
from vmj.sim.planar import PlanarRenderer
from vmj.sim.scene import Scene, build_scene
from vmj.sim.world import World


def _edge_distance(points: np.ndarray, quad: np.ndarray) -> np.ndarray:
    """Distance ``(K,)`` of points ``(K, 2)`` to the boundary of a polygon ``(V, 2)``."""
    a, b = quad, np.roll(quad, -1, axis=0)
    ab = b - a
    t = np.clip(
        np.einsum("kvi,vi->kv", points[:, None] - a[None], ab) / np.sum(ab * ab, axis=1), 0, 1
    )
    nearest = a[None] + t[..., None] * ab[None]
    return np.asarray(np.min(np.linalg.norm(points[:, None] - nearest, axis=-1), axis=1))


def _wide_poses(scene: Scene, n: int, seed: int) -> np.ndarray:
    lo, hi = scene.region
    q = np.random.default_rng(seed).uniform(lo - 0.3, hi + 0.3, (n, lo.size))
    return np.asarray(scene.robot.clip(q))


def test_eye_in_hand_fingers_stay_in_the_lower_image() -> None:
    scene = build_scene()
    board = np.array([0.0, 0.0, 0.6]), np.array([0.0, 0.0, 1.0])
    quads = []
    for q in _wide_poses(scene, 3, seed=1):
        p = arm_pieces(scene, q, *board)
        quads.append(p.quads[p.gray == FINGER_GRAY])
        assert not np.any(p.gray == LINK_GRAY)  # the links are behind the camera
    np.testing.assert_allclose(quads[0], quads[1], atol=1e-9)  # rigid with the camera
    # the fingertips (0.25 m out, 0.05 m below the axis) at v = 240 + 800 * 0.05 / 0.25
    tips_v = quads[0][..., 1].min()
    assert 240 + 800 * 0.05 / 0.25 - 800 * 0.01 / 0.25 - 1e-9 <= tips_v < 400
    assert len(HAND_FINGERS) == 2 and np.all(quads[0][..., 1] > 0.75 * 480)


#: poses (found by a scan of the wide box) where the arm hides some markers but not all
HIDING = {
    "hand": [[-0.108, 0.409, 0.016, 1.397], [-0.089, 0.495, 0.34, 1.251],
             [-0.098, 0.635, 0.251, 1.191], [-0.035, 0.727, 0.164, 0.957]],
    "world": [[0.312, 0.269, 0.335, 1.071], [0.299, 0.373, 0.301, 0.958],
              [-0.001, 0.329, 0.357, 1.071], [-0.318, 0.385, -0.01, 0.988]],
}  # fmt: skip


@pytest.mark.parametrize("camera", ["hand", "world"])
def test_the_truth_hides_exactly_the_markers_the_drawn_arm_covers(camera: str) -> None:
    scene = build_scene(camera=camera)
    r = PlanarRenderer(scene, World(draw_arm=True))
    plain = PlanarRenderer(scene, World())
    poses = np.vstack([HIDING[camera], _wide_poses(scene, 4, seed=4)])
    hidden_count, checked = 0, 0
    for q in poses:
        _, vis = r.truth(q, 0)
        s_geo, vis_geo = geometric_features(scene, q[None])
        uv = s_geo[0].reshape(-1, 2)
        _, point, normal = r._views(q[None])[0]
        pieces = arm_pieces(scene, q, point, normal)
        front = pieces.quads[pieces.front]
        # a centre within 1.5 px of a piece's edge is neither here nor there
        clear = np.min([_edge_distance(uv, quad) for quad in front], axis=0) > 1.5
        hidden = vis_geo[0] & ~vis
        img = r.render(q[None], 0)
        ref = plain.render(q[None], 0)
        iu, iv = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
        sel = vis_geo[0] & clear
        # hidden: the arm's gray at the centre; visible: the board as without the arm
        assert np.all(np.isin(img[iv, iu][hidden & sel], [FINGER_GRAY, LINK_GRAY]))
        np.testing.assert_array_equal(img[iv, iu][vis & sel], ref[iv, iu][vis & sel])
        hidden_count += int((hidden & sel).sum())
        checked += int(sel.sum())
    assert hidden_count >= 3 and checked > 20


def test_the_arm_behind_the_board_does_not_show_through_it() -> None:
    scene = build_scene(camera="world")
    q = np.asarray(scene.nominal)
    img = PlanarRenderer(scene, World(draw_arm=True)).render(q[None], 0)
    plain = PlanarRenderer(scene, World()).render(q[None], 0)
    s, vis = PlanarRenderer(scene, World(draw_arm=True)).truth(q, 0)
    assert vis.all()  # at the nominal pose nothing hides a marker
    # the links (behind the board) show beside it, never over it: around every marker
    # the image is the plain board's
    for u, v in s.reshape(-1, 2):
        u0, v0 = round(u), round(v)
        np.testing.assert_array_equal(
            img[v0 - 12 : v0 + 13, u0 - 12 : u0 + 13], plain[v0 - 12 : v0 + 13, u0 - 12 : u0 + 13]
        )
    assert np.sum(img == LINK_GRAY) > 1000 and np.sum(img == FINGER_GRAY) > 100

"""The planar renderer: the board by one homography, exact to the geometric model; blur,
noise, lighting, distortion; the occluder in the image and in the truth alike."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.errors import VmjError
from vmj.sim.features import geometric_features
from vmj.sim.planar import BACKGROUND_GRAY, PAPER_GRAY, RING_RADIUS_MODULES, PlanarRenderer
from vmj.sim.scene import Scene, build_scene
from vmj.sim.tracking import detect_markers
from vmj.sim.world import OCCLUDERS, World, occluder_polygon


def _poses(scene: Scene, n: int, seed: int) -> np.ndarray:
    lo, hi = scene.region
    return np.random.default_rng(seed).uniform(lo, hi, (n, lo.size))


def _dot_centroids(img: np.ndarray, s: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Darkness-weighted centroids in a disc of ``radius`` px around each feature (the
    dot's white ring weighs nothing) and the darkest gray in each disc."""
    out, darkest = [], []
    R = int(np.ceil(radius)) + 1
    yy, xx = np.mgrid[-R : R + 1, -R : R + 1]
    for u, v in s.reshape(-1, 2):
        u0, v0 = round(u), round(v)
        win = img[v0 - R : v0 + R + 1, u0 - R : u0 + R + 1].astype(np.float64)
        disc = np.hypot(xx + u0 - u, yy + v0 - v) <= radius
        w = np.clip(PAPER_GRAY - win, 0, None) * disc
        out.append([u0 + (w * xx).sum() / w.sum(), v0 + (w * yy).sum() / w.sum()])
        darkest.append(win[disc].min())
    return np.asarray(out), np.asarray(darkest)


@pytest.mark.parametrize(("camera", "k1"), [("hand", 0.0), ("world", 0.0), ("hand", -0.25)])
def test_the_dots_sit_on_the_geometric_features(camera: str, k1: float) -> None:
    scene = build_scene(camera=camera, k1=k1, k2=0.05 if k1 else 0.0)
    r = PlanarRenderer(scene, World())
    distance = 0.6 if camera == "hand" else 0.8  # the presets' board distances
    module_px = scene.intrinsics.fx * scene.markers.size / 6 / distance  # type: ignore[union-attr]
    worst = 0.0
    for q in _poses(scene, 8, seed=21):
        img = r.render(q[None], 0)
        s, vis = r.truth(q, 0)
        assert vis.all()
        s_geo, vis_geo = geometric_features(scene, q[None])
        np.testing.assert_allclose(s, s_geo[0], rtol=0, atol=1e-9)  # one GEMM: round-off
        np.testing.assert_array_equal(vis, vis_geo[0])
        c, darkest = _dot_centroids(img, s, 0.85 * RING_RADIUS_MODULES * module_px)
        assert np.all(darkest < 80)  # a dark dot is there, not flat paper
        worst = max(worst, float(np.max(np.abs(c - s.reshape(-1, 2)))))
    assert worst < 0.3


def test_aruco_detection_runs_on_a_planar_render(scene: Scene) -> None:
    r = PlanarRenderer(scene, World(distractors=4, seed=1))
    errors = []
    for q in _poses(scene, 6, seed=2):
        img = r.render(q[None], 0)
        s, _ = r.truth(q, 0)
        uv, found = detect_markers(img, scene.markers.ids)  # type: ignore[union-attr]
        assert found.sum() >= 7  # distractors carry other ids: never taken for a marker
        errors += list(np.abs(uv[found] - s.reshape(-1, 2)[found]).max(axis=1))
    # a long tail: the centre dot changes the pattern the detector sees
    assert np.median(errors) < 0.1 and np.max(errors) < 1.0


def test_a_frame_is_a_pure_function_of_its_rows_number_and_world(scene: Scene) -> None:
    world = World(noise_gray=3.0, lighting=0.2, occluder="box", distractors=3, seed=7)
    q = np.asarray(scene.nominal)[None]
    a = PlanarRenderer(scene, world).render(q, 17)
    b = PlanarRenderer(scene, world).render(q, 17)
    assert a.dtype == np.uint8 and a.shape == (480, 640)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, PlanarRenderer(scene, world).render(q, 18))
    other = World(noise_gray=3.0, lighting=0.2, occluder="box", distractors=3, seed=8)
    assert not np.array_equal(a, PlanarRenderer(scene, other).render(q, 17))


def test_noise_has_its_standard_deviation(scene: Scene) -> None:
    q = np.asarray(scene.nominal)[None]
    clean = PlanarRenderer(scene, World()).render(q, 0).astype(np.float64)
    noisy = PlanarRenderer(scene, World(noise_gray=4.0)).render(q, 5).astype(np.float64)
    flat = clean == BACKGROUND_GRAY  # no saturation there
    diff = (noisy - clean)[flat]
    assert abs(diff.std() - 4.0) < 0.1 and abs(diff.mean()) < 0.05  # rounding: +1/12 var


def test_blur_is_the_mean_of_the_sharp_subframes(scene: Scene) -> None:
    world = World(exposure_s=1 / 60, subframes=4)
    blurred = PlanarRenderer(scene, world)
    sharp = PlanarRenderer(scene, World())
    q0 = np.asarray(scene.nominal)
    rows = q0 + np.outer(np.arange(4) - 1.5, [0.004, 0.0, 0.003, 0.0])
    img = blurred.render(rows, 3).astype(np.float64)
    mean = np.mean([sharp.render(r[None], 3).astype(np.float64) for r in rows], axis=0)
    assert np.max(np.abs(img - mean)) <= 0.5 + 1e-9  # one rounding
    assert np.max(np.abs(img - sharp.render(q0[None], 3))) > 30  # it does blur
    # a still arm: the blurred frame is the sharp one
    still = np.repeat(q0[None], 4, axis=0)
    np.testing.assert_array_equal(blurred.render(still, 3), sharp.render(q0[None], 3))
    with pytest.raises(VmjError, match="expected 4 joint row"):
        blurred.render(q0[None], 3)
    with pytest.raises(VmjError, match=r"^row 2: joint 4 = 3.5 rad is outside its limits"):
        blurred.render(np.vstack([still[:2], [0.0, 0.6, 0.0, 3.5], still[3]]), 3)


def test_lighting_scales_and_shifts_the_image(scene: Scene) -> None:
    from vmj.sim.world import lighting_gain_offset

    world = World(lighting=0.3, seed=1)
    q = np.asarray(scene.nominal)[None]
    img = PlanarRenderer(scene, world).render(q, 40).astype(np.float64)
    clean = PlanarRenderer(scene, World()).render(q, 40).astype(np.float64)
    gain, offset = lighting_gain_offset(world, 40.0)
    want = np.clip(np.rint(clean * gain + offset), 0, 255)
    assert np.max(np.abs(img - want)) <= 1.0


@pytest.mark.parametrize("occluder", ["bar", "box"])
def test_the_occluder_hides_exactly_the_markers_it_covers(scene: Scene, occluder: str) -> None:
    world = World(occluder=occluder, occluder_speed=6.0)
    r = PlanarRenderer(scene, world)
    shape = OCCLUDERS[occluder]
    assert shape is not None
    q = np.asarray(scene.nominal)
    s_all, _ = geometric_features(scene, q[None])
    uv = s_all[0].reshape(-1, 2)
    hidden_any = np.zeros(8, dtype=bool)
    for frame in range(0, 130, 3):  # the bar crosses the board
        img = r.render(q[None], frame)
        s, vis = r.truth(q, frame)
        poly = occluder_polygon(world, 640, 480, float(frame))
        assert poly is not None
        # a centre within 1 px of the occluder's edge is neither here nor there
        clear = np.all(np.abs(uv[:, :1] - poly[None, [0, 1], 0]) > 1, axis=1)
        clear &= np.all(np.abs(uv[:, 1:] - poly[None, [0, 2], 1]) > 1, axis=1)
        px = img[np.rint(uv[:, 1]).astype(int), np.rint(uv[:, 0]).astype(int)]
        # a hidden marker's centre shows the occluder; a visible one its dot
        assert np.all(px[~vis & clear] == shape.gray)
        assert np.all(px[vis & clear] < 60)
        assert np.all(s.reshape(-1, 2)[~vis] == 0.0)
        hidden_any |= ~vis
    # the bar (the image's full height) covers every marker at some frame, the box (a
    # quarter of its height, rows 180-300) the markers within those rows
    rows = (uv[:, 1] >= 180) & (uv[:, 1] <= 300)
    sure = (np.abs(uv[:, 1] - 180) > 1e-6) & (np.abs(uv[:, 1] - 300) > 1e-6)  # not on an edge
    assert 0 < rows[sure].sum() < sure.sum()
    want = np.ones(8, dtype=bool) if occluder == "bar" else rows
    np.testing.assert_array_equal(hidden_any[sure], want[sure])


def test_targets_are_the_markers_then_the_distractors(scene: Scene) -> None:
    r = PlanarRenderer(scene, World(distractors=5, seed=3))
    q = _poses(scene, 1, seed=9)[0]
    t = r.targets(q, 0)
    s, _ = r.truth(q, 0)
    assert t.shape == (13, 2)
    np.testing.assert_allclose(t[:8], s.reshape(-1, 2), atol=1e-9)
    gaps = np.linalg.norm(t[8:, None] - t[None, :8], axis=-1)
    assert gaps.min() > 1.5 * 40  # 1.6 marker sides on the board, about 40 px each
    img = r.render(q[None], 0)
    for u, v in t[8:]:  # a dark dot at every distractor too
        if 0 <= u < 640 and 0 <= v < 480:
            assert img[round(v), round(u)] < 60


def test_distractors_need_ids_the_board_leaves_free(scene: Scene) -> None:
    from dataclasses import replace

    assert scene.markers is not None
    m = scene.markers
    bx, by = np.asarray(m.board_x), np.asarray(m.board_y)
    c0 = m.centres_array[0]
    grid = [c0 + 0.05 * i * bx + 0.05 * j * by for i in range(5) for j in range(4)]
    centres = tuple((float(p[0]), float(p[1]), float(p[2])) for p in grid)
    board = replace(m, centres=centres, ids=tuple(range(20)))
    message = "31 distractors need as many ids the board does not use; DICT_4X4_50 has 30 left"
    with pytest.raises(VmjError, match=f"^{message}$"):
        PlanarRenderer(replace(scene, markers=board), World(distractors=31))


def test_markers_off_the_texture_grid_are_drawn_where_they_are(scene: Scene) -> None:
    from dataclasses import replace

    assert scene.markers is not None
    m = scene.markers
    bx, by = np.asarray(m.board_x), np.asarray(m.board_y)
    # every marker but the first moved by a fraction of a texel (0.625 mm) each way
    moved = [c + (0.00013 * k * bx - 0.00021 * k * by) * (k > 0) for k, c in
             enumerate(m.centres_array)]  # fmt: skip
    centres = tuple((float(p[0]), float(p[1]), float(p[2])) for p in moved)
    off = replace(scene, markers=replace(m, centres=centres))
    r = PlanarRenderer(off, World())
    module_px = 800.0 * m.size / 6 / 0.6
    for q in _poses(off, 4, seed=31):
        s, vis = r.truth(q, 0)
        c, darkest = _dot_centroids(r.render(q[None], 0), s, 0.85 * RING_RADIUS_MODULES * module_px)
        assert vis.all() and np.all(darkest < 80)
        assert np.max(np.abs(c - s.reshape(-1, 2))) < 0.3


@pytest.mark.parametrize(
    ("camera", "k1", "wider"), [("hand", 0.0, 0.1), ("world", 0.0, 0.5), ("hand", -0.25, 0.1)]
)
def test_truth_is_the_geometric_source_where_markers_leave_the_view(
    camera: str, k1: float, wider: float
) -> None:
    scene = build_scene(camera=camera, k1=k1)
    r = PlanarRenderer(scene, World(distractors=2))
    lo, hi = scene.region
    q = scene.robot.clip(np.random.default_rng(41).uniform(lo - wider, hi + wider, (60, lo.size)))
    s_geo, vis_geo = geometric_features(scene, q)
    seen = 0
    for k, row in enumerate(q):
        s, vis = r.truth(row, k)
        np.testing.assert_array_equal(vis, vis_geo[k])
        np.testing.assert_allclose(s, s_geo[k], rtol=0, atol=1e-9)
        np.testing.assert_allclose(r.targets(row, k)[:8][vis], s.reshape(-1, 2)[vis], atol=1e-9)
        seen += int(vis.sum())
    assert 0.2 * 60 * 8 < seen < 0.95 * 60 * 8  # markers do leave the view

"""The rendered world's options: one rule per field, the occluder's path, the distractors'
places, the exposure's sub-frame instants, the lighting drift."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest

from vmj.errors import ParameterError, VmjError
from vmj.sim.world import (
    OCCLUDERS,
    WORLD_CONSTRAINTS,
    World,
    distractor_places,
    inside_polygon,
    lighting_gain_offset,
    occluder_polygon,
)


def test_the_default_world_adds_nothing_and_records_every_field() -> None:
    w = World()
    d = w.to_dict()
    assert list(d) == list(WORLD_CONSTRAINTS)
    assert d["distractors"] == 0 and d["occluder"] == "none" and d["exposure_s"] == 0.0
    assert d["noise_gray"] == 0.0 and d["lighting"] == 0.0 and d["draw_arm"] is False
    assert d["fps"] == 60.0
    np.testing.assert_array_equal(w.exposure_offsets(), [0.0])
    assert lighting_gain_offset(w, 123.0) == (1.0, 0.0)
    assert occluder_polygon(w, 640, 480, 10.0) is None


@pytest.mark.parametrize(
    ("field", "value", "rule"),
    [
        ("distractors", -1, "an integer in [0, 32]"),
        ("distractors", 2.0, "an integer in [0, 32]"),
        ("occluder", "hand", "one of none, bar, box"),
        ("occluder_speed", 0.0, "a finite number in (0, 200]"),
        ("exposure_s", -0.01, "a finite number in [0, 1]"),
        ("subframes", 0, "an integer in [1, 32]"),
        ("fps", float("nan"), "a finite number in (0, 1000]"),
        ("noise_gray", 100.0, "a finite number in [0, 64]"),
        ("lighting", 1.0, "a finite number in [0, 0.9]"),
        ("draw_arm", 1, "True or False"),
        ("seed", -3, "an integer >= 0"),
    ],
)
def test_each_field_has_its_rule(field: str, value: Any, rule: str) -> None:
    with pytest.raises(ParameterError, match=f"^{field} must be {__import__('re').escape(rule)}"):
        World(**{field: value})


def test_an_exposure_longer_than_a_frame_is_refused() -> None:
    World(exposure_s=1 / 30, fps=30.0)  # exactly one frame: allowed
    with pytest.raises(VmjError, match=r"exposure_s = 0.02 s is longer than a frame at 60"):
        World(exposure_s=0.02)


def test_exposure_offsets_are_centred_evenly_spaced_instants() -> None:
    w = World(exposure_s=0.008, subframes=4)
    np.testing.assert_allclose(w.exposure_offsets(), [-0.003, -0.001, 0.001, 0.003], atol=1e-15)
    assert World(exposure_s=0.01, subframes=1).exposure_offsets().tolist() == [0.0]


def test_the_bar_enters_at_the_left_and_moves_at_its_speed() -> None:
    w = World(occluder="bar", occluder_speed=5.0)
    shape = OCCLUDERS["bar"]
    assert shape is not None
    width = shape.width * 640
    p0 = occluder_polygon(w, 640, 480, 0.0)
    assert p0 is not None
    np.testing.assert_allclose(p0[:, 0], [-width, 0, 0, -width], atol=1e-12)
    np.testing.assert_allclose(p0[:, 1], [0, 0, 480, 480], atol=1e-12)
    p = occluder_polygon(w, 640, 480, 10.5)
    assert p is not None
    np.testing.assert_allclose(p - p0, [[52.5, 0]] * 4, atol=1e-12)
    period = (640 + width) / 5.0  # it wraps round: enters again from the left
    p_again = occluder_polygon(w, 640, 480, period + 10.5)
    assert p_again is not None
    np.testing.assert_allclose(p_again, p, atol=1e-9)
    box = occluder_polygon(World(occluder="box"), 640, 480, 0.0)
    assert box is not None
    assert np.ptp(box[:, 1]) == 120.0 and box[:, 1].mean() == 240.0


def test_inside_polygon_agrees_with_opencv() -> None:
    poly = np.array([[10.0, 5.0], [60.0, 20.0], [40.0, 70.0], [0.0, 40.0]])
    pts = np.random.default_rng(1).uniform(-10, 80, (500, 2))
    ours = inside_polygon(pts, poly)
    theirs = [cv2.pointPolygonTest(poly.astype(np.float32), tuple(p), False) >= 0 for p in pts]
    np.testing.assert_array_equal(ours, theirs)
    np.testing.assert_array_equal(ours, inside_polygon(pts, poly[::-1]))


def test_distractors_are_seeded_and_keep_clear_of_markers_and_each_other() -> None:
    board = np.array([[0.0, 0.0], [0.05, 0.0], [0.1, 0.0], [0.0, 0.09], [0.05, 0.09]])
    size = 0.03
    a = distractor_places(World(distractors=6, seed=4), board, size)
    b = distractor_places(World(distractors=6, seed=4), board, size)
    c = distractor_places(World(distractors=6, seed=5), board, size)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (6, 2) and not np.array_equal(a, c)
    every = np.vstack([board, a])
    gaps = np.linalg.norm(every[:, None] - every[None], axis=-1)
    assert gaps[np.triu_indices(len(every), 1)].min() >= 1.6 * size
    # near the board: within its bounding box grown by the smallest marker spacing (5 cm)
    assert np.all(a >= board.min(axis=0) - 0.05) and np.all(a <= board.max(axis=0) + 0.05)
    assert distractor_places(World(), board, size).shape == (0, 2)
    with pytest.raises(VmjError, match="no room for 32 distractors around the board"):
        distractor_places(World(distractors=32), board, size, tries=500)


def test_lighting_drifts_within_its_amplitude_and_is_seeded() -> None:
    w = World(lighting=0.3, seed=2)
    t = np.arange(0, 600, 7.0)
    gains = np.array([lighting_gain_offset(w, float(k))[0] for k in t])
    offsets = np.array([lighting_gain_offset(w, float(k))[1] for k in t])
    assert np.all(np.abs(gains - 1) <= 0.3) and np.ptp(gains) > 0.5  # 10 s: several periods
    assert np.all(np.abs(offsets) <= 12.0) and np.ptp(offsets) > 20
    assert lighting_gain_offset(w, 5.0) == lighting_gain_offset(World(lighting=0.3, seed=2), 5.0)
    assert lighting_gain_offset(w, 5.0) != lighting_gain_offset(World(lighting=0.3, seed=3), 5.0)

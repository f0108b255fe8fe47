"""The trackers on scripted image sequences drawn here (no renderer): each mechanism."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import ParameterError, VmjError
from vmj.sim.follow import Follower
from vmj.sim.labels import LABELS
from vmj.sim.track_checks import JUMP_PATCHES, jumped, reacquire_score
from vmj.sim.trackers import TRACKERS, TrackerOptions

H, W = 200, 320
MODULE = 6  # px per module: a marker is 6 modules (36 px) across


def pattern(seed: int) -> NDArray[np.uint8]:
    """A 6 x 6 module marker: a black border around 4 x 4 random bits (255 white)."""
    bits = np.random.default_rng(seed).integers(0, 2, size=(4, 4)).astype(np.uint8) * 255
    m = np.zeros((6, 6), dtype=np.uint8)
    m[1:5, 1:5] = bits
    return np.kron(m, np.ones((MODULE, MODULE), dtype=np.uint8))


def draw(centres: list[tuple[int, int]], patterns: list[NDArray[np.uint8]]) -> NDArray[np.uint8]:
    """A white frame with each pattern centred (integer px) at its centre (u, v)."""
    img = np.full((H, W), 255, dtype=np.uint8)
    for (u, v), p in zip(centres, patterns, strict=True):
        h = p.shape[0] // 2
        img[v - h : v + h, u - h : u + h] = p
    return img


class Scripted:
    """A world of scripted frames: marker 0 (and any distractors) at given centres."""

    def __init__(self, marker: list[tuple[int, int]], others: list[list[tuple[int, int]]]):
        self.marker = marker
        self.others = others
        self.patterns = [pattern(1)] + [pattern(1) for _ in others]
        self.offsets = np.zeros(1)  # sharp frames: one instant each
        self.fps = 60.0

    def centres(self, frame: int) -> list[tuple[int, int]]:
        return [self.marker[frame]] + [o[frame] for o in self.others]

    def render(self, q: Array, frame: int) -> NDArray[np.uint8]:
        return draw(self.centres(frame), self.patterns)

    def truth(self, q: Array, frame: int) -> tuple[Array, BoolArray]:
        # pixel centres: a pattern spans [u - 18, u + 18): its centre is u - 0.5
        u, v = self.marker[frame]
        return np.array([u - 0.5, v - 0.5]), np.array([True])

    def targets(self, q: Array, frame: int) -> Array:
        return np.array([[u - 0.5, v - 0.5] for u, v in self.centres(frame)])


def follow(tracker: str, world: Scripted, frames: int, **params: object) -> tuple[Array, IntArray]:
    f = Follower(TrackerOptions(tracker=tracker, **params), world, ids=(0,))  # type: ignore[arg-type]
    out = f.follow(np.zeros((frames, 1)))
    return out.s, out.labels[:, 0]


SLOW = [(100 + 2 * k, 100 + k) for k in range(6)]


@pytest.mark.parametrize("tracker", ["dot", "template", "klt"])
def test_slow_motion_is_followed_to_a_tenth_of_a_pixel(tracker: str) -> None:
    s, labels = follow(tracker, Scripted(SLOW, []), len(SLOW))
    truth = np.array([[u - 0.5, v - 0.5] for u, v in SLOW])
    assert np.abs(s - truth).max() < 0.1
    assert (labels == LABELS["ok"].code).all()


def test_template_jumps_to_a_distractor_inside_its_window() -> None:
    # the marker steps 60 px right (out of the 41 px window); a twin appears 8 px away
    marker = [(100, 100), (100, 100), (160, 100), (166, 100)]
    twin = [(250, 40), (250, 40), (108, 100), (114, 100)]
    s, labels = follow("template", Scripted(marker, [twin]), 4)
    np.testing.assert_allclose(s[2], [107.5, 99.5], atol=0.1)
    # a jump stays on the wrong target: the tracker follows the twin
    np.testing.assert_allclose(s[3], [113.5, 99.5], atol=0.1)
    assert labels.tolist() == [0, 0, LABELS["jumped"].code, LABELS["jumped"].code]


def test_a_step_larger_than_the_window_loses_the_template_until_it_comes_back() -> None:
    marker = [(100, 100), (140, 100), (140, 100), (101, 100)]
    s, labels = follow("template", Scripted(marker, []), 4)
    lost = LABELS["lost"].code
    assert labels.tolist() == [0, lost, lost, 0]
    assert (s[1:3] == 0).all()
    # re-acquired at the last position (the declared rule)
    np.testing.assert_allclose(s[3], [100.5, 99.5], atol=0.1)


def test_dot_alone_in_a_wide_window_is_followed_over_a_long_step() -> None:
    s, labels = follow("dot", Scripted([(100, 100), (140, 100)], []), 2, track_window=121)
    np.testing.assert_allclose(s[1], [139.5, 99.5], atol=0.1)
    assert labels.tolist() == [0, 0]


def test_dot_takes_the_blob_nearest_the_prediction() -> None:
    # the marker moves 40 px, still wholly inside the window; a twin blob lands 3 px
    # from the last position: the nearer blob wins, a jump
    marker = [(100, 100), (140, 100)]
    twin = [(250, 40), (100, 103)]
    s, labels = follow("dot", Scripted(marker, [twin]), 2, track_window=121)
    np.testing.assert_allclose(s[1], [99.5, 102.5], atol=0.1)
    assert labels[1] == LABELS["jumped"].code


def test_dot_lost_after_a_step_larger_than_its_window() -> None:
    marker = [(100, 100), (200, 100), (100, 101)]
    s, labels = follow("dot", Scripted(marker, []), 3)
    assert labels.tolist() == [0, LABELS["lost"].code, 0]
    assert (s[1] == 0).all()
    np.testing.assert_allclose(s[2], [99.5, 100.5], atol=0.1)


def test_klt_loses_a_big_step_and_never_reacquires() -> None:
    marker = [(100, 100), (100, 100), (180, 150), (100, 100), (100, 100)]
    _, labels = follow("klt", Scripted(marker, []), 5, track_levels=0)
    lost = LABELS["lost"].code
    assert labels[:2].tolist() == [0, 0]
    assert (labels[2:] == lost).all()


def dotted(seed: int) -> NDArray[np.uint8]:
    """:func:`pattern` with the renderer's fiducial: a black dot in a white ring."""
    p = pattern(seed).copy()
    c = (p.shape[0] - 1) / 2
    yy, xx = np.mgrid[0 : p.shape[0], 0 : p.shape[1]]
    r = np.hypot(xx - c, yy - c)
    p[r <= 0.7 * MODULE] = 255
    p[r <= 0.35 * MODULE] = 0
    return p


class Occluded(Scripted):
    """A still dotted marker at (100, 100) and, in frames ``covered``, a uniform gray-60
    rectangle over its left half and its centre (within every tracker's window)."""

    def __init__(self, frames: int, covered: range) -> None:
        super().__init__([(100, 100)] * frames, [])
        self.patterns = [dotted(1)]
        self.covered = covered

    def render(self, q: Array, frame: int) -> NDArray[np.uint8]:
        img = super().render(q, frame)
        if frame in self.covered:
            img[75:125, 75:101] = 60  # the centre (99.5, 99.5) lies 1.5 px inside
        return img


@pytest.mark.parametrize("tracker", ["dot", "template", "klt"])
def test_an_occluder_over_the_marker_loses_it_in_every_frame_it_covers_it(tracker: str) -> None:
    s, labels = follow(tracker, Occluded(8, range(3, 6)), 8)
    lost = LABELS["lost"].code
    assert (labels[:3] == 0).all()
    assert (labels[3:6] == lost).all() and (s[3:6] == 0).all()
    # after the occluder: dot and template re-acquire at the last position, klt never
    assert (labels[6:] == (lost if tracker == "klt" else 0)).all()
    if tracker != "klt":
        np.testing.assert_allclose(s[6:], [[99.5, 99.5]] * 2, atol=0.1)


def test_detect_is_stateless_and_finds_an_aruco_marker() -> None:
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    tag = cv2.aruco.generateImageMarker(dictionary, 3, 48)
    img = np.full((H, W), 255, dtype=np.uint8)
    img[76:124, 126:174] = tag
    opts = TrackerOptions()
    state = opts.start(img, np.zeros((2, 2)), np.zeros(2, dtype=bool), (3, 4))
    _, uv, found = opts.step(state, img)
    assert found.tolist() == [True, False]
    np.testing.assert_allclose(uv[0], [149.5, 99.5], atol=0.05)
    assert (uv[1] == 0).all()


def test_registry_declares_every_rule() -> None:
    assert next(iter(TRACKERS)) == "detect"
    for kind in TRACKERS.values():
        assert kind.loss and kind.reacquire and kind.help
        assert kind.stateful == (kind.name != "detect")


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"tracker": "sift"}, "tracker"),
        ({"track_window": 2}, "track_window"),
        ({"track_score": 1.5}, "track_score"),
        ({"track_match": "sad"}, "track_match"),
        ({"track_levels": -1}, "track_levels"),
        ({"track_error": 0.0}, "track_error"),
        ({"track_gray": 0}, "track_gray"),
    ],
)
def test_bad_parameters_are_refused_by_name(params: dict[str, object], message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        TrackerOptions(**params).validate()  # type: ignore[arg-type]


def test_a_patch_wider_than_the_window_is_refused() -> None:
    with pytest.raises(VmjError, match=r"track_patch \(41 px\) must be smaller than track_window"):
        TrackerOptions(tracker="template", track_patch=41, track_window=41).validate()


def test_a_colour_frame_is_refused() -> None:
    opts = TrackerOptions(tracker="dot")
    with pytest.raises(VmjError, match="2-D uint8 frames"):
        opts.start(np.zeros((4, 4, 3), np.uint8), np.zeros((1, 2)), np.ones(1, bool), (0,))


def test_the_simulation_page_lists_every_tracker_and_its_rules() -> None:
    import re
    from pathlib import Path

    text = (Path(__file__).parents[2] / "docs" / "simulation.md").read_text()
    rows = re.findall(r"^\| `([a-z]+)` \| (.+?) \| (.+?) \| (.+?) \| (.+?) \|$", text, re.M)
    expected = [
        (k.name, k.help, "—" if not k.stateful else str(k.window), k.loss, k.reacquire)
        for k in TRACKERS.values()
    ]
    assert rows == expected


class TwoDots(Occluded):
    """Two dotted markers 60 px apart on a board moving 4 px a frame to the right, marker 0
    ahead; in frames ``covered`` a gray-60 rectangle moving with marker 0 covers its left
    half and its centre (the truth, as :class:`Occluded`'s, still calls it visible).  Both
    are followed (ids 0, 1)."""

    def __init__(self, frames: int, covered: range) -> None:
        super().__init__(frames, covered)
        self.marker = [(100 + 4 * k, 100) for k in range(frames)]
        self.others = [[(40 + 4 * k, 100) for k in range(frames)]]
        self.patterns = [dotted(1), dotted(1)]

    def render(self, q: Array, frame: int) -> NDArray[np.uint8]:
        img = Scripted.render(self, q, frame)
        if frame in self.covered:
            u = self.marker[frame][0]
            img[75:125, u - 25 : u + 1] = 60
        return img

    def truth(self, q: Array, frame: int) -> tuple[Array, BoolArray]:
        return self.targets(q, frame).ravel(), np.ones(2, dtype=bool)


@pytest.mark.parametrize("tracker", ["dot", "template"])
def test_a_lost_marker_moves_with_those_found_and_never_takes_its_neighbour(tracker: str) -> None:
    # marker 0 is covered in frames 2 .. 9 while the board moves 32 px: by frame 10 its
    # identical neighbour lies 24 px from where marker 0 was lost, inside the window;
    # the lost marker's prediction moved with the neighbour, so it stays lost while
    # covered and is found again where it is once uncovered
    world = TwoDots(12, range(2, 10))
    opts = TrackerOptions(tracker=tracker)
    out = Follower(opts, world, ids=(0, 1)).follow(np.zeros((12, 1)))
    lost = LABELS["lost"].code
    assert out.labels[:, 0].tolist() == [0, 0] + [lost] * 8 + [0, 0]
    assert (out.labels[:, 1] == 0).all()
    truth = np.array([[u - 0.5, 99.5] for u, _ in world.marker])
    np.testing.assert_allclose(out.s[10:, :2], truth[10:], atol=0.1)


class Twin(Occluded):
    """:class:`Occluded`, its occluder wider (the marker's match falls under its
    look-alike's), with a look-alike 30 px to its right: the marker with 15 % of its
    pixels inverted (its best score against the marker's template lies in [0.6, 0.7))."""

    def __init__(self) -> None:
        super().__init__(7, range(3, 6))
        self.others = [[(130, 100)] * 7]
        twin = dotted(1).copy()
        flip = np.random.default_rng(3).random(twin.shape) < 0.15
        twin[flip] = 255 - twin[flip]
        self.patterns = [dotted(1), twin]

    def render(self, q: Array, frame: int) -> NDArray[np.uint8]:
        img = Scripted.render(self, q, frame)
        if frame in self.covered:
            img[75:125, 75:104] = 60  # all but the template's last three columns
        return img


def test_a_template_neither_jumps_beyond_one_side_nor_reacquires_a_weak_match() -> None:
    world = Twin()
    opts = TrackerOptions(tracker="template", track_window=81)
    template = world.render(np.zeros(1), 0)[94:107, 94:107]
    covered = world.render(np.zeros(1), 3)
    # the window's best match in a covered frame: the look-alike, 30 px away, at a score
    # the frame-to-frame test accepts and re-acquisition does not
    score = cv2.matchTemplate(covered[54:147, 54:147], template, cv2.TM_CCOEFF_NORMED)
    y, x = np.unravel_index(int(np.argmax(score)), score.shape)
    assert (54 + int(x) + 6, 54 + int(y) + 6) == (130, 100)
    assert opts.track_score <= score.max() < reacquire_score(opts.track_score) == 0.7
    # frame 3: found a frame ago, still, now 30 px away: beyond the gate (0 + 1.5 x 13 px);
    # frames 4, 5: lost, and the look-alike scores under the re-acquisition's 0.7
    s, labels = follow("template", world, 7, track_window=81)
    lost = LABELS["lost"].code
    assert labels.tolist() == [0, 0, 0, lost, lost, lost, 0]
    assert (s[3:6] == 0).all()
    np.testing.assert_allclose(s[6], [99.5, 99.5], atol=0.1)


def test_the_jump_gate_follows_the_board_not_a_zero_velocity_prediction() -> None:
    """A step of the whole view (the servo's first from rest: every marker 34 px) passes;
    one template 27 px off while the board moves 1 px is refused; with fewer than two
    other followed templates the gate is the last step plus JUMP_PATCHES sides."""
    rng = np.random.default_rng(3)
    last = rng.uniform(100, 500, (8, 2))
    sides, steps, followed = np.full(8, 13.0), np.zeros(8), np.ones(8, dtype=bool)
    assert JUMP_PATCHES * 13.0 < 34.0  # a zero-velocity gate would refuse every marker
    assert not jumped(last, last + np.array([34.0, 0.0]), followed, steps, sides).any()
    hits = last + np.array([1.0, 0.0])
    hits[3] += [19.0, -19.0]
    assert jumped(last, hits, followed, steps, sides).tolist() == [j == 3 for j in range(8)]
    alone = followed & (np.arange(8) < 2)  # one other: its own last step widens the gate
    far = last + np.array([30.0, 0.0])
    assert jumped(last, far, alone, steps, sides).tolist() == [True, True] + [False] * 6
    assert not jumped(last, far, alone, np.full(8, 15.0), sides).any()

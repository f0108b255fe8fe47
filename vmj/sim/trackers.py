"""Trackers with state: grayscale frames in, marker centres out, frame after frame.

A tracker is a pure state machine on arrays (no I/O, no rendering): ``start`` takes
the first frame and the true marker centres there (as a user clicks the markers),
``step`` takes the state and the next frame and returns the new state, the reported
centres ``(L, 2)`` and which markers were found ``(L,)``.  Markers not found are
reported at ``(0, 0)``, the paper's convention for a lost feature; the state keeps
where each marker was last seen (the prediction of the next search: a zero-velocity
motion model, as ViSP's trackers by default).

The registry :data:`TRACKERS` (one :class:`TrackerKind` each) is where names, rules,
CLI choices and documentation come from:

- ``detect``: ArUco detection from scratch in every frame (:mod:`vmj.sim.tracking`);
  no state, never confused (ids are decoded), lost when not decoded.
- ``dot``: a dark blob in a ``track_window`` square around the prediction (as ViSP's
  ``vpDot2``): pixels darker than ``track_gray``, their connected regions (a dot inside
  a white ring inside a marker counts as one), on the first frame the smallest one
  around the true centre, then the region nearest the prediction among those wholly
  inside the window that pass vpDot2's checks against the last dot (size, gray level,
  ellipse), its pixels' centroid.  A lost dot's prediction moves with the median motion
  of the dots found (the board is rigid): the board's dots are identical, and one
  searched for where it was lost finds a neighbour's once the board has moved.
- ``template``: the ``track_patch`` square around each marker on the first frame,
  matched (normalised cross-correlation ``ncc``, or ``ssd`` as one minus the
  normalised squared difference) over a ``track_window`` square around the
  prediction; the best score, refined to sub-pixel by a parabola through its
  neighbours, is accepted when at least ``track_score`` (for a template lost in the
  last frame, ``reacquire_score``: 0.7 for the default 0.6), when no quarter of the
  patch under it has gone flat (an occluder) and, for a template found in the last
  frame, when it lies within ``JUMP_PATCHES`` template sides of its last place moved by
  the median motion of the other templates (a jump is another target).  A lost
  template's prediction moves as a lost dot's.
- ``klt``: pyramidal Lucas-Kanade (``cv2.calcOpticalFlowPyrLK``) of the marker centres
  from the previous frame, ``track_levels`` pyramid levels, a ``track_window`` square;
  a point is kept when LK's status and error, the forward-backward check and Shi and
  Tomasi's monitoring (its window's square against the first frame's, by the
  template's tests) all pass.

The loss tests are those of :mod:`vmj.sim.track_checks`, from the image alone.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.errors import VmjError
from vmj.params import Interval, OneOf, Table, validate
from vmj.sim.scene import ARUCO_DICTIONARY
from vmj.sim.track_checks import (
    MIN_DOT_AREA,
    carried,
    find_dot,
    flat_quarter,
    forward_backward_ok,
    jumped,
    looks_as_first,
    match_template,
    reacquire_score,
)

__all__ = [
    "MATCHES",
    "MIN_DOT_AREA",
    "TRACKERS",
    "TRACKER_CONSTRAINTS",
    "TrackState",
    "TrackerKind",
    "TrackerOptions",
    "tracker_kind",
]

Gray = NDArray[np.uint8]

#: the template scores: normalised cross-correlation, or 1 - normalised SSD
MATCHES = ("ncc", "ssd")
#: LK's stopping rule: at most this many iterations, or a step under this (px)
_LK_ITERATIONS, _LK_EPS = 30, 0.01


@dataclass(frozen=True)
class TrackState:
    """What a tracker carries from frame to frame (arrays only).

    ``last`` ``(L, 2)``: where each marker was last found (the next prediction; a lost
    dot's or template's moves with those found);
    ``alive`` ``(L,)``: the markers still followed (a marker never started, or one
    ``klt`` lost, is not); ``patches`` and ``offsets`` ``(L, 2)``: the templates and
    where the marker's centre lies in each; ``prev``: the previous frame (``klt``);
    ``blobs`` ``(L, 4)``: each dot's last :func:`~vmj.sim.track_checks.blob_features`
    (``dot``; ``nan`` before the first); ``seen`` ``(L,)``: the markers found in the last
    frame (all followed ones on the first); ``steps`` ``(L,)``: how far (px) each template
    was found from the place it was searched around, the last time it was found (0 at
    first).
    """

    last: Array
    alive: BoolArray
    ids: tuple[int, ...]
    patches: tuple[Gray | None, ...] = ()
    offsets: Array = field(default_factory=lambda: np.zeros((0, 2)))
    prev: Gray | None = None
    blobs: Array = field(default_factory=lambda: np.zeros((0, 4)))
    seen: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    steps: Array = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True)
class TrackerOptions:
    """Which tracker and its parameters (rules: :data:`TRACKER_CONSTRAINTS`).

    ``track_window`` (px): the side of the search square (``dot``, ``template``) or
    of LK's integration window (``klt``); ``None``: the tracker's own default.
    """

    tracker: str = "detect"
    track_window: int | None = None
    track_patch: int = 13
    track_score: float = 0.6
    track_match: str = "ncc"
    track_gray: int = 128
    track_levels: int = 3
    track_error: float = 30.0

    def validate(self) -> None:
        validate(self.to_dict(), TRACKER_CONSTRAINTS)
        kind = tracker_kind(self.tracker)
        if kind.name == "template" and self.track_patch >= self.window:
            raise VmjError(
                f"track_patch ({self.track_patch} px) must be smaller than track_window "
                f"({self.window} px): the template is searched for inside the window"
            )

    @property
    def kind(self) -> TrackerKind:
        return tracker_kind(self.tracker)

    @property
    def window(self) -> int:
        """The search window's side (px): ``track_window`` or the tracker's default."""
        return self.kind.window if self.track_window is None else int(self.track_window)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def start(self, gray: Gray, uv: Array, visible: BoolArray, ids: tuple[int, ...]) -> TrackState:
        """The state on the first frame ``gray`` from the true centres ``uv`` ``(L, 2)``."""
        return self.kind.start(
            self, _gray(gray), np.asarray(uv, float), np.asarray(visible, bool), ids
        )

    def step(self, state: TrackState, gray: Gray) -> tuple[TrackState, Array, BoolArray]:
        """The next state, the reported centres ``(L, 2)`` (0 where not found), found ``(L,)``."""
        new, uv, found = self.kind.step(self, state, _gray(gray))
        return new, np.where(found[:, None], uv, 0.0), found


def _gray(gray: Any) -> Gray:
    img = np.asarray(gray)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise VmjError(f"a tracker takes 2-D uint8 frames, got {img.dtype} of shape {img.shape}")
    return img


_Start = Callable[[TrackerOptions, Gray, Array, BoolArray, tuple[int, ...]], TrackState]
_Step = Callable[[TrackerOptions, TrackState, Gray], tuple[TrackState, Array, BoolArray]]


@dataclass(frozen=True)
class TrackerKind:
    """One tracker: its name, what it does, its declared loss and re-acquire rules,
    whether it follows frames in order (``stateful``), its default window (px)."""

    name: str
    help: str
    loss: str
    reacquire: str
    stateful: bool
    window: int
    start: _Start
    step: _Step


def _plain_start(
    opts: TrackerOptions, gray: Gray, uv: Array, visible: BoolArray, ids: tuple[int, ...]
) -> TrackState:
    return TrackState(last=uv.copy(), alive=visible.copy(), ids=tuple(ids))


# -- detect ---------------------------------------------------------------------------
def _detect_step(
    opts: TrackerOptions, state: TrackState, gray: Gray
) -> tuple[TrackState, Array, BoolArray]:
    from vmj.sim.tracking import detect_markers  # OpenCV: the sim extra

    uv, found = detect_markers(gray, state.ids, ARUCO_DICTIONARY)
    return state, uv, found


# -- dot ------------------------------------------------------------------------------
def _each_alive(
    state: TrackState, find: Callable[[int], Array | None]
) -> tuple[TrackState, Array, BoolArray]:
    """``find(j)`` for each followed marker ``j`` (None: not found this frame); the found
    ones become the next prediction, the others keep their last position."""
    L = state.last.shape[0]
    uv = np.zeros((L, 2))
    found = np.zeros(L, dtype=bool)
    for j in np.flatnonzero(state.alive):
        p = find(int(j))
        if p is not None:
            uv[j], found[j] = p, True
    last = np.where(found[:, None], uv, state.last)
    return replace(state, last=last, seen=found), uv, found


def _dot_start(
    opts: TrackerOptions, gray: Gray, uv: Array, visible: BoolArray, ids: tuple[int, ...]
) -> TrackState:
    """Each visible dot's blob on the first frame (the reference of the next frame's)."""
    blobs = np.full((uv.shape[0], 4), np.nan)
    for j in np.flatnonzero(visible):
        hit = find_dot(gray, uv[j], blobs[j], opts.window, opts.track_gray)
        if hit is not None:
            blobs[j] = hit[1]
    return TrackState(
        last=uv.copy(), alive=visible.copy(), ids=tuple(ids), blobs=blobs, seen=visible.copy()
    )


def _dot_step(
    opts: TrackerOptions, state: TrackState, gray: Gray
) -> tuple[TrackState, Array, BoolArray]:
    """Each dot in its window around its prediction; a lost dot's prediction is carried by
    the median motion of the dots found in this frame and the last (the board is one rigid
    pattern: the median flow of its dots)."""
    blobs = state.blobs.copy()

    def find(j: int) -> Array | None:
        hit = find_dot(gray, state.last[j], state.blobs[j], opts.window, opts.track_gray)
        if hit is None:
            return None
        blobs[j] = hit[1]
        return hit[0]

    new, uv, found = _each_alive(state, find)
    last = carried(state.last, state.seen, new.last, uv, found)
    return replace(new, last=last, blobs=blobs), uv, found


# -- template -------------------------------------------------------------------------
def _template_start(
    opts: TrackerOptions, gray: Gray, uv: Array, visible: BoolArray, ids: tuple[int, ...]
) -> TrackState:
    """Cut each visible marker's template (``track_patch`` square at its rounded centre);
    a marker whose template leaves the image is not followed."""
    size = opts.track_patch
    H, W = gray.shape
    patches: list[Gray | None] = []
    offsets = np.zeros_like(uv)
    alive = visible.copy()
    for j, p in enumerate(uv):
        corner = np.floor(p + 0.5).astype(int) - size // 2
        x, y = int(corner[0]), int(corner[1])
        if not alive[j] or x < 0 or y < 0 or x + size > W or y + size > H:
            alive[j] = False
            patches.append(None)
            continue
        patches.append(gray[y : y + size, x : x + size].copy())
        offsets[j] = p - corner
    return TrackState(
        last=uv.copy(),
        alive=alive,
        ids=tuple(ids),
        patches=tuple(patches),
        offsets=offsets,
        seen=alive.copy(),
        steps=np.zeros(uv.shape[0]),
    )


def _template_step(
    opts: TrackerOptions, state: TrackState, gray: Gray
) -> tuple[TrackState, Array, BoolArray]:
    """Each template in its window: one found in the last frame within ``JUMP_PATCHES``
    sides of its last place moved with the others (:func:`~vmj.sim.track_checks.jumped`);
    a lost one by ``reacquire_score``, around its last place moved with the templates
    found (:func:`~vmj.sim.track_checks.carried`)."""
    L = state.last.shape[0]
    hits, cand = np.zeros((L, 2)), np.zeros(L, dtype=bool)
    for j in np.flatnonzero(state.alive):
        patch = state.patches[j]
        assert patch is not None
        corner = state.last[j] - state.offsets[j]
        hit = match_template(gray, patch, corner, opts.window, opts.track_match)
        least = opts.track_score if state.seen[j] else reacquire_score(opts.track_score)
        if hit is not None and hit[1] >= least and not flat_quarter(hit[2], patch):
            hits[j], cand[j] = hit[0] + state.offsets[j], True
    sides = np.array([0.0 if p is None else p.shape[0] for p in state.patches])
    refused = jumped(state.last, hits, cand & state.seen, state.steps, sides)
    steps = np.where(cand & ~refused, np.hypot(*(hits - state.last).T), state.steps)
    new, uv, found = _each_alive(state, lambda j: hits[j] if cand[j] and not refused[j] else None)
    last = carried(state.last, state.seen, new.last, uv, found)
    return replace(new, last=last, steps=steps), uv, found


# -- klt ------------------------------------------------------------------------------
def _klt_start(
    opts: TrackerOptions, gray: Gray, uv: Array, visible: BoolArray, ids: tuple[int, ...]
) -> TrackState:
    """The points, and the square of LK's window around each on the first frame (its
    appearance, which the point's later windows are compared with; ``track_patch`` is
    the template tracker's)."""
    own = replace(opts, track_patch=opts.window)
    return replace(_template_start(own, gray, uv, visible, ids), prev=gray.copy())


def _lk(opts: TrackerOptions, frm: Gray, to: Gray, pts: Array) -> tuple[Array, BoolArray, Array]:
    """Pyramidal LK of ``pts`` ``(K, 2)`` from frame ``frm`` to ``to``: the points, the
    status, the error (OpenCV's mean absolute difference per pixel of the window)."""
    import cv2  # the sim extra, imported where a frame is tracked

    w = opts.window
    nxt, status, err = cv2.calcOpticalFlowPyrLK(
        frm,
        to,
        pts.astype(np.float32).reshape(-1, 1, 2),
        None,
        winSize=(w, w),
        maxLevel=opts.track_levels,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, _LK_ITERATIONS, _LK_EPS),
    )
    ok: BoolArray = status.ravel() == 1
    return nxt.reshape(-1, 2).astype(np.float64), ok, np.asarray(err, np.float64).ravel()


def _klt_step(
    opts: TrackerOptions, state: TrackState, gray: Gray
) -> tuple[TrackState, Array, BoolArray]:
    L = state.last.shape[0]
    uv = np.zeros((L, 2))
    found = np.zeros(L, dtype=bool)
    idx = np.flatnonzero(state.alive)
    assert state.prev is not None
    if idx.size:
        p, status, err = _lk(opts, state.prev, gray, state.last[idx])
        back, back_status, _ = _lk(opts, gray, state.prev, p)
        H, W = gray.shape
        inside = (p[:, 0] >= 0) & (p[:, 1] >= 0) & (p[:, 0] <= W - 1) & (p[:, 1] <= H - 1)
        ok = status & (err <= opts.track_error) & inside
        ok &= forward_backward_ok(state.last[idx], back, back_status)
        for k, j in enumerate(idx):
            ok[k] = ok[k] and looks_as_first(
                gray, state.patches[j], p[k], opts.track_match, opts.track_score
            )
        uv[idx[ok]] = p[ok]
        found[idx[ok]] = True
    alive = state.alive & found
    last = np.where(found[:, None], uv, state.last)
    return replace(state, last=last, alive=alive, prev=gray.copy()), uv, found


#: the trackers, by name (``detect`` first: the default)
TRACKERS: dict[str, TrackerKind] = {
    k.name: k
    for k in (
        TrackerKind(
            "detect",
            "ArUco detection from scratch in every frame (no state)",
            "a marker not decoded in the frame",
            "every frame (nothing is carried over)",
            False,
            0,
            _plain_start,
            _detect_step,
        ),
        TrackerKind(
            "dot",
            "the dark blob nearest the prediction in a window (as ViSP's vpDot2)",
            "no blob darker than track_gray of at least MIN_DOT_AREA px^2 wholly inside the "
            "window whose area, mean gray and ellipse axes agree with the last dot's "
            "(vpDot2's checks, DOT_PRECISION)",
            "a lost dot is searched for in every later frame at its last position, moved by "
            "the median motion of the dots found",
            True,
            61,
            _dot_start,
            _dot_step,
        ),
        TrackerKind(
            "template",
            "the first frame's patch matched (NCC or SSD) in a window around the prediction",
            "the best score in the window under track_score (for a template lost in the last "
            "frame, 1 - REACQUIRE_SLACK (1 - track_score)), a quarter of the patch under it "
            "gone flat (FLAT_RATIO), "
            "a place over JUMP_PATCHES template sides from its last moved with the other "
            "templates, or the window off the image",
            "a lost template is searched for in every later frame at its last position, "
            "moved by the median motion of the templates found",
            True,
            61,
            _template_start,
            _template_step,
        ),
        TrackerKind(
            "klt",
            "pyramidal Lucas-Kanade optical flow of the marker centres (OpenCV)",
            "LK status 0, an LK error over track_error, a forward-backward error over FB_PX, "
            "its patch no longer the first frame's (the template's tests), or off the image",
            "never: a lost point stays lost",
            True,
            21,
            _klt_start,
            _klt_step,
        ),
    )
}


def tracker_kind(name: str) -> TrackerKind:
    try:
        return TRACKERS[name]
    except KeyError:
        raise VmjError(f"unknown tracker {name!r}; known: {', '.join(TRACKERS)}") from None


#: the rules (:mod:`vmj.params`) of :class:`TrackerOptions`, one per field
TRACKER_CONSTRAINTS: Table = {
    "tracker": [OneOf(*TRACKERS)],
    "track_window": [Interval(int, 3, 1001), None],
    "track_patch": [Interval(int, 3, 201)],
    "track_score": [Interval(float, -1, 1)],
    "track_match": [OneOf(*MATCHES)],
    "track_gray": [Interval(int, 1, 255)],
    "track_levels": [Interval(int, 0, 8)],
    "track_error": [Interval(float, 0, None, closed="neither")],
}

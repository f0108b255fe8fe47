"""The trackers' loss tests: from the image alone, is what was found still the feature?

Each stateful tracker of :mod:`vmj.sim.trackers` accepts what it found in a frame only if
it passes the test its real counterpart applies (pure functions: arrays in, answers out;
never the ground truth):

- ``template``: besides the best score against ``track_score``, no quarter of the matched
  patch may have gone flat where the template's quarter is not (:func:`flat_quarter`).  A
  uniform occluder over half the patch leaves the normalised cross-correlation of the
  other half near 0.7: a score threshold that low cannot see it, a quarter can.
- ``template``, besides: a template found in the last frame must be found within
  :data:`JUMP_PATCHES` template sides of its last place moved by the median motion of
  the other templates' matches (:func:`jumped`, a validation gate against the board's
  rigid motion; with fewer than two others, within its last step plus that many sides of
  its last place): when an occluder's edge degrades the match where
  the feature is, the best of the window is elsewhere (a corner of the marker, a
  neighbour) and the feature would jump there.  A lost template is re-acquired only by a
  match closer to a perfect score than the frame-to-frame test asks
  (:func:`reacquire_score`: hysteresis, re-detection is stricter than tracking).
- ``dot``: the checks of ViSP's ``vpDot2`` against the dot found in the last frame
  (:func:`blob_features`, :func:`blob_agrees`): its area, its mean gray level and the
  axes of its ellipse of inertia each within a factor :data:`DOT_PRECISION` (ViSP's
  default size, gray-level and ellipsoid-shape precision) of the last dot's.
- ``klt``: besides LK's status and error, the forward-backward check (Kalal, Mikolajczyk,
  Matas 2010, OpenCV practice): the point tracked back to the previous frame must land
  within :data:`FB_PX` of where it started (:func:`forward_backward_ok`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray

__all__ = [
    "DOT_PRECISION",
    "FB_PX",
    "FLAT_RATIO",
    "JUMP_PATCHES",
    "MIN_DOT_AREA",
    "REACQUIRE_SLACK",
    "blob_agrees",
    "blob_features",
    "carried",
    "find_dot",
    "flat_quarter",
    "forward_backward_ok",
    "jumped",
    "looks_as_first",
    "match_template",
    "reacquire_score",
    "window_box",
]

Gray = NDArray[np.uint8]

#: the smallest area (px^2) of a blob the dot tracker takes for a dot
MIN_DOT_AREA = 9.0
#: a quarter of a matched patch is flat when its gray-level spread is under this fraction
#: of the template quarter's
FLAT_RATIO = 0.2
#: a dot's area, mean gray and ellipse axes must lie within [p, 1/p] of the last dot's
DOT_PRECISION = 0.65
#: a lost template is re-acquired by a match whose shortfall from a perfect score (1) is
#: at most this fraction of the shortfall the frame-to-frame test tolerates
REACQUIRE_SLACK = 0.75
#: a followed template's match may lie at most this many template sides from its last
#: place moved with the other templates (a validation gate on its motion against the
#: board's, :func:`jumped`: a jump to the marker's own corner is about 27 px, 2 sides of
#: 13 px, while the rest of the board moves a pixel)
JUMP_PATCHES = 1.5
#: the largest forward-backward error (px) of a point KLT keeps
FB_PX = 1.0
#: a template quarter with a spread under this many gray levels is flat itself: not tested
_TEXTURE_GRAY = 2.0


def flat_quarter(seen: Gray, patch: Gray, ratio: float = FLAT_RATIO) -> bool:
    """Whether a quarter of ``seen`` (the image under the matched template ``patch``, both
    ``p x p``) is flat where the template's is not.

    The quarters are the four ``p // 2`` squares at the corners, without the centre row
    and column: an occluder whose edge covers the patch's centre covers one of them whole
    (a straight edge: two of them), whatever the side it comes from."""
    import cv2  # the sim extra, imported where a frame is tracked

    size = patch.shape[0]
    q = size // 2
    if q < 2:
        return False
    for y in (0, size - q):
        for x in (0, size - q):
            spread = float(cv2.meanStdDev(patch[y : y + q, x : x + q])[1][0, 0])
            if spread < _TEXTURE_GRAY:
                continue
            if float(cv2.meanStdDev(seen[y : y + q, x : x + q])[1][0, 0]) < ratio * spread:
                return True
    return False


def reacquire_score(track_score: float) -> float:
    """The least score (``ncc``, or ``ssd``'s 1 - normalised SSD) of a match that re-acquires
    a lost template: ``1 - REACQUIRE_SLACK (1 - track_score)`` (0.7 for the default 0.6;
    never above 1)."""
    return 1.0 - REACQUIRE_SLACK * (1.0 - track_score)


def jumped(last: Array, hits: Array, followed: BoolArray, steps: Array, sides: Array) -> BoolArray:
    """The followed templates (``followed`` ``(L,)``, found in the last frame) whose match
    ``hits`` ``(L, 2)`` the validation gate refuses: one farther than :data:`JUMP_PATCHES`
    of its template's ``sides`` from its last place ``last`` moved by the median motion of
    the other followed matches (the board is rigid: a step of the whole view, as the
    servo's first from rest, moves every marker alike; a jump to a marker's corner
    moves one).  With fewer than two others, its own last step ``steps`` widens the gate
    around its last place instead (a zero-velocity prediction)."""
    out = np.zeros(last.shape[0], dtype=bool)
    idx = np.flatnonzero(followed)
    n = idx.size
    moves = hits[idx] - last[idx]
    if n >= 3:  # each one's others: the rows of the (n, n - 1) leave-one-out stacks
        others = np.broadcast_to(moves, (n, n, 2))[~np.eye(n, dtype=bool)]
        off = np.hypot(*(moves - np.median(others.reshape(n, n - 1, 2), axis=1)).T)
        out[idx] = off > JUMP_PATCHES * sides[idx]
    else:
        out[idx] = np.hypot(*moves.T) > steps[idx] + JUMP_PATCHES * sides[idx]
    return out


def carried(prev: Array, seen: BoolArray, last: Array, uv: Array, found: BoolArray) -> Array:
    """``last`` ``(L, 2)`` with the place of each marker not ``found`` moved by the median
    motion ``uv - prev`` of the markers ``found`` now and ``seen`` (found and followed) in
    the last frame: the board is rigid, the median flow of its markers (Kalal et al.'s
    Median Flow); unchanged when no marker was found in both frames."""
    moved = found & seen
    if not moved.any():
        return last
    shift = np.median(uv[moved] - prev[moved], axis=0)
    out: Array = np.where(~found[:, None], last + shift, last)
    return out


def blob_features(region: Gray, contour: NDArray[Any]) -> tuple[Array, Array, Gray]:
    """The pixels inside ``contour`` (in ``region``'s pixels, the outline included) as a
    0/1 mask, their centroid ``(2,)`` and their ``(area px^2, mean gray, major axis px,
    minor axis px)`` (the axes of the ellipse of the same second moments), as vpDot2
    measures a dot: by its pixels."""
    import cv2  # the sim extra, imported where a frame is tracked

    mask = np.zeros(region.shape, dtype=np.uint8)
    cv2.drawContours(mask, [contour], 0, 1, thickness=-1)
    m = cv2.moments(mask, binaryImage=True)
    mean = float(cv2.mean(region, mask=mask)[0])
    a, b, c = m["mu20"] / m["m00"], m["mu11"] / m["m00"], m["mu02"] / m["m00"]
    root = float(np.sqrt(((a - c) / 2) ** 2 + b * b))
    major = 4.0 * np.sqrt(max((a + c) / 2 + root, 0.0))
    minor = 4.0 * np.sqrt(max((a + c) / 2 - root, 0.0))
    centre = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]])
    return centre, np.array([m["m00"], mean, major, minor]), mask


def blob_agrees(found: Array, last: Array, precision: float = DOT_PRECISION) -> bool:
    """Whether a blob's :func:`blob_features` agree with ``last``'s: its area and axes
    each within ``[p, 1/p]`` times the last's, its mean gray within ``(1 - p) 255`` gray
    levels of it (``last`` all ``nan``: nothing to compare with yet, any blob agrees)."""
    if np.isnan(last).all():
        return True
    size = np.r_[found[0], found[2:]] / np.r_[last[0], last[2:]]
    near = abs(found[1] - last[1]) <= (1 - precision) * 255
    return bool(near and np.all((size >= precision) & (size <= 1 / precision)))


def forward_backward_ok(
    start: Array, back: Array, status: BoolArray, px: float = FB_PX
) -> BoolArray:
    """``(K,)``: points whose backward track ``back`` ``(K, 2)`` (with its LK ``status``)
    returns within ``px`` of ``start`` ``(K, 2)``."""
    err = np.hypot(*(np.asarray(back, float) - np.asarray(start, float)).T)
    ok: BoolArray = np.asarray(status, bool) & (err <= px)
    return ok


def window_box(centre: Array, half: int, shape: tuple[int, ...]) -> tuple[int, int, int, int]:
    """The square of half-side ``half`` around ``centre`` clipped to the image:
    ``(x0, y0, x1, y1)``, end exclusive."""
    cx, cy = int(np.floor(centre[0] + 0.5)), int(np.floor(centre[1] + 0.5))
    H, W = shape
    return max(0, cx - half), max(0, cy - half), min(W, cx + half + 1), min(H, cy + half + 1)


def find_dot(
    gray: Gray, centre: Array, last: Array, window: int, threshold: int
) -> tuple[Array, Array] | None:
    """The centroid and :func:`blob_features` of the dot followed: among the regions
    darker than ``threshold`` wholly inside the ``window`` square, the one nearest
    ``centre`` that agrees with ``last`` (:func:`blob_agrees`); on the first frame
    (``last`` all ``nan``) the smallest one around ``centre``."""
    import cv2  # the sim extra, imported where a frame is tracked

    x0, y0, x1, y1 = window_box(centre, window // 2, gray.shape)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return None
    region = gray[y0:y1, x0:x1]
    mask = (region < threshold).astype(np.uint8)
    # two levels: the outer outlines of the dark regions (and of those inside their
    # holes, as a dot in a white ring), then the holes'
    contours, tree = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    first = bool(np.isnan(last).all())
    at = np.floor(centre - (x0, y0) + 0.5).astype(int)
    best: tuple[Array, Array] | None = None
    best_key = np.inf
    w, h = x1 - x0, y1 - y0
    cx, cy = centre[0] - x0, centre[1] - y0
    boxes = [cv2.boundingRect(c) for c in contours]
    # the distance from the prediction to a region's box: no more than to its centroid
    near = [float(np.hypot(max(bx - cx, 0, cx - bx - bw + 1), max(by - cy, 0, cy - by - bh + 1)))
            for bx, by, bw, bh in boxes]  # fmt: skip
    order = range(len(contours)) if first else sorted(range(len(contours)), key=near.__getitem__)
    for k in order:
        c, (bx, by, bw, bh) = contours[k], boxes[k]
        if not first and near[k] >= best_key:
            break  # every region left is farther than the best
        if tree[0][k][3] != -1 or bx == 0 or by == 0 or bx + bw == w or by + bh == h:
            continue  # a hole, or cut by the window: not a whole dot
        if first and not (bx <= at[0] < bx + bw and by <= at[1] < by + bh):
            continue  # cannot hold the centre
        p, features, pixels = blob_features(region, c)
        if features[0] < MIN_DOT_AREA:
            continue
        p += (x0, y0)
        if first:
            inside = 0 <= at[0] < w and 0 <= at[1] < h and pixels[at[1], at[0]] > 0
            key = features[0] if inside else np.inf
        else:
            key = float(np.hypot(*(p - centre)))
        if key < best_key and blob_agrees(features, last):
            best, best_key = (p, features), key
    return best


def _peak(line: Array, i: int) -> float:
    """Sub-pixel offset of the peak at index ``i`` of ``line`` by a parabola through its
    neighbours (0 at an edge or where the three values do not bend down)."""
    if i <= 0 or i >= line.size - 1:
        return 0.0
    a, b, c = float(line[i - 1]), float(line[i]), float(line[i + 1])
    den = a - 2 * b + c
    return 0.0 if den >= 0 else min(0.5, max(-0.5, 0.5 * (a - c) / den))  # floats: no np.clip


def match_template(
    gray: Gray, patch: Gray, corner: Array, window: int, match: str
) -> tuple[Array, float, Gray] | None:
    """The best position (its corner, sub-pixel) of the template ``patch`` in the
    ``window`` square around the one with its corner at ``corner``, its score (``match``:
    ``ncc``, or ``ssd`` as 1 - the normalised SSD) and the image under it (at the whole
    pixel); ``None`` when the window holds no whole patch."""
    import cv2  # the sim extra, imported where a frame is tracked

    size = patch.shape[0]
    half = (window - size) // 2
    x0, y0, x1, y1 = window_box(corner + size // 2, half + size // 2, gray.shape)
    if x1 - x0 < size or y1 - y0 < size:
        return None
    region = gray[y0:y1, x0:x1]
    if match == "ncc":
        score = cv2.matchTemplate(region, patch, cv2.TM_CCOEFF_NORMED)
    else:
        score = 1.0 - cv2.matchTemplate(region, patch, cv2.TM_SQDIFF_NORMED)
    _, best, _, (bx, by) = cv2.minMaxLoc(score)
    dx = _peak(np.asarray(score[by, :], dtype=np.float64), bx)
    dy = _peak(np.asarray(score[:, bx], dtype=np.float64), by)
    seen = region[by : by + size, bx : bx + size]
    return np.array([x0 + bx + dx, y0 + by + dy]), float(best), seen


def looks_as_first(gray: Gray, patch: Gray | None, at: Array, match: str, score_min: float) -> bool:
    """Shi and Tomasi's monitoring of a feature: the square of ``patch``'s size at ``at`` (the
    rounded point) against the first frame's ``patch``, by the template's tests (the
    ``match`` score, ``ncc`` or ``ssd``, at least ``score_min``; no quarter gone flat)."""
    import cv2  # the sim extra, imported where a frame is tracked

    if patch is None:
        return False
    size = patch.shape[0]
    x, y = (np.floor(at + 0.5).astype(int) - size // 2).tolist()
    H, W = gray.shape
    if x < 0 or y < 0 or x + size > W or y + size > H:
        return False
    seen = gray[y : y + size, x : x + size]
    method = cv2.TM_CCOEFF_NORMED if match == "ncc" else cv2.TM_SQDIFF_NORMED
    r = float(cv2.matchTemplate(seen, patch, method)[0, 0])
    score = r if match == "ncc" else 1.0 - r
    return score >= score_min and not flat_quarter(seen, patch)

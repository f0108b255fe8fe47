"""The rendered world's options: what makes a tracker fail, each part switched on alone.

A :class:`World` is plain data (every field in :meth:`World.to_dict`, the provenance):
distractors near the board, an occluder crossing the view (:data:`OCCLUDERS`), motion blur
over an exposure (sub-frame rendering), image noise, a lighting drift, the arm and gripper
drawn.  The default world has none of them: the board alone, sharp, noise-free.
:class:`vmj.sim.planar.PlanarRenderer` draws it; the functions here are the world's
geometry over time (pure: arrays in, arrays out), shared by the renderer and its truth.

Time is counted in frames (``t = frame + offset * fps``): a frame is the instant the
camera's exposure is centred on, and :meth:`World.exposure_offsets` are the sub-frame
instants (seconds, centred on it) at which the joint rows of a blurred frame are taken.

Contract with the trackers (keep the names): ``World``, ``WORLD_CONSTRAINTS``,
``OCCLUDERS``, ``PlanarRenderer.render/truth/targets``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from vmj._types import Array
from vmj.errors import VmjError
from vmj.params import SEED, InstanceOf, Interval, OneOf, Table, validate

__all__ = [
    "OCCLUDERS",
    "WORLD_CONSTRAINTS",
    "OccluderShape",
    "World",
    "check_world",
    "lighting_gain_offset",
    "occluder_polygon",
]


@dataclass(frozen=True)
class OccluderShape:
    """An occluder in the (undistorted) image: a ``width x height`` rectangle (fractions
    of the image's width and height) whose centre row is at ``row`` (a fraction of the
    height), travelling left to right and entering again from the left."""

    width: float
    height: float
    row: float
    gray: int = 60


#: the occluders (``World.occluder``): a full-height bar, a box the size of a quarter of
#: the image's height; "none" has no shape
OCCLUDERS: dict[str, OccluderShape | None] = {
    "none": None,
    "bar": OccluderShape(width=0.08, height=1.0, row=0.5),
    "box": OccluderShape(width=0.1875, height=0.25, row=0.5),
}

#: distractors are markers of unused ids of the board's dictionary (50 ids, 8 on the board)
MAX_DISTRACTORS = 32

#: rules (:mod:`vmj.params`) of a world's fields, one each; the one rule between two of
#: them (an exposure fits in a frame) is :func:`check_world`'s
WORLD_CONSTRAINTS: Table = {
    "distractors": [Interval(int, 0, MAX_DISTRACTORS)],
    "occluder": [OneOf(*OCCLUDERS)],
    "occluder_speed": [Interval(float, 0, 200, closed="right")],  # px per frame
    "exposure_s": [Interval(float, 0, 1)],
    "subframes": [Interval(int, 1, 32)],
    "fps": [Interval(float, 0, 1000, closed="right")],
    "noise_gray": [Interval(float, 0, 64)],
    "lighting": [Interval(float, 0, 0.9)],
    "draw_arm": [InstanceOf(bool)],
    "seed": list(SEED),
}

#: the lighting drift's periods (s): the gain's and the offset's, incommensurate
LIGHTING_PERIODS_S = (2.0, 3.1)
#: the offset's amplitude (gray levels) per unit of ``lighting``
LIGHTING_OFFSET_GRAY = 40.0


@dataclass(frozen=True)
class World:
    """What the planar renderer draws besides the board (nothing by default).

    ``distractors``: markers of unused ids with the board's centre dot, on the board's
    plane around its markers; ``occluder`` (:data:`OCCLUDERS`) crossing the view at
    ``occluder_speed`` px per frame, in front of everything; ``exposure_s > 0``: motion
    blur, the mean of ``subframes`` renders over the exposure (at most one frame period,
    ``1 / fps``); ``noise_gray``: Gaussian image noise (gray levels, standard deviation);
    ``lighting``: the relative amplitude of a slow gain drift (and of an offset drift of
    ``40 lighting`` gray levels); ``draw_arm``: the arm's links and the gripper drawn, and
    hiding what they cover; ``seed``: the distractors' places, the lighting's phases and
    (with the frame number) each frame's noise.
    """

    distractors: int = 0
    occluder: str = "none"
    occluder_speed: float = 4.0
    exposure_s: float = 0.0
    subframes: int = 4
    fps: float = 60.0
    noise_gray: float = 0.0
    lighting: float = 0.0
    draw_arm: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        check_world(self)

    @property
    def blurred(self) -> bool:
        return self.exposure_s > 0

    def exposure_offsets(self) -> Array:
        """Sub-frame instants (s, relative to the frame's): ``(S,)``, centred on 0;
        ``[0.0]`` without blur."""
        if not self.blurred:
            return np.zeros(1)
        S = self.subframes
        return (np.arange(S) + 0.5) / S * self.exposure_s - 0.5 * self.exposure_s

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def check_world(world: World) -> None:
    """Every field by its rule, then the exposure against the frame period."""
    validate(asdict(world), WORLD_CONSTRAINTS)
    if world.exposure_s > 1.0 / world.fps:
        raise VmjError(
            f"exposure_s = {world.exposure_s:g} s is longer than a frame at "
            f"{world.fps:g} frames/s ({1.0 / world.fps:g} s)"
        )


def occluder_polygon(world: World, width: int, height: int, t: float) -> Array | None:
    """The occluder's corners ``(4, 2)`` (undistorted pixels) at time ``t`` (frames), or
    ``None`` for no occluder.  Its left edge starts just outside the image at frame 0."""
    shape = OCCLUDERS[world.occluder]
    if shape is None:
        return None
    w, h = shape.width * width, shape.height * height
    travel = width + w
    left = (world.occluder_speed * t) % travel - w
    top = shape.row * height - h / 2
    return np.array(
        [[left, top], [left + w, top], [left + w, top + h], [left, top + h]], dtype=np.float64
    )


def inside_polygon(points: Array, polygon: Array) -> Array:
    """``(K,)``: which points ``(K, 2)`` lie inside the convex polygon ``(V, 2)`` (its
    vertices in either order; the boundary counts as inside)."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    edge = b - a  # (V, 2)
    rel = points[:, None, :] - a[None, :, :]  # (K, V, 2)
    cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
    return np.asarray(np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1))


def lighting_gain_offset(world: World, t: float) -> tuple[float, float]:
    """The image's gain and offset (gray levels) at time ``t`` (frames): ``(1, 0)``
    without lighting change; slow sines of phases drawn from ``world.seed``."""
    if world.lighting == 0:
        return 1.0, 0.0
    phase = np.random.default_rng([world.seed, 1]).uniform(0, 2 * np.pi, 2)
    seconds = t / world.fps
    pg, po = LIGHTING_PERIODS_S
    gain = 1.0 + world.lighting * np.sin(2 * np.pi * seconds / pg + phase[0])
    offset = LIGHTING_OFFSET_GRAY * world.lighting * np.sin(2 * np.pi * seconds / po + phase[1])
    return float(gain), float(offset)


def distractor_places(world: World, board_xy: Array, size: float, tries: int = 10_000) -> Array:
    """``(D, 2)`` board-plane coordinates (m) of the distractors: drawn from
    ``world.seed`` in the markers' bounding box grown by the smallest marker spacing,
    each at least 1.6 marker sizes from every marker and other distractor (no overlap)."""
    D = world.distractors
    if D == 0:
        return np.zeros((0, 2))
    gaps = np.linalg.norm(board_xy[:, None] - board_xy[None], axis=-1)
    spacing = float(np.min(gaps[gaps > 0])) if board_xy.shape[0] > 1 else 3 * size
    lo, hi = board_xy.min(axis=0) - spacing, board_xy.max(axis=0) + spacing
    rng = np.random.default_rng([world.seed, 0])
    taken = [p for p in board_xy]
    out: list[Array] = []
    for _ in range(tries):
        p = rng.uniform(lo, hi)
        if min(float(np.linalg.norm(p - t)) for t in taken) >= 1.6 * size:
            taken.append(p)
            out.append(p)
            if len(out) == D:
                return np.asarray(out)
    raise VmjError(f"no room for {D} distractors around the board (at most {len(out)})")

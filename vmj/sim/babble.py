"""Babbling: sample the arm over the babbling region and record what the camera sees.

Two sampling modes (and a path, below):

- ``uniform`` (default): i.i.d. uniform samples in the joint box.  The memory's
  density is then the same everywhere, which is what the paper's protocol (1000
  random query points scored against a reference) needs, and no neighbourhood is
  a piece of one straight trajectory (a rank-deficient dQ).
- ``walk``: random-walk episodes (Gaussian steps, reflected at the box), as a real
  arm babbles; rows carry ``episode`` and ``t`` (s, at the camera's 60 Hz).

With ``joint_speed`` (rad/s) the rows are one continuous path instead
(:func:`vmj.sim.path.path_pieces`), one row per frame at ``fps``, with ``t``: what a
tracker with state (``tracker``, :mod:`vmj.sim.trackers`) needs to follow the markers.
A tracker other than ``detect``, or a path, on the image source keeps the truth beside
what is tracked: ``s_true``, ``visible_true`` and the label of each marker
(:mod:`vmj.sim.labels`, threshold ``label_px``).
"""

from __future__ import annotations

from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vmj._types import Array, BoolArray, FeatureSource
from vmj.errors import VmjError
from vmj.params import SEED, Interval, OneOf, Table, check, validate
from vmj.sim.budget import check_in_memory
from vmj.sim.features import exact_jacobian, orthogonal_motion_jacobian
from vmj.sim.follow import (
    DEFAULT_LABEL_PX,
    TRACKING_DEFAULTS,
    WORLD_FIELDS,
    check_following,
    follows,
    tracking_of,
    world_of,
)
from vmj.sim.labels import LABEL_CONSTRAINTS
from vmj.sim.path import PATH_CONSTRAINTS, path_pieces, sample_walk, walk_pieces
from vmj.sim.robot import check_joint_rows
from vmj.sim.scene import CAMERA_HZ, SOURCE_CONSTRAINTS, Scene
from vmj.sim.sources import Features, collection_features
from vmj.sim.trackers import TRACKER_CONSTRAINTS, TrackerOptions
from vmj.sim.world import WORLD_CONSTRAINTS, World

__all__ = [
    "CHUNK_ROWS",
    "COLLECT_CONSTRAINTS",
    "MODES",
    "REFERENCES",
    "REFERENCE_CHUNK_ROWS",
    "CollectOptions",
    "check_in_memory",
    "check_region",
    "collect",
    "collect_chunks",
    "collect_work",
    "sample_uniform",
    "sample_walk",
    "walk_pieces",
]

#: babbling modes: i.i.d. uniform samples, or random-walk episodes
MODES = ("uniform", "walk")
#: reference Jacobians: analytic, or by small orthogonal motions through the source
REFERENCES = ("exact", "orthogonal")
#: rows of a piece of :func:`collect_chunks` (memory holds one piece)
CHUNK_ROWS = 1 << 17
#: rows of one reference-Jacobian computation (it takes some 4 kB a row meanwhile)
REFERENCE_CHUNK_ROWS = 1 << 14

_STEP = Interval(float, 0, None, closed="neither")
#: the rules (:mod:`vmj.params`) of :class:`CollectOptions`, one per field
COLLECT_CONSTRAINTS: Table = {
    "n": [Interval(int, 1, None)],
    "seed": SEED,
    "mode": [OneOf(*MODES)],
    "source": SOURCE_CONSTRAINTS["source"],
    "noise_px": SOURCE_CONSTRAINTS["noise_px"],
    "reference": [OneOf(*REFERENCES), None],
    "reference_step": [_STEP],
    "episode_length": [Interval(int, 1, None)],
    "walk_step": [_STEP],
    "jobs": SOURCE_CONSTRAINTS["jobs"],
    **PATH_CONSTRAINTS,
    **TRACKER_CONSTRAINTS,
    **LABEL_CONSTRAINTS,
    **{k: WORLD_CONSTRAINTS[k] for k in WORLD_FIELDS},
}
#: the default tracker and its parameters, the default world (the board alone)
_TRACKING, _WORLD = TrackerOptions(), World()


@dataclass(frozen=True)
class CollectOptions:
    """What :func:`collect` babbles: ``n`` pairs from ``seed`` (rules: :data:`COLLECT_CONSTRAINTS`).

    ``reference_step`` (rad) is the joint step of the orthogonal motions, ``walk_step``
    the random-walk step's standard deviation as a fraction of the box width, ``jobs``
    the worker processes of the image source; ``joint_speed`` (rad/s, each joint's bound)
    and ``fps`` the continuous path; ``tracker`` and ``track_*`` the tracker
    (:class:`~vmj.sim.trackers.TrackerOptions`), ``label_px`` the labels' threshold (px).
    These last fields are recorded by :meth:`to_dict` only when not at their defaults, so
    a collection without them keeps the provenance (and the sweep keys) of before.
    """

    n: int
    seed: int
    mode: str = "uniform"
    source: str = "geometric"
    noise_px: float = 0.0
    reference: str | None = None
    reference_step: float = 0.005
    episode_length: int = 200
    walk_step: float = 0.02
    jobs: int = 1
    joint_speed: float | None = None
    fps: float = CAMERA_HZ
    tracker: str = _TRACKING.tracker
    track_window: int | None = _TRACKING.track_window
    track_patch: int = _TRACKING.track_patch
    track_score: float = _TRACKING.track_score
    track_match: str = _TRACKING.track_match
    track_gray: int = _TRACKING.track_gray
    track_levels: int = _TRACKING.track_levels
    track_error: float = _TRACKING.track_error
    label_px: float = DEFAULT_LABEL_PX
    distractors: int = _WORLD.distractors
    occluder: str = _WORLD.occluder
    occluder_speed: float = _WORLD.occluder_speed
    exposure_s: float = _WORLD.exposure_s
    subframes: int = _WORLD.subframes
    noise_gray: float = _WORLD.noise_gray
    lighting: float = _WORLD.lighting
    draw_arm: bool = _WORLD.draw_arm

    def validate(self) -> None:
        """Raise :class:`vmj.errors.ParameterError` for the first field breaking its rule,
        :class:`VmjError` for a tracker that cannot follow these rows."""
        validate(self.to_dict(), COLLECT_CONSTRAINTS)
        self.tracking.validate()
        _ = self.world  # the world's own rule (an exposure within a frame)
        # poses given in order are a path too: collect_chunks, which sees them, checks that
        check_following(self.source, self.tracking, self.joint_speed, self.mode, self.jobs, True)

    @property
    def tracking(self) -> TrackerOptions:
        return tracking_of(self)

    @property
    def world(self) -> World:
        """The rendered world (its ``fps`` the path's, its ``seed`` the collection's)."""
        return world_of(self, self.fps, self.seed)

    @property
    def keeps_truth(self) -> bool:
        """The image source followed frame by frame in the rendered world of
        :mod:`vmj.sim.planar`, the truth and labels kept beside: a tracker other than
        ``detect``, a path or a world other than the board alone."""
        return self.source == "image" and (self.joint_speed is not None or follows(self))

    def to_dict(self) -> dict[str, Any]:
        out = {}
        for k, f in self.__dataclass_fields__.items():
            v = getattr(self, k)
            if k not in _RECORDED_IF_SET or v != f.default:
                out[k] = v
        return out


#: the fields :meth:`CollectOptions.to_dict` records only when set
_RECORDED_IF_SET = frozenset(PATH_CONSTRAINTS) | set(TRACKING_DEFAULTS)


def check_region(scene: Scene) -> None:
    lo, hi = scene.region
    robot = scene.robot
    if lo.shape != (robot.n_joints,) or hi.shape != (robot.n_joints,):
        raise VmjError(f"the babbling region needs {robot.n_joints} lower and upper bounds")
    if np.any(lo > hi):
        j = int(np.argmax(lo > hi))
        raise VmjError(
            f"babbling region is empty in joint {j}: lower {lo[j]:.4g} > upper {hi[j]:.4g}"
        )
    outside = (lo < robot.lower_array - 1e-12) | (hi > robot.upper_array + 1e-12)
    if outside.any():
        j = int(np.argmax(outside))
        raise VmjError(
            f"babbling region leaves the joint limits in joint {j}: "
            f"[{lo[j]:.4g}, {hi[j]:.4g}] not inside [{robot.lower[j]}, {robot.upper[j]}]"
        )


def sample_uniform(rng: np.random.Generator, lo: Array, hi: Array, n: int) -> Array:
    return lo + (hi - lo) * rng.random((n, lo.size))


def _skip_noise(rng: np.random.Generator, count: int, noise_px: float) -> np.random.Generator:
    """A copy of ``rng`` moved past ``count`` noise draws (``rng`` itself is untouched)."""
    out = np.random.Generator(type(rng.bit_generator)())
    out.bit_generator.state = rng.bit_generator.state
    block = 1 << 20
    for done in range(0, count, block):
        out.normal(0.0, noise_px, size=min(block, count - done))
    return out


def _reference_source(
    features: Features, rng_ref: np.random.Generator, opts: CollectOptions, shape: tuple[int, int]
) -> Callable[[int], FeatureSource]:
    """Per piece of ``P`` rows, the source :func:`orthogonal_motion_jacobian` calls.

    It is called with ``P`` rows ``q``, then ``P N`` rows ``q + h e_j``, then ``P N``
    rows ``q - h e_j``.  The noise of the three blocks comes from three copies of
    ``rng_ref`` placed where the draws of one call on the whole collection would be,
    so the reference does not depend on the pieces.  ``shape`` is ``(N, M)``.
    """
    (N, n_features), n = shape, opts.n
    gens = [rng_ref]
    if opts.noise_px > 0:
        gens.append(_skip_noise(rng_ref, n * n_features, opts.noise_px))
        gens.append(_skip_noise(gens[1], n * N * n_features, opts.noise_px))
    else:
        gens += [rng_ref, rng_ref]  # no noise: nothing is drawn

    def for_piece(P: int) -> FeatureSource:
        def source(rows: Array) -> tuple[Array, BoolArray]:
            cuts = [(0, P, gens[0]), (P, P + P * N, gens[1]), (P + P * N, P + 2 * P * N, gens[2])]
            parts = [features(rows[a:b], g) for a, b, g in cuts]
            return (
                np.concatenate([p["s"] for p in parts]),
                np.concatenate([p["visible"] for p in parts]),
            )

        return source

    return for_piece


def _joint_rows(
    rng: np.random.Generator, scene: Scene, opts: CollectOptions, chunk: int, at: Array | None
) -> Iterator[tuple[Array, dict[str, Any]]]:
    """Consecutive pieces of the babbled joint rows, with ``episode`` and ``t`` (walk),
    or of the given rows ``at``."""
    lo, hi = scene.region
    if at is not None:
        for a in range(0, at.shape[0], chunk):
            yield at[a : a + chunk], {}
        return
    if opts.joint_speed is not None:
        for q, t in path_pieces(rng, lo, hi, opts.n, opts.joint_speed, opts.fps, chunk):
            yield q, {"t": t}
        return
    if opts.mode == "uniform":
        for a in range(0, opts.n, chunk):
            yield sample_uniform(rng, lo, hi, min(chunk, opts.n - a)), {}
        return
    pieces = walk_pieces(rng, lo, hi, opts.n, opts.episode_length, opts.walk_step, chunk)
    for q, episode, t in pieces:
        yield q, {"episode": episode, "t": t}


def collect_work(opts: CollectOptions, n_joints: int) -> int:
    """The rows :func:`collect` computes features of (the ``progress`` total):
    ``n``, and ``(1 + 2 N) n`` more for the orthogonal reference."""
    return opts.n * (2 + 2 * n_joints) if opts.reference == "orthogonal" else opts.n


def collect_chunks(
    scene: Scene,
    opts: CollectOptions,
    progress: Callable[[int], None] | None = None,
    chunk: int = CHUNK_ROWS,
    at: ArrayLike | None = None,
) -> Generator[dict[str, Any], None, None]:
    """Babble in consecutive pieces of at most ``chunk`` rows (memory holds one piece).

    ``at`` (rows ``(n, N)`` inside the joint limits, ``n = opts.n``): record exactly
    these poses, in this order, instead of sampling the region (mode ``uniform``).

    Each piece has the arrays of :func:`collect` for its rows (``sample`` counts on
    from the previous piece); joined, the pieces are :func:`collect`'s arrays, bit
    for bit, whatever ``chunk``.  ``progress(k)``: ``k`` more rows' features computed
    (:func:`collect_work` in all).  Use it in a ``with contextlib.closing(...)`` block
    (or run it to the end) so the image workers stop when the consumer stops.  The
    error "no marker is visible anywhere" comes after the last piece.
    """
    opts.validate()
    check_region(scene)
    check("chunk", chunk, [Interval(int, 1, None)])
    follow = (opts.tracking, opts.label_px, opts.world) if opts.keeps_truth else None
    poses = None if at is None else _given_poses(scene, opts, at)
    tracking = opts.tracking
    check_following(opts.source, tracking, opts.joint_speed, opts.mode, opts.jobs, at is not None)
    if opts.reference == "orthogonal" and follow is not None:
        raise VmjError(
            "the orthogonal reference moves the arm off the frames followed: the tracker "
            f"{tracking.tracker!r} in the rendered world cannot follow it (use reference 'exact')"
        )
    ss = np.random.SeedSequence(opts.seed)
    rng_sample, rng_noise, rng_ref = (np.random.default_rng(s) for s in ss.spawn(3))
    seen = False
    with collection_features(
        scene, opts.source, opts.noise_px, opts.jobs, opts.n, progress, follow
    ) as features:
        reference = None
        if opts.reference == "orthogonal":
            m = 2 * (scene.markers.n if scene.markers is not None else 0)
            reference = _reference_source(features, rng_ref, opts, (scene.n_joints, m))
        start = 0
        for q, extra in _joint_rows(rng_sample, scene, opts, chunk, poses):
            seen_here = features(q, rng_noise)
            seen = seen or bool(seen_here["visible"].any())
            piece = {
                **extra,
                "q": q,
                **seen_here,
                "sample": np.arange(start, start + q.shape[0], dtype=np.int64),
            }
            if opts.reference is not None:
                piece["J"] = np.concatenate(
                    [
                        exact_jacobian(scene, part)
                        if reference is None
                        else orthogonal_motion_jacobian(
                            reference(part.shape[0]), part, opts.reference_step
                        )
                        for part in np.split(
                            q, range(REFERENCE_CHUNK_ROWS, len(q), REFERENCE_CHUNK_ROWS)
                        )
                    ]
                )
            start += q.shape[0]
            yield piece
    if not seen:
        raise VmjError(
            "no marker is visible at any of the given poses"
            if poses is not None
            else "no marker is visible anywhere in the babbling region; "
            "move the region (nominal, half_width) so the camera sees the board"
        )


def _given_poses(scene: Scene, opts: CollectOptions, at: ArrayLike) -> Array:
    if opts.joint_speed is not None:
        raise VmjError("joint_speed babbles a path of its own; given poses are followed as given")
    if opts.mode != "uniform":
        raise VmjError(f"mode {opts.mode!r} babbles poses of its own; given poses need 'uniform'")
    try:
        q = check_joint_rows(scene.robot, at)
    except VmjError as exc:
        raise VmjError(f"the given poses: {exc}") from None
    if q.shape[0] != opts.n:
        raise VmjError(f"{q.shape[0]} poses given for n = {opts.n} pairs")
    return q


def collect(
    scene: Scene,
    opts: CollectOptions,
    progress: Callable[[int], None] | None = None,
    at: ArrayLike | None = None,
) -> dict[str, Any]:
    """Babble; returns arrays ``q, s, visible, sample`` (+ ``episode, t``, ``J``; with
    :attr:`CollectOptions.keeps_truth` ``s_true, visible_true, labels``).

    Random streams: one :class:`numpy.random.SeedSequence` from ``seed`` spawns
    independent streams for sampling, feature noise and reference noise, so adding
    noise or a reference never moves the samples.  The arrays of every piece of
    :func:`collect_chunks`, joined (for any ``n``, :func:`collect_chunks` bounds the
    memory).
    """
    check_in_memory(opts.n, scene, with_reference=opts.reference is not None)
    pieces = list(collect_chunks(scene, opts, progress, at=at))
    return {key: np.concatenate([p[key] for p in pieces]) for key in pieces[0]}

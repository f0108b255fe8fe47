"""Babbling: sample the arm over the babbling region and record what the camera sees.

Two sampling modes:

- ``uniform`` (default): i.i.d. uniform samples in the joint box.  The memory's
  density is then the same everywhere, which is what the paper's protocol (1000
  random query points scored against a reference) needs, and no neighbourhood is
  a piece of one straight trajectory (a rank-deficient dQ).
- ``walk``: random-walk episodes (Gaussian steps, reflected at the box), as a real
  arm babbles; rows carry ``episode`` and ``t`` (s, at the camera's 60 Hz).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Generator, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vmj._types import Array, BoolArray, FeatureSource, IntArray
from vmj.errors import VmjError
from vmj.params import SEED, Interval, OneOf, Table, check, validate
from vmj.sim.budget import check_in_memory
from vmj.sim.features import exact_jacobian, geometric_features, orthogonal_motion_jacobian
from vmj.sim.robot import check_joint_rows
from vmj.sim.scene import CAMERA_HZ, SOURCE_CONSTRAINTS, Scene
from vmj.sim.urdf_meshes import check_meshes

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
}


@dataclass(frozen=True)
class CollectOptions:
    """What :func:`collect` babbles: ``n`` pairs from ``seed`` (rules: :data:`COLLECT_CONSTRAINTS`).

    ``reference_step`` (rad) is the joint step of the orthogonal motions, ``walk_step``
    the random-walk step's standard deviation as a fraction of the box width, ``jobs``
    the worker processes of the image source.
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

    def validate(self) -> None:
        """Raise :class:`vmj.errors.ParameterError` for the first field breaking its rule."""
        validate(self.to_dict(), COLLECT_CONSTRAINTS)

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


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


def sample_walk(
    rng: np.random.Generator, lo: Array, hi: Array, n: int, episode_length: int, step: float
) -> tuple[Array, IntArray, Array]:
    """Random-walk episodes; ``step`` is the step's standard deviation as a fraction
    of the box width.  Reflection at the box keeps every sample inside it.

    The whole walk at once: the pieces of :func:`walk_pieces`, joined.
    """
    pieces = list(walk_pieces(rng, lo, hi, n, episode_length, step, CHUNK_ROWS))
    return (
        np.concatenate([p[0] for p in pieces]),
        np.concatenate([p[1] for p in pieces]),
        np.concatenate([p[2] for p in pieces]),
    )


def walk_pieces(
    rng: np.random.Generator,
    lo: Array,
    hi: Array,
    n: int,
    episode_length: int,
    step: float,
    chunk: int,
) -> Iterator[tuple[Array, IntArray, Array]]:
    """:func:`sample_walk` in consecutive pieces of at most ``chunk`` rows.

    The draws are those of one walk drawn at once: every episode's start (uniform in
    the box), then every episode's steps (standard normal, episode by episode, step
    by step).  The steps are drawn from a copy of ``rng`` advanced past the starts
    (a uniform draw takes one 64-bit output of the bit generator), so memory holds
    one piece, whatever ``n``.
    """
    check("chunk", chunk, [Interval(int, 1, None)])
    width = hi - lo
    n_episodes = -(-n // episode_length)
    steps_rng = np.random.Generator(type(rng.bit_generator)())
    steps_rng.bit_generator.state = rng.bit_generator.state
    steps_rng.bit_generator.advance(n_episodes * lo.size)  # type: ignore[attr-defined]
    per_piece = max(1, chunk // episode_length)
    span = min(episode_length, chunk)
    for e0 in range(0, n_episodes, per_piece):
        E = min(per_piece, n_episodes - e0)
        x = sample_uniform(rng, lo, hi, E)
        for t0 in range(0, episode_length, span):
            first = e0 * episode_length + t0
            if first >= n:
                break
            T = min(span, episode_length - t0)
            steps = steps_rng.normal(0.0, 1.0, size=(E, T, lo.size)) * step * width
            q = np.empty((E, T, lo.size))
            for t in range(T):
                if t0 + t > 0:
                    x = x + steps[:, t]
                    # reflect into [lo, hi] (a step is much smaller than the box)
                    x = np.where(x < lo, 2 * lo - x, x)
                    x = np.where(x > hi, 2 * hi - x, x)
                    x = np.clip(x, lo, hi)
                q[:, t] = x
            # E > 1 only with whole episodes (T = episode_length): the rows are contiguous
            rows = np.arange(first, min(n, first + E * T), dtype=np.int64)
            yield (
                q.reshape(-1, lo.size)[: rows.size],
                rows // episode_length,
                (rows % episode_length) / CAMERA_HZ,
            )


GEOMETRIC_CHUNK = 32768


def _geometric_parallel(
    scene: Scene,
    q: Array,
    noise_px: float,
    rng: np.random.Generator,
    jobs: int,
    progress: Callable[[int], None] | None,
) -> tuple[Array, BoolArray]:
    """Geometric features in chunks on ``max(jobs, 2)`` threads (numpy releases the GIL).

    The result does not depend on the chunking or the thread count: chunks are
    noise-free and the noise is drawn afterwards for the whole array in one call,
    exactly as :func:`geometric_features` draws it.
    """
    from concurrent.futures import ThreadPoolExecutor

    n = q.shape[0]
    starts = list(range(0, n, GEOMETRIC_CHUNK))

    def run(i: int) -> tuple[Array, BoolArray]:
        out = geometric_features(scene, q[i : i + GEOMETRIC_CHUNK])
        if progress is not None:
            progress(min(GEOMETRIC_CHUNK, n - i))
        return out

    if len(starts) == 1:
        parts = [run(0)]
    else:
        with ThreadPoolExecutor(max_workers=max(jobs, 2)) as pool:
            parts = list(pool.map(run, starts))
    s = np.concatenate([p[0] for p in parts])
    vis = np.concatenate([p[1] for p in parts])
    if noise_px > 0:
        s += rng.normal(0.0, noise_px, size=s.shape)
        s[~np.repeat(vis, 2, axis=1)] = 0.0
    return s, vis


#: features: joint rows and a noise generator in, ``(s, visible)`` out
_Features = Callable[[Array, np.random.Generator], tuple[Array, BoolArray]]


@contextlib.contextmanager
def _features(
    scene: Scene, opts: CollectOptions, progress: Callable[[int], None] | None
) -> Iterator[_Features]:
    """The feature source of ``opts`` for the whole collection (image workers start once).

    Geometric features are chunked on threads; image features come from one
    in-process renderer (``jobs=1``) or one pool of worker processes.
    """
    if opts.source == "geometric":

        def geometric(q: Array, rng: np.random.Generator) -> tuple[Array, BoolArray]:
            return _geometric_parallel(scene, q, opts.noise_px, rng, opts.jobs, progress)

        yield geometric
        return
    check_meshes(scene.robot)  # before PyBullet is imported (it prints a line)
    from vmj.sim.image_source import ImagePool, ImageSource

    renderer: ImagePool | ImageSource
    if opts.jobs > 1 and opts.n > 1:
        renderer = ImagePool(scene, jobs=min(opts.jobs, opts.n))
    else:
        renderer = ImageSource(scene)
    with renderer:

        def image(q: Array, rng: np.random.Generator) -> tuple[Array, BoolArray]:
            return renderer.features(q, opts.noise_px, rng, progress)

        yield image


def _skip_noise(rng: np.random.Generator, count: int, noise_px: float) -> np.random.Generator:
    """A copy of ``rng`` moved past ``count`` noise draws (``rng`` itself is untouched)."""
    out = np.random.Generator(type(rng.bit_generator)())
    out.bit_generator.state = rng.bit_generator.state
    block = 1 << 20
    for done in range(0, count, block):
        out.normal(0.0, noise_px, size=min(block, count - done))
    return out


def _reference_source(
    features: _Features, rng_ref: np.random.Generator, opts: CollectOptions, shape: tuple[int, int]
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
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])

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
    poses = None if at is None else _given_poses(scene, opts, at)
    ss = np.random.SeedSequence(opts.seed)
    rng_sample, rng_noise, rng_ref = (np.random.default_rng(s) for s in ss.spawn(3))
    seen = False
    with _features(scene, opts, progress) as features:
        reference = None
        if opts.reference == "orthogonal":
            m = 2 * (scene.markers.n if scene.markers is not None else 0)
            reference = _reference_source(features, rng_ref, opts, (scene.n_joints, m))
        start = 0
        for q, extra in _joint_rows(rng_sample, scene, opts, chunk, poses):
            s, vis = features(q, rng_noise)
            seen = seen or bool(vis.any())
            piece = {
                **extra,
                "q": q,
                "s": s,
                "visible": vis,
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
    """Babble; returns arrays ``q, s, visible, sample`` (+ ``episode, t``, ``J``).

    Random streams: one :class:`numpy.random.SeedSequence` from ``seed`` spawns
    independent streams for sampling, feature noise and reference noise, so adding
    noise or a reference never moves the samples.  The arrays of every piece of
    :func:`collect_chunks`, joined (for any ``n``, :func:`collect_chunks` bounds the
    memory).
    """
    check_in_memory(opts.n, scene, with_reference=opts.reference is not None)
    pieces = list(collect_chunks(scene, opts, progress, at=at))
    return {key: np.concatenate([p[key] for p in pieces]) for key in pieces[0]}

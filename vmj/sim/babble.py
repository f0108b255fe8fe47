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

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray, FeatureSource, IntArray
from vmj.errors import VmjError
from vmj.params import SEED, Interval, OneOf, Table, check, validate
from vmj.sim.features import exact_jacobian, geometric_features, orthogonal_motion_jacobian
from vmj.sim.scene import CAMERA_HZ, SOURCE_CONSTRAINTS, Scene

__all__ = [
    "COLLECT_CONSTRAINTS",
    "MODES",
    "REFERENCES",
    "CollectOptions",
    "check_region",
    "collect",
    "feature_function",
    "sample_uniform",
    "sample_walk",
]

#: babbling modes: i.i.d. uniform samples, or random-walk episodes
MODES = ("uniform", "walk")
#: reference Jacobians: analytic, or by small orthogonal motions through the source
REFERENCES = ("exact", "orthogonal")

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
    of the box width.  Reflection at the box keeps every sample inside it."""
    width = hi - lo
    n_episodes = -(-n // episode_length)
    q = np.empty((n_episodes, episode_length, lo.size))
    x = sample_uniform(rng, lo, hi, n_episodes)
    steps = rng.normal(0.0, 1.0, size=(n_episodes, episode_length, lo.size)) * step * width
    for t in range(episode_length):
        if t > 0:
            x = x + steps[:, t]
            # reflect into [lo, hi] (a step is much smaller than the box)
            x = np.where(x < lo, 2 * lo - x, x)
            x = np.where(x > hi, 2 * hi - x, x)
            x = np.clip(x, lo, hi)
        q[:, t] = x
    episode = np.repeat(np.arange(n_episodes, dtype=np.int64), episode_length)[:n]
    t_s = np.tile(np.arange(episode_length) / CAMERA_HZ, n_episodes)[:n]
    return q.reshape(-1, lo.size)[:n], episode, t_s


def feature_function(
    scene: Scene,
    source: str,
    noise_px: float,
    rng: np.random.Generator | None,
    jobs: int = 1,
    progress: Callable[[int], None] | None = None,
) -> FeatureSource:
    """``q -> (s, visible)`` for the chosen source."""
    check("source", source, SOURCE_CONSTRAINTS["source"])
    if source == "geometric":

        def geo(q: Array) -> tuple[Array, BoolArray]:
            s, vis = geometric_features(scene, q, noise_px, rng)
            if progress is not None:
                progress(q.shape[0])
            return s, vis

        return geo
    from vmj.sim.image_source import image_features

    def img(q: Array) -> tuple[Array, BoolArray]:
        return image_features(scene, q, jobs=jobs, noise_px=noise_px, rng=rng, progress=progress)

    return img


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


def _collect_source(
    scene: Scene,
    opts: CollectOptions,
    rng: np.random.Generator,
    progress: Callable[[int], None] | None,
) -> FeatureSource:
    """The feature source of ``opts`` (geometric features chunked on threads)."""
    if opts.source != "geometric":
        return feature_function(scene, opts.source, opts.noise_px, rng, opts.jobs, progress)

    def geometric(q: Array) -> tuple[Array, BoolArray]:
        return _geometric_parallel(scene, q, opts.noise_px, rng, opts.jobs, progress)

    return geometric


def collect(
    scene: Scene,
    opts: CollectOptions,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Babble; returns arrays ``q, s, visible, sample`` (+ ``episode, t``, ``J``).

    Random streams: one :class:`numpy.random.SeedSequence` from ``seed`` spawns
    independent streams for sampling, feature noise and reference noise, so adding
    noise or a reference never moves the samples.
    """
    opts.validate()
    check_region(scene)
    ss = np.random.SeedSequence(opts.seed)
    rng_sample, rng_noise, rng_ref = (np.random.default_rng(s) for s in ss.spawn(3))
    lo, hi = scene.region
    out: dict[str, Any] = {}
    if opts.mode == "uniform":
        q = sample_uniform(rng_sample, lo, hi, opts.n)
    else:
        q, out["episode"], out["t"] = sample_walk(
            rng_sample, lo, hi, opts.n, opts.episode_length, opts.walk_step
        )
    s, vis = _collect_source(scene, opts, rng_noise, progress)(q)
    if not vis.any():
        raise VmjError(
            "no marker is visible anywhere in the babbling region; "
            "move the region (nominal, half_width) so the camera sees the board"
        )
    out.update(q=q, s=s, visible=vis, sample=np.arange(opts.n, dtype=np.int64))
    if opts.reference == "exact":
        out["J"] = exact_jacobian(scene, q)
    elif opts.reference == "orthogonal":
        ref_source = _collect_source(scene, opts, rng_ref, None)
        out["J"] = orthogonal_motion_jacobian(ref_source, q, opts.reference_step)
    return out

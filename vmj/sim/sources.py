"""The feature source of one collection (:func:`vmj.sim.babble.collect_chunks`).

Geometric features are chunked on threads; image features come from one in-process
renderer (``jobs=1``) or one pool of worker processes, or, when the truth is kept, from
a tracker following the frames of the rendered world (:mod:`vmj.sim.follow`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene
from vmj.sim.trackers import TrackerOptions
from vmj.sim.urdf_meshes import check_meshes
from vmj.sim.world import World

__all__ = ["GEOMETRIC_CHUNK", "Features", "collection_features"]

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


#: features: joint rows and a noise generator in, ``s``, ``visible`` (and the truth) out
Features = Callable[[Array, np.random.Generator], dict[str, NDArray[Any]]]
#: what a collection that keeps the truth follows with: tracker, labels' threshold, world
Follow = tuple[TrackerOptions, float, World]


@contextlib.contextmanager
def collection_features(
    scene: Scene,
    source: str,
    noise_px: float,
    jobs: int,
    n: int,
    progress: Callable[[int], None] | None,
    follow: Follow | None = None,
) -> Iterator[Features]:
    """The feature source of a collection of ``n`` rows (image workers start once);
    ``follow``: keep the truth, the tracker following the world's frames in order."""
    if source == "geometric":

        def geometric(q: Array, rng: np.random.Generator) -> dict[str, NDArray[Any]]:
            s, vis = _geometric_parallel(scene, q, noise_px, rng, jobs, progress)
            return {"s": s, "visible": vis}

        yield geometric
        return
    if follow is not None:
        from vmj.sim.follow import followed_features

        tracking, label_px, world = follow
        with followed_features(scene, tracking, label_px, noise_px, world) as see:

            def followed(q: Array, rng: np.random.Generator) -> dict[str, NDArray[Any]]:
                return see(q, rng, progress)

            yield followed
        return
    check_meshes(scene.robot)  # before PyBullet is imported (it prints a line)
    from vmj.sim.image_source import ImagePool, ImageSource

    renderer: ImagePool | ImageSource
    renderer = ImagePool(scene, jobs=min(jobs, n)) if jobs > 1 and n > 1 else ImageSource(scene)
    with renderer:

        def image(q: Array, rng: np.random.Generator) -> dict[str, NDArray[Any]]:
            s, vis = renderer.features(q, noise_px, rng, progress)
            return {"s": s, "visible": vis}

        yield image

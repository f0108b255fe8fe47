"""Paths through the babbling box: random-walk episodes and a continuous path.

- :func:`walk_pieces`: random-walk episodes (Gaussian steps, reflected at the box), as a
  real arm babbles (``mode="walk"`` of :mod:`vmj.sim.babble`).
- :func:`path_pieces`: one continuous path for trackers that follow frames (``joint_speed``):
  waypoints drawn uniformly in the box, joined by half-cosine moves (zero velocity at each
  waypoint) timed so that no joint moves faster than ``joint_speed`` rad/s; one row per
  camera frame at ``fps`` frames/s.  Each joint moves at most ``joint_speed / fps`` rad
  from one row to the next.

Both are pure functions of the generator given, and cut in pieces of at most ``chunk``
rows whose joined rows do not depend on ``chunk``.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from vmj._types import Array, IntArray
from vmj.params import Interval, Table, check
from vmj.sim.scene import CAMERA_HZ

__all__ = ["PATH_CONSTRAINTS", "path_pieces", "sample_path", "sample_walk", "walk_pieces"]

#: the rules of the continuous path: each joint's speed bound (rad/s; ``None``: no path),
#: and the camera's frame rate (frames/s)
PATH_CONSTRAINTS: Table = {
    "joint_speed": [Interval(float, 0, None, closed="neither"), None],
    "fps": [Interval(float, 0, None, closed="neither")],
}
#: rows of a piece when the whole path is wanted at once
_WHOLE = 1 << 17


def _uniform(rng: np.random.Generator, lo: Array, hi: Array, n: int) -> Array:
    return lo + (hi - lo) * rng.random((n, lo.size))


def sample_walk(
    rng: np.random.Generator, lo: Array, hi: Array, n: int, episode_length: int, step: float
) -> tuple[Array, IntArray, Array]:
    """Random-walk episodes; ``step`` is the step's standard deviation as a fraction
    of the box width.  Reflection at the box keeps every sample inside it.

    The whole walk at once: the pieces of :func:`walk_pieces`, joined.
    """
    pieces = list(walk_pieces(rng, lo, hi, n, episode_length, step, _WHOLE))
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
        x = _uniform(rng, lo, hi, E)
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


def path_pieces(
    rng: np.random.Generator,
    lo: Array,
    hi: Array,
    n: int,
    joint_speed: float,
    fps: float,
    chunk: int,
) -> Iterator[tuple[Array, Array]]:
    """The continuous path's rows ``q`` and times ``t`` (s) in pieces of at most ``chunk``.

    The first row is a uniform draw in the box; then each move draws its waypoint
    (uniform in the box) and lasts ``F = ceil(fps * pi * max_j |dq_j| / (2 joint_speed))``
    frames (at least one), ``q_k = a + (b - a) (1 - cos(pi k / F)) / 2`` for
    ``k = 1 .. F``: the largest step of a joint between two frames is at most
    ``pi |dq_j| / (2 F) <= joint_speed / fps``.
    """
    check("chunk", chunk, [Interval(int, 1, None)])
    check("joint_speed", joint_speed, PATH_CONSTRAINTS["joint_speed"][:1])
    check("fps", fps, PATH_CONSTRAINTS["fps"])
    a = _uniform(rng, lo, hi, 1)[0]
    pending = [a[None, :]]
    held = 1
    done = 0
    while done < n:
        while held < min(chunk, n - done):
            b = _uniform(rng, lo, hi, 1)[0]
            frames = max(1, int(np.ceil(fps * np.pi * np.max(np.abs(b - a)) / (2 * joint_speed))))
            k = np.arange(1, frames + 1) / frames
            pending.append(a + (b - a) * (0.5 * (1.0 - np.cos(np.pi * k)))[:, None])
            held += frames
            a = b
        rows = np.concatenate(pending)
        size = min(chunk, n - done)
        pending, held = [rows[size:]], rows.shape[0] - size
        yield rows[:size], np.arange(done, done + size) / fps
        done += size


def sample_path(
    rng: np.random.Generator, lo: Array, hi: Array, n: int, joint_speed: float, fps: float
) -> tuple[Array, Array]:
    """The whole continuous path at once: the pieces of :func:`path_pieces`, joined."""
    pieces = list(path_pieces(rng, lo, hi, n, joint_speed, fps, _WHOLE))
    return np.concatenate([p[0] for p in pieces]), np.concatenate([p[1] for p in pieces])

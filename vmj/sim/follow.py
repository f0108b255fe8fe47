"""A tracker followed along a path: render each frame, track it, keep the truth beside.

:class:`Follower` holds a :class:`~vmj.sim.trackers.TrackerOptions`, a world that
renders frames (:class:`Frames`: the image, the true features of the geometric model
at the same pose, the targets a tracker could lock onto) and the tracker's state.
:meth:`Follower.follow` takes joint rows in frame order (consecutive rows are
consecutive frames) and returns what the tracker reported, the truth and the labels
(:func:`vmj.sim.labels.label_markers`).  The tracker starts on the first frame it is
given, from the true centres there (as a user clicks the markers).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.sim.labels import label_markers
from vmj.sim.scene import Scene
from vmj.sim.trackers import TrackerOptions, TrackState

__all__ = ["DEFAULT_LABEL_PX", "Followed", "Follower", "Frames", "SimulationFrames"]

#: the labels' default threshold (px): a report farther from the truth is an outlier
DEFAULT_LABEL_PX = 5.0


class Frames(Protocol):
    """A world the tracker looks at, frame by frame."""

    def render(self, q: Array, frame: int) -> NDArray[np.uint8]: ...

    def truth(self, q: Array, frame: int) -> tuple[Array, BoolArray]: ...

    def targets(self, q: Array, frame: int) -> Array: ...


class SimulationFrames:
    """The PyBullet world of :class:`vmj.sim.render.Simulation`: the truth is the
    geometric model's projection, the targets are the markers alone."""

    def __init__(self, scene: Scene, supersample: int = 1) -> None:
        from vmj.sim.render import Simulation

        self.scene = scene
        self.sim = Simulation(scene, supersample=supersample)

    def render(self, q: Array, frame: int) -> NDArray[np.uint8]:
        return self.sim.render(np.asarray(q, dtype=np.float64))

    def truth(self, q: Array, frame: int) -> tuple[Array, BoolArray]:
        from vmj.sim.features import geometric_features

        s, vis = geometric_features(self.scene, np.asarray(q, dtype=np.float64)[None])
        return s[0], vis[0]

    def targets(self, q: Array, frame: int) -> Array:
        return self.truth(q, frame)[0].reshape(-1, 2)

    def close(self) -> None:
        self.sim.close()


@dataclass(frozen=True)
class Followed:
    """Rows followed: reported features ``s`` ``(P, 2L)`` (0 where not found) and
    ``found`` ``(P, L)``; the truth ``s_true``, ``visible_true``; ``labels`` ``(P, L)``."""

    s: Array
    found: BoolArray
    s_true: Array
    visible_true: BoolArray
    labels: IntArray


class Follower:
    """One tracker following one world's frames, in order (its state carried along)."""

    def __init__(
        self,
        opts: TrackerOptions,
        frames: Frames,
        ids: tuple[int, ...],
        label_px: float = DEFAULT_LABEL_PX,
    ) -> None:
        opts.validate()
        self.opts = opts
        self.frames = frames
        self.ids = tuple(ids)
        self.label_px = float(label_px)
        self.state: TrackState | None = None
        self.frame = 0

    def see(self, q: Array) -> tuple[Array, BoolArray, Array, BoolArray, Array]:
        """One frame at pose ``q`` ``(N,)``: reported ``(s, found)``, truth, targets."""
        gray = self.frames.render(q, self.frame)
        s_true, vis_true = self.frames.truth(q, self.frame)
        targets = self.frames.targets(q, self.frame)
        if self.state is None:
            self.state = self.opts.start(gray, s_true.reshape(-1, 2), vis_true, self.ids)
        self.state, uv, found = self.opts.step(self.state, gray)
        self.frame += 1
        return uv.reshape(-1), found, s_true, vis_true, targets

    def follow(
        self, q: Array, noise_px: float = 0.0, rng: np.random.Generator | None = None
    ) -> Followed:
        """Rows ``q`` ``(P, N)`` as consecutive frames, after those already seen.

        ``noise_px``: Gaussian pixel noise on what is reported, drawn from ``rng`` for
        every coordinate (as the image source draws it) and kept where found; the
        labels are those of the noisy reports.
        """
        rows = [self.see(row) for row in np.atleast_2d(np.asarray(q, dtype=np.float64))]
        s = np.stack([r[0] for r in rows])
        found = np.stack([r[1] for r in rows])
        if noise_px > 0:
            if rng is None:
                raise VmjError("noise_px > 0 needs a random generator")
            s = np.where(np.repeat(found, 2, axis=1), s + rng.normal(0.0, noise_px, s.shape), 0.0)
        s_true = np.stack([r[2] for r in rows])
        vis_true = np.stack([r[3] for r in rows])
        T = max(r[4].shape[0] for r in rows)
        targets = np.full((len(rows), T, 2), np.inf)
        for i, r in enumerate(rows):
            targets[i, : r[4].shape[0]] = r[4]
        labels = label_markers(s, found, s_true, vis_true, self.label_px, targets)
        return Followed(s, found, s_true, vis_true, labels)

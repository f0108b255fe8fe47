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

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.sim.labels import label_markers
from vmj.sim.scene import CAMERA_HZ, Scene
from vmj.sim.trackers import TrackerOptions, TrackState
from vmj.sim.world import WORLD_CONSTRAINTS, World

__all__ = [
    "DEFAULT_LABEL_PX",
    "TRACKING_DEFAULTS",
    "WORLD_FIELDS",
    "Followed",
    "Follower",
    "Frames",
    "SimulationFrames",
    "WorldFrames",
    "check_following",
    "followed_features",
    "follows",
    "tracking_of",
    "world_of",
]

#: the labels' default threshold (px): a report farther from the truth is an outlier
DEFAULT_LABEL_PX = 5.0
#: the world's fields an options dataclass carries (its frame rate and seed are the run's)
WORLD_FIELDS = tuple(k for k in WORLD_CONSTRAINTS if k not in ("fps", "seed"))
#: the tracker's, the labels' and the world's fields of an options dataclass
#: (:class:`vmj.sim.babble.CollectOptions`, the servo's), with their defaults
TRACKING_DEFAULTS: dict[str, Any] = {
    **TrackerOptions().to_dict(),
    "label_px": DEFAULT_LABEL_PX,
    **{k: getattr(World(), k) for k in WORLD_FIELDS},
}


def tracking_of(opts: Any) -> TrackerOptions:
    """The tracker of an options dataclass with the fields of :data:`TRACKING_DEFAULTS`."""
    return TrackerOptions(**{k: getattr(opts, k) for k in TrackerOptions().to_dict()})


def world_of(opts: Any, fps: float, seed: int) -> World:
    """The rendered world of such options (checked: :func:`vmj.sim.world.check_world`)."""
    return World(**{k: getattr(opts, k) for k in WORLD_FIELDS}, fps=fps, seed=seed)


def follows(opts: Any) -> bool:
    """Whether such options ask for more than today's image source: a tracker other than
    ``detect`` or a world other than the board alone."""
    return any(getattr(opts, k) != v for k, v in TRACKING_DEFAULTS.items() if k != "label_px")


def check_following(
    source: str,
    tracking: TrackerOptions,
    joint_speed: float | None,
    mode: str,
    jobs: int,
    given_poses: bool = False,
) -> None:
    """The rules between a tracker, the feature source and the rows it follows.

    A tracker other than ``detect`` tracks rendered frames (``source="image"``); a
    tracker with state follows consecutive frames: a continuous path (``joint_speed``)
    or poses given in order; the path replaces the babbling modes; frames followed in
    order are rendered in one process.
    """
    kind = tracking.kind
    if kind.name != "detect" and source != "image":
        raise VmjError(f"tracker {kind.name!r} tracks rendered frames: it needs source 'image'")
    if joint_speed is not None and mode != "uniform":
        raise VmjError(
            f"joint_speed babbles one continuous path: it replaces mode {mode!r} "
            "(leave mode at 'uniform')"
        )
    if kind.stateful and joint_speed is None and not given_poses:
        raise VmjError(
            f"tracker {kind.name!r} follows the markers from frame to frame: give joint_speed "
            "(a continuous path of consecutive frames) or the poses in order"
        )
    if source == "image" and jobs > 1 and (kind.stateful or joint_speed is not None):
        raise VmjError(
            f"tracker {kind.name!r} on a path follows its frames in order in one process: "
            f"jobs must be 1, not {jobs}"
        )


class Frames(Protocol):
    """A world the tracker looks at, frame by frame: ``render`` takes the joint rows at
    the sub-frame instants ``offsets`` (s, centred on the frame's: ``(S,)``)."""

    @property
    def offsets(self) -> Array: ...

    @property
    def fps(self) -> float: ...

    def render(self, q_exposure: Array, frame: int) -> NDArray[np.uint8]: ...

    def truth(self, q: Array, frame: int) -> tuple[Array, BoolArray]: ...

    def targets(self, q: Array, frame: int) -> Array: ...


class SimulationFrames:
    """The PyBullet world of :class:`vmj.sim.render.Simulation`: the truth is the
    geometric model's projection, the targets are the markers alone."""

    def __init__(self, scene: Scene, supersample: int = 1) -> None:
        from vmj.sim.render import Simulation

        self.scene = scene
        self.sim = Simulation(scene, supersample=supersample)
        self.offsets = np.zeros(1)
        self.fps = CAMERA_HZ

    def render(self, q_exposure: Array, frame: int) -> NDArray[np.uint8]:
        return self.sim.render(np.asarray(q_exposure, dtype=np.float64)[0])

    def truth(self, q: Array, frame: int) -> tuple[Array, BoolArray]:
        from vmj.sim.features import geometric_features

        s, vis = geometric_features(self.scene, np.asarray(q, dtype=np.float64)[None])
        return s[0], vis[0]

    def targets(self, q: Array, frame: int) -> Array:
        return self.truth(q, frame)[0].reshape(-1, 2)

    def close(self) -> None:
        self.sim.close()


class WorldFrames:
    """The rendered world of :class:`vmj.sim.planar.PlanarRenderer` (the board by one
    homography, and what :class:`vmj.sim.world.World` adds: distractors, occluder, blur,
    noise, lighting, the arm): its occlusion-aware truth, its markers and distractors."""

    def __init__(self, scene: Scene, world: World) -> None:
        from vmj.sim.planar import PlanarRenderer

        self.renderer = PlanarRenderer(scene, world)
        self.offsets = world.exposure_offsets()
        self.fps = world.fps
        self._limits = (scene.robot.lower_array, scene.robot.upper_array)

    def render(self, q_exposure: Array, frame: int) -> NDArray[np.uint8]:
        """The frame of the sub-frame rows (held within the joint limits: the motion
        extrapolated over an exposure at a limit stops there)."""
        return self.renderer.render(np.clip(q_exposure, *self._limits), frame)

    def truth(self, q: Array, frame: int) -> tuple[Array, BoolArray]:
        return self.renderer.truth(q, frame)

    def targets(self, q: Array, frame: int) -> Array:
        return self.renderer.targets(q, frame)

    def close(self) -> None:
        pass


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
        self.previous: Array | None = None

    def exposure(self, q: Array) -> Array:
        """The joint rows over the exposure of the frame at ``q``: ``q + v dt`` at each
        sub-frame instant, with ``v`` the joint velocity since the previous frame (none on
        the first frame)."""
        v = np.zeros_like(q) if self.previous is None else (q - self.previous) * self.frames.fps
        return q[None, :] + np.asarray(self.frames.offsets)[:, None] * v[None, :]

    def see(self, q: Array) -> tuple[Array, BoolArray, Array, BoolArray, Array]:
        """One frame at pose ``q`` ``(N,)``: reported ``(s, found)``, truth, targets."""
        gray = self.frames.render(self.exposure(q), self.frame)
        self.previous = np.array(q, dtype=np.float64)
        s_true, vis_true = self.frames.truth(q, self.frame)
        targets = self.frames.targets(q, self.frame)
        if self.state is None:
            self.state = self.opts.start(gray, s_true.reshape(-1, 2), vis_true, self.ids)
        self.state, uv, found = self.opts.step(self.state, gray)
        self.frame += 1
        return uv.reshape(-1), found, s_true, vis_true, targets

    def follow(
        self,
        q: Array,
        noise_px: float = 0.0,
        rng: np.random.Generator | None = None,
        progress: Callable[[int], None] | None = None,
    ) -> Followed:
        """Rows ``q`` ``(P, N)`` as consecutive frames, after those already seen.

        ``noise_px``: Gaussian pixel noise on what is reported, drawn from ``rng`` for
        every coordinate (as the image source draws it) and kept where found; the
        labels are those of the noisy reports.  ``progress(1)`` after each frame.
        """
        rows = []
        for row in np.atleast_2d(np.asarray(q, dtype=np.float64)):
            rows.append(self.see(row))
            if progress is not None:
                progress(1)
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


#: rows (and their noise generator, progress) in, ``s``, ``visible`` and the truth out
FollowFn = Callable[
    [Array, np.random.Generator, Callable[[int], None] | None], dict[str, NDArray[Any]]
]


@contextlib.contextmanager
def followed_features(
    scene: Scene, tracking: TrackerOptions, label_px: float, noise_px: float, world: World
) -> Iterator[FollowFn]:
    """A tracker following the frames of ``world`` for a whole collection: each call
    gives the next rows' reported ``s``, ``visible`` (found), ``s_true``,
    ``visible_true`` and ``labels``."""
    assert scene.markers is not None
    frames = WorldFrames(scene, world)
    try:
        follower = Follower(tracking, frames, scene.markers.ids, label_px)

        def follow(
            q: Array, rng: np.random.Generator, progress: Callable[[int], None] | None
        ) -> dict[str, NDArray[Any]]:
            out = follower.follow(q, noise_px, rng, progress)
            return {
                "s": out.s,
                "visible": out.found,
                "s_true": out.s_true,
                "visible_true": out.visible_true,
                "labels": out.labels,
            }

        yield follow
    finally:
        frames.close()

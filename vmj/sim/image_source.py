"""The image feature source: render the eye-in-hand camera, track the markers.

``image_features(scene, q)`` has the layout and conventions of
:func:`vmj.sim.features.geometric_features`: ``s`` ``(P, 2L)`` ordered
``u0, v0, u1, v1, ...``; ``visible`` ``(P, L)``; lost markers have both coordinates
0; Gaussian pixel noise is drawn from ``rng`` for every coordinate (visible or not)
and kept on visible ones, so the same ``rng`` state gives the same noise draws as
the geometric source.

With ``jobs > 1`` the rows are rendered by worker processes (``spawn`` start method:
PyBullet does not survive ``fork`` reliably), each holding its own
:class:`~vmj.sim.render.Simulation`.  A frame depends only on its joint angles, so the
result is bit-identical whatever the number of jobs or the chunking.

A worker ends when its parent ends, even by ``kill -9`` (Linux: ``PR_SET_PDEATHSIG``,
tied to the thread that started the pool; elsewhere a watchdog thread), ignores
Ctrl-C (the parent stops the pool: on any error or interrupt the busy workers are
terminated at once) and writes nothing on stdout (PyBullet's banner included:
:func:`vmj.sim._quiet.silence_worker`, before PyBullet is imported).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from types import TracebackType
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.errors import VmjError
from vmj.params import check
from vmj.sim._quiet import silence_worker
from vmj.sim.robot import check_joint_rows
from vmj.sim.scene import ARUCO_DICTIONARY, SOURCE_CONSTRAINTS, Scene
from vmj.sim.tracking import detect_markers

if TYPE_CHECKING:
    # imported where used: a worker process silences its stdout before PyBullet loads
    from vmj.sim.render import Simulation

__all__ = ["MAX_CHUNK", "ImagePool", "ImageSource", "Progress", "image_features"]

#: ``progress(n)``: ``n`` more rows are done
Progress = Callable[[int], None]

MAX_CHUNK = 32


def _check_noise(noise_px: float, rng: np.random.Generator | None) -> None:
    check("noise_px", noise_px, SOURCE_CONSTRAINTS["noise_px"])
    if noise_px > 0 and rng is None:
        raise VmjError("noise_px > 0 needs a random generator")


def _track_rows(sim: Simulation, q: Array) -> tuple[Array, BoolArray]:
    """Noise-free marker centres ``(B, L, 2)`` and visibility ``(B, L)`` for rows ``q``."""
    markers = sim.scene.markers
    assert markers is not None
    uv = np.zeros((q.shape[0], markers.n, 2))
    vis = np.zeros((q.shape[0], markers.n), dtype=bool)
    for i, row in enumerate(q):
        uv[i], vis[i] = detect_markers(sim.render(row), markers.ids, ARUCO_DICTIONARY)
    return uv, vis


def _finish(
    uv: Array, vis: BoolArray, noise_px: float, rng: np.random.Generator | None
) -> tuple[Array, BoolArray]:
    _check_noise(noise_px, rng)
    if noise_px > 0:
        assert rng is not None
        uv = uv + rng.normal(0.0, noise_px, size=uv.shape)
    uv = np.where(vis[..., None], uv, 0.0)
    return uv.reshape(uv.shape[0], -1), vis


# -- worker processes ------------------------------------------------------------------
_WORKER_SIM: Simulation | None = None
#: ``prctl`` option: the signal a process gets when its parent dies (Linux)
_PR_SET_PDEATHSIG = 1
#: seconds between two looks at the parent where ``prctl`` is missing
WATCHDOG_PERIOD = 0.5


def _die_with_parent(parent: int) -> None:
    """End this process when process ``parent`` ends.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGKILL)`` (the kernel's word, at once); elsewhere
    a daemon thread that looks at the parent pid every :data:`WATCHDOG_PERIOD` s.
    The parent may already be gone when this runs: then the process ends now.
    """
    armed = False
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            armed = libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) == 0
    if os.getppid() != parent:
        os._exit(1)
    if not armed:

        def watch() -> None:
            while os.getppid() == parent:
                threading.Event().wait(WATCHDOG_PERIOD)
            os._exit(1)

        threading.Thread(target=watch, name="vmj-parent-watchdog", daemon=True).start()


def _init_worker(scene: Scene, supersample: int, parent: int) -> None:
    """A worker's start: tied to its parent, deaf to Ctrl-C (the parent stops the
    pool), stdout silenced (the banner of PyBullet included), then its own world."""
    global _WORKER_SIM
    _die_with_parent(parent)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    silence_worker()
    from vmj.sim.render import Simulation

    _WORKER_SIM = Simulation(scene, supersample=supersample)


def _worker_chunk(q: Array) -> tuple[Array, BoolArray]:
    assert _WORKER_SIM is not None, "worker not initialised"
    return _track_rows(_WORKER_SIM, q)


def _chunks(P: int, jobs: int) -> list[tuple[int, int]]:
    size = max(1, min(MAX_CHUNK, -(-P // (4 * jobs))))
    return [(a, min(P, a + size)) for a in range(0, P, size)]


class ImagePool:
    """Worker processes, each with its own :class:`Simulation` (start-up paid once).

    ``with ImagePool(scene, jobs=2) as pool: s, vis = pool.features(q)``.
    """

    def __init__(self, scene: Scene, jobs: int = 2, supersample: int = 1) -> None:
        check("jobs", jobs, SOURCE_CONSTRAINTS["jobs"])
        self.scene = scene
        self.jobs = int(jobs)
        ctx = multiprocessing.get_context("spawn")
        self._pool: ProcessPoolExecutor | None = ProcessPoolExecutor(
            max_workers=self.jobs,
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(scene, supersample, os.getpid()),
        )

    def warm_up(self) -> None:
        """Start every worker now (process start-up, imports, world loading)."""
        pool = self._executor()
        q = np.asarray(self.scene.nominal, dtype=np.float64)[None]
        for f in [pool.submit(_worker_chunk, q) for _ in range(self.jobs)]:
            f.result()

    def _executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            raise VmjError("the image worker pool is closed")
        return self._pool

    def track(self, q: Array, progress: Progress | None = None) -> tuple[Array, BoolArray]:
        """Noise-free centres ``(P, L, 2)`` and visibility ``(P, L)``; ``progress(n)`` is
        called in this process with the number of rows of each chunk as it finishes."""
        qa = check_joint_rows(self.scene.robot, q)
        assert self.scene.markers is not None
        P, L = qa.shape[0], self.scene.markers.n
        uv = np.zeros((P, L, 2))
        vis = np.zeros((P, L), dtype=bool)
        pool = self._executor()
        pending: dict[Future[tuple[Array, BoolArray]], tuple[int, int]] = {
            pool.submit(_worker_chunk, qa[a:b]): (a, b) for a, b in _chunks(P, self.jobs)
        }
        try:
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in finished:
                    a, b = pending.pop(f)
                    uv[a:b], vis[a:b] = f.result()
                    if progress is not None:
                        progress(b - a)
        except BaseException:
            for f in pending:
                f.cancel()
            raise
        return uv, vis

    def features(
        self,
        q: Array,
        noise_px: float = 0.0,
        rng: np.random.Generator | None = None,
        progress: Progress | None = None,
    ) -> tuple[Array, BoolArray]:
        uv, vis = self.track(q, progress)
        return _finish(uv, vis, noise_px, rng)

    def close(self, *, terminate: bool = False) -> None:
        """Stop the workers: after their current chunk, or at once with ``terminate``
        (an error or an interrupt: nothing more is wanted from them)."""
        if self._pool is None:
            return
        pool, self._pool = self._pool, None
        if terminate:
            # ProcessPoolExecutor has no public way to stop a busy worker (3.14 adds one)
            processes = dict(getattr(pool, "_processes", None) or {})
            for process in processes.values():
                with contextlib.suppress(OSError, AttributeError):
                    process.terminate()
        pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> ImagePool:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(terminate=exc_type is not None)


def image_features(
    scene: Scene,
    q: Array,
    jobs: int = 1,
    noise_px: float = 0.0,
    rng: np.random.Generator | None = None,
    progress: Progress | None = None,
    supersample: int = 1,
) -> tuple[Array, BoolArray]:
    """Tracked features ``(P, 2L)`` and visibility ``(P, L)`` for joint rows ``q`` ``(P, N)``.

    ``jobs > 1`` renders in that many worker processes.  ``progress(n)`` is called
    from this process as each chunk of ``n`` rows finishes (``n`` sums to ``P``: it
    fits ``rich``'s ``advance``).  Rows outside the joint limits raise
    :class:`VmjError`.
    """
    check("jobs", jobs, SOURCE_CONSTRAINTS["jobs"])
    _check_noise(noise_px, rng)
    qa = check_joint_rows(scene.robot, q)
    if jobs == 1 or qa.shape[0] <= 1:
        with ImageSource(scene, supersample=supersample) as src:
            uv, vis = src.track(qa, progress)
    else:
        with ImagePool(scene, jobs=min(jobs, qa.shape[0]), supersample=supersample) as pool:
            uv, vis = pool.track(qa, progress)
    return _finish(uv, vis, noise_px, rng)


class ImageSource:
    """One in-process :class:`Simulation` for per-step use (the servo loop)."""

    def __init__(self, scene: Scene, supersample: int = 1) -> None:
        from vmj.sim.render import Simulation

        self.scene = scene
        self.sim = Simulation(scene, supersample=supersample)

    def track(self, q: Array, progress: Progress | None = None) -> tuple[Array, BoolArray]:
        """Noise-free centres ``(P, L, 2)`` and visibility ``(P, L)``."""
        qa = check_joint_rows(self.scene.robot, q)
        if progress is None:
            return _track_rows(self.sim, qa)
        assert self.scene.markers is not None
        uv = np.zeros((qa.shape[0], self.scene.markers.n, 2))
        vis = np.zeros((qa.shape[0], self.scene.markers.n), dtype=bool)
        for a, b in _chunks(qa.shape[0], 1):
            uv[a:b], vis[a:b] = _track_rows(self.sim, qa[a:b])
            progress(b - a)
        return uv, vis

    def features(
        self,
        q: Array,
        noise_px: float = 0.0,
        rng: np.random.Generator | None = None,
        progress: Progress | None = None,
    ) -> tuple[Array, BoolArray]:
        """Features ``(P, 2L)`` and visibility ``(P, L)`` for ``q`` ``(N,)`` or ``(P, N)``."""
        uv, vis = self.track(q, progress)
        return _finish(uv, vis, noise_px, rng)

    def image(self, q: Array) -> NDArray[np.uint8]:
        """The camera image at ``q`` (for inspection)."""
        return self.sim.render(np.asarray(q, dtype=np.float64))

    def close(self) -> None:
        self.sim.close()

    def __enter__(self) -> ImageSource:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

"""Closed-loop uncalibrated visual servoing with the online visual-motor memory.

The library layer of ``vmj servo`` (no printing, no files): :func:`servo` runs one
closed loop and returns the per-step log (columns ready for :func:`vmj.data.io.write_table`)
and a summary.  See ``docs/servo.md`` for the full definitions; in short:

- Control (eq. 4), once per camera frame (60 Hz): ``dq = -gain pinv(J_hat) (s - s*)``
  over the features visible both now and at the goal, scaled down so that
  ``max|dq_j| <= max_step``, then clipped to the joint limits
  (:func:`vmj.servo.control.control_step`).
- The goal ``s*`` is taught by showing: the arm is put at ``q_goal`` and the feature
  source records what it sees.
- Jacobian sources (:mod:`vmj.servo.sources`): every memory estimator of
  :data:`vmj.estimation.params.METHODS` (memory + K nearest neighbours, the new pair
  appended every step, A.7); ``broyden`` (rank-one secant updates from an initial J
  by orthogonal motions); ``rls`` (recursive least squares with forgetting, same
  initial J); ``analytic`` (the simulator's exact Jacobian).
- Small memories: with fewer than ``N + 1`` pairs the loop first makes ``2N``
  orthogonal probing motions about the start and stores them (with the start) in
  the memory; it then always uses ``k_eff = min(k, P)`` neighbours.
- Outliers (``occlusion:F@T``, ``mistracking:F@T``) corrupt only what the estimator
  sees: at step ``T`` a fraction ``F`` of the memory, and from then on each new
  pair with probability ``F``.  The control error, and the estimator's query pair,
  use the tracked features.
- Endings: ``converged`` (image error below ``threshold_px`` with every goal marker
  visible), ``diverged`` (:func:`vmj.servo.control.is_diverging`), ``lost`` (no
  marker visible that the goal sees: the arm is held), ``max_steps``.

The options are :class:`vmj.servo.options.ServoOptions`, the log a
:class:`vmj.servo.log.RunLog` that grows with the steps run.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray, FeatureSource
from vmj.data.outliers import KINDS, corrupt_rows, visible_from_features
from vmj.errors import VmjError
from vmj.servo.control import DivergenceMonitor, control_step
from vmj.servo.log import RunLog
from vmj.servo.options import OutlierSpec, ServoOptions, parse_outliers
from vmj.servo.poses import start_and_goal
from vmj.servo.sources import JacobianSource, check_memory, make_jacobian_source
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene

# ServoOptions, parse_outliers (vmj.servo.options) and make_jacobian_source
# (vmj.servo.sources) are importable from here too
__all__ = [
    "ServoOptions",
    "ServoResult",
    "make_jacobian_source",
    "parse_outliers",
    "servo",
    "single_threaded_kernels",
]


@dataclass
class ServoResult:
    """The log (one row per step, :meth:`columns`) and the run summary."""

    log: dict[str, NDArray[Any]]
    summary: dict[str, Any]
    start: Array
    goal: Array
    s_goal: Array
    timing: dict[str, float] = field(default_factory=dict)

    @property
    def status(self) -> str:
        return str(self.summary["status"])


@contextlib.contextmanager
def single_threaded_kernels() -> Iterator[None]:
    """Run numba's parallel kernels on one thread inside the block.

    The loop asks for one Jacobian a step (a batch of one query): the parallel IRLS
    kernel's thread team has nothing to share out, and on a busy machine its
    synchronisation cost 8 ms a call against 0.3 ms on one thread (measured).
    """
    try:
        import numba
    except ImportError:  # pragma: no cover - numba is a dependency
        yield
        return
    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)


# --------------------------------------------------------------------------- set-up


def _image_source_features(scene: Scene, stack: contextlib.ExitStack) -> FeatureSource:
    from vmj.sim.image_source import ImageSource

    src = stack.enter_context(ImageSource(scene))

    def feats(q: Array) -> tuple[Array, BoolArray]:
        s, vis = src.features(q)
        return np.asarray(s, dtype=np.float64), np.asarray(vis, dtype=bool)

    return feats


def _feature_source(
    scene: Scene, opts: ServoOptions, features: FeatureSource | None, stack: contextlib.ExitStack
) -> FeatureSource:
    """What the camera and the tracker give: ``features``, the image source or geometry."""
    if features is not None:
        return features
    if opts.source == "image":
        return _image_source_features(scene, stack)

    def geometric(q: Array) -> tuple[Array, BoolArray]:
        return geometric_features(scene, q)

    return geometric


def _observer(raw: FeatureSource, noise_px: float, rng: np.random.Generator) -> FeatureSource:
    """Tracked features of joint rows ``q`` (B, N), with the optional pixel noise."""

    def observe(q: Array) -> tuple[Array, BoolArray]:
        s, vis = raw(np.atleast_2d(q))
        if noise_px > 0:
            noise = rng.normal(0.0, noise_px, size=s.shape)
            s = np.where(np.repeat(vis, 2, axis=1), s + noise, 0.0)
        return s, vis

    return observe


def _teach_goal(
    observe: FeatureSource, q_goal: Array, s_goal: Array | None, N: int, M: int
) -> tuple[Array, BoolArray]:
    """The goal features ``s*`` (shown, unless given) and the markers visible there."""
    if s_goal is None:
        sg, vg = observe(q_goal[None, :])
        s_star, vis_goal = sg[0], vg[0]
    else:
        s_star = np.asarray(s_goal, dtype=np.float64).reshape(-1)
        if s_star.size != M:
            raise VmjError(f"the goal features have {s_star.size} values, the scene {M}")
        vis_goal = visible_from_features(s_star)
    if 2 * int(vis_goal.sum()) < N:
        raise VmjError(
            f"the camera sees only {int(vis_goal.sum())} of {M // 2} markers at the goal; "
            f"at least {-(-N // 2)} are needed to servo {N} joints"
        )
    return s_star, vis_goal


# --------------------------------------------------------------------------- the loop


@dataclass
class _Loop:
    """The state of a running loop; :meth:`run` steps it to its ending."""

    opts: ServoOptions
    source: JacobianSource
    observe: FeatureSource
    rng_outlier: np.random.Generator
    lower: Array
    upper: Array
    q0: Array
    s_goal: Array
    vis_goal: BoolArray
    log: RunLog
    q: Array = field(init=False)
    s: Array = field(init=False)
    vis: BoolArray = field(init=False)
    leg: int = 0
    leg_start_step: int = 0
    leg_steps: list[int] = field(default_factory=list)
    n_corrupted_memory: int = 0
    est_time: float = 0.0
    loop_time: float = 0.0

    def __post_init__(self) -> None:
        o = self.opts
        self.monitor = DivergenceMonitor(o.diverge_window, o.diverge_ratio, o.diverge_margin_px)
        self.pending = sorted(o.outliers, key=lambda spec: spec.start)
        self.active: list[OutlierSpec] = []
        self.rows_goal = np.repeat(self.vis_goal, 2)
        self._put(self.q0.copy())

    def _put(self, q: Array) -> None:
        """The arm is at ``q``: what the camera sees there."""
        self.q = q
        s, vis = self.observe(q[None, :])
        self.s, self.vis = s[0], vis[0]

    def run(self, progress: Callable[[int], None] | None) -> str:
        """Step until an ending; the status."""
        t_loop = time.perf_counter()
        status = "max_steps"
        for step in range(self.opts.steps + 1):
            ending = self._step(step, progress)
            if ending is not None:
                status = ending
                break
        self.loop_time = time.perf_counter() - t_loop
        return status

    def _step(self, step: int, progress: Callable[[int], None] | None) -> str | None:
        """One camera frame: log it, end the run, or send one command."""
        rows = self.rows_goal & np.repeat(self.vis, 2)
        err_vec = self.s[rows] - self.s_goal[rows]
        err = float(np.sqrt(err_vec @ err_vec))
        self.log.append(self.q, self.s, self.vis, self.leg, self.source.memory_size, err)
        if progress is not None:
            progress(1)
        if not rows.any():
            return "lost"
        if err < self.opts.threshold_px and bool(np.all(self.vis[self.vis_goal])):
            return self._goal_reached(step)
        if self.opts.detect_divergence and self.monitor.push(err):
            return "diverged"
        if step == self.opts.steps:
            return "max_steps"
        s_seen, outlier = self._estimator_view(step)
        self._command(rows, err_vec, s_seen, outlier)
        return None

    def _goal_reached(self, step: int) -> str | None:
        """End of a leg: the run converged, or the arm is put back at the start."""
        self.leg_steps.append(step - self.leg_start_step)
        if self.leg + 1 >= self.opts.legs:
            return "converged"
        if step == self.opts.steps:
            return "max_steps"  # legs left but no steps
        # the arm is put back at the start; the memory keeps what it learned
        self.leg += 1
        self.leg_start_step = step + 1
        self._put(self.q0.copy())
        self.source.jump(self.q, self.s)
        self.monitor.reset()
        return None

    def _estimator_view(self, step: int) -> tuple[Array, bool]:
        """The pair as the estimator sees it (maybe corrupted) and whether it was."""
        while self.pending and self.pending[0].start <= step:
            spec = self.pending.pop(0)
            self.n_corrupted_memory += self.source.corrupt_memory(
                spec, self.rng_outlier, self.opts.shift_px
            )
            self.active.append(spec)
        s_seen, outlier = self.s, False
        for spec in self.active:
            if self.rng_outlier.random() < spec.fraction:
                c = corrupt_rows(
                    s_seen[None, :],
                    self.vis[None, :],
                    np.zeros(1, dtype=np.int64),
                    KINDS[spec.kind],
                    self.rng_outlier,
                    self.opts.shift_px,
                )
                s_seen, outlier = c.s[0], True
        return s_seen, outlier

    def _command(self, rows: BoolArray, err_vec: Array, s_seen: Array, outlier: bool) -> None:
        """Estimate J, send eq. (4)'s command, log it and see where the arm went."""
        q, o = self.q, self.opts
        t0 = time.perf_counter()
        est = self.source.step(q, self.s, s_seen)
        self.est_time += time.perf_counter() - t0
        J = np.asarray(est.J, dtype=np.float64)
        res = control_step(q, J[rows], err_vec, o.gain, o.max_step, self.lower, self.upper)
        if not (np.all(res.q_next >= self.lower) and np.all(res.q_next <= self.upper)):
            raise AssertionError("internal error: a command outside the joint limits")
        self.log.command(
            res.q_next - q,
            res.cond,
            est.n_inliers,
            est.iterations,
            est.status,
            outlier=outlier,
            clamped=res.clamped,
            limited=res.limited,
        )
        self._put(res.q_next)


def _result(scene: Scene, loop: _Loop, status: str, q_goal: Array, n_probe: int) -> ServoResult:
    """The log's columns, the summary and the timings of a finished loop."""
    log, source = loop.log, loop.source
    n = len(log)
    p_goal = scene.robot.tool_pose(q_goal[None, :])[0, :3, 3]
    p_now = scene.robot.tool_pose(log.view("q"))[:, :3, 3]
    pos_err = np.linalg.norm(p_now - p_goal[None, :], axis=1)
    err = log.view("image_error_px")
    n_commands = log.n_commands
    summary: dict[str, Any] = {
        "status": status,
        "estimator": source.name,
        "steps": n_commands,
        "legs_completed": len(loop.leg_steps),
        "leg_steps": loop.leg_steps,
        "final_image_error_px": float(err[n - 1]),
        "final_position_error_m": float(pos_err[-1]),
        "initial_image_error_px": float(err[0]),
        "memory_size_start": int(log.view("memory_size")[0]),
        "memory_size_end": int(source.memory_size),
        "probing_frames": int(n_probe),
        "corrupted_memory_rows": int(loop.n_corrupted_memory),
        "corrupted_new_pairs": int(log.view("outlier").sum()),
        "start": [float(x) for x in loop.q0],
        "goal": [float(x) for x in q_goal],
    }
    t = loop.loop_time
    timing = {
        "loop_s": t,
        "estimator_s": loop.est_time,
        "steps_per_s": n / t if t > 0 else float("inf"),
        "estimator_ms_per_step": 1e3 * loop.est_time / max(n_commands, 1),
    }
    return ServoResult(
        log=log.columns(source.name, pos_err),
        summary=summary,
        start=loop.q0,
        goal=q_goal,
        s_goal=loop.s_goal,
        timing=timing,
    )


def servo(
    scene: Scene,
    opts: ServoOptions,
    start: Array | None = None,
    goal: Array | None = None,
    memory: tuple[Array, Array] | None = None,
    *,
    features: FeatureSource | None = None,
    jacobian_source: JacobianSource | None = None,
    s_goal: Array | None = None,
    progress: Callable[[int], None] | None = None,
) -> ServoResult:
    """Run one closed loop; see the module docstring.

    ``start``/``goal`` default to a draw from the babbling region (the ``seed``'s pose
    stream).  ``memory`` is ``(Q (P, N), S (P, M))`` (copied, never modified).
    ``features`` replaces the feature source (``q (B, N) -> (s, visible)``, e.g. to
    inject lost frames), ``jacobian_source`` the estimator, ``s_goal`` the taught goal
    features (the goal pose is then only used for the position error).
    """
    N, M = scene.n_joints, scene.n_features
    opts.validate(N)
    ss = np.random.SeedSequence(opts.seed)
    rng_pose, rng_noise, rng_outlier = (np.random.default_rng(x) for x in ss.spawn(3))
    q0, q_goal = start_and_goal(scene, start, goal, rng_pose, goal_taught=s_goal is None)
    memory = check_memory(memory, N, M)
    source = (
        jacobian_source
        if jacobian_source is not None
        else make_jacobian_source(scene, opts, memory)
    )
    with contextlib.ExitStack() as stack:
        stack.enter_context(single_threaded_kernels())
        observe = _observer(_feature_source(scene, opts, features, stack), opts.noise_px, rng_noise)
        s_star, vis_goal = _teach_goal(observe, q_goal, s_goal, N, M)
        loop = _Loop(
            opts=opts,
            source=source,
            observe=observe,
            rng_outlier=rng_outlier,
            lower=scene.robot.lower_array,
            upper=scene.robot.upper_array,
            q0=q0,
            s_goal=s_star,
            vis_goal=vis_goal,
            log=RunLog(N, M),
        )
        n_probe = source.start(q0, loop.s, lambda rows: observe(rows)[0])
        status = loop.run(progress)
    return _result(scene, loop, status, q_goal, n_probe)

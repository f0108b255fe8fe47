"""One closed loop, frame by frame: see, judge, end or command (the state of a run).

:class:`Stepper` is driven by :func:`vmj.servo.loop.servo`.  Each camera frame:

1. the camera and tracker give the true features; :class:`~vmj.servo.observe.Measurement`
   may corrupt what the controller sees (live measurement outliers);
2. the markers' weights: ``plain`` control weighs 1 every marker seen (eq. 4);
   ``robust`` control weighs them by :func:`vmj.servo.robust.marker_weights`;
3. the control error is ``||W (s_seen - s*)||`` over the goal's markers (the seen
   error for ``plain``); the run converges when it is below the threshold with every
   goal marker seen (``plain``), or with at least half of the goal's markers (and
   no fewer than ``ceil(N / 2)``) of weight 0.5 or more (``robust``: a marker lost
   for good is left out);
   (steps 2 and 3 and the command are :class:`vmj.servo.controller.ControlLaw`, the
   law :class:`~vmj.servo.controller.ServoController` applies in a user's loop);
4. a reset (``reset_at``), the divergence test, the step budget;
5. the estimator's view of the pair (memory outliers on top of what was seen), the
   Jacobian, the command, the arm's motion.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from vmj._types import Array, BoolArray, FeatureSource
from vmj.data.outliers import KINDS, corrupt_rows
from vmj.servo.controller import ControlLaw
from vmj.servo.log import RunLog
from vmj.servo.observe import Measurement
from vmj.servo.options import OutlierSpec, ServoOptions
from vmj.servo.sources import JacobianSource

__all__ = ["Stepper"]


@dataclass
class _Frame:
    """What one frame shows: the seen features and the markers' weights."""

    s_seen: Array
    vis_seen: BoolArray
    measured_outlier: bool
    weights: Array  # (L,), 0 for markers not used
    control_error: float


@dataclass
class Stepper:
    """The state of a running loop; :meth:`run` steps it to its ending."""

    opts: ServoOptions
    source: JacobianSource
    observe: FeatureSource
    measurement: Measurement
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
    control_time: float = 0.0
    loop_time: float = 0.0
    #: the per-joint clamp of one frame (:meth:`vmj.sim.scene.Scene.step_limits`)
    step_limits: Array | None = None

    def __post_init__(self) -> None:
        o = self.opts
        self.law = ControlLaw(
            self.s_goal, self.vis_goal, self.q0.size, o, self.lower, self.upper, self.step_limits
        )
        self.monitor = self.law.monitor
        self.pending = sorted(o.outliers, key=lambda spec: spec.start)
        self.active: list[OutlierSpec] = []
        self.rows_goal = self.law.rows_goal
        self.robust = self.law.robust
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

    # ----------------------------------------------------------------- one frame

    def _frame(self, step: int) -> _Frame:
        """What the controller sees at ``step`` and how it weighs the markers."""
        s_seen, vis_seen, measured = self.measurement.see(step, self.s, self.vis)
        t0 = time.perf_counter()
        w, control_error = self.law.judge(s_seen, vis_seen)
        if self.robust:
            self.control_time += time.perf_counter() - t0
        return _Frame(s_seen, vis_seen, measured, w, control_error)

    def _error(self, s: Array, vis: BoolArray) -> float:
        rows = self.rows_goal & np.repeat(vis, 2)
        e = s[rows] - self.s_goal[rows]
        return float(np.sqrt(e @ e))

    def _converged(self, f: _Frame) -> bool:
        return self.law.converged(f.weights, f.control_error, f.vis_seen)

    def _step(self, step: int, progress: Callable[[int], None] | None) -> str | None:
        """One camera frame: log it, end the run, or send one command."""
        f = self._frame(step)
        seen_error = self._error(f.s_seen, f.vis_seen)
        self.log.append(
            self.q,
            self.s,
            self.vis,
            self.leg,
            self.source.memory_size,
            self._error(self.s, self.vis),
            (f.s_seen, f.vis_seen, seen_error),
            control_error=f.control_error,
            weights=f.weights,
            measurement_outlier=f.measured_outlier,
        )
        if progress is not None:
            progress(1)
        if not np.any(f.vis_seen & self.vis_goal):
            return "lost"
        resetting = self.opts.reset_at > 0 and self.leg == 0
        if self._converged(f):
            if not resetting:
                return self._goal_reached(step)
            if not self.leg_steps:
                self.leg_steps.append(step)  # the first leg reached the goal
        if resetting and step == self.opts.reset_at:
            if not self.leg_steps:
                self.leg_steps.append(-1)  # the first leg did not reach the goal
            self._new_leg(step)
            return None
        if self.opts.detect_divergence and self.monitor.push(f.control_error):
            return "diverged"
        if step == self.opts.steps:
            return "max_steps"
        s_mem, outlier = self._estimator_view(step, f)
        self._command(f, s_mem, outlier)
        return None

    def _goal_reached(self, step: int) -> str | None:
        """End of a leg: the run converged, or the arm is put back at the start."""
        self.leg_steps.append(step - self.leg_start_step)
        if self.leg + 1 >= self.opts.n_legs:
            return "converged"
        if step == self.opts.steps:
            return "max_steps"  # legs left but no steps
        self._new_leg(step)
        return None

    def _new_leg(self, step: int) -> None:
        """The arm is put back at the start; the memory keeps what it learned."""
        self.leg += 1
        self.leg_start_step = step + 1
        self._put(self.q0.copy())
        self.source.jump(self.q, self.s)
        self.monitor.reset()
        self.law.forget()

    def _estimator_view(self, step: int, f: _Frame) -> tuple[Array, bool]:
        """The pair as the estimator stores it (memory outliers on what was seen)."""
        while self.pending and self.pending[0].start <= step:
            spec = self.pending.pop(0)
            self.n_corrupted_memory += self.source.corrupt_memory(
                spec, self.rng_outlier, self.opts.shift_px
            )
            self.active.append(spec)
        s_mem, outlier = f.s_seen, False
        for spec in self.active:
            if self.rng_outlier.random() < spec.fraction:
                c = corrupt_rows(
                    s_mem[None, :],
                    f.vis_seen[None, :],
                    np.zeros(1, dtype=np.int64),
                    KINDS[spec.kind],
                    self.rng_outlier,
                    self.opts.shift_px,
                )
                s_mem, outlier = c.s[0], True
        return s_mem, outlier

    def _command(self, f: _Frame, s_mem: Array, outlier: bool) -> None:
        """Estimate J, send the command, log it and see where the arm went."""
        q = self.q
        t0 = time.perf_counter()
        est = self.source.step(q, f.s_seen, s_mem)
        self.est_time += time.perf_counter() - t0
        J = np.asarray(est.J, dtype=np.float64)
        t0 = time.perf_counter()
        res, changed = self.law.command(q, J, est.rows_ok, f.s_seen, f.vis_seen, f.weights)
        if changed is not None:
            self.log.set_weights(changed)
        self.control_time += time.perf_counter() - t0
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
            damping=res.damping,
            gain=res.gain,
        )
        self._put(res.q_next)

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
   (steps 2, 3 and 5 are :class:`vmj.servo.controller.ServoController`'s ``see`` and
   ``act``, the frame of a user's loop: the loop drives the controller);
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
from vmj.servo._states import Judgement
from vmj.servo.controller import ServoController
from vmj.servo.log import RunLog
from vmj.servo.observe import Measurement
from vmj.servo.options import OutlierSpec, ServoOptions
from vmj.servo.sources import JacobianSource

__all__ = ["Stepper"]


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
    loop_time: float = 0.0
    #: the per-joint clamp of one frame (:meth:`vmj.sim.scene.Scene.step_limits`)
    step_limits: Array | None = None
    #: the arm's joint acceleration limits (rad/s^2; None: none)
    max_acceleration: Array | None = None

    def __post_init__(self) -> None:
        o = self.opts
        self.ctl = ServoController.in_loop(
            o,
            self.source,
            self.s_goal,
            self.vis_goal,
            self.lower,
            self.upper,
            self.log,
            self.step_limits,
            self.max_acceleration,
        )
        self.law = self.ctl.law
        self.pending = sorted(o.outliers, key=lambda spec: spec.start)
        self.active: list[OutlierSpec] = []
        self._put(self.q0.copy())

    @property
    def est_time(self) -> float:
        return self.ctl.timing.estimator_s

    @property
    def control_time(self) -> float:
        return self.ctl.timing.control_s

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

    def _frame(self, step: int) -> Judgement:
        """What the controller sees at ``step`` (maybe a measurement outlier), judged and
        logged beside the truth."""
        s_seen, vis_seen, measured = self.measurement.see(step, self.s, self.vis)
        return self.ctl.see(
            self.q, s_seen, vis_seen, truth=(self.s, self.vis), leg=self.leg, measured=measured
        )

    def _converged(self, f: Judgement) -> bool:
        return f.converged

    def _step(self, step: int, progress: Callable[[int], None] | None) -> str | None:
        """One camera frame: log it, end the run, or send one command."""
        f = self._frame(step)
        if progress is not None:
            progress(1)
        if f.lost:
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
        if self.ctl.diverging(f):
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
        self.law.monitor.reset()
        self.law.forget()
        self.ctl.at_rest()

    def _estimator_view(self, step: int, f: Judgement) -> tuple[Array, bool]:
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

    def _command(self, f: Judgement, s_mem: Array, outlier: bool) -> None:
        """Estimate J, send the command (the controller logs it), see where the arm went."""
        res, _ = self.ctl.act(self.q, f, s_mem, outlier)
        if not ((res.q_next >= self.lower).all() and (res.q_next <= self.upper).all()):
            raise AssertionError("internal error: a command outside the joint limits")
        self._put(res.q_next)

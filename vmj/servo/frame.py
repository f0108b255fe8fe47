"""One frame of the loop, as every loop of vmj runs it: see, judge, act, log.

:class:`FrameLoop` is the core :class:`vmj.servo.controller.ServoController` adds a
user's loop to, and the frame :class:`vmj.servo.stepper.Stepper` (``vmj servo``,
``vmj servo-stats``) drives through :meth:`FrameLoop.in_loop`: :meth:`~FrameLoop.see`
judges a frame (the markers' weights, the control error, lost, converged:
:class:`~vmj.servo.law.ControlLaw`) and starts its log row; :meth:`~FrameLoop.diverging`
is the divergence test; :meth:`~FrameLoop.act` estimates J (the Jacobian source), sends
the command (with the velocity and acceleration limits, if any) and completes the row.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Self

import numpy as np

from vmj._types import Array, BoolArray
from vmj.data.align import lost_markers
from vmj.errors import VmjError
from vmj.servo._states import ControllerStatus, Judgement, States
from vmj.servo.control import StepResult, divergence_armed
from vmj.servo.law import ControlLaw
from vmj.servo.log import RunLog
from vmj.servo.motion import limit_motion
from vmj.servo.options import ServoOptions
from vmj.servo.sources import Estimate, JacobianSource
from vmj.sim.scene import CAMERA_HZ

__all__ = ["FrameLoop", "goal_row"]


@dataclass
class _Timing:
    estimator_s: float = 0.0
    control_s: float = 0.0


class FrameLoop:
    """The state of one loop and its frame (see the module docstring)."""

    def _init(
        self,
        opts: ServoOptions,
        path: Array,
        limits: tuple[Array, Array] | None,
        start: tuple[Array, Array] | None,
    ) -> None:
        self.opts = opts
        self._path = path
        self._path_at = 0
        self._limits = limits
        self._start = start
        self.status = ControllerStatus("exploring", "no frame seen yet")
        self.J: Array | None = None
        self.control_error = float("nan")
        self.weights: Array | None = None
        self.timing = _Timing()
        self._law: ControlLaw | None = None
        self._source: JacobianSource | None = None
        self._log: RunLog | None = None
        self._leg = 0
        self._pairs: tuple[list[Array], list[Array]] = ([], [])
        self._probes: list[Array] = []
        self._v_prev: Array | None = None
        self._vmax: Array | None = None
        self._amax: Array | None = None
        self.dt, self.output = 1.0 / CAMERA_HZ, "increment"
        self._states = States(2.0 * opts.threshold_px, 20, 0.1)

    @classmethod
    def in_loop(
        cls,
        opts: ServoOptions,
        source: JacobianSource,
        s_goal: Array,
        vis_goal: BoolArray,
        lower: Array,
        upper: Array,
        log: RunLog,
        step_limits: Array | None = None,
        max_acceleration: Array | None = None,
    ) -> Self:
        """The frame of ``vmj servo``'s loop: a started ``source``, a taught goal,
        the log it writes (the loop's own :meth:`see` / :meth:`act` sequence), the per-joint
        clamp of a frame (``step_limits``: :meth:`vmj.sim.scene.Scene.step_limits`), the
        arm's acceleration limits (rad/s^2, over the camera's frame period)."""
        ctl = cls.__new__(cls)
        ctl._init(opts, s_goal[None, :], (lower, upper), None)
        ctl._source, ctl._log = source, log
        ctl._amax = max_acceleration
        ctl._law = ControlLaw(s_goal, vis_goal, lower.size, opts, lower, upper, step_limits)
        ctl.status = ControllerStatus("running", "the loop's source is started")
        return ctl

    @property
    def law(self) -> ControlLaw:
        """The control law (built at the first frame)."""
        if self._law is None:
            raise VmjError("the controller has not seen a frame yet")
        return self._law

    def see(
        self,
        q: Array,
        s_seen: Array,
        vis_seen: BoolArray,
        *,
        truth: tuple[Array, BoolArray] | None = None,
        leg: int | None = None,
        measured: bool = False,
    ) -> Judgement:
        """Judge a frame (the markers' weights, the control error, lost, converged) and
        start its log row (``truth``: the true features beside those seen, a simulation's)."""
        law, log = self.law, self._log
        assert log is not None and self._source is not None
        t0 = time.perf_counter()
        w, err = law.judge(s_seen, vis_seen)
        if law.robust:
            self.timing.control_s += time.perf_counter() - t0
        # the plain law's control error is the seen error (the same sum)
        seen_error = law.error(s_seen, vis_seen) if law.robust else err
        s_true, vis_true = (s_seen, vis_seen) if truth is None else truth
        same = s_true is s_seen and vis_true is vis_seen  # nothing corrupted what was seen
        true_error = seen_error if same else law.error(s_true, vis_true)
        log.append(
            q,
            s_true,
            vis_true,
            self._leg if leg is None else leg,
            self._source.memory_size,
            true_error,
            (s_seen, vis_seen, seen_error),
            control_error=err,
            weights=w,
            measurement_outlier=measured,
        )
        self.weights, self.control_error = w, err
        lost = not bool((vis_seen & law.vis_goal).any())
        done = law.converged(w, err, s_seen, vis_seen)
        return Judgement(s_seen, vis_seen, w, err, lost, done)

    def diverging(self, f: Judgement) -> bool:
        """The divergence test on this frame's control error (if ``detect_divergence``,
        from ``diverge_min_memory`` pairs on: :func:`~vmj.servo.control.divergence_armed`)."""
        assert self._source is not None
        o = self.opts
        armed = divergence_armed(self._source.memory_size, o.diverge_min_memory)
        return o.detect_divergence and armed and self.law.monitor.push(f.control_error)

    def act(
        self, q: Array, f: Judgement, s_memory: Array | None = None, outlier: bool = False
    ) -> tuple[StepResult, Estimate]:
        """Estimate J at ``q``, command, complete the frame's log row; the pair enters the
        memory as ``s_memory`` (default: as seen)."""
        law, source, log = self.law, self._source, self._log
        assert source is not None and log is not None
        t0 = time.perf_counter()
        est = source.step(q, f.s_seen, f.s_seen if s_memory is None else s_memory)
        self.timing.estimator_s += time.perf_counter() - t0
        J = np.asarray(est.J, dtype=np.float64)
        t0 = time.perf_counter()
        res, changed = law.command(q, J, est.rows_ok, f.s_seen, f.vis_seen, f.weights)
        if changed is not None:
            log.set_weights(changed)
            self.weights = changed
        if self._vmax is not None or self._amax is not None:
            res = self._limit(q, res)
            self._v_prev = (res.q_next - q) / self.dt
        self.timing.control_s += time.perf_counter() - t0
        self.J = J
        log.command(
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
        return res, est

    def at_rest(self) -> None:
        """The arm stands still (a new leg): the next command accelerates from rest."""
        self._v_prev = None

    def _limit(self, q: Array, res: StepResult) -> StepResult:
        """The velocity and acceleration limits on a command (the law told what was sent)."""
        v_prev = np.zeros(q.size) if self._v_prev is None else self._v_prev
        room = (q - self.law.lower, self.law.upper - q)
        # the law's full step to the goal: its step over its gain
        to_goal = res.dq_raw / res.gain if res.gain > 0 else None
        dq, cut = limit_motion(
            res.q_next - q, self.dt, v_prev, self._vmax, self._amax, room, to_goal
        )
        if not cut:
            return res
        q_next = np.minimum(np.maximum(q + dq, self.law.lower), self.law.upper)
        self.law.dq_cmd = q_next - q
        return StepResult(res.dq_raw, q_next, res.cond, True, res.limited, res.damping, res.gain)


def goal_row(row: Array) -> tuple[Array, BoolArray]:
    s, vis = lost_markers(row[None, :])
    return s[0], vis[0]

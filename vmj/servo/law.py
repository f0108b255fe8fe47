"""The control law every loop shares: the judgement of a frame and the command.

:class:`ControlLaw` holds what :class:`vmj.servo.controller.ServoController` (and through
it :class:`vmj.servo.stepper.Stepper`, the loop of ``vmj servo``) judges each frame: the
markers' weights (``plain``: 1 for each marker seen now and at the goal, eq. 4;
``robust``: :func:`vmj.servo.robust.marker_weights` from the last command's prediction
residuals), the control error, the convergence test, the divergence monitor, and the
command (eq. 4 on the used rows, the per-step clamp, the joint limits:
:func:`vmj.servo.control.control_step`).  Pure: arrays in, arrays out.
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array, BoolArray
from vmj.estimation.norms import NORMS
from vmj.servo.control import DivergenceMonitor, StepResult, control_step
from vmj.servo.options import ServoOptions
from vmj.servo.robust import marker_weights, prediction_residuals, weighted_rows

__all__ = ["CONVERGED_WEIGHT", "ControlLaw"]

#: weight from which a marker counts towards the robust convergence test
CONVERGED_WEIGHT = 0.5


class ControlLaw:
    """The judgement of a frame and the command, with the state they keep between frames.

    ``s_goal`` ``(M,)`` and ``vis_goal`` ``(M // 2,)`` are the goal; ``n_joints`` sets the
    robust convergence count (at least half the goal's markers and ``ceil(N / 2)``).
    """

    def __init__(
        self,
        s_goal: Array,
        vis_goal: BoolArray,
        n_joints: int,
        opts: ServoOptions,
        lower: Array,
        upper: Array,
        step_limits: Array | None = None,
    ) -> None:
        self.opts = opts
        #: the per-joint clamp (``v_max * dt`` capped by ``max_step``), or ``max_step``
        self.max_step: float | Array = opts.max_step if step_limits is None else step_limits
        #: damping, adaptive gain and null-space task (:meth:`ServoOptions.law`)
        self.settings = opts.law()
        self.n_joints = n_joints
        self.lower, self.upper = lower, upper
        self.robust = opts.control == "robust"
        self.norm = NORMS[opts.control_norm]
        self.set_goal(s_goal, vis_goal)
        self.monitor = DivergenceMonitor(
            opts.diverge_window, opts.diverge_ratio, opts.diverge_margin_px
        )
        self.forget()

    def set_goal(self, s_goal: Array, vis_goal: BoolArray) -> None:
        """Servo to ``s_goal`` ``(M,)`` (its markers ``vis_goal``) from now on."""
        self.s_goal, self.vis_goal = s_goal, vis_goal
        self.rows_goal = np.repeat(vis_goal, 2)
        n_goal = int(vis_goal.sum())
        self.converge_markers = max(-(-n_goal // 2), -(-self.n_joints // 2))

    def error(self, s: Array, vis: BoolArray) -> float:
        """``||s - s*||`` over the goal's markers seen in ``s`` (unweighted)."""
        rows = self.rows_goal & np.repeat(vis, 2)
        e = s[rows] - self.s_goal[rows]
        return float(np.sqrt(e @ e))

    def forget(self) -> None:
        """No previous frame to predict from (the start of a leg)."""
        self.prev: tuple[Array, BoolArray] | None = None
        self.J_cmd: Array | None = None
        self.dq_cmd: Array | None = None

    def hold(self, s_seen: Array, vis_seen: BoolArray) -> None:
        """The arm was held at this frame: the next is predicted from it, with no motion."""
        self.prev = (s_seen, vis_seen)
        if self.dq_cmd is not None:
            self.dq_cmd = np.zeros_like(self.dq_cmd)

    def judge(self, s_seen: Array, vis_seen: BoolArray) -> tuple[Array, float]:
        """The markers' weights ``(L,)`` (0 for markers not used) and the control error."""
        if self.robust:
            residual = None
            if self.prev is not None and self.J_cmd is not None and self.dq_cmd is not None:
                residual = prediction_residuals(s_seen, self.prev[0], self.J_cmd, self.dq_cmd)
            seen_prev = None if self.prev is None else self.prev[1]
            w = marker_weights(residual, vis_seen, seen_prev, self.norm, self.opts.control_scale_px)
            w = np.where(self.vis_goal, w, 0.0)
            e = np.repeat(w, 2) * (s_seen - self.s_goal)
            return w, float(np.sqrt(e @ e))
        w = (vis_seen & self.vis_goal).astype(np.float64)
        rows = self.rows_goal & np.repeat(vis_seen, 2)
        e = s_seen[rows] - self.s_goal[rows]
        return w, float(np.sqrt(e @ e))

    def converged(
        self, weights: Array, control_error: float, s_seen: Array, vis_seen: BoolArray
    ) -> bool:
        """Below the threshold with every goal marker seen (``plain``), or (``robust``)
        with enough markers of weight ``CONVERGED_WEIGHT`` or more, none seen below it (a
        marker seen but distrusted, e.g. mistracked this frame, defers the verdict to a
        frame that sees it well), and the goal's error as those markers bound it below
        the threshold (:meth:`trusted_error`)."""
        if control_error >= self.opts.threshold_px:
            return False
        if self.robust:
            strong = weights >= CONVERGED_WEIGHT
            if int(np.count_nonzero(strong)) < self.converge_markers:
                return False
            if np.any(vis_seen & self.vis_goal & ~strong):
                return False
            return self.trusted_error(s_seen, strong) < self.opts.threshold_px
        return bool(vis_seen[self.vis_goal].all())

    def trusted_error(self, s_seen: Array, strong: BoolArray) -> float:
        """The error the robust convergence test judges: ``||s - s*||`` over the goal's
        markers, unweighted (a weight of 0.95 must not hide 5 % of the error), each marker
        left out (weight below ``CONVERGED_WEIGHT``) counted as far from its goal as the
        farthest one ``strong``: a bound on the whole error, unless a marker left out is
        farther than every marker kept."""
        use = strong & self.vis_goal
        n_out = int(self.vis_goal.sum()) - int(np.count_nonzero(use))
        e = (s_seen - self.s_goal).reshape(-1, 2)[use]
        if e.size == 0:
            return float("inf")
        d2 = np.einsum("ij,ij->i", e, e)
        return float(np.sqrt(d2.sum() + n_out * d2.max()))

    def command(
        self,
        q: Array,
        J: Array,
        rows_ok: BoolArray | None,
        s_seen: Array,
        vis_seen: BoolArray,
        weights: Array,
    ) -> tuple[StepResult, Array | None]:
        """The command at ``q`` with the Jacobian ``J``; the weights used if ``rows_ok``
        changed them (robust: a marker whose rows were not estimated weighs 0), else None.
        The law's settings (damping, adaptive gain, null-space task) apply."""
        changed = None
        if self.robust:
            w = weights
            if rows_ok is not None:
                w = np.where(rows_ok.reshape(-1, 2).all(axis=1), w, 0.0)
                changed = w
            J_used, e_used = weighted_rows(J, s_seen - self.s_goal, w)
        else:
            rows = self.rows_goal & np.repeat(vis_seen, 2)
            J_used, e_used = J[rows], s_seen[rows] - self.s_goal[rows]
        o = self.opts
        res = control_step(
            q, J_used, e_used, o.gain, self.max_step, self.lower, self.upper, settings=self.settings
        )
        self.prev = (s_seen, vis_seen)
        self.J_cmd, self.dq_cmd = J, res.q_next - q
        return res, changed

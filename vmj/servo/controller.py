"""The servo controller: the control law of ``vmj servo`` for a loop of one's own.

:class:`ControlLaw` is the per-frame judgement and command that every loop shares
(:class:`vmj.servo.stepper.Stepper`, the loop of ``vmj servo``, and
:class:`ServoController`): the markers' weights (``plain``: 1 for each marker seen
now and at the goal, eq. 4; ``robust``: :func:`vmj.servo.robust.marker_weights` from
the last command's prediction residuals), the control error, the convergence test,
the divergence test, and the command (eq. 4 on the used rows, the per-step clamp,
the joint limits: :func:`vmj.servo.control.control_step`).

:class:`ServoController` runs it on a real arm::

    ctl = ServoController(goal=s_star, estimator=LocalJacobianEstimator("irls-gm", k=50),
                          joint_limits=(lo, hi), control="robust")
    while ctl.status not in ("converged", "diverged"):
        q, s = robot.joints(), tracker.features()  # NaN for a lost marker
        robot.move(q + ctl.step(q, s))

Each :meth:`ServoController.step` records the pair ``(q, s)`` in the online memory
(:class:`vmj.servo.sources.MemorySource`: ``k`` capped to the memory as it grows, the
last good Jacobian rows held, warm starts); from an empty memory (fewer than
``N + 1`` pairs) it first makes ``2N`` small exploratory moves (``q0 +- probe_step``
along each joint, clamped and limited like a command) and stores what it sees.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray
from vmj.data.align import lost_markers
from vmj.errors import VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.norms import NORMS
from vmj.estimation.params import check_k
from vmj.params import validate
from vmj.servo.control import DivergenceMonitor, StepResult, clamp_step, control_step
from vmj.servo.options import SERVO_CONSTRAINTS, ServoOptions
from vmj.servo.robust import marker_weights, prediction_residuals, weighted_rows
from vmj.servo.sources import MemorySource, probe_motions

__all__ = ["CONTROLLER_STATUSES", "CONVERGED_WEIGHT", "ControlLaw", "ServoController"]

#: weight from which a marker counts towards the robust convergence test
CONVERGED_WEIGHT = 0.5
#: what :attr:`ServoController.status` can be
CONTROLLER_STATUSES = ("exploring", "running", "converged", "diverged", "lost")

_DEFAULTS = ServoOptions()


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
        self.s_goal, self.vis_goal = s_goal, vis_goal
        self.opts = opts
        self.lower, self.upper = lower, upper
        #: the per-joint clamp (``v_max * dt`` capped by ``max_step``), or ``max_step``
        self.max_step: float | Array = opts.max_step if step_limits is None else step_limits
        self.rows_goal = np.repeat(vis_goal, 2)
        self.robust = opts.control == "robust"
        self.norm = NORMS[opts.control_norm]
        n_goal = int(vis_goal.sum())
        self.converge_markers = max(-(-n_goal // 2), -(-n_joints // 2))
        self.monitor = DivergenceMonitor(
            opts.diverge_window, opts.diverge_ratio, opts.diverge_margin_px
        )
        self.settings = opts.law()
        self.forget()

    def forget(self) -> None:
        """No previous frame to predict from (the start of a leg)."""
        self.prev: tuple[Array, BoolArray] | None = None
        self.J_cmd: Array | None = None
        self.dq_cmd: Array | None = None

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

    def converged(self, weights: Array, control_error: float, vis_seen: BoolArray) -> bool:
        """Below the threshold with every goal marker seen (``plain``), or with enough
        markers of weight ``CONVERGED_WEIGHT`` or more (``robust``)."""
        if control_error >= self.opts.threshold_px:
            return False
        if self.robust:
            strong = int(np.count_nonzero(weights >= CONVERGED_WEIGHT))
            return strong >= self.converge_markers
        return bool(np.all(vis_seen[self.vis_goal]))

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
        changed them (robust: a marker whose rows were not estimated weighs 0), else None."""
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


def _limits(joint_limits: tuple[Any, Any] | None, n: int) -> tuple[Array, Array]:
    if joint_limits is None:
        return np.full(n, -np.inf), np.full(n, np.inf)
    lo, hi = (np.asarray(x, dtype=np.float64).reshape(-1) for x in joint_limits)
    if lo.shape != (n,) or hi.shape != (n,) or np.isnan(lo).any() or np.isnan(hi).any():
        raise VmjError(f"joint_limits must be two arrays of {n} numbers (lower, upper)")
    if np.any(lo >= hi):
        raise VmjError("joint_limits: each lower limit must be below its upper limit")
    return lo, hi


class ServoController:
    """Uncalibrated visual servoing in a loop of one's own (see the module docstring).

    ``goal`` ``(M,)`` is ``s*`` (NaN for a marker not used); ``estimator`` the memory
    estimator (copied, never fitted itself; default ``LocalJacobianEstimator()``);
    ``memory`` optional pairs ``(Q, S)`` to start from.  The other parameters are those
    of ``vmj servo`` (:class:`~vmj.servo.options.ServoOptions`, same defaults and rules).

    The robust weights judge each marker by what it did against what the *commanded*
    step predicted (as in ``vmj servo``), so send the returned increment unchanged.
    :meth:`reset` starts a new leg (the arm moved without servoing); ``J``,
    ``control_error`` and ``weights`` are the last frame's.
    """

    def __init__(
        self,
        goal: Array,
        estimator: LocalJacobianEstimator | None = None,
        *,
        gain: float = _DEFAULTS.gain,
        max_step: float = _DEFAULTS.max_step,
        joint_limits: tuple[Any, Any] | None = None,
        control: str = _DEFAULTS.control,
        control_norm: str = _DEFAULTS.control_norm,
        control_scale_px: float = _DEFAULTS.control_scale_px,
        threshold_px: float = _DEFAULTS.threshold_px,
        probe_step: float = _DEFAULTS.probe_step,
        warm_start: bool = _DEFAULTS.warm_start,
        detect_divergence: bool = _DEFAULTS.detect_divergence,
        diverge_window: int = _DEFAULTS.diverge_window,
        diverge_ratio: float = _DEFAULTS.diverge_ratio,
        diverge_margin_px: float = _DEFAULTS.diverge_margin_px,
        memory: tuple[Array, Array] | None = None,
        damping: str = _DEFAULTS.damping,
        adaptive_gain: str = _DEFAULTS.adaptive_gain,
        joint_limit_gain: float = _DEFAULTS.joint_limit_gain,
    ) -> None:
        params: dict[str, Any] = {
            "gain": gain,
            "max_step": max_step,
            "control": control,
            "control_norm": control_norm,
            "control_scale_px": control_scale_px,
            "threshold_px": threshold_px,
            "probe_step": probe_step,
            "warm_start": warm_start,
            "detect_divergence": detect_divergence,
            "diverge_window": diverge_window,
            "diverge_ratio": diverge_ratio,
            "diverge_margin_px": diverge_margin_px,
            "damping": damping,
            "adaptive_gain": adaptive_gain,
            "joint_limit_gain": joint_limit_gain,
        }
        validate(params, SERVO_CONSTRAINTS)
        self.opts = ServoOptions(**params)
        self.opts.law()  # the adaptive gain's L0 >= LINF
        s_goal = np.asarray(goal, dtype=np.float64).reshape(-1)
        self.s_goal, self.vis_goal = (a[0] for a in lost_markers(s_goal[None, :]))
        self.estimator = LocalJacobianEstimator() if estimator is None else estimator
        self.joint_limits = joint_limits
        self.memory = memory
        self.status = "exploring"
        self.J: Array | None = None
        self.control_error = float("nan")
        self.weights: Array | None = None
        self._law: ControlLaw | None = None
        self._source: MemorySource | None = None
        self._pairs: tuple[list[Array], list[Array]] = ([], [])
        self._probes: Sequence[Array] = ()

    @property
    def memory_size(self) -> int:
        """Pairs in the memory (those of the exploration included)."""
        if self._source is not None and self._source.memory_size:
            return self._source.memory_size
        return len(self._pairs[0])

    def reset(self) -> None:
        """A new leg: the arm was moved without servoing; the memory keeps what it learned."""
        if self._law is not None:
            self._law.forget()
            self._law.monitor.reset()
        if self.status != "exploring":
            self.status = "running"

    def _setup(self, q: Array) -> None:
        N = q.size
        lower, upper = _limits(self.joint_limits, N)
        if 2 * int(self.vis_goal.sum()) < N:
            raise VmjError(
                f"the goal has only {int(self.vis_goal.sum())} markers; at least "
                f"{-(-N // 2)} are needed to servo {N} joints"
            )
        if np.any(q < lower) or np.any(q > upper):
            raise VmjError("q is outside joint_limits")
        self._law = ControlLaw(self.s_goal, self.vis_goal, N, self.opts, lower, upper)
        o = self.opts
        self._source = MemorySource(self.estimator, None, o.probe_step, lower, upper, o.warm_start)
        check_k(self._source.k, N)
        if self.memory is not None:
            Q, S = (np.asarray(a, dtype=np.float64) for a in self.memory)
            self._pairs = (list(Q), list(lost_markers(S)[0]))
        if len(self._pairs[0]) < N + 1:
            plus, minus = probe_motions(q, o.probe_step, lower, upper)
            self._probes = list(np.concatenate([plus, minus]))

    def _check(self, q: Any, s: Any) -> tuple[Array, Array, BoolArray]:
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        s = np.asarray(s, dtype=np.float64).reshape(-1)
        if s.size != self.s_goal.size:
            raise VmjError(f"s has {s.size} features but the goal has {self.s_goal.size}")
        if not np.all(np.isfinite(q)):
            raise VmjError("q contains NaN or infinite values")
        if self._law is not None and q.size != self._law.lower.size:
            raise VmjError(f"q has {q.size} joints, the controller {self._law.lower.size}")
        s_seen, vis = (a[0] for a in lost_markers(s[None, :]))
        return q, s_seen, vis

    def step(self, q: Any, s: Any) -> Array:
        """The joint increment to send at ``q`` ``(N,)`` seeing ``s`` ``(M,)`` (NaN: lost).

        Zero once converged or diverged (:meth:`reset` starts a new leg), and while no
        marker of the goal is seen (``status`` ``"lost"``: the arm is held).
        """
        q, s_seen, vis = self._check(q, s)
        if self._law is None:
            self._setup(q)
        law, source = self._law, self._source
        assert law is not None and source is not None
        if self.status in ("converged", "diverged"):
            return np.zeros(q.size)
        if self._probes or self.status == "exploring":
            probe = self._explore(q, s_seen)
            if probe is not None:
                return probe
        w, err = law.judge(s_seen, vis)
        self.weights, self.control_error = w, err
        if not np.any(vis & self.vis_goal):
            self.status = "lost"
            return np.zeros(q.size)
        if law.converged(w, err, vis):
            self.status = "converged"
            return np.zeros(q.size)
        if self.opts.detect_divergence and law.monitor.push(err):
            self.status = "diverged"
            return np.zeros(q.size)
        est = source.step(q, s_seen, s_seen)
        res, changed = law.command(q, est.J, est.rows_ok, s_seen, vis, w)
        if changed is not None:
            self.weights = changed
        self.J = est.J
        self.status = "running"
        dq: Array = res.q_next - q
        return dq

    def _explore(self, q: Array, s_seen: Array) -> Array | None:
        """Record the pair; the next exploratory move, or None when the memory is ready."""
        assert self._source is not None and self._law is not None
        if self._probes:
            self._pairs[0].append(q.copy())
            self._pairs[1].append(s_seen.copy())
            self.status = "exploring"
            target = self._probes[0]
            self._probes = self._probes[1:]
            dq, _ = clamp_step(target - q, self.opts.max_step)
            q_next: Array = np.minimum(np.maximum(q + dq, self._law.lower), self._law.upper)
            return q_next - q
        # this frame's pair enters the memory after its estimate, as every running frame's
        Q, S = np.vstack(self._pairs[0]), np.vstack(self._pairs[1])
        self._source.load(Q, S)
        self._pairs = ([], [])
        self.status = "running"
        return None

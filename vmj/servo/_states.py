"""The controller's parameters, its input checks and the states it reports.

:class:`States` says, each frame of :meth:`vmj.servo.controller.ServoController.step`,
which of :data:`CONTROLLER_STATUSES` the loop is in and why (the ``reason`` of a
:class:`ControllerStatus`):

- ``exploring``: the exploratory moves of an empty memory;
- ``lost``: fewer goal markers seen than ``ceil(N / 2)`` (too few rows to control ``N``
  joints: the arm is held), or, under ``plain`` control, a goal marker not seen (eq. 4
  converges only with every goal marker in view: the arm servoes on the others);
- ``converged``: the control error fell below ``threshold_px`` (the convergence test of
  ``vmj servo``); the arm is held while the error stays within ``reengage_px``, and
  servoes again (``running``) when it leaves that band (the arm was pushed, the goal
  moved);
- ``diverged``: the divergence test of ``vmj servo``; held until ``reset`` or a new goal;
- ``at_limit`` / ``stalled``: the control error has not dropped by ``stall_px`` in
  ``stall_frames`` frames, with (``at_limit``) or without a joint held at its limit
  against the command; the loop keeps commanding;
- ``running``: servoing (also while a goal trajectory moves: no convergence nor
  divergence is judged until it stops).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray
from vmj.errors import VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.params import METHODS
from vmj.params import Interval, OneOf, Table
from vmj.servo.control import StepResult
from vmj.servo.law import ControlLaw
from vmj.servo.motion import Progress
from vmj.servo.registry import SOURCES

__all__ = [
    "CONTROLLER_CONSTRAINTS",
    "CONTROLLER_STATUSES",
    "ControllerStatus",
    "Judgement",
    "States",
    "adaptive_text",
    "as_estimator",
    "as_goal",
    "as_limits",
    "as_vector",
    "per_joint",
]

#: what :attr:`ServoController.status` can be
CONTROLLER_STATUSES = (
    "exploring",
    "running",
    "converged",
    "diverged",
    "lost",
    "stalled",
    "at_limit",
)
_POSITIVE = Interval(float, 0, None, closed="neither")
#: the rules of the controller's own parameters (those of ``vmj servo`` are
#: :data:`vmj.servo.options.SERVO_CONSTRAINTS`); ``max_velocity``, ``max_acceleration``
#: (positive numbers, one or one per joint) and ``adaptive_gain`` (three numbers,
#: ``at_zero >= at_infinity > 0``, ``slope_at_zero > 0``) are checked by :func:`per_joint`
#: and :meth:`AdaptiveGain.of`
CONTROLLER_CONSTRAINTS: Table = {
    "dt": [_POSITIVE],
    "output": [OneOf("increment", "velocity")],
    "reengage_px": [_POSITIVE, None],
    "stall_frames": [Interval(int, 1, None)],
    "stall_px": [Interval(float, 0, None)],
}


class ControllerStatus(str):
    """A status of :data:`CONTROLLER_STATUSES` (compares as its name) with its ``reason``."""

    reason: str

    def __new__(cls, name: str, reason: str) -> ControllerStatus:
        if name not in CONTROLLER_STATUSES:
            raise ValueError(f"unknown controller status {name!r}")
        obj = super().__new__(cls, name)
        obj.reason = reason
        return obj

    @property
    def name(self) -> str:
        return str.__str__(self)


@dataclass(frozen=True)
class Judgement:
    """One frame as the law judged it."""

    s_seen: Array
    vis_seen: BoolArray
    weights: Array  # (L,), 0 for markers not used
    control_error: float
    lost: bool  # no goal marker seen
    converged: bool  # the convergence test of vmj servo


def adaptive_text(value: Any) -> str:
    """``adaptive_gain`` of the controller as the loop's option (``"none"`` or
    ``"L0,LINF,SLOPE"``: :func:`vmj.servo.control.parse_adaptive_gain`): None, that text,
    or three numbers ``(at_zero, at_infinity, slope_at_zero)``."""
    if value is None:
        return "none"
    if isinstance(value, str):
        return value
    try:
        a, b, c = (float(x) for x in value)
    except (TypeError, ValueError):
        raise VmjError(
            "adaptive_gain must be three numbers (at_zero, at_infinity, slope_at_zero)"
        ) from None
    if not (np.isfinite([a, b, c]).all() and a >= b > 0 and c > 0):
        raise VmjError(
            "adaptive_gain must have at_zero >= at_infinity > 0 and slope_at_zero > 0, "
            f"got ({a:g}, {b:g}, {c:g})"
        )
    return f"{a!r},{b!r},{c!r}"


def _numbers(name: str, x: Any, what: str) -> Array:
    if isinstance(x, str | bytes):
        raise VmjError(f"{name} must be an array of numbers ({what}), got a string")
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise VmjError(f"{name} must be an array of numbers ({what})") from None
    return a


def as_vector(name: str, x: Any, what: str) -> Array:
    """``x`` as one row ``(n,)`` of floats, or one line saying what is wrong."""
    a = _numbers(name, x, what)
    if a.ndim != 1:
        raise VmjError(f"{name} must be one row of shape (n,) ({what}), got shape {a.shape}")
    if a.size == 0:
        raise VmjError(f"{name} is empty; it must hold {what}")
    return a


def as_estimator(estimator: Any) -> LocalJacobianEstimator | str:
    """The Jacobian source: a memory estimator (an object, a method's name, or the default),
    or the name of an online source of :data:`vmj.servo.registry.SOURCES` (a secant update,
    a filter, a plugin's), returned as given."""
    if estimator is None:
        return LocalJacobianEstimator()
    if isinstance(estimator, LocalJacobianEstimator):
        return estimator
    if isinstance(estimator, str):
        if estimator in METHODS:
            return LocalJacobianEstimator(estimator)
        entry = SOURCES.get(estimator)
        if entry is not None and entry.kind in ("online", "plugin"):
            return estimator
        online = [e.name for e in SOURCES.values() if e.kind in ("online", "plugin")]
        raise VmjError(
            f"estimator {estimator!r} is not a memory method; give one of "
            f"{', '.join(METHODS)}, an online source ({', '.join(online)}) "
            "or a LocalJacobianEstimator"
            + (" (the exact J needs the simulator's scene)" if estimator == "analytic" else "")
        )
    raise VmjError(
        f"estimator must be a LocalJacobianEstimator or a method's name, "
        f"got {type(estimator).__name__}"
    )


def as_limits(joint_limits: Any) -> tuple[Array, Array] | None:
    """``joint_limits`` as ``(lower, upper)`` ``(N,)`` each, lower below upper."""
    if joint_limits is None:
        return None
    shape = np.shape(joint_limits) if isinstance(joint_limits, np.ndarray) else None
    if isinstance(joint_limits, str | bytes) or (shape is not None and len(shape) != 2):
        raise VmjError(
            "joint_limits must be a pair (lower, upper) of arrays of N numbers each"
            + ("" if shape is None else f", got an array of shape {shape}")
        )
    try:
        lo_raw, hi_raw = joint_limits
    except (TypeError, ValueError):
        raise VmjError(
            "joint_limits must be a pair (lower, upper) of arrays of N numbers"
        ) from None
    lo = _numbers("joint_limits", lo_raw, "the lower limits").reshape(-1)
    hi = _numbers("joint_limits", hi_raw, "the upper limits").reshape(-1)
    if lo.size == 0 or lo.shape != hi.shape or np.isnan(lo).any() or np.isnan(hi).any():
        raise VmjError(
            f"joint_limits must be two arrays of as many numbers (lower, upper), "
            f"got {lo.size} and {hi.size}"
        )
    if np.any(lo >= hi):
        raise VmjError("joint_limits: each lower limit must be below its upper limit")
    return lo, hi


def as_goal(goal: Any, n_joints: int | None, n_features: int | None = None) -> Array:
    """The goal as a trajectory ``(T, M)`` (one row for a fixed goal), checked."""
    what = "u, v of each marker, NaN for a marker not used"
    a = _numbers("goal", goal, what)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise VmjError(f"goal must be (M,) features or a trajectory (T, M), got shape {a.shape}")
    if n_features is not None and a.shape[1] != n_features:
        raise VmjError(f"the goal has {a.shape[1]} features, the controller {n_features}")
    if a.shape[1] % 2:
        raise VmjError(f"goal must hold (u, v) pairs of each marker, got {a.shape[1]} values")
    if np.isinf(a).any():
        raise VmjError("goal contains infinite values (NaN marks a marker not used)")
    markers = np.isfinite(a).reshape(a.shape[0], -1, 2).all(axis=2).sum(axis=1)
    fewest = int(markers.min())
    where = "" if a.shape[0] == 1 else f" (row {int(np.argmin(markers))} of the trajectory)"
    if fewest == 0:
        raise VmjError(f"the goal has no marker: every value is NaN{where}")
    if n_joints is not None and 2 * fewest < n_joints:
        plural = "" if fewest == 1 else "s"
        raise VmjError(
            f"the goal has only {fewest} marker{plural}{where}; at least "
            f"{-(-n_joints // 2)} are needed to servo {n_joints} joints"
        )
    return a


def per_joint(name: str, value: Any, n_joints: int | None) -> Array | None:
    """A per-joint limit: positive numbers, one for every joint or one per joint."""
    if value is None:
        return None
    a = _numbers(name, value, "positive, one or one per joint").reshape(-1)
    if a.size == 0 or not (np.all(np.isfinite(a)) and np.all(a > 0)):
        raise VmjError(f"{name} must be positive finite numbers (one, or one per joint)")
    if n_joints is not None and a.size not in (1, n_joints):
        raise VmjError(f"{name} has {a.size} values for {n_joints} joints")
    return a


def _status(name: str, reason: str) -> ControllerStatus:
    return ControllerStatus(name, reason)


class States:
    """The state machine of the module docstring (one per controller)."""

    def __init__(self, band_px: float, stall_frames: int, stall_px: float) -> None:
        self.band_px = band_px
        self.progress = Progress(stall_frames, stall_px)
        self.reset()

    def reset(self) -> None:
        self.progress.reset()
        self._note = ""
        self._moving = False

    def judge(
        self,
        law: ControlLaw,
        status: ControllerStatus,
        f: Judgement,
        moving: bool,
        diverging: Callable[[], bool],
    ) -> ControllerStatus | None:
        """The state that holds the arm this frame, or None to command (``status``: the
        last frame's; ``diverging``: pushes this frame's error to the divergence test)."""
        N = law.lower.size
        if self._moving and not moving:
            law.monitor.reset()  # the goal stopped: the divergence test starts afresh
            self.progress.reset()
        self._moving = moving
        n_seen = int(np.count_nonzero(f.vis_seen & law.vis_goal))
        if 2 * n_seen < N:
            return _status(
                "lost",
                f"{n_seen} goal markers seen; at least {-(-N // 2)} are needed to control "
                f"{N} joints (the arm is held)",
            )
        if status == "diverged":
            return status
        err = f.control_error
        if status == "converged" and not moving:
            all_seen = law.robust or n_seen == int(law.vis_goal.sum())
            if err <= self.band_px and all_seen:
                return _status(
                    "converged", f"control error {err:.2f} px, within {self.band_px:g} px"
                )
            law.monitor.reset()
            self.progress.reset()
            self._note = f"re-engaged: control error {err:.2f} px left the {self.band_px:g} px band"
            return None
        if f.converged and not moving:
            return _status(
                "converged",
                f"control error {err:.2f} px below threshold_px {law.opts.threshold_px:g}",
            )
        if not moving and diverging():
            return _status("diverged", f"the divergence test fired at control error {err:.2f} px")
        return None

    def after_command(
        self, law: ControlLaw, f: Judgement, res: StepResult, moving: bool
    ) -> ControllerStatus:
        """The state of a frame that sent a command."""
        err = f.control_error
        if moving:
            self.progress.reset()
            return _status("running", "following the goal trajectory")
        self.progress.push(err)
        missing = np.flatnonzero(law.vis_goal & ~f.vis_seen)
        if not law.robust and missing.size:
            return _status(
                "lost",
                f"goal marker(s) {', '.join(map(str, missing))} not seen: plain control "
                "converges only with every goal marker in view (servoing on the others)",
            )
        if self.progress.stuck:
            p = self.progress
            push = res.dq_raw
            held = ((res.q_next <= law.lower) & (push < 0)) | (
                (res.q_next >= law.upper) & (push > 0)
            )
            what = (
                f"no progress of {p.min_px:g} px in {p.frames} frames (control error {err:.2f} px)"
            )
            if held.any():
                joints = ", ".join(map(str, np.flatnonzero(held)))
                return _status("at_limit", f"{what}: joint(s) {joints} held at their limits")
            return _status("stalled", what)
        if self._note:
            note, self._note = self._note, ""
            return _status("running", note)
        return _status("running", f"servoing: control error {err:.2f} px")

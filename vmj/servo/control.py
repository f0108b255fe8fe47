"""The uncalibrated IBVS control step, eq. (4), and the divergence test.

Pure functions on arrays (no I/O).  One control period:

1. ``dq = -gain * pinv(J) (s - s*)`` (eq. 4), the pseudo-inverse from one SVD of
   ``J`` with singular values below ``rcond * sigma_max`` dropped;
2. the per-step clamp: if ``max|dq_j| > max_step`` the whole vector is scaled down
   to ``max|dq_j| = max_step`` (its direction is kept, unlike a per-joint clip);
3. the joint limits: ``q_next = clip(q + dq, lower, upper)``, so no commanded
   configuration is ever outside the limits.

Divergence (:func:`is_diverging`), with image errors ``e_0 .. e_t``, a window of
``W`` steps and a margin ``m`` (px): the run diverges at step ``t >= W`` when either

- *rising*: the error went up in at least 80 % of the last ``W`` steps and
  ``e_t > e_{t-W} + m`` (a consistent climb, e.g. a wrong-sign Jacobian), or
- *above best*: the median of the last ``W`` errors exceeds
  ``ratio * min(e_0 .. e_{t-W}) + m`` (the error has stayed well above the best it
  ever reached, e.g. a growing oscillation).

A run that is merely stuck (a local minimum) keeps its error near its best and
does not trigger either rule; the margin keeps pixel noise near convergence from
triggering them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vmj._types import Array
from vmj.params import Interval, Table, validate

__all__ = [
    "DIVERGENCE_CONSTRAINTS",
    "DivergenceMonitor",
    "StepResult",
    "clamp_step",
    "control_step",
    "ibvs_velocity",
    "is_diverging",
]

#: relative singular-value cutoff of the pseudo-inverse in eq. (4)
RCOND = 1e-6
#: rising rule: the error went up in at least this fraction of the window's steps ...
RISE_FRACTION = 0.8
#: ... and ended the window above this multiple of where it started, plus the margin
RISE_GROWTH = 1.0


def ibvs_velocity(J: Array, error: Array, gain: float, rcond: float = RCOND) -> tuple[Array, float]:
    """``(-gain * pinv(J) error, cond(J))`` for ``J`` ``(M, N)`` and ``error`` ``(M,)``.

    ``cond`` is ``sigma_max / sigma_min`` of ``J`` (``inf`` when ``J`` is rank
    deficient or zero); singular values below ``rcond * sigma_max`` are dropped from
    the pseudo-inverse (the minimum-norm step, as ``np.linalg.pinv``).  A non-finite
    ``J`` or ``error`` gives a zero step and ``cond = nan``.
    """
    J = np.asarray(J, dtype=np.float64)
    error = np.asarray(error, dtype=np.float64)
    n = J.shape[1]
    if J.shape[0] == 0 or not (np.all(np.isfinite(J)) and np.all(np.isfinite(error))):
        return np.zeros(n), float("nan")
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    smax = float(S[0]) if S.size else 0.0
    if smax <= 0.0:
        return np.zeros(n), float("inf")
    keep = rcond * smax < S
    inv = np.where(keep, 1.0 / np.where(keep, S, 1.0), 0.0)
    dq = -gain * (Vt.T @ (inv * (U.T @ error)))
    smin = float(S[-1]) if S.size == n else 0.0
    cond = smax / smin if smin > 0 else float("inf")
    return dq, cond


def clamp_step(dq: Array, max_step: float) -> tuple[Array, bool]:
    """Scale ``dq`` so that ``max|dq_j| <= max_step``; ``(dq', clamped)``."""
    dq = np.asarray(dq, dtype=np.float64)
    peak = float(np.max(np.abs(dq))) if dq.size else 0.0
    if peak > max_step:
        return dq * (max_step / peak), True
    return dq, False


@dataclass(frozen=True)
class StepResult:
    """One control period: the raw eq. (4) step, the commanded configuration."""

    dq_raw: Array  # -gain pinv(J) e, before the clamp
    q_next: Array  # clip(q + clamp(dq_raw), lower, upper): inside the limits
    cond: float  # cond(J) of the rows used
    clamped: bool  # the per-step clamp scaled the step down
    limited: bool  # a joint limit cut the step


def control_step(
    q: Array,
    J: Array,
    error: Array,
    gain: float,
    max_step: float,
    lower: Array,
    upper: Array,
    rcond: float = RCOND,
) -> StepResult:
    """Eq. (4) with the per-step clamp and the joint limits (see the module docstring).

    ``q`` ``(N,)`` must be inside ``[lower, upper]``; the result always is.
    """
    q = np.asarray(q, dtype=np.float64)
    dq_raw, cond = ibvs_velocity(J, error, gain, rcond)
    dq, clamped = clamp_step(dq_raw, max_step)
    target = q + dq
    q_next = np.minimum(np.maximum(target, lower), upper)
    limited = bool(np.any(q_next != target))
    return StepResult(dq_raw=dq_raw, q_next=q_next, cond=cond, clamped=clamped, limited=limited)


def is_diverging(errors: Array, window: int, ratio: float, margin: float) -> bool:
    """The divergence rule of the module docstring on the whole history ``errors``."""
    e = np.asarray(errors, dtype=np.float64)
    t = e.size - 1
    if window < 1 or t < window:
        return False
    seg = e[t - window :]  # window + 1 errors: e_{t-W} .. e_t
    n_up = int(np.count_nonzero(np.diff(seg) > 0))
    rising = (
        n_up >= int(np.ceil(RISE_FRACTION * window)) and seg[-1] > RISE_GROWTH * seg[0] + margin
    )
    best = float(np.min(e[: t - window + 1]))
    above_best = float(np.median(seg[1:])) > ratio * best + margin
    return bool(rising or above_best)


#: the rules of the divergence test's parameters (window in steps, ratio, margin in px)
DIVERGENCE_CONSTRAINTS: Table = {
    "window": [Interval(int, 1, None)],
    "ratio": [Interval(float, 0, None, closed="neither")],
    "margin": [Interval(float, 0, None)],
}


class DivergenceMonitor:
    """:func:`is_diverging` incrementally: ``push(e)`` each step returns the verdict.

    Equal to :func:`is_diverging` on the history since the last ``reset()`` (a new
    leg of the run forgets the old one).
    """

    def __init__(self, window: int, ratio: float, margin: float) -> None:
        validate({"window": window, "ratio": ratio, "margin": margin}, DIVERGENCE_CONSTRAINTS)
        self.window = int(window)
        self.ratio = float(ratio)
        self.margin = float(margin)
        self.reset()

    def reset(self) -> None:
        self._hist: list[float] = []
        self._best = float("inf")

    def push(self, error: float) -> bool:
        h = self._hist
        h.append(float(error))
        w = self.window
        t = len(h) - 1
        if t < w:
            return False
        # e_{t-W} has just joined the part before the window
        self._best = min(self._best, h[t - w])
        seg = np.asarray(h[t - w :])
        n_up = int(np.count_nonzero(np.diff(seg) > 0))
        rising = (
            n_up >= int(np.ceil(RISE_FRACTION * w)) and seg[-1] > RISE_GROWTH * seg[0] + self.margin
        )
        above_best = float(np.median(seg[1:])) > self.ratio * self._best + self.margin
        if len(h) > 4 * w:
            del h[: len(h) - w - 1]  # only the last window + 1 are needed (best is kept)
        return bool(rising or above_best)

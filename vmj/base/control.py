"""The uncalibrated IBVS control step, eq. (4), and the divergence test.

Pure functions on arrays (no I/O).  One control period:

1. ``dq = -gain * pinv(J) (s - s*)`` (eq. 4), the pseudo-inverse from one SVD of
   ``J`` with singular values below ``rcond * sigma_max`` dropped;
2. the per-step clamp: if ``max|dq_j| > max_step`` the whole vector is scaled down
   to ``max|dq_j| = max_step`` (its direction is kept, unlike a per-joint clip);
3. the joint limits: ``q_next = clip(q + dq, lower, upper)``, so no commanded
   configuration is ever outside the limits.

Divergence (:func:`is_diverging`): with image errors ``e_0 .. e_t`` and a window of
``W`` steps, the run diverges at step ``t >= W`` when the median of the last ``W``
errors exceeds ``ratio * min(e_0 .. e_{t-W}) + margin``: the error has been well
above the best it ever reached for a whole window.  A transient bump shorter than
about ``W / 2`` steps does not trigger it, and neither does a run that is merely
stuck (a local minimum keeps the error near its best).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

__all__ = [
    "DivergenceMonitor",
    "StepResult",
    "clamp_step",
    "control_step",
    "ibvs_velocity",
    "is_diverging",
]

#: relative singular-value cutoff of the pseudo-inverse in eq. (4)
RCOND = 1e-6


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
    best = float(np.min(e[: t - window + 1]))
    recent = float(np.median(e[t - window + 1 :]))
    return recent > ratio * best + margin


class DivergenceMonitor:
    """:func:`is_diverging` incrementally: ``push(e)`` each step returns the verdict.

    Keeps the running minimum of the errors older than the window and a ring of the
    last ``window`` errors; equal to :func:`is_diverging` on the full history.
    ``reset()`` forgets the history (a new leg of the run).
    """

    def __init__(self, window: int, ratio: float, margin: float) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        self.window = int(window)
        self.ratio = float(ratio)
        self.margin = float(margin)
        self._ring = np.empty(self.window + 1)
        self.reset()

    def reset(self) -> None:
        self._n = 0
        self._best = float("inf")

    def push(self, error: float) -> bool:
        w = self.window
        ring = self._ring
        ring[self._n % (w + 1)] = error
        self._n += 1
        if self._n <= w:
            return False
        # the error that just left the window (index n - 1 - w) joins the "before" part
        self._best = min(self._best, float(ring[(self._n - 1 - w) % (w + 1)]))
        recent = float(np.median(np.delete(ring, (self._n - 1 - w) % (w + 1))))
        return recent > self.ratio * self._best + self.margin

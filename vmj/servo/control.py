"""The uncalibrated IBVS control step, eq. (4), and the divergence test.

Pure functions on arrays (no I/O).  One control period:

1. ``dq = -gain * J^# (s - s*)`` (eq. 4) from one SVD ``J = U S V^T``, with
   ``J^# = sum_i sigma_i / (sigma_i^2 + mu^2) v_i u_i^T`` over the kept directions
   (:class:`Damping`):

   - ``--damping 0``: the pseudo-inverse (``mu = 0``), singular values below
     ``rcond * sigma_max`` dropped (the paper's law, bit for bit as before);
   - ``--damping MU`` (px/rad): damped least squares with a fixed ``mu``, every
     direction kept: ``J^# e = J^T (J J^T + mu^2 I)^-1 e`` (Wampler 1986);
   - ``--damping auto`` (the default): the singular-region rule of Maciejewski and
     Klein (1988) and Chiaverini (1997), the singular-value form of Nakamura and
     Hanafusa's (1986) manipulability-based damping: with ``r = min(M, N, 6)`` (an
     image Jacobian has rank at most 6, the camera's degrees of freedom: the
     directions past the r-th are the estimate's noise and are dropped) and
     ``sigma_r`` the r-th singular value,
     ``mu^2 = (1 - (sigma_r / eps)^2) mu_max^2`` when ``sigma_r < eps``, else 0,
     with ``eps = AUTO_EPSILON * sigma_max`` and ``mu_max = AUTO_MU_MAX * sigma_max``;
   - ``--damping auto-all``: the same rule with every direction kept (below
     ``rcond * sigma_max`` dropped, as ``--damping 0``) and ``sigma_r`` the smallest
     singular value, ``r = min(M, N)``; ``eps = AUTO_EPSILON * sigma_max`` when
     ``r > 6`` (the redundancy: an estimate's 7th direction damped as soon as it is
     weak, but kept when the estimate gives it weight) and ``AUTO_EPSILON_TASK *
     sigma_max`` when ``r <= 6`` (a task direction: the exact J's weakest is about
     ``5e-4 sigma_max`` on the 6-joint presets, so only a near singularity is damped).
     Under live mistracking the rank-6 cut of ``auto`` drops motion a corrupted
     estimate's 7th direction carries, and its ``eps`` damps the 6-joint arms' weak
     task direction in nearly every frame (docs/servo.md, "Known limits");

   ``gain`` is a constant, or ViSP's ``vpAdaptiveGain`` of the error's infinity norm
   ``x = ||s - s*||_inf`` (px) (:class:`AdaptiveGain`):
   ``lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf``;
   an optional secondary task, joint-limit avoidance in the null space of the kept
   directions (Liegeois 1977): ``dq += (I - V_r V_r^T) z``, ``z = -k dH/dq`` with
   ``H = 1/2 sum_j ((q_j - c_j) / (hi_j - lo_j))^2`` (``c`` the middle of the
   limits; ``k`` the ``joint_limit_gain``, 0: off);
2. the per-step clamp: if ``max|dq_j| > max_step`` the whole vector is scaled down
   to ``max|dq_j| = max_step`` (its direction is kept, unlike a per-joint clip);
3. the joint limits: ``q_next = clip(q + dq, lower, upper)``, so no commanded
   configuration is ever outside the limits.

Divergence (:func:`is_diverging`; judged once the memory holds ``diverge_min_memory``
pairs, :func:`divergence_armed`), with image errors ``e_0 .. e_t``, a window of ``W``
steps and a margin ``m`` (px): the run diverges at step ``t >= W`` when either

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

import itertools
import math
from dataclasses import dataclass

import numpy as np

from vmj._types import Array
from vmj.errors import ParameterError
from vmj.params import Interval, Matches, Table, validate

__all__ = [
    "AUTO_EPSILON",
    "AUTO_EPSILON_TASK",
    "AUTO_MU_MAX",
    "DIVERGENCE_CONSTRAINTS",
    "LAW_CONSTRAINTS",
    "PINV",
    "TASK_RANK",
    "AdaptiveGain",
    "Damping",
    "DivergenceMonitor",
    "LawSettings",
    "StepResult",
    "clamp_step",
    "control_step",
    "divergence_armed",
    "ibvs_velocity",
    "is_diverging",
    "joint_limit_gradient",
    "parse_adaptive_gain",
    "parse_damping",
]

#: relative singular-value cutoff of the pseudo-inverse in eq. (4)
RCOND = 1e-6
#: the rank of an image Jacobian: a rigid camera or target has 6 degrees of freedom
TASK_RANK = 6
#: auto damping: the singular region starts at ``AUTO_EPSILON * sigma_max`` ...
AUTO_EPSILON = 1e-3
#: ... ``auto-all``'s, for at most ``TASK_RANK`` directions, at ``AUTO_EPSILON_TASK * sigma_max``
AUTO_EPSILON_TASK = 1e-4
#: ... and the damping reaches ``AUTO_MU_MAX * sigma_max`` at a singularity
AUTO_MU_MAX = 1e-3
#: rising rule: the error went up in at least this fraction of the window's steps ...
RISE_FRACTION = 0.8
#: ... and ended the window above this multiple of where it started, plus the margin
RISE_GROWTH = 1.0


_NUMBER = r"(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?"

#: the rules of the control law's parameters (``damping``: ``auto`` or ``mu`` >= 0 in
#: px/rad; ``adaptive_gain``: ``none`` or ``L0,LINF,SLOPE``, checked further by
#: :func:`parse_adaptive_gain`; ``joint_limit_gain``: the null-space task's ``k``)
LAW_CONSTRAINTS: Table = {
    "damping": [Matches(f"auto|auto-all|{_NUMBER}", "auto, auto-all or a number >= 0 (px/rad)")],
    "adaptive_gain": [
        Matches(
            f"none|{_NUMBER},{_NUMBER},{_NUMBER}",
            "none or L0,LINF,SLOPE (three numbers >= 0, e.g. 0.6,0.2,0.01)",
        )
    ],
    "joint_limit_gain": [Interval(float, 0, None)],
}


@dataclass(frozen=True)
class Damping:
    """How ``J^#`` is damped: ``auto`` (the singular-region rule; ``keep_all``: over
    every direction, ``auto-all``) or a fixed ``mu``."""

    auto: bool = False
    mu: float = 0.0  # px/rad, when not auto
    keep_all: bool = False  # with auto: every direction kept, not the rank-6 cut

    def __str__(self) -> str:
        return ("auto-all" if self.keep_all else "auto") if self.auto else f"{self.mu:g}"


def parse_damping(text: str) -> Damping:
    """``"auto"``, ``"auto-all"``, ``"0"`` (the pseudo-inverse) or a fixed ``mu`` such as
    ``"20"``."""
    validate({"damping": text}, LAW_CONSTRAINTS, strict=False)
    if text in ("auto", "auto-all"):
        return Damping(auto=True, keep_all=text == "auto-all")
    return Damping(mu=float(text))


@dataclass(frozen=True)
class AdaptiveGain:
    """ViSP's ``vpAdaptiveGain``: ``lambda(0) = l0``, ``lambda(inf) = linf``, slope
    ``l0'`` at 0: ``lambda(x) = (l0 - linf) exp(-l0' x / (l0 - linf)) + linf``."""

    l0: float
    linf: float
    slope: float

    def value(self, x: float) -> float:
        a = self.l0 - self.linf
        if a == 0.0:
            return self.l0
        return float(a * np.exp(-self.slope * x / a) + self.linf)


def parse_adaptive_gain(text: str) -> AdaptiveGain | None:
    """``"none"`` or ``"L0,LINF,SLOPE"`` with ``L0 >= LINF > 0``."""
    validate({"adaptive_gain": text}, LAW_CONSTRAINTS, strict=False)
    if text == "none":
        return None
    l0, linf, slope = (float(x) for x in text.split(","))
    if not (l0 >= linf > 0):
        raise ParameterError(
            "adaptive_gain", text, "L0 >= LINF > 0 (the gain at 0 and at infinity)"
        )
    return AdaptiveGain(l0, linf, slope)


@dataclass(frozen=True)
class LawSettings:
    """The control law beyond eq. (4)'s gain: damping, adaptive gain, null-space task."""

    damping: Damping = Damping()
    adaptive: AdaptiveGain | None = None
    joint_limit_gain: float = 0.0


#: the paper's law: the pseudo-inverse, a constant gain, no secondary task
PINV = LawSettings()


def _inverse_weights(S: Array, damping: Damping, rcond: float) -> tuple[Array, float]:
    """The weights ``sigma_i / (sigma_i^2 + mu^2)`` of ``J^#`` (0: dropped) and ``mu``
    (on floats: the arrays' elementwise operations, the same bits, fewer calls)."""
    s = S.tolist()
    smax = s[0]
    if damping.auto:
        if damping.keep_all:
            keep = [rcond * smax < x for x in s]
            rel = AUTO_EPSILON if len(s) > TASK_RANK else AUTO_EPSILON_TASK
            s_r, eps = s[-1], rel * smax
        else:
            r = min(len(s), TASK_RANK)
            keep = [i < r and rcond * smax < x for i, x in enumerate(s)]
            s_r, eps = s[r - 1], AUTO_EPSILON * smax
        mu = AUTO_MU_MAX * smax * float(np.sqrt(1.0 - (s_r / eps) ** 2)) if s_r < eps else 0.0
    elif damping.mu > 0.0:
        keep, mu = [x > 0.0 for x in s], damping.mu
    else:
        keep, mu = [rcond * smax < x for x in s], 0.0
    if mu == 0.0:  # the pseudo-inverse's weights, bit for bit
        return np.array([1.0 / x if k else 0.0 for x, k in zip(s, keep, strict=True)]), 0.0
    mu2 = mu * mu
    return np.array([x / (x * x + mu2) if k else 0.0 for x, k in zip(s, keep, strict=True)]), mu


def ibvs_velocity(
    J: Array,
    error: Array,
    gain: float,
    rcond: float = RCOND,
    damping: Damping = PINV.damping,
) -> tuple[Array, float]:
    """``(-gain * J^# error, cond(J))`` for ``J`` ``(M, N)`` and ``error`` ``(M,)``.

    ``J^#`` as the module docstring (``damping`` 0: the pseudo-inverse, singular
    values below ``rcond * sigma_max`` dropped, the minimum-norm step as
    ``np.linalg.pinv``).  ``cond`` is ``sigma_max / sigma_min`` of ``J`` (``inf`` when
    ``J`` is rank deficient or zero).  A non-finite ``J`` or ``error`` gives a zero step
    and ``cond = nan``.
    """
    dq, cond, _, _ = _solve(J, error, gain, rcond, damping)
    return dq, cond


def _solve(
    J: Array, error: Array, gain: float, rcond: float, damping: Damping
) -> tuple[Array, float, float, Array | None]:
    """``(dq, cond, mu, V_kept^T)`` of :func:`ibvs_velocity` (``None``: no direction kept)."""
    J = np.asarray(J, dtype=np.float64)
    error = np.asarray(error, dtype=np.float64)
    n = J.shape[1]
    if J.shape[0] == 0 or not (np.isfinite(J).all() and np.isfinite(error).all()):
        return np.zeros(n), float("nan"), 0.0, None
    U, S, Vt = np.linalg.svd(J, full_matrices=False)
    smax = float(S[0]) if S.size else 0.0
    if smax <= 0.0:
        return np.zeros(n), float("inf"), 0.0, None
    inv, mu = _inverse_weights(S, damping, rcond)
    dq = -gain * (Vt.T @ (inv * (U.T @ error)))
    smin = float(S[-1]) if S.size == n else 0.0
    cond = smax / smin if smin > 0 else float("inf")
    return dq, cond, mu, Vt[inv != 0.0]


def joint_limit_gradient(q: Array, lower: Array, upper: Array) -> Array:
    """``dH/dq`` of ``H = 1/2 sum_j ((q_j - c_j) / (hi_j - lo_j))^2`` (0 for an unbounded
    joint): the joint-limit cost of the null-space task."""
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    bounded = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
    lo, hi = np.where(bounded, lo, 0.0), np.where(bounded, hi, 1.0)
    centre, width = (hi + lo) / 2.0, hi - lo
    grad: Array = np.where(bounded, (q - centre) / (width * width), 0.0)
    return grad


def clamp_step(dq: Array, max_step: float | Array) -> tuple[Array, bool]:
    """Scale ``dq`` so that ``|dq_j| <= max_step`` (a number, or one per joint); ``(dq', clamped)``.

    The whole vector is scaled by one factor, so its direction is kept.
    """
    dq = np.asarray(dq, dtype=np.float64)
    if np.ndim(max_step) == 0:
        peak = float(np.max(np.abs(dq))) if dq.size else 0.0
        if peak > max_step:
            return dq * (float(max_step) / peak), True
        return dq, False
    ratio = np.abs(dq) / np.asarray(max_step, dtype=np.float64)
    worst = float(ratio.max()) if dq.size else 0.0
    if worst > 1.0:
        return dq / worst, True
    return dq, False


@dataclass(frozen=True)
class StepResult:
    """One control period: the raw eq. (4) step, the commanded configuration."""

    dq_raw: Array  # -gain J^# e (+ the null-space step), before the clamp
    q_next: Array  # clip(q + clamp(dq_raw), lower, upper): inside the limits
    cond: float  # cond(J) of the rows used
    clamped: bool  # the per-step clamp scaled the step down
    limited: bool  # a joint limit cut the step
    damping: float = 0.0  # the mu used (px/rad)
    gain: float = float("nan")  # the gain used


def control_step(
    q: Array,
    J: Array,
    error: Array,
    gain: float,
    max_step: float | Array,
    lower: Array,
    upper: Array,
    rcond: float = RCOND,
    settings: LawSettings = PINV,
) -> StepResult:
    """Eq. (4) with the per-step clamp and the joint limits (see the module docstring).

    ``q`` ``(N,)`` must be inside ``[lower, upper]``; the result always is.  ``settings``
    chooses the damping, the adaptive gain and the null-space task (default: the
    paper's pseudo-inverse law).
    """
    q = np.asarray(q, dtype=np.float64)
    error = np.asarray(error, dtype=np.float64)
    if settings.adaptive is not None:
        x = float(np.max(np.abs(error))) if error.size and np.all(np.isfinite(error)) else 0.0
        gain = settings.adaptive.value(x)
    dq_raw, cond, mu, Vt = _solve(J, error, gain, rcond, settings.damping)
    if settings.joint_limit_gain > 0.0 and Vt is not None:
        z = -settings.joint_limit_gain * joint_limit_gradient(q, lower, upper)
        dq_raw = dq_raw + (z - Vt.T @ (Vt @ z))
    dq, clamped = clamp_step(dq_raw, max_step)
    target = q + dq
    q_next = np.minimum(np.maximum(target, lower), upper)
    limited = bool((q_next != target).any())
    return StepResult(dq_raw, q_next, cond, clamped, limited, mu, float(gain))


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


#: the rules of the divergence test's parameters (window in steps, ratio, margin in px,
#: the memory, in pairs, from which it is armed: :func:`divergence_armed`)
DIVERGENCE_CONSTRAINTS: Table = {
    "window": [Interval(int, 1, None)],
    "ratio": [Interval(float, 0, None, closed="neither")],
    "margin": [Interval(float, 0, None)],
    "min_memory": [Interval(int, 0, None)],
}


def divergence_armed(memory_size: int, min_memory: int) -> bool:
    """Whether the divergence test judges this frame: once the memory holds ``min_memory``
    pairs (0: always), or at once for a source without a memory (``memory_size`` 0: an
    online or the analytic source).

    A young memory (the ``2N`` exploratory moves and the path since) fits J over pairs
    spread along one curve: its error may climb for a while and come down as the path
    adds motions in the missing directions; the test would call that a divergence (on
    ``benchmarks/study_controller.py``'s tuning seeds, Panda's false alarms fired with
    26 to 85 pairs).  Before it is armed the monitor is not fed, so it starts afresh.
    """
    return memory_size == 0 or memory_size >= min_memory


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
        seg = h[t - w :]
        if any(x != x for x in seg):  # a NaN: numpy's comparisons and median, as before
            a = np.asarray(seg)
            n_up = int(np.count_nonzero(np.diff(a) > 0))
            mid = float(np.median(a[1:]))
        else:  # the same numbers on Python floats, without the array calls
            n_up = sum(b > a for a, b in itertools.pairwise(seg))
            mid = _median(seg[1:])
        grew = seg[-1] > RISE_GROWTH * seg[0] + self.margin
        rising = n_up >= math.ceil(RISE_FRACTION * w) and grew
        above_best = mid > self.ratio * self._best + self.margin
        if len(h) > 4 * w:
            del h[: len(h) - w - 1]  # only the last window + 1 are needed (best is kept)
        return bool(rising or above_best)


def _median(values: list[float]) -> float:
    """``np.median`` of finite floats (the mean of the middle two of an even count)."""
    v = sorted(values)
    n = len(v)
    return v[n // 2] if n % 2 else (v[n // 2 - 1] + v[n // 2]) / 2.0

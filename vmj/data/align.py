"""Time alignment of two streams: joint samples and camera frames, on arrays (no I/O).

A real arm records its joints and its image features on separate streams, at their own
rates (say 100 Hz and 30 Hz), and the camera shows the scene some time before the frame
is stamped (its latency).  :func:`align` pairs every frame with the joints *at the
moment the image was taken*:

1. the frame's time is its stamp minus ``latency`` (s);
2. the joints are interpolated linearly to that time between the joint samples just
   before and just after it;
3. a frame without a joint sample within ``max_gap`` (s) on *both* sides (before the
   first sample, after the last, or in a hole of the joint stream) is dropped and
   counted: its joints would be a guess;
4. a feature that is not a finite number (NaN: the tracker lost the marker) makes its
   marker lost: visible false, both of its features 0 (the file contract's lost
   marker), and the frame is kept.

Pure functions: the same arrays give the same bytes.  Errors are one-line
:class:`~vmj.errors.VmjError`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.params import Interval, Table, validate

__all__ = [
    "ALIGN_CONSTRAINTS",
    "DEFAULT_MAX_GAP",
    "Aligned",
    "align",
    "interpolate",
    "lost_markers",
]

#: default largest distance (s) from a frame to the joint samples on either side
DEFAULT_MAX_GAP = 0.1

ALIGN_CONSTRAINTS: Table = {
    # a frame shows the arm as it was before the frame's time, never after it
    "latency": [Interval(float, 0, None)],
    "max_gap": [Interval(float, 0, None, closed="neither")],
}


@dataclass(frozen=True)
class Aligned:
    """Frames paired with their joints.

    ``q`` ``(F, N)``, ``s`` ``(F, M)`` (lost markers at 0), ``visible`` ``(F, M // 2)``,
    ``frame`` ``(F,)`` the index of each kept frame in the input (in time order),
    ``time`` ``(F,)`` the frame times used (stamp minus latency), ``dropped`` the
    number of frames without joints close on both sides.
    """

    q: Array
    s: Array
    visible: BoolArray
    frame: IntArray
    time: Array
    dropped: int


def _times(t: Array, what: str) -> Array:
    t = np.asarray(t, dtype=np.float64)
    if t.ndim != 1:
        raise VmjError(f"the {what} times must be one value per sample, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise VmjError(f"the {what} times contain a missing or non-finite value")
    return t


def interpolate(t_joint: Array, q: Array, t: Array, max_gap: float) -> tuple[Array, BoolArray]:
    """Joints ``q`` ``(J, N)`` sampled at ``t_joint`` ``(J,)``, linearly at times ``t``.

    Returns ``(q_t (T, N), ok (T,))``; ``ok`` is False where no sample lies within
    ``max_gap`` on both sides of ``t`` (``q_t`` is then 0).  A frame exactly at a
    sample takes that sample.  ``t_joint`` need not be sorted (a stable sort is used);
    two samples at the same time are an error.
    """
    t_joint = _times(t_joint, "joint")
    t = _times(t, "frame")
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[0] != t_joint.size:
        raise VmjError(f"the joints are {q.shape} for {t_joint.size} joint times")
    if t_joint.size == 0:
        raise VmjError("there are no joint samples")
    order = np.argsort(t_joint, kind="stable")
    tj, qj = t_joint[order], q[order]
    if np.any(np.diff(tj) <= 0):
        i = int(np.flatnonzero(np.diff(tj) <= 0)[0])
        raise VmjError(f"two joint samples have the same time ({float(tj[i])!r} s)")
    hi = np.searchsorted(tj, t, side="left")  # first sample at or after t
    exact = (hi < tj.size) & (tj[np.minimum(hi, tj.size - 1)] == t)
    lo = np.where(exact, hi, hi - 1)
    inside = (lo >= 0) & (hi < tj.size)
    lo_c, hi_c = np.clip(lo, 0, tj.size - 1), np.clip(hi, 0, tj.size - 1)
    ok = inside & (t - tj[lo_c] <= max_gap) & (tj[hi_c] - t <= max_gap)
    span = tj[hi_c] - tj[lo_c]
    frac = np.where(span > 0, (t - tj[lo_c]) / np.where(span > 0, span, 1.0), 0.0)
    q_t = qj[lo_c] + frac[:, None] * (qj[hi_c] - qj[lo_c])
    q_t[~ok] = 0.0
    return q_t, np.asarray(ok, dtype=np.bool_)


def lost_markers(s: Array, visible: BoolArray | None = None) -> tuple[Array, BoolArray]:
    """Features ``s`` ``(F, M)`` with NaN as lost markers: ``(s', visible (F, M // 2))``.

    A marker is lost where either of its features is not finite or ``visible`` (if
    given) is False; its features become 0.  ``M`` must be even.
    """
    s = np.array(s, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] % 2:
        raise VmjError(
            f"the features must be (u, v) pairs per frame, got {s.shape[-1]} values a frame"
        )
    seen = np.isfinite(s).reshape(s.shape[0], -1, 2).all(axis=2)
    if visible is not None:
        vis = np.asarray(visible, dtype=bool)
        if vis.shape != seen.shape:
            raise VmjError(f"the visibility is {vis.shape} for {seen.shape[1]} markers a frame")
        seen &= vis
    s[~np.repeat(seen, 2, axis=1)] = 0.0
    return s, np.asarray(seen, dtype=np.bool_)


def align(
    t_joint: Array,
    q: Array,
    t_frame: Array,
    s: Array,
    visible: BoolArray | None = None,
    *,
    latency: float = 0.0,
    max_gap: float = DEFAULT_MAX_GAP,
) -> Aligned:
    """Pair the frames ``(t_frame (F,), s (F, M))`` with the joints ``(t_joint, q)``.

    See the module docstring.  ``visible`` ``(F, M // 2)`` marks markers the tracker
    reports lost even though their features are numbers.  Frames come out in time order.
    """
    validate({"latency": latency, "max_gap": max_gap}, ALIGN_CONSTRAINTS)
    t_frame = _times(t_frame, "frame")
    s = np.asarray(s, dtype=np.float64)
    if s.ndim != 2 or s.shape[0] != t_frame.size:
        raise VmjError(f"the features are {s.shape} for {t_frame.size} frame times")
    s, vis = lost_markers(s, visible)
    t = t_frame - float(latency)
    order = np.argsort(t, kind="stable")
    q_t, ok = interpolate(t_joint, q, t[order], float(max_gap))
    keep = order[ok]
    return Aligned(
        q=q_t[ok],
        s=s[keep],
        visible=vis[keep],
        frame=keep.astype(np.int64),
        time=t[keep],
        dropped=int(np.count_nonzero(~ok)),
    )

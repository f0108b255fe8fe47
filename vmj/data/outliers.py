"""Outlier injection on feature arrays: the paper's Type-1 and Type-2 outliers and beyond.

Four kinds, each acting on picked rows of a feature array ``s (P, 2L)`` (``u0, v0, u1,
v1, ...``) and its visibility ``visible (P, L)``:

- occlusion (Type-1): a marker's ``(u, v)`` set to 0, its visibility False;
- mistracking (Type-2): a marker moved by ``shift_px`` in a random direction;
- frame: every visible marker of the row moved by one common ``shift_px`` shift in a
  random direction (a stale frame, a camera jolt);
- swap: a marker takes the ``(u, v)`` of its nearest other visible marker in that frame
  (template confusion, the paper's cause of Type-2 outliers).

Pure functions: arrays in, arrays out, randomness from the Generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.params import SEED, InstanceOf, Interval, OneOf, Table, check

__all__ = [
    "CODE_NAMES",
    "CORRUPT_CONSTRAINTS",
    "FRAME",
    "KINDS",
    "MISTRACKING",
    "NONE",
    "OCCLUSION",
    "SWAP",
    "Corruption",
    "candidate_rows",
    "corrupt_fraction",
    "corrupt_rows",
    "n_picked",
    "outlier_counts",
    "visible_from_features",
]

#: the ``outlier`` codes: clean, Type-1 (occlusion), Type-2 (mistracking), frame, swap
NONE, OCCLUSION, MISTRACKING, FRAME, SWAP = 0, 1, 2, 3, 4
#: outlier kind by name (the ``type`` of ``vmj corrupt`` and of the servo's outliers)
KINDS = {"occlusion": OCCLUSION, "mistracking": MISTRACKING, "frame": FRAME, "swap": SWAP}
#: the name of every ``outlier`` code, ``none`` for clean rows
CODE_NAMES = {NONE: "none", **{code: name for name, code in KINDS.items()}}

#: the rules (:mod:`vmj.params`) of the corruption parameters: the outlier ``type`` (a
#: name of :data:`KINDS`), the ``fraction`` F of the rows (``round(F * P)`` of them), the
#: ``seed`` of the draws, the ``shift_px`` of mistracking and frame outliers, the
#: ``markers`` corrupted in each row and whether to corrupt ``again``
CORRUPT_CONSTRAINTS: Table = {
    "type": [OneOf(*KINDS)],
    "fraction": [Interval(float, 0, 1)],
    "seed": SEED,
    "shift_px": [Interval(float, 0, None, closed="neither")],
    "markers": [Interval(int, 1, None)],
    "again": [InstanceOf(bool)],
}


@dataclass
class Corruption:
    s: Array  # corrupted features (a copy)
    visible: BoolArray  # updated visibility (a copy)
    rows: IntArray  # picked rows, in the order they were drawn
    markers: IntArray  # the first marker corrupted in each picked row (-1: none)
    kind: int
    marker_mask: BoolArray  # (rows, L): the markers corrupted in each picked row


def visible_from_features(s: Array) -> BoolArray:
    """Markers whose ``(u, v)`` is not exactly ``(0, 0)``: the lost-marker convention.

    ``s`` is ``(..., M)`` with ``M`` even; the result is ``(..., M // 2)``.  A lost
    (or occluded) marker's features are set to 0 by the sources and by occlusion.
    """
    vis: BoolArray = ~((s[..., 0::2] == 0.0) & (s[..., 1::2] == 0.0))
    return vis


def n_picked(fraction: float, n_rows: int) -> int:
    """``round(F * P)``, halves rounded up (not Python's round-half-to-even)."""
    return int(np.floor(fraction * n_rows + 0.5))


def outlier_counts(outlier: IntArray) -> dict[str, int]:
    """Rows of each ``outlier`` code, by name (:data:`CODE_NAMES`), every code listed."""
    codes = np.asarray(outlier, dtype=np.int64)
    unknown = np.setdiff1d(codes, list(CODE_NAMES))
    if unknown.size:
        raise VmjError(f"unknown outlier code {int(unknown[0])} in the outlier column")
    return {name: int(np.count_nonzero(codes == code)) for code, name in CODE_NAMES.items()}


def candidate_rows(visible: BoolArray, kind: int, candidates: IntArray | None = None) -> IntArray:
    """The rows (among ``candidates``, default all) that an outlier of ``kind`` can change.

    Every row for occlusion, mistracking and frame; for swap only the rows with at least
    two visible markers (a marker needs another visible marker to take its place).
    """
    pool = (
        np.arange(visible.shape[0], dtype=np.int64)
        if candidates is None
        else np.asarray(candidates, dtype=np.int64)
    )
    if kind == SWAP:
        pool = pool[np.count_nonzero(visible[pool], axis=1) >= 2]
    return pool


def _eligible(vis_rows: BoolArray, kind: int) -> BoolArray:
    """The markers of each row an outlier may pick: its visible ones, or all of them
    when none is visible (so a picked row really changes); for swap the visible ones of
    rows with at least two (no marker of any other row)."""
    counts = vis_rows.sum(axis=1)
    if kind == SWAP:
        ok: BoolArray = vis_rows & (counts >= 2)[:, None]
        return ok
    eligible: BoolArray = np.where(counts[:, None] > 0, vis_rows, True)
    return eligible


def _draw_markers(eligible: BoolArray, u: Array) -> IntArray:
    """``u.shape[0]`` distinct markers of each row, each its own draw: draw ``j`` takes
    the ``floor(u[j] * c)``-th of the ``c`` eligible markers not drawn yet (-1 when
    none is left).  Returns the draws, ``(n_draws, n_rows)``."""
    avail = eligible.copy()
    n_draws, n = u.shape
    picks = np.full((n_draws, n), -1, dtype=np.int64)
    for j in range(n_draws):
        count = avail.sum(axis=1)
        k = np.floor(u[j] * count).astype(np.int64)
        pick = np.argmax(np.cumsum(avail, axis=1) > k[:, None], axis=1).astype(np.int64)
        ok = count > 0
        picks[j, ok] = pick[ok]
        avail[np.flatnonzero(ok), pick[ok]] = False
    return picks


def _check_request(s: Array, visible: BoolArray, rows: IntArray, kind: int, markers: int) -> None:
    P, L = visible.shape
    if s.ndim != 2 or s.shape != (P, 2 * L):
        raise VmjError(f"{s.shape[-1]} features do not make {L} markers of (u, v)")
    if kind not in CODE_NAMES or kind == NONE:
        raise VmjError(f"unknown outlier kind {kind}")
    check("markers", markers, CORRUPT_CONSTRAINTS["markers"])
    if markers > L:
        raise VmjError(f"cannot corrupt {markers} markers a row: the features make {L} markers")
    if rows.ndim != 1 or (rows.size and (rows.min() < 0 or rows.max() >= P)):
        raise VmjError(f"rows must be indices of the {P} rows")
    seen = np.zeros(P, dtype=bool)
    seen[rows] = True
    if np.count_nonzero(seen) != rows.size:
        raise VmjError("rows must be distinct")


def corrupt_rows(
    s: Array,
    visible: BoolArray,
    rows: IntArray,
    kind: int,
    rng: np.random.Generator,
    shift_px: float = 100.0,
    markers: int = 1,
) -> Corruption:
    """Corrupt ``markers`` markers (frame: every visible marker) in each of ``rows``.

    Each of the ``markers`` markers of a row is its own uniform draw among the row's
    eligible markers not drawn yet: its visible markers, or all of them if none is
    visible (swap: the visible markers of a row with at least two).  A row with fewer
    eligible markers than ``markers`` has all of them corrupted; a row a swap cannot
    change (fewer than two visible markers) is left as it is.  Occlusion sets a
    marker's (u, v) to 0 and its visibility to False; mistracking moves it by
    ``shift_px`` in a uniformly random direction, its own for each marker; frame moves
    every eligible marker of the row by one common ``shift_px`` shift in a uniformly
    random direction; swap gives a marker the (u, v) of its nearest other visible
    marker of the row (ties: the lowest index), read before the row was changed.
    Mistracking, frame and swap leave the visibility as it was: the tracker believes it
    sees the marker.  ``markers`` has no effect on frame outliers.

    The draws: ``rng.random((markers, n))`` for the markers (none for frame), then
    ``rng.uniform(0, 2 pi, (markers, n))`` for mistracking or ``(n,)`` for frame, so
    one marker a row draws exactly what it always did.
    """
    s = np.array(s, dtype=np.float64, copy=True)
    visible = np.array(visible, dtype=bool, copy=True)
    rows = np.asarray(rows, dtype=np.int64)
    _check_request(s, visible, rows, kind, markers)
    L = visible.shape[1]
    eligible = _eligible(visible[rows], kind)
    if kind == FRAME:
        mask = eligible
        angle = rng.uniform(0.0, 2 * np.pi, rows.size)
        shift = shift_px * np.column_stack([np.cos(angle), np.sin(angle)])
        block = s[rows].reshape(rows.size, L, 2)
        np.add(block, shift[:, None, :], out=block, where=mask[:, :, None])
        s[rows] = block.reshape(rows.size, 2 * L)
        first = np.argmax(mask, axis=1).astype(np.int64)
        return Corruption(
            s=s, visible=visible, rows=rows, markers=first, kind=kind, marker_mask=mask
        )
    picks = _draw_markers(eligible, rng.random((markers, rows.size)))
    if kind == MISTRACKING:
        angles = rng.uniform(0.0, 2 * np.pi, (markers, rows.size))
    elif kind == SWAP:
        before = s[rows].reshape(rows.size, L, 2)
        seen = visible[rows]
    for j in range(markers):
        ok = picks[j] >= 0
        r, m = rows[ok], picks[j, ok]
        if kind == OCCLUSION:
            s[r, 2 * m] = 0.0
            s[r, 2 * m + 1] = 0.0
            visible[r, m] = False
        elif kind == MISTRACKING:
            s[r, 2 * m] += shift_px * np.cos(angles[j, ok])
            s[r, 2 * m + 1] += shift_px * np.sin(angles[j, ok])
        else:
            uv = _nearest_other(before[ok], seen[ok], m)
            s[r, 2 * m] = uv[:, 0]
            s[r, 2 * m + 1] = uv[:, 1]
    mask = np.zeros((rows.size, L), dtype=bool)
    for j in range(markers):
        ok = picks[j] >= 0
        mask[np.flatnonzero(ok), picks[j, ok]] = True
    return Corruption(
        s=s, visible=visible, rows=rows, markers=picks[0], kind=kind, marker_mask=mask
    )


def _nearest_other(points: Array, visible: BoolArray, marker: IntArray) -> Array:
    """``(n, 2)``: for row ``i``, the (u, v) of the visible marker nearest to marker
    ``marker[i]`` other than itself (``points (n, L, 2)``; ties: the lowest index)."""
    n, L = visible.shape
    idx = np.arange(n)
    d = np.sum((points - points[idx, marker][:, None, :]) ** 2, axis=2)
    d[~visible | (np.arange(L)[None, :] == marker[:, None])] = np.inf
    nearest = np.argmin(d, axis=1)
    uv: Array = points[idx, nearest]
    return uv


def corrupt_fraction(
    s: Array,
    visible: BoolArray,
    fraction: float,
    kind: int,
    rng: np.random.Generator,
    shift_px: float = 100.0,
    candidates: IntArray | None = None,
    markers: int = 1,
) -> Corruption:
    """Pick exactly ``round(F * P)`` rows uniformly without replacement among the rows
    an outlier of ``kind`` can change (:func:`candidate_rows`, within ``candidates`` if
    given) and corrupt them (:func:`corrupt_rows`)."""
    P = s.shape[0]
    n = n_picked(fraction, P)
    pool = candidate_rows(np.asarray(visible, dtype=bool), kind, candidates)
    if n > pool.size:
        what = " with two visible markers" if kind == SWAP else ""
        raise VmjError(f"cannot pick {n} rows from {pool.size} candidates{what}")
    rows = rng.choice(pool, size=n, replace=False) if n else np.empty(0, np.int64)
    return corrupt_rows(s, visible, rows, kind, rng, shift_px, markers)

"""Outlier injection on feature arrays (the paper's Type-1 and Type-2 outliers).

Pure functions: arrays in, arrays out, randomness from the Generator passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.params import SEED, InstanceOf, Interval, OneOf, Table

__all__ = [
    "CORRUPT_CONSTRAINTS",
    "KINDS",
    "MISTRACKING",
    "NONE",
    "OCCLUSION",
    "Corruption",
    "corrupt_fraction",
    "corrupt_rows",
    "n_picked",
    "visible_from_features",
]

#: the ``outlier`` codes: clean, Type-1 (occlusion), Type-2 (mistracking)
NONE, OCCLUSION, MISTRACKING = 0, 1, 2
#: outlier kind by name (the ``type`` of ``vmj corrupt`` and of the servo's outliers)
KINDS = {"occlusion": OCCLUSION, "mistracking": MISTRACKING}

#: the rules (:mod:`vmj.params`) of the corruption parameters: the outlier ``type`` (a
#: name of :data:`KINDS`), the ``fraction`` F of the rows (``round(F * P)`` of them), the
#: ``seed`` of the draws, the mistracking ``shift_px`` and whether to corrupt ``again``
CORRUPT_CONSTRAINTS: Table = {
    "type": [OneOf(*KINDS)],
    "fraction": [Interval(float, 0, 1, closed="left")],
    "seed": SEED,
    "shift_px": [Interval(float, 0, None, closed="neither")],
    "again": [InstanceOf(bool)],
}


@dataclass
class Corruption:
    s: Array  # corrupted features (a copy)
    visible: BoolArray  # updated visibility (a copy)
    rows: IntArray  # picked rows, in the order they were drawn
    markers: IntArray  # the marker corrupted in each picked row
    kind: int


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


def corrupt_rows(
    s: Array,
    visible: BoolArray,
    rows: IntArray,
    kind: int,
    rng: np.random.Generator,
    shift_px: float = 100.0,
) -> Corruption:
    """Corrupt one marker in each of ``rows``.

    The marker is drawn uniformly among the row's visible markers (among all of
    them if none is visible), so every picked row really changes.  Occlusion sets
    its (u, v) to 0 and its visibility to False; mistracking moves it by
    ``shift_px`` in a uniformly random direction (visibility unchanged: the
    tracker believes it sees the marker).
    """
    s = np.array(s, dtype=np.float64, copy=True)
    visible = np.array(visible, dtype=bool, copy=True)
    L = visible.shape[1]
    if s.shape[1] != 2 * L:
        raise VmjError(f"{s.shape[1]} features do not make {L} markers of (u, v)")
    rows = np.asarray(rows, dtype=np.int64)
    u = rng.random(rows.size)
    vis_rows = visible[rows]
    counts = vis_rows.sum(axis=1)
    eligible = np.where(counts[:, None] > 0, vis_rows, True)
    # the k-th eligible marker with k = floor(u * count)
    k = np.floor(u * eligible.sum(axis=1)).astype(np.int64)
    csum = np.cumsum(eligible, axis=1)
    markers = np.argmax(csum > k[:, None], axis=1).astype(np.int64)
    if kind == OCCLUSION:
        s[rows, 2 * markers] = 0.0
        s[rows, 2 * markers + 1] = 0.0
        visible[rows, markers] = False
    elif kind == MISTRACKING:
        angle = rng.uniform(0.0, 2 * np.pi, rows.size)
        s[rows, 2 * markers] += shift_px * np.cos(angle)
        s[rows, 2 * markers + 1] += shift_px * np.sin(angle)
    else:
        raise VmjError(f"unknown outlier kind {kind}")
    return Corruption(s=s, visible=visible, rows=rows, markers=markers, kind=kind)


def corrupt_fraction(
    s: Array,
    visible: BoolArray,
    fraction: float,
    kind: int,
    rng: np.random.Generator,
    shift_px: float = 100.0,
    candidates: IntArray | None = None,
) -> Corruption:
    """Pick exactly ``round(F * P)`` rows uniformly without replacement (among
    ``candidates`` if given) and corrupt one marker in each."""
    P = s.shape[0]
    n = n_picked(fraction, P)
    pool = np.arange(P, dtype=np.int64) if candidates is None else np.asarray(candidates, np.int64)
    if n > pool.size:
        raise VmjError(f"cannot pick {n} rows from {pool.size} candidates")
    rows = rng.choice(pool, size=n, replace=False) if n else np.empty(0, np.int64)
    return corrupt_rows(s, visible, rows, kind, rng, shift_px)

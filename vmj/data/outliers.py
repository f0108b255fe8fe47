"""Outlier injection on feature arrays: the paper's Type-1 and Type-2 outliers and beyond.

Every outlier kind is one :class:`OutlierKind` in the registry :data:`KINDS`: its name,
the code it writes into a file's ``outlier`` column, its label in reports, which rows
and markers it may pick and what it does to them.  ``vmj corrupt --type``, the servo's
``KIND:F@T`` outliers (memory and live), the rules of the parameters, the counts by
code, the reports and the sweeps all read the registry, so a new kind is one subclass
here decorated with :func:`register` (and a row of ``docs/data-format.md``).  The kinds
act on picked rows of a feature array ``s (P, 2L)`` (``u0, v0, u1, v1, ...``) and its
visibility ``visible (P, L)``: occlusion (Type-1), mistracking (Type-2), frame (the
whole frame shifted), swap (a marker in its neighbour's place) and impulsive noise.
Pure functions: arrays in, arrays out, randomness from the Generator passed in.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import ClassVar, TypeVar

import numpy as np

from vmj import plugins
from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.params import SEED, InstanceOf, Interval, OneOf, Table, check

__all__ = [
    "CORRUPT_CONSTRAINTS",
    "FRAME",
    "KINDS",
    "MISTRACKING",
    "NONE",
    "OCCLUSION",
    "SWAP",
    "Corruption",
    "OutlierKind",
    "Picked",
    "candidate_rows",
    "code_names",
    "corrupt_fraction",
    "corrupt_rows",
    "kind_label",
    "n_picked",
    "outlier_counts",
    "outlier_kind",
    "register",
    "visible_from_features",
]

#: the ``outlier`` code of a clean row (every kind has its own code, 1 to 127)
NONE = 0
_COUNT = ("no", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine")


@dataclass
class Picked:
    """The picked rows of a corruption, which a kind's :meth:`OutlierKind.corrupt` changes."""

    uv: Array  # (n, L, 2): their features (u, v) by marker
    vis: BoolArray  # (n, L): their visibility
    picks: IntArray  # (draws, n): the marker of each draw, -1 when none was left (frame: none)
    mask: BoolArray  # (n, L): the markers picked


class OutlierKind:
    """One kind of outlier: what it is called, its code, and what it does to a row.

    A kind picks rows (:meth:`can_change`: those with at least :attr:`min_visible`
    visible markers), then markers in each picked row (:meth:`eligible`; with
    :attr:`per_marker`, ``markers`` of them a row, each its own draw; without, every
    eligible marker), then changes them (:meth:`corrupt`).  Subclass it, set the class
    attributes, write :meth:`corrupt` and decorate the class with :func:`register`.
    """

    #: the name: ``vmj corrupt --type NAME``, the servo's ``NAME:F@T``, the files' ``type``
    name: ClassVar[str]
    #: the code written into the ``outlier`` column of the rows it corrupted (1 to 127)
    code: ClassVar[int]
    #: its title in reports (a figure's panel, a table's heading)
    label: ClassVar[str]
    #: what it does, in a few words: ``--type``'s help reads ``NAME (HELP)``
    help: ClassVar[str]
    #: it moves markers by ``shift_px`` (the ``corrupt`` step records ``shift_px``)
    shifts: ClassVar[bool] = False
    #: ``markers`` markers a row, each its own draw; False: every eligible marker
    per_marker: ClassVar[bool] = True
    #: the visible markers a row needs for this kind to change it
    min_visible: ClassVar[int] = 0
    #: it is older than ``--markers``: its step omits ``markers`` for one marker a row,
    #: as the files written before the option did
    legacy_markers: ClassVar[bool] = False

    def __repr__(self) -> str:
        return f"<outlier kind {self.name!r} (code {self.code})>"

    @property
    def need(self) -> str:
        """What a row needs to be picked, in words (``"two visible markers"``; ``""``)."""
        n = self.min_visible
        if n == 0:
            return ""
        return f"{_COUNT[n] if n < len(_COUNT) else n} visible marker{'s' if n > 1 else ''}"

    def can_change(self, visible: BoolArray) -> BoolArray:
        """The rows of ``visible (n, L)`` this kind can change."""
        ok: BoolArray = np.count_nonzero(visible, axis=1) >= self.min_visible
        return ok

    def eligible(self, vis_rows: BoolArray) -> BoolArray:
        """The markers of each row it may pick: the visible ones, or all of them when
        none is visible (so a picked row really changes); with :attr:`min_visible`, the
        visible ones of the rows with that many (no marker of any other row)."""
        counts = vis_rows.sum(axis=1)
        if self.min_visible:
            ok: BoolArray = vis_rows & (counts >= self.min_visible)[:, None]
            return ok
        eligible: BoolArray = np.where(counts[:, None] > 0, vis_rows, True)
        return eligible

    def corrupt(self, rows: Picked, rng: np.random.Generator, shift_px: float) -> None:
        """Change the picked ``rows`` in place (:class:`Picked`); further draws come from
        ``rng``, after those of the rows and the markers."""
        raise NotImplementedError


#: the registry: every outlier kind by name, in the order they were registered
KINDS: dict[str, OutlierKind] = {}

_K = TypeVar("_K", bound=type[OutlierKind])
_NAME = re.compile(r"[a-z][a-z0-9_-]*")


def register(cls: _K) -> _K:
    """Class decorator: add an instance of ``cls`` to :data:`KINDS` under its name.

    The name is lower-case letters, digits, ``_`` and ``-`` (it is typed in the servo's
    ``KIND:F@T`` grammar), not ``none``; the code is new and fits the int8 column.
    """
    kind = cls()
    if not _NAME.fullmatch(kind.name) or kind.name == "none":
        raise ValueError(f"outlier kind name {kind.name!r}: lower-case [a-z0-9_-], not 'none'")
    if kind.name in KINDS:
        raise ValueError(f"outlier kind {kind.name!r} is already registered")
    if not 1 <= kind.code <= 127 or kind.code in code_names():
        raise ValueError(f"outlier kind {kind.name!r}: code {kind.code} is taken or not 1-127")
    KINDS[kind.name] = kind
    return cls


def outlier_kind(name: str) -> OutlierKind:
    """The registered kind called ``name``; any other name is a broken ``kind`` rule."""
    check("kind", name, CORRUPT_CONSTRAINTS["kind"])
    return KINDS[name]


def kind_label(name: str) -> str:
    """A report's title for ``name``: its kind's label, else the name as written."""
    kind = KINDS.get(name)
    return kind.label if kind is not None else name


def code_names() -> dict[int, str]:
    """The name of every ``outlier`` code, ``none`` for clean rows."""
    return {NONE: "none", **{k.code: name for name, k in KINDS.items()}}


@register
class Occlusion(OutlierKind):
    """Type-1: each picked marker's (u, v) set to 0 and its visibility to False."""

    name = "occlusion"
    code = 1
    label = "Type-1 (occlusion)"
    help = "Type-1: a marker lost"
    legacy_markers = True

    def corrupt(self, rows: Picked, rng: np.random.Generator, shift_px: float) -> None:
        rows.uv[rows.mask] = 0.0
        rows.vis[rows.mask] = False


@register
class Mistracking(OutlierKind):
    """Type-2: each picked marker moved by ``shift_px``, each in its own uniformly random
    direction (``rng.uniform(0, 2 pi, (markers, n))``); the tracker still sees it."""

    name = "mistracking"
    code = 2
    label = "Type-2 (mistracking)"
    help = "Type-2: a marker moved"
    shifts = True
    legacy_markers = True

    def corrupt(self, rows: Picked, rng: np.random.Generator, shift_px: float) -> None:
        angles = rng.uniform(0.0, 2 * np.pi, rows.picks.shape)
        for j, pick in enumerate(rows.picks):
            ok = pick >= 0
            i, m = np.flatnonzero(ok), pick[ok]
            rows.uv[i, m, 0] += shift_px * np.cos(angles[j, ok])
            rows.uv[i, m, 1] += shift_px * np.sin(angles[j, ok])


@register
class Frame(OutlierKind):
    """Every eligible marker of the row moved by one common ``shift_px`` shift in a
    uniformly random direction (``rng.uniform(0, 2 pi, (n,))``): a stale frame, a jolt."""

    name = "frame"
    code = 3
    label = "whole-frame shift"
    help = "every visible marker moved together"
    shifts = True
    per_marker = False

    def corrupt(self, rows: Picked, rng: np.random.Generator, shift_px: float) -> None:
        angle = rng.uniform(0.0, 2 * np.pi, rows.uv.shape[0])
        shift = shift_px * np.column_stack([np.cos(angle), np.sin(angle)])
        np.add(rows.uv, shift[:, None, :], out=rows.uv, where=rows.mask[:, :, None])


@register
class Swap(OutlierKind):
    """Each picked marker takes the (u, v) of its nearest other visible marker of the row
    (ties: the lowest index), read before the row was changed: template confusion."""

    name = "swap"
    code = 4
    label = "marker swap"
    help = "a marker takes its nearest visible neighbour's place"
    min_visible = 2

    def corrupt(self, rows: Picked, rng: np.random.Generator, shift_px: float) -> None:
        before = rows.uv.copy()
        for pick in rows.picks:
            ok = pick >= 0
            rows.uv[np.flatnonzero(ok), pick[ok]] = _nearest_other(
                before[ok], rows.vis[ok], pick[ok]
            )


@register
class Impulsive(OutlierKind):
    """Impulses (the RMCKF code's bimodal mixture): each u, v of every eligible marker gets
    ``+-shift_px`` (``rng.choice``) plus ``N(0, shift_px / 20)`` (``rng.normal``)."""

    name, code, label, shifts, per_marker = "impulsive", 5, "impulsive noise", True, False
    help = "every marker's u and v hit by +-shift impulses"

    def corrupt(self, rows: Picked, rng: np.random.Generator, shift_px: float) -> None:
        kick = rng.choice(np.array([-1.0, 1.0]), rows.uv.shape) * shift_px
        kick += rng.normal(0.0, shift_px / 20.0, rows.uv.shape)
        np.add(rows.uv, kick, out=rows.uv, where=rows.mask[:, :, None])


plugins.extend("vmj.outlier_kinds", KINDS, OutlierKind, lambda k: register(type(k)))  # plugins

#: the kinds of the paper and beyond, by their registered instances
OCCLUSION, MISTRACKING, FRAME, SWAP = (
    KINDS[n] for n in ("occlusion", "mistracking", "frame", "swap")
)


class _RegisteredKind(OneOf):
    """``OneOf`` the names in :data:`KINDS`, read at each check (a kind registered later,
    or by a test, is admitted at once)."""

    def __init__(self) -> None:
        pass

    @property
    def values(self) -> tuple[str, ...]:
        return tuple(KINDS)


#: the rules (:mod:`vmj.params`) of the corruption parameters: the outlier ``kind`` (a
#: name of :data:`KINDS`; ``vmj corrupt --type``), the ``fraction`` F of the rows
#: (``round(F * P)`` of them), the ``seed`` of the draws, the ``shift_px`` of kinds that
#: shift markers, the ``markers`` corrupted in each row and whether to corrupt ``again``
CORRUPT_CONSTRAINTS: Table = {
    "kind": [_RegisteredKind()],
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
    kind: OutlierKind
    marker_mask: BoolArray  # (rows, L): the markers corrupted in each picked row


def visible_from_features(s: Array) -> BoolArray:
    """Markers whose ``(u, v)`` is not exactly ``(0, 0)`` (``s (..., M)`` to ``(..., M // 2)``):
    the lost-marker convention (the sources and occlusion set a lost marker's to 0)."""
    vis: BoolArray = ~((s[..., 0::2] == 0.0) & (s[..., 1::2] == 0.0))
    return vis


def n_picked(fraction: float, n_rows: int) -> int:
    """``round(F * P)``, halves rounded up (not Python's round-half-to-even)."""
    return int(np.floor(fraction * n_rows + 0.5))


def outlier_counts(outlier: IntArray) -> dict[str, int]:
    """Rows of each ``outlier`` code, by name (:func:`code_names`), every code listed."""
    codes = np.asarray(outlier, dtype=np.int64)
    names = code_names()
    unknown = np.setdiff1d(codes, list(names))
    if unknown.size:
        raise VmjError(f"unknown outlier code {int(unknown[0])} in the outlier column")
    return {name: int(np.count_nonzero(codes == code)) for code, name in names.items()}


def candidate_rows(
    visible: BoolArray, kind: OutlierKind, candidates: IntArray | None = None
) -> IntArray:
    """The rows (among ``candidates``, default all) that an outlier of ``kind`` can change
    (:meth:`OutlierKind.can_change`: every row, for swap those with two visible markers)."""
    pool = np.arange(visible.shape[0]) if candidates is None else np.asarray(candidates)
    pool = pool.astype(np.int64)
    if kind.min_visible:
        pool = pool[kind.can_change(visible[pool])]
    return pool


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


def _check_request(
    s: Array, visible: BoolArray, rows: IntArray, kind: OutlierKind, markers: int
) -> None:
    P, L = visible.shape
    if s.ndim != 2 or s.shape != (P, 2 * L):
        raise VmjError(f"{s.shape[-1]} features do not make {L} markers of (u, v)")
    if not isinstance(kind, OutlierKind):
        raise VmjError(f"unknown outlier kind {kind!r}: give one of vmj.data.outliers.KINDS")
    check("markers", markers, CORRUPT_CONSTRAINTS["markers"])
    if markers > L:
        raise VmjError(f"cannot corrupt {markers} markers a row: the features make {L} markers")
    if rows.ndim != 1 or (rows.size and (rows.min() < 0 or rows.max() >= P)):
        raise VmjError(f"rows must be indices of the {P} rows")
    if np.unique(rows).size != rows.size:
        raise VmjError("rows must be distinct")


def corrupt_rows(
    s: Array,
    visible: BoolArray,
    rows: IntArray,
    kind: OutlierKind,
    rng: np.random.Generator,
    shift_px: float = 100.0,
    markers: int = 1,
) -> Corruption:
    """Corrupt ``markers`` markers (frame: every visible marker) in each of ``rows``.

    Each of the ``markers`` markers of a row is its own uniform draw among the row's
    eligible markers not drawn yet (:meth:`OutlierKind.eligible`): its visible markers,
    or all of them if none is visible (swap: the visible markers of a row with at least
    two).  A row with fewer eligible markers than ``markers`` has all of them corrupted;
    a row a swap cannot change (fewer than two visible markers) is left as it is.  A
    kind without :attr:`~OutlierKind.per_marker` (frame) takes every eligible marker
    and ignores ``markers``.  What each kind then does is its
    :meth:`~OutlierKind.corrupt` (occlusion: (u, v) to 0, visibility False;
    mistracking: each moved by ``shift_px`` its own way; frame: all moved by one common
    shift; swap: the nearest other visible marker's (u, v)); every kind but occlusion
    leaves the visibility as it was: the tracker believes it sees the marker.

    The draws: ``rng.random((markers, n))`` for the markers (none for frame), then the
    kind's own (``rng.uniform(0, 2 pi, (markers, n))`` for mistracking, ``(n,)`` for
    frame), so one marker a row draws exactly what it always did.
    """
    s = np.array(s, dtype=np.float64, copy=True)
    visible = np.array(visible, dtype=bool, copy=True)
    rows = np.asarray(rows, dtype=np.int64)
    _check_request(s, visible, rows, kind, markers)
    n, L = rows.size, visible.shape[1]
    eligible = kind.eligible(visible[rows])
    if kind.per_marker:
        picks = _draw_markers(eligible, rng.random((markers, n)))
        mask = np.zeros((n, L), dtype=bool)
        for j in range(markers):
            ok = picks[j] >= 0
            mask[np.flatnonzero(ok), picks[j, ok]] = True
        first = picks[0]
    else:
        picks, mask = np.empty((0, n), dtype=np.int64), eligible
        first = np.argmax(mask, axis=1).astype(np.int64)
    picked = Picked(s[rows].reshape(n, L, 2), visible[rows], picks, mask)
    kind.corrupt(picked, rng, shift_px)
    s[rows] = picked.uv.reshape(n, 2 * L)
    visible[rows] = picked.vis
    return Corruption(s=s, visible=visible, rows=rows, markers=first, kind=kind, marker_mask=mask)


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
    kind: OutlierKind,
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
        what = f" with {kind.need}" if kind.need else ""
        raise VmjError(f"cannot pick {n} rows from {pool.size} candidates{what}")
    rows = rng.choice(pool, size=n, replace=False) if n else np.empty(0, np.int64)
    return corrupt_rows(s, visible, rows, kind, rng, shift_px, markers)

"""``vmj corrupt`` as a library call: inject outliers (:mod:`vmj.data.outliers`) into a table."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.data import io
from vmj.data.outliers import (
    CORRUPT_CONSTRAINTS,
    NONE,
    OutlierKind,
    candidate_rows,
    corrupt_fraction,
    n_picked,
    outlier_kind,
)
from vmj.errors import ParameterError, VmjError
from vmj.params import validate

__all__ = ["corrupt_table"]


def corrupt_table(
    table: io.Table,
    kind: str,
    fraction: float,
    seed: int,
    shift_px: float = 100.0,
    again: bool = False,
    markers: int = 1,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Columns of the corrupted table and the provenance step.

    ``kind`` is the outlier kind (a name of :data:`vmj.data.outliers.KINDS`; the
    ``type`` of the step), ``markers`` the markers corrupted in each picked row (at most
    the table's markers; ignored by ``frame``, which moves every visible marker); the
    rules of the parameters are :data:`vmj.data.outliers.CORRUPT_CONSTRAINTS` and what
    each kind does is its :class:`~vmj.data.outliers.OutlierKind`.  Every column is
    carried over unchanged except the corrupted ``s_*`` values, the corrupted markers'
    ``visible_*`` (occlusion) and the new ``outlier`` and ``s_clean_*`` columns.  A kind
    that needs visible markers (swap: two) draws its rows among the rows that have them.

    Corrupting a corrupted file is refused unless ``again``: then the new rows are
    drawn among the rows still clean, ``round(F * P)`` of them (P all rows),
    ``s_clean_*`` keeps the values from before the first corruption, and
    ``outlier`` records the newest kind in the newly corrupted rows.
    """
    validate(
        {
            "kind": kind,
            "fraction": fraction,
            "seed": seed,
            "shift_px": shift_px,
            "markers": markers,
            "again": again,
        },
        CORRUPT_CONSTRAINTS,
    )
    P, M = table.n_rows, table.n_features
    if M % 2:
        raise VmjError(f"{table.path}: {M} feature columns do not make (u, v) pairs")
    L = M // 2
    s = table.s
    io.check_finite(s, f"{table.path}: feature columns s_*")
    vis = table.visible
    if vis is None:
        vis = np.ones((P, L), dtype=bool)
    elif vis.shape[1] != L:
        raise VmjError(f"{table.path}: {vis.shape[1]} visible_* columns for {L} markers")
    if markers > L:
        raise ParameterError("markers", markers, f"at most {L}, the markers of {table.path}")
    already = "outlier" in table.columns
    if already and not again:
        raise ParameterError(
            "again",
            again,
            f"True to corrupt {table.path} further: it is already corrupted "
            "(it has an 'outlier' column)",
        )
    outlier = np.asarray(table.columns["outlier"], np.int8) if already else np.zeros(P, np.int8)
    candidates = np.flatnonzero(outlier == NONE)
    n = n_picked(fraction, P)
    if n > candidates.size:
        raise VmjError(
            f"cannot corrupt {n} rows: only {candidates.size} of {P} rows are still clean"
        )
    what = outlier_kind(kind)
    if what.need and n > (m := candidate_rows(vis, what, candidates).size):
        raise VmjError(
            f"cannot corrupt {n} rows by {kind}: only {m} of {P} rows are clean and have "
            f"{what.need}"
        )
    rng = np.random.default_rng(seed)
    result = corrupt_fraction(s, vis, fraction, what, rng, shift_px, candidates, markers)
    outlier = outlier.copy()
    outlier[result.rows] = what.code
    clean = table.matrix(table.indexed("s_clean")) if already else s
    cols = _corrupted_columns(table, result.s, result.visible, outlier, clean)
    step = {
        "step": "corrupt",
        "type": kind,
        "fraction": fraction,
        "rows_corrupted": int(n),
        "shift_px": shift_px if what.shifts else None,
        **_markers_entry(what, markers),
        "seed": seed,
        "again": again,
        "inputs": {"input": {"path": table.path, "hash": io.file_hash(table.path)}},
    }
    return cols, step


def _markers_entry(kind: OutlierKind, markers: int) -> dict[str, int | None]:
    """The step's ``markers``: absent for one marker of a kind older than the option
    (occlusion, mistracking: as the files written before it), None for a kind that
    takes every eligible marker (frame: every visible marker)."""
    if not kind.per_marker:
        return {"markers": None}
    if markers == 1 and kind.legacy_markers:
        return {}
    return {"markers": markers}


def _corrupted_columns(
    table: io.Table,
    s: Array,
    visible: BoolArray,
    outlier: NDArray[np.int8],
    clean: Array,
) -> dict[str, np.ndarray]:
    """``table``'s columns in their order with new ``s_*`` and ``visible_*`` values, then
    ``outlier`` and ``s_clean_*`` (replacing the old ones)."""
    cols: dict[str, np.ndarray] = {}
    for name, values in table.columns.items():
        if name == "outlier" or name.startswith("s_clean_"):
            continue
        cols[name] = values
    for i, name in enumerate(table.indexed("s")):
        cols[name] = s[:, i]
    for i, name in enumerate(table.indexed("visible")):
        cols[name] = visible[:, i]
    cols["outlier"] = outlier
    for i, name in enumerate(io.clean_columns(s.shape[1])):
        cols[name] = clean[:, i]
    return cols

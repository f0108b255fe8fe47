"""``vmj corrupt`` as a library call: inject Type-1 / Type-2 outliers into a table."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array, BoolArray
from vmj.data import io
from vmj.data.outliers import CORRUPT_CONSTRAINTS, KINDS, NONE, corrupt_fraction, n_picked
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
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Columns of the corrupted table and the provenance step.

    ``kind`` is the outlier ``type`` (``occlusion`` or ``mistracking``); the rules of
    the parameters are :data:`vmj.data.outliers.CORRUPT_CONSTRAINTS`.  Every column is
    carried over unchanged except the corrupted ``s_*`` values, the corrupted
    markers' ``visible_*`` (occlusion) and the new ``outlier`` and ``s_clean_*``
    columns.

    Corrupting a corrupted file is refused unless ``again``: then the new rows are
    drawn among the rows still clean, ``round(F * P)`` of them (P all rows),
    ``s_clean_*`` keeps the values from before the first corruption, and
    ``outlier`` records the newest kind in the newly corrupted rows.
    """
    validate(
        {"type": kind, "fraction": fraction, "seed": seed, "shift_px": shift_px, "again": again},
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
    rng = np.random.default_rng(seed)
    result = corrupt_fraction(s, vis, fraction, KINDS[kind], rng, shift_px, candidates)
    outlier = outlier.copy()
    outlier[result.rows] = KINDS[kind]
    clean = table.matrix(table.indexed("s_clean")) if already else s
    cols = _corrupted_columns(table, result.s, result.visible, outlier, clean)
    step = {
        "step": "corrupt",
        "type": kind,
        "fraction": fraction,
        "rows_corrupted": int(n),
        "shift_px": shift_px if kind == "mistracking" else None,
        "seed": seed,
        "again": again,
        "inputs": {"input": {"path": table.path, "hash": io.file_hash(table.path)}},
    }
    return cols, step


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

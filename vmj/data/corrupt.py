"""``vmj corrupt`` as a library call: inject Type-1 / Type-2 outliers into a table."""

from __future__ import annotations

from typing import Any

import numpy as np

from vmj.data import io
from vmj.data.outliers import KINDS, NONE, corrupt_fraction, n_picked
from vmj.errors import VmjError


def corrupt_table(
    table: io.Table,
    kind: str,
    fraction: float,
    seed: int,
    shift_px: float = 100.0,
    again: bool = False,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Columns of the corrupted table and the provenance step.

    Every column is carried over unchanged except the corrupted ``s_*`` values,
    the corrupted markers' ``visible_*`` (occlusion) and the new ``outlier`` and
    ``s_clean_*`` columns.

    Corrupting a corrupted file is refused unless ``again``: then the new rows are
    drawn among the rows still clean, ``round(F * P)`` of them (P all rows),
    ``s_clean_*`` keeps the values from before the first corruption, and
    ``outlier`` records the newest kind in the newly corrupted rows.
    """
    if kind not in KINDS:
        raise VmjError(f"unknown --type {kind!r}; choose occlusion or mistracking")
    if not (0.0 <= fraction < 1.0):
        raise VmjError(f"--fraction must be in [0, 1), got {fraction}")
    if not (np.isfinite(shift_px) and shift_px > 0):
        raise VmjError(f"--shift-px must be > 0, got {shift_px}")
    if seed < 0:
        raise VmjError(f"--seed must be >= 0, got {seed}")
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
        raise VmjError(
            f"{table.path} is already corrupted (it has an 'outlier' column); "
            "pass --again to corrupt more of its clean rows"
        )
    outlier = np.asarray(table.columns["outlier"], np.int8) if already else np.zeros(P, np.int8)
    candidates = np.flatnonzero(outlier == NONE)
    n = n_picked(fraction, P)
    if n > candidates.size:
        raise VmjError(f"cannot corrupt {n} rows: only {candidates.size} of {P} rows are still clean")
    rng = np.random.default_rng(seed)
    result = corrupt_fraction(s, vis, fraction, KINDS[kind], rng, shift_px, candidates)
    outlier = outlier.copy()
    outlier[result.rows] = KINDS[kind]

    cols: dict[str, np.ndarray] = {}
    s_names = table.indexed("s")
    v_names = table.indexed("visible")
    for name, values in table.columns.items():
        if name in ("outlier",) or name.startswith("s_clean_"):
            continue
        cols[name] = values
    for i, name in enumerate(s_names):
        cols[name] = result.s[:, i]
    for i, name in enumerate(v_names):
        cols[name] = result.visible[:, i]
    cols["outlier"] = outlier
    clean = table.matrix(table.indexed("s_clean")) if already else s
    for i, name in enumerate(io.clean_columns(M)):
        cols[name] = clean[:, i]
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

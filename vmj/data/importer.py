"""``vmj import`` as a library call: a foreign log (CSV, TSV, NPZ, Parquet) into the contract.

A robot's own log names its columns as it likes (``joint_1_deg``, ``marker3_u``, ...).
:func:`import_log` reads it, picks the joint, feature, reference-Jacobian and visibility
columns by name or glob, checks them (numbers, no missing values, shapes) and returns the
columns of a standard visual-motor table (``q_*`` in rad, ``s_*`` in px, ``visible_*``,
``J_*``; see ``docs/data-format.md``) with the provenance step of the import.

- Names: each item of a selection is a column name (NPZ: an array name) or a glob
  (``joint_*``, ``m?_u``, matched case-sensitively).  A glob's matches are taken in natural
  order (``joint_2`` before ``joint_10``); the items in the order given.
- NPZ arrays: a 1-D array ``(P,)`` is one column; a 2-D array ``(P, k)`` is k columns
  (``name[:, 0]`` ...); a reference array may also be ``(P, M, N)`` (flattened row-major).
- The reference Jacobian is M x N columns in row-major order: ``J_i_j`` = ds_i/dq_j with i
  over features and j over joints (``J_0_0, J_0_1, ..., J_0_{N-1}, J_1_0, ...``), px/rad.
- Missing values: an empty cell, ``NA``, ``NaN``, ``null``, ``None`` (any case) or an
  infinite value in a selected column.  A missing *feature* of a (u, v) pair (an even
  number of feature columns) is a lost marker: the marker is written not visible, its
  features 0, and the row is kept (``visible_*`` columns are written; the step counts
  ``markers_lost``).  A row with any other missing value (a joint, a visibility, a
  reference cell, or a feature of an odd number of feature columns) is an error naming
  the column and the row, unless ``drop_missing`` (then it is dropped and counted).
  Features of a marker whose visibility is false are not read: they are written as 0
  (the contract's lost feature), so a log may leave them empty.
- ``degrees``: the joint columns are in degrees; q is written as q_deg * pi / 180.

Rows are numbered from 0 in the order of the log (the ``sample`` column of the output
keeps each row's number); a CSV/TSV error also gives the line of the file.
"""

from __future__ import annotations

import fnmatch
import math
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray
from vmj.data import io
from vmj.data._logs import FORMATS, Log, read_log
from vmj.errors import ParameterError, VmjError
from vmj.params import InstanceOf, OneOf, Table, validate

__all__ = [
    "FORMATS",
    "IMPORT_CONSTRAINTS",
    "MISSING",
    "import_log",
    "natural_key",
    "pick_names",
    "select",
]

#: cell texts read as a missing value (compared in lower case, spaces stripped)
MISSING = frozenset({"", "na", "nan", "null", "none"})

_TRUE = frozenset({"true", "t", "yes", "y"})
_FALSE = frozenset({"false", "f", "no", "n"})

IMPORT_CONSTRAINTS: Table = {
    "format": [OneOf(*FORMATS), None],
    "degrees": [InstanceOf(bool)],
    "drop_missing": [InstanceOf(bool)],
}

_SHOWN = 8  # column names listed in a "no such column" message


def natural_key(name: str) -> tuple[tuple[int, str], ...]:
    """Sort key putting ``joint_2`` before ``joint_10`` (digit runs compare as numbers)."""
    return tuple((int(p), "") if p.isdigit() else (-1, p) for p in re.split(r"(\d+)", name))


# ---------------------------------------------------------------------------- selection


def pick_names(
    available: Sequence[str],
    items: Sequence[str],
    where: str,
    what: str,
    listing: str,
    role: str = "",
) -> list[str]:
    """The names ``items`` pick among ``available``, in order: a name itself, or a glob
    (``*?[``) expanded in natural order; each picked once.  Errors start with ``where``,
    call the names ``what`` (and say ``for role``) and end with ``(listing)``."""
    for_role = f" for {role}" if role else ""
    out: list[str] = []
    for item in items:
        if item in available:
            out.append(item)
        elif any(c in item for c in "*?["):
            matches = [n for n in available if fnmatch.fnmatchcase(n, item)]
            if not matches:
                raise VmjError(
                    f"{where}: {role or what} pattern {item!r} matches no {what} ({listing})"
                )
            out.extend(sorted(matches, key=natural_key))
        else:
            raise VmjError(f"{where}: no {what} {item!r}{for_role} ({listing})")
    for i, name in enumerate(out):
        if name in out[:i]:
            raise VmjError(f"{where}: {what} {name!r} is selected twice{for_role}")
    return out


def _resolve(log: Log, items: Sequence[str], role: str) -> list[str]:
    """The names ``items`` pick, in order (globs expanded in natural order)."""
    names = list(log.columns)
    what = "array" if log.format == "npz" else "column"
    return pick_names(names, items, str(log.path), what, _listed(names), role)


def _listed(names: list[str]) -> str:
    shown = ", ".join(names[:_SHOWN])
    more = f", ... ({len(names)} in all)" if len(names) > _SHOWN else ""
    return f"the file has {shown}{more}"


@dataclass(frozen=True)
class _Block:
    """Selected columns of one role: values (P, k) as float64 (NaN missing), labels."""

    values: Array
    labels: list[str]


def select(log: Log, items: Sequence[str], role: str, *, boolean: bool = False) -> _Block:
    """The columns ``items`` of ``log`` as a float64 block; NaN marks a missing value.

    ``boolean`` reads visibility: true/false/yes/no cells or numbers (non-zero is true).
    """
    names = _resolve(log, items, role)
    parts: list[Array] = []
    labels: list[str] = []
    for name in names:
        block, labs = _as_block(log, name, role, boolean)
        parts.append(block)
        labels.extend(labs)
    rows = {p.shape[0] for p in parts}
    if len(rows) > 1:
        sizes = ", ".join(f"{n!r}: {p.shape[0]}" for n, p in zip(names, parts, strict=True))
        raise VmjError(f"{log.path}: the {role} arrays differ in length ({sizes})")
    return _Block(np.column_stack(parts) if parts else np.empty((0, 0)), labels)


def _as_block(log: Log, name: str, role: str, boolean: bool) -> tuple[Array, list[str]]:
    raw = log.columns[name]
    if log.format in ("csv", "tsv"):
        return _parse_cells(log, name, raw, boolean)[:, None], [name]
    if log.format == "parquet":
        return _arrow_floats(log, name, raw)[:, None], [name]
    arr = np.asarray(raw)
    if arr.dtype.kind not in "biuf":
        raise VmjError(f"{log.path}: array {name!r} is {arr.dtype}, expected numbers")
    if arr.ndim == 1:
        return arr.astype(np.float64)[:, None], [name]
    if arr.ndim == 2 or (arr.ndim > 2 and role == "reference"):
        flat = arr.reshape(arr.shape[0], -1).astype(np.float64)
        labels = [f"{name}[:, {', '.join(map(str, idx))}]" for idx in np.ndindex(*arr.shape[1:])]
        return flat, labels
    allowed = "1-D (P,) or 2-D (P, k)" + (", or (P, M, N)" if role == "reference" else "")
    raise VmjError(
        f"{log.path}: array {name!r} for {role} has shape {arr.shape}, expected {allowed}"
    )


def _parse_cells(log: Log, name: str, cells: np.ndarray, boolean: bool) -> Array:
    text = np.char.strip(cells)
    lower = np.char.lower(text)
    out = np.full(text.shape, np.nan)
    todo = ~np.isin(lower, list(MISSING))
    if boolean:
        true, false = np.isin(lower, list(_TRUE)), np.isin(lower, list(_FALSE))
        out[true], out[false] = 1.0, 0.0
        todo &= ~(true | false)
    try:
        out[todo] = text[todo].astype(np.float64)
    except ValueError:  # find the first cell that is not a number (or parse one by one)
        for i in np.flatnonzero(todo):
            try:
                out[i] = float(text[i])
            except ValueError:
                raise VmjError(
                    f"{log.path}: column {name!r}, row {i}{_line(log, int(i))}: "
                    f"{str(cells[i])!r} is not a number"
                ) from None
    return out


def _arrow_floats(log: Log, name: str, column: Any) -> Array:
    import pyarrow as pa

    kind = column.type
    if not (pa.types.is_floating(kind) or pa.types.is_integer(kind) or pa.types.is_boolean(kind)):
        raise VmjError(f"{log.path}: column {name!r} is {kind}, expected numbers")
    values = column.cast(pa.float64()).to_numpy(zero_copy_only=False)  # nulls become NaN
    return np.asarray(values, dtype=np.float64)


def _line(log: Log, row: int) -> str:
    return f" (line {log.lines[row]})" if log.lines is not None else ""


# ------------------------------------------------------------------------------ import


def import_log(
    path: str | os.PathLike[str],
    joints: Sequence[str],
    features: Sequence[str],
    reference: Sequence[str] | None = None,
    visible: Sequence[str] | None = None,
    *,
    format: str | None = None,
    degrees: bool = False,
    drop_missing: bool = False,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The columns of the standard table read from the log at ``path``, and the step.

    ``joints``, ``features`` (and optionally ``reference``, ``visible``) are lists of
    column names or globs (see the module's notes).  The rules of ``format``,
    ``degrees``, ``drop_missing`` are :data:`IMPORT_CONSTRAINTS`.
    """
    validate(
        {"format": format, "degrees": degrees, "drop_missing": drop_missing}, IMPORT_CONSTRAINTS
    )
    for role, items in (("joints", joints), ("features", features)):
        if not items:
            raise ParameterError(role, list(items), "a non-empty list of column names or globs")
    log = read_log(path, format)
    blocks = {
        "joints": select(log, joints, "joints"),
        "features": select(log, features, "features"),
    }
    if reference:
        blocks["reference"] = select(log, reference, "reference")
    if visible:
        blocks["visible"] = select(log, visible, "visible", boolean=True)
    _check_roles(log, blocks)
    P = _rows(log, blocks)
    q, s = blocks["joints"].values, blocks["features"].values.copy()
    N, M = q.shape[1], s.shape[1]
    vis = _visibility(log, blocks, s)
    vis, n_lost = _nan_as_lost(s, vis)
    J = _reference(log, blocks, M, N)
    bad: BoolArray = np.asarray(~np.isfinite(q).all(axis=1), dtype=np.bool_)
    for v in (s, vis, J):
        if v is not None:
            bad |= ~np.isfinite(v).all(axis=1)
    if bad.any() and not drop_missing:
        raise ParameterError("drop_missing", False, _missing_message(log, blocks, s, bad))
    keep = np.flatnonzero(~bad)
    if keep.size == 0:
        raise VmjError(f"{log.path}: no rows left: every row has a missing value")
    if M % 2:
        raise VmjError(
            f"{log.path}: {M} feature columns ({', '.join(blocks['features'].labels)}): features "
            "are (u, v) pairs, one per marker, so their number must be even"
        )
    if degrees:
        q = q * (math.pi / 180.0)
    io.check_joints(
        q[keep], f"{log.path}: the joints" + (" (in rad, from --degrees)" if degrees else "")
    )
    cols = io.visual_motor_columns(
        q[keep],
        s[keep],
        visible=None if vis is None else vis[keep] != 0,
        sample=keep.astype(np.int64),
        J=None if J is None else J[keep].reshape(-1, M, N),
    )
    step = _step(log, blocks, degrees, drop_missing, P, int(bad.sum()))
    if n_lost:
        step["markers_lost"] = n_lost  # NaN features read as lost markers
    return cols, step


def _nan_as_lost(s: Array, vis: Array | None) -> tuple[Array | None, int]:
    """Markers with a missing feature become lost (visible 0, features 0); their count.

    Only for (u, v) pairs (an even number of features); ``s`` is changed in place.
    """
    P, M = s.shape
    if M % 2:
        return vis, 0
    missing = ~np.isfinite(s).reshape(P, -1, 2).all(axis=2)
    if not missing.any():
        return vis, 0
    # a marker already not visible is not counted again; its features become 0 as well
    lost = missing if vis is None else missing & (vis != 0)
    vis = np.ones(lost.shape) if vis is None else vis.copy()
    vis[lost] = 0.0
    s[np.repeat(missing, 2, axis=1)] = 0.0
    return vis, int(np.count_nonzero(lost))


def _check_roles(log: Log, blocks: dict[str, _Block]) -> None:
    seen: dict[str, str] = {}
    for role, block in blocks.items():
        for label in block.labels:
            if label in seen:
                raise VmjError(f"{log.path}: {label!r} is selected as {seen[label]} and {role}")
            seen[label] = role


def _rows(log: Log, blocks: dict[str, _Block]) -> int:
    sizes = {role: int(b.values.shape[0]) for role, b in blocks.items()}
    if len(set(sizes.values())) > 1:
        listed = ", ".join(f"{role} {n}" for role, n in sizes.items())
        raise VmjError(f"{log.path}: the selected arrays differ in length ({listed} rows)")
    P = sizes["joints"]
    if P == 0:
        raise VmjError(f"{log.path}: has no rows")
    return P


def _visibility(log: Log, blocks: dict[str, _Block], s: Array) -> Array | None:
    """The visibility block (1/0, NaN missing); zeroes ``s`` of markers not visible."""
    if "visible" not in blocks:
        return None
    vis = blocks["visible"].values
    odd = np.isfinite(vis) & (vis != 0) & (vis != 1)
    if odd.any():
        row, col = (int(i) for i in np.argwhere(odd)[0])
        raise VmjError(
            f"{log.path}: visible column {blocks['visible'].labels[col]!r}, row {row}"
            f"{_line(log, row)} holds {vis[row, col]:g}: visibility is 1 or 0 (true or false)"
        )
    M, L = s.shape[1], vis.shape[1]
    if M != 2 * L:
        raise VmjError(
            f"{log.path}: {L} visible columns for {M} features: visibility needs one column "
            "per marker, a (u, v) pair of features"
        )
    lost = np.repeat(vis == 0, 2, axis=1)
    s[lost] = 0.0
    return vis


def _reference(log: Log, blocks: dict[str, _Block], M: int, N: int) -> Array | None:
    if "reference" not in blocks:
        return None
    J = blocks["reference"].values
    if J.shape[1] != M * N:
        raise VmjError(
            f"{log.path}: {J.shape[1]} reference columns for {M} features x {N} joints: "
            f"expected {M * N} (J_i_j in row-major order, i over features)"
        )
    return J


def _missing_message(log: Log, blocks: dict[str, _Block], s: Array, bad: BoolArray) -> str:
    row = int(np.argmax(bad))
    label = ""
    for role, block in blocks.items():
        values = s if role == "features" else block.values
        cols = np.flatnonzero(~np.isfinite(values[row]))
        if cols.size:
            label = block.labels[int(cols[0])]
            break
    raw = log.columns.get(label)
    shown = f"{str(raw[row]).strip()!r}" if log.format in ("csv", "tsv") and raw is not None else ""
    value = f" {shown}" if shown else ""
    return (
        f"True to import {log.path}: column {label!r}, row {row}{_line(log, row)} has a missing "
        f"or non-finite value{value} ({int(bad.sum())} of {bad.size} rows have one)"
    )


def _step(
    log: Log, blocks: dict[str, _Block], degrees: bool, drop_missing: bool, read: int, dropped: int
) -> dict[str, Any]:
    prefixes = {"joints": "q", "features": "s", "visible": "visible", "reference": "J"}
    mapping: dict[str, str] = {}
    M = len(blocks["features"].labels)
    N = len(blocks["joints"].labels)
    for role, block in blocks.items():
        if role == "reference":
            names = io.j_columns(M, N)
        else:
            names = [f"{prefixes[role]}_{i}" for i in range(len(block.labels))]
        mapping.update(zip(names, block.labels, strict=True))
    return {
        "step": "import",
        "format": log.format,
        "degrees": degrees,
        "drop_missing": drop_missing,
        "rows_read": read,
        "rows_dropped": dropped,
        "rows": read - dropped,
        "joint_names": blocks["joints"].labels,
        "units": {"q": "rad", "s": "px", "J": "px/rad"},
        "mapping": mapping,
        "inputs": {"input": {"path": log.path, "hash": log.hash}},
    }

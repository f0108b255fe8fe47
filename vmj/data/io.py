"""The file contract: every Parquet file vmj reads or writes goes through here.

See ``docs/data-format.md``.  In short: one row per visual-motor pair, float64
columns ``q_0 .. q_{N-1}`` (rad) and ``s_0 .. s_{M-1}`` (px, u_0, v_0, u_1, ...);
optional ``sample``, ``episode``, ``t``, ``visible_0 .. visible_{L-1}``; reference
files add ``J_{i}_{j}`` = ds_i/dq_j; corrupted files add ``outlier`` and
``s_clean_*``.  Schema metadata key ``vmj`` holds JSON provenance.

N and M are read from the columns; nothing here assumes 4 joints or 16 features.
"""

from __future__ import annotations

import json
import os
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vmj import SCHEMA_VERSION, __version__
from vmj._types import Array, BoolArray, IntArray
from vmj.data._files import atomic_path, check_writable, file_hash
from vmj.errors import VmjError

__all__ = [
    "METADATA_KEY",
    "RESULT_COLUMNS",
    "Table",
    "atomic_path",
    "check_finite",
    "check_writable",
    "clean_columns",
    "command_line",
    "file_hash",
    "j_columns",
    "provenance",
    "q_columns",
    "read_results",
    "read_table",
    "s_columns",
    "set_command_line",
    "visible_columns",
    "visual_motor_columns",
    "write_table",
]

#: the schema metadata key holding the JSON provenance
METADATA_KEY = b"vmj"

_INDEXED = re.compile(r"^(q|s|visible|s_clean)_(\d+)$")
_JAC = re.compile(r"^J_(\d+)_(\d+)$")


def q_columns(n: int) -> list[str]:
    return [f"q_{j}" for j in range(n)]


def s_columns(m: int) -> list[str]:
    return [f"s_{i}" for i in range(m)]


def visible_columns(n_markers: int) -> list[str]:
    return [f"visible_{i}" for i in range(n_markers)]


def clean_columns(m: int) -> list[str]:
    return [f"s_clean_{i}" for i in range(m)]


def j_columns(m: int, n: int) -> list[str]:
    """``J_{i}_{j}`` in row-major order (i over features, j over joints)."""
    return [f"J_{i}_{j}" for i in range(m) for j in range(n)]


_COMMAND_LINE: list[str] | None = None


def set_command_line(argv: list[str]) -> None:
    """Record the command line the CLI was called with (for provenance)."""
    global _COMMAND_LINE
    _COMMAND_LINE = ["vmj", *argv]


def command_line() -> list[str]:
    """The full command line, as typed (program name reduced to ``vmj``)."""
    if _COMMAND_LINE is not None:
        return list(_COMMAND_LINE)
    argv = list(sys.argv)
    if argv:
        argv[0] = "vmj"
    return argv


def provenance(step: dict[str, Any], parents: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """Provenance of a file: the vmj version, schema, and every pipeline step so far.

    ``parents`` are the provenance dicts of the input files; their steps come first.
    """
    steps: list[dict[str, Any]] = []
    for parent in parents or []:
        steps.extend(parent.get("steps", []))
    steps.append({"command": command_line(), **step})
    return {"vmj_version": __version__, "schema_version": SCHEMA_VERSION, "steps": steps}


@dataclass
class Table:
    """A visual-motor table read from Parquet: named numpy columns plus provenance."""

    columns: dict[str, np.ndarray]
    provenance: dict[str, Any] = field(default_factory=dict)
    path: str = ""

    @property
    def n_rows(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def indexed(self, prefix: str) -> list[str]:
        """Column names ``prefix_0 .. prefix_{n-1}``; checks the indices are contiguous."""
        found: dict[int, str] = {}
        for name in self.columns:
            m = _INDEXED.match(name)
            if m and m.group(1) == prefix:
                found[int(m.group(2))] = name
        if not found:
            return []
        n = max(found) + 1
        missing = [f"{prefix}_{i}" for i in range(n) if i not in found]
        if missing:
            raise VmjError(
                f"{self.path}: column {missing[0]} is missing "
                f"(found {prefix}_0 .. {prefix}_{n - 1} with gaps)"
            )
        return [found[i] for i in range(n)]

    @property
    def n_joints(self) -> int:
        return len(self.indexed("q"))

    @property
    def n_features(self) -> int:
        return len(self.indexed("s"))

    def matrix(self, names: list[str]) -> Array:
        if not names:
            return np.empty((self.n_rows, 0))
        return np.column_stack([np.asarray(self.columns[c], dtype=np.float64) for c in names])

    @property
    def q(self) -> Array:
        return self.matrix(self.indexed("q"))

    @property
    def s(self) -> Array:
        return self.matrix(self.indexed("s"))

    @property
    def visible(self) -> BoolArray | None:
        names = self.indexed("visible")
        if not names:
            return None
        return np.column_stack([np.asarray(self.columns[c], dtype=bool) for c in names])

    @property
    def has_reference(self) -> bool:
        return any(_JAC.match(c) for c in self.columns)

    def jacobians(self) -> Array:
        """Reference Jacobians ``(P, M, N)``; every ``J_i_j`` must be present."""
        m, n = self.n_features, self.n_joints
        names = j_columns(m, n)
        missing = [c for c in names if c not in self.columns]
        if missing:
            raise VmjError(
                f"{self.path}: reference column {missing[0]} is missing "
                f"({len(missing)} of {m * n} J columns absent)"
            )
        extra = [c for c in self.columns if _JAC.match(c) and c not in set(names)]
        if extra:
            raise VmjError(f"{self.path}: column {extra[0]} does not fit {m} features x {n} joints")
        J = self.matrix(names).reshape(-1, m, n)
        if not np.all(np.isfinite(J)):
            raise VmjError(f"{self.path}: reference Jacobian contains NaN or inf")
        return J


def read_table(path: str | os.PathLike[str], *, kind: str = "visual-motor") -> Table:
    """Read a vmj Parquet file and check the core contract (q_*, s_* float, finite q).

    Raises :class:`VmjError` for a missing file, a file that is not Parquet,
    missing or gappy columns, non-numeric columns and NaN/inf in ``q``.
    NaN/inf in ``s`` is checked by :func:`check_finite` where it matters.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    if not p.exists():
        raise VmjError(f"{p}: no such file")
    if p.is_dir():
        raise VmjError(f"{p}: is a directory, expected a Parquet file")
    try:
        table = pq.read_table(p)
    except (pa.ArrowInvalid, pa.ArrowException, OSError) as exc:
        raise VmjError(f"{p}: not a readable Parquet file ({_first_line(exc)})") from None
    meta = table.schema.metadata or {}
    prov: dict[str, Any] = {}
    if METADATA_KEY in meta:
        try:
            prov = json.loads(meta[METADATA_KEY])
        except json.JSONDecodeError:
            raise VmjError(f"{p}: the 'vmj' metadata is not valid JSON") from None
    columns: dict[str, np.ndarray] = {}
    for name in table.column_names:
        col = table.column(name)
        try:
            columns[name] = col.to_numpy()
        except (pa.ArrowInvalid, pa.ArrowException):
            columns[name] = np.asarray(col.to_pylist(), dtype=object)
    t = Table(columns=columns, provenance=prov, path=str(p))
    qn, sn = t.indexed("q"), t.indexed("s")
    if not qn:
        raise VmjError(f"{p}: no joint columns q_0 .. q_(N-1): not a {kind} file")
    if not sn:
        raise VmjError(f"{p}: no feature columns s_0 .. s_(M-1): not a {kind} file")
    for name in qn + sn + [c for c in columns if _JAC.match(c)] + t.indexed("s_clean"):
        arr = columns[name]
        if arr.dtype.kind not in "fiu":
            raise VmjError(f"{p}: column {name} is {arr.dtype}, expected float64")
        if arr.dtype.kind == "f" and arr.dtype != np.float64:
            columns[name] = arr.astype(np.float64)
    if t.n_rows == 0:
        raise VmjError(f"{p}: has no rows")
    check_finite(t.q, f"{p}: joint columns q_*")
    return t


def check_finite(a: Array, what: str) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise VmjError(
            f"{what} contain NaN or inf ({int(bad.any(axis=-1).sum())} rows, first at row {row})"
        )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def write_table(
    path: str | os.PathLike[str],
    columns: Mapping[str, np.ndarray],
    prov: dict[str, Any],
    *,
    compression: str = "zstd",
) -> None:
    """Write named columns (in the given order) and provenance, atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    arrays = {name: pa.array(np.ascontiguousarray(values)) for name, values in columns.items()}
    table = pa.table(arrays)
    meta = {METADATA_KEY: json.dumps(prov, sort_keys=True, default=_json_default).encode()}
    table = table.replace_schema_metadata(meta)
    floats = [n for n, a in arrays.items() if pa.types.is_floating(a.type)]
    with atomic_path(path) as tmp:
        # Dictionary encoding only costs time on float data; byte-stream-split + zstd
        # compresses float64 about 10 % better than zstd alone at the same speed.
        pq.write_table(
            table,
            tmp,
            compression=compression,
            use_dictionary=False,
            use_byte_stream_split=floats or False,
        )


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def visual_motor_columns(
    q: Array,
    s: Array,
    *,
    visible: BoolArray | None = None,
    sample: IntArray | None = None,
    episode: IntArray | None = None,
    t: Array | None = None,
    J: Array | None = None,
) -> dict[str, np.ndarray]:
    """Columns of the contract, in the canonical order."""
    cols: dict[str, np.ndarray] = {}
    if sample is not None:
        cols["sample"] = np.asarray(sample, dtype=np.int64)
    if episode is not None:
        cols["episode"] = np.asarray(episode, dtype=np.int64)
    if t is not None:
        cols["t"] = np.asarray(t, dtype=np.float64)
    for j, name in enumerate(q_columns(q.shape[1])):
        cols[name] = np.ascontiguousarray(q[:, j], dtype=np.float64)
    for i, name in enumerate(s_columns(s.shape[1])):
        cols[name] = np.ascontiguousarray(s[:, i], dtype=np.float64)
    if visible is not None:
        for i, name in enumerate(visible_columns(visible.shape[1])):
            cols[name] = np.ascontiguousarray(visible[:, i], dtype=bool)
    if J is not None:
        m, n = J.shape[1:]
        flat = J.reshape(J.shape[0], m * n)
        for k, name in enumerate(j_columns(m, n)):
            cols[name] = np.ascontiguousarray(flat[:, k], dtype=np.float64)
    return cols


RESULT_COLUMNS = ("query", "estimator", "k", "iterations", "converged", "status")


def read_results(path: str | os.PathLike[str], *, scored: bool = True) -> Table:
    """Read a ``vmj estimate`` results file (long form); checks its core columns."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = Path(path)
    if not p.exists():
        raise VmjError(f"{p}: no such file")
    try:
        schema = pq.read_schema(p)
    except (pa.ArrowInvalid, pa.ArrowException, OSError) as exc:
        raise VmjError(f"{p}: not a readable Parquet file ({_first_line(exc)})") from None
    need = list(RESULT_COLUMNS) + (["error"] if scored else [])
    missing = [c for c in need if c not in schema.names]
    if missing:
        raise VmjError(
            f"{p}: column {missing[0]} is missing: not a scored vmj estimate results file"
        )
    meta = schema.metadata or {}
    prov = json.loads(meta[METADATA_KEY]) if METADATA_KEY in meta else {}
    return Table(columns={}, provenance=prov, path=str(p))

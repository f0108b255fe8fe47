"""The readers of foreign logs for :mod:`vmj.data.importer`: CSV, TSV, NPZ, Parquet.

Each reader takes the bytes of the file (or of stdin, for ``-``) and returns a :class:`Log`:
the columns by name, untouched (cells as text, arrays as stored), for the importer to pick
and check.  Errors are one-line :class:`~vmj.errors.VmjError`.
"""

from __future__ import annotations

import csv
import hashlib
import os
import zipfile
from dataclasses import dataclass
from io import BytesIO, StringIO
from pathlib import Path
from typing import Any

import numpy as np

from vmj.data._files import STDIO, read_stdin
from vmj.errors import ParameterError, VmjError

__all__ = ["FORMATS", "SUFFIXES", "Log", "log_format", "read_log"]

FORMATS = ("csv", "tsv", "npz", "parquet")

#: file suffix (lower case) -> format
SUFFIXES = {
    ".csv": "csv",
    ".tsv": "tsv",
    ".tab": "tsv",
    ".npz": "npz",
    ".parquet": "parquet",
    ".pq": "parquet",
}


@dataclass(frozen=True)
class Log:
    """A foreign log as read: its columns (NPZ: arrays) by name, in the file's order.

    ``hash`` is the ``sha256:<hex>`` of the bytes read.  ``columns`` values are numpy
    arrays (CSV/TSV: the cells as text; NPZ: the arrays as stored) or pyarrow chunked
    arrays (Parquet).  ``lines`` gives the file line of each row (CSV/TSV), else None.
    The format is assumed valid (the importer checks it against its table first).
    """

    path: str
    format: str
    hash: str
    columns: dict[str, Any]
    lines: list[int] | None = None


def log_format(path: str | os.PathLike[str], format: str | None = None) -> str:
    """The format of ``path``: ``format`` when given, else from the file's suffix."""
    if format is not None:
        return format
    suffix = Path(path).suffix.lower()
    if suffix not in SUFFIXES:
        known = ", ".join(SUFFIXES)
        raise ParameterError(
            "format",
            None,
            f"given for {path}: its suffix {suffix or '(none)'!r} is not one of {known}",
        )
    return SUFFIXES[suffix]


def read_log(path: str | os.PathLike[str], format: str | None = None) -> Log:
    """Read a log file (any of :data:`FORMATS`; ``-`` reads stdin, then ``format`` is needed).

    Errors are one-line :class:`VmjError`.
    """
    p = Path(path)
    if os.fspath(path) == STDIO:
        if format is None:
            raise ParameterError("format", None, f"given to read a log from stdin ({STDIO})")
        fmt, data = log_format(path, format), read_stdin()
    else:
        if p.is_dir():  # before the suffix rule: a folder has no format to give
            kinds = "a ROS bag, not a table" if (p / "metadata.yaml").exists() else "not a file"
            raise VmjError(
                f"{p}: is a folder ({kinds}); a table is a CSV, TSV, NPZ or Parquet file"
            )
        fmt = log_format(path, format)
        if not p.exists():
            raise VmjError(f"{p}: no such file")
        data = p.read_bytes()
    digest = "sha256:" + hashlib.sha256(data).hexdigest()
    if fmt in ("csv", "tsv"):
        return _read_delimited(os.fspath(path), fmt, data, digest)
    if fmt == "npz":
        return _read_npz(os.fspath(path), data, digest)
    return _read_parquet(os.fspath(path), data, digest)


def _read_delimited(path: str, fmt: str, data: bytes, digest: str) -> Log:
    delimiter = "," if fmt == "csv" else "\t"
    rows: list[list[str]] = []
    lines: list[int] = []
    try:
        reader = csv.reader(StringIO(data.decode("utf-8-sig"), newline=""), delimiter=delimiter)
        header = next(reader, None)
        if header is None:
            raise VmjError(f"{path}: is empty, expected a header line of column names")
        names = [h.strip() for h in header]
        for row in reader:
            if not any(cell.strip() for cell in row):
                continue  # a blank line
            if len(row) != len(names):
                raise VmjError(
                    f"{path}: line {reader.line_num} has {len(row)} fields but the header "
                    f"has {len(names)} (a ragged {fmt.upper()} file)"
                )
            rows.append(row)
            lines.append(reader.line_num)
    except UnicodeDecodeError:
        raise VmjError(f"{path}: is not a UTF-8 text file (read as {fmt})") from None
    except csv.Error as exc:
        raise VmjError(f"{path}: not a readable {fmt.upper()} file ({exc})") from None
    _check_names(path, names)
    cells = list(zip(*rows, strict=True)) if rows else [() for _ in names]
    columns = {n: np.array(c, dtype=str) for n, c in zip(names, cells, strict=True)}
    return Log(path, fmt, digest, columns, lines)


def _check_names(path: str, names: list[str]) -> None:
    for i, name in enumerate(names):
        if not name:
            raise VmjError(f"{path}: column {i} of the header has no name")
        if name in names[:i]:
            raise VmjError(f"{path}: column name {name!r} appears twice in the header")


def _read_npz(path: str, data: bytes, digest: str) -> Log:
    try:
        with np.load(BytesIO(data), allow_pickle=False) as z:
            columns = {name: z[name] for name in z.files}
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        # ValueError: object arrays (they need pickles), or not an NPZ at all
        raise VmjError(f"{path}: not a readable NPZ file ({_first_line(exc)})") from None
    except AttributeError:  # np.load gave a single array: an .npy file
        raise VmjError(f"{path}: not an NPZ file (a single .npy array?)") from None
    if not columns:
        raise VmjError(f"{path}: the NPZ file holds no arrays")
    return Log(path, "npz", digest, columns)


def _read_parquet(path: str, data: bytes, digest: str) -> Log:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(pa.BufferReader(data))
    except (pa.ArrowInvalid, pa.ArrowException, OSError) as exc:
        raise VmjError(f"{path}: not a readable Parquet file ({_first_line(exc)})") from None
    return Log(path, "parquet", digest, {n: table.column(n) for n in table.column_names})


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__

"""Streaming writes of the file contract: a table of any length, row group by row group.

:func:`stream_table` opens an output like :func:`vmj.data.io.write_table` (the same
columns, provenance, compression and encodings, written atomically through
:func:`vmj.data.io.atomic_path`) but takes the rows in pieces: ``out.write(columns)``
as often as needed.  Memory holds at most one row group (:data:`ROW_GROUP_ROWS`
rows), whatever the length of the file.  The row groups are those
:func:`vmj.data.io.write_table` makes of the whole table (pyarrow's default
length), so a table written in pieces is the same file, byte for byte, as the table
written at once.

A size that cannot be served is refused before any work: more rows than a Parquet
file can count (:data:`MAX_ROWS`), or a file that cannot fit in the free space of the
directory it is written in (estimated from :data:`FLOAT_BYTES_MIN`).  While writing,
the size is projected from the bytes the finished row groups took; a file that will
not fit stops at once, not when the disk is full.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vmj.data._files import read_schema
from vmj.data.io import arrow_array, atomic_path, schema_metadata
from vmj.errors import ParameterError, VmjError

if TYPE_CHECKING:
    import pyarrow as pa
    import pyarrow.parquet as pq

__all__ = [
    "FLOAT_BYTES_MIN",
    "MAX_ROWS",
    "ROW_GROUP_ROWS",
    "TableStream",
    "check_size",
    "damaged",
    "human_bytes",
    "stream_table",
]

#: rows of a row group: pyarrow's default, so the bytes equal :func:`io.write_table`'s
ROW_GROUP_ROWS = 1 << 20
#: Parquet counts the rows of a file in a signed 64-bit integer
MAX_ROWS = 2**63 - 1
#: the fewest bytes a float64 value of the contract takes on disk, compressed (measured
#: about 6.3 to 7.1 for joint angles and pixel coordinates; lost markers' zeros take
#: almost none, so a lower bound leaves room for them)
FLOAT_BYTES_MIN = 4.0


def human_bytes(n: float) -> str:
    """``1.5 GB``: a byte count in decimal units."""
    for unit in ("B", "kB", "MB", "GB", "TB", "PB", "EB", "ZB"):
        if abs(n) < 1000 or unit == "ZB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError("unreachable")


def check_size(rows: int, row_bytes: float, directory: Path, *, param: str = "n") -> None:
    """Refuse ``rows`` rows of at least ``row_bytes`` bytes each in ``directory``.

    Raises :class:`ParameterError` naming ``param`` (the parameter that set the row
    count) when the rows exceed :data:`MAX_ROWS` or the estimated file exceeds the
    free space of ``directory``'s file system.
    """
    if rows > MAX_ROWS:
        raise ParameterError(param, rows, f"at most {MAX_ROWS} (the rows a Parquet file can count)")
    free = shutil.disk_usage(directory).free
    if row_bytes > 0 and rows * row_bytes > free:
        most = int(free // row_bytes)
        raise ParameterError(
            param,
            rows,
            f"at most about {most} here: the file would take at least "
            f"{human_bytes(rows * row_bytes)} ({row_bytes:.0f} bytes a row) and "
            f"{directory} has {human_bytes(free)} free",
        )


class TableStream:
    """The rows of one Parquet file, written in pieces (use :func:`stream_table`).

    Every piece has the same columns, in the same order and of the same types as the
    first.  ``rows`` counts the rows taken so far.
    """

    def __init__(
        self,
        tmp: Path,
        prov: dict[str, Any],
        *,
        expected_rows: int | None = None,
        compression: str = "zstd",
        label: str = "",
    ) -> None:
        self._tmp = tmp
        self._meta = schema_metadata(prov)
        self._expected = expected_rows
        self._compression = compression
        self._label = label or str(tmp)
        self._writer: pq.ParquetWriter | None = None
        self._schema: pa.Schema | None = None
        self._pending: list[pa.Table] = []
        self._pending_rows = 0
        self.rows = 0
        self.written_rows = 0

    def write(self, columns: Mapping[str, np.ndarray]) -> None:
        """Append rows: named columns (in the contract's order) of equal length."""
        import pyarrow as pa

        arrays = {name: arrow_array(v) for name, v in columns.items()}
        lengths = {len(a) for a in arrays.values()}
        if len(lengths) != 1:
            raise VmjError(f"{self._label}: columns of different lengths {sorted(lengths)}")
        table = pa.table(arrays)
        if self._schema is None:
            self._open(table)
        assert self._schema is not None
        if table.schema.remove_metadata() != self._schema.remove_metadata():
            raise VmjError(f"{self._label}: a piece's columns differ from the first piece's")
        table = table.replace_schema_metadata(self._meta)
        self._pending.append(table)
        self._pending_rows += table.num_rows
        self.rows += table.num_rows
        while self._pending_rows >= ROW_GROUP_ROWS:
            self._flush(ROW_GROUP_ROWS)

    def _open(self, first: pa.Table) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self._schema = first.schema.with_metadata(self._meta)
        floats = [f.name for f in self._schema if pa.types.is_floating(f.type)]
        # the settings of io.write_table: same encodings, same bytes
        self._writer = pq.ParquetWriter(
            self._tmp,
            self._schema,
            compression=self._compression,
            use_dictionary=False,
            use_byte_stream_split=floats or False,
        )

    def _flush(self, n: int) -> None:
        """Write the first ``n`` pending rows as one row group."""
        import pyarrow as pa

        assert self._writer is not None and self._schema is not None
        table = pa.concat_tables(self._pending)
        self._writer.write_table(table.slice(0, n), row_group_size=n)
        rest = table.slice(n)
        self._pending = [rest] if rest.num_rows else []
        self._pending_rows = rest.num_rows
        self.written_rows += n
        self._check_projection()

    def _check_projection(self) -> None:
        """Stop now when, at the bytes a row has taken so far, the rest will not fit."""
        if self._expected is None or self.written_rows == 0:
            return
        size = os.stat(self._tmp).st_size
        remaining = (self._expected - self.written_rows) * size / self.written_rows
        free = shutil.disk_usage(self._tmp.parent).free
        if remaining > free:
            raise VmjError(
                f"{self._label}: stopped after {self.written_rows} of {self._expected} rows: "
                f"at {size / self.written_rows:.0f} bytes a row the rest needs about "
                f"{human_bytes(remaining)} and {self._tmp.parent} has {human_bytes(free)} free"
            )

    def close(self) -> None:
        """Write the last row group and the footer."""
        if self._writer is None:
            raise VmjError(f"{self._label}: no rows to write")
        if self._pending_rows:
            self._flush(self._pending_rows)
        self._writer.close()
        self._writer = None

    def abort(self) -> None:
        """Release the file after a failure (its content is discarded)."""
        if self._writer is not None:
            with contextlib.suppress(OSError, ValueError):
                self._writer.close()
            self._writer = None
        self._pending = []


@contextlib.contextmanager
def stream_table(
    path: str | os.PathLike[str],
    prov: dict[str, Any],
    *,
    rows: int | None = None,
    float_columns: int = 0,
    param: str = "n",
    compression: str = "zstd",
) -> Iterator[TableStream]:
    """``with stream_table(path, prov, rows=n) as out: out.write(columns) ...``.

    ``rows`` (the rows that will be written, if known) are checked against the limits
    up front (:func:`check_size`: a row of ``float_columns`` float64 columns takes at
    least :data:`FLOAT_BYTES_MIN` bytes each; ``param`` names the parameter that set
    ``rows``); ``rows`` is also checked at the end, and the size is projected as the
    row groups are written.  On success the file appears at ``path`` complete; on
    any error nothing is left behind.
    """
    with atomic_path(path) as tmp:
        if rows is not None:
            check_size(rows, float_columns * FLOAT_BYTES_MIN, tmp.parent, param=param)
        out = TableStream(
            tmp, prov, expected_rows=rows, compression=compression, label=os.fspath(path)
        )
        try:
            yield out
            if rows is not None and out.rows != rows:
                raise VmjError(f"{os.fspath(path)}: {out.rows} rows written, expected {rows}")
            out.close()
        finally:
            out.abort()


def damaged(path: str | os.PathLike[str]) -> str | None:
    """Why the vmj Parquet file at ``path`` cannot be read back whole (a copy cut short, a
    disk error: its footer, schema or vmj provenance unreadable), or None when it can."""
    try:
        schema = read_schema(Path(path))
    except VmjError as exc:
        return str(exc).removeprefix(f"{path}: ")
    if b"vmj" not in (schema.metadata or {}):
        return "it has no vmj provenance (not a finished vmj write)"
    return None

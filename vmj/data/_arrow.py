"""numpy columns to pyarrow arrays and back, without importing pandas.

Re-exported by :mod:`vmj.data.io`.  ``pa.array``, ``Array.to_numpy`` and
``ChunkedArray.to_numpy`` import pandas on their first call (to recognise pandas
objects), a quarter of a second of every command's start; the contract's columns are
plain numbers, booleans and strings, built here from their buffers instead.  The
arrays are equal to pyarrow's own (so the files written are the same bytes); anything
else goes through pyarrow.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["arrow_array", "numpy_column"]


def _numpy_chunk(chunk: Any) -> np.ndarray | None:
    import pyarrow as pa

    typ, n, start = chunk.type, len(chunk), chunk.offset
    if chunk.null_count:
        return None
    if pa.types.is_integer(typ) or pa.types.is_floating(typ):
        dtype = np.dtype(typ.to_pandas_dtype())
        data = chunk.buffers()[1]
        if data is None:
            return np.empty(0, dtype=dtype)
        view = np.frombuffer(data, dtype=dtype, count=n, offset=start * dtype.itemsize)
        view.flags.writeable = False  # a view of the file's buffer, as to_numpy gives
        return view
    if pa.types.is_boolean(typ):
        data = chunk.buffers()[1]
        if data is None:
            return np.empty(0, dtype=bool)
        bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8), bitorder="little")
        return bits[start : start + n].astype(bool)
    if pa.types.is_string(typ) or pa.types.is_large_string(typ):
        return np.asarray(chunk.to_pylist(), dtype=object)
    return None


def numpy_column(col: Any) -> np.ndarray:
    """A pyarrow column as numpy, like ``col.to_numpy()`` (numbers: a read-only view).

    Numbers, booleans and strings without nulls are read from their buffers:
    ``to_numpy`` imports pandas on its first call.  Anything else goes through it.
    """
    chunks = [_numpy_chunk(chunk) for chunk in col.chunks]
    if not chunks or any(c is None for c in chunks):
        return np.asarray(col.to_numpy())
    parts = [c for c in chunks if c is not None]
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


def arrow_array(values: np.ndarray) -> Any:
    """A column as a pyarrow array, equal to ``pa.array(values)``.

    Numbers, booleans and strings are built from their buffers: ``pa.array`` imports
    pandas on its first call (to check for pandas objects), a quarter of a second of
    every command's start.  Anything else goes through ``pa.array``.
    """
    import pyarrow as pa

    arr = np.ascontiguousarray(values)
    n = len(arr)
    if arr.dtype.kind in "fiu" and arr.dtype.isnative and arr.ndim == 1:
        return pa.Array.from_buffers(pa.from_numpy_dtype(arr.dtype), n, [None, pa.py_buffer(arr)])
    if arr.dtype.kind == "b" and arr.ndim == 1:
        bits = np.packbits(arr, bitorder="little")
        return pa.Array.from_buffers(pa.bool_(), n, [None, pa.py_buffer(bits)])
    if arr.dtype.kind in "UO" and arr.ndim == 1 and all(isinstance(v, str) for v in arr):
        data = [str(v).encode() for v in arr]
        offsets = np.zeros(n + 1, dtype=np.int64)
        np.cumsum([len(b) for b in data], out=offsets[1:])
        if offsets[-1] < 2**31:
            buffers = [None, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(b"".join(data))]
            return pa.Array.from_buffers(pa.string(), n, buffers)
    return pa.array(arr)

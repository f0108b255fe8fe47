"""Joint poses given by the user (``vmj collect --at``): a table of ``q_*`` columns.

A CSV, TSV, NPZ or Parquet file (by its suffix; ``-`` reads stdin, Parquet when it
starts with Parquet's magic bytes, else CSV) with columns ``q_0 .. q_{N-1}`` (rad);
other columns are ignored, so a vmj memory or a servo log can be replayed as it is.
Rows come back in the file's order.  Errors are one-line :class:`~vmj.errors.VmjError`.
"""

from __future__ import annotations

import os
import re

import numpy as np

from vmj._types import Array
from vmj.data._files import STDIO, read_stdin
from vmj.data._logs import read_log
from vmj.data.importer import select
from vmj.errors import VmjError

__all__ = ["read_poses"]

_Q = re.compile(r"q_(\d+)")
_PARQUET_MAGIC = b"PAR1"


def _format(path: str | os.PathLike[str]) -> str | None:
    if os.fspath(path) != STDIO:
        return None  # by the suffix
    return "parquet" if read_stdin().startswith(_PARQUET_MAGIC) else "csv"


def read_poses(path: str | os.PathLike[str], n_joints: int | None = None) -> tuple[Array, str]:
    """The joint rows ``(P, N)`` of ``path`` and the ``sha256:`` hash of its bytes.

    ``n_joints``: the robot's joint count, which the ``q_*`` columns must match.
    """
    log = read_log(path, _format(path))
    found = {int(m.group(1)): name for name in log.columns if (m := _Q.fullmatch(name))}
    if not found:
        raise VmjError(f"{path}: no joint columns q_0 .. q_(N-1)")
    n = max(found) + 1
    missing = [j for j in range(n) if j not in found]
    if missing:
        raise VmjError(f"{path}: joint column q_{missing[0]} is missing (it has q_{n - 1})")
    if n_joints is not None and n != n_joints:
        raise VmjError(f"{path}: {n} joint columns q_0 .. q_{n - 1}, the robot has {n_joints}")
    q = select(log, [found[j] for j in range(n)], "joint").values
    if q.shape[0] == 0:
        raise VmjError(f"{path}: holds no poses (no rows)")
    bad = ~np.isfinite(q)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])
        raise VmjError(f"{path}: row {row}: q_{col} is missing or not finite")
    return np.ascontiguousarray(q, dtype=np.float64), log.hash

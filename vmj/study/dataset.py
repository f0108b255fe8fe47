"""The sweep's directory: a hive-partitioned Parquet dataset, the plan, the provenance.

::

    DIR/plan.toml                    the plan, copied
    DIR/sweep.json                   provenance: version, command, plan, cells, timing
    DIR/inputs/memory-<key>.parquet  each collected table, once (reused when resuming)
    DIR/results/memory_seed=1/corrupt_type=occlusion/corrupt_fraction=0.1/part-<key>.parquet

A cell's file is named by its key: a hash of every parameter of the cell (defaults
included) and the vmj version.  A cell is finished when its file exists; files are
written atomically (a temporary name, then a rename), so a killed sweep leaves whole
cells or none, and a resumed one computes only what is missing.  Partition columns
live in the directory names only (pyarrow's ``write_to_dataset`` convention).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from vmj import SCHEMA_VERSION, __version__
from vmj.data import io
from vmj.data.stream import damaged
from vmj.errors import VmjError

__all__ = ["SweepDir", "digest", "partition_path"]

#: the partition types as pyarrow names
_TYPES = {bool: "bool", int: "int64", float: "float64", str: "string"}


def _plain(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


@functools.cache
def code_fingerprint() -> str:
    """A hash of the vmj package's own source (every ``.py`` file under ``vmj/``).

    Part of every cell's key: a sweep resumed after the code changed (an edit between two
    runs of a development checkout, not only a new version) recomputes its cells instead
    of reusing results the new code would not give.
    """
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def digest(*parts: Any) -> str:
    """A short stable key of ``parts`` (canonical JSON), the vmj and schema versions and the
    code's fingerprint (:func:`code_fingerprint`)."""
    text = json.dumps(
        [__version__, SCHEMA_VERSION, code_fingerprint(), _plain(parts)], sort_keys=True
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _segment(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return quote(str(value), safe="")


def partition_path(parts: Mapping[str, Any]) -> str:
    """``memory_seed=1/corrupt_fraction=0.1``; ``all`` for a plan without axes."""
    if not parts:
        return "all"
    return "/".join(f"{k}={_segment(v)}" for k, v in parts.items())


def partition_schema(parts: Mapping[str, Any]) -> dict[str, str]:
    """The pyarrow type of each partition column."""
    return {k: _TYPES[type(v)] for k, v in parts.items()}


@dataclass
class SweepDir:
    """The output directory of one plan."""

    root: Path

    @property
    def results(self) -> Path:
        return self.root / "results"

    @property
    def inputs(self) -> Path:
        return self.root / "inputs"

    def _is_sweep(self) -> bool:
        return (self.root / "plan.toml").is_file() or (self.root / "sweep.json").is_file()

    def check(self, plan: Mapping[str, Any], force: bool) -> None:
        """Refuse a directory that holds something else, or another plan without ``force``."""
        root = self.root
        if root.exists() and not root.is_dir():
            raise VmjError(f"{root}: exists and is not a directory")
        if not root.exists():
            parent = root.parent if str(root.parent) else Path(".")
            if not parent.is_dir():
                raise VmjError(f"{root}: directory {parent} does not exist")
            if not os.access(parent, os.W_OK):
                raise VmjError(f"{root}: directory {parent} is not writable")
            return
        if any(root.iterdir()) and not self._is_sweep():
            raise VmjError(f"{root}: exists and is not a vmj sweep directory")
        old = self.recorded_plan()
        if old is not None and old != _plain(plan) and not force:
            raise VmjError(
                f"{root}: holds the results of another plan ({root / 'plan.toml'} differs); "
                "give --force to replace them, or another -o"
            )

    def recorded_plan(self) -> Any:
        path = self.root / "sweep.json"
        if not path.is_file():
            return None
        try:
            return json.loads(path.read_text())["plan"]
        except (OSError, ValueError, KeyError, TypeError):
            raise VmjError(f"{path}: not a vmj sweep provenance file") from None

    def prepare(self, plan_text: str, plan: Mapping[str, Any], force: bool) -> None:
        """Create the directory (or clear it with ``force``); record the plan."""
        self.root.mkdir(exist_ok=True)
        if force:
            for sub in (self.results, self.inputs):
                if sub.exists():
                    shutil.rmtree(sub)
        self.results.mkdir(exist_ok=True)
        self.inputs.mkdir(exist_ok=True)
        self._write_text(self.root / "plan.toml", plan_text)
        self.write_provenance({"plan": _plain(plan), "complete": False})

    def _write_text(self, path: Path, text: str) -> None:
        if path.is_file() and path.read_text() == text:
            return  # the plan given is this copy (a resumed sweep): leave it be
        with io.atomic_path(path) as tmp:
            tmp.write_text(text)

    def write_provenance(self, record: Mapping[str, Any]) -> None:
        body = {
            "vmj_version": __version__,
            "schema_version": SCHEMA_VERSION,
            "code": code_fingerprint(),
            "command": io.command_line(),
            **_plain(record),
        }
        self._write_text(self.root / "sweep.json", json.dumps(body, indent=2) + "\n")

    def cell_file(self, path: str, key: str) -> Path:
        return self.results / path / f"part-{key}.parquet"

    def done(self, path: str, key: str) -> bool:
        """Whether the cell's part file is there, readable and complete (its footer and
        provenance read back); a damaged one (a copy cut short, a disk error) is noted and
        the cell runs again, which replaces it."""
        part = self.cell_file(path, key)
        if not part.is_file():
            return False
        why = damaged(part)
        if why is not None:
            io.note(f"{part}: {why}; its cell runs again")
        return why is None

    def write_cell(
        self, path: str, key: str, columns: Mapping[str, np.ndarray], prov: dict[str, Any]
    ) -> None:
        """The cell's file, atomically; older files of the same partition go."""
        target = self.cell_file(path, key)
        target.parent.mkdir(parents=True, exist_ok=True)
        io.write_table(target, columns, prov)
        self.prune(path, key)

    def prune(self, path: str, key: str) -> None:
        """Remove the partition's files of other keys (another vmj version's cell), and
        the temporary files of a killed sweep."""
        keep = self.cell_file(path, key).name
        folder = self.results / path
        stale = [*folder.glob("part-*.parquet"), *folder.glob(".part-*.tmp")]
        for old in stale if folder.is_dir() else ():
            if old.name != keep:
                with contextlib.suppress(FileNotFoundError):
                    old.unlink()

    def input_file(self, what: str, key: str) -> Path:
        return self.inputs / f"{what}-{key}.parquet"

"""Run a plan's cells: the shared work once, then every cell, on a runner.

The driving process reads and writes every file; the workers compute
(:mod:`vmj.study.work`).  The work, in order:

1. each memory and query table collected once (reused from ``DIR/inputs`` when there);
2. neighbours searched once per (memory, queries, search) for the widest K: the
   corruption moves features, never joints, so every type, fraction, estimator and
   K of the pair shares them;
3. per cell: the memory corrupted here (milliseconds) when the cell is handed out, the
   estimate on a worker (:func:`vmj.study.shared.estimate_columns`, from the pair's
   neighbourhoods and ``dQ``), the cell's file written as soon as it comes back.  Servo
   plans run one loop a cell.
"""

from __future__ import annotations

import hashlib
import time
from collections import defaultdict
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vmj.data import io
from vmj.errors import VmjError
from vmj.study import shared, work
from vmj.study.cells import Cell, Recipe
from vmj.study.dataset import SweepDir
from vmj.study.runners import Runner, Task

__all__ = ["Timing", "run_cells", "worker_modules"]

#: the modules the tasks of an estimate plan run (a local cluster's workers import them
#: as they start, while this process does the shared work)
_ESTIMATE_MODULES = ("vmj.study.shared", "vmj.estimation.batch", "vmj.estimation.irls",
                     "vmj.estimation.metrics")  # fmt: skip
_SERVO_MODULES = ("vmj.study.work", "vmj.servo.loop")


def worker_modules(cells: Sequence[Cell]) -> tuple[str, ...]:
    """The modules the workers import to run ``cells``."""
    return _SERVO_MODULES if cells and cells[0].servo is not None else _ESTIMATE_MODULES


@dataclass
class Timing:
    """Seconds per stage (worker seconds for collect, neighbours, estimate and servo)."""

    stages: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    cells_run: int = 0

    def add(self, stage: str, seconds: float) -> None:
        self.stages[stage] += seconds

    def to_dict(self) -> dict[str, Any]:
        return {
            "stages_s": {k: round(v, 4) for k, v in self.stages.items()},
            "cells_run": self.cells_run,
        }


@dataclass
class _Context:
    out: SweepDir
    runner: Runner  # the cells
    local: Runner  # the shared work: collect, neighbours
    timing: Timing
    progress: Callable[[int], None]


def _collect_step(r: Recipe) -> dict[str, Any]:
    """The provenance step ``vmj collect`` records."""
    o = r.spec.options
    return {
        "step": "collect",
        "seed": o.seed,
        "options": o.to_dict(),
        "feature_source": o.source,
        "scene": r.spec.scene.to_dict(),
        "inputs": {},
    }


def _tables(cells: Sequence[Cell], ctx: _Context) -> dict[str, io.Table]:
    """Every table the cells need, collected once (or read from ``DIR/inputs``)."""
    recipes: dict[str, Recipe] = {}
    for cell in cells:
        for r in (cell.memory, cell.queries):
            if r is not None:
                recipes.setdefault(r.key, r)
    missing = [r for key, r in recipes.items() if not ctx.out.input_file(r.what, key).is_file()]
    tasks: list[Task] = [(r, work.collect_columns, (r.spec,)) for r in missing]
    for r, (cols, seconds) in ctx.local.stream(tasks):
        ctx.timing.add("collect", seconds)
        t0 = time.perf_counter()
        io.write_table(ctx.out.input_file(r.what, r.key), cols, io.provenance(_collect_step(r)))
        ctx.timing.add("write", time.perf_counter() - t0)
    return {
        key: io.read_table(ctx.out.input_file(r.what, key), kind=r.what)
        for key, r in recipes.items()
    }


def _corrupted(cell: Cell, mem: io.Table, timing: Timing) -> io.Table:
    """The cell's memory after ``vmj corrupt`` (the clean table without [corrupt])."""
    if cell.corrupt is None:
        return mem
    from vmj.data.corrupt import corrupt_table

    t0 = time.perf_counter()
    cols, step = corrupt_table(mem, **cell.corrupt)
    table = io.Table(columns=cols, provenance=io.provenance(step, [mem.provenance]), path=mem.path)
    timing.add("corrupt", time.perf_counter() - t0)
    return table


def _estimate_step(cell: Cell, mem: io.Table, qry: io.Table) -> dict[str, Any]:
    """The provenance step ``vmj estimate`` records, and the cell's settings."""
    assert cell.estimate is not None
    return {
        "step": "estimate",
        "options": cell.estimate.options.to_dict(),
        "scored": qry.has_reference,
        "sweep": {"cell": cell.path, "key": cell.key, "settings": cell.settings},
        "inputs": {
            "memory": {"path": mem.path, "hash": io.file_hash(mem.path),
                       "provenance": mem.provenance},
            "queries": {"path": qry.path, "hash": io.file_hash(qry.path)},
        },
    }  # fmt: skip


def _search_key(cell: Cell) -> tuple[str, str, str]:
    assert cell.memory is not None and cell.queries is not None and cell.estimate
    o = cell.estimate.options
    return (cell.memory.key, cell.queries.key, repr((max(o.ks, default=0), o.radius, o.k_auto)))


def _searches(
    cells: Sequence[Cell], tables: dict[str, io.Table], ctx: _Context
) -> dict[tuple[str, str, str], shared.Shared]:
    """One neighbour search per (memory, queries, search parameters), and its ``dQ``."""
    firsts: dict[tuple[str, str, str], Cell] = {}
    for cell in cells:
        firsts.setdefault(_search_key(cell), cell)
    tasks: list[Task] = []
    for sk, cell in firsts.items():
        assert cell.memory is not None and cell.queries is not None
        args = (cell.estimate, tables[cell.memory.key], tables[cell.queries.key])
        tasks.append((sk, work.search, args))
    found = {}
    for sk, (neighbours, seconds) in ctx.local.stream(tasks):
        t0 = time.perf_counter()
        cell = firsts[sk]
        assert cell.memory is not None and cell.queries is not None and cell.estimate
        mem, qry = tables[cell.memory.key], tables[cell.queries.key]
        found[sk] = shared.neighbourhoods(mem, qry, neighbours)
        ctx.timing.add("neighbours", seconds + time.perf_counter() - t0)
    return found


def _finish(ctx: _Context, tag: tuple[Cell, dict[str, Any], list[Any]], result: Any) -> None:
    """Write one finished cell: its columns and ``cell``, the provenance step."""
    cell, step, parents = tag
    cols, seconds, more = result
    ctx.timing.add("estimate" if cell.estimate is not None else "servo", seconds)
    n = len(next(iter(cols.values())))
    cols = dict(cols) | {"cell": np.full(n, cell.path, dtype=object)}
    t0 = time.perf_counter()
    ctx.out.write_cell(cell.path, cell.key, cols, io.provenance(step | more, parents))
    ctx.timing.add("write", time.perf_counter() - t0)
    ctx.timing.cells_run += 1
    ctx.progress(1)


def _content(cell: Cell, mem: io.Table) -> tuple[str, ...]:
    """What a cell's numbers depend on: its pair, estimate and memory arrays (not names)."""
    assert cell.queries is not None
    h = hashlib.sha256()
    for a in (mem.q, mem.s):
        h.update(f"{a.shape}{a.dtype.str}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return (*_search_key(cell), cell.queries.key, repr(cell.estimate), h.hexdigest())


Tag = tuple[Cell, dict[str, Any], list[Any]]


def _groups(
    cells: Sequence[Cell], tables: dict[str, io.Table], ctx: _Context
) -> list[list[tuple[Cell, Tag | None, Any]]]:
    """The cells whose corrupted memories hold the same numbers (a fraction of 0 of every
    type), each with its provenance step and memory provenance: one estimate a group.

    A cell whose corruption breaks a rule only the data checks is a group of its own: it
    fails when it is handed out, after the cells before it (which are kept).
    """
    groups: dict[tuple[str, ...], list[tuple[Cell, Tag | None, Any]]] = {}
    for cell in cells:
        assert cell.memory is not None and cell.queries is not None
        try:
            mem = _corrupted(cell, tables[cell.memory.key], ctx.timing)
        except VmjError:
            groups[("fails", cell.key, cell.path)] = [(cell, None, None)]
            continue
        qry = tables[cell.queries.key]
        tag = (cell, _estimate_step(cell, mem, qry), [qry.provenance])
        groups.setdefault(_content(cell, mem), []).append((cell, tag, mem.provenance))
    return list(groups.values())


def _estimate_cells(cells: Sequence[Cell], ctx: _Context) -> None:
    tables = _tables(cells, ctx)
    searched = _searches(cells, tables, ctx)
    groups = _groups(cells, tables, ctx)  # before sharing: a cluster may still be starting
    found = {sk: ctx.runner.share(nb) for sk, nb in searched.items()}
    queries = {c.queries.key: ctx.runner.share(tables[c.queries.key]) for c in cells if c.queries}

    def tasks() -> Iterator[Task]:  # each memory corrupted (again) when handed out
        for group in groups:
            cell = group[0][0]
            assert cell.memory is not None and cell.queries is not None
            mem = _corrupted(cell, tables[cell.memory.key], ctx.timing)
            args = (cell.estimate, mem, queries[cell.queries.key], found[_search_key(cell)],
                    [prov for _, _, prov in group])  # fmt: skip
            yield [tag for _, tag, _ in group], shared.estimate_columns, args

    for tags, (cols, seconds, more) in ctx.runner.stream(tasks()):
        for i, (tag, one) in enumerate(zip(tags, cols, strict=True)):
            assert tag is not None  # a cell that fails never comes back
            _finish(ctx, tag, (one, seconds if i == 0 else 0.0, more))


def _servo_step(cell: Cell, inputs: dict[str, Any]) -> dict[str, Any]:
    """The provenance step ``vmj servo`` records, and the cell's settings."""
    assert cell.servo is not None
    o = cell.servo.options
    return {
        "step": "servo",
        "seed": o.seed,
        "options": o.to_dict(),
        "feature_source": o.source,
        "scene": cell.servo.scene.to_dict(),
        "sweep": {"cell": cell.path, "key": cell.key, "settings": cell.settings},
        "inputs": inputs,
    }


def _servo_cells(cells: Sequence[Cell], ctx: _Context) -> None:
    from vmj.data.memory import load_memory

    _tables(cells, ctx)  # each memory collected once; load_memory checks it per scene
    memories: dict[str, Any] = {}

    def tasks() -> Iterator[Task]:
        for cell in cells:
            mem, inputs, parents = None, {}, []
            if cell.memory is not None:
                assert cell.servo is not None
                path = ctx.out.input_file("memory", cell.memory.key)
                arrays, prov, digest = load_memory(path, cell.servo.scene)
                if cell.memory.key not in memories:
                    memories[cell.memory.key] = ctx.runner.share(arrays)
                mem = memories[cell.memory.key]
                inputs = {"memory": {"path": str(path), "hash": digest, "pairs": len(arrays[0])}}
                parents = [prov]
            yield (cell, _servo_step(cell, inputs), parents), _servo_columns, (cell.servo, mem)

    for tag, result in ctx.runner.stream(tasks()):
        _finish(ctx, tag, result)


def _servo_columns(spec: Any, memory: Any) -> tuple[dict[str, Any], float, dict[str, Any]]:
    """The servo summary row as one-row columns."""
    row, seconds, step = work.servo_row(spec, memory)
    return {k: np.asarray([v]) for k, v in row.items()}, seconds, step


def run_cells(
    cells: Sequence[Cell],
    out: SweepDir,
    runner: Runner,
    progress: Callable[[int], None] | None = None,
    *,
    local: Runner | None = None,
) -> Timing:
    """Compute and write every cell of ``cells`` (the unfinished ones, the caller's choice).

    ``local`` runs the shared work (collect, neighbours; default: ``runner``).
    """
    ctx = _Context(out, runner, local or runner, Timing(), progress or (lambda n: None))
    if cells and cells[0].servo is not None:
        _servo_cells(cells, ctx)
    elif cells:
        _estimate_cells(cells, ctx)
    return ctx.timing

"""``vmj sweep`` as a library call: a plan file to a dataset directory, resumable.

:func:`load` reads and checks a plan and builds its grid (every value checked before
any work); :func:`dry_run` describes the cells and estimates the time;
:func:`sweep` computes the unfinished cells (in-process, on a local Dask cluster of
``workers`` processes, or on the cluster at ``scheduler``) and records the provenance.
The plan's keys are those the layers declare (:mod:`vmj.study.keys`).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vmj.errors import VmjError
from vmj.params import Interval, Matches, Table, validate
from vmj.study.cells import Cell, grid
from vmj.study.dataset import SweepDir, partition_schema
from vmj.study.execute import run_cells, worker_modules
from vmj.study.keys import plan_schema
from vmj.study.plan import Plan, Schema, parse_plan
from vmj.study.runners import InProcess, Runner, dask_runner

__all__ = ["SCHEDULER_ADDRESS", "SWEEP_CONSTRAINTS", "Loaded", "SweepSummary", "dry_run",
           "estimate_seconds", "load", "sweep"]  # fmt: skip

#: a Dask scheduler's address: ``[PROTOCOL://]HOST:PORT`` (a host name, IPv4 or [IPv6])
SCHEDULER_ADDRESS = Matches(
    r"((tcp|tls|ws|wss|ucx)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):[0-9]{1,5}"
    r"|inproc://[^\s]+",
    "an address like tcp://HOST:PORT (tcp, tls, ws, wss or ucx; or HOST:PORT)",
)

#: the rules of the execution parameters
SWEEP_CONSTRAINTS: Table = {
    "workers": [Interval(int, 1, None)],
    "scheduler": [SCHEDULER_ADDRESS, None],
}

#: seconds of one core per unit of work (measured on the reference machine; a guide)
_COST = {
    "pair": 2e-5,  # one geometric pair collected
    "frame": 1 / 85,  # one rendered and tracked frame
    "neighbour": 6e-7,  # one neighbour of one query with one estimator
    "servo_step": 1 / 500,  # one geometric servo step with a memory estimator
    "cluster": 2.0,  # starting a local cluster
}


@dataclass(frozen=True)
class Loaded:
    """A checked plan, its text and its grid."""

    plan: Plan
    text: str
    cells: list[Cell]


def load(path: Path, schema: Schema | None = None) -> Loaded:
    """Read the plan at ``path``, check it against ``schema`` (default: the keys the layers
    declare, :func:`vmj.study.keys.plan_schema`) and build every cell."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise VmjError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise VmjError(f"{path}: cannot read the plan ({exc})") from None
    plan = parse_plan(text, plan_schema() if schema is None else schema, str(path))
    return Loaded(plan, text, grid(plan))


def _frames(spec: Any) -> float:
    o = spec.options
    per = 1.0 + (2 * spec.scene.n_joints if o.reference == "orthogonal" else 0)
    return float(o.n * per * (_COST["frame"] if o.source == "image" else _COST["pair"]))


def estimate_seconds(cells: list[Cell], workers: int) -> float:
    """A rough wall-clock estimate of computing ``cells`` on ``workers`` cores."""
    collect: dict[str, float] = {}
    cells_s = 0.0
    for cell in cells:
        for r in (cell.memory, cell.queries):
            if r is not None:
                collect[r.key] = _frames(r.spec)
        if cell.estimate is not None and cell.queries is not None:
            o = cell.estimate.options
            widths = [k if isinstance(k, int) else 200 for k in o.ks] or [200]
            cells_s += (
                cell.queries.spec.options.n * len(o.methods) * sum(widths) * _COST["neighbour"]
            )
        if cell.servo is not None:
            o2 = cell.servo.options
            per = _COST["frame"] if o2.source == "image" else _COST["servo_step"]
            cells_s += o2.steps * o2.legs * per
    start = _COST["cluster"] if workers > 1 else 0.0
    return start + (sum(collect.values()) + cells_s) / workers


def dry_run(loaded: Loaded, out: Path) -> list[dict[str, Any]]:
    """The cells, each with whether it is finished in ``out`` already."""
    folder = SweepDir(out)
    return [
        {"cell": c.path, "key": c.key, "done": folder.done(c.path, c.key)} for c in loaded.cells
    ]


@dataclass(frozen=True)
class SweepSummary:
    """What a sweep did: cells computed and skipped, seconds, per-stage seconds."""

    cells: int
    computed: int
    skipped: int
    seconds: float
    stages: dict[str, float]


def sweep(
    loaded: Loaded,
    out: Path,
    *,
    workers: int = 1,
    scheduler: str | None = None,
    force: bool = False,
    progress: Callable[[int], None] | None = None,
    start: Callable[[int], None] | None = None,
) -> SweepSummary:
    """Compute the plan's unfinished cells into ``out`` (all of them with ``force``).

    ``start(n)`` is called with the number of cells to compute before the work, then
    ``progress(1)`` after each cell written.
    """
    validate({"workers": workers, "scheduler": scheduler}, SWEEP_CONSTRAINTS)
    if scheduler is not None and workers != 1:
        raise VmjError("give workers or scheduler, not both")
    distributed = scheduler is not None or workers > 1
    t0 = time.perf_counter()
    folder = SweepDir(out)
    plan = loaded.plan.to_dict()
    folder.check(plan, force)
    todo = loaded.cells if force else [c for c in loaded.cells if not folder.done(c.path, c.key)]
    # the cluster first: a missing extra or an unreachable scheduler leaves no file behind
    runner: AbstractContextManager[Runner] = (
        dask_runner(workers if scheduler is None else None, scheduler, worker_modules(todo))
        if distributed and todo
        else nullcontext(InProcess())
    )
    try:
        timing_d = _compute(loaded, todo, folder, runner, plan, force, scheduler, progress, start)
    except BaseException as exc:
        if not isinstance(exc, Exception):  # Ctrl-C, a signal: the finished cells stay
            _note_kept(loaded, folder, out)
        raise
    seconds = time.perf_counter() - t0
    schema = partition_schema(loaded.cells[0].parts) if loaded.cells else {}
    folder.write_provenance(
        {
            "plan": plan,
            "complete": True,
            "partition_schema": schema,
            "cells": [{"cell": c.path, "key": c.key} for c in loaded.cells],
            "run": {"computed": len(todo), "seconds": round(seconds, 3), **timing_d},
        }
    )
    return SweepSummary(len(loaded.cells), len(todo), len(loaded.cells) - len(todo), seconds,
                        dict(timing_d["stages_s"]))  # fmt: skip


def _compute(
    loaded: Loaded,
    todo: list[Cell],
    folder: SweepDir,
    runner: AbstractContextManager[Runner],
    plan: dict[str, Any],
    force: bool,
    scheduler: str | None,
    progress: Callable[[int], None] | None,
    start: Callable[[int], None] | None,
) -> dict[str, Any]:
    with runner as run_on:
        folder.prepare(loaded.text, plan, force)
        running = {id(c) for c in todo}
        for c in loaded.cells:
            if id(c) not in running:
                folder.prune(c.path, c.key)
        if start is not None:
            start(len(todo))
        # on a cluster of its own, the shared work runs here while the cluster starts
        local = InProcess() if scheduler is None else None
        timing_d = run_cells(todo, folder, run_on, progress, local=local).to_dict()
    return timing_d


def _note_kept(loaded: Loaded, folder: SweepDir, out: Path) -> None:
    """Tell the CLI how many finished cells an interrupted sweep leaves, and that a rerun
    resumes from them."""
    from vmj.data._run import current_run

    done = sum(folder.done(c.path, c.key) for c in loaded.cells)
    current_run().kept = (
        f"{done} of {len(loaded.cells)} cells finished and kept in {out}; "
        "rerun the same command to resume"
        if done
        else "no cell finished yet; rerun the same command to start again"
    )

"""What a worker computes: collect a table, search neighbours, estimate a cell, run a servo.

A cell's estimate is :func:`vmj.estimation.batch.run`, the one pipeline of ``vmj
estimate`` (with its pair's shared neighbourhoods: :mod:`vmj.study.shared`).

Pure functions of picklable arguments (options, scenes, :class:`~vmj.data.io.Table`
objects, arrays), returning columns and the seconds they took: the same in this
process or on a Dask worker, so results do not depend on where they ran.  No files:
the process that drives the sweep reads and writes them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.data import io
from vmj.study.build import CollectSpec, EstimateSpec, ServoSpec

if TYPE_CHECKING:
    from vmj.estimation.batch import Neighbourhoods

__all__ = [
    "checked_arrays",
    "collect_columns",
    "estimate_columns",
    "search",
    "servo_row",
]

Neighbours = tuple[IntArray, BoolArray]


def collect_columns(spec: CollectSpec) -> tuple[dict[str, np.ndarray], float]:
    """``vmj collect``'s columns for ``spec`` and the seconds it took."""
    from vmj.sim.babble import collect

    t0 = time.perf_counter()
    data = collect(spec.scene, spec.options)
    cols = io.visual_motor_columns(**data)
    return cols, time.perf_counter() - t0


def checked_arrays(mem: io.Table, qry: io.Table) -> tuple[Array, Array, Array, Array, Array | None]:
    """The arrays ``vmj estimate`` takes from its two files, with its checks."""
    mem_s, s_c = mem.s, qry.s
    io.check_finite(mem_s, f"{mem.path}: feature columns s_*")
    io.check_finite(s_c, f"{qry.path}: feature columns s_*")
    return mem.q, mem_s, qry.q, s_c, qry.jacobians() if qry.has_reference else None


def search(spec: EstimateSpec, mem: io.Table, qry: io.Table) -> tuple[Neighbours, float]:
    """The widest neighbour search of the estimate, shared by every cell of the pair.

    The corruption moves features, never joints: the neighbours of the clean memory
    are those of every corrupted one.  With ``k_auto`` it is the widest candidate K.
    """
    from vmj.estimation.batch import search as find

    t0 = time.perf_counter()
    mem_q, mem_s, q_c, _, _ = checked_arrays(mem, qry)
    found = find(spec.options, mem_q, mem_s, q_c)
    return found, time.perf_counter() - t0


def estimate_columns(
    spec: EstimateSpec,
    mem: io.Table,
    qry: io.Table,
    neighbours: Neighbourhoods | Neighbours | None,
    provenances: Sequence[Any] | None = None,
) -> tuple[list[dict[str, np.ndarray]], float, dict[str, Any]]:
    """``vmj estimate``'s result columns for the memory ``mem`` and queries ``qry``.

    :func:`vmj.estimation.batch.run` with the pair's ``neighbours`` (None: its own
    search).  One set of columns per memory provenance of ``provenances`` (default:
    ``mem``'s; the memories of a sweep with the same pairs differ only in the
    ``corruption_*`` columns), the seconds it took and what the provenance step adds
    (``k_auto``).
    """
    from vmj.estimation.batch import memory_corruption, run

    t0 = time.perf_counter()
    mem_q, mem_s, q_c, s_c, J_ref = checked_arrays(mem, qry)
    res = run(spec.options, mem_q, mem_s, q_c, s_c, J_ref, neighbours=neighbours)
    given = [mem.provenance] if provenances is None else provenances
    cols = [res.columns(spec.save_jacobians, memory_corruption(p)) for p in given]
    step: dict[str, Any] = {} if res.k_choice is None else {"k_auto": res.k_choice}
    return cols, time.perf_counter() - t0, step


def servo_row(
    spec: ServoSpec, memory: tuple[Array, Array] | None
) -> tuple[dict[str, Any], float, dict[str, Any]]:
    """One ``vmj servo`` run: its summary flattened to one row (lists split by index)."""
    from vmj.servo.loop import servo

    t0 = time.perf_counter()
    step: dict[str, Any] = {}
    if memory is None and spec.scenario is not None:  # the scenario babbles its own memory
        memory, record = spec.scenario.memory_pairs()
        step["inputs"] = {"memory": record} if record else {}
    result = servo(spec.scene, spec.options, spec.start, spec.goal, memory)
    row: dict[str, Any] = {}
    for key, value in result.summary.items():
        if isinstance(value, list | tuple):
            if key == "leg_steps":  # one value per leg: the count and the last
                row["leg_steps_last"] = int(value[-1]) if value else -1
                continue
            for j, v in enumerate(value):
                row[f"{key}_{j}"] = v
        else:
            row[key] = value
    row["converged"] = result.summary["status"] == "converged"
    return row, time.perf_counter() - t0, step | {"result": result.summary}

"""Servo statistics: many random start/goal pairs per estimator and outlier condition.

For trial ``i`` of a run with seed ``seed`` the loop gets the seed
``SeedSequence([seed, i]).generate_state(1)[0]``; the start/goal pair and every
outlier draw come from it.  Every estimator and condition therefore sees the same
start/goal pairs (a paired comparison), and a trial's result does not depend on
how many processes ran or in which order.

The memory is shared: each trial starts from the same memory (copied) and grows
its own copy during the run.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array
from vmj.servo.loop import servo
from vmj.servo.options import (
    DEFAULT_CONDITIONS,
    DEFAULT_ESTIMATORS,
    STATS_CONSTRAINTS,
    STATUSES,
    StatsOptions,
    condition_name,
    parse_conditions,
)
from vmj.sim.scene import Scene

__all__ = [
    "DEFAULT_CONDITIONS",
    "DEFAULT_ESTIMATORS",
    "STATS_CONSTRAINTS",
    "StatsOptions",
    "markdown_table",
    "parse_conditions",
    "run_stats",
    "summarise",
    "trial_columns",
    "trial_seed",
]


def trial_seed(seed: int, trial: int) -> int:
    """The loop seed of trial ``trial`` (independent of jobs and ordering)."""
    return int(np.random.SeedSequence([seed, trial]).generate_state(1)[0])


# one task: (estimator, condition index, trial)
Task = tuple[str, int, int]

_W: dict[str, Any] = {}


def _init(scene: Scene, memory: tuple[Array, Array] | None, opts: StatsOptions) -> None:
    _W["scene"], _W["memory"], _W["opts"] = scene, memory, opts


def _run_task(task: Task) -> dict[str, Any]:
    scene: Scene = _W["scene"]
    memory = _W["memory"]
    opts: StatsOptions = _W["opts"]
    est, ci, trial = task
    run_opts = replace(
        opts.base, estimator=est, outliers=opts.conditions[ci], seed=trial_seed(opts.seed, trial)
    )
    r = servo(scene, run_opts, memory=memory)
    s = r.summary
    return {
        "estimator": est,
        "condition": condition_name(opts.conditions[ci]),
        "condition_index": ci,
        "trial": trial,
        "trial_seed": run_opts.seed,
        "status": s["status"],
        "converged": s["status"] == "converged",
        "steps": s["steps"],
        "first_leg_steps": s["leg_steps"][0] if s["leg_steps"] else -1,
        "last_leg_steps": s["leg_steps"][-1] if len(s["leg_steps"]) == run_opts.legs else -1,
        "initial_image_error_px": s["initial_image_error_px"],
        "final_image_error_px": s["final_image_error_px"],
        "final_position_error_m": s["final_position_error_m"],
        "start": s["start"],
        "goal": s["goal"],
    }


def run_stats(
    scene: Scene,
    memory: tuple[Array, Array] | None,
    opts: StatsOptions,
    progress: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """Every trial of the grid, sorted by (estimator order, condition, trial)."""
    opts.validate(scene.n_joints)
    tasks: list[Task] = [
        (e, ci, i)
        for e in opts.estimators
        for ci in range(len(opts.conditions))
        for i in range(opts.trials)
    ]
    results: list[dict[str, Any]] = []
    if opts.jobs == 1:
        _init(scene, memory, opts)
        try:
            for t in tasks:
                results.append(_run_task(t))
                if progress is not None:
                    progress(1)
        finally:
            _W.clear()
    else:
        # spawn: the parent has BLAS/numba threads, and fork after threads is unsafe
        ctx = multiprocessing.get_context("spawn")
        env_threads = os.environ.get("NUMBA_NUM_THREADS")
        os.environ["NUMBA_NUM_THREADS"] = "1"  # one core per worker process
        try:
            with ProcessPoolExecutor(
                max_workers=opts.jobs,
                mp_context=ctx,
                initializer=_init,
                initargs=(scene, memory, opts),
            ) as pool:
                for res in pool.map(
                    _run_task, tasks, chunksize=max(1, len(tasks) // (8 * opts.jobs))
                ):
                    results.append(res)
                    if progress is not None:
                        progress(1)
        finally:
            if env_threads is None:
                os.environ.pop("NUMBA_NUM_THREADS", None)
            else:
                os.environ["NUMBA_NUM_THREADS"] = env_threads
    order = {e: i for i, e in enumerate(opts.estimators)}
    results.sort(key=lambda r: (order[r["estimator"]], r["condition_index"], r["trial"]))
    return results


def trial_columns(results: Sequence[dict[str, Any]], n_joints: int) -> dict[str, NDArray[Any]]:
    """Per-trial results as columns (start/goal split into ``start_j`` / ``goal_j``)."""
    cols: dict[str, NDArray[Any]] = {}
    for key in ("estimator", "condition", "status"):
        cols[key] = np.array([r[key] for r in results], dtype=object)
    for key in (
        "trial",
        "trial_seed",
        "steps",
        "condition_index",
        "first_leg_steps",
        "last_leg_steps",
    ):
        cols[key] = np.array([r[key] for r in results], dtype=np.int64)
    cols["converged"] = np.array([r["converged"] for r in results], dtype=bool)
    for key in ("initial_image_error_px", "final_image_error_px", "final_position_error_m"):
        cols[key] = np.array([r[key] for r in results], dtype=np.float64)
    for j in range(n_joints):
        cols[f"start_{j}"] = np.array([r["start"][j] for r in results], dtype=np.float64)
        cols[f"goal_{j}"] = np.array([r["goal"][j] for r in results], dtype=np.float64)
    return cols


def _median(values: Sequence[int]) -> float:
    v = [x for x in values if x >= 0]
    return float(np.median(v)) if v else float("nan")


def summarise(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (estimator, condition): success rate and median steps to converge."""
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["estimator"], r["condition_index"]), []).append(r)
    rows = []
    for (est, _ci), rs in groups.items():
        conv = [r for r in rs if r["converged"]]
        counts = {st: sum(r["status"] == st for r in rs) for st in STATUSES}
        rows.append(
            {
                "estimator": est,
                "condition": rs[0]["condition"],
                "condition_index": rs[0]["condition_index"],
                "trials": len(rs),
                "success_rate": len(conv) / len(rs),
                "median_steps": _median([r["steps"] for r in conv]),
                "median_first_leg_steps": _median([r["first_leg_steps"] for r in conv]),
                "median_last_leg_steps": _median([r["last_leg_steps"] for r in conv]),
                "median_final_position_error_mm": float(
                    1e3 * np.median([r["final_position_error_m"] for r in rs])
                ),
                **counts,
            }
        )
    return rows


def markdown_table(rows: Sequence[dict[str, Any]], legs: int = 1) -> str:
    """The summary rows as a Markdown table (grouped by condition, in the given order).

    With ``legs > 1`` two more columns give the median steps of the first and the
    last leg (over the converged trials).
    """

    def num(x: float) -> str:
        return "-" if np.isnan(x) else f"{x:.0f}"

    extra_head = " median steps, leg 1 | median steps, last leg |" if legs > 1 else ""
    head = (
        "| condition | estimator | trials | success | median steps to converge |"
        f"{extra_head} converged / diverged / lost / max_steps | "
        "median final position error (mm) |\n"
        f"|---|---|---:|---:|---:|{'---:|---:|' if legs > 1 else ''}---|---:|\n"
    )
    body = []
    for r in sorted(rows, key=lambda r: int(r.get("condition_index", 0))):
        extra = (
            f" {num(r['median_first_leg_steps'])} | {num(r['median_last_leg_steps'])} |"
            if legs > 1
            else ""
        )
        body.append(
            f"| {r['condition']} | {r['estimator']} | {r['trials']} | "
            f"{100 * r['success_rate']:.0f} % | {num(r['median_steps'])} |{extra} "
            f"{r['converged']} / {r['diverged']} / {r['lost']} / {r['max_steps']} | "
            f"{r['median_final_position_error_mm']:.2f} |"
        )
    return head + "\n".join(body) + "\n"

"""Servo statistics: many random start/goal pairs per estimator, condition and control.

For trial ``i`` of a run with seed ``seed`` the loop gets the seed
``SeedSequence([seed, i]).generate_state(1)[0]``; the start/goal pair and every
outlier draw come from it.  Every estimator and condition therefore sees the same
start/goal pairs (a paired comparison), and a trial's result does not depend on
how many processes ran or in which order.

The memory is shared: each trial starts from the same memory (copied) and grows
its own copy during the run.  With ``model="auto"`` each memory estimator's local model
is chosen once on it (:func:`choose_models`), and every trial runs with that model.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj._types import Array
from vmj.estimation.kselect import KChoice
from vmj.estimation.models import AUTO
from vmj.params import OneOf, check
from vmj.servo.loop import servo
from vmj.servo.options import STATUSES
from vmj.servo.sources import check_memory, choose_model
from vmj.servo.stats_options import (
    DEFAULT_CONDITIONS,
    DEFAULT_ESTIMATORS,
    STATS_CONSTRAINTS,
    StatsOptions,
    condition_name,
    parse_conditions,
)
from vmj.servo.tasks import TASKS, Trial, draw_trial
from vmj.sim.scene import Scene

#: the entropy word that separates a trial's task draw from its loop streams
TASK_STREAM = 18

__all__ = [
    "DEFAULT_CONDITIONS",
    "DEFAULT_ESTIMATORS",
    "OWN_POSES",
    "STATS_CONSTRAINTS",
    "StatsOptions",
    "choose_models",
    "draw_trials",
    "markdown_table",
    "parse_conditions",
    "run_stats",
    "summarise",
    "trial_columns",
    "trial_seed",
    "wilson_interval",
]


#: the normal quantile of a two-sided 95 % interval
WILSON_Z = 1.959963984540054


def trial_seed(seed: int, trial: int) -> int:
    """The loop seed of trial ``trial`` (independent of jobs and ordering)."""
    return int(np.random.SeedSequence([seed, trial]).generate_state(1)[0])


# one task: (estimator, condition index, control, trial)
Task = tuple[str, int, str, int]

_W: dict[str, Any] = {}


#: the task families whose trials draw poses of their own (:func:`vmj.servo.tasks.draw_trial`)
OWN_POSES = ("reach-far", "moving-target", "large-motion")


def draw_trials(scene: Scene, opts: StatsOptions, task: str) -> dict[int, Trial]:
    """Trial ``i``'s poses from ``[trial seed, TASK_STREAM]``, drawn once for every
    estimator, condition and control (empty for a family the loop draws itself)."""
    if task not in OWN_POSES:
        return {}
    return {
        i: draw_trial(scene, task, np.random.default_rng([trial_seed(opts.seed, i), TASK_STREAM]))
        for i in range(opts.trials)
    }


def choose_models(
    scene: Scene, memory: tuple[Array, Array] | None, opts: StatsOptions
) -> dict[str, KChoice]:
    """``model="auto"``: each memory estimator's model, chosen once on the starting
    ``memory`` (:func:`vmj.servo.sources.choose_model`); empty for a given model."""
    if opts.base.model != AUTO:
        return {}
    memory = check_memory(memory, scene.n_joints, scene.n_features)
    out: dict[str, KChoice] = {}
    for e in opts.estimators:
        choice = choose_model(replace(opts.base, estimator=e), memory)[2]
        if choice is not None:
            out[e] = choice
    return out


def _init(
    scene: Scene,
    memory: tuple[Array, Array] | None,
    opts: StatsOptions,
    task: str = "default",
    trials: dict[int, Trial] | None = None,
    models: dict[str, str] | None = None,
) -> None:
    _W["scene"], _W["memory"], _W["opts"], _W["task"] = scene, memory, opts, task
    _W["trials"] = trials if trials is not None else draw_trials(scene, opts, task)
    _W["models"] = models or {}


def _init_worker(
    parent: int,
    scene: Scene,
    memory: tuple[Array, Array] | None,
    opts: StatsOptions,
    task: str = "default",
    trials: dict[int, Trial] | None = None,
    models: dict[str, str] | None = None,
) -> None:
    """A worker process: Ctrl-C is the parent's to handle, and it dies with the parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    end_with_parent(parent)
    _init(scene, memory, opts, task, trials, models)


def end_with_parent(parent: int) -> None:
    """End this process when the process ``parent`` ends (Linux: ``PR_SET_PDEATHSIG``;
    elsewhere a watcher thread polls the parent's id twice a second)."""
    if sys.platform.startswith("linux"):
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:  # the parent died before the request took effect
            os._exit(1)
        return

    def watch() -> None:  # pragma: no cover - not Linux
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()  # pragma: no cover


#: prctl(2) option: the signal the kernel sends a process when its parent ends
_PR_SET_PDEATHSIG = 1


def _run_task(task: Task) -> dict[str, Any]:
    scene: Scene = _W["scene"]
    memory = _W["memory"]
    opts: StatsOptions = _W["opts"]
    est, ci, control, trial = task
    cond = opts.conditions[ci]
    models: dict[str, str] = _W["models"]
    run_opts = replace(
        opts.base,
        estimator=est,
        model=models.get(est) or opts.base.model,
        outliers=cond.outliers,
        measurement_outliers=cond.measurement_outliers,
        control=control,
        seed=trial_seed(opts.seed, trial),
    )
    t = _W["trials"].get(trial)
    if t is not None:  # poses of their own (vmj.servo.tasks)
        r = servo(scene, run_opts, t.start, t.goal, memory, goal_path=t.goal_path)
    else:
        r = servo(scene, run_opts, memory=memory)
    s = r.summary
    legs = s["leg_steps"]
    chosen = {"model": models.get(est, "")} if models else {}
    return {
        **chosen,
        "estimator": est,
        "condition": condition_name(cond),
        "condition_index": ci,
        "control": control,
        "trial": trial,
        "trial_seed": run_opts.seed,
        "status": s["status"],
        "converged": s["status"] == "converged",
        "steps": s["steps"],
        "frames": s["frames"],
        "first_leg_steps": legs[0] if legs else -1,
        "last_leg_steps": legs[-1] if len(legs) == run_opts.n_legs else -1,
        "initial_image_error_px": s["initial_image_error_px"],
        "start_error_px": s["initial_image_error_px"],
        "start_markers_out": r.s_goal.size // 2 - int(r.log["n_visible"][0]),
        "final_image_error_px": s["final_image_error_px"],
        "final_position_error_m": s["final_position_error_m"],
        "start": s["start"],
        "goal": s["goal"],
    }


def _pooled(
    tasks: list[Task],
    scene: Scene,
    memory: tuple[Array, Array] | None,
    opts: StatsOptions,
    progress: Callable[[int], None] | None,
    task: str = "default",
    models: dict[str, str] | None = None,
) -> list[dict[str, Any]]:
    """The tasks on ``opts.jobs`` worker processes; any exception (Ctrl-C, a signal)
    terminates the workers at once."""
    # spawn: the parent has BLAS/numba threads, and fork after threads is unsafe
    ctx = multiprocessing.get_context("spawn")
    env_threads = os.environ.get("NUMBA_NUM_THREADS")
    os.environ["NUMBA_NUM_THREADS"] = "1"  # one core per worker process
    results: list[dict[str, Any]] = []
    try:
        trials = draw_trials(scene, opts, task)
        args = (os.getpid(), scene, memory, opts, task, trials, models)
        pool = ctx.Pool(opts.jobs, _init_worker, args)
    finally:
        if env_threads is None:
            os.environ.pop("NUMBA_NUM_THREADS", None)
        else:
            os.environ["NUMBA_NUM_THREADS"] = env_threads
    try:
        chunk = max(1, len(tasks) // (8 * opts.jobs))
        for res in pool.imap(_run_task, tasks, chunksize=chunk):
            results.append(res)
            if progress is not None:
                progress(1)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()
    return results


def run_stats(
    scene: Scene,
    memory: tuple[Array, Array] | None,
    opts: StatsOptions,
    progress: Callable[[int], None] | None = None,
    task: str = "default",
    models: dict[str, KChoice] | None = None,
) -> list[dict[str, Any]]:
    """Every trial of the grid, sorted by (estimator order, condition, control, trial).

    ``task``: the family of :mod:`vmj.servo.tasks` (``reach-far`` and ``moving-target``
    draw trial ``i``'s poses from ``[trial seed, TASK_STREAM]``, the same for every
    estimator; the others let the loop draw them as always).  ``models``: the choices of
    ``model="auto"`` (:func:`choose_models`, made here when not given); each trial then
    records its estimator's chosen ``model`` ("" for a source without a memory).
    """
    opts.validate(scene.n_joints)
    check("task", task, [OneOf(*TASKS)])
    if models is None:
        models = choose_models(scene, memory, opts)
    chosen = {e: str(c.model) for e, c in models.items()}
    if opts.base.model == AUTO:
        chosen = {e: chosen.get(e, "") for e in opts.estimators}
    tasks: list[Task] = [
        (e, ci, c, i)
        for e in opts.estimators
        for ci in range(len(opts.conditions))
        for c in opts.controls
        for i in range(opts.trials)
    ]
    results: list[dict[str, Any]] = []
    if opts.jobs == 1:
        _init(scene, memory, opts, task, models=chosen)
        try:
            for t in tasks:
                results.append(_run_task(t))
                if progress is not None:
                    progress(1)
        finally:
            _W.clear()
    else:
        results = _pooled(tasks, scene, memory, opts, progress, task, chosen)
    order = {e: i for i, e in enumerate(opts.estimators)}
    controls = {c: i for i, c in enumerate(opts.controls)}
    results.sort(
        key=lambda r: (
            order[r["estimator"]],
            r["condition_index"],
            controls[r["control"]],
            r["trial"],
        )
    )
    return results


def trial_columns(results: Sequence[dict[str, Any]], n_joints: int) -> dict[str, NDArray[Any]]:
    """Per-trial results as columns (start/goal split into ``start_j`` / ``goal_j``)."""
    cols: dict[str, NDArray[Any]] = {}
    for key in ("estimator", "condition", "control", "status"):
        cols[key] = np.array([r[key] for r in results], dtype=object)
    if results and "model" in results[0]:  # model=auto: the model each trial ran with
        cols["model"] = np.array([r["model"] for r in results], dtype=object)
    for key in (
        "trial",
        "trial_seed",
        "steps",
        "frames",
        "start_markers_out",
        "condition_index",
        "first_leg_steps",
        "last_leg_steps",
    ):
        cols[key] = np.array([r[key] for r in results], dtype=np.int64)
    cols["converged"] = np.array([r["converged"] for r in results], dtype=bool)
    for key in (
        "initial_image_error_px",
        "start_error_px",
        "final_image_error_px",
        "final_position_error_m",
    ):
        cols[key] = np.array([r[key] for r in results], dtype=np.float64)
    for j in range(n_joints):
        cols[f"start_{j}"] = np.array([r["start"][j] for r in results], dtype=np.float64)
        cols[f"goal_{j}"] = np.array([r["goal"][j] for r in results], dtype=np.float64)
    return cols


def _median(values: Sequence[int]) -> float:
    v = [x for x in values if x >= 0]
    return float(np.median(v)) if v else float("nan")


def wilson_interval(successes: int, trials: int, z: float = WILSON_Z) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % for the default ``z``)."""
    if trials <= 0:
        return float("nan"), float("nan")
    p = successes / trials
    d = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / d
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / d
    return max(0.0, centre - half), min(1.0, centre + half)


def summarise(results: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (estimator, condition, control): the success rate with its 95 %
    Wilson interval, the median steps to converge, the endings."""
    groups: dict[tuple[str, int, str], list[dict[str, Any]]] = {}
    for r in results:
        groups.setdefault((r["estimator"], r["condition_index"], r["control"]), []).append(r)
    rows = []
    for (est, _ci, control), rs in groups.items():
        conv = [r for r in rs if r["converged"]]
        counts = {st: sum(r["status"] == st for r in rs) for st in STATUSES}
        low, high = wilson_interval(len(conv), len(rs))
        rows.append(
            {
                "estimator": est,
                "condition": rs[0]["condition"],
                "condition_index": rs[0]["condition_index"],
                "control": control,
                "trials": len(rs),
                "successes": len(conv),
                "success_rate": len(conv) / len(rs),
                "success_low": low,
                "success_high": high,
                "median_steps": _median([r["steps"] for r in conv]),
                "median_frames": _median([r["frames"] for r in conv]),
                "median_start_error_px": float(np.median([r["start_error_px"] for r in rs])),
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

    The success rate is followed by its 95 % Wilson interval.  With ``legs > 1`` two
    more columns give the median steps of the first and the last leg (over the
    converged trials).
    """

    def num(x: float) -> str:
        return "-" if np.isnan(x) else f"{x:.0f}"

    extra_head = " median steps, leg 1 | median steps, last leg |" if legs > 1 else ""
    head = (
        "| condition | control | estimator | trials | success | 95 % interval | "
        f"median frames to converge |{extra_head} converged / diverged / lost / max_steps | "
        "median final position error (mm) |\n"
        f"|---|---|---|---:|---:|---:|---:|{'---:|---:|' if legs > 1 else ''}---|---:|\n"
    )
    body = []
    for r in sorted(rows, key=lambda r: int(r.get("condition_index", 0))):
        extra = (
            f" {num(r['median_first_leg_steps'])} | {num(r['median_last_leg_steps'])} |"
            if legs > 1
            else ""
        )
        body.append(
            f"| {r['condition']} | {r['control']} | {r['estimator']} | {r['trials']} | "
            f"{100 * r['success_rate']:.0f} % | "
            f"{100 * r['success_low']:.0f}-{100 * r['success_high']:.0f} % | "
            f"{num(r['median_frames'])} |{extra} "
            f"{r['converged']} / {r['diverged']} / {r['lost']} / {r['max_steps']} | "
            f"{r['median_final_position_error_mm']:.2f} |"
        )
    return head + "\n".join(body) + "\n"

"""The whole closed-loop step against the estimator step alone (issue 25's floor).

    .venv/bin/python benchmarks/bench_loop_step.py [--memory 100000] [--legs 10] [--runs 3]

A Panda (N = 7, M = 16), eye-in-hand, geometric source, IRLS-GM with K = 200 on a
memory of ``--memory`` babbled pairs.  Each run servoes start -> goal ``--legs``
times (the arm put back at the start after each convergence) and reports per frame:

- the loop: everything one frame does (observe with the geometric source, judge,
  estimate, control with the default law --damping auto, log): wall clock from the
  loop's own timer, and the CPU time of the process while the loop runs (its frames
  only: the set-up, the memory's k-d tree, the first estimate are before it);
- the estimator alone: the same memory source stepped through the same (q, s) stream
  outside the loop, in the same process and run (wall and CPU);
- the loop with --damping 0 (the pseudo-inverse law), the same seeds;
- with ``--parts``, one more run of each seed that times the parts of a frame (CPU,
  each call wrapped: about a microsecond a call more) and prints them as a table.

The script runs on an older checkout too (``PYTHONPATH=OLD``: the same figures of that
code; ``--parts`` needs this one's modules), to compare two versions in one sitting.

Run it with one BLAS thread (``OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1``): a BLAS
thread pool that spins counts in the process's CPU time.  Floor: the loop step at
most 1 ms.  On a busy machine the wall clock counts the
other processes' time too: the CPU times are the cost; read the ratios, measured side
by side in one run; the load average is printed with them.
"""

from __future__ import annotations

import argparse
import functools
import os
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import numpy as np

import vmj.servo.sources as sources
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.neighbours import GrowingIndex
from vmj.servo.frame import FrameLoop
from vmj.servo.law import ControlLaw
from vmj.servo.log import RunLog
from vmj.servo.loop import servo, single_threaded_kernels
from vmj.servo.options import ServoOptions
from vmj.servo.sources import make_jacobian_source
from vmj.servo.stepper import Stepper
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import build_scene

#: the parts of a frame: (label, owner, attribute); a frame's CPU less their sum is the rest
#: (the compiled call's owner, vmj.estimation._kernel_one, is filled in by _parts_table)
PARTS: list[tuple[str, Any, str]] = [
    ("observe (geometric source at the new pose)", Stepper, "_put"),
    ("judge the frame, start its log row", FrameLoop, "see"),
    ("divergence test", FrameLoop, "diverging"),
    ("neighbour search (k-d tree, canonical distances)", GrowingIndex, "ranked"),
    ("k nearest + IRLS + finish (one compiled call)", None, "estimate"),
    ("estimate: the rest of predict_one", sources, "predict_one"),
    ("memory append (partial_fit)", LocalJacobianEstimator, "partial_fit"),
    ("source: the rest of its step", sources.MemorySource, "step"),
    ("control law (SVD, damping, clamp, limits)", ControlLaw, "command"),
    ("log the command", RunLog, "command"),
]
#: a part that contains others: its own time is its total less theirs
INSIDE = {
    PARTS[5][0]: (PARTS[3][0], PARTS[4][0]),  # predict_one: the search, the compiled call
    PARTS[7][0]: (PARTS[5][0], PARTS[6][0]),  # the source's step: predict_one, the append
}


@contextmanager
def _timed_parts(parts: list[tuple[str, Any, str]]) -> Iterator[dict[str, float]]:
    """CPU seconds of each of ``parts`` inside the loop (not its start), by wrapping, and
    of the loop itself (``"frame"``)."""
    spent: dict[str, float] = defaultdict(float)
    inside = [False]
    saved = [
        (owner, name, getattr(owner, name)) for _, owner, name in [*parts, ("", Stepper, "run")]
    ]

    def wrap(label: str, f: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(f)
        def timed(*args: Any, **kwargs: Any) -> Any:
            if not inside[0]:
                return f(*args, **kwargs)
            t = time.process_time()
            try:
                return f(*args, **kwargs)
            finally:
                spent[label] += time.process_time() - t

        return timed

    def run(self: Stepper, *args: Any) -> Any:
        inside[0] = True
        t = time.process_time()
        try:
            return saved[-1][2](self, *args)
        finally:
            inside[0] = False
            spent["frame"] += time.process_time() - t

    for (label, owner, name), (_, _, f) in zip(parts, saved, strict=False):
        setattr(owner, name, wrap(label, f))
    Stepper.run = run  # type: ignore[method-assign,assignment]
    try:
        yield spent
    finally:
        for owner, name, f in saved:
            setattr(owner, name, f)


def _parts_table(scene, base, memory, seeds) -> None:  # type: ignore[no-untyped-def]
    """The table of a frame's parts (CPU ms a frame) over one run of each seed."""
    from vmj.estimation import _kernel_one

    parts = [(label, _kernel_one if owner is None else owner, name) for label, owner, name in PARTS]
    frames = 0
    with _timed_parts(parts) as spent:
        for seed in seeds:
            frames += len(servo(scene, replace(base, seed=seed), memory=memory).log["step"])
    own = dict(spent)
    for outer, inner in INSIDE.items():
        own[outer] = spent[outer] - sum(spent[i] for i in inner)
    total = spent["frame"]
    print(f"\nparts of a frame, CPU ms a frame over {frames} frames (wrapped calls):")
    print("| part | ms | share |\n|---|---:|---:|")
    for label, _, _ in PARTS:
        print(f"| {label} | {1e3 * own[label] / frames:.3f} | {own[label] / total:.0%} |")
    rest = total - sum(own[label] for label, _, _ in PARTS)
    print(f"| the loop's own (stepper, estimator view, glue) | {1e3 * rest / frames:.3f} | "
          f"{rest / total:.0%} |")  # fmt: skip
    print(f"| **the frame** | **{1e3 * total / frames:.3f}** | 100% |")


def _estimator_alone(scene, opts, memory, log) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """(wall, CPU) ms a step of the memory source on the run's own (q, seen s) stream."""
    N, M = scene.n_joints, scene.n_features
    Q = np.column_stack([log[f"q_{j}"] for j in range(N)])
    S = np.column_stack([log[f"seen_s_{i}"] for i in range(M)])
    source = make_jacobian_source(scene, opts, (memory[0].copy(), memory[1].copy()))
    with single_threaded_kernels():
        source.start(Q[0], S[0], lambda rows: rows)
        t0, c0 = time.perf_counter(), time.process_time()
        for q, s in zip(Q[:-1], S[:-1], strict=True):
            source.step(q, s, s)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = max(len(Q) - 1, 1)
    return 1e3 * wall / n, 1e3 * cpu / n


def _loop(scene, opts, memory) -> tuple[float, float, int, float]:  # type: ignore[no-untyped-def]
    """(wall, CPU) ms a frame of the loop, its frames, the estimator's wall ms a step."""
    with _timed_parts([]) as spent:
        r = servo(scene, opts, memory=memory)
    cpu = spent["frame"]
    n = len(r.log["step"])
    return 1e3 * r.timing["loop_s"] / n, 1e3 * cpu / n, n, r.timing["estimator_ms_per_step"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--memory", type=int, default=100_000)
    ap.add_argument("--legs", type=int, default=10)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--parts", action="store_true", help="also time the parts of a frame")
    args = ap.parse_args()
    scene = build_scene(robot="panda")
    t0 = time.perf_counter()
    data = collect(scene, CollectOptions(n=args.memory, seed=0))
    memory = (data["q"], data["s"])
    took = time.perf_counter() - t0
    print(f"memory: {args.memory} pairs, N={scene.n_joints}, babbled in {took:.1f} s")
    load0 = os.getloadavg()
    base = ServoOptions(estimator="irls-gm", k=200, legs=args.legs, steps=100_000)
    _loop(scene, replace(base, seed=99, legs=1), memory)  # compile and warm up, discarded
    rows = []
    for run in range(args.runs):
        opts = replace(base, seed=100 + run)
        wall, cpu, n, est_in = _loop(scene, opts, memory)
        wall0, cpu0, _, _ = _loop(scene, replace(opts, damping="0"), memory)
        r = servo(scene, opts, memory=memory)
        est_wall, est_cpu = _estimator_alone(scene, opts, memory, r.log)
        rows.append((wall, cpu, wall0, cpu0, est_wall, est_cpu))
        print(
            f"run {run}: {n} frames; loop {wall:.3f} ms wall, {cpu:.3f} ms CPU a frame "
            f"(--damping 0: {wall0:.3f} wall, {cpu0:.3f} CPU); estimator alone {est_wall:.3f} "
            f"wall, {est_cpu:.3f} CPU (inside the loop {est_in:.3f} wall); "
            f"loop / estimator (CPU) {cpu / est_cpu:.2f}x"
        )
    m = np.median(np.asarray(rows), axis=0)
    print(
        f"median over {args.runs} runs, ms a frame: loop {m[0]:.3f} wall / {m[1]:.3f} CPU; "
        f"--damping 0 {m[2]:.3f} / {m[3]:.3f}; estimator alone {m[4]:.3f} / {m[5]:.3f}; "
        f"loop / estimator (CPU) {m[1] / m[5]:.2f}x; the rest of the loop {m[1] - m[5]:.3f} ms "
        f"CPU; floor <= 1 ms (CPU): {'met' if m[1] <= 1.0 else 'NOT met'}"
    )
    if args.parts:
        _parts_table(scene, base, memory, [100 + run for run in range(args.runs)])
    load1 = os.getloadavg()
    print(
        f"load average (1 min) {load0[0]:.2f} at the start, {load1[0]:.2f} at the end, "
        f"on {os.cpu_count()} cores: above the cores, the other processes share them"
    )


if __name__ == "__main__":
    main()

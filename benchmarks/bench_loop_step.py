"""The whole closed-loop step against the estimator step alone (issue 25's floor).

    .venv/bin/python benchmarks/bench_loop_step.py [--memory 100000] [--steps 300] [--runs 3]

A Panda (N = 7, M = 16), eye-in-hand, geometric source, IRLS-GM with K = 200 on a
memory of ``--memory`` babbled pairs.  Each run servoes for ``--steps`` frames (the
threshold set below reach, so every frame has a command) and reports per step:

- the loop: everything one frame does (observe with the geometric source, judge,
  estimate, control with the default law --damping auto, log), from the loop's own
  timer;
- the estimator alone: the same memory source stepped through the same (q, s) stream
  outside the loop, in the same process and run;
- the loop with --damping 0 (the pseudo-inverse law), the same seeds.

Floor: the loop step at most 1 ms.  Timings are wall-clock on a possibly busy
machine: read the ratios, measured side by side in one run.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from vmj.servo.loop import servo, single_threaded_kernels
from vmj.servo.options import ServoOptions
from vmj.servo.sources import make_jacobian_source
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import build_scene


def _estimator_alone(scene, opts, memory, log) -> float:  # type: ignore[no-untyped-def]
    """ms a step of the memory source on the run's own (q, seen s) stream."""
    N, M = scene.n_joints, scene.n_features
    Q = np.column_stack([log[f"q_{j}"] for j in range(N)])
    S = np.column_stack([log[f"seen_s_{i}"] for i in range(M)])
    source = make_jacobian_source(scene, opts, (memory[0].copy(), memory[1].copy()))
    with single_threaded_kernels():
        source.start(Q[0], S[0], lambda rows: rows)
        t0 = time.perf_counter()
        for q, s in zip(Q[:-1], S[:-1], strict=True):
            source.step(q, s, s)
        dt = time.perf_counter() - t0
    return 1e3 * dt / max(len(Q) - 1, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--memory", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    scene = build_scene(robot="panda")
    t0 = time.perf_counter()
    data = collect(scene, CollectOptions(n=args.memory, seed=0))
    memory = (data["q"], data["s"])
    took = time.perf_counter() - t0
    print(f"memory: {args.memory} pairs, N={scene.n_joints}, babbled in {took:.1f} s")
    base = ServoOptions(
        estimator="irls-gm", k=200, steps=args.steps, threshold_px=1e-9, detect_divergence=False
    )
    rows = []
    for run in range(args.runs):
        opts = replace(base, seed=100 + run)
        r = servo(scene, opts, memory=memory)
        r0 = servo(scene, replace(opts, damping="0"), memory=memory)
        n = len(r.log["step"])
        loop_ms = 1e3 * r.timing["loop_s"] / n
        loop0_ms = 1e3 * r0.timing["loop_s"] / len(r0.log["step"])
        est_ms = _estimator_alone(scene, opts, memory, r.log)
        rows.append((loop_ms, loop0_ms, est_ms, r.timing["estimator_ms_per_step"]))
        print(
            f"run {run}: {n} frames; loop {loop_ms:.3f} ms/step (--damping 0: {loop0_ms:.3f}); "
            f"estimator alone {est_ms:.3f} ms/step (inside the loop "
            f"{r.timing['estimator_ms_per_step']:.3f}); loop / estimator {loop_ms / est_ms:.2f}x"
        )
    med = np.median(np.asarray(rows), axis=0)
    print(
        f"median over {args.runs} runs: loop {med[0]:.3f} ms/step, --damping 0 {med[1]:.3f}, "
        f"estimator alone {med[2]:.3f}; loop / estimator {med[0] / med[2]:.2f}x; "
        f"the rest of the loop {med[0] - med[3]:.3f} ms/step; floor <= 1 ms: "
        f"{'met' if med[0] <= 1.0 else 'NOT met'}"
    )


if __name__ == "__main__":
    main()

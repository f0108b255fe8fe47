"""Any arm, any camera: geometric collection and servo-step figures per robot, one run.

    .venv/bin/python benchmarks/bench_robots.py [--n 262144] [--memory 100000] [--quick]

1. Geometric collection (``vmj.sim.babble.collect``, uniform, no reference, then with
   the exact reference J): pairs/s for every preset and camera, with the WAM (the
   paper's arm, 4 joints) as the baseline measured in the same run.
   Target: >= 100,000 pairs/s for a 7-DOF preset.
2. The servo step on a ``--memory``-pair memory (K = 200 nearest neighbours +
   IRLS-GM, warm-started, the pair appended every step, as the loop does it) along a
   servo-like query stream: median ms per step for the WAM and the 7-DOF arms; and
   whole closed loops (``vmj.servo.loop.servo``, geometric source) on that memory:
   ms per step, all included.  Target: <= 1 ms for N = 7.

Timings are wall-clock on a possibly busy machine: read the ratios.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np

from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.params import resolve_backend
from vmj.servo.loop import servo, single_threaded_kernels
from vmj.servo.options import ServoOptions
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene, build_scene

ARMS = (("wam4", "hand"), ("panda", "hand"), ("panda", "world"), ("iiwa", "hand"),
        ("iiwa", "world"), ("xarm6", "hand"))  # fmt: skip


def collect_rates(n: int, repeats: int) -> list[tuple[str, int, float, float]]:
    """(arm, N, pairs/s, pairs/s with the exact reference), best of ``repeats``."""
    rows = []
    for robot, camera in ARMS:
        scene = build_scene(robot=robot, camera=camera)
        collect(scene, CollectOptions(n=1000, seed=0))  # warm up
        rates = []
        for reference in (None, "exact"):
            m = n if reference is None else n // 8
            best = float("inf")
            for _ in range(repeats):
                t0 = time.perf_counter()
                collect(scene, CollectOptions(n=m, seed=0, reference=reference))
                best = min(best, time.perf_counter() - t0)
            rates.append(m / best)
        rows.append((f"{robot} {camera}", scene.n_joints, rates[0], rates[1]))
    return rows


def _walk(scene: Scene, steps: int, rng: np.random.Generator) -> np.ndarray:
    lo, hi = scene.region
    q = np.empty((steps, lo.size))
    x = 0.5 * (lo + hi)
    for t in range(steps):
        x = np.clip(x + rng.normal(0.0, 0.02, lo.size) * (hi - lo), lo, hi)
        q[t] = x
    return q


def step_latency(robot: str, P: int, steps: int, k: int) -> np.ndarray:
    """ms per step: predict (warm IRLS-GM, K nearest) + append, along a walk."""
    scene = build_scene(robot=robot)
    lo, hi = scene.region
    rng = np.random.default_rng(0)
    Q = lo + (hi - lo) * rng.random((P, lo.size))
    S, _ = geometric_features(scene, Q)
    walk = _walk(scene, steps, rng)
    s_walk, _ = geometric_features(scene, walk)
    backend = resolve_backend("auto", 0, online=True)
    with single_threaded_kernels():
        est = LocalJacobianEstimator("irls-gm", k=k, backend=backend).fit(Q, S)
        est.predict(walk[:1], s_walk[:1])  # compile / load the kernel
        times, J = [], None
        for t in range(steps):
            t0 = time.perf_counter()
            fit = est.predict(walk[t : t + 1], s_walk[t : t + 1], J0=J)
            est.partial_fit(walk[t : t + 1], s_walk[t : t + 1])
            times.append(time.perf_counter() - t0)
            J = fit.J if np.all(np.isfinite(fit.J)) else None
    return np.array(times) * 1e3


def loop_ms(robot: str, P: int, seeds: int) -> tuple[float, float, int]:
    """Whole closed loops on a ``P``-pair memory: (ms per step, estimator ms, steps)."""
    scene = build_scene(robot=robot)
    data = collect(scene, CollectOptions(n=P, seed=1))
    mem = (data["q"], data["s"])
    base = ServoOptions(estimator="irls-gm", steps=300)
    servo(scene, replace(base, steps=5), memory=mem)  # warm up
    n, loop, est = 0, 0.0, 0.0
    for seed in range(seeds):
        r = servo(scene, replace(base, seed=seed), memory=mem)
        n += len(r.log["step"])
        loop += r.timing["loop_s"]
        est += r.timing["estimator_s"]
    return 1e3 * loop / n, 1e3 * est / n, n


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--n", type=int, default=1 << 18, help="pairs per collection")
    ap.add_argument("--memory", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--k", type=int, default=200)
    ap.add_argument("--quick", action="store_true", help="fewer repeats and runs")
    a = ap.parse_args()
    print(f"1. geometric collection, {a.n} pairs (reference: {a.n // 8}), best of "
          f"{1 if a.quick else 3}")  # fmt: skip
    rows = collect_rates(a.n, 1 if a.quick else 3)
    base = rows[0][2]
    print(f"{'arm':<14} {'N':>2} {'pairs/s':>12} {'vs wam4':>8} {'+ exact J':>12}")
    for name, n, rate, ref in rows:
        print(f"{name:<14} {n:>2} {rate:>12,.0f} {rate / base:>7.2f}x {ref:>12,.0f}")
    seven = min(r[2] for r in rows if r[1] == 7)
    print(f"slowest 7-DOF: {seven:,.0f} pairs/s (target >= 100,000): "
          f"{'met' if seven >= 100_000 else 'NOT met'}")  # fmt: skip
    print(f"\n2. servo step, {a.memory}-pair memory, K = {a.k}, IRLS-GM warm, {a.steps} steps")
    print(f"{'arm':<8} {'N':>2} {'median ms':>10} {'p90 ms':>8} {'loop ms/step':>13} "
          f"{'estimator ms':>13}")  # fmt: skip
    worst = 0.0
    for robot in ("wam4", "panda", "iiwa"):
        ms = step_latency(robot, a.memory, a.steps, a.k)
        total, est, _ = loop_ms(robot, a.memory, 1 if a.quick else 3)
        n = build_scene(robot=robot).n_joints
        if n == 7:
            worst = max(worst, float(np.median(ms)), total)
        print(f"{robot:<8} {n:>2} {np.median(ms):>10.3f} {np.percentile(ms, 90):>8.3f} "
              f"{total:>13.3f} {est:>13.3f}")  # fmt: skip
    print(f"N = 7, worst of the medians and loop figures: {worst:.3f} ms (target <= 1 ms): "
          f"{'met' if worst <= 1.0 else 'NOT met'}")  # fmt: skip


if __name__ == "__main__":
    main()

"""Servo-loop performance: per-step estimator latency, geometric and image loop rates.

    .venv/bin/python benchmarks/bench_servo.py [--memory 100000] [--steps 1000] [--quick]

1. Per-step latency of the memory estimator (K nearest neighbours + IRLS-GM, K = 200)
   on a memory of ``--memory`` pairs growing by one pair a step, along a servo-like
   query stream (a random walk in the babbling region): the estimator as the loop
   uses it (tree over older pairs + brute force over recent appends, IRLS warm-started
   from the previous step's J) against two baselines measured in the same run: the
   same index with a cold IRLS, and rebuilding a k-d tree every step (cold IRLS); then
   the same with 30 % Type-1 outliers in the memory.
   Target: median <= 1 ms.
2. Whole closed loops (geometric source): steps/s of ``vmj.servo.loop.servo`` for each
   Jacobian source, with the 100k memory and a 2,000-pair memory.  Target >= 500.
3. The image loop (rendered frames + ArUco tracking): steps/s, reported.
4. Robust control against plain control (``--control robust``) on the 100k memory with
   30 % live mistracking, the same seeds in the same run: the per-step time of the
   estimate plus the control law, and of the control law alone (weights and the
   weighted pseudo-inverse).  Target: robust adds at most 0.2 ms a step.

Timings are wall-clock on a possibly busy machine: read the ratios.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from vmj.data.outliers import OCCLUSION, corrupt_fraction
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.irls import irls
from vmj.estimation.norms import NORMS
from vmj.estimation.params import resolve_backend
from vmj.servo.loop import servo, single_threaded_kernels
from vmj.servo.options import ServoOptions, parse_outliers
from vmj.servo.sources import make_jacobian_source
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.features import geometric_features
from vmj.sim.scene import default_scene


def _walk(lo: np.ndarray, hi: np.ndarray, steps: int, rng: np.random.Generator) -> np.ndarray:
    q = np.empty((steps, lo.size))
    x = 0.5 * (lo + hi)
    for t in range(steps):
        x = np.clip(x + rng.normal(0.0, 0.002, lo.size), lo, hi)
        q[t] = x
    return q


def latency(P: int, steps: int, k: int) -> dict[str, Any]:
    scene = default_scene()
    lo, hi = scene.region
    rng = np.random.default_rng(0)
    Q = lo + (hi - lo) * rng.random((P, lo.size))
    S, vis = geometric_features(scene, Q)
    S_out = corrupt_fraction(S, vis, 0.3, OCCLUSION, rng).s
    walk = _walk(lo, hi, steps, rng)
    s_walk, _ = geometric_features(scene, walk)
    out: dict[str, Any] = {}
    backend = resolve_backend("auto", 0, online=True)  # the kernel the servo loop uses

    def stream(mem_s: np.ndarray, warm: bool, n: int) -> tuple[np.ndarray, np.ndarray]:
        est = LocalJacobianEstimator("irls-gm", k=k, backend=backend).fit(Q, mem_s)
        est.predict(walk[:1], s_walk[:1])  # compile / load the kernel
        times, iters = [], []
        J = None
        for t in range(n):
            t0 = time.perf_counter()
            fit = est.predict(walk[t : t + 1], s_walk[t : t + 1], J0=J if warm else None)
            est.partial_fit(walk[t : t + 1], s_walk[t : t + 1])
            times.append(time.perf_counter() - t0)
            iters.append(int(fit.iterations[0]))
            J = fit.J if np.all(np.isfinite(fit.J)) else None
        return np.array(times) * 1e3, np.array(iters)

    # what the loop does by default: numba kernels on one thread (a batch of one query)
    with single_threaded_kernels():
        for warm, mem_s in ((True, S), (False, S), (True, S_out), (False, S_out)):
            key = "growing index, " + ("warm" if warm else "cold") + " IRLS"
            if mem_s is S_out:
                key += ", 30 % Type-1"
            out[key] = stream(mem_s, warm, steps)
    # baseline: numba's default thread team for the same one-query calls
    out["growing index, warm IRLS, numba default threads"] = stream(S, True, min(steps, 300))
    with single_threaded_kernels():
        # baseline: rebuild a tree over the whole memory every step, cold IRLS
        n_base = min(steps, 30)
        Qg, Sg = Q.copy(), S.copy()
        times = []
        for t in range(n_base):
            t0 = time.perf_counter()
            qc, sc = walk[t : t + 1], s_walk[t : t + 1]
            _, idx = cKDTree(Qg).query(qc, k=k)
            dQ, dS = qc[:, None, :] - Qg[idx], sc[:, None, :] - Sg[idx]
            fit = irls(dQ, dS, NORMS["gm"], backend=backend)
            Qg = np.vstack([Qg, qc])
            Sg = np.vstack([Sg, sc])
            times.append(time.perf_counter() - t0)
        out["rebuild tree every step, cold IRLS"] = (np.array(times) * 1e3, fit.iterations)
    return out


def loop_rates(quick: bool) -> list[tuple[str, str, float, float, int]]:
    scene = default_scene()
    rows = []
    memories = {
        "2k": collect(scene, CollectOptions(n=2_000, seed=1)),
        "100k": collect(scene, CollectOptions(n=100_000, seed=1)),
    }
    base = ServoOptions(gain=0.05, max_step=0.005, steps=600)
    seeds = range(2 if quick else 5)
    for mem_name, data in memories.items():
        mem = (data["q"], data["s"])
        for est in ("analytic", "broyden", "lls", "irls-gm", "irls-bw"):
            if est in ("analytic", "broyden") and mem_name != "2k":
                continue
            servo(scene, replace(base, estimator=est, steps=5), memory=mem)  # warm up
            n = 0
            loop = est_s = 0.0
            for seed in seeds:
                r = servo(scene, replace(base, estimator=est, seed=seed), memory=mem)
                n += len(r.log["step"])
                loop += r.timing["loop_s"]
                est_s += r.timing["estimator_s"]
            label = mem_name if est not in ("analytic", "broyden") else "-"
            rows.append((est, label, n / loop, 1e3 * est_s / n, n))
    return rows


def image_rates(quick: bool) -> list[tuple[str, float, int]]:
    scene = default_scene()
    rows = []
    for est in ("analytic", "irls-gm"):
        n = 0
        loop = 0.0
        for seed in range(1 if quick else 3):
            r = servo(scene, ServoOptions(estimator=est, seed=seed, source="image"))
            n += len(r.log["step"])
            loop += r.timing["loop_s"]
        rows.append((est, n / loop, n))
    return rows


def robust_cost(quick: bool, P: int) -> dict[str, tuple[float, float, int]]:
    """Per-step (estimate + control, control alone) in ms for plain and robust control."""
    scene = default_scene()
    data = collect(scene, CollectOptions(n=P, seed=1))
    mem = (data["q"], data["s"])
    live = parse_outliers("mistracking:0.3@0", "measurement_outliers")
    base = ServoOptions(gain=0.05, max_step=0.005, steps=300, measurement_outliers=live)
    out = {}
    for control in ("plain", "robust"):
        opts = replace(base, control=control)
        servo(scene, replace(opts, steps=5), memory=mem)  # warm up
        est = ctl = 0.0
        n = 0
        for seed in range(3 if quick else 8):
            r = servo(scene, replace(opts, seed=seed), memory=mem)
            steps = r.summary["steps"]
            est += r.timing["estimator_ms_per_step"] * steps
            ctl += r.timing["control_ms_per_step"] * steps
            n += steps
        out[control] = ((est + ctl) / n, ctl / n, n)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--memory", type=int, default=100_000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--k", type=int, default=200)
    ap.add_argument("--quick", action="store_true", help="fewer runs")
    ap.add_argument("--only-robust", action="store_true", help="only part 4")
    args = ap.parse_args()
    if args.only_robust:
        print(f"4. robust vs plain control, IRLS-GM, memory {args.memory}, 30 % live mistracking")
        _print_robust(robust_cost(args.quick, args.memory))
        return
    _ = make_jacobian_source  # the loop's sources are what servo() builds

    print(f"1. per-step estimator latency, IRLS-GM K={args.k}, memory {args.memory} growing 1/step")
    res = latency(args.memory, args.steps, args.k)
    base_med = float(np.median(res["rebuild tree every step, cold IRLS"][0]))
    for name, (ms, it) in res.items():
        med = float(np.median(ms))
        print(
            f"   {name:52s} median {med:7.3f} ms  p95 {np.percentile(ms, 95):7.3f} ms  "
            f"median iterations {np.median(it):4.0f}  ({base_med / med:5.1f}x faster than rebuild)"
        )
    warm = float(np.median(res["growing index, warm IRLS"][0]))
    print(f"   target median <= 1 ms: {'met' if warm <= 1.0 else 'NOT met'} ({warm:.3f} ms)")

    print("2. whole geometric loop (gain 0.05, clamp 0.005 rad: long runs)")
    for est, mem, rate, est_ms, n in loop_rates(args.quick):
        print(
            f"   {est:9s} memory {mem:4s}  {rate:7.0f} steps/s  "
            f"estimator {est_ms:6.3f} ms/step  ({n} steps)"
        )
    print("   target >= 500 steps/s")

    print("3. image loop (render + ArUco tracking each step)")
    for est, rate, n in image_rates(args.quick):
        print(f"   {est:9s} {rate:7.1f} steps/s  ({n} steps)")

    print(f"4. robust vs plain control, IRLS-GM, memory {args.memory}, 30 % live mistracking")
    _print_robust(robust_cost(args.quick, args.memory))


def _print_robust(cost: dict[str, tuple[float, float, int]]) -> None:
    for control, (total, ctl, n) in cost.items():
        print(f"   {control:7s} estimate+control {total:7.3f} ms/step  control {ctl:6.3f} ms/step"
              f"  ({n} steps)")  # fmt: skip
    extra = cost["robust"][0] - cost["plain"][0]
    extra_ctl = cost["robust"][1] - cost["plain"][1]
    print(f"   robust adds {extra:+.3f} ms/step (control law alone {extra_ctl:+.3f} ms/step, "
          f"ratio {cost['robust'][0] / cost['plain'][0]:.2f}x); target <= 0.2 ms: "
          f"{'met' if extra <= 0.2 else 'NOT met'}")  # fmt: skip


if __name__ == "__main__":
    main()

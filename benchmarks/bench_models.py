"""Benchmark of the local models (issue 17's floors; prints figures, asserts nothing).

    python benchmarks/bench_models.py [--seeds 1000-1009] [--queries 300] [--part all]

Workload (the paper's Fig. 5 setting): the built-in WAM scene, per seed ``s`` a memory of
P = 2000 uniform babbling pairs with 1 px feature noise (``vmj.sim.babble.collect``, seed
``s``) and 300 queries with 1 px noise and exact reference Jacobians (seed ``s + 5000``);
outliers by ``vmj.data.outliers.corrupt_fraction`` (one marker a row, seed ``s + 7``).
The seeds 1000-1009 are not the docs' seeds and were not tuned on.  Every figure is the
mean ``||J_hat - J_ref||_F`` (px/rad) over the queries, then over the seeds; a ratio is
the mean over seeds of the per-seed ratio, with its 95 % t-interval and the seeds in
which the floor held, against a baseline measured in the same run:

- ``errors``: ``model="auto", k="auto"`` IRLS-GM (``vmj estimate --model auto --k auto``:
  ``vmj.estimation.batch.run``) against the paper's LLS (K = 100) on the clean memory, and
  against the paper's IRLS-GM (K = 100) at 30 % and 40 % occlusion and mistracking; the
  worst-direction error on the clean memory; noise-free (no noise in memory or queries),
  quadratic against linear IRLS-GM and LLS at K = 100.
- ``scale``: the start-scale rules of the richer models (eq. 7 on ``||ds||``, ``1.4826
  med e`` of the start fit's residuals, twice that, eq. 7 on them): affine at K = 200,
  quadratic at K = 400, 150 of the queries.
- ``cost``: ``LocalJacobianEstimator.predict`` of 1000 queries (search included), compiled
  kernel, best of 3, as ratios to linear at K = 100 measured in the same rounds.
- ``ransac``: the ransac start against the centred start on the clean memory (K = 100 and
  200): error ratio and cost ratio.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from vmj.data.outliers import KINDS, corrupt_fraction
from vmj.estimation.batch import run as estimate
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.irls import differences, lls, resolve, run
from vmj.estimation.metrics import frobenius_error, worst_direction_error
from vmj.estimation.models import MODELS
from vmj.estimation.options import EstimateOptions
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import default_scene

Data = dict[str, np.ndarray]
CONDITIONS = [("occlusion", 0.3), ("mistracking", 0.3), ("occlusion", 0.4), ("mistracking", 0.4)]


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def data(seed: int, n_q: int, noise: float = 1.0) -> tuple[Data, Data]:
    scene = default_scene()
    mem = collect(scene, CollectOptions(n=2000, seed=seed, noise_px=noise))
    qry = collect(scene, CollectOptions(n=n_q, seed=seed + 5000, noise_px=noise, reference="exact"))
    return mem, qry


def corrupted(mem: Data, kind: str, frac: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed + 7)
    s: np.ndarray = corrupt_fraction(mem["s"], mem["visible"], frac, KINDS[kind], rng).s
    return s


def err(J: np.ndarray, J_ref: np.ndarray) -> float:
    return float(np.nanmean(frobenius_error(J, J_ref)))


def worst(J: np.ndarray, J_ref: np.ndarray) -> float:
    return float(np.nanmean(worst_direction_error(J, J_ref)))


def auto(mem_q: np.ndarray, mem_s: np.ndarray, qry: Data) -> tuple[np.ndarray, str]:
    """``vmj estimate --estimator irls-gm --model auto --k auto``: J and 'model:K'."""
    opts = EstimateOptions(methods=("irls-gm",), ks=(), k_auto=True, model="auto")
    res = estimate(opts, mem_q, mem_s, qry["q"], qry["s"])
    assert res.k_choice is not None
    c = res.k_choice["irls-gm"]
    return res.fit.J, f"{c['model']}:{c['k']}"


def paper(mem_q: np.ndarray, mem_s: np.ndarray, qry: Data, method: str, k: int = 100) -> Any:
    est = LocalJacobianEstimator(method, k=k, backend="numba").fit(mem_q, mem_s)
    return est.predict(qry["q"], qry["s"]).J


def interval(r: list[float]) -> str:
    a = np.asarray(r)
    t = {10: 2.262, 9: 2.306, 8: 2.365, 5: 2.776, 3: 4.303, 2: 12.706}.get(len(a), 2.0)
    half = t * a.std(ddof=1) / np.sqrt(len(a)) if len(a) > 1 else float("nan")
    return f"{a.mean():.3f} [{a.mean() - half:.3f}, {a.mean() + half:.3f}]"


def floor_line(name: str, r: list[float], floor: float) -> None:
    held = sum(x <= floor for x in r)
    print(f"  {name:<58s} x{interval(r)}  floor {floor}: held in {held} of {len(r)} seeds")


def part_errors(seeds: list[int], n_q: int) -> None:
    print(f"errors: {len(seeds)} seeds {seeds[0]}-{seeds[-1]}, {n_q} queries, P = 2000, 1 px")
    ratios: dict[str, list[float]] = {}
    chosen: dict[str, list[str]] = {}
    for seed in seeds:
        mem, qry = data(seed, n_q)
        Q, J_ref = mem["q"], qry["J"]
        J_auto, mk = auto(Q, mem["s"], qry)
        J_lls = paper(Q, mem["s"], qry, "lls")
        ratios.setdefault("clean: auto/auto GM vs paper LLS K=100", []).append(
            err(J_auto, J_ref) / err(J_lls, J_ref)
        )
        ratios.setdefault("clean: auto/auto GM worst-direction error", []).append(
            worst(J_auto, J_ref)
        )
        chosen.setdefault("clean", []).append(mk)
        for kind, frac in CONDITIONS:
            S = corrupted(mem, kind, frac, seed)
            J_a, mk = auto(Q, S, qry)
            J_gm = paper(Q, S, qry, "irls-gm")
            key = f"{frac:.0%} {kind}: auto/auto GM vs paper GM K=100"
            ratios.setdefault(key, []).append(err(J_a, J_ref) / err(J_gm, J_ref))
            chosen.setdefault(f"{frac:.0%} {kind}", []).append(mk)
        mem0, qry0 = data(seed, n_q, noise=0.0)
        dQ, dS = _stacks(mem0, qry0, mem0["s"], 100)
        lin = run(resolve("gm", backend="numba"), dQ, dS).J
        quad = run(resolve("gm", model="quadratic", backend="numba"), dQ, dS).J
        J0 = qry0["J"]
        ratios.setdefault("noise-free: quadratic vs linear GM, K=100", []).append(
            err(quad, J0) / err(lin, J0)
        )
        ratios.setdefault("noise-free: quadratic vs linear LLS, K=100", []).append(
            err(lls(dQ, dS, model="quadratic").J, J0) / err(lls(dQ, dS).J, J0)
        )
    floors = {"clean: auto": 0.35, "clean: auto/auto GM worst": 0.25, "30%": 0.7, "40%": 0.8,
              "noise-free": 0.2}  # fmt: skip
    for name, r in ratios.items():
        floor = next(v for k, v in sorted(floors.items(), key=lambda kv: -len(kv[0]))
                     if name.startswith(k))  # fmt: skip
        if "worst" in name:
            print(f"  {name:<58s}  {interval(r)}  floor {floor}: held in "
                  f"{sum(x <= floor for x in r)} of {len(r)} seeds")  # fmt: skip
        else:
            floor_line(name, r, floor)
    for cond, mks in chosen.items():
        counts = {m: mks.count(m) for m in sorted(set(mks))}
        print(f"  chosen ({cond}): " + ", ".join(f"{m} x{n}" for m, n in counts.items()))


def _stacks(mem: Data, qry: Data, S: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    idx, _ = LocalJacobianEstimator(k=k).fit(mem["q"], mem["s"]).neighbours(qry["q"])
    return differences(qry["q"], qry["s"], mem["q"][idx], S[idx])


def part_scale(seeds: list[int], n_q: int) -> None:
    print(f"\nscale rules (IRLS-GM, pair weighting): mean error over {len(seeds)} seeds (px/rad),"
          f" {min(n_q, 150)} queries")  # fmt: skip
    rules = [("paper", 1.0), ("residual", 1.0), ("residual", 2.0), ("mad", 1.0)]
    conds = [("clean", 0.0), *CONDITIONS[:2]]
    rows: dict[tuple[str, str], list[float]] = {}
    for seed in seeds:
        mem, qry = data(seed, min(n_q, 150))
        idx, _ = LocalJacobianEstimator(k=400).fit(mem["q"], mem["s"]).neighbours(qry["q"])
        for kind, frac in conds:
            S = mem["s"] if kind == "clean" else corrupted(mem, kind, frac, seed)
            dQ, dS = differences(qry["q"], qry["s"], mem["q"][idx], S[idx])
            for m, K in (("affine", 200), ("quadratic", 400)):
                for rule, fac in rules:
                    model = dataclasses.replace(MODELS[m], scale=rule, scale_factor=fac)
                    cfg = resolve("gm", model=model, backend="numba")
                    fit = run(cfg, dQ[:, :K], dS[:, :K])
                    key = (f"{m} K={K} {rule}" + (f" x{fac:g}" if fac != 1 else ""), kind)
                    rows.setdefault((*key, f"{frac:.0%}"), []).append(err(fit.J, qry["J"]))
                    it = rows.setdefault((key[0], "iterations", ""), [])
                    it.append(float(np.mean(fit.iterations)))
    heads = [f"{f:.0%} {k}" if k != "clean" else "clean" for k, f in conds]
    print(f"  {'model, K, rule':<28s}" + "".join(f"{h:>18s}" for h in heads) + "   iterations")
    names = list(dict.fromkeys(k[0] for k in rows))
    for name in names:
        cells = [np.mean(rows[name, k, f"{f:.0%}"]) for k, f in conds]
        its = np.mean(rows[name, "iterations", ""])
        print(f"  {name:<28s}" + "".join(f"{c:18.1f}" for c in cells) + f"   {its:10.1f}")


def timed(fn: Callable[[], Any], repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return float(best)


def part_cost(seed: int, repeat: int) -> None:
    mem, qry = data(seed, 1000)
    settings = [("linear", 100), ("affine", 100), ("linear", 200), ("affine", 200),
                ("quadratic", 400), ("cubic", 400)]  # fmt: skip
    ests = {}
    for m, k in settings:
        est = LocalJacobianEstimator(k=k, model=m, backend="numba").fit(mem["q"], mem["s"])
        est.predict(qry["q"][:20], qry["s"][:20])  # compile
        ests[m, k] = est
    best = dict.fromkeys(settings, np.inf)
    its: dict[tuple[str, int], float] = {}
    for _ in range(repeat):  # rounds interleave the settings
        for key, est in ests.items():
            t = time.perf_counter()
            fit = est.predict(qry["q"], qry["s"])
            best[key] = min(best[key], time.perf_counter() - t)
            its[key] = float(np.median(fit.iterations))
    print(f"\ncost: predict of 1000 queries (search included), compiled, best of {repeat}")
    base = best["linear", 100]
    for key in settings:
        same = best.get(("linear", key[1]), base)
        print(f"  {key[0]:<10s} K={key[1]:<4d} {best[key]:7.3f} s  x{best[key] / base:5.2f} of "
              f"linear K=100  x{best[key] / same:5.2f} of linear same K  "
              f"median iterations {its[key]:.0f}")  # fmt: skip
    print("  floors: affine <= 1.3x linear at the same K; quadratic K=400 <= 8x linear K=100")


def part_ransac(seeds: list[int], n_q: int, repeat: int) -> None:
    print(f"\nransac start vs centred start, clean memory, IRLS-GM, {len(seeds)} seeds")
    for k in (100, 200):
        ratio, cost = [], []
        for seed in seeds:
            mem, qry = data(seed, n_q)
            fits = {}
            times = {}
            for init in ("centred", "ransac"):
                est = LocalJacobianEstimator(k=k, init=init, backend="numba")
                est.fit(mem["q"], mem["s"]).predict(qry["q"][:5], qry["s"][:5])
                times[init] = timed(lambda e=est, x=qry: e.predict(x["q"], x["s"]), repeat)
                fits[init] = est.predict(qry["q"], qry["s"]).J
            ratio.append(err(fits["ransac"], qry["J"]) / err(fits["centred"], qry["J"]))
            cost.append(times["ransac"] / times["centred"])
        floor_line(f"K={k}: error ransac / centred", ratio, 1.1)
        floor_line(f"K={k}: cost ransac / centred", cost, 5.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1000-1009")
    ap.add_argument("--queries", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--part", default="all", choices=["all", "errors", "scale", "cost", "ransac"])
    args = ap.parse_args()
    seeds = seeds_of(args.seeds)
    if args.part in ("all", "errors"):
        part_errors(seeds, args.queries)
    if args.part in ("all", "scale"):
        part_scale(seeds, args.queries)
    if args.part in ("all", "cost"):
        part_cost(seeds[0], args.repeat)
    if args.part in ("all", "ransac"):
        part_ransac(seeds, args.queries, args.repeat)


if __name__ == "__main__":
    main()

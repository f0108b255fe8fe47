"""Benchmark of marker/feature weighting and the ransac start (prints figures; asserts nothing).

    .venv/bin/python benchmarks/bench_weighting.py [--quick] [--repeat R]

Workload (issue 8's setting): the built-in WAM scene, a memory of P = 2000 uniform
babbling pairs with 1 px feature noise (vmj.sim.babble.collect, seed 1), 1000 noise-free
queries with exact reference Jacobians (seed 2), K = 200, IRLS-GM.  Times: the IRLS of all
queries (given their neighbourhoods, numpy backend, best of ``--repeat`` rounds that
interleave the settings) for every weighting and init, as ratios to pair weighting with
the paper's start measured in the same run, with the IRLS iteration counts; then the
ransac start alone per weighting.  Errors: mean ``||J - J_ref||_F`` over the queries on
the clean memory and on
corrupted copies (vmj.data.outliers.corrupt_fraction, seed 3): one bad marker in 90 % of
the rows (occlusion, mistracking), two in 40 %, 60 % whole-frame outliers; each as a
ratio to the paper's IRLS-GM (pair weighting, centred start) on the clean memory.
``--quick``: 200 queries, one repeat, fewer corruptions.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from vmj.data.outliers import KINDS, corrupt_fraction
from vmj.estimation import _ransac
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.irls import Init, Weighting, differences, irls
from vmj.estimation.layouts import LAYOUTS
from vmj.estimation.result import RCOND
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import default_scene

K = 200
SETTINGS: list[tuple[Weighting, Init]] = [
    ("pair", "centred"),
    ("marker", "centred"),
    ("feature", "centred"),
    ("pair", "ransac"),
    ("marker", "ransac"),
    ("feature", "ransac"),
]


def timed(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    n_q = 200 if args.quick else 1000
    repeat = 1 if args.quick else args.repeat
    scene = default_scene()
    mem = collect(scene, CollectOptions(n=2000, seed=1, noise_px=1.0))
    qry = collect(scene, CollectOptions(n=n_q, seed=2, reference="exact"))
    Q, S, V = mem["q"], mem["s"], mem["visible"]
    q_c, s_c, J_ref = qry["q"], qry["s"], qry["J"]
    idx, _ = LocalJacobianEstimator(k=K).fit(Q, S).neighbours(q_c)

    print(f"speed: {n_q} queries, K = {K}, IRLS-GM, numpy backend, best of {repeat}")
    dQ, dS = differences(q_c, s_c, Q[idx], S[idx])
    # rounds interleave the settings, so that a load that comes and goes hits them alike
    best = dict.fromkeys(SETTINGS, np.inf)
    fits: dict[tuple[Weighting, Init], Any] = {}
    for _ in range(repeat):
        for weighting, init in SETTINGS:
            run = partial(irls, dQ, dS, "gm", weighting=weighting, init=init, backend="numpy")
            t, fits[weighting, init] = timed(run, 1)
            best[weighting, init] = min(best[weighting, init], t)
    base = best["pair", "centred"]
    for key in SETTINGS:
        it = fits[key].iterations
        print(
            f"  {key[0]:8s} {key[1]:8s} {best[key]:8.3f} s   x{best[key] / base:5.2f} of pair   "
            f"iterations median {np.median(it):.0f} max {it.max()}"
        )

    # the ransac start alone (subsets, scores, refit; no IRLS), same rounds rule
    valid, skip = np.ones(dQ.shape[:2], dtype=bool), np.zeros(n_q, dtype=bool)
    for weighting in ("pair", "marker", "feature"):
        d = LAYOUTS[weighting].width(dS.shape[2])
        t, _ = timed(partial(_ransac.start, dQ, dS, valid, skip, d, 0, RCOND), repeat)
        print(f"  {weighting:8s} ransac start alone {t:8.3f} s   x{t / base:5.2f} of pair")

    def err(S_mem: np.ndarray, weighting: Weighting, init: Init) -> float:
        dS_m = differences(q_c, s_c, Q[idx], S_mem[idx])[1]
        fit = irls(dQ, dS_m, "gm", weighting=weighting, init=init)
        e = np.linalg.norm(np.nan_to_num(fit.J - J_ref), axis=(1, 2))
        return float(np.mean(e))

    def corrupt(kind: str, frac: float, markers: int = 1) -> np.ndarray:
        rng = np.random.default_rng(3)
        return corrupt_fraction(S, V, frac, KINDS[kind], rng, markers=markers).s

    memories = [("clean", S), ("90 % occlusion x1", corrupt("occlusion", 0.9))]
    if not args.quick:
        memories += [
            ("90 % mistracking x1", corrupt("mistracking", 0.9)),
            ("40 % occlusion x2", corrupt("occlusion", 0.4, 2)),
            ("40 % mistracking x2", corrupt("mistracking", 0.4, 2)),
        ]
    memories += [("60 % frame", corrupt("frame", 0.6))]
    clean = err(S, "pair", "centred")
    print(f"\nerrors: mean ||J - J_ref||_F (px/rad), ratio to clean pair/centred = {clean:.1f}")
    print("  " + " " * 22 + "".join(f"{w[:4]}/{i[:4]:>4s}   " for w, i in SETTINGS))
    for name, S_mem in memories:
        cells = [err(S_mem, w, i) / clean for w, i in SETTINGS]
        print(f"  {name:<22s}" + "".join(f"{c:9.2f}   " for c in cells))


if __name__ == "__main__":
    main()

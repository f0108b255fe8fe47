"""Benchmark of local Jacobian estimation (prints figures; asserts nothing about time).

    .venv/bin/python benchmarks/bench_estimation.py [--quick]

Workload: the built-in WAM scene (vmj.sim.scene.default_scene), joint samples uniform in
its babbling region, features from vmj.sim.features.geometric_features (0.5 px noise),
a memory of P = 2000 pairs with 20 % Type-2 outliers (one marker moved 100 px),
1000 queries, K = 200 nearest neighbours.  Times: batched numpy and the fused numba
kernel (after a warm-up; the first call and a cold compile are timed separately),
the per-query lstsq loop of the same algorithm, statsmodels RLM (TukeyBiweight, 16
column fits per query, a subset extrapolated), a large memory (index build + knn +
IRLS GM), and the growing index of the servo loop.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

# run as `python benchmarks/...`, sys.path[0] is benchmarks/: the root makes `tests` importable
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from tests.estimation.oracle import irls_loop
from vmj.estimation.irls import differences, irls, lls
from vmj.estimation.neighbours import GrowingIndex
from vmj.estimation.result import Fit
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.scene import default_scene

SEED = 20100503


def timed(fn: Callable[[], Any], repeat: int = 1) -> tuple[float, Any]:
    """Best wall time of ``repeat`` calls and the last result."""
    best = np.inf
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def workload(P: int, B: int, rng: np.random.Generator, outliers: float = 0.2) -> dict[str, Any]:
    scene = default_scene()
    lo, hi = scene.region
    Q = rng.uniform(lo, hi, size=(P, scene.n_joints))
    S, _ = geometric_features(scene, Q, noise_px=0.5, rng=rng)
    bad = rng.random(P) < outliers
    mk = rng.integers(0, S.shape[1] // 2, size=P)
    ang = rng.uniform(0, 2 * np.pi, size=P)
    rows = np.flatnonzero(bad)
    S[rows, 2 * mk[rows]] += 100.0 * np.cos(ang[rows])
    S[rows, 2 * mk[rows] + 1] += 100.0 * np.sin(ang[rows])
    q_c = rng.uniform(lo, hi, size=(B, scene.n_joints))
    s_c, _ = geometric_features(scene, q_c)
    return {"scene": scene, "Q": Q, "S": S, "q_c": q_c, "s_c": s_c}


def static_index(Q: np.ndarray) -> GrowingIndex:
    """The index of a static memory, built as LocalJacobianEstimator.fit builds it."""
    index = GrowingIndex(Q.shape[1], capacity=max(1024, len(Q)), rebuild_every=1024)
    index.extend(Q)
    if index.n_tree < index.size:
        index.rebuild()
    return index


def stacks(w: dict[str, Any], index: GrowingIndex, k: int) -> tuple[np.ndarray, np.ndarray]:
    idx, _ = index.knn(w["q_c"], k)
    return differences(w["q_c"], w["s_c"], w["Q"][idx], w["S"][idx])


def it_stats(fit: Fit, max_iter: int = 100) -> str:
    it = fit.iterations
    return (
        f"iterations median {np.median(it):.0f}, max {it.max()}, "
        f"at cap {np.mean(it >= max_iter):.1%}, not converged {np.mean(~fit.converged):.1%}"
    )


def statsmodels_fit(dQ: np.ndarray, dS: np.ndarray) -> tuple[np.ndarray, int]:
    """RLM TukeyBiweight fitted column by column (its own scale per column)."""
    import statsmodels.api as sm

    B, _, N = dQ.shape
    M = dS.shape[2]
    J = np.zeros((B, M, N))
    n_warn = 0
    norm = sm.robust.norms.TukeyBiweight()
    for b in range(B):
        for m in range(M):
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                res = sm.RLM(dS[b, :, m], dQ[b], M=norm).fit(maxiter=100, tol=1e-6)
            n_warn += len(caught)
            J[b, m] = res.params
    return J, n_warn


def cold_compile_seconds() -> float:
    """First numba call in a fresh process with an empty cache (compile included)."""
    code = (
        "import time, numpy as np\n"
        "from vmj.estimation.irls import irls\n"
        "r = np.random.default_rng(0)\n"
        "dQ = r.normal(size=(4, 30, 4)); dS = r.normal(size=(4, 30, 16))\n"
        "t = time.perf_counter(); irls(dQ, dS, 'gm', backend='numba')\n"
        "print(time.perf_counter() - t)\n"
    )
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        out = subprocess.run(
            [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
        )
    return float(out.stdout.strip().splitlines()[-1])


def row(name: str, seconds: float, note: str = "") -> None:
    print(f"  {name:<44s} {seconds:9.3f} s  {note}")


def large_memory(big_P: int, B: int, K: int) -> None:
    """A static memory of ``big_P`` pairs: build, knn, differences and IRLS, timed apart."""
    print(f"large memory: P = {big_P:,}, {B} queries, K = {K}")
    t, wb = timed(lambda: workload(big_P, B, np.random.default_rng(SEED + 1)))
    row("generate memory (geometric features)", t)
    # the tree is built on the first search: one query, one neighbour, is the build
    t_build, big = timed(lambda: static_index(wb["Q"]))
    t_tree, _ = timed(lambda: big.knn(wb["q_c"][:1], 1))
    t_build += t_tree
    t_knn, (idx, _) = timed(lambda: big.knn(wb["q_c"], K), repeat=2)
    t_gather, (dQb, dSb) = timed(
        lambda: differences(wb["q_c"], wb["s_c"], wb["Q"][idx], wb["S"][idx])
    )
    t_irls, fb = timed(lambda: irls(dQb, dSb, "gm", backend="numba"), repeat=2)
    row("index build (cKDTree)", t_build)
    row(f"knn, {B} queries x {K}", t_knn)
    row("gather + differences", t_gather)
    row("IRLS GM (numba)", t_irls, it_stats(fb))
    row("total", t_build + t_knn + t_gather + t_irls)
    print()


def growing_index(K: int, quick: bool) -> None:
    """The servo loop's memory: append one pair and query it every step."""
    P0, steps = 100_000, 3000 if not quick else 1500
    print(f"growing memory (servo loop): P = {P0:,} growing by one pair a step, knn K = {K}")
    g_rng = np.random.default_rng(SEED + 2)
    base = g_rng.uniform(-1, 1, size=(P0, 4))
    grow = GrowingIndex(4, capacity=2 * P0, rebuild_every=1024)
    grow.extend(base)
    walk = np.cumsum(g_rng.normal(0, 0.01, size=(steps, 4)), axis=0)
    lat = np.empty(steps)
    for i in range(steps):
        t = time.perf_counter()
        grow.extend(walk[i])
        grow.knn(walk[i], K)
        lat[i] = time.perf_counter() - t
    n_rb = 20
    rb = np.empty(n_rb)
    data = np.vstack([base, walk])
    for i in range(n_rb):
        t = time.perf_counter()
        tree = cKDTree(data[: P0 + i + 1], balanced_tree=False)
        tree.query(walk[i], k=K)
        rb[i] = time.perf_counter() - t
    ms = 1e3
    print(
        f"  GrowingIndex (append + knn) per step: median {np.median(lat) * ms:.3f} ms, "
        f"p95 {np.percentile(lat, 95) * ms:.3f} ms, max {lat.max() * ms:.1f} ms "
        f"(a rebuild), mean {lat.mean() * ms:.3f} ms over {steps} steps, "
        f"{grow.n_rebuilds - 1} rebuilds"
    )
    print(
        f"  rebuild a cKDTree every step + knn: median {np.median(rb) * ms:.1f} ms "
        f"({np.median(rb) / np.median(lat):.0f}x the growing index median)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller loop subset and big memory")
    args = ap.parse_args()
    rng = np.random.default_rng(SEED)
    P, B, K = 2000, 1000, 200
    n_loop = 200 if args.quick else B
    n_sm = 20 if args.quick else 50
    big_P = 200_000 if args.quick else 1_000_000

    print(f"numpy {np.__version__}, cores {os.cpu_count()}, seed {SEED}, quick={args.quick}")
    print(f"workload: WAM scene, P = {P}, {B} queries, K = {K}, 20 % Type-2 outliers\n")
    w = workload(P, B, rng)
    index = static_index(w["Q"])
    dQ, dS = stacks(w, index, K)
    J_ref = exact_jacobian(w["scene"], w["q_c"])

    # ---------------------------------------------------------------- IRLS backends
    t_first, _ = timed(lambda: irls(dQ[:8], dS[:8], "gm", backend="numba"))
    t_cold = cold_compile_seconds()
    times: dict[str, float] = {}
    fits: dict[str, Fit] = {}
    for key in ("gm", "bw"):
        times[f"numpy {key}"], fits[f"numpy {key}"] = timed(
            partial(irls, dQ, dS, key, backend="numpy"), repeat=2
        )
        times[f"numba {key}"], fits[f"numba {key}"] = timed(
            partial(irls, dQ, dS, key, backend="numba"), repeat=3
        )
        t_loop, fits[f"loop {key}"] = timed(partial(irls_loop, dQ[:n_loop], dS[:n_loop], key))
        times[f"loop {key}"] = t_loop * B / n_loop
    times["lls"], fits["lls"] = timed(lambda: lls(dQ, dS), repeat=3)
    t_sm, (J_sm, n_warn) = timed(lambda: statsmodels_fit(dQ[:n_sm], dS[:n_sm]))
    times["statsmodels"] = t_sm * B / n_sm

    print(f"IRLS for {B} queries (K = {K}, N = 4, M = 16), seconds for all {B}:")
    row("LLS (batched, eq. 5)", times["lls"])
    for key, label in (("gm", "Geman-McClure"), ("bw", "Tukey biweight")):
        loop = times[f"loop {key}"]
        note = "" if n_loop == B else f"(loop timed on {n_loop} queries, x{B // n_loop})"
        row(f"{label}: per-query loop (lstsq)", loop, note)
        row(
            f"{label}: batched numpy",
            times[f"numpy {key}"],
            f"{loop / times[f'numpy {key}']:.1f}x loop",
        )
        row(
            f"{label}: numba fused kernel",
            times[f"numba {key}"],
            f"{loop / times[f'numba {key}']:.1f}x loop",
        )
    row(
        "statsmodels RLM Tukey, 16 column fits/query",
        times["statsmodels"],
        f"(timed on {n_sm} queries, x{B // n_sm}; {n_warn} warnings)",
    )
    sm = times["statsmodels"]
    print(
        f"  ratios vs statsmodels: numba BW {sm / times['numba bw']:.0f}x, "
        f"numpy BW {sm / times['numpy bw']:.0f}x, loop BW {sm / times['loop bw']:.0f}x"
    )
    row("numba first call in this process (cache load)", t_first)
    row("numba cold compile (fresh process, empty cache)", t_cold)
    print()

    print("agreement and iterations:")
    for key in ("gm", "bw"):
        a, b, c = fits[f"numba {key}"], fits[f"numpy {key}"], fits[f"loop {key}"]
        rel_nb = np.abs(a.J - b.J).max() / np.abs(b.J).max()
        rel_lp = np.abs(c.J - b.J[:n_loop]).max() / np.abs(b.J).max()
        same = (a.status == b.status).all() and (a.iterations == b.iterations).all()
        print(
            f"  {key}: numba vs numpy max rel {rel_nb:.1e} (status+iterations equal: {same}); "
            f"loop vs numpy {rel_lp:.1e}; {it_stats(b)}"
        )
    J_bw = fits["numpy bw"].J[:n_sm]
    rel_sm = np.linalg.norm(J_sm - J_bw, axis=(1, 2)) / np.linalg.norm(J_bw, axis=(1, 2))
    print(f"  statsmodels (per column) vs row-weighted BW: median |dJ|/|J| {np.median(rel_sm):.1%}")
    ref = np.linalg.norm(J_ref, axis=(1, 2))
    errs = {
        k: np.linalg.norm(fits[k].J - J_ref, axis=(1, 2)) / ref
        for k in ("lls", "numpy gm", "numpy bw")
    }
    print(
        "  error vs exact Jacobian, median |J - J_true|/|J_true|: "
        + ", ".join(f"{k.split()[-1].upper()} {np.median(v):.2%}" for k, v in errs.items())
    )
    for key in ("gm", "bw"):
        t_res, f_res = timed(partial(irls, dQ, dS, key, scale="residual", backend="numba"))
        e_res = np.linalg.norm(f_res.J - J_ref, axis=(1, 2)) / ref
        print(
            f"  {key} with scale='residual' (numba): {t_res:.3f} s, {it_stats(f_res)}, "
            f"median error vs exact {np.median(e_res):.2%}"
        )
    counts = np.bincount(fits["numpy gm"].status, minlength=8)
    print(f"  GM status counts {counts.tolist()}\n")

    large_memory(big_P, B, K)
    growing_index(K, quick=args.quick)


if __name__ == "__main__":
    main()

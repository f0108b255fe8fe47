"""Benchmark of the estimation core's ``predict`` against a plain numpy baseline (prints figures).

    .venv/bin/python benchmarks/bench_core.py [--quick] [--repeat R]

Workload (issue 16's setting): the built-in WAM scene, a memory of P = 2000 pairs uniform in
its babbling box with 0.5 px feature noise, 1000 queries, K = 200, IRLS-GM.  The baseline is
a plain numpy local least squares of the same neighbourhoods, written here without vmj:
``scipy.spatial.cKDTree`` query, gather, ``einsum`` normal equations, ``np.linalg.solve``.
``predict`` is timed for each backend, weighting and start, every figure the best of
``--repeat`` rounds that interleave the settings with the baseline, as a ratio to the
baseline of the same run; the split of the compiled ``predict`` into neighbour search,
gather and IRLS follows.  Asserts nothing about time.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.irls import differences, run
from vmj.sim.features import geometric_features
from vmj.sim.scene import default_scene

SEED = 20101016


def workload(n_memory: int, n_queries: int) -> tuple[np.ndarray, ...]:
    """Memory ``(Q, S)`` and queries ``(q, s)`` in the default scene's box, 0.5 px noise."""
    scene = default_scene()
    rng = np.random.default_rng(SEED)
    lo, hi = (np.asarray(a) for a in scene.region)

    def draw(n: int) -> tuple[np.ndarray, np.ndarray]:
        q = lo + (hi - lo) * rng.random((n, lo.size))
        s = np.asarray(geometric_features(scene, q)[0])
        return q, s + rng.normal(0.0, 0.5, s.shape)

    Q, S = draw(n_memory)
    q, s = draw(n_queries)
    return Q, S, q, s


def baseline(Q: np.ndarray, S: np.ndarray, q: np.ndarray, s: np.ndarray, k: int) -> np.ndarray:
    """Plain numpy LLS of the k nearest neighbours (no vmj code)."""
    _, idx = cKDTree(Q).query(q, k, workers=-1)
    dQ = q[:, None, :] - Q[idx]
    dS = s[:, None, :] - S[idx]
    G = np.einsum("bkn,bkl->bnl", dQ, dQ)
    R = np.einsum("bkn,bkm->bnm", dQ, dS)
    Jt: np.ndarray = np.linalg.solve(G, R)
    return Jt


def best(fn: Callable[[], object], repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="200 queries, 3 repeats")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    n_q = 200 if args.quick else 1000
    repeat = 3 if args.quick else args.repeat
    k = 200
    Q, S, q, s = workload(2000, n_q)
    settings = [
        ("numba", "pair", "centred"),
        ("numpy", "pair", "centred"),
        ("numba", "marker", "centred"),
        ("numpy", "marker", "centred"),
        ("numba", "pair", "ransac"),
        ("numpy", "pair", "ransac"),
    ]
    ests = {}
    for backend, weighting, init in settings:
        est = LocalJacobianEstimator(
            "irls-gm", k=k, backend=backend, weighting=weighting, init=init
        ).fit(Q, S)
        est.predict(q, s)  # warm-up: compile or load the kernel, build the index
        ests[(backend, weighting, init)] = est
    baseline(Q, S, q, s, k)
    t_base = []
    t_pred: dict[tuple[str, str, str], list[float]] = {key: [] for key in ests}
    for _ in range(repeat):  # interleaved rounds: a slow moment hits every setting alike
        t_base.append(best(lambda: baseline(Q, S, q, s, k), 1))
        for key, est in ests.items():
            t_pred[key].append(best(lambda est=est: est.predict(q, s), 1))  # type: ignore[misc]
    b = min(t_base)
    print(f"P = 2000, {n_q} queries, K = {k}, IRLS-GM; best of {repeat} interleaved rounds")
    print(f"baseline (cKDTree query, gather, einsum, solve)  {b * 1e3:8.1f} ms   1.00x")
    for (backend, weighting, init), ts in t_pred.items():
        t = min(ts)
        name = f"predict {backend:5s} {weighting:6s} {init:7s}"
        print(f"{name:48s} {t * 1e3:8.1f} ms   {t / b:.2f}x")
    est = ests[("numba", "pair", "centred")]
    cfg = est.config(n_q * k)
    assert cfg is not None

    def search() -> tuple[np.ndarray, np.ndarray]:
        return est.neighbours(q)

    idx, valid = search()

    def gather() -> tuple[np.ndarray, np.ndarray]:
        return differences(q, s, Q[idx], S[idx])

    dQ, dS = gather()
    t_s, t_g = best(search, repeat), best(gather, repeat)
    t_i = best(lambda: run(cfg, dQ, dS, valid), repeat)
    print(
        f"compiled predict split: search {t_s * 1e3:.1f} ms, gather {t_g * 1e3:.1f} ms, "
        f"IRLS {t_i * 1e3:.1f} ms"
    )


if __name__ == "__main__":
    main()

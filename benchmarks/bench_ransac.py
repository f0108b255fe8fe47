"""Benchmark of the ransac start on clean data: accuracy and cost against the centred start.

    .venv/bin/python benchmarks/bench_ransac.py [--seeds 10] [--queries 100]

Workload: two cameras, the built-in WAM (N = 4, M = 16) and a 3-joint, 10-feature arm (the
iiwa's joints 2, 4, 6 with the first five markers of the WAM's board); for each of
``--seeds`` seeds (501, 502, ...; no test uses them) a memory of P = 2000 uniform babbling
pairs and ``--queries`` queries with exact reference Jacobians (seed + 100), both with
the same feature noise: 0, 0.5, 1 and 2 px.  IRLS-GM, K = 200, pair weighting.

Printed per camera and noise: the mean ``||J - J_ref||_F`` over queries and seeds with the
ransac start as a ratio to the centred start (the paper's start, same run; bound 1.1), the
median IRLS iterations of each; then the 60 % whole-frame outlier memory (the ransac
start's purpose: its ratio to the centred start on that memory, and to the centred start
on the clean memory); then the cost: IRLS with the ransac start over IRLS with the centred
start, pair weighting, numpy backend, best of 3 rounds on the WAM's 1 px queries (bound 5).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from vmj.data.outliers import KINDS, corrupt_fraction
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.irls import differences, irls
from vmj.estimation.metrics import frobenius_error
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.robots import robot_preset, urdf_preset
from vmj.sim.scene import Scene, build_scene, default_scene

K = 200
NOISES = (0.0, 0.5, 1.0, 2.0)
FIRST_SEED = 501


def three_joint_camera() -> Scene:
    import pybullet_data

    urdf = Path(pybullet_data.getDataPath()) / "kuka_iiwa/model.urdf"
    joints = ("lbr_iiwa_joint_2", "lbr_iiwa_joint_4", "lbr_iiwa_joint_6")
    preset = replace(
        urdf_preset(urdf, active_joints=joints), layout=robot_preset("wam4").layout[:5]
    )
    return build_scene(robot=preset)


def errors(
    scene: Scene, noise: float, seed: int, n_q: int, outliers: float = 0.0
) -> dict[str, Any]:
    """Mean errors and median iterations of both starts on one memory."""
    mem = collect(scene, CollectOptions(n=2000, seed=seed, noise_px=noise))
    qry = collect(scene, CollectOptions(n=n_q, seed=seed + 100, noise_px=noise, reference="exact"))
    S = mem["s"]
    if outliers:
        rng = np.random.default_rng(seed)
        S = corrupt_fraction(S, mem["visible"], outliers, KINDS["frame"], rng).s
    out: dict[str, Any] = {}
    for init in ("centred", "ransac"):
        est = LocalJacobianEstimator("irls-gm", k=K, init=init).fit(mem["q"], S)
        fit = est.predict(qry["q"], qry["s"])
        out[init] = float(np.mean(frobenius_error(fit.J, qry["J"])))
        out[f"{init}_iterations"] = float(np.median(fit.iterations))
    return out


def cost(scene: Scene, n_q: int) -> tuple[float, float]:
    """Seconds of IRLS over the queries' neighbourhoods: centred start, ransac start."""
    mem = collect(scene, CollectOptions(n=2000, seed=FIRST_SEED, noise_px=1.0))
    qry = collect(scene, CollectOptions(n=n_q, seed=FIRST_SEED + 100, noise_px=1.0))
    idx, _ = LocalJacobianEstimator(k=K).fit(mem["q"], mem["s"]).neighbours(qry["q"])
    dQ, dS = differences(qry["q"], qry["s"], mem["q"][idx], mem["s"][idx])
    best = {"centred": np.inf, "ransac": np.inf}
    for _ in range(3):  # rounds interleave the two, so that a passing load hits both
        for init in best:
            t = time.perf_counter()
            irls(dQ, dS, "gm", init=init, backend="numpy")  # type: ignore[arg-type]
            best[init] = min(best[init], time.perf_counter() - t)
    return best["centred"], best["ransac"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--queries", type=int, default=100)
    args = ap.parse_args()
    seeds = range(FIRST_SEED, FIRST_SEED + args.seeds)
    cameras = {"WAM (N=4, M=16)": default_scene(), "3-joint (N=3, M=10)": three_joint_camera()}
    print(f"IRLS-GM, K = {K}, pair weighting; {args.seeds} seeds x {args.queries} queries")
    print(f"{'camera':22s} {'noise px':>8s} {'ransac/centred':>15s} {'iter c':>7s} {'iter r':>7s}")
    worst = 0.0
    for name, scene in cameras.items():
        for noise in NOISES:
            runs = [errors(scene, noise, s, args.queries) for s in seeds]
            ratio = np.mean([r["ransac"] for r in runs]) / np.mean([r["centred"] for r in runs])
            worst = max(worst, float(ratio))
            its = [np.median([r[f"{i}_iterations"] for r in runs]) for i in ("centred", "ransac")]
            print(f"{name:22s} {noise:8.1f} {ratio:15.3f} {its[0]:7.0f} {its[1]:7.0f}")
    print(f"largest ratio on clean data: {worst:.3f} (bound 1.1)")
    wam = cameras["WAM (N=4, M=16)"]
    bad = [errors(wam, 1.0, s, args.queries, outliers=0.6) for s in seeds]
    clean = [errors(wam, 1.0, s, args.queries) for s in seeds]
    r_bad = np.mean([r["ransac"] for r in bad])
    c_bad = np.mean([r["centred"] for r in bad])
    c_clean = np.mean([r["centred"] for r in clean])
    print(
        f"60 % frame outliers, WAM, 1 px: ransac/centred {r_bad / c_bad:.3f}, "
        f"ransac/clean centred {r_bad / c_clean:.3f}"
    )
    t_c, t_r = cost(wam, 1000)
    print(f"cost, 1000 WAM queries: centred {t_c:.3f} s, ransac {t_r:.3f} s, x{t_r / t_c:.2f}")


if __name__ == "__main__":
    main()

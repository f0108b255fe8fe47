"""ServoController in a user's loop, and the time alignment of a recording, over many seeds.

    python benchmarks/bench_controller.py [--seeds 50] [--first 100]

1. The loop: from an empty memory, a random start/goal pair of the babbling region
   (``draw_start_goal``), 20 % of the frames the controller sees mistracked (one marker
   moved 100 px), IRLS-GM with marker weighting (k = 50).  Per control law (robust, and
   plain as the baseline of the same run): how many pairs reach the goal (converged with a
   true image error below 1 px), the median frames, and the median true error at the end.
2. The alignment: a simulated recording (100 Hz joints in the driver's order, ~30 Hz
   features with 3 ms jitter and 12 ms latency, 3 % of the markers lost) imported by
   :func:`vmj.data.align.align`, against the ideal pairing (the joints at the capture
   times) and the naive one (the last joint message received): the ratio of their mean
   relative Jacobian errors (IRLS-GM, marker weighting, k = 60, 100 poses of the run).

Seeds start at ``--first`` (100: not the seeds the tests use).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.interpolate import CubicSpline

from vmj.data.align import align
from vmj.data.outliers import KINDS, corrupt_rows
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.servo.controller import ServoController
from vmj.servo.poses import draw_start_goal
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.scene import Scene, default_scene


def user_loop(scene: Scene, seed: int, control: str, steps: int = 300) -> tuple[bool, int, float]:
    rng = np.random.default_rng(seed)
    q, q_goal = draw_start_goal(scene, rng)
    sg, vg = geometric_features(scene, q_goal[None, :])
    goal = np.where(np.repeat(vg[0], 2), sg[0], np.nan)
    ctl = ServoController(
        goal=goal,
        estimator=LocalJacobianEstimator("irls-gm", k=50, weighting="marker"),
        joint_limits=(scene.robot.lower_array, scene.robot.upper_array),
        control=control,
    )
    n = 0
    for n in range(steps):  # noqa: B007 (the frames used are reported)
        s, vis = geometric_features(scene, q[None, :])
        if rng.random() < 0.2:
            s = corrupt_rows(s, vis, np.zeros(1, np.int64), KINDS["mistracking"], rng, 100.0).s
        dq = ctl.step(q, np.where(np.repeat(vis, 2, axis=1), s, np.nan)[0])
        if ctl.status in ("converged", "diverged"):
            break
        q = q + dq
    s, vis = geometric_features(scene, q[None, :])
    rows = np.repeat(vis[0], 2) & np.isfinite(goal)
    err = float(np.linalg.norm(s[0][rows] - goal[rows]))
    return ctl.status == "converged" and err < 1.0, n, err


def recording_ratios(scene: Scene, seed: int) -> tuple[float, float]:
    """(aligned / ideal, naive / ideal) mean relative Jacobian errors of one recording."""
    rng = np.random.default_rng(seed)
    lo, hi = scene.region
    way_t = np.arange(83) * 0.5 - 0.5
    spline = CubicSpline(way_t, rng.uniform(lo, hi, size=(83, lo.size)), axis=0)
    t_joint = np.arange(0.0, 40.0, 0.01)
    q_joint = spline(t_joint)
    t_cap = 0.05 + np.arange(1198) / 30.0 + rng.uniform(-0.003, 0.003, 1198)
    s, vis = geometric_features(scene, spline(t_cap))
    s = s + rng.normal(0.0, 0.3, s.shape)
    s[np.repeat(~vis | (rng.random(vis.shape) < 0.03), 2, axis=1)] = np.nan
    t_recv = t_cap + 0.012
    ideal = align(t_cap, spline(t_cap), t_cap, s)
    got = align(t_joint, q_joint, t_recv, s, latency=0.012)
    last = np.searchsorted(t_joint + 0.002, t_recv, side="right") - 1
    t_q = rng.uniform(1.0, 39.0, 100)
    q_q = spline(t_q)
    s_q, _ = geometric_features(scene, q_q)
    J = exact_jacobian(scene, q_q)

    def error(Q: np.ndarray, S: np.ndarray) -> float:
        est = LocalJacobianEstimator("irls-gm", k=60, weighting="marker").fit(Q, S)
        e = np.linalg.norm(est.predict(q_q, s_q).J - J, axis=(1, 2))
        return float(np.mean(e / np.linalg.norm(J, axis=(1, 2))))

    e_ideal = error(ideal.q, ideal.s)
    return error(got.q, got.s) / e_ideal, error(q_joint[last], ideal.s) / e_ideal


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--seeds", type=int, default=50)
    ap.add_argument("--first", type=int, default=100)
    args = ap.parse_args()
    scene = default_scene()
    seeds = range(args.first, args.first + args.seeds)
    print(f"ServoController, empty memory, 20 % mistracked frames, {len(seeds)} seeds:")
    for control in ("robust", "plain"):
        t0 = time.perf_counter()
        runs = [user_loop(scene, seed, control) for seed in seeds]
        reached = sum(r[0] for r in runs)
        frames = np.median([r[1] for r in runs])
        err = np.median([r[2] for r in runs])
        print(
            f"  {control:6s}: reached {reached}/{len(runs)} ({100 * reached / len(runs):.0f} %), "
            f"median {frames:.0f} frames, median final true error {err:.2f} px "
            f"({time.perf_counter() - t0:.1f} s)"
        )
    n_rec = min(len(seeds), 10)
    ratios = np.array([recording_ratios(scene, seed) for seed in list(seeds)[:n_rec]])
    print(f"Recording alignment, {n_rec} seeds (Jacobian error / the ideal pairing's):")
    for name, col in (("aligned", 0), ("last joint message", 1)):
        r = ratios[:, col]
        print(f"  {name:18s}: mean {r.mean():.3f}, max {r.max():.3f}, min {r.min():.3f}")


if __name__ == "__main__":
    main()

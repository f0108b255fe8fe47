"""Does ``LocalJacobianEstimator.score`` rank (method, K, model) as the true Jacobian error does?

    python benchmarks/study_score.py [--seeds 10] [--first 500] [--robot wam4]

Per seed (from ``--first``: not the seeds the tests use) and condition (clean, and 20 %
of the pairs mistracked: one marker moved 100 px, in the memory and in the held-out
pairs alike): a memory of 1,500 pairs and 200 held-out pairs drawn uniformly from the
default babbling region of ``--robot``'s hand-camera scene (the WAM by default; 8
markers, 0.5 px noise).  Every configuration of methods x K x models is fitted on the
memory; its score is ``est.score(Q_v, S_v)`` on the held-out pairs, its true error the
mean relative Frobenius error of J at the held-out poses against the exact J.  Printed:
Spearman's rank correlation between ``-score`` and the true error over the
configurations (one per seed: mean, min), and how often the configuration the score
picks is within 10 % of the best true error; beside them, in the same run, the baseline:
the rule the score had before (the median error in px of the differences between each
held-out pair's 8 nearest others).
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np
from scipy.stats import spearmanr

from vmj.data.outliers import KINDS, corrupt_fraction
from vmj.estimation._sklearn import neighbour_pairs
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.robots import DEFAULT_ROBOT, robot_names
from vmj.sim.scene import Scene, build_scene

METHODS = ("lls", "irls-ls", "irls-huber", "irls-gm", "irls-cauchy")
KS = (20, 50, 100, 200)
MODELS = ("linear", "affine")
N_MEMORY, N_HELD = 1500, 200
NOISE_PX = 0.5
BASELINE_NEIGHBOURS = 8


def _pairs(
    scene: Scene, n: int, rng: np.random.Generator, fraction: float
) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = scene.region
    Q = rng.uniform(lo, hi, size=(n, lo.size))
    S, vis = geometric_features(scene, Q)
    S = np.where(np.repeat(vis, 2, axis=1), S + rng.normal(0.0, NOISE_PX, S.shape), 0.0)
    if fraction > 0:
        S = corrupt_fraction(S, vis, fraction, KINDS["mistracking"], rng, 100.0).s
    return Q, S


def baseline_loss(J: np.ndarray, Q: np.ndarray, S: np.ndarray) -> float:
    """The score's rule before: per held-out pair, the median ``||r||`` (px) over the
    differences between its 8 nearest other pairs, averaged."""
    idx, (a, b) = neighbour_pairs(Q, BASELINE_NEIGHBOURS)
    dq, ds = Q[idx[:, a]] - Q[idx[:, b]], S[idx[:, a]] - S[idx[:, b]]
    r = np.linalg.norm(ds - np.einsum("vmn,vpn->vpm", J, dq), axis=2)
    return float(np.median(r, axis=1).mean())


def _rank(loss: np.ndarray, err: np.ndarray) -> tuple[float, bool]:
    rho = float(spearmanr(loss, err).statistic)
    return rho, bool(err[int(np.argmin(loss))] <= 1.1 * float(err.min()))


def one(scene: Scene, seed: int, fraction: float) -> tuple[float, bool, float, bool]:
    """Spearman and pick of the score, then of the baseline, at one seed."""
    rng = np.random.default_rng(seed)
    Q, S = _pairs(scene, N_MEMORY, rng, fraction)
    Qv, Sv = _pairs(scene, N_HELD, rng, fraction)
    J = exact_jacobian(scene, Qv)
    losses, base, errors = [], [], []
    for method, k, model in itertools.product(METHODS, KS, MODELS):
        est = LocalJacobianEstimator(method, k=k, model=model, weighting="pair").fit(Q, S)
        losses.append(-est.score(Qv, Sv))
        Jh = est.predict(Qv, Sv).J
        base.append(baseline_loss(Jh, Qv, Sv))
        e = np.linalg.norm(Jh - J, axis=(1, 2)) / np.linalg.norm(J, axis=(1, 2))
        errors.append(float(np.nanmean(e)))
    err = np.asarray(errors)
    return _rank(np.asarray(losses), err) + _rank(np.asarray(base), err)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first", type=int, default=500)
    ap.add_argument("--robot", choices=robot_names(), default=DEFAULT_ROBOT)
    args = ap.parse_args()
    scene = build_scene(robot=args.robot)
    seeds = range(args.first, args.first + args.seeds)
    n_cfg = len(METHODS) * len(KS) * len(MODELS)
    print(
        f"score vs true J error over {n_cfg} configurations (methods {', '.join(METHODS)}; "
        f"K {', '.join(map(str, KS))}; models {', '.join(MODELS)}), {args.robot}, seeds "
        f"{seeds.start}..{seeds.stop - 1}:"
    )
    for name, fraction in (("clean", 0.0), ("20 % mistracking", 0.2)):
        t0 = time.perf_counter()
        runs = [one(scene, seed, fraction) for seed in seeds]
        rho, base = np.array([r[0] for r in runs]), np.array([r[2] for r in runs])
        picked, base_picked = sum(r[1] for r in runs), sum(r[3] for r in runs)
        print(
            f"  {name:17s}: Spearman mean {rho.mean():.3f}, min {rho.min():.3f}; the score's "
            f"pick within 10 % of the best true error in {picked}/{len(runs)} seeds "
            f"({time.perf_counter() - t0:.0f} s)\n"
            f"  {'':17s}  baseline (8 neighbours, px): mean {base.mean():.3f}, "
            f"min {base.min():.3f}; pick {base_picked}/{len(runs)}"
        )


if __name__ == "__main__":
    main()

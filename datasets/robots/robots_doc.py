"""Write docs/robots.md from the runs of datasets/robots/robots.sh.

Usage: ``python datasets/robots/robots_doc.py --runs out/robots --scale-runs
out/scale-full --seconds S --trials T -o docs/robots.md``.  Every number of the page is
computed here or read from the runs: the rendered frames (docs/figures/robots/), the boxes,
the visible fractions, the exact-J singular values, the servo tables, the checks of issue
18's floors, and each preset's tasks at real scale from the full grid of
``FULL=1 bash datasets/robots/scale.sh`` (its tables are those of docs/servo-scale-full.md,
computed by the same code, scale_doc.py).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
from scipy.stats import binom

from vmj.estimation.kselect import CANDIDATES
from vmj.servo.options import ServoOptions
from vmj.servo.stats import wilson_interval
from vmj.servo.tasks import MOVE_STEPS
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.robots import PRESETS, RAMP_S
from vmj.sim.scene import build_scene

ROBOTS = ("wam4", "panda", "iiwa", "xarm6", "ur5e")
TASKS = ("default", "reach-far", "sparse-memory", "moving-target")
ESTIMATORS = ("analytic", "lls", "irls-gm", "broyden")
SAMPLES = 100_000
FIGURES = Path("docs/figures/robots")


def median_interval(steps: np.ndarray) -> tuple[float, float]:
    """The distribution-free 95 % interval of the median: order statistics ``l`` and
    ``n + 1 - l`` with ``P(B <= l - 1) <= 0.025`` for ``B ~ Bin(n, 1/2)``."""
    x = np.sort(steps)
    n = x.size
    if n == 0:
        return float("nan"), float("nan")
    ranks = [r for r in range(1, n + 1) if binom.cdf(r - 1, n, 0.5) <= 0.025]
    lo = ranks[-1] if ranks else 1
    return float(x[lo - 1]), float(x[n - lo])


def _runs(path: Path) -> dict[str, dict[str, Any]]:
    """Per estimator of one servo-stats file: trials, successes, Wilson, steps."""
    t = pq.read_table(path).to_pydict()
    out: dict[str, dict[str, Any]] = {}
    for est in dict.fromkeys(t["estimator"]):
        rows = [i for i, e in enumerate(t["estimator"]) if e == est]
        conv = [i for i in rows if t["converged"][i]]
        steps = np.array([t["steps"][i] for i in conv], dtype=float)
        status = [t["status"][i] for i in rows]
        low, high = wilson_interval(len(conv), len(rows))
        out[est] = {
            "trials": len(rows),
            "successes": len(conv),
            "rate": len(conv) / len(rows),
            "wilson": (low, high),
            "median": float(np.median(steps)) if steps.size else float("nan"),
            "median_ci": median_interval(steps),
            "endings": {s: status.count(s) for s in ("converged", "diverged", "lost", "max_steps")},
        }
    return out


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """A camera pose (OpenCV axes) at ``eye`` looking at ``target``, image x horizontal."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = eye
    return T


def _lit(sim: Any, T: np.ndarray) -> np.ndarray:
    """A lit grey image of the PyBullet world seen from ``T`` (the figures only; the
    feature source renders flat)."""
    import pybullet as pb

    from vmj.sim.render import projection_matrix, view_matrix

    intr = sim.scene.intrinsics
    _, _, rgba, _, _ = pb.getCameraImage(
        intr.width,
        intr.height,
        viewMatrix=view_matrix(T).T.ravel().tolist(),
        projectionMatrix=projection_matrix(intr).T.ravel().tolist(),
        renderer=pb.ER_TINY_RENDERER,
        lightDirection=[1.0, -2.0, 3.0],
        lightAmbientCoeff=0.5,
        lightDiffuseCoeff=0.6,
        shadow=0,
        physicsClientId=sim._client(),
    )
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(intr.height, intr.width, 4)[..., :3]
    return np.asarray(rgb.mean(axis=2), dtype=np.uint8)


def _render(robot: str, camera: str) -> str:
    """The camera's image at the nominal pose (``overview``: the arm seen from aside,
    with the eye-to-hand board on its tool)."""
    import cv2

    from vmj.sim.render import Simulation

    scene = build_scene(robot=robot, camera="world" if camera == "overview" else camera)
    q = np.asarray(scene.nominal)
    with Simulation(scene) as sim:
        if camera == "overview":
            tool = scene.robot.tool_pose(q)[0, :3, 3]
            target = np.array([tool[0] / 2, tool[1] / 2, tool[2] / 2])
            sim.set_joints(q)
            img = _lit(sim, _look_at(target + np.array([1.3, -1.6, 0.5]), target))
        else:
            img = sim.render(q)
    FIGURES.mkdir(parents=True, exist_ok=True)
    path = FIGURES / f"{robot}-{camera}.png"
    cv2.imwrite(str(path), img)
    return f"figures/robots/{path.name}"


def _preset_section(robot: str) -> list[str]:
    preset = PRESETS[robot]
    hand, world = build_scene(robot=robot), build_scene(robot=robot, camera="world")
    lo, hi = hand.region
    rng = np.random.default_rng(0)
    q = lo + (hi - lo) * rng.random((SAMPLES, lo.size))
    seen = {c: float(geometric_features(s, q)[1].all(axis=1).mean()) for c, s in
            (("hand", hand), ("world", world))}  # fmt: skip
    nominal = np.asarray(hand.nominal)
    sv = {c: np.linalg.svd(exact_jacobian(s, nominal)[0], compute_uv=False) for c, s in
          (("hand", hand), ("world", world))}  # fmt: skip
    names = hand.robot.joint_names
    out = [f"## {robot}", ""]
    if preset.description:
        out += [preset.description, ""]
    out += [
        f"{hand.n_joints} joints ({hand.robot.to_dict()['name']}).  At the nominal pose, "
        "rendered by PyBullet: the arm seen from aside with the eye-to-hand board on its "
        "tool (links rigid with the tool are not drawn), the eye-in-hand image, the "
        "eye-to-hand image:",
        "",
        f"![{robot}]({_render(robot, 'overview')}) "
        f"![{robot} eye-in-hand]({_render(robot, 'hand')}) "
        f"![{robot} eye-to-hand]({_render(robot, 'world')})",
        "",
        "| joint | nominal (rad) | half-width (rad) | box | limits | velocity (rad/s) | "
        "acceleration (rad/s^2) |",
        "|---|---:|---:|---|---|---:|---:|",
    ]
    v, a = preset.velocity_limits or (), preset.acceleration_limits or ()
    for j, name in enumerate(names):
        out.append(
            f"| {name} | {nominal[j]:.3f} | {preset.half_width[j]:.3f} | "
            f"[{lo[j]:.3f}, {hi[j]:.3f}] | "
            f"[{hand.robot.lower[j]:.4g}, {hand.robot.upper[j]:.4g}] | {v[j]:.4g} | {a[j]:.4g} |"
        )
    out += [
        "",
        preset.limits_source + f"  (The ramp rule: the velocity limit reached from rest in "
        f"{RAMP_S:.2f} s, the slowest ramp any maker here publishes, the Panda's joint 2; "
        "enforced with `--acceleration-limits`.)",
        "",
        f"Every marker seen in {100 * seen['hand']:.2f} % (eye-in-hand) and "
        f"{100 * seen['world']:.2f} % (eye-to-hand) of {SAMPLES:,} uniform samples of the box "
        "(seed 0).  Singular values of the exact 16 x "
        f"{hand.n_joints} Jacobian at the nominal pose (px/rad): eye-in-hand "
        f"{', '.join(f'{v:.1f}' for v in sv['hand'])}; eye-to-hand "
        f"{', '.join(f'{v:.1f}' for v in sv['world'])}.",
        "",
    ]
    return out


def _table(runs: Path, robot: str) -> list[str]:
    out = [
        f"Servo statistics on {robot}, eye-in-hand, clean data, {{trials}} pairs per cell:",
        "",
        "| task | estimator | success | 95 % interval | median steps [95 %] | "
        "converged / diverged / lost / max_steps |",
        "|---|---|---:|---:|---:|---|",
    ]
    for task in TASKS:
        path = runs / f"{robot}-{task}.parquet"
        if not path.exists():
            out.append(f"| {task} | (not run) | | | | |")
            continue
        res = _runs(path)
        for est in ESTIMATORS:
            r = res[est]
            e = r["endings"]
            lo, hi = r["median_ci"]
            out.append(
                f"| {task} | {est} | {100 * r['rate']:.0f} % | {100 * r['wilson'][0]:.0f}-"
                f"{100 * r['wilson'][1]:.0f} % | {r['median']:.0f} [{lo:.0f}-{hi:.0f}] | "
                f"{e['converged']} / {e['diverged']} / {e['lost']} / {e['max_steps']} |"
            )
    return [*out, ""]


def _differs(exact: dict[str, Any], other: dict[str, Any]) -> str | None:
    """How ``other`` differs from the exact J, beyond both 95 % intervals, or None."""
    gap = exact["rate"] - other["rate"]
    if abs(gap) >= 0.2 and (
        other["wilson"][1] < exact["wilson"][0] or other["wilson"][0] > exact["wilson"][1]
    ):
        return f"success {100 * other['rate']:.0f} % vs {100 * exact['rate']:.0f} %"
    ratio = other["median"] / exact["median"]
    if (ratio >= 1.3 and other["median_ci"][0] > exact["median_ci"][1]) or (
        ratio <= 1 / 1.3 and other["median_ci"][1] < exact["median_ci"][0]
    ):
        return f"median steps {other['median']:.0f} vs {exact['median']:.0f} ({ratio:.2f}x)"
    return None


def _floors(runs: Path) -> list[str]:
    out = ["## The floors of issue 18", ""]
    for robot in ("panda", "iiwa"):
        for camera, name in (("hand", f"{robot}-default"), ("world", f"{robot}-world-default")):
            res = _runs(runs / f"{name}.parquet")
            a, g = res["analytic"], res["irls-gm"]
            ok = a["successes"] >= 0.95 * a["trials"] and g["successes"] >= 0.9 * g["trials"]
            out.append(
                f"- {robot}, eye-{'in' if camera == 'hand' else 'to'}-hand, default task: "
                f"analytic {a['successes']}/{a['trials']}, IRLS-GM {g['successes']}/"
                f"{g['trials']} (floors 95 and 90 of 100): {'met' if ok else 'NOT met'}."
            )
    for robot in ("wam4", "panda"):
        res = _runs(runs / f"{robot}-reach-far.parquet")
        exact = res["analytic"]
        diffs = [(e, _differs(exact, res[e])) for e in ("lls", "irls-gm", "broyden")]
        found = [f"{e}: {d}" for e, d in diffs if d is not None]
        ok = exact["rate"] >= 0.9 and bool(found)
        out.append(
            f"- reach-far on {robot}: the exact J converges in {100 * exact['rate']:.0f} % "
            f"(floor 90 %); beyond both 95 % intervals: {'; '.join(found) or 'none'}: "
            f"{'met' if ok else 'NOT met'}."
        )
    return [*out, ""]


def _at_scale(
    rows: list[dict[str, Any]],
    robot: str,
    table: Callable[[list[dict[str, Any]], str], list[str]],
    laws: str,
) -> list[str]:
    """The preset's cells of the full grid: both cameras, both large families, every
    estimator, clean and with 20 % live mistracking, damped and not."""
    mine = [r for r in rows if r["robot"] == robot]
    if not mine:
        return [f"At real scale: {robot} is not in the full grid's runs.", ""]
    trials = sorted({r["trials"] for r in mine})
    return [
        f"At real scale on {robot} (the full grid of docs/servo-scale-full.md, "
        f"{'/'.join(map(str, trials))} pairs a cell, seed 0): the families `large-motion` "
        "and `reach-far`, both cameras, clean and with 20 % live mistracking "
        f"(`live:mistracking:0.2@0`), each control law run side by side ({laws}); frames "
        "count every camera frame, the probing frames included:",
        "",
        *table(rows, robot),
        "",
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--seconds", type=int, required=True)
    ap.add_argument("--trials", type=int, required=True)
    ap.add_argument("--scale-runs", type=Path, required=True, help="the full grid's runs")
    ap.add_argument("-o", "--output", type=Path, required=True)
    a = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    from scale_doc import LAWS_TEXT, grid_rows, side_by_side  # the full grid's, beside this

    scale = grid_rows(a.scale_runs)
    lines = [
        "# Robots: any arm, any camera",
        "",
        "Written by `datasets/robots/robots.sh` (do not edit by hand); the run took "
        f"{a.seconds} s on this machine.  Presets: `wam4` (the paper's 4-DOF WAM, DH table), "
        "`panda`, `iiwa` and `xarm6` (the URDFs that ship with `pybullet_data`), `ur5e` "
        "(a DH table, Universal Robots' published one; no package here ships its URDF).  "
        "Cameras: "
        "`--camera hand` (eye-in-hand: on the flange, the board in the world) and "
        "`--camera world` (eye-to-hand: the camera stands, the board rides on the tool).",
        "",
        "Task families (`vmj.servo.tasks`, scenarios `TASK-ROBOT` in "
        "`datasets/servo/scenarios/`): `default` (uniform start and goal in the box, a "
        "2,000-pair memory), `reach-far` (start and goal near opposite corners; the WAM's "
        "box is doubled), `sparse-memory` (a 300-pair memory grown online), `moving-target` "
        "(the goal's features move for 120 frames).  Success = converged below 1 px; the "
        "success interval is Wilson's 95 % score interval, the steps' interval the "
        "distribution-free 95 % interval of the median (order statistics) over the "
        "converged trials.  All trials use seed 0: every estimator sees the same pairs.  "
        "A moving target's steps count from the start: the run cannot end before the goal "
        f"stops ({MOVE_STEPS} frames).",
        "",
        "K for more joints: `--k auto` chooses among the candidates "
        f"{', '.join(map(str, CANDIDATES))} those >= N (`vmj.estimation.kselect`), the "
        f"servo's default K = {ServoOptions().k} neighbours holds for any N <= {ServoOptions().k}, "
        "and a memory smaller than N + 1 pairs starts with 2 N orthogonal probing motions; "
        "no default changes for N = 6 or 7.",
        "",
    ]
    lines += _floors(a.runs)
    for robot in ROBOTS:
        lines += _preset_section(robot)
        lines += [line.replace("{trials}", str(a.trials)) for line in _table(a.runs, robot)]
        lines += _at_scale(scale, robot, side_by_side, LAWS_TEXT)
    a.output.write_text("\n".join(lines))


if __name__ == "__main__":
    main()

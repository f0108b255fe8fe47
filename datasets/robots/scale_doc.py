"""Write docs/servo-scale.md from the runs of datasets/robots/scale.sh.

Usage: ``python datasets/robots/scale_doc.py --runs out/scale --seconds S --trials T
-o docs/servo-scale.md`` (``--full``: the runs of ``FULL=1``, docs/servo-scale-full.md, a
section a preset with damped least squares and the pseudo-inverse side by side).  Every
number of the page is computed here from the runs (one servo-stats file a cell, named
``TASK-ROBOT-CAMERA-dDAMPING-MODEL[-TAG].parquet``): the success rates with their Wilson
95 % intervals, the median frames (probing frames counted), the start errors, the starts
with a marker out of view, the image turns and depth changes of the starts, and the checks
of issue 25's floors.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from vmj.servo.large_motion import motion_of
from vmj.servo.stats import wilson_interval
from vmj.sim.scene import build_scene

ROBOTS = ("wam4", "panda", "iiwa", "xarm6", "ur5e")
#: a file's damping tag -> the --damping value (scale.sh drops the hyphen)
DAMPINGS = {"autoall": "auto-all"}
#: the laws in the order the tables show them
LAWS = ("auto", "0", "auto-all")


def _cell(path: Path) -> dict[str, str]:
    stem = path.stem
    for task in ("large-motion", "reach-far"):
        if stem.startswith(task + "-"):
            robot, camera, damping, model, *tags = stem[len(task) + 1 :].split("-")
            return {
                "task": task,
                "robot": robot,
                "camera": camera,
                "damping": DAMPINGS.get(damping[1:], damping[1:]),
                "model": model,
                # the arm's limits the loop enforced (tag acc: --acceleration-limits)
                "limits": "velocity, acceleration" if "acc" in tags else "velocity",
            }
    raise SystemExit(f"{path}: not a cell of scale.sh")


def cell_rows(path: Path) -> list[dict[str, Any]]:
    """One row per (estimator, condition) of a cell's file."""
    t = pq.read_table(path).to_pydict()
    cell = _cell(path)
    scene = build_scene(robot=cell["robot"], camera=cell["camera"])
    n = len(t["estimator"])
    keys = list(dict.fromkeys(zip(t["estimator"], t["condition"], strict=True)))
    rows = []
    for est, cond in keys:
        idx = [i for i in range(n) if t["estimator"][i] == est and t["condition"][i] == cond]
        conv = [i for i in idx if t["converged"][i]]
        low, high = wilson_interval(len(conv), len(idx))
        starts = [np.array([t[f"start_{j}"][i] for j in range(scene.n_joints)]) for i in idx]
        goals = [np.array([t[f"goal_{j}"][i] for j in range(scene.n_joints)]) for i in idx]
        motion = np.array([motion_of(scene, s, g) for s, g in zip(starts, goals, strict=True)])
        turns, depths = motion[:, 0], motion[:, 1]
        rows.append(
            {
                **cell,
                "estimator": est + ("" if cell["model"] == "linear" else f" ({cell['model']})"),
                "condition": cond,
                "trials": len(idx),
                "rate": len(conv) / len(idx),
                "wilson": (low, high),
                "frames": float(np.median([t["frames"][i] for i in conv])) if conv else np.nan,
                "start_error": float(np.median([t["start_error_px"][i] for i in idx])),
                "out": float(np.mean([t["start_markers_out"][i] > 0 for i in idx])),
                "turn": float(np.median(turns)),
                "depth": float(np.median(depths)),
                "status": {s: sum(t["status"][i] == s for i in idx) for s in set(t["status"])},
                # --model auto: the model chosen on the cell's starting memory
                "chosen": ",".join(sorted({t["model"][i] for i in idx})) if "model" in t else "",
            }
        )
    return rows


def _table(rows: list[dict[str, Any]]) -> list[str]:
    out = [
        "| task | robot | camera | damping | arm limits | condition | estimator | trials | "
        "success | 95 % interval | median frames | median start error (px) | "
        "starts with a marker out | median turn (deg) | median depth change | endings |",
        "|---|---|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        lo, hi = r["wilson"]
        frames = "-" if np.isnan(r["frames"]) else f"{r['frames']:.0f}"
        ends = ", ".join(f"{k} {v}" for k, v in sorted(r["status"].items()))
        out.append(
            f"| {r['task']} | {r['robot']} | {r['camera']} | {r['damping']} | {r['limits']} | "
            f"{r['condition']} | "
            f"{r['estimator']} | {r['trials']} | {100 * r['rate']:.0f} % | "
            f"{100 * lo:.0f}-{100 * hi:.0f} % | {frames} | {r['start_error']:.0f} | "
            f"{100 * r['out']:.0f} % | {r['turn']:.0f} | {100 * r['depth']:.0f} % | {ends} |"
        )
    return out


def _rate(r: dict[str, Any] | None) -> str:
    if r is None:
        return "- | - | -"
    lo, hi = r["wilson"]
    frames = "-" if np.isnan(r["frames"]) else f"{r['frames']:.0f}"
    return f"{100 * r['rate']:.0f} % | {100 * lo:.0f}-{100 * hi:.0f} % | {frames}"


def grid_rows(runs: Path) -> list[dict[str, Any]]:
    """Every row (:func:`cell_rows`) of the cells in ``runs``; a directory without one is
    an error."""
    rows = [r for p in sorted(runs.glob("*.parquet")) for r in cell_rows(p)]
    if not rows:
        raise SystemExit(f"{runs}: no runs of datasets/robots/scale.sh")
    return rows


#: the laws :func:`side_by_side` shows, as the pages name them
LAWS_TEXT = (
    "`--damping auto`, the default; `0`, the paper's pseudo-inverse; `auto-all`, every "
    "direction kept, docs/servo.md"
)


def side_by_side(rows: list[dict[str, Any]], robot: str) -> list[str]:
    """One preset's cells, each estimator with every --damping run (auto, 0, auto-all)
    side by side."""
    mine = [r for r in rows if r["robot"] == robot and r["limits"] == "velocity"]
    laws = [d for d in LAWS if any(r["damping"] == d for r in mine)]
    out = [
        "| task | camera | condition | estimator | trials | "
        + " | ".join(f"success ({d}) | 95 % interval | median frames" for d in laws)
        + " |",
        "|---|---|---|---|---:|" + "---:|---:|---:|" * len(laws),
    ]
    keys = dict.fromkeys((r["task"], r["camera"], r["condition"], r["estimator"]) for r in mine)
    for task, camera, cond, est in keys:
        by = {
            r["damping"]: r
            for r in mine
            if (r["task"], r["camera"], r["condition"], r["estimator"]) == (task, camera, cond, est)
        }
        trials = "/".join(str(by[d]["trials"]) for d in laws if d in by)
        rates = " | ".join(_rate(by.get(d)) for d in laws)
        out.append(f"| {task} | {camera} | {cond} | {est} | {trials} | {rates} |")
    return out


def _damping_summary(rows: list[dict[str, Any]], new: str = "auto", old: str = "0") -> list[str]:
    """Per preset: the cells where ``--damping new`` moves the success by 10 points or
    more against ``--damping old``, either way, and the largest such move."""
    out = []
    same = ("task", "camera", "condition", "estimator")
    names = {"0": "the pseudo-inverse", "auto": "--damping auto", "auto-all": "--damping auto-all"}
    for robot in ROBOTS:
        auto = [r for r in rows if r["robot"] == robot and r["damping"] == new
                and r["limits"] == "velocity"]  # fmt: skip
        pairs = []
        for a in auto:
            match = [r for r in rows if r["robot"] == robot and r["damping"] == old
                     and r["limits"] == "velocity" and all(r[k] == a[k] for k in same)]  # fmt: skip
            if match:
                pairs.append((a, match[0]))
        if not pairs:
            continue
        up = [(a, z) for a, z in pairs if a["rate"] - z["rate"] >= 0.1]
        down = [(a, z) for a, z in pairs if z["rate"] - a["rate"] >= 0.1]
        line = (
            f"- {robot}: of {len(pairs)} cells, {names[new]} raises the success by 10 "
            f"points or more in {len(up)} and lowers it by as much in {len(down)}"
        )
        if up or down:
            a, z = max(up + down, key=lambda p: abs(p[0]["rate"] - p[1]["rate"]))
            line += (
                f"; the largest change: {a['task']} ({a['camera']}, {a['condition']}), "
                f"{a['estimator']}: {100 * z['rate']:.0f} % with {names[old]}, "
                f"{100 * a['rate']:.0f} % with {names[new]}"
            )
        out.append(line + ".")
    return out


def _mistracking_summary(rows: list[dict[str, Any]], law: str = "auto") -> list[str]:
    """Per estimator, over every preset, camera and task (``--damping law``): the median
    success clean and with 20 % live mistracking."""
    out = []
    cells = [r for r in rows if r["damping"] == law and r["limits"] == "velocity"]
    for est in dict.fromkeys(r["estimator"] for r in cells):
        clean = [r["rate"] for r in cells if r["estimator"] == est and r["condition"] == "none"]
        bad = [r["rate"] for r in cells if r["estimator"] == est and r["condition"] != "none"]
        if clean and bad:
            out.append(
                f"- {est}: median success {100 * float(np.median(clean)):.0f} % clean, "
                f"{100 * float(np.median(bad)):.0f} % with 20 % live mistracking "
                f"({len(clean)} and {len(bad)} cells)."
            )
    return out


def _auto_models(rows: list[dict[str, Any]]) -> list[str]:
    """What ``--model auto`` chose on each cell's starting memory, and how the cells of
    IRLS-GM with it compare with those of the linear and the quadratic model."""
    auto = [r for r in rows if r["model"] == "auto" and r["chosen"]]
    if not auto:
        return []
    picks: dict[str, list[str]] = {}
    for r in auto:
        if r["damping"] == "auto" and r["condition"] == "none":
            picks.setdefault(r["chosen"], []).append(f"{r['task']} {r['robot']} ({r['camera']})")
    out = [f"- {m}: {len(c)} of {sum(map(len, picks.values()))} memories: {', '.join(c)}."
           for m, c in sorted(picks.items())]  # fmt: skip
    same = ("task", "robot", "camera", "damping", "condition", "limits")
    for other in ("linear", "quadratic"):
        pairs = [(a, r) for a in auto for r in rows if r["model"] == other
                 and r["estimator"].startswith("irls-gm")
                 and all(r[k] == a[k] for k in same)]  # fmt: skip
        if pairs:
            d = [a["rate"] - r["rate"] for a, r in pairs]
            out.append(
                f"- against IRLS-GM with the {other} model, cell by cell ({len(d)} cells): "
                f"within 5 points in {sum(abs(x) <= 0.05 for x in d)}, higher by more in "
                f"{sum(x > 0.05 for x in d)}, lower by more in {sum(x < -0.05 for x in d)}; "
                f"median difference {100 * float(np.median(d)):+.0f} points."
            )
    return out


def _full_sections(rows: list[dict[str, Any]]) -> list[str]:
    out: list[str] = [
        "## Damped least squares against the pseudo-inverse",
        "",
        *_damping_summary(rows),
        "",
        "## Clean against 20 % live mistracking (damped)",
        "",
        *_mistracking_summary(rows),
        "",
    ]
    if any(r["damping"] == "auto-all" for r in rows):
        out += [
            "## `--damping auto-all`: every direction kept",
            "",
            "The rule of `--damping auto` with J's 7th direction kept and a task direction "
            "damped only nearer a singularity (docs/servo.md, Known limits).  Against the "
            "pseudo-inverse:",
            "",
            *_damping_summary(rows, "auto-all", "0"),
            "",
            "Against `--damping auto`:",
            "",
            *_damping_summary(rows, "auto-all", "auto"),
            "",
            "Clean against 20 % live mistracking, with `--damping auto-all`:",
            "",
            *_mistracking_summary(rows, "auto-all"),
            "",
        ]
    models = _auto_models(rows)
    if models:
        out += [
            "## The model `--model auto` chose (IRLS-GM)",
            "",
            "Chosen once per cell on its starting memory (the held-out loss of "
            "`vmj estimate --model auto` for K = 200, docs/servo.md); the same memory gives "
            "the same choice in every damping and condition.",
            "",
            *models,
            "",
        ]
    for robot in ROBOTS:
        if any(r["robot"] == robot for r in rows):
            out += [f"## {robot}", "", *side_by_side(rows, robot), ""]
    missing = [robot for robot in ROBOTS if not any(r["robot"] == robot for r in rows)]
    if missing:
        out += [f"Not run: {', '.join(missing)} (the recipe's ROBOTS).", ""]
    return out


def _floors(rows: list[dict[str, Any]]) -> list[str]:
    lines = []
    clean = [
        r
        for r in rows
        if r["condition"] == "none" and r["damping"] == "auto" and r["limits"] == "velocity"
    ]
    for robot in ROBOTS:
        for camera in ("hand", "world"):
            cell = [
                r
                for r in clean
                if r["task"] == "large-motion" and r["robot"] == robot and r["camera"] == camera
            ]
            exact = [r for r in cell if r["estimator"] == "analytic"]
            if not exact:
                continue
            ex = exact[0]
            est = [r for r in cell if r["estimator"] != "analytic"]
            best = max(est, key=lambda r: r["rate"])
            apart = list(
                dict.fromkeys(
                    r["estimator"]
                    for r in est
                    if r["rate"] <= ex["rate"] - 0.2 or r["frames"] >= 1.3 * ex["frames"]
                )
            )
            checks = [
                ("median start error >= 200 px", ex["start_error"] >= 200,
                 f"{ex['start_error']:.0f} px"),
                ("starts with a marker out >= 25 %", ex["out"] >= 0.25, f"{100 * ex['out']:.0f} %"),
                ("exact J >= 95 %", ex["rate"] >= 0.95, f"{100 * ex['rate']:.0f} %"),
                ("best estimate >= 85 %", best["rate"] >= 0.85,
                 f"{best['estimator']} {100 * best['rate']:.0f} %"),
                ("estimators apart", bool(apart), ", ".join(apart) or "none"),
            ]  # fmt: skip
            for what, ok, value in checks:
                lines.append(
                    f"- large-motion on {robot} ({camera}): {what}: {value}: "
                    f"{'met' if ok else 'NOT met'}."
                )
    for task, cond in (("reach-far", "none"), ("large-motion", "live:mistracking:0.2@0")):
        for name in ("lls", "irls-gm"):
            by = {
                r["damping"]: r
                for r in rows
                if r["task"] == task and r["robot"] == "panda" and r["estimator"] == name
                and r["condition"] == cond and r["camera"] == "hand" and r["limits"] == "velocity"
            }  # fmt: skip
            if "auto" in by and "0" in by:
                a, z = by["auto"], by["0"]
                floor = " (floor 90 %)" if task == "reach-far" else ""
                verdict = (": met" if a["rate"] >= 0.9 else ": NOT met") if floor else ""
                lines.append(
                    f"- {task} on panda, {name}, condition {cond}: {100 * z['rate']:.0f} % with "
                    f"the pseudo-inverse (--damping 0), {100 * a['rate']:.0f} % with --damping "
                    f"auto{floor}{verdict}."
                )
    lines += _accelerations(rows)
    return lines


def _accelerations(rows: list[dict[str, Any]]) -> list[str]:
    """Each estimator of a cell run with the arm's acceleration limits, against the same
    cell with its velocity limits only."""
    out = []
    for a in rows:
        if a["limits"] == "velocity":
            continue
        same = ("task", "robot", "camera", "damping", "condition", "estimator")
        v = [r for r in rows if r["limits"] == "velocity" and all(r[k] == a[k] for k in same)]
        if not v:
            continue
        lo, hi = a["wilson"]
        out.append(
            f"- {a['task']} on {a['robot']} ({a['camera']}), {a['estimator']}, with "
            f"--acceleration-limits: {100 * a['rate']:.0f} % ({100 * lo:.0f}-{100 * hi:.0f} %), "
            f"median {a['frames']:.0f} frames; velocity limits only: {100 * v[0]['rate']:.0f} %, "
            f"{v[0]['frames']:.0f} frames."
        )
    return out


def _intro(trials: int, seconds: int, full: bool) -> str:
    if full:
        return (
            "Written by `FULL=1 bash datasets/robots/scale.sh` (`scale_doc.py --full`): "
            f"{trials} trials (seed 0) a cell (its last invocation ran {seconds} s).  Every "
            "preset run, both cameras, the families `large-motion` and `reach-far` (composed "
            "as in docs/servo-scale.md), the estimators analytic (the exact J), LLS, IRLS-GM, "
            "IRLS-GM with the quadratic local model and with the model chosen on the memory "
            "(`--model auto`), Broyden and RLS, clean and with 20 % live "
            "mistracking (`live:mistracking:0.2@0`), each with damped least squares "
            "(`--damping auto`, the default) and the paper's pseudo-inverse (`--damping 0`), "
            "and with `--damping auto-all` where its cells were run (`DAMPINGS=auto-all`).  "
            "Frames count every camera frame, the probing frames of Broyden and RLS included."
        )
    return (
        "Written by `datasets/robots/scale.sh` (`scale_doc.py`): "
        f"{trials} trials (seed 0) a cell (its last invocation ran {seconds} s; about "
        "40 min of 2 busy cores for the whole default recipe).  Families: `large-motion` "
        "(`vmj servo-stats --scenario large-motion --robot R --camera C`; starts 200-400 px "
        "from the goal, turned 20-45 degrees, 20-35 % nearer or farther, half with markers "
        "out of view; with `--robot wam4` and the eye-in-hand camera it is the arm's own "
        "scenario `large-motion-wam4`: its memory is babbled along 100 trials of the family, "
        "each pose moved within the preset's box, as the 4-joint arm turns the image with "
        "its shoulder and elbow, about 1 rad, where the box's memory holds the nominal J) "
        "and `reach-far` (with `--robot wam4`: `reach-far-wam4`, its wider region).  Frames "
        "count every camera frame, "
        "the probing frames "
        "of Broyden and RLS included.  Damping: `auto` is the default law (damped least "
        "squares, docs/servo.md), `0` the paper's pseudo-inverse.  Joint steps are clamped "
        "per joint to min(--max-step, v_max / 60 Hz); with `--acceleration-limits` (off by "
        "default; the cells of arm limits 'velocity, acceleration' use it) the change of "
        "each joint's velocity a frame is held to "
        "a_max / 60 Hz too; `tests/servo/test_arm_limits.py` checks every logged step "
        "against the arms' velocity and acceleration limits (docs/robots.md: the limits of "
        "each preset and where they come from)."
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--seconds", type=int, required=True)
    ap.add_argument("--trials", type=int, required=True)
    ap.add_argument("--full", action="store_true", help="the runs of FULL=1")
    ap.add_argument("-o", "--output", type=Path, required=True)
    a = ap.parse_args()
    rows = grid_rows(a.runs)
    title = "# Servoing at real scale" + (": the full grid" if a.full else "")
    body = _full_sections(rows) if a.full else ["## Every cell", "", *_table(rows), ""]
    lines = [
        title,
        "",
        _intro(a.trials, a.seconds, a.full),
        "",
        "## Floors (issue 25)",
        "",
        *_floors(rows),
        "",
        *body,
    ]
    a.output.write_text("\n".join(lines))


if __name__ == "__main__":
    main()

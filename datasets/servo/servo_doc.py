"""Write the numbers of docs/servo.md's prose from the runs of datasets/servo/reproduce.sh.

Usage: ``python3 servo_doc.py PAGE LOGDIR SCENARIO_RUNS EXTRA_RUNS``: PAGE is
docs/servo.md, LOGDIR the directory of the run logs (out/servo), SCENARIO_RUNS and
EXTRA_RUNS the ``vmj servo --json`` lines (one a line, with a ``label``) that
reproduce.sh collected.  Each block between ``<!-- NAME:begin -->`` and
``<!-- NAME:end -->`` of PAGE whose NAME is below is replaced; a block missing from
the page is an error (nothing is written then).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq

from vmj.data.outliers import visible_from_features
from vmj.servo.scenarios import find_scenario
from vmj.sim.features import exact_jacobian
from vmj.sim.scene import build_scene

Run = dict[str, Any]
L = 8  # markers of the scene
CAMERA_HZ = 60.0


def _runs(path: Path) -> list[Run]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _log(logdir: Path, name: str) -> dict[str, np.ndarray]:
    table = pq.read_table(logdir / f"{name}.parquet")
    return {c: table.column(c).to_numpy() for c in table.column_names}


def _cols(log: dict[str, np.ndarray], name: str) -> np.ndarray:
    return np.column_stack([log[f"{name}_{i}"] for i in range(L)])


def _mm(x: float) -> str:
    return f"{1e3 * x:.1f} mm"


# ----------------------------------------------------------------------------- blocks


def start_block(logdir: Path) -> str:
    log = _log(logdir, "fig7-lls-0")
    return (
        f"image error {log['image_error_px'][0]:.0f} px and tool error "
        f"{_mm(float(log['position_error_m'][0]))} at the start"
    )


def default_box_block(logdir: Path, extra: list[Run]) -> str:
    """How linear the default box is, and the wide memory's natural outliers."""
    scene = build_scene()
    lo, hi = scene.region
    q = lo + (hi - lo) * np.random.default_rng(0).random((1000, lo.size))
    J = exact_jacobian(scene, q)
    J0 = exact_jacobian(scene, np.asarray(scene.nominal)[None, :])[0]
    dev = np.linalg.norm(J - J0, axis=(1, 2)) / np.linalg.norm(J0)
    legs = {r["estimator"]: r["leg_steps"] for r in extra if r["label"] == "fig7-default"}
    memory, _ = find_scenario("paper-fig7").memory_pairs()
    assert memory is not None
    lost = float(np.mean(~visible_from_features(memory[1]).all(axis=1)))
    return (
        f"the exact Jacobian differs from the nominal pose's by {100 * np.median(dev):.0f} % "
        f"(median of 1,000 uniform poses, {100 * np.percentile(dev, 95):.0f} % at the 95th "
        f"percentile; Frobenius norm). With a small memory babbled there (300 pairs, "
        f"`K_eff = 200` of them, so the neighbourhood spans much of the box) LLS and IRLS-GM "
        f"give nearly the same trajectory: legs of {_legs(legs.get('lls'))} steps (LLS) and "
        f"{_legs(legs.get('irls-gm'))} (IRLS-GM) in the `paper-fig7` protocol, seed 0 "
        f"(`docs/figures/servo-fig7-default.png`). The paper's explanation of Fig. 7 (far "
        f"neighbours that break local linearity) has little purchase here.\n\n"
        f"**What does.** A small memory babbled over a box twice as wide (scenario "
        f"`paper-fig7`: 300 pairs, half-widths 0.12/0.09 rad): the camera loses one or more "
        f"markers in {100 * lost:.0f} % of those rows, whose `(u, v)` are then 0 — natural "
        f"Type-1 outliers of the kind a real babbling phase records. Start and goal are "
        f"drawn in the default box."
    )


def _legs(legs: list[int] | None) -> str:
    if not legs:
        return "-"
    return " and ".join("(not reached by the reset)" if x < 0 else str(x) for x in legs)


def _leg_text(run: Run, reset_at: int) -> str:
    first, second = (run["leg_steps"] + [None, None])[:2]
    a = (
        f"has not reached the goal by the reset at step {reset_at}"
        if first is None or first < 0
        else f"reaches the goal in {first} steps ({first / CAMERA_HZ:.1f} s)"
    )
    b = "does not reach it again" if second is None else f"takes {second} steps"
    return f"{a}; after the reset it {b}"


def fig7_block(logdir: Path, runs: list[Run]) -> str:
    by = {r["estimator"]: r for r in runs if r["scenario"] == "paper-fig7" and r["seed"] == 0}
    lls = _log(logdir, "fig7-lls-0")
    reset = int(find_scenario("paper-fig7").servo["reset_at"])  # the log row of the reset
    return (
        f"*Figure 7* (`docs/figures/servo-fig7.png`), no outliers, seed 0: IRLS-GM "
        f"{_leg_text(by['irls-gm'], reset)}. LLS {_leg_text(by['lls'], reset)} (its error "
        f"at the reset: {lls['image_error_px'][reset]:.1f} px, "
        f"{_mm(float(lls['position_error_m'][reset]))}). The arm is put back at the start at "
        f"the same step for both, with the trajectory's pairs in the memory: the second legs "
        f'are alike, "IRLS converges faster with the initial memory; with a richer memory both '
        f'perform alike", as in the paper. Over more seeds: the scenario table above; over '
        f"random start/goal pairs: `docs/servo-stats-wide.md`."
    )


def fig8_block(logdir: Path, runs: list[Run]) -> str:
    by = {r["estimator"]: r for r in runs if r["scenario"] == "paper-fig8" and r["seed"] == 0}
    seeds = len({r["seed"] for r in runs if r["scenario"] == "paper-fig8"})
    opts = find_scenario("paper-fig8").servo_options()
    onset = opts.outliers[0].start
    gm, lls = _log(logdir, "fig8-irls-gm-0"), _log(logdir, "fig8-lls-0")
    after = (gm["step"] >= onset) & (gm["n_inliers"] >= 0)
    pos = lls["position_error_m"]
    r_gm, r_lls = by["irls-gm"], by["lls"]
    return (
        f"*Figure 8* (`docs/figures/servo-fig8.png`), same memory and servo, seed 0, "
        f"{opts.outliers[0]} outliers (Type 1): IRLS-GM ends `{r_gm['status']}` after "
        f"{r_gm['steps']} steps ({r_gm['final_image_error_px']:.2f} px, "
        f"{_mm(r_gm['final_position_error_m'])}); it keeps a median of "
        f"{np.median(gm['n_inliers'][after]):.0f} of its {opts.k} neighbours as inliers after "
        f"the onset. LLS is driven away from the goal after the onset (tool error "
        f"{_mm(float(pos[min(onset, len(pos) - 1)]))} at step {onset}, up to "
        f"{_mm(float(pos[onset:].max()))} after it) and ends `{r_lls['status']}` after "
        f"{r_lls['steps']} steps at {_mm(r_lls['final_position_error_m'])} and "
        f"{r_lls['final_image_error_px']:.1f} px. Over {seeds} seeds: the scenario table above; "
        f"over random start/goal pairs: `docs/servo-stats-wide.md`."
    )


def weighting_block(runs: list[Run], extra: list[Run]) -> str:
    """Live mistracking on the default scenario: weighting x control x divergence test."""
    groups: list[tuple[str, str, str, list[Run]]] = []
    pair = [r for r in runs if r["label"] == "mistracking:0.3@0"]
    for control in ("plain", "robust"):
        groups.append(("pair", control, "on", [r for r in pair if r["control"] == control]))
        marker = [r for r in extra if r["label"] == "weighting-marker" and r["control"] == control]
        groups.append(("marker", control, "on", marker))
    for w in ("pair", "marker"):
        groups.append(
            (w, "plain", "off", [r for r in extra if r["label"] == f"no-divergence-test-{w}"])
        )
    rows = [
        "| weighting | control | divergence test | seeds | converged | diverged | true error of "
        "the diverged runs (px) | seen error there (px) | per-seed steps (d: diverged) |",
        "|---|---|---|---:|---:|---:|---|---|---|",
    ]
    for w, control, test, rs in groups:
        rs = sorted(rs, key=lambda r: r["seed"])
        div = [r for r in rs if r["status"] == "diverged"]
        conv = sum(r["status"] == "converged" for r in rs)
        true = " ".join(f"{r['final_image_error_px']:.1f}" for r in div) or "-"
        seen = " ".join(f"{r['final_seen_error_px']:.0f}" for r in div) or "-"
        steps = " ".join(
            str(r["steps"]) + ("d" if r["status"] == "diverged" else "")
            if r["status"] in ("converged", "diverged")
            else r["status"]
            for r in rs
        )
        rows.append(
            f"| {w} | {control} | {test} | {len(rs)} | {conv} | {len(div)} | {true} | {seen} | "
            f"{steps} |"
        )
    return "\n".join(rows)


def marker_leaves_block(logdir: Path, extra: list[Run]) -> str:
    rows = [
        "| estimator | control | status | steps | final true error (px) | tool error | "
        "markers out at the start | markers that left on the way | steps with a marker out | "
        "largest weight of an unseen marker |",
        "|---|---|---|---:|---:|---:|---|---|---:|---:|",
    ]
    for r in extra:
        if r["label"] != "marker-leaves":
            continue
        log = _log(logdir, f"marker-leaves-{r['estimator']}-{r['control']}")
        vis = _cols(log, "visible").astype(bool)
        out0 = [i for i in range(L) if not vis[0, i]]
        left = [i for i in range(L) if vis[0, i] and not vis[:, i].all()]
        cmd = log["status"] != -1
        unseen = _cols(log, "weight")[cmd][~vis[cmd]]
        rows.append(
            f"| {r['estimator']} | {r['control']} | {r['status']} | {r['steps']} | "
            f"{r['final_image_error_px']:.2f} | {_mm(r['final_position_error_m'])} | "
            f"{', '.join(map(str, out0)) or '-'} | {', '.join(map(str, left)) or '-'} | "
            f"{int((~vis.all(axis=1)).sum())} | {unseen.max() if unseen.size else 0:g} |"
        )
    return "\n".join(rows)


# ----------------------------------------------------------------------------- the page


def replace_block(text: str, name: str, body: str) -> str:
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    if begin not in text or end not in text:
        raise SystemExit(f"servo_doc.py: the page has no block {name!r}")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    return head + begin + "\n" + body + "\n" + end + tail


def main() -> None:
    page, logdir = Path(sys.argv[1]), Path(sys.argv[2])
    runs, extra = _runs(Path(sys.argv[3])), _runs(Path(sys.argv[4]))
    blocks: dict[str, Callable[[], str]] = {
        "start": lambda: start_block(logdir),
        "default-box": lambda: default_box_block(logdir, extra),
        "fig7": lambda: fig7_block(logdir, runs),
        "fig8": lambda: fig8_block(logdir, runs),
        "weighting": lambda: weighting_block(runs, extra),
        "marker-leaves": lambda: marker_leaves_block(logdir, extra),
    }
    text = page.read_text()
    for name, make in blocks.items():
        text = replace_block(text, name, make())
    page.write_text(text)


if __name__ == "__main__":
    main()

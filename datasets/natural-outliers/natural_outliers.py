"""Write docs/natural-outliers.md: the outliers trackers make, and what they do downstream.

Usage: ``python datasets/natural-outliers/natural_outliers.py [--page docs/natural-outliers.md]
[--seeds 10] [--rows 60] [--memory-rows 800] [--pairs 100] [--parts 1,2,3]``.  Every number
of the page is computed here, on seeds 3000 .. 3000 + seeds - 1 (no test uses them), in
the default scene (the eye-in-hand WAM, 640 x 480 at 60 frames/s):

1. the natural outlier rates by kind for each tracker x joint speed x distractors x
   occluder (``vmj collect --source image --tracker T --joint-speed V``, ``rows`` frames a
   seed);
2. the estimators (LLS, IRLS-BW, IRLS-GM, and IRLS-GM with marker weighting, the ransac
   start, ``--model auto --k auto``) on memories with natural outliers (the template
   tracker at MEMORY_SPEED rad/s with 4 distractors) against the same memories' truth with
   injected outliers (``swap``, the paper's template confusion, one marker a row) in the
   same fraction of rows;
3. the closed loop with a live tracker (the loop sees what the tracker reports): success
   with Wilson 95 % intervals and median steps over ``pairs`` start/goal pairs per cell,
   plain and robust control, an online IRLS-GM memory.

The grid is smaller than the issue's full one (the machine it was written on is shared);
the page says so and gives its sizes.
"""

from __future__ import annotations

import argparse
import time
from itertools import product
from pathlib import Path
from typing import Any

import numpy as np

from vmj.data.outliers import corrupt_fraction, outlier_kind
from vmj.estimation.batch import run
from vmj.estimation.options import EstimateOptions
from vmj.servo.loop import servo
from vmj.servo.options import ServoOptions
from vmj.servo.stats import wilson_interval
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.labels import LABELS, label_rates
from vmj.sim.scene import Scene, default_scene

FIRST_SEED = 3000
TRACKERS = ("detect", "dot", "template", "klt")
SPEEDS = (0.05, 0.5, 1.0)
#: the closed loop's cells: trackers x distractors x control laws
LOOP_CELLS = (("detect", "template"), (0, 4), ("plain", "robust"))
KINDS = [k for k in LABELS if k != "ok"]
K = 100
#: the estimators of section 2: the paper's three, then IRLS-GM with each extension
ESTIMATORS: dict[str, EstimateOptions] = {
    "lls": EstimateOptions(methods=("lls",), ks=(K,)),
    "irls-bw": EstimateOptions(methods=("irls-bw",), ks=(K,)),
    "irls-gm": EstimateOptions(methods=("irls-gm",), ks=(K,)),
    "irls-gm, marker weighting": EstimateOptions(methods=("irls-gm",), ks=(K,), weighting="marker"),
    "irls-gm, ransac start": EstimateOptions(methods=("irls-gm",), ks=(K,), init="ransac"),
    "irls-gm, --model auto --k auto": EstimateOptions(
        methods=("irls-gm",), ks=(), k_auto=True, model="auto"
    ),
}
#: the page's sections, by number (``--parts``)
PARTS = ("1", "2", "3")
#: the memories' joint speed (rad/s): the 13 px template with 4 distractors (its jump gate,
#: its re-acquisition score and the median flow of lost markers) mistracks in 0 % and 0 % of
#: the rows at 0.55, 0.2 % and 0.2 % at 0.6, 12.9 % and 51.7 % at 0.7 (800 frames; seeds
#: 7100, 7101, not the page's): a lost marker stays lost until it comes back
MEMORY_SPEED = 0.7
#: px a frame: the bar crosses the board within the frames of a cell
OCCLUDER_SPEED = 10.0


def pct(x: float) -> str:
    return f"{100 * x:.1f}"


def rates_table(scene: Scene, seeds: list[int], rows: int) -> list[str]:
    out = [
        "| tracker | joint speed (rad/s) | distractors | occluder | "
        + " | ".join(f"{k} %" for k in KINDS)
        + " | rows with one % |",
        "|---|---|---|---|" + "---|" * (len(KINDS) + 1),
    ]
    for tracker, speed, distractors, occluder in product(TRACKERS, SPEEDS, (0, 4), ("none", "bar")):
        codes = np.concatenate(
            [
                collect(
                    scene,
                    CollectOptions(
                        n=rows,
                        seed=seed,
                        source="image",
                        tracker=tracker,
                        joint_speed=speed,
                        distractors=distractors,
                        occluder=occluder,
                        occluder_speed=OCCLUDER_SPEED,
                    ),
                )["labels"]
                for seed in seeds
            ]
        )
        r = label_rates(codes)
        out.append(
            f"| {tracker} | {speed:g} | {distractors} | {occluder} | "
            + " | ".join(pct(r[k]) for k in KINDS)
            + f" | {pct(r['rows'])} |"
        )
    return out


def estimator_errors(
    q: np.ndarray, s: np.ndarray, queries: dict[str, Any]
) -> list[tuple[float, int]]:
    """Each of :data:`ESTIMATORS` (the estimate pipeline): the median Frobenius error over the
    queries it estimated, and how many it left unestimated (a J row of a marker lost in
    every neighbour is not estimated: status ``rows_unestimated``, error NaN)."""
    errs = []
    for opts in ESTIMATORS.values():
        res = run(opts, q, s, queries["q"], queries["s"], queries["J"])
        assert res.error is not None
        missing = int(np.isnan(res.error).sum())
        med = float(np.nanmedian(res.error)) if missing < res.error.size else float("nan")
        errs.append((med, missing))
    return errs


def natural_vs_injected(scene: Scene, seeds: list[int], n: int) -> tuple[list[str], float]:
    kind = outlier_kind("swap")
    nat, inj, clean, fractions = [], [], [], []
    for seed in seeds:
        opts = CollectOptions(
            n=n, seed=seed, source="image", tracker="template", joint_speed=MEMORY_SPEED,
            distractors=4,
        )  # fmt: skip
        m = collect(scene, opts)
        queries = collect(scene, CollectOptions(n=200, seed=seed + 500, reference="exact"))
        frac = label_rates(m["labels"])["rows"]
        fractions.append(frac)
        c = corrupt_fraction(
            m["s_true"], m["visible_true"], frac, kind, np.random.default_rng(seed)
        )
        nat.append(estimator_errors(m["q"], m["s"], queries))
        inj.append(estimator_errors(m["q"], c.s, queries))
        clean.append(estimator_errors(m["q"], m["s_true"], queries))
    out = [
        "| estimator (K = 100 unless auto) | clean (truth) | natural outliers |"
        " injected swap, same rows fraction | natural / injected |",
        "|---|---|---|---|---|",
    ]
    for i, method in enumerate(ESTIMATORS):
        a, b, c0 = (np.median([e[i][0] for e in x]) for x in (nat, inj, clean))
        gone = [sum(e[i][1] for e in x) for x in (nat, inj, clean)]
        note = "" if not any(gone) else (
            f" (unestimated queries: {gone[2]} clean, {gone[0]} natural, {gone[1]} injected)"
        )  # fmt: skip
        out.append(f"| {method}{note} | {c0:.1f} | {a:.1f} | {b:.1f} | {a / b:.2f} |")
    out.append("")
    out.append(
        f"Each error is the median over the {len(seeds)} seeds of a seed's median over the "
        "200 queries the estimator estimated; a query whose neighbours all lost a marker "
        "leaves that marker's J rows unestimated (status `rows_unestimated`), and the count "
        "over the seeds is given beside the estimator."
    )
    return out, float(np.mean(fractions))


def closed_loop(scene: Scene, seeds: list[int], pairs: int) -> list[str]:
    out = [
        "| tracker | distractors | control | success % (Wilson 95 %) | median steps |",
        "|---|---|---|---|---|",
    ]
    for tracker, distractors, control in product(*LOOP_CELLS):
        ok, steps = 0, []
        for i in range(pairs):
            opts = ServoOptions(
                estimator="irls-gm", source="image", tracker=tracker, distractors=distractors,
                control=control, seed=seeds[i % len(seeds)] * 1000 + i, steps=150,
                max_step=0.005,
            )  # fmt: skip
            s = servo(scene, opts).summary
            if s["status"] == "converged":
                ok += 1
                steps.append(s["steps"])
        lo, hi = wilson_interval(ok, pairs)
        med = f"{np.median(steps):.0f}" if steps else "-"
        out.append(
            f"| {tracker} | {distractors} | {control} | {pct(ok / pairs)} "
            f"({pct(lo)} .. {pct(hi)}) | {med} |"
        )
    return out


def page(args: argparse.Namespace) -> str:
    scene = default_scene()
    seeds = list(range(FIRST_SEED, FIRST_SEED + args.seeds))
    parts = set(args.parts.split(","))
    unknown = parts - set(PARTS)
    if unknown:
        raise SystemExit(f"--parts: unknown part {sorted(unknown)[0]!r} (parts: 1, 2, 3)")
    old = _sections(args.page.read_text()) if parts != set(PARTS) else {}
    t0 = time.perf_counter()
    fresh = {
        "1": lambda: _rates_section(scene, seeds, args),
        "2": lambda: _estimators_section(scene, seeds, args),
        "3": lambda: _loop_section(scene, seeds, args),
    }
    sections = {n: fresh[n]() if n in parts else old[n] for n in PARTS}
    minutes = (time.perf_counter() - t0) / 60
    kept = [n for n in PARTS if n not in parts]
    note = (
        f" Section{'s' if len(kept) > 1 else ''} {', '.join(kept)} kept from the page's "
        "previous run (`--parts` ran the others; the code may have changed since)."
        if kept
        else ""
    )
    head = [
        "# Natural outliers: what trackers get wrong, and what it costs",
        "",
        "Written by `datasets/natural-outliers/natural_outliers.py` (do not edit by hand);"
        f" seeds {seeds[0]} .. {seeds[-1]}, which no test uses; the default scene (the "
        "eye-in-hand WAM, 640 x 480 at 60 frames/s), frames drawn by the planar renderer. "
        f"A smaller grid than the issue's full one ({minutes:.0f} minutes on a shared "
        f"machine): its sizes are given with each table.{note}",
        "",
    ]
    return "\n".join(head + [sections[n] for n in PARTS])


def _sections(text: str) -> dict[str, str]:
    """The page's sections by number (each from its ``## N.`` heading to the next)."""
    out: dict[str, str] = {}
    for chunk in text.split("\n## ")[1:]:
        out[chunk.split(".", 1)[0]] = "## " + chunk.rstrip("\n") + "\n"
    missing = [n for n in PARTS if n not in out]
    if missing:
        raise SystemExit(f"the page has no section {missing[0]} to keep: run it (--parts)")
    return out


def _rates_section(scene: Scene, seeds: list[int], args: argparse.Namespace) -> str:
    rates = rates_table(scene, seeds, args.rows)
    return "\n".join(
        [
            "## 1. Natural outlier rates by kind",
            "",
            f"Each cell: {len(seeds)} seeds x {args.rows} consecutive frames of `vmj collect "
            "--source image --tracker T --joint-speed V --distractors D --occluder O "
            f"--occluder-speed {OCCLUDER_SPEED:g}`; the "
            "rates are fractions of marker-frames (`docs/data-format.md`: lost, jumped, "
            "drifted by more than 5 px, phantom), the last column the fraction of frames with "
            "at least one.",
            "",
            *rates,
            "",
        ]
    )


def _estimators_section(scene: Scene, seeds: list[int], args: argparse.Namespace) -> str:
    estimators, fraction = natural_vs_injected(scene, seeds, args.memory_rows)
    return "\n".join(
        [
            "## 2. Estimators on natural against injected outliers",
            "",
            f"Memories of {args.memory_rows} frames along a path at {MEMORY_SPEED} rad/s with "
            f"the template tracker and 4 distractors ({pct(fraction)} % of rows with a natural "
            "outlier on average), one a seed; the same memories with their true features "
            "(`s_true_*`) and the same fraction of rows corrupted by `swap` (one marker takes "
            "its nearest neighbour's place: the paper's template confusion). Median "
            f"Frobenius error (px/rad) over 200 queries with the exact J, K = {K} (`--k auto`: "
            "the K, and with `--model auto` the local model, chosen on the memory by held-out "
            "prediction error), the median over seeds; the extensions are IRLS-GM's "
            "(`--weighting marker`, `--init ransac`).",
            "",
            *estimators,
            "",
        ]
    )


def _loop_section(scene: Scene, seeds: list[int], args: argparse.Namespace) -> str:
    loop = closed_loop(scene, seeds, args.pairs)
    return "\n".join(
        [
            "## 3. The closed loop with a live tracker",
            "",
            f"{args.pairs} start/goal pairs per cell (drawn from the run's seed), an online "
            "IRLS-GM memory from empty, at most 0.005 rad a step (0.3 rad/s at 60 frames/s), "
            "150 steps; the loop sees what the tracker reports, the goal is taught from the "
            "truth. Success: converged to 1 px.",
            "",
            *loop,
            "",
        ]
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--page", type=Path, default=Path("docs/natural-outliers.md"))
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--rows", type=int, default=60)
    ap.add_argument("--memory-rows", type=int, default=800)
    ap.add_argument("--pairs", type=int, default=100)
    ap.add_argument(
        "--parts",
        default=",".join(PARTS),
        help="The sections to compute (comma list of 1, 2, 3); the others are kept from the "
        "page as it is, and the page says so.",
    )
    args = ap.parse_args()
    args.page.write_text(page(args))


if __name__ == "__main__":
    main()

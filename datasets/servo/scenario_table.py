"""Summarise `vmj servo --json` lines (stdin) into the scenario table of docs/servo.md.

Reads one JSON summary a line (as printed by `vmj servo --json`), groups them by
(scenario, estimator, control, live outliers) and replaces the block between the
markers `<!-- scenarios:begin -->` and `<!-- scenarios:end -->` of the page named
on the command line with a Markdown table.  Written by datasets/servo/reproduce.sh.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

BEGIN, END = "<!-- scenarios:begin -->", "<!-- scenarios:end -->"


def main() -> None:
    page = Path(sys.argv[1])
    groups: dict[tuple[str, str, str, str], list[dict[str, object]]] = defaultdict(list)
    for line in sys.stdin:
        if line.strip():
            run = json.loads(line)
            key = (run["scenario"], run["estimator"], run["control"], run["label"])
            groups[key].append(run)
    rows = [
        "| scenario | live outliers | estimator | control | seeds | converged | "
        "< 2 px true error | runs past step 60 | median steps | per-seed leg steps |",
        "|---|---|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for (scenario, est, control, label), runs in groups.items():
        conv = [r for r in runs if r["status"] == "converged"]
        good = [r for r in conv if float(r["final_image_error_px"]) < 2.0]  # type: ignore[arg-type]
        past = [r for r in conv if int(r["steps"]) > 60]  # type: ignore[call-overload]
        steps = sorted(int(r["steps"]) for r in conv)  # type: ignore[call-overload]
        median = steps[len(steps) // 2] if steps else "-"
        legs = " ".join("/".join(str(x) for x in r["leg_steps"]) or "-" for r in runs)  # type: ignore[attr-defined]
        rows.append(
            f"| {scenario} | {label} | {est} | {control} | {len(runs)} | {len(conv)} | "
            f"{len(good)} | {len(past)} | {median} | {legs} |"
        )
    text = page.read_text()
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    page.write_text(head + BEGIN + "\n" + "\n".join(rows) + "\n" + END + tail)


if __name__ == "__main__":
    main()

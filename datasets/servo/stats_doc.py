"""Write docs/servo-stats.md: the default task's table, then every preset at real scale.

Usage: ``python datasets/servo/stats_doc.py --table out/servo/stats.md --scale-runs
out/scale-full -o docs/servo-stats.md``.  The first part is the Markdown table ``vmj
servo-stats --table`` wrote (the paper's default task, its heading and command line); the
second, per preset and camera, the families at real scale from the full grid of
``FULL=1 bash datasets/robots/scale.sh``, with the tables of docs/servo-scale-full.md
(computed by the same code, datasets/robots/scale_doc.py).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROBOTS = ("wam4", "panda", "iiwa", "xarm6", "ur5e")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--table", type=Path, required=True, help="vmj servo-stats --table's file")
    ap.add_argument("--scale-runs", type=Path, required=True, help="the full grid's runs")
    ap.add_argument("-o", "--output", type=Path, required=True)
    a = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).parent.parent / "robots"))
    from scale_doc import LAWS_TEXT, grid_rows, side_by_side  # the full grid's tables

    rows = grid_rows(a.scale_runs)
    trials = "/".join(map(str, sorted({r["trials"] for r in rows})))
    lines = [
        a.table.read_text().rstrip("\n"),
        "",
        "## At real scale, per preset",
        "",
        "The cells of the full grid (docs/servo-scale-full.md, written by "
        f"`FULL=1 bash datasets/robots/scale.sh`; {trials} pairs a cell, seed 0): the "
        "families `large-motion` and `reach-far` composed for each preset and camera "
        "(`--scenario FAMILY --robot R --camera C`), every estimator, clean and with 20 % "
        f"live mistracking (`live:mistracking:0.2@0`), each control law side by side "
        f"({LAWS_TEXT}).  Success with its 95 % Wilson interval and the "
        "median frames over the converged trials (every camera frame, probing frames "
        "included).",
        "",
    ]
    for robot in ROBOTS:
        if any(r["robot"] == robot for r in rows):
            lines += [f"### {robot}", "", *side_by_side(rows, robot), ""]
    a.output.write_text("\n".join(lines))


if __name__ == "__main__":
    main()

"""Assemble docs/your-robot.md from the walkthrough's outputs (see walkthrough.sh).

Arguments: STEPS_MD REPORT_MD ARM6_RESULTS OUT_MD.  The prose is here; every command,
message and number in the page comes from the files of the run.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

INTRO = """\
# Your own robot: log, import, estimate, corrupt, report

<!-- Written by datasets/your-robot/walkthrough.sh: edit that recipe, not this page. -->

vmj estimates the Jacobian of any arm with N joints seeing M image features: nothing after
`vmj collect` assumes the simulated WAM.  A robot of one's own comes in through
`vmj import`, which reads the robot's log as it was written (CSV, TSV, NumPy `.npz` or
Parquet, with the log's own column names and units) and writes a standard visual-motor
table ([data-format.md](data-format.md)); `vmj corrupt`, `vmj estimate` and `vmj report`
then treat it like a memory or query file of the simulator.

## 1. Log

Log one row per camera frame: the joint angles and the tracked image features, and, where
the tracker says so, whether each marker was seen.  For scoring, a query file also needs the
true Jacobian J = ds/dq (from a calibrated model, say); a memory does not.

| what | columns | units |
|---|---|---|
| joints | N numbers per row, in joint order | rad, or degrees with `--degrees` |
| features | M numbers per row, in the order u_0, v_0, u_1, v_1, ... | px |
| visibility (optional) | one per marker (M / 2), `1`/`0`, `true`/`false`, `yes`/`no` | |
| reference (optional) | M x N per row, row-major: J_i_j = ds_i/dq_j, j fastest | px/rad |

Other columns (a time stamp, a frame counter, text) are ignored.  The example logs in
`datasets/your-robot/` were written by `make-example.py` from vmj's camera model with
0.5 px tracking noise:

- `arm4-log.csv` (300 rows) and `arm4-queries.csv` (40 rows with the true Jacobian): the
  paper's 4-DOF WAM seeing 8 markers, joints in degrees, columns `time_s`,
  `joint_1_deg .. joint_4_deg`, `mk0_u, mk0_v, ..., mk7_v`, `mk0_ok .. mk7_ok` and, in the
  queries, `dmk0_u_dq1 .. dmk7_v_dq4`; three rows of the memory have an empty joint cell.
- `arm6-log.npz` and `arm6-queries.npz`: a 6-joint arm seeing 5 markers (N = 6, M = 10),
  arrays `t` (P,), `q` (P, 6) in rad, `features` (P, 10), `visible` (P, 5) and, in the
  queries, `J` (P, 10, 6).

## 2. Import

`vmj import LOG -o OUT --joints COLS --features COLS [--reference COLS] [--visible COLS]`.

- COLS is a comma list of column names (NPZ: array names) or globs: `joint_*`, `mk*_[uv]`.
  A glob's matches are taken in *natural order*: digit runs compare as numbers, so
  `joint_2` comes before `joint_10` and `mk1_u, mk1_v` before `mk10_u`.  Names listed one
  by one keep the order given.
- The format follows the suffix (`.csv`, `.tsv`/`.tab`, `.npz`, `.parquet`/`.pq`) or
  `--format`; `-` reads the log from stdin (`--format` needed).
- NPZ: a 1-D array (P,) is one column, a 2-D array (P, k) is k columns; a reference array
  may be (P, M, N).  All selected arrays must have P rows.
- Missing values (an empty cell, `NA`, `NaN`, `null`, `None`, an infinity) are an error
  naming the column, the row (from 0) and the file's line; `--drop-missing` drops those
  rows and says how many (the output's `sample` column keeps each row's number in the
  log).  The features of a marker flagged as not seen are not read: they may be empty and
  are written as 0, the file contract's lost feature.
- `--degrees` writes q = q_deg * pi / 180; the reference Jacobian is always px/rad.
- The provenance of the output records the log's sha256, the format, the options, the
  row counts and the mapping (`"q_0": "joint_1_deg"`, ...); `--json` prints the same
  summary on stdout.

"""

WORKFLOW = """\
## 3. Import, corrupt, estimate, report: the run

The commands of `datasets/your-robot/walkthrough.sh` and what they print (paths relative
to the run's folder):

"""

ANYNM = """\
## 4. Any N and M

The 6-joint, 10-feature NPZ example goes through the same commands; the mean and median
error `||J_hat - J_ref||_F` of its 40 queries (px/rad):

"""


def arm6_table(path: Path) -> str:
    t = pq.read_table(path).to_pydict()
    est, k, err = np.array(t["estimator"]), np.array(t["k"]), np.array(t["error"])
    lines = ["| estimator | K | queries | mean error | median error |", "|---|---|---|---|---|"]
    for e in dict.fromkeys(t["estimator"]):
        for kk in dict.fromkeys(t["k"]):
            sel = (est == e) & (k == kk)
            lines.append(
                f"| {e} | {kk} | {int(sel.sum())} | {np.mean(err[sel]):.1f} | "
                f"{np.median(err[sel]):.1f} |"
            )
    return "\n".join(lines) + "\n"


def main(steps: str, report: str, arm6: str, out: str) -> None:
    report_text = Path(report).read_text().replace("### ", "#### ", 1)
    text = (
        INTRO
        + WORKFLOW
        + Path(steps).read_text()
        + "The report (`report.md`):\n\n"
        + report_text
        + "\n"
        + ANYNM
        + arm6_table(Path(arm6))
    )
    Path(out).write_text(text)


if __name__ == "__main__":
    main(*sys.argv[1:5])

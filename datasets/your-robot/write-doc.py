"""Assemble docs/your-robot.md from the walkthrough's outputs (see walkthrough.sh).

Arguments: STEPS_MD REPORT_MD ARM6_RESULTS OUT_MD BAG_STEPS_MD BAG_RESULTS TABLES_RESULTS
NO_LATENCY_RESULTS.  The control-loop example is control-loop.py of this folder, run here.
The prose is here; every command, message and number in the page comes from the run.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

HERE = Path(__file__).resolve().parent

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
- A missing feature (an empty cell, `NA`, `NaN`, `null`, `None`, an infinity in a u or v
  column of a feature pair) is a lost marker: the marker is written not visible, its
  features 0 (the file contract's lost feature), and the row is kept, as the robust
  estimators expect; the message counts them.  Any other missing value (a joint, a
  visibility or reference cell) is an error naming the column, the row (from 0) and the
  file's line; `--drop-missing` drops those rows and says how many (the output's `sample`
  column keeps each row's number in the log).  The features of a marker flagged as not
  seen are not read: they may be empty.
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


BAGS = """\
## 5. A recording with two streams: ROS bags, or two tables with times

A real setup records the joints and the image features on separate streams, at their own
rates and clocks, and the camera shows the arm some milliseconds before its frame arrives.
`vmj import` pairs them itself:

- a ROS bag (ROS 1 `.bag`, a ROS 2 bag folder with sqlite3 or MCAP storage, or a `.mcap`
  file; read with the `rosbags` library, `pip install 'vmj[ros]'`, no ROS installation):
  `vmj import BAG -o OUT --joints-topic TOPIC --joints NAMES --features-topic TOPIC`.
  The joints topic is `sensor_msgs/JointState`: `--joints` picks joints by *name* (globs
  in natural order) in every message, whatever the driver's order, and leaves the others
  (a gripper) out.  The features topic is `std_msgs/Float64MultiArray` (or
  `Float32MultiArray`) of `u0, v0, u1, v1, ...`, or `geometry_msgs/PoseArray` /
  `PolygonStamped` (x, y of each pose / point); `--visible-topic` may add a `*MultiArray`
  of one value a marker, one message a frame.  A message's time is its header stamp
  when the type has one and every stamp of the topic is set, else the bag's receive time.
- two tables (CSV, TSV or Parquet): `--joints-file J --features-file F` with `--joints`
  and `--features` (and `--visible`) picked from each, and a time column (s) in both
  (`--time-column`, default `time`).

Which clock times each message, and the latency to give (the one-line report and `--json`
say which clock each topic used and the latency applied):

| message type | time | unit | `--latency` |
|---|---|---|---|
| `sensor_msgs/JointState` | header stamps, else receipt | rad (REP 103; no `--degrees`) | - |
| `std_msgs/Float64MultiArray`, `Float32MultiArray` | receipt (no header) | px | the delay, >= 0 |
| `geometry_msgs/PoseArray`, `PolygonStamped` | header stamps: capture time | px | 0 |
| `--visible-topic` (`*MultiArray`) | paired in order with the features | 0 / non-zero | - |
| two tables | the `--time-column` of each | rad, or `--degrees` | the delay, >= 0 |

(Header stamps are used when every message of the topic has one.)  A latency on a
header-stamped features topic is refused: it would be subtracted from the capture time
twice.  A negative `--latency` is refused: a frame shows the arm as it was before its
time, never after.

Then, for both: each frame's time is its stamp minus `--latency SECONDS`; the joints are
interpolated linearly to that time between the joint samples on either side; a frame
without a joint sample within `--max-gap SECONDS` (default 0.1) on *both* sides (before
the first sample, after the last, in a hole of the joint stream) is dropped and counted;
a NaN feature is a lost marker (not visible, 0), its frame kept.  The output has the
frame time `t`, the frame's index in its stream `sample`, and `visible_*` columns.  A
missing topic, a topic of the wrong message type, an unknown joint name, an empty topic
or a file that is not a bag is one `vmj: error:` line and no output.

The recording of this page is simulated by `datasets/your-robot/record-bag.py`: the WAM
moving briskly for 40 s, `/joint_states` at 100 Hz in the driver's joint order with a
gripper joint, `/markers` at ~30 Hz (capture times jittered by up to 3 ms), received 12 ms
after the image was taken, 0.3 px noise, 3 % of the markers lost (NaN); it writes the bag
(`recording/`), the same streams as `joints.csv` and `features.csv` (times in s, an empty
cell for a lost marker), and 40 poses of the run with their true Jacobian
(`rec-queries.parquet`):


"""

BAG_TABLE = """\
The Jacobians from each memory at the 40 poses (mean and median `||J_hat - J_ref||_F`,
px/rad; this one recording, a single seed).  LLS takes the lost markers' zeros for data;
IRLS-GM with marker weighting leaves them out, and its error shows what the latency does
to the pairing:

"""

LOOP = """\
## 6. In your own control loop

`vmj.ServoController` is `vmj servo`'s controller for a loop of one's own: each
`ctl.step(q, s)` records the pair in its online memory, estimates the Jacobian (with `k`
capped to the memory as it grows), and returns the joint increment of the same control
law as `vmj servo` (eq. 4, the per-step clamp `max_step`, the joint limits, the robust
marker weights of `control="robust"`, the divergence test; `vmj servo` runs on the same
code).  A NaN in `s` is a lost marker.  From an empty memory it first makes 2N small
exploratory moves (`probe_step` along each joint, there and back); `ctl.status` is
`exploring`, `running`, `converged` (held while the error stays within `reengage_px`),
`diverged`, `lost` (too few goal markers seen), `stalled` or `at_limit`, and
`ctl.status.reason` says why.  `dt`, `output="velocity"`, `max_velocity`,
`max_acceleration`, `adaptive_gain`, `set_goal`, `history()` and `save_memory` are in
[docs/servo.md](servo.md#in-your-own-loop-vmjservocontroller).  Here the simulator
stands in for the arm and its tracker:

"""


def run_loop(code: str) -> str:
    """The output of the control-loop example (run here, so the page shows what it prints)."""
    import contextlib
    import io as text_io

    buf = text_io.StringIO()
    with contextlib.redirect_stdout(buf):
        exec(compile(code, "your-robot-loop", "exec"), {"__name__": "__loop__"})
    return buf.getvalue()


def bag_table(paths: dict[str, Path]) -> str:
    lines = [
        "| memory | estimator | K | queries | mean error | median error |",
        "|---|---|---|---|---|---|",
    ]
    for name, path in paths.items():
        lines += [f"| {name} {row}" for row in _error_rows(path)]
    return "\n".join(lines) + "\n"


def arm6_table(path: Path) -> str:
    lines = ["| estimator | K | queries | mean error | median error |", "|---|---|---|---|---|"]
    lines += _error_rows(path)
    return "\n".join(lines) + "\n"


def _error_rows(path: Path) -> list[str]:
    """``| estimator | K | queries | mean | median |`` of a results file, per estimator and K
    (in file order)."""
    t = pq.read_table(path).to_pydict()
    est, k, err = np.array(t["estimator"]), np.array(t["k"]), np.array(t["error"])
    rows = []
    for e in dict.fromkeys(t["estimator"]):
        for kk in dict.fromkeys(t["k"]):
            sel = (est == e) & (k == kk)
            rows.append(
                f"| {e} | {kk} | {int(sel.sum())} | {np.mean(err[sel]):.1f} | "
                f"{np.median(err[sel]):.1f} |"
            )
    return rows


def main(
    steps: str,
    report: str,
    arm6: str,
    out: str,
    bag_steps: str,
    bag: str,
    tables: str,
    no_latency: str,
) -> None:
    report_text = Path(report).read_text().replace("### ", "#### ", 1)
    code = (HERE / "control-loop.py").read_text()
    memories = {
        "`bag.parquet`": Path(bag),
        "`tables.parquet`": Path(tables),
        "`bag-no-latency.parquet`": Path(no_latency),
    }
    text = (
        INTRO
        + WORKFLOW
        + Path(steps).read_text()
        + "The report (`report.md`):\n\n"
        + report_text
        + "\n"
        + ANYNM
        + arm6_table(Path(arm6))
        + "\n"
        + BAGS
        + Path(bag_steps).read_text()
        + BAG_TABLE
        + bag_table(memories)
        + "\n"
        + LOOP
        + f"```python\n{code}```\n\nprints\n\n```\n{run_loop(code)}```\n"
    )
    Path(out).write_text(text)


if __name__ == "__main__":
    main(*sys.argv[1:9])

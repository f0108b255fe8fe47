"""Record a simulated arm as a real setup would: a ROS 2 bag, and the same as two tables.

The 4-DOF WAM moves briskly through random waypoints of its babbling region (a cubic
spline) for 40 s.  The driver publishes ``sensor_msgs/JointState`` on ``/joint_states``
at 100 Hz, its joints in its own order (``wam_j2, wam_j1, gripper_finger, wam_j4,
wam_j3``: a gripper joint too); the tracker publishes ``std_msgs/Float64MultiArray`` of the
8 markers' ``u, v`` on ``/markers`` at ~30 Hz (capture times jittered by up to 3 ms), each
message received 12 ms after its image was taken, 0.3 px tracking noise, NaN for a lost
marker (3 % at random).  Written with rosbags' writer (no ROS installation):

- ``OUT/recording``: the ROS 2 bag (sqlite3 storage);
- ``OUT/joints.csv`` (``time, wam_j2, ...``) and ``OUT/features.csv`` (``time, m0_u, m0_v,
  ...``, empty for NaN): the same streams as plain tables, the times in seconds;
- ``OUT/rec-queries.parquet``: 40 poses of the run with their true Jacobian, to score.

Run from the repository root: ``python datasets/your-robot/record-bag.py OUT``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_typestore
from scipy.interpolate import CubicSpline

from vmj.data import io
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.scene import default_scene

SECONDS, JOINT_HZ, CAMERA_HZ = 40.0, 100.0, 30.0
JITTER_S, LATENCY_S, LOST, NOISE_PX = 0.003, 0.012, 0.03, 0.3
DRIVER = ["wam_j2", "wam_j1", "gripper_finger", "wam_j4", "wam_j3"]
JOINTS = ["wam_j1", "wam_j2", "wam_j3", "wam_j4"]
T0 = 1_700_000_000.0  # the recording's start (epoch s)


def main(out: Path) -> None:
    scene = default_scene()
    rng = np.random.default_rng(2010)
    lo, hi = scene.region
    way_t = np.arange(int(SECONDS / 0.5) + 3) * 0.5 - 0.5
    spline = CubicSpline(way_t, rng.uniform(lo, hi, size=(way_t.size, lo.size)), axis=0)
    t_joint = np.arange(0.0, SECONDS, 1.0 / JOINT_HZ)
    q = spline(t_joint)
    cols = [q[:, JOINTS.index(n)] if n in JOINTS else 0.01 * np.sin(t_joint) for n in DRIVER]
    q_driver = np.column_stack(cols)
    n = int(SECONDS * CAMERA_HZ) - 2
    t_capture = 0.05 + np.arange(n) / CAMERA_HZ + rng.uniform(-JITTER_S, JITTER_S, n)
    s, vis = geometric_features(scene, spline(t_capture))
    s = s + rng.normal(0.0, NOISE_PX, s.shape)
    s[np.repeat(~vis | (rng.random(vis.shape) < LOST), 2, axis=1)] = np.nan
    t_receive = t_capture + LATENCY_S
    out.mkdir(parents=True, exist_ok=True)
    write_bag(out / "recording", T0 + t_joint, q_driver, T0 + t_receive, s)
    write_csv(out / "joints.csv", ["time", *DRIVER], T0 + t_joint, q_driver)
    names = [f"m{i}_{c}" for i in range(s.shape[1] // 2) for c in "uv"]
    write_csv(out / "features.csv", ["time", *names], T0 + t_receive, s)
    t_query = np.sort(rng.uniform(1.0, SECONDS - 1.0, 40))
    q_query = spline(t_query)
    s_query, vis_query = geometric_features(scene, q_query)
    table = io.visual_motor_columns(
        q_query, s_query, visible=vis_query, J=exact_jacobian(scene, q_query)
    )
    io.write_table(out / "rec-queries.parquet", table, io.provenance({"step": "record-bag"}))


def write_csv(path: Path, header: list[str], t: np.ndarray, values: np.ndarray) -> None:
    lines = [",".join(header)]
    for ti, row in zip(t, values, strict=True):
        cells = ["" if np.isnan(x) else f"{x:.6f}" for x in row]
        lines.append(",".join([f"{ti:.6f}", *cells]))
    path.write_text("\n".join(lines) + "\n")


def write_bag(
    path: Path, t_joint: np.ndarray, q: np.ndarray, t_frame: np.ndarray, s: np.ndarray
) -> None:
    store = get_typestore(Stores.ROS2_HUMBLE)
    T = store.types
    JointState, Header, Time = (
        T["sensor_msgs/msg/JointState"],
        T["std_msgs/msg/Header"],
        T["builtin_interfaces/msg/Time"],
    )
    Array64, Layout = T["std_msgs/msg/Float64MultiArray"], T["std_msgs/msg/MultiArrayLayout"]
    events = []
    for ti, row in zip(t_joint, q, strict=True):
        ns = round(ti * 1e9)
        stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        msg = JointState(
            header=Header(stamp=stamp, frame_id=""),
            name=list(DRIVER),
            position=row.copy(),
            velocity=np.zeros(0),
            effort=np.zeros(0),
        )
        events.append((ns + 2_000_000, 0, store.serialize_cdr(msg, JointState.__msgtype__)))
    for ti, row in zip(t_frame, s, strict=True):
        msg = Array64(layout=Layout(dim=[], data_offset=0), data=row.copy())
        events.append((round(ti * 1e9), 1, store.serialize_cdr(msg, Array64.__msgtype__)))
    events.sort(key=lambda e: (e[0], e[1]))
    if path.exists():
        for f in path.iterdir():
            f.unlink()
        path.rmdir()
    with Writer(path, version=9) as w:
        conns = [
            w.add_connection("/joint_states", JointState.__msgtype__, typestore=store),
            w.add_connection("/markers", Array64.__msgtype__, typestore=store),
        ]
        for ns, c, raw in events:
            w.write(conns[c], ns, raw)


if __name__ == "__main__":
    main(Path(sys.argv[1]))

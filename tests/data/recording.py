"""A simulated arm recording written as ROS bags (ROS 1, ROS 2 sqlite3, ROS 2 MCAP).

The arm moves briskly through random waypoints of the babbling region (a cubic spline);
the driver publishes ``sensor_msgs/JointState`` at 100 Hz with its joints in its own order
and a gripper joint; the tracker publishes ``std_msgs/Float64MultiArray`` of the markers'
``u, v`` at ~30 Hz (capture times jittered), received ``latency`` after the image was
taken, NaN for a marker lost (``lost`` of them at random, and those out of view).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from vmj._types import Array
from vmj.sim.features import geometric_features
from vmj.sim.scene import Scene

#: the driver's joint order: kinematic joints 2, 1, 4, 3 and a gripper
DRIVER_NAMES = ["wam_j2", "wam_j1", "gripper_finger", "wam_j4", "wam_j3"]
JOINTS = ["wam_j1", "wam_j2", "wam_j3", "wam_j4"]
T0 = 1_700_000_000.0  # the recording starts at this epoch time (s)


@dataclass(frozen=True)
class Recording:
    """Both streams and the truth: the joints at each frame's capture time."""

    t_joint: Array  # (J,) header stamps (s)
    q_driver: Array  # (J, 5) positions in DRIVER_NAMES order
    t_capture: Array  # (F,) when each image was taken
    t_receive: Array  # (F,) when each feature message was received (capture + latency)
    s: Array  # (F, M) features, NaN lost
    q_true: Array  # (F, N) joints at the capture times (the ideal pairing)
    spline: CubicSpline


def simulate(
    scene: Scene,
    seconds: float = 40.0,
    seed: int = 0,
    *,
    joint_hz: float = 100.0,
    camera_hz: float = 30.0,
    jitter_s: float = 0.003,
    latency: float = 0.012,
    lost: float = 0.03,
    noise_px: float = 0.3,
    waypoint_s: float = 0.5,
) -> Recording:
    rng = np.random.default_rng(seed)
    lo, hi = scene.region
    n_way = int(seconds / waypoint_s) + 3
    way_t = np.arange(n_way) * waypoint_s - waypoint_s
    way_q = rng.uniform(lo, hi, size=(n_way, lo.size))
    spline = CubicSpline(way_t, way_q, axis=0)
    t_joint = np.arange(0.0, seconds, 1.0 / joint_hz)
    q = spline(t_joint)
    gripper = 0.01 * np.sin(t_joint)
    order = [JOINTS.index(n) if n in JOINTS else -1 for n in DRIVER_NAMES]
    q_driver = np.column_stack([q[:, i] if i >= 0 else gripper for i in order])
    n_frames = int(seconds * camera_hz) - 2
    t_capture = 0.05 + np.arange(n_frames) / camera_hz + rng.uniform(-jitter_s, jitter_s, n_frames)
    q_true = spline(t_capture)
    s, vis = geometric_features(scene, q_true)
    s = s + rng.normal(0.0, noise_px, s.shape)
    gone = ~vis | (rng.random(vis.shape) < lost)
    s[np.repeat(gone, 2, axis=1)] = np.nan
    return Recording(
        t_joint=T0 + t_joint,
        q_driver=q_driver,
        t_capture=T0 + t_capture,
        t_receive=T0 + t_capture + latency,
        s=s,
        q_true=q_true,
        spline=spline,
    )


def _ns(t: float) -> int:
    return round(t * 1e9)


def write_bag(path: Path, rec: Recording, kind: str = "ros2") -> Path:
    """Write ``rec`` as a bag: ``kind`` is ``ros1`` (``path`` a ``.bag``), ``ros2`` or ``mcap``
    (``path`` a folder)."""
    from rosbags.typesys import Stores, get_typestore

    if kind == "ros1":
        from rosbags.rosbag1 import Writer as Writer1

        store = get_typestore(Stores.ROS1_NOETIC)
        writer1 = Writer1(path)
        with writer1:
            _write(writer1, store, rec, ros1=True)
        return path
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
    writer = Writer(path, version=9, storage_plugin=plugin)
    with writer:
        _write(writer, store, rec, ros1=False)
    return path


def _write(writer: object, store: object, rec: Recording, *, ros1: bool) -> None:
    w = writer
    types = store.types  # type: ignore[attr-defined]
    JointState, Header = types["sensor_msgs/msg/JointState"], types["std_msgs/msg/Header"]
    Time = types["builtin_interfaces/msg/Time"]
    Array64 = types["std_msgs/msg/Float64MultiArray"]
    Layout = types["std_msgs/msg/MultiArrayLayout"]
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr  # type: ignore[attr-defined]
    cj = w.add_connection("/joint_states", JointState.__msgtype__, typestore=store)  # type: ignore[attr-defined]
    cf = w.add_connection("/markers", Array64.__msgtype__, typestore=store)  # type: ignore[attr-defined]
    events: list[tuple[int, object, bytes]] = []
    for i, t in enumerate(rec.t_joint):
        ns = _ns(float(t))
        header = (
            Header(seq=i, stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")
            if ros1
            else Header(stamp=Time(sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")
        )
        msg = JointState(
            header=header,
            name=list(DRIVER_NAMES),
            position=rec.q_driver[i].copy(),
            velocity=np.zeros(0),
            effort=np.zeros(0),
        )
        events.append((ns + 2_000_000, cj, ser(msg, JointState.__msgtype__)))  # received 2 ms later
    for i, t in enumerate(rec.t_receive):
        msg = Array64(layout=Layout(dim=[], data_offset=0), data=rec.s[i].copy())
        events.append((_ns(float(t)), cf, ser(msg, Array64.__msgtype__)))
    events.sort(key=lambda e: e[0])
    for ns, conn, raw in events:
        w.write(conn, ns, raw)  # type: ignore[attr-defined]


def write_small_bag(
    path: Path, t_joint: Array, q: Array, t_frame: Array, s: Array, names: list[str]
) -> Path:
    """A ROS 2 bag of the given streams as they are (NaN, inf, empty rows and all):
    ``/joint_states`` (``names``, positions ``q`` at ``t_joint``) and ``/markers`` (rows of
    ``s`` at ``t_frame``), received at those times (no header stamps)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    types = store.types
    JointState, Header = types["sensor_msgs/msg/JointState"], types["std_msgs/msg/Header"]
    Time = types["builtin_interfaces/msg/Time"]
    Array64 = types["std_msgs/msg/Float64MultiArray"]
    Layout = types["std_msgs/msg/MultiArrayLayout"]
    with Writer(path, version=9) as w:
        cj = w.add_connection("/joint_states", JointState.__msgtype__, typestore=store)
        cf = w.add_connection("/markers", Array64.__msgtype__, typestore=store)
        events: list[tuple[int, Any, Any]] = []
        for t, row in zip(t_joint, q, strict=True):
            msg = JointState(
                header=Header(stamp=Time(sec=0, nanosec=0), frame_id=""),
                name=list(names),
                position=np.asarray(row, dtype=np.float64),
                velocity=np.zeros(0),
                effort=np.zeros(0),
            )
            events.append((_ns(float(t)), cj, store.serialize_cdr(msg, JointState.__msgtype__)))
        for t, row in zip(t_frame, s, strict=True):
            msg = Array64(
                layout=Layout(dim=[], data_offset=0), data=np.asarray(row, dtype=np.float64)
            )
            events.append((_ns(float(t)), cf, store.serialize_cdr(msg, Array64.__msgtype__)))
        events.sort(key=lambda e: e[0])
        for ns, conn, raw in events:
            w.write(conn, ns, raw)
    return path

"""``vmj import`` of a recording with two streams: a ROS bag, or a joints and a features table.

The joints and the features of a real arm come at their own times.  :func:`import_bag`
reads them from a bag (:mod:`vmj.data.bag`), :func:`import_tables` from two tables
(CSV, TSV, Parquet: a time column in seconds each, the other columns picked by name or
glob as in :mod:`vmj.data.importer`); both pair them with :func:`vmj.data.align.align`
(joints interpolated to each frame's time minus the latency, frames without joint
samples within ``max_gap`` on both sides dropped and counted, NaN features lost
markers) and return the columns of a standard visual-motor table (``t`` the frame time
used, ``sample`` the frame's index in its stream, ``q_*``, ``s_*``, ``visible_*``) with
the provenance step.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray
from vmj.data import io
from vmj.data._logs import read_log
from vmj.data.align import ALIGN_CONSTRAINTS, DEFAULT_MAX_GAP, Aligned, align
from vmj.data.importer import IMPORT_CONSTRAINTS, select
from vmj.errors import ParameterError, VmjError
from vmj.params import validate

__all__ = ["DEFAULT_TIME_COLUMN", "import_bag", "import_tables"]

#: the time column of each table when none is named
DEFAULT_TIME_COLUMN = "time"


def _bag_latency(latency: float, st: Any, topic: str, where: str) -> None:
    """The latency applies to frames timed by their receipt; the header stamp of a feature
    message (PoseArray, PolygonStamped) is already the capture time."""
    if st.time_source["features"] == "header" and latency != 0:
        kind = st.message_types.get("features", "the features")
        raise VmjError(
            f"{where}: latency {latency:g} s: topic {topic!r} ({kind}) is header-stamped, and "
            "its stamps are the capture times; no latency applies (give latency 0)"
        )


def _check(latency: float, max_gap: float, degrees: bool) -> None:
    validate({"latency": latency, "max_gap": max_gap}, ALIGN_CONSTRAINTS)  # before reading
    validate({"degrees": degrees}, IMPORT_CONSTRAINTS, strict=False)


def _columns(a: Aligned, degrees: bool, where: str) -> dict[str, np.ndarray]:
    if a.q.shape[0] == 0:
        raise VmjError(
            f"{where}: no frame has joint samples close on both sides ({a.dropped} frames "
            "dropped): check the topics' times, latency and max_gap"
        )
    if not a.visible.any():  # collect refuses such a memory too
        raise VmjError(
            f"{where}: no marker is seen in any of the {a.q.shape[0]} frames (every feature "
            "is NaN or not visible): check the features topic or columns"
        )
    q = a.q * (math.pi / 180.0) if degrees else a.q
    return io.visual_motor_columns(q, a.s, visible=a.visible, sample=a.frame, t=a.time)


@contextmanager
def _naming(where: str) -> Iterator[None]:
    """An error of the pairing names the recording it came from."""
    try:
        yield
    except VmjError as exc:
        raise VmjError(f"{where}: {exc}") from None


def _summary(a: Aligned, n_frames: int, n_joint: int) -> dict[str, Any]:
    return {
        "frames_read": int(n_frames),
        "joint_samples": int(n_joint),
        "rows_read": int(n_frames),
        "rows_dropped": int(a.dropped),
        "rows": int(a.q.shape[0]),
        "markers_lost": int(np.count_nonzero(~a.visible)),
        "units": {"q": "rad", "s": "px", "t": "s"},
    }


def import_bag(
    path: str | os.PathLike[str],
    joints_topic: str,
    joints: Sequence[str],
    features_topic: str,
    visible_topic: str | None = None,
    *,
    latency: float = 0.0,
    max_gap: float = DEFAULT_MAX_GAP,
    degrees: bool = False,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The standard table of a ROS bag's joints and features topics, and the step."""
    from vmj.data.bag import bag_hash, read_bag

    _check(latency, max_gap, degrees)
    if degrees:
        raise VmjError(
            "degrees: sensor_msgs/JointState positions are in radians (ROS REP 103); "
            "degrees is for tables"
        )
    if not joints:
        raise ParameterError("joints", list(joints), "a non-empty list of joint names or globs")
    st = read_bag(path, joints_topic, joints, features_topic, visible_topic)
    where = os.fspath(path)
    _bag_latency(latency, st, features_topic, where)
    with _naming(where):
        a = align(st.t_joint, st.q, st.t_frame, st.s, st.visible, latency=latency, max_gap=max_gap)
    cols = _columns(a, degrees, where)
    step = {
        "step": "import",
        "format": "rosbag",
        "topics": {
            "joints": joints_topic,
            "features": features_topic,
            **({"visible": visible_topic} if visible_topic else {}),
        },
        "message_types": st.message_types,
        "time_source": st.time_source,
        "latency": float(latency),
        "latency_applied": float(latency),
        "max_gap": float(max_gap),
        "degrees": degrees,
        **_summary(a, st.t_frame.size, st.t_joint.size),
        "joint_names": st.joint_names,
        "inputs": {"input": {"path": os.fspath(path), "hash": bag_hash(path)}},
    }
    return cols, step


def _table_block(
    path: str | os.PathLike[str], items: Sequence[str], role: str, fmt: str | None
) -> tuple[Any, Array, list[str]]:
    log = read_log(path, fmt)
    block = select(log, items, role, boolean=role == "visible")
    return log, block.values, block.labels


def _finite(log: Any, values: Array, labels: list[str], role: str) -> None:
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = (int(x[0]) for x in np.nonzero(bad))
        raise VmjError(
            f"{log.path}: column {labels[col]!r} ({role}), row {row} has a missing or "
            "non-finite value"
        )


def import_tables(
    joints_file: str | os.PathLike[str],
    features_file: str | os.PathLike[str],
    joints: Sequence[str],
    features: Sequence[str],
    visible: Sequence[str] | None = None,
    *,
    time_column: str = DEFAULT_TIME_COLUMN,
    latency: float = 0.0,
    max_gap: float = DEFAULT_MAX_GAP,
    degrees: bool = False,
    format: str | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The standard table of a joints table and a features table, each with a time column.

    ``joints`` are picked from ``joints_file``, ``features`` (and ``visible``, one column
    a marker) from ``features_file``; ``time_column`` names the time (s) in both.
    ``format`` applies to both files (default: each from its suffix).
    """
    _check(latency, max_gap, degrees)
    validate({"format": format}, IMPORT_CONSTRAINTS, strict=False)
    for role, items in (("joints", joints), ("features", features)):
        if not items:
            raise ParameterError(role, list(items), "a non-empty list of column names or globs")
    jlog, q, q_labels = _table_block(joints_file, joints, "joints", format)
    _, t_joint, t_labels = _table_block(joints_file, [time_column], "time", format)
    _finite(jlog, t_joint, t_labels, "time")
    _finite(jlog, q, q_labels, "joints")
    flog = read_log(features_file, format)
    s_block = select(flog, features, "features")
    t_frame = select(flog, [time_column], "time")
    _finite(flog, t_frame.values, t_frame.labels, "time")
    vis: BoolArray | None = None
    if visible:
        v = select(flog, visible, "visible", boolean=True)
        vis = np.asarray(np.isfinite(v.values) & (v.values != 0), dtype=np.bool_)
    if s_block.values.shape[0] == 0 or q.shape[0] == 0:
        empty = flog.path if s_block.values.shape[0] == 0 else jlog.path
        raise VmjError(f"{empty}: has no rows")
    with _naming(f"{jlog.path} and {flog.path}"):
        a = align(
            t_joint[:, 0],
            q,
            t_frame.values[:, 0],
            s_block.values,
            vis,
            latency=latency,
            max_gap=max_gap,
        )
    cols = _columns(a, degrees, os.fspath(features_file))
    mapping = dict(zip(io.q_columns(len(q_labels)), q_labels, strict=True))
    mapping.update(zip(io.s_columns(len(s_block.labels)), s_block.labels, strict=True))
    step = {
        "step": "import",
        "format": f"{jlog.format}+{flog.format}",
        "time_column": time_column,
        "time_source": {"joints": f"column {time_column}", "features": f"column {time_column}"},
        "latency": float(latency),
        "latency_applied": float(latency),
        "max_gap": float(max_gap),
        "degrees": degrees,
        **_summary(a, t_frame.values.shape[0], q.shape[0]),
        "joint_names": q_labels,
        "mapping": mapping,
        "inputs": {
            "joints_file": {"path": jlog.path, "hash": jlog.hash},
            "features_file": {"path": flog.path, "hash": flog.hash},
        },
    }
    return cols, step

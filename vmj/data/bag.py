"""ROS bags read through ``rosbags`` (the ``ros`` extra; no ROS installation needed).

:func:`read_bag` opens a ROS 1 ``.bag``, a ROS 2 bag folder (sqlite3 or MCAP storage)
or a ROS 2 ``.mcap`` file with ``rosbags.highlevel.AnyReader`` and returns the two
streams :func:`vmj.data.align.align` pairs, as arrays:

- the joints topic, ``sensor_msgs/msg/JointState``: the selected joints picked by *name*
  in each message (a driver may publish them in any order, with other joints such as a
  gripper's), ``position`` in rad;
- the features topic: ``std_msgs/msg/Float64MultiArray`` (or ``Float32MultiArray``) of
  ``u0, v0, u1, v1, ...`` (px; NaN for a lost marker), ``geometry_msgs/msg/PoseArray``
  (one pose a marker, ``position.x, position.y`` = ``u, v``) or
  ``geometry_msgs/msg/PolygonStamped`` (one point a marker, ``x, y``);
- optionally a visibility topic (``std_msgs/msg/*MultiArray``, one value a marker,
  non-zero = seen), one message per feature message, in the same order.

A message's time is its header stamp when the message type has a header and every
message of the topic has a non-zero stamp, else the bag's receive time (``time_source``
records which).  Errors are one-line :class:`~vmj.errors.VmjError`: a missing topic, a
wrong message type, an unknown joint name, an empty topic, a file that is not a bag.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray
from vmj.data.importer import pick_names
from vmj.errors import VmjError

__all__ = [
    "BAG_SUFFIXES",
    "FEATURE_TYPES",
    "JOINT_TYPE",
    "Streams",
    "bag_hash",
    "is_bag",
    "read_bag",
]

JOINT_TYPE = "sensor_msgs/msg/JointState"
#: feature message types and how one becomes a row of features
FEATURE_TYPES = (
    "std_msgs/msg/Float64MultiArray",
    "std_msgs/msg/Float32MultiArray",
    "geometry_msgs/msg/PoseArray",
    "geometry_msgs/msg/PolygonStamped",
)
_VISIBLE_TYPES = tuple(
    f"std_msgs/msg/{k}MultiArray"
    for k in ("Float64", "Float32", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Bool")
)
#: suffixes of a bag file (a folder with ``metadata.yaml`` is a ROS 2 bag too)
BAG_SUFFIXES = (".bag", ".mcap")
_NS = 1e-9


def is_bag(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` names a bag: a ``.bag``/``.mcap`` file or a ROS 2 bag folder."""
    p = Path(path)
    return p.suffix.lower() in BAG_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").exists())


def bag_hash(path: str | os.PathLike[str]) -> str:
    """``sha256:<hex>`` of a bag's bytes (a folder: its files' names and bytes, sorted)."""
    p = Path(path)
    files = sorted(f for f in p.rglob("*") if f.is_file()) if p.is_dir() else [p]
    h = hashlib.sha256()
    for f in files:
        if p.is_dir():
            h.update(f.relative_to(p).as_posix().encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return "sha256:" + h.hexdigest()


@dataclass(frozen=True)
class Streams:
    """The two streams of a recording: joint samples and feature frames.

    ``t_joint`` ``(J,)`` s, ``q`` ``(J, N)`` rad, ``t_frame`` ``(F,)`` s, ``s`` ``(F, M)`` px
    (NaN lost), ``visible`` ``(F, M // 2)`` or None; ``joint_names`` in the order of ``q``;
    ``time_source`` per stream: ``"header"`` or ``"receive"``.
    """

    t_joint: Array
    q: Array
    t_frame: Array
    s: Array
    visible: BoolArray | None
    joint_names: list[str]
    time_source: dict[str, str]
    message_types: dict[str, str]


def select_names(available: Sequence[str], items: Sequence[str], where: str) -> list[str]:
    """The joint names ``items`` pick among ``available`` (globs in natural order), in order."""
    listing = "it has " + (", ".join(available) or "no joints")
    return pick_names(available, items, where, "joint", listing)


def _stamp(msg: Any) -> int | None:
    header = getattr(msg, "header", None)
    if header is None:
        return None
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _times(received: list[int], stamps: list[int | None]) -> tuple[Array, str]:
    if stamps and all(s is not None and s > 0 for s in stamps):
        return np.asarray(stamps, dtype=np.float64) * _NS, "header"
    return np.asarray(received, dtype=np.float64) * _NS, "receive"


def _feature_row(msg: Any, msgtype: str) -> Array:
    if msgtype.endswith("MultiArray"):
        return np.asarray(msg.data, dtype=np.float64)
    if msgtype == "geometry_msgs/msg/PoseArray":
        return np.array([c for p in msg.poses for c in (p.position.x, p.position.y)], dtype=float)
    return np.array([c for p in msg.polygon.points for c in (p.x, p.y)], dtype=np.float64)


class _Bag:
    """An open AnyReader and its connections by topic."""

    def __init__(self, reader: Any, path: str) -> None:
        self.reader = reader
        self.path = path
        self.topics: dict[str, list[Any]] = {}
        for c in reader.connections:
            self.topics.setdefault(c.topic, []).append(c)

    def connections(self, topic: str, allowed: Sequence[str], option: str) -> list[Any]:
        if topic not in self.topics:
            known = ", ".join(sorted(self.topics)) or "none"
            raise VmjError(f"{self.path}: no topic {topic!r} for {option} (its topics: {known})")
        conns = self.topics[topic]
        for c in conns:
            if c.msgtype not in allowed:
                raise VmjError(
                    f"{self.path}: topic {topic!r} carries {c.msgtype}, expected "
                    f"{' or '.join(allowed)}"
                )
        return conns

    def messages(self, topic: str, conns: list[Any]) -> Iterator[tuple[int, Any, str]]:
        n = 0
        for conn, t, raw in self.reader.messages(connections=conns):
            n += 1
            try:
                msg = self.reader.deserialize(raw, conn.msgtype)
            except Exception as exc:  # rosbags raises its own errors for broken bytes
                raise VmjError(
                    f"{self.path}: a message on {topic!r} cannot be read ({exc})"
                ) from None
            yield int(t), msg, conn.msgtype
        if n == 0:
            raise VmjError(f"{self.path}: topic {topic!r} has no messages")


def _joints(bag: _Bag, topic: str, items: Sequence[str]) -> tuple[Array, Array, list[str], str]:
    conns = bag.connections(topic, (JOINT_TYPE,), "joints_topic")
    received: list[int] = []
    stamps: list[int | None] = []
    rows: list[Array] = []
    names: list[str] | None = None
    index: dict[tuple[str, ...], np.ndarray] = {}
    for i, (t, msg, _) in enumerate(bag.messages(topic, conns)):
        key = tuple(str(n) for n in msg.name)
        if names is None:
            names = select_names(key, items, f"{bag.path}: topic {topic!r}")
        if key not in index:
            missing = [n for n in names if n not in key]
            if missing:
                raise VmjError(f"{bag.path}: message {i} on {topic!r} has no joint {missing[0]!r}")
            index[key] = np.array([key.index(n) for n in names])
        pos = np.asarray(msg.position, dtype=np.float64)
        if pos.size != len(key):
            raise VmjError(
                f"{bag.path}: message {i} on {topic!r} has {len(key)} names but "
                f"{pos.size} positions"
            )
        row = pos[index[key]]
        if not np.isfinite(row).all():
            j = int(np.flatnonzero(~np.isfinite(row))[0])
            raise VmjError(
                f"{bag.path}: message {i} on {topic!r}: joint {names[j]!r} is {float(row[j])} "
                "(joint positions must be finite)"
            )
        rows.append(row)
        received.append(t)
        stamps.append(_stamp(msg))
    assert names is not None  # messages() raised on an empty topic
    t_joint, source = _times(received, stamps)
    return t_joint, np.vstack(rows), names, source


def _rows(
    bag: _Bag, topic: str, allowed: Sequence[str], option: str
) -> tuple[Array, Array, str, str]:
    conns = bag.connections(topic, allowed, option)
    received: list[int] = []
    stamps: list[int | None] = []
    rows: list[Array] = []
    msgtype = ""
    for i, (t, msg, kind) in enumerate(bag.messages(topic, conns)):
        row = _feature_row(msg, kind)
        if rows and row.size != rows[0].size:
            raise VmjError(
                f"{bag.path}: message {i} on {topic!r} has {row.size} values, the first "
                f"{rows[0].size}"
            )
        rows.append(row)
        received.append(t)
        stamps.append(_stamp(msg))
        msgtype = kind
    t_rows, source = _times(received, stamps)
    return t_rows, np.vstack(rows), source, msgtype


def _open(path: str | os.PathLike[str]) -> Any:
    from rosbags.highlevel import AnyReader  # the 'ros' extra (the CLI names it when missing)

    p = Path(path)
    if not p.exists():
        raise VmjError(f"{p}: no such file or folder")
    if p.is_dir() and not (p / "metadata.yaml").exists():
        raise VmjError(
            f"{p}: is a folder without metadata.yaml, so not a ROS 2 bag (a ROS 1 bag or an "
            "MCAP file is a .bag or .mcap file)"
        )
    return AnyReader([p])


def read_bag(
    path: str | os.PathLike[str],
    joints_topic: str,
    joints: Sequence[str],
    features_topic: str,
    visible_topic: str | None = None,
) -> Streams:
    """The joint and feature streams of the bag at ``path`` (see the module docstring)."""
    where = os.fspath(path)
    reader = _open(path)
    try:
        reader.open()
    except Exception as exc:  # AnyReaderError and friends: not a bag, broken metadata
        raise VmjError(f"{where}: not a readable ROS bag ({_first_line(exc)})") from None
    try:
        bag = _Bag(reader, where)
        t_joint, q, names, src_j = _joints(bag, joints_topic, joints)
        t_frame, s, src_f, ftype = _rows(bag, features_topic, FEATURE_TYPES, "features_topic")
        if s.shape[1] == 0:
            raise VmjError(f"{where}: the messages on {features_topic!r} are empty (no features)")
        visible = None
        if visible_topic is not None:
            _, v, _, _ = _rows(bag, visible_topic, _VISIBLE_TYPES, "visible_topic")
            if v.shape[0] != s.shape[0] or 2 * v.shape[1] != s.shape[1]:
                raise VmjError(
                    f"{where}: {visible_topic!r} has {v.shape[0]} messages of {v.shape[1]} "
                    f"values for {s.shape[0]} feature messages of {s.shape[1] // 2} markers "
                    "(one message a frame, one value a marker)"
                )
            visible = np.asarray(np.isfinite(v) & (v != 0), dtype=np.bool_)
    finally:
        reader.close()
    return Streams(
        t_joint=t_joint,
        q=q,
        t_frame=t_frame,
        s=s,
        visible=visible,
        joint_names=names,
        time_source={"joints": src_j, "features": src_f},
        message_types={"joints": JOINT_TYPE, "features": ftype},
    )


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__

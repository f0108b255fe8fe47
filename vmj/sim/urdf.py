"""Serial arms read from URDF: the chain from a base link to a tip link, vectorised.

:func:`read_urdf` parses a URDF (``xml.etree``: joint origins ``xyz``/``rpy``, axes,
limits) and keeps the joints on the path from ``base_link`` to ``tip_link``.  The
result, :class:`UrdfArm`, has the same kinematic interface as the DH
:class:`vmj.sim.robot.RobotModel` (joint limits, ``tool_pose``, ``pose_soa``,
``joint_axes``), so scenes, features and the exact Jacobian treat both alike.

Each movable joint is folded into "constant transform, then a rotation about z": a
joint axis ``k`` other than ``+z`` is turned onto ``z`` by a constant rotation ``A``
(``Rot(k, q) = A Rz(q) A^T``) whose factors join the neighbouring constants.  The
forward kinematics then costs, per joint, one constant 3x3 product and one planar
rotation of two columns, over all poses at once (struct-of-arrays, ``(3, 3, P)``).

Joints of the chain that are not *active* are held at fixed angles (their transform
joins the constants); fixed joints join them always.  Prismatic joints are refused.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from vmj._types import Array
from vmj.errors import VmjError
from vmj.sim.kinematics import transform
from vmj.sim.one_pose import forward_one
from vmj.sim.robot import JOINT_BOUND, JointLimits

__all__ = ["UrdfArm", "UrdfJoint", "read_urdf"]

_MOVABLE = ("revolute", "continuous")


@dataclass(frozen=True)
class UrdfJoint:
    """One joint of the chain: its fixed origin (parent -> joint frame), axis, limits."""

    name: str
    kind: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float
    upper: float

    def origin(self) -> Array:
        return transform(self.xyz, self.rpy)


def _rot_about(axis: Array, angle: float) -> Array:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)
    T = np.eye(4)
    T[:3, :3] = R
    return T


def _z_onto(axis: Array) -> Array:
    """A rotation ``A`` (4x4) with ``A e_z = axis`` (unit)."""
    k = axis / np.linalg.norm(axis)
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, k)
    s, c = float(np.linalg.norm(v)), float(z @ k)
    if s < 1e-12:
        return np.eye(4) if c > 0 else _rot_about(np.array([1.0, 0.0, 0.0]), np.pi)
    return _rot_about(v / s, float(np.arctan2(s, c)))


@dataclass(frozen=True)
class UrdfArm(JointLimits):
    """The chain ``base_link -> tip_link`` of a URDF, ``active`` joints moving.

    ``joints`` are the chain's joints base to tip; ``active`` the indices (into the
    movable joints) that are the arm's joints ``q``; ``held`` the angles of the other
    movable joints; ``tool`` a fixed transform after the tip (row-major 4x4).
    """

    name: str
    source: str
    base_link: str
    tip_link: str
    joints: tuple[UrdfJoint, ...]
    active: tuple[int, ...]
    held: tuple[float, ...]
    tool: tuple[float, ...] = tuple(np.eye(4).ravel())
    #: where the file was read (the renderer loads its meshes); not part of the model
    path: str = field(default="", compare=False)

    @cached_property
    def _plan(self) -> tuple[tuple[Array, ...], Array, list[Any], dict[bytes | None, Any], Array]:
        """:meth:`_fold`'s constants, those as lists (one pose's), the ends met (lists and
        arrays), the constants stacked ``(N, 4, 4)`` (one pose's compiled path)."""
        consts, last = self._fold()
        stacked = np.stack(consts) if consts else np.zeros((0, 4, 4))
        return consts, last, [C.tolist() for C in consts], {}, stacked

    def _end_floats(self, T_end: Array | None) -> tuple[list[Any], Array]:
        """``last @ T_end`` (``last`` for None) as nested lists and as an array (a copy),
        remembered by its bytes."""
        _, last, _, ends, _ = self._plan
        key = None if T_end is None else np.asarray(T_end, dtype=np.float64).tobytes()
        if key not in ends:
            if len(ends) >= 64:  # many mounts (a sweep): start again
                ends.clear()
            end = last if T_end is None else last @ T_end
            ends[key] = (end.tolist(), np.array(end))
        lists, end = ends[key]
        return list(lists), end

    # -- the interface shared with RobotModel ------------------------------------------
    @property
    def movable(self) -> tuple[UrdfJoint, ...]:
        return tuple(j for j in self.joints if j.kind in _MOVABLE)

    @property
    def n_joints(self) -> int:
        return len(self.active)

    @property
    def lower(self) -> tuple[float, ...]:
        return tuple(self.movable[i].lower for i in self.active)

    @property
    def upper(self) -> tuple[float, ...]:
        return tuple(self.movable[i].upper for i in self.active)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.movable[i].name for i in self.active)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "convention": "URDF chain: joint origin xyz/rpy then rotation about its axis",
            "urdf": self.source,
            "base_link": self.base_link,
            "tip_link": self.tip_link,
            "active_joints": list(self.joint_names),
            "held": {
                j.name: h
                for j, h in zip(
                    [m for i, m in enumerate(self.movable) if i not in self.active],
                    self.held,
                    strict=True,
                )
            },
            "lower": list(self.lower),
            "upper": list(self.upper),
            "tool": list(self.tool),
        }

    def pose_soa(self, q: Array, T_end: Array | None = None) -> tuple[Array, Array]:
        """Pose of ``tip @ tool @ T_end``: ``R (3, 3, P)``, ``t (3, P)`` (struct of arrays)."""
        R, t, _, _ = self._forward(self._rows(q), T_end, keep_axes=False)
        return R, t

    def tool_pose(self, q: Array) -> Array:
        """World pose of the tool frame: ``(P, 4, 4)``."""
        R, t = self.pose_soa(q)
        return _to_matrices(R, t)

    def joint_axes(self, q: Array) -> tuple[Array, Array, Array]:
        """World axes ``(P, N, 3)``, a point on each ``(P, N, 3)``, the tool pose ``(P, 4, 4)``."""
        R, t, axes, origins = self._forward(self._rows(q), None, keep_axes=True)
        return axes, origins, _to_matrices(R, t)

    # -- internals ---------------------------------------------------------------------
    def _rows(self, q: Array) -> Array:
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if q.shape[-1] != self.n_joints:
            raise ValueError(f"expected {self.n_joints} joint angles, got {q.shape[-1]}")
        return q

    def _fold(self) -> tuple[tuple[Array, ...], Array]:
        """Constants ``C_0 .. C_{N-1}`` before each active joint's z-rotation, and ``C_N``."""
        held = dict(zip([i for i in range(len(self.movable)) if i not in self.active],
                        self.held, strict=True))  # fmt: skip
        consts: list[Array] = []
        acc = np.eye(4)
        m = 0
        for joint in self.joints:
            acc = acc @ joint.origin()
            if joint.kind not in _MOVABLE:
                continue
            axis = np.asarray(joint.axis, dtype=np.float64)
            if m in held:
                acc = acc @ _rot_about(axis, held[m])
            else:
                A = _z_onto(axis)
                consts.append(acc @ A)
                acc = A.T.copy()
            m += 1
        acc = acc @ np.asarray(self.tool, dtype=np.float64).reshape(4, 4)
        return tuple(consts), acc

    def _forward(
        self, q: Array, T_end: Array | None, *, keep_axes: bool
    ) -> tuple[Array, Array, Array, Array]:
        consts, last = self._plan[:2]
        P, N = q.shape
        if P == 1:  # a servo step: the same arithmetic without the arrays (vmj.sim.one_pose)
            return forward_one(self._plan, self._end_floats(T_end), q, keep_axes, True)
        end = last if T_end is None else last @ T_end
        eye = np.eye(3)
        cols = [np.repeat(eye[:, k : k + 1], P, axis=1) for k in range(3)]  # columns of R
        t = np.zeros((3, P))
        axes = np.empty((P, N, 3)) if keep_axes else np.empty((0, 0, 3))
        origins = np.empty((P, N, 3)) if keep_axes else np.empty((0, 0, 3))
        for j, C in enumerate(consts):
            cols, t = _times_constant(cols, t, C)
            if keep_axes:
                axes[:, j] = cols[2].T
                origins[:, j] = t.T
            c, s = np.cos(q[:, j]), np.sin(q[:, j])
            cols = [cols[0] * c + cols[1] * s, cols[1] * c - cols[0] * s, cols[2]]
        cols, t = _times_constant(cols, t, end)
        return np.stack(cols, axis=1), t, axes, origins


def _times_constant(cols: list[Array], t: Array, C: Array) -> tuple[list[Array], Array]:
    """``[R | t] @ C`` for rotation columns ``cols`` (three ``(3, P)``) and ``t (3, P)``."""
    t = t + cols[0] * C[0, 3] + cols[1] * C[1, 3] + cols[2] * C[2, 3]
    new = [cols[0] * C[0, k] + cols[1] * C[1, k] + cols[2] * C[2, k] for k in range(3)]
    return new, t


def _to_matrices(R: Array, t: Array) -> Array:
    P = R.shape[2]
    T = np.zeros((P, 4, 4))
    T[:, :3, :3] = np.transpose(R, (2, 0, 1))
    T[:, :3, 3] = t.T
    T[:, 3, 3] = 1.0
    return T


def _floats(text: str | None, n: int, what: str, default: tuple[float, ...]) -> tuple[float, ...]:
    if text is None:
        return default
    try:
        values = tuple(float(x) for x in text.split())
    except ValueError:
        values = ()
    if len(values) != n or not all(np.isfinite(values)):
        raise VmjError(f"URDF: {what} must be {n} numbers, got {text!r}")
    return values


def _parse_joint(el: ET.Element) -> tuple[str, str, UrdfJoint]:
    name = el.get("name", "")
    kind = el.get("type", "")
    parent, child = el.find("parent"), el.find("child")
    if parent is None or child is None or not parent.get("link") or not child.get("link"):
        raise VmjError(f"URDF: joint {name!r} needs a parent and a child link")
    if kind == "prismatic" or kind == "floating" or kind == "planar":
        kind = "unsupported:" + kind
    origin = el.find("origin")
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3, "origin xyz", (0, 0, 0))
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, "origin rpy", (0, 0, 0))
    ax = el.find("axis")
    axis = _floats(ax.get("xyz") if ax is not None else None, 3, "axis xyz", (1.0, 0.0, 0.0))
    lim = el.find("limit")
    lo, hi = -np.pi, np.pi
    if kind == "revolute":
        if lim is None or lim.get("lower") is None or lim.get("upper") is None:
            raise VmjError(f"URDF: revolute joint {name!r} needs lower and upper limits")
        lo = _floats(lim.get("lower"), 1, "limit lower", ())[0]
        hi = _floats(lim.get("upper"), 1, "limit upper", ())[0]
        if not -JOINT_BOUND <= lo <= hi <= JOINT_BOUND:
            raise VmjError(
                f"URDF: revolute joint {name!r} has limits [{lo:g}, {hi:g}]; they must be "
                f"lower <= upper, each at most {JOINT_BOUND:g} rad in magnitude"
            )
    if kind in _MOVABLE and np.linalg.norm(axis) == 0:
        raise VmjError(f"URDF: joint {name!r} has a zero axis")
    joint = UrdfJoint(name, kind, xyz, rpy, axis, float(lo), float(hi))  # type: ignore[arg-type]
    return parent.get("link", ""), child.get("link", ""), joint


def _chain(
    edges: dict[str, tuple[str, UrdfJoint]], base: str, tip: str, path: str
) -> list[UrdfJoint]:
    out: list[UrdfJoint] = []
    link = tip
    while link != base:
        if link not in edges:
            raise VmjError(f"URDF {path}: no chain of joints from link {base!r} to {tip!r}")
        parent, joint = edges[link]
        out.append(joint)
        link = parent
    return out[::-1]


def _tree(root: ET.Element, links: list[str], path: str) -> dict[str, tuple[str, UrdfJoint]]:
    """``child -> (parent, joint)`` of the file's joints, checked to be a tree first: each
    joint between declared links, one parent a link, no cycle (named)."""
    declared = set(links)
    edges: dict[str, tuple[str, UrdfJoint]] = {}
    for el in root.findall("joint"):
        try:
            parent, child, joint = _parse_joint(el)
        except VmjError as exc:
            raise VmjError(f"URDF {path}: {str(exc).removeprefix('URDF: ')}") from None
        for link in (parent, child):
            if link not in declared:
                raise VmjError(
                    f"URDF {path}: joint {joint.name!r} names link {link!r}, which no <link> "
                    "declares"
                )
        if child in edges:
            raise VmjError(
                f"URDF {path}: link {child!r} has two parent joints ({edges[child][1].name!r} "
                f"and {joint.name!r}); a URDF is a tree, one parent a link"
            )
        edges[child] = (parent, joint)
    for start in edges:
        seen = [start]
        link = edges[start][0]
        while link in edges and link not in seen:
            seen.append(link)
            link = edges[link][0]
        if link in seen:
            loop = seen[seen.index(link) :][::-1]  # parent -> child, from the first declared
            first = min(range(len(loop)), key=lambda i: links.index(loop[i]))
            loop = loop[first:] + loop[:first]
            raise VmjError(
                f"URDF {path}: the joints form a cycle ({' -> '.join([*loop, loop[0]])}); "
                "a URDF is a tree"
            )
    return edges


def read_urdf(
    path: str | os.PathLike[str],
    base_link: str | None = None,
    tip_link: str | None = None,
    active_joints: tuple[str, ...] | None = None,
    *,
    name: str | None = None,
    held: dict[str, float] | None = None,
) -> UrdfArm:
    """The serial chain of the URDF at ``path``, from ``base_link`` to ``tip_link``.

    Defaults: the root link (the one that is no joint's child) and the last link of
    the longest chain of revolute joints from it.  ``active_joints`` (names) are the
    arm's joints (default: every revolute joint of the chain); the others are held
    at ``held[name]`` (default 0, clipped into their limits).
    """
    p = Path(path)
    try:
        root = ET.parse(p).getroot()
    except OSError as exc:
        raise VmjError(f"cannot read URDF {p}: {exc.strerror or exc}") from None
    except ET.ParseError as exc:
        raise VmjError(f"URDF {p} is not valid XML: {exc}") from None
    if root.tag != "robot":
        raise VmjError(f"URDF {p}: the root element must be <robot>, not <{root.tag}>")
    links = [el.get("name", "") for el in root.findall("link")]
    edges = _tree(root, links, str(p))
    base = base_link or next((k for k in links if k not in edges), "")
    if base not in links:
        raise VmjError(f"URDF {p}: no link {base!r}; links: {', '.join(links)}")
    tip = tip_link or _default_tip(edges, links, base)
    if tip not in links:
        raise VmjError(f"URDF {p}: no link {tip!r}; links: {', '.join(links)}")
    chain = _chain(edges, base, tip, str(p))
    bad = [j for j in chain if j.kind.startswith("unsupported:")]
    if bad:
        raise VmjError(
            f"URDF {p}: joint {bad[0].name!r} is {bad[0].kind.partition(':')[2]}; "
            "only revolute, continuous and fixed joints are supported"
        )
    movable = [j for j in chain if j.kind in _MOVABLE]
    names = [j.name for j in movable]
    chosen = tuple(names) if active_joints is None else tuple(active_joints)
    unknown = [n for n in chosen if n not in names]
    if unknown or not chosen or len(set(chosen)) != len(chosen):
        raise VmjError(
            f"URDF {p}: active joints must be distinct joints of the chain {base} -> {tip}: "
            f"{', '.join(names) or '(none)'}"
        )
    active = tuple(sorted(names.index(n) for n in chosen))
    held = held or {}
    kept = tuple(
        float(np.clip(held.get(j.name, 0.0), j.lower, j.upper))
        for i, j in enumerate(movable)
        if i not in active
    )
    return UrdfArm(
        name=name or root.get("name") or p.stem,
        source=p.name if name else os.fspath(p),
        base_link=base,
        tip_link=tip,
        joints=tuple(chain),
        active=active,
        held=kept,
        path=os.fspath(p),
    )


def _default_tip(edges: dict[str, tuple[str, UrdfJoint]], links: list[str], base: str) -> str:
    """The link with the most revolute joints between it and ``base`` (first such in file)."""
    best, count = base, -1
    for link in links:
        n, cur, ok = 0, link, True
        while cur != base:
            if cur not in edges:
                ok = False
                break
            parent, joint = edges[cur]
            n += joint.kind in _MOVABLE
            cur = parent
        if ok and n > count:
            best, count = link, n
    return best

"""A section's settings to the library calls its command makes, checked by their rules.

Each builder takes one setting of a section (the command's parameters by name, as
:func:`vmj.study.plan.section_grid` gives them) and returns what the command body
builds from the same parameters: :class:`~vmj.sim.babble.CollectOptions` and the scene
(``vmj collect``), the arguments of :func:`~vmj.data.corrupt.corrupt_table` (``vmj
corrupt``), :class:`~vmj.estimation.options.EstimateOptions` (``vmj estimate``),
:class:`~vmj.servo.options.ServoOptions` (``vmj servo``).  Parameters pass by name into
the options' fields (or the function's arguments), so an option a command gains under
the name of the library field it sets needs nothing here; one that fits no field is an
error before any work, not silently dropped.

Every value is checked by the library's own rule (the constraints tables, ``check_k``,
``parse_outliers``...); a broken rule is re-worded with the plan's section and key.
"""

from __future__ import annotations

import inspect
from collections.abc import Collection, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from vmj._types import Array
from vmj.data.corrupt import corrupt_table
from vmj.data.outliers import CORRUPT_CONSTRAINTS
from vmj.errors import ParameterError, VmjError
from vmj.estimation.batch import check_options
from vmj.estimation.options import EstimateOptions
from vmj.params import validate
from vmj.servo.options import ServoOptions, parse_outliers
from vmj.servo.poses import check_pose
from vmj.servo.scenarios import Scenario
from vmj.sim.babble import CollectOptions, check_in_memory, check_region
from vmj.sim.robots import DEFAULT_ROBOT, RobotPreset, resolve_robot
from vmj.sim.scene import SCENE_CONSTRAINTS, Scene, build_scene, lens_distortion

__all__ = [
    "CollectSpec",
    "EstimateSpec",
    "ServoSpec",
    "collect_spec",
    "corrupt_args",
    "estimate_spec",
    "items",
    "servo_spec",
    "where",
]

#: library parameter -> plan key, where they differ
_KEY_OF = {"method": "estimator", "methods": "estimator", "ks": "k", "kind": "type"}
#: the scene's parameters (vectors as comma text, the camera by name)
_VECTORS = ("nominal", "half_width", "distortion")
_CAMERA = tuple(SCENE_CONSTRAINTS)
#: the arm's keys (:func:`vmj.sim.robots.resolve_robot`)
_ROBOT = ("robot", "base_link", "tip_link", "active_joints")


@contextmanager
def where(source: str, section: str) -> Iterator[None]:
    """Re-word a broken rule raised inside as ``PLAN: [section] key must be ...``."""
    try:
        yield
    except ParameterError as exc:
        key = _KEY_OF.get(exc.param, exc.param)
        raise VmjError(f"{source}: [{section}] {exc.message_for(key)}") from None
    except VmjError as exc:
        raise VmjError(f"{source}: [{section}] {exc}") from None


def items(value: Any, key: str) -> tuple[str, ...]:
    """A comma list as typed, or an axis of them, as its items (``"lls,irls-bw"``)."""
    values = value if isinstance(value, tuple) else (value,)
    out = [part.strip() for v in values for part in str(v).split(",")]
    if "" in out:
        raise ParameterError(key, value, "a comma list without empty items")
    for i, item in enumerate(out):
        if item in out[:i]:
            raise ParameterError(key, value, f"a list of distinct items ({item!r} is given twice)")
    return tuple(out)


def _vector(value: Any, key: str) -> Array | None:
    if value is None:
        return None
    try:
        return np.array([float(v) for v in items(value, key)], dtype=np.float64)
    except ValueError:
        raise ParameterError(key, value, "comma-separated numbers") from None


def _unused(kw: Mapping[str, Any], used: set[str], command: str) -> None:
    left = [k for k in kw if k not in used]
    if left:
        raise VmjError(
            f"{left[0]}: the option --{left[0].replace('_', '-')} of vmj {command} "
            "is not supported in a sweep"
        )


def _fields(cls: type) -> set[str]:
    return {f.name for f in fields(cls)}


def _arm(kw: Mapping[str, Any]) -> str | RobotPreset:
    joints = kw.get("active_joints")
    return resolve_robot(
        str(kw.get("robot", DEFAULT_ROBOT)),
        kw.get("base_link"),
        kw.get("tip_link"),
        None if joints is None else items(joints, "active_joints"),
    )


def _scene(kw: Mapping[str, Any]) -> Scene:
    return build_scene(
        _vector(kw.get("nominal"), "nominal"),
        _vector(kw.get("half_width"), "half_width"),
        robot=_arm(kw),
        **{c: kw[c] for c in _CAMERA if c in kw},
        **_lens(kw),
    )


def _lens(kw: Mapping[str, Any]) -> dict[str, Any]:
    """``k1, k2`` of the plan's ``distortion`` (``"K1,K2"``; none when absent)."""
    return lens_distortion(_vector(kw.get("distortion"), "distortion"))


@dataclass(frozen=True)
class CollectSpec:
    """``vmj collect`` as data: the options and the scene."""

    options: CollectOptions
    scene: Scene


def collect_spec(kw: Mapping[str, Any]) -> CollectSpec:
    """The options and scene ``vmj collect`` builds from these parameters (checked)."""
    names = _fields(CollectOptions)
    _unused(kw, names | set(_VECTORS) | set(_CAMERA) | set(_ROBOT), "collect")
    opts = CollectOptions(**{k: v for k, v in kw.items() if k in names})
    opts.validate()
    scene = _scene(kw)
    check_region(scene)
    check_in_memory(opts.n, scene, with_reference=opts.reference is not None)  # a worker holds it
    return CollectSpec(opts, scene)


#: ``vmj corrupt``'s ``--type`` is the ``kind`` argument of :func:`corrupt_table`
_CORRUPT_ARG = {"type": "kind"}
_CORRUPT_PARAMS = set(inspect.signature(corrupt_table).parameters) - {"table", "again"}


def corrupt_args(kw: Mapping[str, Any]) -> dict[str, Any]:
    """The keyword arguments of :func:`corrupt_table` for these parameters (checked)."""
    _unused(kw, {k for k in kw if _CORRUPT_ARG.get(k, k) in _CORRUPT_PARAMS}, "corrupt")
    args = {_CORRUPT_ARG.get(k, k): v for k, v in kw.items()}
    validate({k: v for k, v in args.items() if k in CORRUPT_CONSTRAINTS}, CORRUPT_CONSTRAINTS)
    return args


@dataclass(frozen=True)
class EstimateSpec:
    """``vmj estimate`` as data: the options and whether J_hat columns are written."""

    options: EstimateOptions
    save_jacobians: bool = False


def _k_item(text: str) -> int | str:
    try:
        return int(text)
    except ValueError:
        return text  # not a number ("auto"): the estimator's rule decides


def estimate_spec(kw: Mapping[str, Any], n_joints: int, n_rows: int) -> EstimateSpec:
    """The options ``vmj estimate`` builds (checked against a memory of ``n_rows`` pairs)."""
    names = _fields(EstimateOptions)
    _unused(kw, names | {"estimator", "k", "save_jacobians"}, "estimate")
    rest = {k: v for k, v in kw.items() if k in names}
    k = kw.get("k")
    given = items(k, "k") if k is not None else ()
    k_auto = given == ("auto",)  # as the command: auto stands alone
    if "auto" in given and not k_auto:
        raise ParameterError("k", k, "'auto' alone or a list of integers")
    if k is not None:
        ks: tuple[Any, ...] = () if k_auto else tuple(_k_item(x) for x in given)
    else:  # as the command: the default K, unless a radius replaces the K nearest
        ks = () if kw.get("radius") is not None else EstimateOptions().ks
    methods = items(kw["estimator"], "estimator")
    fields: dict[str, Any] = rest | {"methods": methods, "ks": ks, "k_auto": k_auto}
    opts = EstimateOptions(**fields)
    check_options(opts, n_joints, n_rows)
    return EstimateSpec(opts, bool(kw.get("save_jacobians", False)))


@dataclass(frozen=True)
class ServoSpec:
    """``vmj servo`` as data: options, scene, start and goal (or None), the scenario."""

    options: ServoOptions
    scene: Scene
    start: Array | None
    goal: Array | None
    scenario: Scenario | None = None


#: the ServoOptions fields that hold outlier conditions (parsed from their text)
_OUTLIER_FIELDS = ("outliers", "measurement_outliers")


def servo_spec(kw: Mapping[str, Any], given: Collection[str] = ()) -> ServoSpec:
    """The options, scene and poses ``vmj servo`` builds from these parameters (checked).

    With a ``scenario``, its file gives the values the plan does not (``given``).
    """
    names = _fields(ServoOptions)
    allowed = set(_VECTORS) | set(_CAMERA) | set(_ROBOT) | {"start", "goal", "scenario"}
    _unused(kw, names | allowed, "servo")
    values = {k: v for k, v in kw.items() if k in names}
    values["estimator"] = _one(items(kw["estimator"], "estimator"), "estimator")
    values["k"] = _k_item(_one(items(kw["k"], "k"), "k"))
    for name in _OUTLIER_FIELDS:
        if name in values:
            values[name] = parse_outliers(values[name], name)
    sc = None
    if kw.get("scenario") is not None:
        from vmj.servo.scenarios import compose_scenario

        arm = {"robot": _arm(kw), "camera": kw.get("camera", "hand")}
        sc = compose_scenario(
            str(kw["scenario"]),
            **{n: arm[n] for n in ("robot", "camera") if n in given},
            **_lens(kw),
        )
        opts = sc.servo_options({k: v for k, v in values.items() if k in given})
        scene = sc.scene(_vector(kw.get("nominal"), "nominal"),
                         _vector(kw.get("half_width"), "half_width"))  # fmt: skip
    else:
        opts = ServoOptions(**values)
        scene = _scene(kw)
    opts.validate(scene.n_joints)
    poses = []
    for name in ("start", "goal"):
        q = _vector(kw.get(name), name)
        if q is None and sc is not None:
            q = sc.poses.get(name)
        poses.append(None if q is None else check_pose(scene, q, name))
    return ServoSpec(opts, scene, poses[0], poses[1], sc)


def _one(values: tuple[str, ...], key: str) -> str:
    if len(values) != 1:
        raise ParameterError(key, ",".join(values), "one value per servo run (a list is an axis)")
    return values[0]

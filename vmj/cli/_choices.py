"""The choice types of the options, read from the rule tables of the layers below.

typer turns a ``Literal`` annotation into a choice: ``--help`` lists the names, shell
completion offers them, and click refuses any other name as a usage error.  The
names are not written again here: each type is built from the ``OneOf`` rule of the
parameter in the table of the layer that owns it (:mod:`vmj.params`), so the CLI
offers exactly what the library accepts.  Type checkers see ``str``, the type the
library functions take.

Each name is built on first use (a module ``__getattr__``), importing only the table it
comes from: ``vmj estimate`` reads the estimator's table and never loads the
simulator's or the servo's.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any, Literal

from vmj.params import OneOf, Table

__all__ = [
    "BACKEND_NAMES",
    "CAMERA_NAMES",
    "ESTIMATOR_NAMES",
    "INIT_NAMES",
    "KIND_NAMES",
    "METHOD_NAMES",
    "MODE_NAMES",
    "OCCLUDER_NAMES",
    "REFERENCE_NAMES",
    "SCALE_NAMES",
    "SOURCE_NAMES",
    "TRACKER_NAMES",
    "TRACK_MATCH_NAMES",
    "Backend",
    "Camera",
    "Init",
    "Kind",
    "Mode",
    "Occluder",
    "Reference",
    "Scale",
    "Source",
    "TrackMatch",
    "Tracker",
    "names",
]

_COLLECT = ("vmj.sim.babble", "COLLECT_CONSTRAINTS")
_ESTIMATOR = ("vmj.estimation.params", "ESTIMATOR_CONSTRAINTS")

#: each tuple of names: (module, table, parameter) of its ``OneOf`` rule
_NAMES: dict[str, tuple[str, str, str]] = {
    "MODE_NAMES": (*_COLLECT, "mode"),
    "SOURCE_NAMES": (*_COLLECT, "source"),
    "REFERENCE_NAMES": (*_COLLECT, "reference"),
    "KIND_NAMES": ("vmj.data.outliers", "CORRUPT_CONSTRAINTS", "kind"),
    "CAMERA_NAMES": ("vmj.sim.scene", "SCENE_CONSTRAINTS", "camera"),
    "METHOD_NAMES": (*_ESTIMATOR, "method"),
    "INIT_NAMES": (*_ESTIMATOR, "init"),
    "SCALE_NAMES": (*_ESTIMATOR, "scale"),
    "BACKEND_NAMES": (*_ESTIMATOR, "backend"),
    "TRACKER_NAMES": ("vmj.sim.trackers", "TRACKER_CONSTRAINTS", "tracker"),
    "TRACK_MATCH_NAMES": ("vmj.sim.trackers", "TRACKER_CONSTRAINTS", "track_match"),
    "OCCLUDER_NAMES": ("vmj.sim.world", "WORLD_CONSTRAINTS", "occluder"),
    # the Jacobian sources of the servo: the estimators and the loop's own
    "ESTIMATOR_NAMES": ("vmj.servo.options", "SERVO_CONSTRAINTS", "estimator"),
}

#: each choice type: the names it admits
_TYPES = {
    "Mode": "MODE_NAMES",
    "Source": "SOURCE_NAMES",
    "Reference": "REFERENCE_NAMES",
    "Kind": "KIND_NAMES",
    "Init": "INIT_NAMES",
    "Scale": "SCALE_NAMES",
    "Backend": "BACKEND_NAMES",
    "Camera": "CAMERA_NAMES",
    "Tracker": "TRACKER_NAMES",
    "TrackMatch": "TRACK_MATCH_NAMES",
    "Occluder": "OCCLUDER_NAMES",
}


def names(table: Table, param: str) -> tuple[str, ...]:
    """The names the ``OneOf`` rule of ``param`` in ``table`` admits."""
    for constraint in table[param]:
        if isinstance(constraint, OneOf):
            return constraint.values
    raise LookupError(f"{param!r} has no OneOf rule")


if TYPE_CHECKING:
    MODE_NAMES: tuple[str, ...]
    SOURCE_NAMES: tuple[str, ...]
    REFERENCE_NAMES: tuple[str, ...]
    KIND_NAMES: tuple[str, ...]
    METHOD_NAMES: tuple[str, ...]
    INIT_NAMES: tuple[str, ...]
    SCALE_NAMES: tuple[str, ...]
    BACKEND_NAMES: tuple[str, ...]
    ESTIMATOR_NAMES: tuple[str, ...]
    CAMERA_NAMES: tuple[str, ...]
    TRACKER_NAMES: tuple[str, ...]
    TRACK_MATCH_NAMES: tuple[str, ...]
    OCCLUDER_NAMES: tuple[str, ...]
    Mode = str
    Source = str
    Reference = str
    Kind = str
    Init = str
    Scale = str
    Backend = str
    Camera = str
    Tracker = str
    TrackMatch = str
    Occluder = str


def __getattr__(name: str) -> Any:
    """Build a tuple of names, or a choice type, on first use (then it is a global)."""
    if name in _NAMES:
        module, table, param = _NAMES[name]
        value: Any = names(getattr(importlib.import_module(module), table), param)
    elif name in _TYPES:
        value = Literal[__getattr__(_TYPES[name])]
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value

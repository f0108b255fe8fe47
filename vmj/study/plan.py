"""The plan of a sweep: sections named after the commands, their options as keys.

A plan is a TOML document::

    [memory]                  # vmj collect, for the memory
    n = 2000
    seed = [1, 2, 3]          # a list is an axis of the grid
    [queries]                 # vmj collect, for the queries
    n = 1000
    reference = "exact"
    [corrupt]                 # vmj corrupt
    type = ["occlusion", "mistracking"]
    fraction = [0.0, 0.1, 0.2]
    [estimate]                # vmj estimate
    estimator = ["lls", "irls-bw"]
    k = [100, 200]

A key is a long option of the section's command with ``_`` for ``-``; its value is what
one would type after the option (a comma string where the option takes a comma list
or a joint vector), a TOML list an axis.  Which keys a section takes, their types and
defaults are declared by the layers (the options dataclasses and the library
functions the commands call) and read by :mod:`vmj.study.keys` into :class:`Key`
tables, so a field a layer gains is a plan key at once.

This module checks the form (sections, keys, types, axes); :mod:`vmj.study.build`
checks the values by the library's rules.  Pure: no I/O besides reading the text given.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from vmj.errors import VmjError

__all__ = [
    "BATCHED",
    "COMMANDS",
    "KINDS",
    "MAX_CELLS",
    "Key",
    "Plan",
    "Schema",
    "check_grid_size",
    "parse_plan",
    "section_grid",
    "section_size",
]

#: section -> the command whose options it takes
COMMANDS: dict[str, str] = {
    "memory": "collect",
    "queries": "collect",
    "corrupt": "corrupt",
    "estimate": "estimate",
    "servo": "servo",
}
#: the most cells a plan may have: each is held in memory (about 2 kB) and checked (about
#: 0.2 ms) before any work, and written as a folder of its own; a larger study is
#: several plans
MAX_CELLS = 100_000

#: the value kinds of a key
KINDS = ("int", "float", "bool", "str")
#: keys whose axis runs inside one cell (one ``vmj estimate`` call takes a list of them)
BATCHED: dict[str, tuple[str, ...]] = {"estimate": ("estimator", "k")}

Scalar = int | float | bool | str


@dataclass(frozen=True)
class Key:
    """One option of a command as a plan key: its kind, default, and option name."""

    name: str
    option: str
    kind: str
    default: Any = None
    required: bool = False


#: section -> key name -> Key (:func:`vmj.study.keys.plan_schema`)
Schema = Mapping[str, Mapping[str, Key]]


@dataclass(frozen=True)
class Plan:
    """A checked plan: per section the given keys, a scalar each or a tuple (an axis)."""

    sections: dict[str, dict[str, Scalar | tuple[Scalar, ...]]]
    schema: Schema = field(repr=False)
    source: str = "plan"

    @property
    def kind(self) -> str:
        """``estimate`` (memory, queries, [corrupt], estimate) or ``servo``."""
        return "servo" if "servo" in self.sections else "estimate"

    def axes(self, section: str) -> dict[str, tuple[Scalar, ...]]:
        """The axes of ``section``: its keys given as lists."""
        given = self.sections.get(section, {})
        return {k: v for k, v in given.items() if isinstance(v, tuple)}

    def varying(self) -> list[str]:
        """The columns ``<section>_<key>`` of every axis, in plan order."""
        return [f"{s}_{k}" for s in self.sections for k in self.axes(s)]

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """The plan as plain data (axes as lists): what the provenance records."""
        return {
            s: {k: list(v) if isinstance(v, tuple) else v for k, v in keys.items()}
            for s, keys in self.sections.items()
        }


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


_EXPECTED = {"int": "an integer", "float": "a number", "bool": "true or false", "str": "a string"}


def _scalar(value: Any, key: Key, where: str) -> Scalar:
    """``value`` as ``key``'s kind (an integer is a number too), else a one-line error."""
    ok = {
        "int": isinstance(value, int) and not isinstance(value, bool),
        "float": isinstance(value, int | float) and not isinstance(value, bool),
        "bool": isinstance(value, bool),
        # text options take numbers as typed (``k = 100`` is ``--k 100``)
        "str": isinstance(value, str | int | float) and not isinstance(value, bool),
    }[key.kind]
    if not ok:
        raise VmjError(f"{where}: expected {_EXPECTED[key.kind]}, got {_type_name(value)}")
    if key.kind == "float":
        value = float(value)
        if not math.isfinite(value):
            raise VmjError(f"{where}: expected a finite number, got {value}")
    out: Scalar = value
    return out


def _value(value: Any, key: Key, where: str) -> Scalar | tuple[Scalar, ...]:
    if not isinstance(value, list):
        return _scalar(value, key, where)
    if not value:
        raise VmjError(f"{where}: empty axis (a list needs at least one value)")
    items = tuple(_scalar(v, key, f"{where}[{i}]") for i, v in enumerate(value))
    seen: set[Scalar] = set()  # scalars hash as they compare (1 == 1.0), once each: linear
    for item in items:
        if item in seen:
            raise VmjError(f"{where}: {item!r} given twice in the axis")
        seen.add(item)
    return items


def _sections(doc: dict[str, Any], source: str) -> None:
    """The plan's sections: known ones, each a table, in a combination that runs."""
    for name, body in doc.items():
        if name not in COMMANDS:
            if not isinstance(body, dict):
                raise VmjError(f"{source}: key {name!r} outside a section")
            raise VmjError(
                f"{source}: unknown section [{name}] (expected one of "
                f"{', '.join('[' + s + ']' for s in COMMANDS)})"
            )
        if not isinstance(body, dict):
            raise VmjError(
                f"{source}: [{name}] must be a section (a table), got {_type_name(body)}"
            )
    if "servo" in doc:
        extra = [s for s in ("queries", "corrupt", "estimate") if s in doc]
        if extra:
            raise VmjError(
                f"{source}: [servo] runs the closed loop: it takes [memory] only, not [{extra[0]}]"
                " (outliers of the servo are its 'outliers' key)"
            )
        return
    for need in ("memory", "queries", "estimate"):
        if need not in doc:
            raise VmjError(
                f"{source}: the plan has no [{need}] section (a sweep needs [memory], "
                "[queries] and [estimate], with [corrupt] optional; or [servo])"
            )


def parse_plan(text: str, schema: Schema, source: str = "plan") -> Plan:
    """Check the plan ``text`` (TOML) against ``schema``; one-line errors naming the key."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise VmjError(f"{source}: not a valid TOML plan ({exc})") from None
    _sections(doc, source)
    sections: dict[str, dict[str, Scalar | tuple[Scalar, ...]]] = {}
    for name in COMMANDS:  # a fixed order: the grid and the partitions follow it
        if name not in doc:
            continue
        keys = schema[name]
        given: dict[str, Scalar | tuple[Scalar, ...]] = {}
        for key, value in doc[name].items():
            if key not in keys:
                hint = f" (did you mean {key.replace('-', '_')!r}?)" if "-" in key else ""
                raise VmjError(
                    f"{source}: [{name}] unknown key {key!r}{hint}: vmj {COMMANDS[name]} has no "
                    f"option --{key.replace('_', '-')}"
                )
            given[key] = _value(value, keys[key], f"{source}: [{name}] {key}")
        missing = [k.name for k in keys.values() if k.required and k.name not in given]
        if missing:
            raise VmjError(f"{source}: [{name}] needs the key {missing[0]!r}")
        sections[name] = given
    return Plan(sections, schema, source)


def section_grid(plan: Plan, section: str) -> list[dict[str, Any]]:
    """Every setting of ``section``: the command's defaults, the plan's scalars, one
    point of its axes (batched keys keep their whole axis, as a tuple)."""
    if section not in plan.sections:
        return []
    keys = plan.schema[section]
    fixed: dict[str, Any] = {k.name: k.default for k in keys.values()}
    axes: dict[str, Sequence[Any]] = {}
    for name, value in plan.sections[section].items():
        if isinstance(value, tuple) and name not in BATCHED.get(section, ()):
            axes[name] = value
        else:
            fixed[name] = value
    out = []
    for point in itertools.product(*axes.values()):
        out.append(fixed | dict(zip(axes, point, strict=True)))
    return out


def section_size(plan: Plan, section: str) -> int:
    """The settings of ``section`` (:func:`section_grid`'s length, without making them):
    the product of its axes' lengths; 0 when the plan has no such section."""
    if section not in plan.sections:
        return 0
    size = 1
    for name, value in plan.sections[section].items():
        if isinstance(value, tuple) and name not in BATCHED.get(section, ()):
            size *= len(value)
    return size


def check_grid_size(plan: Plan) -> int:
    """The plan's number of cells, counted from its axes before any cell is made; more
    than :data:`MAX_CELLS` is a one-line :class:`VmjError`."""
    if plan.kind == "servo":
        size = section_size(plan, "servo") * max(1, section_size(plan, "memory"))
    else:
        size = section_size(plan, "memory") * section_size(plan, "queries")
        size *= section_size(plan, "estimate") * max(1, section_size(plan, "corrupt"))
    if size > MAX_CELLS:
        raise VmjError(
            f"{plan.source}: the plan has {size} cells (the product of its axes' lengths); "
            f"a plan holds at most {MAX_CELLS}: split it into several plans"
        )
    return size

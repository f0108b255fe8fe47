"""Parameter rules, declared once and checked in one place.

Every layer states the rules of its parameters as a table (in the manner of
scikit-learn's ``_parameter_constraints``)::

    CONSTRAINTS = {
        "k": [Interval(int, 1, None), None],
        "tol": [Interval(float, 0, None)],
        "init": [OneOf("centred", "literal", "ones")],
    }

and calls :func:`validate` with the values.  A value passes when it satisfies any one
of its constraints (``None`` in the list admits ``None``).  A broken rule raises
:class:`vmj.errors.ParameterError`, whose message states the rule; the CLI re-words it
with the option's name.  The library, the servo and the CLI all call the same table,
so a rule cannot differ between them.

Pure: no I/O, nothing printed.
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from vmj.errors import ParameterError, VmjError

__all__ = [
    "SEED",
    "Constraint",
    "InstanceOf",
    "Interval",
    "Matches",
    "OneOf",
    "Table",
    "check",
    "describe",
    "validate",
]

Closed = Literal["both", "left", "right", "neither"]


@dataclass(frozen=True)
class Interval:
    """A finite number of ``kind`` (``int`` or ``float``) between ``left`` and ``right``.

    ``None`` leaves a side open-ended; ``closed`` says which given ends belong to the
    interval.  ``int`` admits Python and NumPy integers but not ``bool`` nor floats
    with integral values; ``float`` admits any real number (integers included).
    NaN and infinities never pass.
    """

    kind: type
    left: float | None
    right: float | None
    closed: Closed = "both"

    def __post_init__(self) -> None:
        if self.kind not in (int, float):
            raise TypeError(f"Interval kind must be int or float, got {self.kind!r}")
        if self.left is not None and self.right is not None and self.left > self.right:
            raise ValueError(f"empty interval [{self.left}, {self.right}]")

    def is_satisfied_by(self, value: Any) -> bool:
        if isinstance(value, bool):
            return False
        if self.kind is int:
            if not isinstance(value, numbers.Integral):
                return False
        elif not isinstance(value, numbers.Real):
            return False
        x = float(value)
        if not math.isfinite(x):
            return False
        left_out = self.left is not None and (
            x < self.left or (x == self.left and self.closed in ("right", "neither"))
        )
        right_out = self.right is not None and (
            x > self.right or (x == self.right and self.closed in ("left", "neither"))
        )
        return not (left_out or right_out)

    def __str__(self) -> str:
        what = "an integer" if self.kind is int else "a finite number"
        lo, hi = self.left, self.right
        left_in = self.closed in ("both", "left")
        right_in = self.closed in ("both", "right")
        if lo is None and hi is None:
            return what
        if hi is None:
            return f"{what} {'>=' if left_in else '>'} {_num(lo)}"
        if lo is None:
            return f"{what} {'<=' if right_in else '<'} {_num(hi)}"
        lb, rb = "[" if left_in else "(", "]" if right_in else ")"
        return f"{what} in {lb}{_num(lo)}, {_num(hi)}{rb}"


@dataclass(frozen=True)
class OneOf:
    """One of the given strings, exactly."""

    values: tuple[str, ...]

    def __init__(self, *values: str) -> None:
        object.__setattr__(self, "values", tuple(values))

    def is_satisfied_by(self, value: Any) -> bool:
        return isinstance(value, str) and value in self.values

    def __str__(self) -> str:
        return "one of " + ", ".join(self.values)


@dataclass(frozen=True)
class InstanceOf:
    """An instance of ``kind`` (a class), e.g. a :class:`vmj.estimation.norms.Norm`."""

    kind: type

    def is_satisfied_by(self, value: Any) -> bool:
        return isinstance(value, self.kind) and not (
            self.kind is not bool and isinstance(value, bool)
        )

    def __str__(self) -> str:
        return "True or False" if self.kind is bool else f"a {self.kind.__name__}"


@dataclass(frozen=True)
class Matches:
    """A string the regular expression ``pattern`` matches in full; ``what`` says it in
    words (``"an address like tcp://host:8786"``)."""

    pattern: str
    what: str

    def is_satisfied_by(self, value: Any) -> bool:
        return isinstance(value, str) and re.fullmatch(self.pattern, value) is not None

    def __str__(self) -> str:
        return self.what


Constraint = Interval | OneOf | InstanceOf | Matches | None
#: parameter name -> the constraints it may satisfy (any one of them)
Table = Mapping[str, Sequence[Constraint]]

#: rules shared by several layers (a seed is a seed wherever it is given)
SEED: Sequence[Constraint] = (Interval(int, 0, None),)


def _num(x: float | None) -> str:
    assert x is not None
    return str(int(x)) if float(x).is_integer() else f"{x:g}"


def _satisfies(value: Any, constraint: Constraint) -> bool:
    if constraint is None:
        return value is None
    return constraint.is_satisfied_by(value)


def describe(constraints: Sequence[Constraint]) -> str:
    """The rule in words: ``"an integer >= 1 or None"``."""
    parts = [str(c) for c in constraints if c is not None]
    if any(c is None for c in constraints):
        parts.append("None")
    return " or ".join(parts) if parts else "nothing"


def check(name: str, value: Any, constraints: Sequence[Constraint]) -> None:
    """Raise :class:`ParameterError` unless ``value`` satisfies one of ``constraints``."""
    if not any(_satisfies(value, c) for c in constraints):
        raise ParameterError(name, value, describe(constraints))


def validate(params: Mapping[str, Any], table: Table, *, strict: bool = True) -> None:
    """Check every parameter of ``params`` that ``table`` names, in the table's order.

    With ``strict``, a name in ``params`` that the table does not know is an error
    (a misspelt option must not pass silently).
    """
    if strict:
        unknown = [k for k in params if k not in table]
        if unknown:
            raise VmjError(
                f"unknown parameter{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(map(repr, unknown))}; known: {', '.join(table)}"
            )
    for name, constraints in table.items():
        if name in params:
            check(name, params[name], constraints)

"""The choice types of the options, read from the rule tables of the layers below.

typer turns a ``Literal`` annotation into a choice: ``--help`` lists the names, shell
completion offers them, and click refuses any other name as a usage error.  The
names are not written again here: each type is built from the ``OneOf`` rule of the
parameter in the table of the layer that owns it (:mod:`vmj.params`), so the CLI
offers exactly what the library accepts.  Type checkers see ``str``, the type the
library functions take.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from vmj.data.outliers import CORRUPT_CONSTRAINTS
from vmj.estimation.params import ESTIMATOR_CONSTRAINTS
from vmj.params import OneOf, Table
from vmj.servo.options import SERVO_CONSTRAINTS
from vmj.sim.babble import COLLECT_CONSTRAINTS

__all__ = [
    "BACKEND_NAMES",
    "ESTIMATOR_NAMES",
    "INIT_NAMES",
    "KIND_NAMES",
    "METHOD_NAMES",
    "MODE_NAMES",
    "REFERENCE_NAMES",
    "SCALE_NAMES",
    "SOURCE_NAMES",
    "Backend",
    "Init",
    "Kind",
    "Mode",
    "Reference",
    "Scale",
    "Source",
    "names",
]


def names(table: Table, param: str) -> tuple[str, ...]:
    """The names the ``OneOf`` rule of ``param`` in ``table`` admits."""
    for constraint in table[param]:
        if isinstance(constraint, OneOf):
            return constraint.values
    raise LookupError(f"{param!r} has no OneOf rule")


MODE_NAMES = names(COLLECT_CONSTRAINTS, "mode")
SOURCE_NAMES = names(COLLECT_CONSTRAINTS, "source")
REFERENCE_NAMES = names(COLLECT_CONSTRAINTS, "reference")
KIND_NAMES = names(CORRUPT_CONSTRAINTS, "type")
METHOD_NAMES = names(ESTIMATOR_CONSTRAINTS, "method")
INIT_NAMES = names(ESTIMATOR_CONSTRAINTS, "init")
SCALE_NAMES = names(ESTIMATOR_CONSTRAINTS, "scale")
BACKEND_NAMES = names(ESTIMATOR_CONSTRAINTS, "backend")
#: the Jacobian sources of the servo: the estimators and the loop's own
ESTIMATOR_NAMES = names(SERVO_CONSTRAINTS, "estimator")

if TYPE_CHECKING:
    Mode = str
    Source = str
    Reference = str
    Kind = str
    Init = str
    Scale = str
    Backend = str
else:
    Mode = Literal[MODE_NAMES]
    Source = Literal[SOURCE_NAMES]
    Reference = Literal[REFERENCE_NAMES]
    Kind = Literal[KIND_NAMES]
    Init = Literal[INIT_NAMES]
    Scale = Literal[SCALE_NAMES]
    Backend = Literal[BACKEND_NAMES]

"""The grid of ``vmj servo-stats``: its outlier conditions and :class:`StatsOptions`.

A condition is memory outliers and live measurement outliers (marked ``live:``) of
:class:`~vmj.servo.options.ServoOptions`; :data:`STATS_CONSTRAINTS` the grid's rules.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from vmj.errors import ParameterError
from vmj.params import SEED, InstanceOf, Interval, Table, check, validate
from vmj.servo.options import (
    SERVO_CONSTRAINTS,
    InputError,
    OutlierSpec,
    ServoOptions,
    parse_outliers,
)

__all__ = [
    "DEFAULT_CONDITIONS",
    "DEFAULT_ESTIMATORS",
    "LIVE_PREFIX",
    "STATS_CONSTRAINTS",
    "Condition",
    "StatsOptions",
    "condition_name",
    "parse_condition",
    "parse_conditions",
]


DEFAULT_ESTIMATORS: tuple[str, ...] = ("lls", "irls-gm", "irls-bw", "broyden", "analytic")
DEFAULT_CONDITIONS = "none;occlusion:0.3@0"


#: the prefix of a live measurement outlier in a servo-stats condition
LIVE_PREFIX = "live:"


@dataclass(frozen=True)
class Condition:
    """One outlier condition of ``vmj servo-stats``: memory and live measurement outliers."""

    outliers: tuple[OutlierSpec, ...] = ()
    measurement_outliers: tuple[OutlierSpec, ...] = ()

    def __str__(self) -> str:
        items = [str(s) for s in self.outliers]
        items += [LIVE_PREFIX + str(s) for s in self.measurement_outliers]
        return ",".join(items) if items else "none"


def parse_condition(text: str, param: str = "conditions") -> Condition:
    """``"occlusion:0.3@60,live:mistracking:0.3@0"``: memory outliers, and live ones
    (measurement outliers) marked ``live:``; ``"none"``: clean."""
    if text.strip().lower() in ("", "none"):
        return Condition()
    memory, live = [], []
    for part in text.split(","):
        part = part.strip()
        if part.lower().startswith(LIVE_PREFIX):
            spec = part[len(LIVE_PREFIX) :].strip()
            if spec.lower() in ("", "none"):  # not a silent clean run
                raise InputError(
                    param, part, f"expected live:KIND:FRACTION@STEP after 'live:', got {part!r}"
                )
            live.append(spec)
        else:
            memory.append(part)
    return Condition(
        parse_outliers(",".join(memory), param) if memory else (),
        parse_outliers(",".join(live), param) if live else (),
    )


def parse_conditions(text: str) -> tuple[Condition, ...]:
    """``"none;occlusion:0.3@0;live:mistracking:0.3@0"``: conditions separated by ``;``."""
    parts = [p.strip() for p in str(text).split(";")]
    if not any(parts):
        raise ParameterError(
            "conditions", text, "at least one condition (e.g. 'none;occlusion:0.3@0')"
        )
    if not all(parts):
        raise ParameterError(
            "conditions", text, "conditions separated by single ';' (an empty item is no condition)"
        )
    conditions = tuple(parse_condition(p) for p in parts)
    names = [str(c) for c in conditions]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ParameterError("conditions", text, f"each condition once ({repeated[0]!r} repeats)")
    return conditions


def condition_name(condition: Condition) -> str:
    return str(condition)


#: the rules of :class:`StatsOptions` (each of ``estimators`` is a loop ``estimator``;
#: the shared loop options are :data:`vmj.servo.options.SERVO_CONSTRAINTS`)
STATS_CONSTRAINTS: Table = {
    "trials": [Interval(int, 1, None)],
    "estimators": [InstanceOf(tuple)],
    "conditions": [InstanceOf(tuple)],
    "controls": [InstanceOf(tuple)],
    "seed": SEED,
    "jobs": [Interval(int, 1, None)],
    "base": [InstanceOf(ServoOptions)],
}


@dataclass(frozen=True)
class StatsOptions:
    """The grid: estimators x conditions x controls x trials, and the shared loop options."""

    trials: int = 50
    estimators: tuple[str, ...] = DEFAULT_ESTIMATORS
    conditions: tuple[Condition, ...] = field(
        default_factory=lambda: parse_conditions(DEFAULT_CONDITIONS)
    )
    controls: tuple[str, ...] = ("plain",)
    seed: int = 0
    jobs: int = 1
    base: ServoOptions = field(default_factory=ServoOptions)

    def validate(self, n_joints: int) -> None:
        """:data:`STATS_CONSTRAINTS`, each estimator, and the loop options for ``n_joints``."""
        validate(
            {name: getattr(self, name) for name in self.__dataclass_fields__}, STATS_CONSTRAINTS
        )
        if not self.estimators:
            raise ParameterError("estimators", self.estimators, "at least one estimator")
        for e in self.estimators:
            check("estimators", e, SERVO_CONSTRAINTS["estimator"])
        if not self.conditions:
            raise ParameterError("conditions", self.conditions, "at least one condition")
        for c in self.conditions:
            if not isinstance(c, Condition):
                raise ParameterError("conditions", c, "a tuple of Condition")
        if not self.controls:
            raise ParameterError("controls", self.controls, "at least one control law")
        for law in self.controls:
            check("controls", law, SERVO_CONSTRAINTS["control"])
        self.base.validate(n_joints)

    def to_dict(self) -> dict[str, Any]:
        return {
            "trials": self.trials,
            "estimators": list(self.estimators),
            "conditions": [condition_name(c) for c in self.conditions],
            "controls": list(self.controls),
            "seed": self.seed,
            "servo_options": {
                k: v
                for k, v in self.base.to_dict().items()
                if k not in ("estimator", "outliers", "measurement_outliers", "control", "seed")
            },
        }

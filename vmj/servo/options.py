"""The options of one closed loop: their rules (one table), the outlier grammar, the names.

:class:`ServoOptions` holds every parameter of a run (all of them go into the
provenance through :meth:`ServoOptions.to_dict`).  Its rules are the table
:data:`SERVO_CONSTRAINTS` (:mod:`vmj.params`); the estimator's own parameters
(``k``, ``tol``, ``max_iter``, ``backend``) take their rule from the estimation
layer's :data:`vmj.estimation.params.ESTIMATOR_CONSTRAINTS`, and the data-dependent
rule for ``k`` is :func:`vmj.estimation.params.check_k`, so the servo, ``vmj
estimate`` and the library agree on it.

Pure: no I/O, nothing printed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, get_type_hints

from vmj.data.outliers import CORRUPT_CONSTRAINTS, KINDS
from vmj.errors import ParameterError
from vmj.estimation.models import MODEL_CHOICES
from vmj.estimation.norms import NORMS
from vmj.estimation.params import ESTIMATOR_CONSTRAINTS, METHODS, check_k
from vmj.params import SEED, InstanceOf, Interval, OneOf, Table, check, validate
from vmj.servo.control import (
    DIVERGENCE_CONSTRAINTS,
    LAW_CONSTRAINTS,
    LawSettings,
    parse_adaptive_gain,
    parse_damping,
)
from vmj.servo.filters import FILTER_CONSTRAINTS
from vmj.servo.registry import SOURCES, RegisteredSource
from vmj.servo.secant import SECANT_CONSTRAINTS
from vmj.sim.follow import TRACKING_DEFAULTS, check_following, follows, tracking_of, world_of
from vmj.sim.labels import LABEL_CONSTRAINTS
from vmj.sim.scene import CAMERA_HZ, SOURCE_CONSTRAINTS
from vmj.sim.trackers import TRACKER_CONSTRAINTS, TrackerOptions
from vmj.sim.world import WORLD_CONSTRAINTS, World

__all__ = [
    "CONTROLS",
    "ESTIMATORS",
    "MAX_STEPS",
    "MEMORY_ESTIMATORS",
    "NO_ESTIMATE",
    "OUTLIER_CONSTRAINTS",
    "SERVO_CONSTRAINTS",
    "STATUSES",
    "InputError",
    "OutlierSpec",
    "ServoOptions",
    "check_outlier_spec",
    "parse_outliers",
]

#: Jacobian sources of the loop, the names of :data:`vmj.servo.registry.SOURCES`: the
#: memory estimators, the online updates and filters, the exact J, the plugins
ESTIMATORS: tuple[str, ...] = tuple(SOURCES)
#: the estimators that learn from the visual-motor memory
MEMORY_ESTIMATORS: tuple[str, ...] = METHODS
#: the control laws: eq. (4) as the paper, or with per-marker M-estimator weights
CONTROLS: tuple[str, ...] = ("plain", "robust")
#: the most steps a run may be asked for (the run log holds one row per step: a
#: million rows is about half a gigabyte; at 60 Hz, 4.6 hours of servoing)
MAX_STEPS = 1_000_000
#: how a run ends
STATUSES: tuple[str, ...] = ("converged", "diverged", "lost", "max_steps")
#: status column value of a log row without an estimate (the final row)
NO_ESTIMATE = -1


class InputError(ParameterError):
    """A parameter's value broke a rule a table cannot state (a grammar, a pose).

    The message reads ``<name>: <problem>`` (``expected`` holds the problem); the CLI
    names the option instead through :meth:`message_for`, as for any
    :class:`~vmj.errors.ParameterError`.
    """

    def message_for(self, name: str) -> str:
        return f"{name}: {self.expected}"


# --------------------------------------------------------------------------- outliers

#: the rules of one outlier condition ``KIND:FRACTION@STEP`` (``kind``: the corruption's
#: rule, a name of the outlier registry :data:`vmj.data.outliers.KINDS`)
OUTLIER_CONSTRAINTS: Table = {
    "kind": CORRUPT_CONSTRAINTS["kind"],
    "fraction": [Interval(float, 0, 1)],
    "start": [Interval(int, 0, None)],
}


@dataclass(frozen=True)
class OutlierSpec:
    """``kind:fraction@step``: from ``step`` on, the estimator's data is corrupted."""

    kind: str
    fraction: float
    start: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.fraction:g}@{self.start}"


def check_outlier_spec(spec: OutlierSpec, param: str = "outliers") -> None:
    """:data:`OUTLIER_CONSTRAINTS`; a broken rule is an :class:`InputError` naming ``param``."""
    for name, constraints in OUTLIER_CONSTRAINTS.items():
        try:
            check(name, getattr(spec, name), constraints)
        except ParameterError as e:
            if name == "kind":
                problem = f"unknown kind {spec.kind!r}; choose {' or '.join(KINDS)}"
            else:
                problem = e.message_for("the start step" if name == "start" else f"the {name}")
            raise InputError(param, str(spec), problem) from None


def parse_outliers(text: str | None, param: str = "outliers") -> tuple[OutlierSpec, ...]:
    """``"occlusion:0.3@60"`` (several joined by commas; ``"none"`` or empty: none).

    A malformed condition is an :class:`InputError` naming ``param``.
    """
    if text is None or text.strip().lower() in ("", "none"):
        return ()
    specs = []
    for part in text.split(","):
        part = part.strip()
        try:
            kind, rest = part.split(":", 1)
            frac_text, step_text = rest.split("@", 1)
            fraction = float(frac_text)
            step = int(step_text)
        except ValueError:
            raise InputError(
                param, part, f"expected KIND:FRACTION@STEP (e.g. occlusion:0.3@60), got {part!r}"
            ) from None
        spec = OutlierSpec(kind.strip().lower(), fraction, step)
        check_outlier_spec(spec, param)
        specs.append(spec)
    return tuple(specs)


# --------------------------------------------------------------------------- the options

_POSITIVE = [Interval(float, 0, None, closed="neither")]
_FLAG = [InstanceOf(bool)]

#: the rule of every :class:`ServoOptions` field; a parameter another layer owns takes
#: that layer's rule (``k``: the estimator's rule without ``None``, the loop always asks
#: for K nearest neighbours; ``source``/``noise_px``: the feature source's; ``shift_px``:
#: the corruption's)
SERVO_CONSTRAINTS: Table = {
    "estimator": [RegisteredSource()],
    "k": [c for c in ESTIMATOR_CONSTRAINTS["k"] if c is not None],
    "steps": [Interval(int, 0, MAX_STEPS)],
    "seed": SEED,
    "gain": _POSITIVE,
    "max_step": _POSITIVE,
    "threshold_px": _POSITIVE,
    "source": SOURCE_CONSTRAINTS["source"],
    "noise_px": SOURCE_CONSTRAINTS["noise_px"],
    "outliers": [InstanceOf(tuple)],
    "shift_px": CORRUPT_CONSTRAINTS["shift_px"],
    "legs": [Interval(int, 1, None)],
    "probe_step": _POSITIVE,
    "alpha": SECANT_CONSTRAINTS["alpha"],
    "rho": SECANT_CONSTRAINTS["rho"],
    "warm_start": _FLAG,
    "diverge_window": DIVERGENCE_CONSTRAINTS["window"],
    "diverge_ratio": DIVERGENCE_CONSTRAINTS["ratio"],
    "diverge_margin_px": DIVERGENCE_CONSTRAINTS["margin"],
    "detect_divergence": _FLAG,
    "diverge_min_memory": DIVERGENCE_CONSTRAINTS["min_memory"],
    "tol": ESTIMATOR_CONSTRAINTS["tol"],
    "max_iter": ESTIMATOR_CONSTRAINTS["max_iter"],
    "backend": ESTIMATOR_CONSTRAINTS["backend"],
    "measurement_outliers": [InstanceOf(tuple)],
    "control": [OneOf(*CONTROLS)],
    "control_norm": [OneOf(*NORMS)],
    "control_scale_px": _POSITIVE,
    "reset_at": [Interval(int, 0, MAX_STEPS)],
    "weighting": ESTIMATOR_CONSTRAINTS["weighting"],
    "model": [OneOf(*MODEL_CHOICES)],
    **LAW_CONSTRAINTS,
    "acceleration_limits": _FLAG,
    **FILTER_CONSTRAINTS,
    "forget": SECANT_CONSTRAINTS["rho"],
    # the live tracker and the rendered world it looks at (the image source)
    **TRACKER_CONSTRAINTS,
    **LABEL_CONSTRAINTS,
    **{k: v for k, v in WORLD_CONSTRAINTS.items() if k in TRACKING_DEFAULTS},
}
_T = TRACKING_DEFAULTS
#: the fields the provenance records only when they differ from these values (a run of
#: an earlier version keeps its record)
_WHEN_SET: dict[str, Any] = {**_T, "acceleration_limits": False}


@dataclass(frozen=True)
class ServoOptions:
    """Every parameter of one run (all of them go into the provenance)."""

    estimator: str = "irls-gm"
    k: int = 200
    steps: int = 400
    seed: int = 0
    gain: float = 0.3
    max_step: float = 0.02
    threshold_px: float = 1.0
    source: str = "geometric"
    noise_px: float = 0.0
    outliers: tuple[OutlierSpec, ...] = ()
    shift_px: float = 100.0
    legs: int = 1
    probe_step: float = 0.01
    alpha: float = 1.0
    rho: float = 0.99
    warm_start: bool = True
    diverge_window: int = 10
    diverge_ratio: float = 2.0
    diverge_margin_px: float = 5.0
    detect_divergence: bool = True
    #: the divergence test is armed once a memory source holds this many pairs
    #: (:func:`vmj.servo.control.divergence_armed`)
    diverge_min_memory: int = 100
    tol: float = 1e-6
    max_iter: int = 100
    backend: str = "auto"
    measurement_outliers: tuple[OutlierSpec, ...] = ()
    control: str = "plain"
    control_norm: str = "bw"
    control_scale_px: float = 1.0
    reset_at: int = 0
    weighting: str = "pair"
    #: the memory estimator's local model (:data:`vmj.estimation.models.MODELS`), or
    #: ``auto``: chosen once on the starting memory (:func:`vmj.servo.sources.choose_model`)
    model: str = "linear"
    #: the control law's damping (:func:`vmj.servo.control.parse_damping`): ``auto``,
    #: ``0`` (the paper's pseudo-inverse) or a fixed ``mu`` (px/rad)
    damping: str = "auto"
    #: ``none`` (the constant ``gain``) or ViSP's adaptive gain ``L0,LINF,SLOPE``
    adaptive_gain: str = "none"
    #: the null-space joint-limit avoidance task's gain (0: off)
    joint_limit_gain: float = 0.0
    #: enforce the arm's joint acceleration limits over the camera's frame period
    #: (:attr:`vmj.sim.robots.RobotPreset.acceleration_limits`; off: velocity limits only)
    acceleration_limits: bool = False
    #: the online filters (:mod:`vmj.servo.filters`, ``docs/estimators.md``): the random
    #: walk's variance per entry of J and frame ((px/rad)^2), the feature noise (px^2),
    #: the correntropy kernel's bandwidth (whitened units), the fixed point's tolerance
    #: and passes; ``broyden-forget``'s forgetting factor
    process_noise: float = 1.0
    measurement_noise: float = 1.0
    kernel_bw: float = 20.0
    fpi_tol: float = 0.01
    fpi_max_iter: int = 100
    forget: float = 0.95
    #: the live tracker (:mod:`vmj.sim.trackers`), the labels' threshold, the rendered
    #: world (:class:`vmj.sim.world.World`, at the loop's 60 frames/s, the run's seed);
    #: recorded by :meth:`to_dict` only when set
    tracker: str = _T["tracker"]
    track_window: int | None = _T["track_window"]
    track_patch: int = _T["track_patch"]
    track_score: float = _T["track_score"]
    track_match: str = _T["track_match"]
    track_gray: int = _T["track_gray"]
    track_levels: int = _T["track_levels"]
    track_error: float = _T["track_error"]
    label_px: float = _T["label_px"]
    distractors: int = _T["distractors"]
    occluder: str = _T["occluder"]
    occluder_speed: float = _T["occluder_speed"]
    exposure_s: float = _T["exposure_s"]
    subframes: int = _T["subframes"]
    noise_gray: float = _T["noise_gray"]
    lighting: float = _T["lighting"]
    draw_arm: bool = _T["draw_arm"]

    def validate(self, n_joints: int | None = None) -> None:
        """Check every field (:data:`SERVO_CONSTRAINTS`) and each outlier condition.

        Given ``n_joints``, ``k`` must also pass :func:`vmj.estimation.params.check_k`
        (``N <= k``; the loop uses ``min(k, P)`` neighbours of a memory of ``P`` pairs).
        """
        validate(
            {name: getattr(self, name) for name in self.__dataclass_fields__}, SERVO_CONSTRAINTS
        )
        for param in ("outliers", "measurement_outliers"):
            for spec in getattr(self, param):
                if not isinstance(spec, OutlierSpec):
                    raise ParameterError(param, spec, "a tuple of OutlierSpec")
                check_outlier_spec(spec, param)
        parse_adaptive_gain(self.adaptive_gain)
        if self.reset_at > 0 and self.legs > 1:
            raise ParameterError(
                "reset_at", self.reset_at, "0 when legs > 1 (a reset makes the second leg)"
            )
        if n_joints is not None:
            check_k(self.k, n_joints, model=self.model)
        self.tracking.validate()
        _ = self.world  # the world's own rule (an exposure within a frame)
        check_following(self.source, self.tracking, None, "uniform", 1, given_poses=True)

    @property
    def tracking(self) -> TrackerOptions:
        return tracking_of(self)

    @property
    def world(self) -> World:
        return world_of(self, CAMERA_HZ, self.seed)

    @property
    def live_tracker(self) -> bool:
        """The loop sees what a tracker with state reports in the rendered world."""
        return self.source == "image" and follows(self)

    @classmethod
    def plan_keys(cls) -> dict[str, tuple[Any, Any]]:
        """The fields by name as ``vmj servo`` takes them: ``(type, default)`` each.

        ``k`` is typed as text (one value a run), the outlier conditions as their
        grammar's text (:func:`parse_outliers`); the others are the fields.  The keys of
        a sweep plan's ``[servo]`` section (:mod:`vmj.study.keys`).
        """
        hints, d = get_type_hints(cls), cls()
        keys = {n: (hints[n], getattr(d, n)) for n in cls.__dataclass_fields__}
        keys["k"] = (str, str(d.k))
        for name in ("outliers", "measurement_outliers"):
            keys[name] = (str | None, None)
        return keys

    def to_dict(self) -> dict[str, Any]:
        d = {
            k: getattr(self, k)
            for k in self.__dataclass_fields__
            if k not in _WHEN_SET or getattr(self, k) != _WHEN_SET[k]
        }
        d["outliers"] = [str(o) for o in self.outliers]
        d["measurement_outliers"] = [str(o) for o in self.measurement_outliers]
        return d

    def law(self) -> LawSettings:
        """The control law's damping, adaptive gain and null-space task."""
        return LawSettings(
            parse_damping(self.damping),
            parse_adaptive_gain(self.adaptive_gain),
            float(self.joint_limit_gain),
        )

    @property
    def n_legs(self) -> int:
        """Legs of a run: ``legs``, or two with a reset (``reset_at > 0``)."""
        return 2 if self.reset_at > 0 else self.legs

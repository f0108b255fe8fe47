"""The options of ``vmj servo`` that are its own (shared ones: :mod:`vmj.cli._options`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer

from vmj.estimation.norms import NORMS
from vmj.estimation.params import WEIGHTINGS
from vmj.servo.options import CONTROLS, ServoOptions

if TYPE_CHECKING:
    Control = str
    ControlNorm = str
    Weighting = str
else:
    Control = Literal[CONTROLS]
    ControlNorm = Literal[tuple(NORMS)]
    Weighting = Literal[WEIGHTINGS]

__all__ = [
    "AccelerationLimits",
    "Alpha",
    "ControlNormOption",
    "ControlOption",
    "ControlScale",
    "DetectDivergence",
    "DivergeMargin",
    "DivergeMinMemory",
    "DivergeRatio",
    "DivergeWindow",
    "Forget",
    "FpiMaxIter",
    "FpiTol",
    "Goal",
    "HalfWidth",
    "KernelBw",
    "ListScenarios",
    "MeasurementNoise",
    "MeasurementOutliers",
    "Outliers",
    "Output",
    "Plot",
    "ProbeStep",
    "ProcessNoise",
    "Region",
    "RequireConverged",
    "ResetAt",
    "Rho",
    "ScenarioOption",
    "Seed",
    "Start",
    "WarmStart",
    "WeightingOption",
]

_D = ServoOptions()


def _opt(help: str, *names: str) -> Any:
    return typer.Option(*names, help=help)


Seed = Annotated[int, _opt("Seed of every random draw (start/goal, noise, outliers).")]
Start = Annotated[
    str | None, _opt("Start joint vector (comma list, rad); default: drawn from the region.")
]
Goal = Annotated[
    str | None, _opt("Goal joint vector (comma list, rad); default: drawn from the region.")
]
Outliers = Annotated[
    str | None,
    _opt("Memory outliers KIND:FRACTION@STEP, e.g. occlusion:0.3@60 (comma list): what the "
         "estimator stores is corrupted."),
]  # fmt: skip
MeasurementOutliers = Annotated[
    str | None,
    _opt("Live outliers KIND:FRACTION@STEP (kinds of vmj corrupt): from STEP, each frame the "
         "controller sees is corrupted with probability FRACTION.", "--measurement-outliers"),
]  # fmt: skip
ControlOption = Annotated[
    Control,
    _opt("plain: eq. (4); robust: dq = -gain (W J)^+ W (s - s*), M-estimator marker weights.",
         "--control"),
]  # fmt: skip
ControlNormOption = Annotated[
    ControlNorm, _opt("M-estimator of the robust control's weights.", "--control-norm")
]
ControlScale = Annotated[
    float, _opt("Smallest residual scale of the robust weights (px).", "--control-scale-px")
]
ResetAt = Annotated[
    int, _opt("Put the arm back at the start at this step (0: never; makes 2 legs).", "--reset-at")
]
WeightingOption = Annotated[
    Weighting, _opt("Weighting of the memory estimator's IRLS (irls-* only).", "--weighting")
]
ScenarioOption = Annotated[
    str | None,
    _opt("A named scenario (see --list-scenarios) or a scenario .toml file; options given "
         "here override it; without --memory it babbles its memory. A name with --robot R "
         "is the arm's own scenario NAME-R when there is one for its camera.", "--scenario"),
]  # fmt: skip
RequireConverged = Annotated[
    bool, _opt("Exit with status 1 when the run did not converge.", "--require-converged")
]
ProbeStep = Annotated[
    float,
    _opt("Orthogonal probing motion (rad): initial J of broyden/rls, and an empty memory.",
         "--probe-step"),
]  # fmt: skip
Alpha = Annotated[float, _opt("Broyden step alpha in (0, 1].")]
Rho = Annotated[float, _opt("RLS forgetting factor in (0, 1].")]
Forget = Annotated[float, _opt("broyden-forget's forgetting factor in (0, 1].")]
ProcessNoise = Annotated[
    float, _opt("kf/mckf/rmckf: random-walk variance of each J entry a frame ((px/rad)^2).")
]
MeasurementNoise = Annotated[
    float, _opt("kf/mckf/rmckf: feature noise variance (px^2).", "--measurement-noise")
]
KernelBw = Annotated[float, _opt("mckf/rmckf: correntropy kernel bandwidth (whitened).")]
FpiTol = Annotated[float, _opt("mckf/rmckf: fixed point's relative tolerance.")]
FpiMaxIter = Annotated[int, _opt("mckf/rmckf: most fixed-point passes a step.")]
WarmStart = Annotated[
    bool, _opt("IRLS starts from the previous step's J.", "--warm-start/--no-warm-start")
]
DivergeWindow = Annotated[int, _opt("Divergence window W (steps).", "--diverge-window")]
DivergeRatio = Annotated[
    float,
    _opt("Diverged when the window's median error > ratio * best earlier error + margin.",
         "--diverge-ratio"),
]  # fmt: skip
DivergeMargin = Annotated[float, _opt("Margin of the divergence test (px).", "--diverge-margin-px")]
AccelerationLimits = Annotated[
    bool,
    _opt(
        "Enforce the arm's joint acceleration limits (the robot preset's, over the camera's "
        "frame period; without: its velocity limits only).",
        "--acceleration-limits/--no-acceleration-limits",
    ),
]
DivergeMinMemory = Annotated[
    int, _opt("Divergence test armed once the memory holds N pairs.", "--diverge-min-memory")
]
DetectDivergence = Annotated[
    bool, _opt("End diverging runs early.", "--detect-divergence/--no-detect-divergence")
]
Region = Annotated[
    str | None, _opt("Nominal pose of the region start/goal are drawn from (comma list).")
]
HalfWidth = Annotated[str | None, _opt("Half-widths of that region (comma list, rad).")]
Plot = Annotated[
    Path | None, _opt("Also draw the Figure 7/8 style figure (.png, .svg, .pdf).", "--plot")
]


def _list_scenarios(value: bool) -> None:
    """``--list-scenarios``: one line a scenario on stdout, then exit."""
    if not value:
        return
    from vmj.servo.scenarios import list_scenarios

    for s in list_scenarios():
        print(f"{s.name}\t{s.description}")
    raise typer.Exit(0)


ListScenarios = Annotated[
    bool,
    typer.Option("--list-scenarios", help="List the named scenarios and exit.",
                 is_eager=True, expose_value=False, callback=_list_scenarios),
]  # fmt: skip
Output = Annotated[Path, _opt("Run log to write (Parquet, one row per step).", "-o", "--output")]

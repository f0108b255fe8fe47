"""Options that several commands share: one name, one type, one help per concept.

A command declares such a parameter with the alias (``k: KList = None``), so
``--k`` is the same comma list in ``vmj estimate``, ``vmj servo`` and ``vmj
servo-stats``, and ``--backend`` the same choice wherever it appears.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer

from vmj.cli._choices import METHOD_NAMES, Backend
from vmj.cli._common import complete_names

__all__ = [
    "ActiveJoints",
    "AdaptiveGainOption",
    "BackendOption",
    "BaseLink",
    "CameraOption",
    "DampingOption",
    "Distractors",
    "DrawArm",
    "EstimatorList",
    "ExposureS",
    "Fps",
    "Gain",
    "JointLimitGain",
    "JointSpeed",
    "JsonOption",
    "KList",
    "LabelPx",
    "Legs",
    "Lighting",
    "MaxIter",
    "MaxStep",
    "MemoryPath",
    "MethodList",
    "ModelOption",
    "NoiseGray",
    "NoisePx",
    "OccluderOption",
    "OccluderSpeed",
    "OptionalKList",
    "Quiet",
    "RobotOption",
    "ServoModelOption",
    "ShiftPx",
    "SourceOption",
    "Steps",
    "Subframes",
    "ThresholdPx",
    "TipLink",
    "Tol",
    "TrackError",
    "TrackGray",
    "TrackLevels",
    "TrackMatchOption",
    "TrackPatch",
    "TrackScore",
    "TrackWindow",
    "TrackerOption",
]

#: ``--json``: one JSON document on stdout (:func:`vmj.cli._common.emit_json`)
JsonOption = Annotated[bool, typer.Option("--json", help="Print a JSON summary on stdout.")]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress or summary on stderr.")]
_K = typer.Option(
    "--k",
    metavar="<int,...>",
    help="Nearest neighbours K, a comma list (vmj servo and servo-stats: one value).",
)
KList = Annotated[str, _K]
#: ``--k`` where leaving it out means more than a default (``vmj estimate``: or a radius)
OptionalKList = Annotated[str | None, _K]
Tol = Annotated[float, typer.Option(help="IRLS stops when ||dJ||_F <= tol ||J||_F.")]
MaxIter = Annotated[int, typer.Option("--max-iter", help="IRLS iteration cap.")]
BackendOption = Annotated[
    Backend,
    typer.Option(
        "--backend", help="IRLS kernel; auto: numba for big batches and in the servo, else numpy."
    ),
]
if TYPE_CHECKING:
    _Model = str
else:
    from vmj.estimation.models import MODEL_CHOICES

    _Model = Literal[MODEL_CHOICES]
#: ``--model``: the local model of the memory estimator (vmj.estimation.models)
ModelOption = Annotated[
    _Model,
    typer.Option(
        "--model",
        help="Local model: linear (the paper, ds = J dq), affine (+ intercept), quadratic, "
        "cubic (+ terms of that order in dq); auto: chosen on the memory with K.",
    ),
]
#: ``--model`` of the closed loop (one model for the whole run)
ServoModelOption = Annotated[
    _Model,
    typer.Option(
        "--model",
        help="Local model of the memory estimator: linear (the paper), affine, quadratic, "
        "cubic; auto: chosen once on the starting memory with K (as vmj estimate's).",
    ),
]
NoisePx = Annotated[float, typer.Option("--noise-px", help="Gaussian pixel noise (std, px).")]
#: the trackers' parameters (:class:`vmj.sim.trackers.TrackerOptions`) and the labels'
TrackWindow = Annotated[
    int | None,
    typer.Option(
        help="Tracker's search window side, px (klt: LK window); default: the tracker's own."
    ),
]
TrackPatch = Annotated[int, typer.Option(help="Template side (px) of the template tracker.")]
TrackScore = Annotated[
    float, typer.Option(help="Template tracker: the least match score accepted (-1 .. 1).")
]
TrackGray = Annotated[int, typer.Option(help="Dot tracker: pixels darker than this are dots.")]
TrackLevels = Annotated[int, typer.Option(help="KLT tracker: pyramid levels above the image.")]
TrackError = Annotated[float, typer.Option(help="KLT tracker: the largest LK error accepted.")]
LabelPx = Annotated[
    float,
    typer.Option(help="Labels: a report farther than this (px) from the truth is an outlier."),
]
JointSpeed = Annotated[
    float | None,
    typer.Option(
        help="Babble one continuous path, each joint at most this fast (rad/s); "
        "consecutive rows are consecutive frames."
    ),
]
Fps = Annotated[float, typer.Option(help="Camera frame rate of the path (frames/s).")]
#: the rendered world's parts (:class:`vmj.sim.world.World`), each off by default
Distractors = Annotated[
    int, typer.Option(help="Markers of unused ids placed near the board (rendered world).")
]
OccluderSpeed = Annotated[float, typer.Option(help="The occluder's speed (px per frame).")]
ExposureS = Annotated[
    float, typer.Option(help="Exposure (s) for motion blur over sub-frames; 0: sharp.")
]
Subframes = Annotated[int, typer.Option(help="Sub-frames averaged over the exposure.")]
NoiseGray = Annotated[float, typer.Option(help="Image noise (gray levels, std).")]
Lighting = Annotated[float, typer.Option(help="Relative amplitude of a slow lighting drift.")]
DrawArm = Annotated[
    bool, typer.Option(help="Draw the arm's links and gripper, hiding what they cover.")
]
ShiftPx = Annotated[float, typer.Option("--shift-px", help="Mistracking displacement (px).")]
MemoryPath = Annotated[
    Path | None, typer.Option("--memory", help="Starting visual-motor memory (Parquet).")
]
Steps = Annotated[
    int, typer.Option(help="Most control steps (a run ends early when it converges).")
]
Gain = Annotated[float, typer.Option(help="lambda of eq. (4).")]
MaxStep = Annotated[float, typer.Option("--max-step", help="Per-step clamp on max|dq_j| (rad).")]
DampingOption = Annotated[
    str,
    typer.Option(
        "--damping",
        help="Damped least squares: auto (damping from the smallest singular value of the "
        "6-DOF task), auto-all (every direction kept, damped from the smallest singular "
        "value), 0 (the plain pseudo-inverse), or a fixed damping (px/rad).",
    ),
]
AdaptiveGainOption = Annotated[
    str,
    typer.Option(
        "--adaptive-gain",
        metavar="<L0,LINF,SLOPE>|none",
        help="ViSP's adaptive gain of ||s - s*||_inf (px) instead of --gain: L0 at 0, LINF "
        "at infinity, slope SLOPE at 0.",
    ),
]
JointLimitGain = Annotated[
    float,
    typer.Option(
        "--joint-limit-gain",
        help="Redundant arms: joint-limit avoidance in the null space of J, this gain (0: off).",
    ),
]
ThresholdPx = Annotated[
    float, typer.Option("--threshold-px", help="Converged when ||s - s*|| is below this (px).")
]
Legs = Annotated[
    int,
    typer.Option(
        help="Servo start->goal this many times; after each convergence the arm "
        "is put back at the start."
    ),
]

#: the chain of a robot given as a URDF file
BaseLink = Annotated[
    str | None,
    typer.Option("--base-link", help="URDF robot: the chain's base link (default: the root)."),
]
TipLink = Annotated[
    str | None,
    typer.Option(
        "--tip-link", help="URDF robot: the chain's tip (default: the end of the longest chain)."
    ),
]
ActiveJoints = Annotated[
    str | None,
    typer.Option(
        "--active-joints",
        metavar="<name,...>",
        help="URDF robot: the joints that move (comma list; default: every revolute joint "
        "of the chain); the others are held in the middle of their limits.",
    ),
]


def _estimator_option(names: tuple[str, ...]) -> Any:
    """``--estimator``: a comma list of ``names`` (listed in ``--help``, completed)."""
    return typer.Option(
        "--estimator",
        metavar="<name,...>",
        help=f"Comma list of: {', '.join(names)}.",
        autocompletion=complete_names(names),
    )


#: ``vmj estimate``: the estimators of the library
MethodList = Annotated[str, _estimator_option(METHOD_NAMES)]

#: ``--distortion K1,K2``: the lens's radial distortion (absent: none, today's pinhole)
Distortion = Annotated[
    str | None,
    typer.Option(
        "--distortion",
        metavar="K1,K2",
        help="The lens's radial distortion k1,k2 (Brown's model, as OpenCV's; each in "
        "[-1, 1], the image not folded over); applied by the renderer, the geometric "
        "source and the exact J alike. Default: none.",
    ),
]

if TYPE_CHECKING:
    #: ``vmj servo`` (one of them) and ``vmj servo-stats``: every Jacobian source of the loop
    EstimatorList = str
    #: ``--source``: geometric or image features
    SourceOption = str
    #: ``--camera``: eye-in-hand or eye-to-hand
    CameraOption = str
    #: ``--robot``: a preset's name or a URDF file
    RobotOption = str
    #: ``--tracker``: how the image source follows the markers
    TrackerOption = str
    #: ``--track-match``: the template tracker's score
    TrackMatchOption = str
    #: ``--occluder``: what crosses the view
    OccluderOption = str


def __getattr__(name: str) -> Any:
    """The options whose choices come from the servo's and the simulator's tables.

    Built on first use, so a command without them (``vmj estimate``) does not load
    those layers.
    """
    from vmj.cli import _choices

    if name == "EstimatorList":
        value: Any = Annotated[str, _estimator_option(_choices.ESTIMATOR_NAMES)]
    elif name == "SourceOption":
        value = Annotated[
            _choices.Source,
            typer.Option(
                "--source",
                help="Features: geometric (exact projection) or image (render + track).",
            ),
        ]
    elif name == "RobotOption":
        from vmj.sim.robots import robot_names

        presets = robot_names()
        value = Annotated[
            str,
            typer.Option(
                "--robot",
                help=f"Robot: a preset ({', '.join(presets)}) or the path of a .urdf file.",
                autocompletion=complete_names(presets),
            ),
        ]
    elif name == "CameraOption":
        value = Annotated[
            _choices.Camera,
            typer.Option(
                "--camera",
                help="Camera: hand (eye-in-hand, on the tool) or world (eye-to-hand: a fixed "
                "camera watching a board on the tool).",
            ),
        ]
    elif name == "TrackerOption":
        from vmj.sim.trackers import TRACKERS

        value = Annotated[
            _choices.Tracker,
            typer.Option(
                "--tracker",
                help="Image source's tracker: "
                + "; ".join(f"{k.name}: {k.help}" for k in TRACKERS.values())
                + ". The stateful ones search only near where they last saw a marker (their "
                "window): keep a frame's motion (--joint-speed, vmj servo's --max-step) "
                "within it; vmj servo's default --max-step 0.02 outruns them, "
                "docs/natural-outliers.md runs the loop at 0.005.",
            ),
        ]
    elif name == "OccluderOption":
        value = Annotated[
            _choices.Occluder,
            typer.Option("--occluder", help="An occluder crossing the view (rendered world)."),
        ]
    elif name == "TrackMatchOption":
        value = Annotated[
            _choices.TrackMatch,
            typer.Option("--track-match", help="Template tracker's score: ncc or 1 - SSD."),
        ]
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value

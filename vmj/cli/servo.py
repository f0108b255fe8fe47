"""``vmj servo``: one closed-loop uncalibrated visual servoing run."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from vmj.cli._common import (
    command,
    info,
    one_value,
    parse_floats,
    parse_ints,
    progress_bar,
    read_memory,
    split_list,
)
from vmj.cli._options import (
    BackendOption,
    EstimatorList,
    Gain,
    KList,
    Legs,
    MaxIter,
    MaxStep,
    MemoryPath,
    NoisePx,
    Quiet,
    ShiftPx,
    SourceOption,
    Steps,
    ThresholdPx,
    Tol,
)
from vmj.servo.options import ServoOptions
from vmj.sim.scene import CAMERA_HZ, Scene, build_scene

if TYPE_CHECKING:
    from vmj._types import Array

__all__ = ["app", "servo_command"]

app = typer.Typer()

_D = ServoOptions()


def _opt(help: str, *names: str) -> Any:
    return typer.Option(*names, help=help)


Start = Annotated[
    str | None, _opt("Start joint vector (comma list, rad); default: drawn from the region.")
]
Goal = Annotated[
    str | None, _opt("Goal joint vector (comma list, rad); default: drawn from the region.")
]
Outliers = Annotated[
    str | None, _opt("KIND:FRACTION@STEP, e.g. occlusion:0.3@60 or mistracking:0.2@0 (comma list).")
]
ProbeStep = Annotated[
    float,
    _opt("Orthogonal probing motion (rad): initial J of broyden/rls, and an empty memory.",
         "--probe-step"),
]  # fmt: skip
Alpha = Annotated[float, _opt("Broyden step alpha in (0, 1].")]
Rho = Annotated[float, _opt("RLS forgetting factor in (0, 1].")]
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
DetectDivergence = Annotated[
    bool, _opt("End diverging runs early.", "--detect-divergence/--no-detect-divergence")
]
Region = Annotated[
    str | None, _opt("Nominal pose of the region start/goal are drawn from (comma list).")
]
HalfWidth = Annotated[str | None, _opt("Half-widths of that region (comma list, rad).")]
Plot = Annotated[Path | None, _opt("Also draw the Figure 7/8 style PNG of this run.", "--plot")]
Output = Annotated[Path, _opt("Run log to write (Parquet, one row per step).", "-o", "--output")]


@command(app, "servo", options={"method": "--estimator"})
def servo_command(
    output: Output,
    memory: MemoryPath = None,
    estimator: EstimatorList = _D.estimator,
    k: KList = str(_D.k),
    steps: Steps = _D.steps,
    seed: Annotated[
        int, _opt("Seed of every random draw (start/goal, noise, outliers).")
    ] = _D.seed,
    start: Start = None,
    goal: Goal = None,
    outliers: Outliers = None,
    shift_px: ShiftPx = _D.shift_px,
    gain: Gain = _D.gain,
    max_step: MaxStep = _D.max_step,
    threshold_px: ThresholdPx = _D.threshold_px,
    source: SourceOption = _D.source,
    noise_px: NoisePx = _D.noise_px,
    legs: Legs = _D.legs,
    probe_step: ProbeStep = _D.probe_step,
    alpha: Alpha = _D.alpha,
    rho: Rho = _D.rho,
    warm_start: WarmStart = _D.warm_start,
    diverge_window: DivergeWindow = _D.diverge_window,
    diverge_ratio: DivergeRatio = _D.diverge_ratio,
    diverge_margin_px: DivergeMargin = _D.diverge_margin_px,
    detect_divergence: DetectDivergence = _D.detect_divergence,
    tol: Tol = _D.tol,
    max_iter: MaxIter = _D.max_iter,
    backend: BackendOption = _D.backend,
    nominal: Region = None,
    half_width: HalfWidth = None,
    plot: Plot = None,
    quiet: Quiet = False,
) -> None:
    """Closed-loop uncalibrated visual servoing with the online visual-motor memory (eq. 4).

    Without --memory the memory starts empty; min(K, memory size) neighbours are used.
    """
    from vmj.data import io
    from vmj.servo.options import parse_outliers

    opts = ServoOptions(
        estimator=one_value(
            split_list(estimator, "--estimator", unique=True), "--estimator", "servo", "estimator"
        ),
        k=one_value(parse_ints(k, "--k"), "--k", "servo", "K"),
        steps=steps,
        seed=seed,
        gain=gain,
        max_step=max_step,
        threshold_px=threshold_px,
        source=source,
        noise_px=noise_px,
        outliers=parse_outliers(outliers),
        shift_px=shift_px,
        legs=legs,
        probe_step=probe_step,
        alpha=alpha,
        rho=rho,
        warm_start=warm_start,
        diverge_window=diverge_window,
        diverge_ratio=diverge_ratio,
        diverge_margin_px=diverge_margin_px,
        detect_divergence=detect_divergence,
        tol=tol,
        max_iter=max_iter,
        backend=backend,
    )
    scene = build_scene(
        parse_floats(nominal, "--nominal"), parse_floats(half_width, "--half-width")
    )
    opts.validate(scene.n_joints)
    io.check_writable(output)
    if plot is not None:
        io.check_writable(plot)
    _run(scene, opts, output, plot, memory, parse_floats(start, "--start"),
         parse_floats(goal, "--goal"), quiet)  # fmt: skip


def _run(
    scene: Scene,
    opts: ServoOptions,
    output: Path,
    plot: Path | None,
    memory: Path | None,
    start: Array | None,
    goal: Array | None,
    quiet: bool,
) -> None:
    """Run the loop, write its log (and figure), print the summary line."""
    from vmj.data import io
    from vmj.servo.loop import servo

    mem, inputs, parents = read_memory(memory, scene) if memory is not None else (None, {}, [])
    show = not quiet and opts.source == "image"
    with progress_bar(f"servo ({opts.source})", opts.steps + 1, enabled=show) as advance:
        result = servo(scene, opts, start, goal, mem, progress=advance)
    step = {
        "step": "servo",
        "seed": opts.seed,
        "options": opts.to_dict(),
        "feature_source": opts.source,
        "scene": scene.to_dict(),
        "inputs": inputs,
        "result": result.summary,
    }
    io.write_table(output, result.log, io.provenance(step, parents))
    if plot is not None:
        from vmj.report.servo_plot import curve_from_table, plot_runs

        plot_runs([curve_from_table(result.log, io.provenance(step))], plot)
    info(_summary_line(output, result.summary, result.timing), quiet)


def _summary_line(path: Path | None, summary: dict[str, Any], timing: dict[str, float]) -> str:
    legs = summary["leg_steps"]
    leg_text = f" (legs: {', '.join(map(str, legs))} steps)" if len(legs) > 1 else ""
    return (
        f"servo {summary['estimator']}: {summary['status']} after {summary['steps']} steps"
        f"{leg_text} ({summary['steps'] / CAMERA_HZ:.2f} s at {CAMERA_HZ:g} Hz); image error "
        f"{summary['initial_image_error_px']:.1f} -> {summary['final_image_error_px']:.2f} px, "
        f"position error {1e3 * summary['final_position_error_m']:.2f} mm; "
        f"memory {summary['memory_size_start']} -> "
        f"{summary['memory_size_end']} pairs; {timing['steps_per_s']:.0f} steps/s, estimator "
        f"{timing['estimator_ms_per_step']:.3f} ms/step" + (f"; wrote {path}" if path else "")
    )

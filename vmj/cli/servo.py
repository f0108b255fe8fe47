"""``vmj servo``: one closed-loop uncalibrated visual servoing run."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer

from vmj.cli import _options as _o
from vmj.cli._common import (
    command,
    emit_json,
    info,
    kernel_note,
    one_value,
    parse_floats,
    parse_ints,
    progress_bar,
    read_memory,
    split_list,
)
from vmj.cli._options import (
    ActiveJoints,
    AdaptiveGainOption,
    BackendOption,
    BaseLink,
    CameraOption,
    DampingOption,
    Distortion,
    EstimatorList,
    Gain,
    JointLimitGain,
    JsonOption,
    KList,
    Legs,
    MaxIter,
    MaxStep,
    MemoryPath,
    NoisePx,
    Quiet,
    RobotOption,
    ServoModelOption,
    ShiftPx,
    SourceOption,
    Steps,
    ThresholdPx,
    TipLink,
    Tol,
)
from vmj.cli._robot import scene_robot
from vmj.cli._servo_options import (
    AccelerationLimits,
    Alpha,
    ControlNormOption,
    ControlOption,
    ControlScale,
    DetectDivergence,
    DivergeMargin,
    DivergeMinMemory,
    DivergeRatio,
    DivergeWindow,
    Forget,
    FpiMaxIter,
    FpiTol,
    Goal,
    HalfWidth,
    KernelBw,
    ListScenarios,
    MeasurementNoise,
    MeasurementOutliers,
    Outliers,
    Output,
    Plot,
    ProbeStep,
    ProcessNoise,
    Region,
    RequireConverged,
    ResetAt,
    Rho,
    ScenarioOption,
    Seed,
    Start,
    WarmStart,
    WeightingOption,
)
from vmj.servo.options import ServoOptions
from vmj.sim.robots import DEFAULT_ROBOT
from vmj.sim.scene import CAMERA_HZ, Scene, build_scene, lens_distortion

if TYPE_CHECKING:
    from vmj._types import Array
    from vmj.servo.loop import ServoResult
    from vmj.servo.scenarios import Scenario

__all__ = ["app", "servo_command"]

app = typer.Typer()

_D = ServoOptions()


@command(
    app,
    "servo",
    options={"method": "--estimator"},
    inputs=("memory",),
    outputs=("output", "plot"),
)
def servo_command(
    ctx: typer.Context,
    output: Output,
    memory: MemoryPath = None,
    scenario: ScenarioOption = None,
    list_scenarios: ListScenarios = False,
    estimator: EstimatorList = _D.estimator,
    k: KList = str(_D.k),
    steps: Steps = _D.steps,
    seed: Seed = _D.seed,
    start: Start = None,
    goal: Goal = None,
    outliers: Outliers = None,
    measurement_outliers: MeasurementOutliers = None,
    shift_px: ShiftPx = _D.shift_px,
    control: ControlOption = _D.control,
    control_norm: ControlNormOption = _D.control_norm,
    control_scale_px: ControlScale = _D.control_scale_px,
    gain: Gain = _D.gain,
    max_step: MaxStep = _D.max_step,
    damping: DampingOption = _D.damping,
    adaptive_gain: AdaptiveGainOption = _D.adaptive_gain,
    joint_limit_gain: JointLimitGain = _D.joint_limit_gain,
    acceleration_limits: AccelerationLimits = _D.acceleration_limits,
    threshold_px: ThresholdPx = _D.threshold_px,
    source: SourceOption = _D.source,
    noise_px: NoisePx = _D.noise_px,
    legs: Legs = _D.legs,
    reset_at: ResetAt = _D.reset_at,
    probe_step: ProbeStep = _D.probe_step,
    alpha: Alpha = _D.alpha,
    rho: Rho = _D.rho,
    forget: Forget = _D.forget,
    process_noise: ProcessNoise = _D.process_noise,
    measurement_noise: MeasurementNoise = _D.measurement_noise,
    kernel_bw: KernelBw = _D.kernel_bw,
    fpi_tol: FpiTol = _D.fpi_tol,
    fpi_max_iter: FpiMaxIter = _D.fpi_max_iter,
    warm_start: WarmStart = _D.warm_start,
    diverge_window: DivergeWindow = _D.diverge_window,
    diverge_ratio: DivergeRatio = _D.diverge_ratio,
    diverge_margin_px: DivergeMargin = _D.diverge_margin_px,
    detect_divergence: DetectDivergence = _D.detect_divergence,
    diverge_min_memory: DivergeMinMemory = _D.diverge_min_memory,
    tol: Tol = _D.tol,
    max_iter: MaxIter = _D.max_iter,
    backend: BackendOption = _D.backend,
    weighting: WeightingOption = _D.weighting,
    model: ServoModelOption = _D.model,
    tracker: _o.TrackerOption = _D.tracker,
    track_window: _o.TrackWindow = _D.track_window,
    track_patch: _o.TrackPatch = _D.track_patch,
    track_score: _o.TrackScore = _D.track_score,
    track_match: _o.TrackMatchOption = _D.track_match,
    track_gray: _o.TrackGray = _D.track_gray,
    track_levels: _o.TrackLevels = _D.track_levels,
    track_error: _o.TrackError = _D.track_error,
    label_px: _o.LabelPx = _D.label_px,
    distractors: _o.Distractors = _D.distractors,
    occluder: _o.OccluderOption = _D.occluder,
    occluder_speed: _o.OccluderSpeed = _D.occluder_speed,
    exposure_s: _o.ExposureS = _D.exposure_s,
    subframes: _o.Subframes = _D.subframes,
    noise_gray: _o.NoiseGray = _D.noise_gray,
    lighting: _o.Lighting = _D.lighting,
    draw_arm: _o.DrawArm = _D.draw_arm,
    nominal: Region = None,
    half_width: HalfWidth = None,
    robot: RobotOption = DEFAULT_ROBOT,
    base_link: BaseLink = None,
    tip_link: TipLink = None,
    active_joints: ActiveJoints = None,
    camera: CameraOption = "hand",
    distortion: Distortion = None,
    plot: Plot = None,
    json_out: JsonOption = False,
    require_converged: RequireConverged = False,
    quiet: Quiet = False,
) -> None:
    """Closed-loop uncalibrated visual servoing with the online visual-motor memory (eq. 4).

    Without --memory the memory starts empty (a --scenario babbles its own); min(K,
    memory size) neighbours are used.  --json prints one JSON object on stdout: status,
    steps, final_image_error_px (the true error, the log's last row),
    final_position_error_m, estimator, control, scenario, seed, wall_time_s, ...
    Exit status: 0 when the run completed, whatever its ending; with
    --require-converged, 1 when it did not converge; 2 for an error.
    """
    from vmj.data import io

    explicit = _explicit(dict(locals()))
    if plot is not None:
        io.figure_format(plot)
    lens = lens_distortion(parse_floats(distortion, "--distortion"))
    arm: dict[str, Any] = {
        "robot": scene_robot(robot, base_link, tip_link, active_joints),
        "camera": camera,
        **lens,
    }
    sc = _scenario(scenario, {n: arm[n] for n in _given(ctx, {"robot", "camera"})} | lens)
    # with a scenario, its file gives what the command line does not
    given = {n: getattr(explicit, n) for n in _given(ctx, _FIELDS)}
    opts = sc.servo_options(given) if sc else explicit
    scene = _scene(sc, nominal, half_width, arm)
    opts.validate(scene.n_joints)
    io.check_writable(output)
    if plot is not None:
        io.check_writable(plot)
    poses = (_pose(start, "--start", sc, "start"), _pose(goal, "--goal", sc, "goal"))
    result = _Run(scene, opts, sc, output, plot, json_out, quiet).go(memory, *poses)
    if require_converged and result.status != "converged":
        raise typer.Exit(1)


def _explicit(a: dict[str, Any]) -> ServoOptions:
    """The options the command line gives (parsed), by the parameters' names."""
    from vmj.servo.options import parse_outliers

    return ServoOptions(
        **{n: a[n] for n in _PLAIN},
        estimator=one_value(split_list(a["estimator"], "--estimator", unique=True),
                            "--estimator", "servo", "estimator"),
        k=one_value(parse_ints(a["k"], "--k"), "--k", "servo", "K"),
        outliers=parse_outliers(a["outliers"]),
        measurement_outliers=parse_outliers(a["measurement_outliers"], "measurement_outliers"),
    )  # fmt: skip


def _scene(
    sc: Scenario | None, nominal: str | None, half_width: str | None, arm: dict[str, Any]
) -> Scene:
    """The scene of the run: the scenario's region, or the default one (given ones win)."""
    box = parse_floats(nominal, "--nominal"), parse_floats(half_width, "--half-width")
    return sc.scene(*box) if sc else build_scene(*box, **arm)


#: the ServoOptions fields that are options of this command under their own name
_FIELDS = set(ServoOptions.__dataclass_fields__)
#: the fields the command takes as they are (the others are parsed)
_PLAIN = sorted(_FIELDS - {"estimator", "k", "outliers", "measurement_outliers"})


def _given(ctx: typer.Context, names: set[str]) -> set[str]:
    """The parameters typed on the command line (the rest keep a scenario's values)."""
    return {n for n in names if getattr(ctx.get_parameter_source(n), "name", "") == "COMMANDLINE"}


def _scenario(name: str | None, arm: dict[str, Any]) -> Scenario | None:
    if name is None:
        return None
    from vmj.servo.scenarios import compose_scenario

    return compose_scenario(name, **arm)


def _task_poses(
    scene: Scene, task: str, seed: int
) -> tuple[Array | None, Array | None, Array | None]:
    """A scenario task's own start, goal and moving goal (``vmj.servo.stats`` draws trial
    poses the same way); none for the tasks whose poses the loop draws."""
    if task not in ("reach-far", "moving-target"):
        return None, None, None
    import numpy as np

    from vmj.servo.stats import TASK_STREAM
    from vmj.servo.tasks import draw_trial

    t = draw_trial(scene, task, np.random.default_rng([seed, TASK_STREAM]))
    return t.start, t.goal, t.goal_path


def _pose(text: str | None, option: str, sc: Scenario | None, key: str) -> Array | None:
    if text is not None:
        return parse_floats(text, option)
    return None if sc is None else sc.poses.get(key)


class _Run:
    """One run of the command: the loop, its log, figure, summary line and JSON."""

    def __init__(
        self,
        scene: Scene,
        opts: ServoOptions,
        sc: Scenario | None,
        output: Path,
        plot: Path | None,
        json_out: bool,
        quiet: bool,
    ) -> None:
        self.scene, self.opts, self.sc = scene, opts, sc
        self.output, self.plot, self.json_out, self.quiet = output, plot, json_out, quiet

    def _memory(
        self, memory: Path | None
    ) -> tuple[tuple[Array, Array] | None, dict[str, Any], list[dict[str, Any]]]:
        if memory is not None:
            return read_memory(memory, self.scene)
        if self.sc is not None:
            mem, record = self.sc.memory_pairs()
            return mem, ({"memory": record} if record else {}), []
        return None, {}, []

    def go(self, memory: Path | None, start: Array | None, goal: Array | None) -> ServoResult:
        """Run the loop, write its log (and figure), print the summary line (and JSON)."""
        from vmj.data import io
        from vmj.servo.loop import servo

        t0 = time.perf_counter()
        opts = self.opts
        mem, inputs, parents = self._memory(memory)
        show = not self.quiet and opts.source == "image"
        if opts.estimator.startswith("irls-"):
            kernel_note(opts.backend, 0, online=True, quiet=self.quiet)
        with progress_bar(f"servo ({opts.source})", opts.steps + 1, enabled=show) as advance:
            path = None
            if self.sc is not None and start is None and goal is None:
                start, goal, path = _task_poses(self.scene, self.sc.task, opts.seed)
            result = servo(self.scene, opts, start, goal, mem, progress=advance, goal_path=path)
        step: dict[str, Any] = {
            "step": "servo",
            "seed": opts.seed,
            "options": opts.to_dict(),
            "feature_source": opts.source,
            "scene": self.scene.to_dict(),
            "inputs": inputs,
            "result": result.summary,
        }
        if self.sc is not None:
            step["scenario"] = self.sc.name
        if self.plot is not None:
            from vmj.report.servo_plot import curve_from_table, render_runs

            # both outputs or neither
            with io.atomic_paths([self.output, self.plot]) as (tmp_log, tmp_plot):
                io.write_table(tmp_log, result.log, io.provenance(step, parents))
                curve = curve_from_table(result.log, io.provenance(step))
                render_runs([curve], tmp_plot, io.figure_format(self.plot))
        else:
            io.write_table(self.output, result.log, io.provenance(step, parents))
        wall = time.perf_counter() - t0
        info(_summary_line(self.output, result.summary, result.timing), self.quiet)
        if self.json_out:
            emit_json(_json_summary(result, step.get("scenario"), opts, self.output, wall))
        return result


def _json_summary(
    result: ServoResult, scenario: Any, opts: ServoOptions, output: Path, wall: float
) -> dict[str, Any]:
    s = result.summary
    return {
        "status": s["status"],
        "steps": s["steps"],
        "frames": s["frames"],
        "final_image_error_px": s["final_image_error_px"],
        "final_position_error_m": s["final_position_error_m"],
        "final_seen_error_px": s["final_seen_error_px"],
        "final_control_error_px": s["final_control_error_px"],
        "estimator": s["estimator"],
        "control": opts.control,
        "scenario": scenario,
        "seed": opts.seed,
        "legs_completed": s["legs_completed"],
        "leg_steps": s["leg_steps"],
        "log_rows": len(result.log["step"]),
        "measurement_outliers": s["measurement_outliers"],
        "corrupted_memory_rows": s["corrupted_memory_rows"],
        **{k: s[k] for k in ("tracker", "natural_outliers") if k in s},
        "wall_time_s": wall,
        "estimator_ms_per_step": result.timing["estimator_ms_per_step"],
        "output": str(output),
    }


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

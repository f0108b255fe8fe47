"""``vmj servo-stats``: success rate and median steps over many random servo runs."""

from __future__ import annotations

import shlex
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from vmj.cli import _options as _o
from vmj.cli._common import (
    command,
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
    BaseLink,
    CameraOption,
    DampingOption,
    Distortion,
    EstimatorList,
    Gain,
    JointLimitGain,
    KList,
    Legs,
    MaxStep,
    MemoryPath,
    Quiet,
    RobotOption,
    ServoModelOption,
    Steps,
    ThresholdPx,
    TipLink,
)
from vmj.cli._robot import scene_robot
from vmj.cli._servo_options import (
    AccelerationLimits,
    Alpha,
    Forget,
    FpiMaxIter,
    FpiTol,
    KernelBw,
    MeasurementNoise,
    ProcessNoise,
    Rho,
)
from vmj.params import Interval, check
from vmj.servo.options import ServoOptions
from vmj.servo.registry import ONLINE_PARAMS
from vmj.servo.stats_options import DEFAULT_CONDITIONS, StatsOptions, parse_conditions
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.follow import TRACKING_DEFAULTS
from vmj.sim.robots import DEFAULT_ROBOT
from vmj.sim.scene import Scene, build_scene, lens_distortion

if TYPE_CHECKING:
    from vmj._types import Array
    from vmj.estimation.kselect import KChoice
    from vmj.servo.scenarios import Scenario

__all__ = ["app", "servo_stats_command"]

app = typer.Typer()

_LOOP, _STATS = ServoOptions(), StatsOptions()
#: library parameter -> option, where the option is not ``--name``
_OPTIONS = {
    "estimators": "--estimator",
    "controls": "--control",
    "half_width": "--memory-half-width",
}
#: the loop options the command takes as they are (the online sources', the live
#: tracker's and world's too)
_BASE = ("steps", "gain", "max_step", "threshold_px", "legs", "weighting", "model", "source",
         "damping", "adaptive_gain", "joint_limit_gain", "acceleration_limits", *ONLINE_PARAMS,
         *TRACKING_DEFAULTS)  # fmt: skip
#: the one parameter this command adds: how many pairs to babble (0: an empty memory)
_MEMORY_N = [Interval(int, 0, None)]


_ScenarioOption = Annotated[
    str | None,
    typer.Option(
        "--scenario",
        help="A named scenario or .toml file: its task family, scene, region, memory "
        "recipe and servo options (options given here override it). A name with --robot R "
        "is the arm's own scenario NAME-R when there is one for its camera.",
    ),
]


@command(app, "servo-stats", options=_OPTIONS, inputs=("memory",), outputs=("output", "table"))
def servo_stats_command(
    ctx: typer.Context,
    output: Annotated[Path, typer.Option("-o", "--output", help="Per-trial results (Parquet).")],
    table: Annotated[
        Path | None,
        typer.Option("--table", help="Markdown table to write (e.g. docs/servo-stats.md)."),
    ] = None,
    trials: Annotated[
        int, typer.Option(help="Random start/goal pairs per estimator and condition.")
    ] = _STATS.trials,
    estimator: EstimatorList = ",".join(_STATS.estimators),
    conditions: Annotated[
        str,
        typer.Option(
            help="Outlier conditions separated by ';' ('none' = clean): memory outliers "
            "KIND:F@T, live measurement outliers live:KIND:F@T, joined by ','."
        ),
    ] = DEFAULT_CONDITIONS,
    control: Annotated[
        str,
        typer.Option(
            "--control", help="Control laws to compare, a comma list of plain and robust."
        ),
    ] = "plain",
    weighting: Annotated[
        str, typer.Option("--weighting", help="Weighting of the memory estimator's IRLS.")
    ] = _LOOP.weighting,
    model: ServoModelOption = _LOOP.model,
    memory: MemoryPath = None,
    memory_n: Annotated[
        int,
        typer.Option(
            "--memory-n", help="Pairs to babble (uniform) when no --memory is given; 0 = empty."
        ),
    ] = 2000,
    memory_half_width: Annotated[
        str | None,
        typer.Option(
            "--memory-half-width",
            help="Half-widths of the babbling box of that memory (default: the region's).",
        ),
    ] = None,
    k: KList = str(_LOOP.k),
    steps: Steps = _LOOP.steps,
    gain: Gain = _LOOP.gain,
    max_step: MaxStep = _LOOP.max_step,
    damping: DampingOption = _LOOP.damping,
    adaptive_gain: AdaptiveGainOption = _LOOP.adaptive_gain,
    joint_limit_gain: JointLimitGain = _LOOP.joint_limit_gain,
    acceleration_limits: AccelerationLimits = _LOOP.acceleration_limits,
    threshold_px: ThresholdPx = _LOOP.threshold_px,
    legs: Legs = _LOOP.legs,
    alpha: Alpha = _LOOP.alpha,
    rho: Rho = _LOOP.rho,
    forget: Forget = _LOOP.forget,
    process_noise: ProcessNoise = _LOOP.process_noise,
    measurement_noise: MeasurementNoise = _LOOP.measurement_noise,
    kernel_bw: KernelBw = _LOOP.kernel_bw,
    fpi_tol: FpiTol = _LOOP.fpi_tol,
    fpi_max_iter: FpiMaxIter = _LOOP.fpi_max_iter,
    seed: Annotated[
        int, typer.Option(help="Seed of the trials (and of the babbled memory).")
    ] = _STATS.seed,
    jobs: Annotated[int, typer.Option(help="Worker processes (results do not depend on it).")] = 2,
    robot: RobotOption = DEFAULT_ROBOT,
    base_link: BaseLink = None,
    tip_link: TipLink = None,
    active_joints: ActiveJoints = None,
    camera: CameraOption = "hand",
    distortion: Distortion = None,
    source: _o.SourceOption = _LOOP.source,
    tracker: _o.TrackerOption = _LOOP.tracker,
    track_window: _o.TrackWindow = _LOOP.track_window,
    track_patch: _o.TrackPatch = _LOOP.track_patch,
    track_score: _o.TrackScore = _LOOP.track_score,
    track_match: _o.TrackMatchOption = _LOOP.track_match,
    track_gray: _o.TrackGray = _LOOP.track_gray,
    track_levels: _o.TrackLevels = _LOOP.track_levels,
    track_error: _o.TrackError = _LOOP.track_error,
    label_px: _o.LabelPx = _LOOP.label_px,
    distractors: _o.Distractors = _LOOP.distractors,
    occluder: _o.OccluderOption = _LOOP.occluder,
    occluder_speed: _o.OccluderSpeed = _LOOP.occluder_speed,
    exposure_s: _o.ExposureS = _LOOP.exposure_s,
    subframes: _o.Subframes = _LOOP.subframes,
    noise_gray: _o.NoiseGray = _LOOP.noise_gray,
    lighting: _o.Lighting = _LOOP.lighting,
    draw_arm: _o.DrawArm = _LOOP.draw_arm,
    scenario: _ScenarioOption = None,
    quiet: Quiet = False,
) -> None:
    """Success rate and median steps over random start/goal pairs, per estimator and condition.

    Without --memory, --memory-n pairs are babbled (seed --seed); a --scenario babbles its
    own memory unless --memory or --memory-n is given.
    """
    from vmj.data import io

    opts = _stats_options(dict(locals()))
    arm: dict[str, Any] = {
        "robot": scene_robot(robot, base_link, tip_link, active_joints),
        "camera": camera,
        **lens_distortion(parse_floats(distortion, "--distortion")),
    }
    typed = _typed(ctx)
    opts, scene, sc = _scenario(opts, scenario, arm, typed)
    opts.validate(scene.n_joints)
    check("memory_n", memory_n, _MEMORY_N)
    io.check_writable(output)
    if table is not None:
        io.check_writable(table)
    recipe = sc is not None and memory is None and not typed & {"memory_n", "memory_half_width"}
    _run(
        opts, scene, output, table, (memory, memory_n, memory_half_width), quiet, (sc, recipe), arm
    )


def _stats_options(a: dict[str, Any]) -> StatsOptions:
    """The grid and the loop options the command line gives, by the parameters' names."""
    return StatsOptions(
        trials=a["trials"],
        estimators=tuple(split_list(a["estimator"], "--estimator", unique=True)),
        conditions=parse_conditions(a["conditions"]),
        controls=tuple(split_list(a["control"], "--control", unique=True)),
        seed=a["seed"],
        jobs=a["jobs"],
        base=ServoOptions(
            k=one_value(parse_ints(a["k"], "--k"), "--k", "servo-stats", "K"),
            **{n: a[n] for n in _BASE},
        ),
    )


def _scenario(
    opts: StatsOptions, name: str | None, arm: dict[str, Any], typed: set[str]
) -> tuple[StatsOptions, Scene, Scenario | None]:
    """The options, scene and scenario of the run: ``--scenario`` (if any) under the
    options typed here (``typed``), or the scene of ``arm`` (robot and camera)."""
    if name is None:
        return opts, build_scene(**arm), None
    from vmj.servo.scenarios import compose_scenario

    lens = {k: arm[k] for k in ("k1", "k2") if k in arm}
    sc = compose_scenario(name, **{n: arm[n] for n in typed & set(arm)}, **lens)
    base = {n: getattr(opts.base, n) for n in typed & set(ServoOptions.__dataclass_fields__)}
    return replace(opts, base=sc.servo_options(base)), sc.scene(), sc


def _typed(ctx: typer.Context) -> set[str]:
    """The parameters typed on the command line (the rest keep a scenario's values)."""
    return {
        n for n in ctx.params if getattr(ctx.get_parameter_source(n), "name", "") == "COMMANDLINE"
    }


def _run(
    opts: StatsOptions,
    scene: Scene,
    output: Path,
    table: Path | None,
    given_memory: tuple[Path | None, int, str | None],
    quiet: bool,
    scenario: tuple[Scenario | None, bool],
    arm: dict[str, Any],
) -> None:
    """Run every trial, write the results (and the Markdown table), print the table.

    ``given_memory``: the memory file, or the pairs to babble and their box's half-widths;
    ``scenario``: the scenario whose task family the run follows and whether its memory
    recipe gives the memory; ``arm``: the robot and camera of the scene.
    """
    from vmj.data import io
    from vmj.servo.stats import (
        choose_models,
        markdown_table,
        run_stats,
        summarise,
        trial_columns,
    )

    memory, memory_n, memory_half_width = given_memory
    sc, recipe = scenario
    parents: list[dict[str, Any]] = []
    if sc is not None and recipe:
        pairs, record = sc.memory_pairs()
        mem, inputs = pairs, ({"memory": record} if record else {})
    else:
        mem, inputs, parents = _memory(memory, memory_n, memory_half_width, opts.seed, scene, arm)
    task = "default" if sc is None else sc.task
    total = len(opts.estimators) * len(opts.conditions) * len(opts.controls) * opts.trials
    t0 = time.perf_counter()
    if any(e.startswith("irls-") for e in opts.estimators):
        kernel_note(opts.base.backend, 0, online=True, quiet=quiet)
    models = choose_models(scene, mem, opts)
    with progress_bar("servo-stats", total, enabled=not quiet) as advance:
        results = run_stats(scene, mem, opts, progress=advance, task=task, models=models)
    dt = time.perf_counter() - t0
    rows = summarise(results)
    step = {
        "step": "servo-stats",
        "seed": opts.seed,
        "options": opts.to_dict(),
        "scene": scene.to_dict(),
        "inputs": inputs,
        "summary": rows,
    }
    if sc is not None:
        step["scenario"], step["task"] = sc.name, task
    if models:
        step["model_auto"] = {e: c.to_dict() for e, c in models.items()}
    columns = trial_columns(results, scene.n_joints)
    text = markdown_table(rows, legs=opts.base.n_legs)
    if table is None:
        io.write_table(output, columns, io.provenance(step, parents))
    else:
        with io.atomic_paths([output, table]) as (tmp_out, tmp_table):  # both or neither
            io.write_table(tmp_out, columns, io.provenance(step, parents))
            recipe_record = inputs.get("memory", {}) if sc is not None and recipe else None
            head = _header(opts, memory, memory_n, models, recipe_record)
            tmp_table.write_text(head + text)
    info(text.rstrip("\n"), quiet)
    info(
        f"wrote {output} ({len(results)} trials, {dt:.1f} s)" + (f" and {table}" if table else ""),
        quiet,
    )


def _memory(
    path: Path | None,
    memory_n: int,
    half_width: str | None,
    seed: int,
    scene: Scene,
    arm: dict[str, Any],
) -> tuple[tuple[Array, Array] | None, dict[str, Any], list[dict[str, Any]]]:
    """The starting memory, what the provenance says of it, and its parents."""
    if path is not None:
        return read_memory(path, scene)
    if memory_n == 0:
        return None, {}, []
    babble = scene
    if half_width is not None:
        hw = parse_floats(half_width, "--memory-half-width")
        babble = build_scene(None, hw, **arm)
    data = collect(babble, CollectOptions(n=memory_n, seed=seed))
    region = babble.to_dict()["region"]
    inputs = {"memory": {"babbled": memory_n, "seed": seed, "region": region}}
    return (data["q"], data["s"]), inputs, []


def _header(
    opts: StatsOptions,
    memory: Path | None,
    memory_n: int,
    models: dict[str, KChoice],
    recipe: dict[str, Any] | None,
) -> str:
    """The heading of the Markdown table: what was run, and the command line.  ``recipe``:
    what the provenance says of a scenario's memory, when the scenario gave it."""
    from vmj.data import io

    seed, so = opts.seed, opts.base
    mem_text = _memory_text(memory, memory_n, seed, recipe)
    legs = (
        f", {so.legs} legs per trial (success = every leg converged)"
        if so.legs > 1
        else ". Success = converged"
    )
    return (
        "# Servo statistics\n\n"
        f"{opts.trials} random start/goal pairs (seed {seed}) per estimator, condition and "
        "control law, "
        f"drawn from the babbling region; {mem_text}; K = {so.k}, gain {so.gain}, "
        f"clamp {so.max_step} rad/step, damping {so.damping}, "
        f"converged below {so.threshold_px} px, at most {so.steps} steps"
        f"{legs}.{_chosen(models, so.k)} The interval is the 95 % Wilson score interval "
        "of the success rate; "
        "median frames over the converged trials (every camera frame, the probing frames "
        "of Broyden, RLS and an empty memory included). Conditions: memory outliers KIND:F@T "
        "corrupt what the estimator stores, live:KIND:F@T what the controller sees.\n\n"
        f"Produced by: `{shlex.join(io.command_line())}`\n\n"
    )


def _memory_text(
    memory: Path | None, memory_n: int, seed: int, recipe: dict[str, Any] | None
) -> str:
    """The heading's words for the starting memory: a file, a scenario's, or babbled here."""
    if memory is not None:
        return f"memory {memory}"
    if recipe is not None:
        if not recipe:
            return "the scenario's empty memory"
        return f"the scenario's memory ({recipe['babbled']} babbled pairs, seed {recipe['seed']})"
    return f"{memory_n} babbled pairs (seed {seed})" if memory_n > 0 else "an empty memory"


def _chosen(models: dict[str, KChoice], k: int) -> str:
    """What ``--model auto`` chose, estimator by estimator ("" when the model was given)."""
    if not models:
        return ""
    picks = ", ".join(f"{e} {c.model}" for e, c in models.items())
    return f" Model auto, chosen on the starting memory with K = {k}: {picks}."

"""``vmj servo``, ``vmj servo-stats``, ``vmj servo-plot``: closed-loop uncalibrated servoing."""

from __future__ import annotations

import shlex
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from vmj.cli._common import handle_errors, info, parse_floats, progress_bar
from vmj.data.memory import load_memory
from vmj.errors import VmjError
from vmj.sim.scene import Scene


def _scene(nominal: str | None, half_width: str | None) -> Scene:
    from vmj.cli.collect import N_JOINTS
    from vmj.sim.scene import build_scene

    return build_scene(
        parse_floats(nominal, "--nominal", N_JOINTS), parse_floats(half_width, "--half-width", N_JOINTS)
    )


def _summary_line(path: Path | None, summary: dict[str, Any], timing: dict[str, float]) -> str:
    legs = summary["leg_steps"]
    leg_text = f" (legs: {', '.join(map(str, legs))} steps)" if len(legs) > 1 else ""
    return (
        f"servo {summary['estimator']}: {summary['status']} after {summary['steps']} steps"
        f"{leg_text} ({summary['steps'] / 60.0:.2f} s at 60 Hz); image error "
        f"{summary['initial_image_error_px']:.1f} -> {summary['final_image_error_px']:.2f} px, "
        f"position error {1e3 * summary['final_position_error_m']:.2f} mm; "
        f"memory {summary['memory_size_start']} -> "
        f"{summary['memory_size_end']} pairs; {timing['steps_per_s']:.0f} steps/s, estimator "
        f"{timing['estimator_ms_per_step']:.3f} ms/step" + (f"; wrote {path}" if path else "")
    )


def servo_command(
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Run log to write (Parquet, one row per step).")
    ],
    memory: Annotated[
        Path | None,
        typer.Option("--memory", help="Starting visual-motor memory (Parquet); default: empty."),
    ] = None,
    estimator: Annotated[
        str,
        typer.Option(
            help="lls, irls-ls, irls-l1, irls-huber, irls-bw, irls-gm, irls-cauchy, "
            "broyden, rls or analytic."
        ),
    ] = "irls-gm",
    k: Annotated[
        int, typer.Option("--k", help="Nearest neighbours K (min(K, memory size) are used).")
    ] = 200,
    steps: Annotated[
        int, typer.Option(help="Most control steps (the run ends early when it converges).")
    ] = 400,
    seed: Annotated[
        int, typer.Option(help="Seed of every random draw (start/goal, noise, outliers).")
    ] = 0,
    start: Annotated[
        str | None,
        typer.Option(help="Start joint vector (comma list, rad); default: drawn from the region."),
    ] = None,
    goal: Annotated[
        str | None,
        typer.Option(help="Goal joint vector (comma list, rad); default: drawn from the region."),
    ] = None,
    outliers: Annotated[
        str | None,
        typer.Option(
            help="KIND:FRACTION@STEP, e.g. occlusion:0.3@60 or mistracking:0.2@0 (comma list)."
        ),
    ] = None,
    shift_px: Annotated[
        float, typer.Option("--shift-px", help="Mistracking displacement (px).")
    ] = 100.0,
    gain: Annotated[float, typer.Option(help="lambda of eq. (4).")] = 0.3,
    max_step: Annotated[
        float, typer.Option("--max-step", help="Per-step clamp on max|dq_j| (rad).")
    ] = 0.02,
    threshold_px: Annotated[
        float, typer.Option("--threshold-px", help="Converged when ||s - s*|| is below this (px).")
    ] = 1.0,
    source: Annotated[
        str, typer.Option(help="Features: geometric or image (render + ArUco tracking).")
    ] = "geometric",
    noise_px: Annotated[
        float, typer.Option("--noise-px", help="Gaussian pixel noise (std, px).")
    ] = 0.0,
    legs: Annotated[
        int,
        typer.Option(
            help="Servo start->goal this many times; after each convergence the arm "
            "is put back at the start."
        ),
    ] = 1,
    probe_step: Annotated[
        float,
        typer.Option(
            "--probe-step",
            help="Orthogonal probing motion (rad): initial J of broyden/rls, and an empty memory.",
        ),
    ] = 0.01,
    alpha: Annotated[float, typer.Option(help="Broyden step alpha in (0, 1].")] = 1.0,
    rho: Annotated[float, typer.Option(help="RLS forgetting factor in (0, 1].")] = 0.99,
    warm_start: Annotated[
        bool,
        typer.Option(
            "--warm-start/--no-warm-start", help="IRLS starts from the previous step's J."
        ),
    ] = True,
    diverge_window: Annotated[
        int, typer.Option("--diverge-window", help="Divergence window W (steps).")
    ] = 10,
    diverge_ratio: Annotated[
        float,
        typer.Option(
            "--diverge-ratio",
            help="Diverged when the window's median error > ratio * best earlier error + margin.",
        ),
    ] = 2.0,
    diverge_margin_px: Annotated[
        float, typer.Option("--diverge-margin-px", help="Margin of the divergence test (px).")
    ] = 5.0,
    detect_divergence: Annotated[
        bool,
        typer.Option(
            "--detect-divergence/--no-detect-divergence", help="End diverging runs early."
        ),
    ] = True,
    nominal: Annotated[
        str | None,
        typer.Option(help="Nominal pose of the region start/goal are drawn from (comma list)."),
    ] = None,
    half_width: Annotated[
        str | None, typer.Option(help="Half-widths of that region (comma list, rad).")
    ] = None,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Also draw the Figure 7/8 style PNG of this run.")
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No summary on stderr.")] = False,
) -> None:
    """Closed-loop uncalibrated visual servoing with the online visual-motor memory (equation 4)."""
    from vmj.data import io
    from vmj.servo.loop import ServoOptions, parse_outliers, servo

    opts = ServoOptions(
        estimator=estimator.strip().lower(),
        k=k,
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
    )
    scene = _scene(nominal, half_width)
    opts.validate(scene.n_joints)
    io.check_writable(output)
    if plot is not None:
        io.check_writable(plot)
    q_start = parse_floats(start, "--start", scene.n_joints)
    q_goal = parse_floats(goal, "--goal", scene.n_joints)
    mem = None
    parents: list[dict[str, Any]] = []
    inputs: dict[str, Any] = {}
    if memory is not None:
        mem, mem_prov, digest = load_memory(memory, scene)
        parents.append(mem_prov)
        inputs["memory"] = {"path": str(memory), "hash": digest, "pairs": int(mem[0].shape[0])}
    with progress_bar(
        f"servo ({source})", steps + 1, enabled=not quiet and source == "image"
    ) as advance:
        result = servo(scene, opts, q_start, q_goal, mem, progress=advance)
    step = {
        "step": "servo",
        "seed": seed,
        "options": opts.to_dict(),
        "feature_source": source,
        "scene": scene.to_dict(),
        "inputs": inputs,
        "result": result.summary,
    }
    io.write_table(output, result.log, io.provenance(step, parents))
    if plot is not None:
        from vmj.report.servo_plot import curve_from_table, plot_runs

        plot_runs([curve_from_table(result.log, io.provenance(step))], plot)
    info(_summary_line(output, result.summary, result.timing), quiet)


def servo_plot_command(
    runs: Annotated[list[Path], typer.Argument(help="Run logs written by vmj servo.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.")],
    labels: Annotated[
        str | None, typer.Option(help="Comma list of line labels (default: the estimators).")
    ] = None,
    title: Annotated[str | None, typer.Option(help="Figure title.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Figures like the paper's 7 and 8: end-effector and image error against time."""
    from vmj.data import io
    from vmj.report.servo_plot import curve_from_table, plot_runs

    names = [x.strip() for x in labels.split(",")] if labels else None
    if names is not None and len(names) != len(runs):
        raise VmjError(f"--labels: {len(names)} labels for {len(runs)} runs")
    io.check_writable(output)
    curves = []
    for i, path in enumerate(runs):
        t = io.read_table(path, kind="servo run log")
        curves.append(
            curve_from_table(t.columns, t.provenance, None if names is None else names[i])
        )
    plot_runs(curves, output, title=title)
    info(f"wrote {output}: {len(curves)} run(s)", quiet)


def servo_stats_command(
    output: Annotated[Path, typer.Option("-o", "--output", help="Per-trial results (Parquet).")],
    table: Annotated[
        Path | None,
        typer.Option("--table", help="Markdown table to write (e.g. docs/servo-stats.md)."),
    ] = None,
    trials: Annotated[
        int, typer.Option(help="Random start/goal pairs per estimator and condition.")
    ] = 50,
    estimators: Annotated[
        str, typer.Option(help="Comma list of estimators.")
    ] = "lls,irls-gm,irls-bw,broyden,analytic",
    conditions: Annotated[
        str, typer.Option(help="Outlier conditions separated by ';' ('none' = clean).")
    ] = "none;occlusion:0.3@0",
    memory: Annotated[
        Path | None,
        typer.Option(
            "--memory", help="Starting memory (Parquet); default: babble --memory-n pairs."
        ),
    ] = None,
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
    k: Annotated[int, typer.Option("--k")] = 200,
    steps: Annotated[int, typer.Option(help="Most steps per trial.")] = 400,
    gain: Annotated[float, typer.Option(help="lambda of eq. (4).")] = 0.3,
    max_step: Annotated[float, typer.Option("--max-step", help="Per-step clamp (rad).")] = 0.02,
    threshold_px: Annotated[float, typer.Option("--threshold-px")] = 1.0,
    legs: Annotated[
        int, typer.Option(help="Legs per trial (start -> goal, put back, again; see vmj servo).")
    ] = 1,
    seed: Annotated[int, typer.Option(help="Seed of the trials (and of the babbled memory).")] = 0,
    jobs: Annotated[int, typer.Option(help="Worker processes (results do not depend on it).")] = 2,
    quiet: Annotated[bool, typer.Option("--quiet", "-q")] = False,
) -> None:
    """Success rate and median steps over random start/goal pairs, per estimator and condition."""
    from dataclasses import replace

    from vmj.data import io
    from vmj.servo.loop import ServoOptions
    from vmj.servo.stats import (
        StatsOptions,
        markdown_table,
        parse_conditions,
        run_stats,
        summarise,
        trial_columns,
    )
    from vmj.sim.babble import CollectOptions, collect
    from vmj.sim.scene import build_scene

    names = tuple(x.strip().lower() for x in estimators.split(",") if x.strip())
    opts = StatsOptions(
        trials=trials,
        estimators=names,
        conditions=parse_conditions(conditions),
        seed=seed,
        jobs=jobs,
        base=ServoOptions(
            k=k, steps=steps, gain=gain, max_step=max_step, threshold_px=threshold_px, legs=legs
        ),
    )
    scene = _scene(None, None)
    opts.validate(scene.n_joints)
    io.check_writable(output)
    if table is not None:
        io.check_writable(table)
    parents: list[dict[str, Any]] = []
    inputs: dict[str, Any] = {}
    mem = None
    if memory is not None:
        mem, mem_prov, digest = load_memory(memory, scene)
        parents.append(mem_prov)
        inputs["memory"] = {"path": str(memory), "hash": digest, "pairs": int(mem[0].shape[0])}
    elif memory_n > 0:
        babble = scene
        if memory_half_width is not None:
            half = parse_floats(memory_half_width, "--memory-half-width", scene.n_joints)
            assert half is not None
            babble = build_scene(None, half)
        data = collect(babble, CollectOptions(n=memory_n, seed=seed))
        mem = (data["q"], data["s"])
        inputs["memory"] = {"babbled": memory_n, "seed": seed, "region": babble.to_dict()["region"]}
    elif memory_n < 0:
        raise VmjError(f"--memory-n must be >= 0, got {memory_n}")
    total = len(opts.estimators) * len(opts.conditions) * trials
    t0 = time.perf_counter()
    with progress_bar("servo-stats", total, enabled=not quiet) as advance:
        results = run_stats(scene, mem, opts, progress=advance)
    dt = time.perf_counter() - t0
    rows = summarise(results)
    step = {
        "step": "servo-stats",
        "seed": seed,
        "options": opts.to_dict(),
        "scene": scene.to_dict(),
        "inputs": inputs,
        "summary": rows,
    }
    io.write_table(output, trial_columns(results, scene.n_joints), io.provenance(step, parents))
    text = markdown_table(rows, legs=legs)
    if table is not None:
        mem_text = (
            f"memory {memory}"
            if memory is not None
            else f"{memory_n} babbled pairs (seed {seed})"
            if memory_n > 0
            else "an empty memory"
        )
        so = replace(opts.base)
        header = (
            "# Servo statistics\n\n"
            f"{trials} random start/goal pairs (seed {seed}) per estimator and condition, "
            f"drawn from the babbling region; {mem_text}; K = {so.k}, gain {so.gain}, "
            f"clamp {so.max_step} rad/step, "
            f"converged below {so.threshold_px} px, at most {so.steps} steps"
            + (
                f", {so.legs} legs per trial (success = every leg converged)"
                if so.legs > 1
                else ". Success = converged"
            )
            + ". "
            "Median steps over the converged trials.\n\n"
            f"Produced by: `{shlex.join(io.command_line())}`\n\n"
        )
        from vmj.data.io import atomic_path

        with atomic_path(table) as tmp:
            tmp.write_text(header + text)
    info(text.rstrip("\n"), quiet)
    info(
        f"wrote {output} ({len(results)} trials, {dt:.1f} s)" + (f" and {table}" if table else ""),
        quiet,
    )


def register(app: typer.Typer) -> None:
    app.command("servo")(handle_errors(servo_command))
    app.command("servo-stats")(handle_errors(servo_stats_command))
    app.command("servo-plot")(handle_errors(servo_plot_command))

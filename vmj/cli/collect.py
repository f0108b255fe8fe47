"""``vmj collect``: babble the simulated eye-in-hand WAM into a Parquet memory."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from vmj.cli._common import handle_errors, info, parse_floats, progress_bar
from vmj.sim.scene import build_scene, default_scene

N_JOINTS = default_scene().n_joints




def collect_command(
    output: Annotated[Path, typer.Option("-o", "--output", help="Parquet file to write.")],
    n: Annotated[int, typer.Option("--n", help="Number of visual-motor pairs.")] = 2000,
    seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = 0,
    mode: Annotated[str, typer.Option(help="Babbling: uniform (default) or walk.")] = "uniform",
    source: Annotated[str, typer.Option(help="Features: geometric (exact projection) or image (render + track).")] = "geometric",
    noise_px: Annotated[float, typer.Option("--noise-px", help="Gaussian pixel noise (std, px).")] = 0.0,
    reference: Annotated[
        str | None,
        typer.Option(
            "--reference",
            help="Also write J_i_j: 'exact' (analytic) or 'orthogonal' (central differences of small joint motions through the source). Bare --reference means exact.",
        ),
    ] = None,
    reference_step: Annotated[float, typer.Option(help="Joint step (rad) of the orthogonal motions.")] = 0.005,
    episode_length: Annotated[int, typer.Option(help="Steps per random-walk episode.")] = 200,
    walk_step: Annotated[float, typer.Option(help="Random-walk step std as a fraction of the box width.")] = 0.02,
    nominal: Annotated[str | None, typer.Option(help="Nominal pose q (comma list, rad); the region is a box around it.")] = None,
    half_width: Annotated[str | None, typer.Option(help="Half-widths of the babbling box (comma list, rad).")] = None,
    width: Annotated[int, typer.Option(help="Image width (px).")] = 640,
    height: Annotated[int, typer.Option(help="Image height (px).")] = 480,
    fx: Annotated[float, typer.Option(help="Focal length x (px).")] = 800.0,
    fy: Annotated[float, typer.Option(help="Focal length y (px).")] = 800.0,
    cx: Annotated[float | None, typer.Option(help="Principal point x (px); default width/2.")] = None,
    cy: Annotated[float | None, typer.Option(help="Principal point y (px); default height/2.")] = None,
    jobs: Annotated[int, typer.Option(help="Processes for the image source.")] = 1,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress or summary on stderr.")] = False,
) -> None:
    """Babble the simulated eye-in-hand 4-DOF WAM into a Parquet visual-motor memory."""
    from vmj.data import io
    from vmj.sim.babble import CollectOptions, collect

    opts = CollectOptions(
        n=n,
        seed=seed,
        mode=mode,
        source=source,
        noise_px=noise_px,
        reference=reference,
        reference_step=reference_step,
        episode_length=episode_length,
        walk_step=walk_step,
        jobs=jobs,
    )
    opts.validate()
    io.check_writable(output)
    scene = build_scene(
        parse_floats(nominal, "--nominal", N_JOINTS),
        parse_floats(half_width, "--half-width", N_JOINTS),
        width=width, height=height, fx=fx, fy=fy, cx=cx, cy=cy,
    )
    t0 = time.perf_counter()
    with progress_bar(f"collect ({source})", n, enabled=not quiet and (source == "image" or n >= 200_000)) as advance:
        data = collect(scene, opts, progress=advance)
    cols = io.visual_motor_columns(
        data["q"],
        data["s"],
        visible=data["visible"],
        sample=data["sample"],
        episode=data.get("episode"),
        t=data.get("t"),
        J=data.get("J"),
    )
    step = {
        "step": "collect",
        "seed": seed,
        "options": opts.to_dict(),
        "feature_source": source,
        "scene": scene.to_dict(),
        "inputs": {},
    }
    io.write_table(output, cols, io.provenance(step))
    dt = time.perf_counter() - t0
    vis = data["visible"]
    info(
        f"wrote {output}: {n} pairs, N={data['q'].shape[1]} joints, M={data['s'].shape[1]} features"
        f"{', with reference J (' + str(reference) + ')' if reference else ''}; "
        f"all markers visible in {vis.all(axis=1).mean():.1%} of rows; {dt:.2f} s",
        quiet,
    )


def register(app: typer.Typer) -> None:
    app.command("collect")(handle_errors(collect_command))

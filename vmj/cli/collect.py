"""``vmj collect``: babble the simulated eye-in-hand WAM into a Parquet memory."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from vmj.cli._choices import Mode, Reference
from vmj.cli._common import command, info, parse_floats, progress_bar
from vmj.cli._options import NoisePx, Quiet, SourceOption
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import Intrinsics, Scene, build_scene

__all__ = ["app", "collect_command"]

app = typer.Typer()

#: the defaults of the library (n and seed have none there: these are the command's)
_D = CollectOptions(n=2000, seed=0)
_CAMERA = Intrinsics()


@command(app, "collect")
def collect_command(
    output: Annotated[Path, typer.Option("-o", "--output", help="Parquet file to write.")],
    n: Annotated[int, typer.Option("--n", help="Number of visual-motor pairs.")] = _D.n,
    seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = _D.seed,
    mode: Annotated[
        Mode, typer.Option(help="Babbling: i.i.d. uniform samples or random-walk episodes.")
    ] = _D.mode,
    source: SourceOption = _D.source,
    noise_px: NoisePx = _D.noise_px,
    reference: Annotated[
        Reference | None,
        typer.Option(
            "--reference",
            help="Also write J_i_j: exact (analytic) or orthogonal (central differences of "
            "small joint motions through the source). Bare --reference means exact.",
        ),
    ] = _D.reference,
    reference_step: Annotated[
        float, typer.Option(help="Joint step (rad) of the orthogonal motions.")
    ] = _D.reference_step,
    episode_length: Annotated[
        int, typer.Option(help="Steps per random-walk episode.")
    ] = _D.episode_length,
    walk_step: Annotated[
        float, typer.Option(help="Random-walk step std as a fraction of the box width.")
    ] = _D.walk_step,
    nominal: Annotated[
        str | None,
        typer.Option(help="Nominal pose q (comma list, rad); the region is a box around it."),
    ] = None,
    half_width: Annotated[
        str | None, typer.Option(help="Half-widths of the babbling box (comma list, rad).")
    ] = None,
    width: Annotated[int, typer.Option(help="Image width (px).")] = _CAMERA.width,
    height: Annotated[int, typer.Option(help="Image height (px).")] = _CAMERA.height,
    fx: Annotated[float, typer.Option(help="Focal length x (px).")] = _CAMERA.fx,
    fy: Annotated[float, typer.Option(help="Focal length y (px).")] = _CAMERA.fy,
    cx: Annotated[
        float | None, typer.Option(help="Principal point x (px); default width/2.")
    ] = None,
    cy: Annotated[
        float | None, typer.Option(help="Principal point y (px); default height/2.")
    ] = None,
    jobs: Annotated[int, typer.Option(help="Processes for the image source.")] = _D.jobs,
    quiet: Quiet = False,
) -> None:
    """Babble the simulated eye-in-hand 4-DOF WAM into a Parquet visual-motor memory."""
    from vmj.data import io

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
        parse_floats(nominal, "--nominal"),
        parse_floats(half_width, "--half-width"),
        width=width,
        height=height,
        fx=fx,
        fy=fy,
        cx=cx,
        cy=cy,
    )
    t0 = time.perf_counter()
    show = not quiet and (source == "image" or n >= 200_000)
    with progress_bar(f"collect ({source})", n, enabled=show) as advance:
        data = collect(scene, opts, progress=advance)
    _write(output, data, opts, scene, t0, quiet)


def _write(
    output: Path,
    data: dict[str, Any],
    opts: CollectOptions,
    scene: Scene,
    t0: float,
    quiet: bool,
) -> None:
    """The memory file with its provenance, and the summary line."""
    from vmj.data import io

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
        "seed": opts.seed,
        "options": opts.to_dict(),
        "feature_source": opts.source,
        "scene": scene.to_dict(),
        "inputs": {},
    }
    io.write_table(output, cols, io.provenance(step))
    dt = time.perf_counter() - t0
    vis, reference = data["visible"], opts.reference
    info(
        f"wrote {output}: {opts.n} pairs, N={data['q'].shape[1]} joints, "
        f"M={data['s'].shape[1]} features"
        f"{', with reference J (' + str(reference) + ')' if reference else ''}; "
        f"all markers visible in {vis.all(axis=1).mean():.1%} of rows; {dt:.2f} s",
        quiet,
    )

"""``vmj sweep``: a plan of experiments as one grid, in-process or on a Dask cluster.

The keys a plan's section takes are declared by the layers (:mod:`vmj.study.keys`):
the options of ``vmj collect``, ``vmj corrupt``, ``vmj estimate`` and ``vmj servo`` by
their library names.  Paths and the commands' output switches belong to the sweep, not
the plan.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import typer

from vmj.cli._common import command, emit_json, info, progress_bar
from vmj.cli._options import JsonOption, Quiet

__all__ = ["app", "sweep_command"]

app = typer.Typer()


@command(app, "sweep", inputs=("plan",), outputs=("output",), directories=("output",))
def sweep_command(
    plan: Annotated[Path, typer.Argument(help="The plan (TOML): sections named after commands.")],
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Directory of the dataset (made or resumed).")
    ],
    workers: Annotated[
        int, typer.Option(help="1: in this process; N: a local Dask cluster of N processes.")
    ] = 1,
    scheduler: Annotated[
        str | None,
        typer.Option(help="Address of a running Dask scheduler (tcp://host:port)."),
    ] = None,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="List the cells and an estimate of the time.")
    ] = False,
    force: Annotated[
        bool, typer.Option("--force", help="Recompute every cell (and replace another plan's).")
    ] = False,
    json_out: JsonOption = False,
    quiet: Quiet = False,
) -> None:
    """Run a plan of collect / corrupt / estimate (or servo) settings as one grid.

    A list in the plan is an axis; finished cells are skipped (the sweep resumes).
    See docs/sweep.md.
    """
    from vmj.study.sweep import dry_run as describe
    from vmj.study.sweep import estimate_seconds, load, sweep

    loaded = load(plan)
    if dry_run:
        cells = describe(loaded, output)
        todo = [c for c, d in zip(loaded.cells, cells, strict=True) if not d["done"]]
        seconds = estimate_seconds(todo, workers)
        if json_out:
            emit_json({"cells": cells, "to_compute": len(todo), "estimate_s": seconds})
            return
        for c in cells:
            print(f"{c['cell']}  {'done' if c['done'] else 'to compute'}")
        info(
            f"{len(cells)} cells, {len(todo)} to compute; about {seconds:.0f} s "
            f"with {workers} worker{'s' if workers > 1 else ''}",
            quiet,
        )
        return
    t0 = time.perf_counter()
    total = {"n": len(loaded.cells)}
    with progress_bar("sweep (cells)", total["n"], enabled=not quiet) as advance:
        summary = sweep(
            loaded, output, workers=workers, scheduler=scheduler, force=force, progress=advance,
            start=lambda n: advance(total["n"] - n),
        )  # fmt: skip
    if json_out:
        emit_json(
            {"cells": summary.cells, "computed": summary.computed, "skipped": summary.skipped,
             "seconds": summary.seconds, "stages_s": summary.stages}
        )  # fmt: skip
    info(
        f"wrote {output}: {summary.computed} cells computed, {summary.skipped} already done; "
        f"{time.perf_counter() - t0:.2f} s",
        quiet,
    )

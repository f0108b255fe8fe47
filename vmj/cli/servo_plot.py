"""``vmj servo-plot``: Figures like the paper's 7 and 8 from servo run logs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vmj.cli._common import OptionError, command, info, split_list
from vmj.cli._options import Quiet

__all__ = ["app", "servo_plot_command"]

app = typer.Typer()


@command(app, "servo-plot", inputs=("runs",), outputs=("output",))
def servo_plot_command(
    runs: Annotated[list[Path], typer.Argument(help="Run logs written by vmj servo.")],
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Figure to write (.png, .svg or .pdf).")
    ],
    labels: Annotated[
        str | None, typer.Option(help="Comma list of line labels (default: the estimators).")
    ] = None,
    title: Annotated[str | None, typer.Option(help="Figure title.")] = None,
    quiet: Quiet = False,
) -> None:
    """Figures like the paper's 7 and 8: end-effector and image error against time."""
    from vmj.data import io
    from vmj.report.servo_plot import curve_from_table, plot_runs

    names = split_list(labels, "--labels") if labels is not None else None
    if names is not None and len(names) != len(runs):
        raise OptionError(f"--labels: {len(names)} labels for {len(runs)} runs")
    io.figure_format(output)
    io.check_writable(output)
    curves = []
    for i, path in enumerate(runs):
        t = io.read_table(path, kind="servo run log")
        label = None if names is None else names[i]
        curves.append(curve_from_table(t.columns, t.provenance, label))
    plot_runs(curves, output, title=title)
    info(f"wrote {output}: {len(curves)} run(s)", quiet)

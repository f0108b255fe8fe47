"""``vmj report``: outlier-sweep figures (like the paper's Figs. 5 and 6) and tables."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vmj.cli._common import OptionError, command, info
from vmj.cli._options import Quiet

__all__ = ["app", "report_command"]

app = typer.Typer()


@command(app, "report")
def report_command(
    results: Annotated[
        list[Path], typer.Argument(help="Results files of vmj estimate (one per corrupted memory).")
    ],
    figure: Annotated[
        Path | None, typer.Option(help="PNG to draw: mean error vs outlier %.")
    ] = None,
    markdown: Annotated[
        Path | None, typer.Option(help="Markdown file for the table and the checked claims.")
    ] = None,
    title: Annotated[
        str, typer.Option(help="Figure title and markdown heading.")
    ] = "Jacobian estimation error vs outliers",
    k_main: Annotated[
        int | None, typer.Option("--k-main", help="K used for the claims (default: the largest).")
    ] = None,
    quiet: Quiet = False,
) -> None:
    """Aggregate a sweep of vmj estimate results into figures and a Markdown table."""
    from vmj.data import io
    from vmj.report.sweep import claims, load_sweep, plot_sweep, table_markdown

    if figure is None and markdown is None:
        raise OptionError("nothing to do: give --figure and/or --markdown")
    for p in (figure, markdown):
        if p is not None:
            io.check_writable(p)
    rows = load_sweep(results)
    k = k_main if k_main is not None else max(r.k for r in rows)
    if figure is not None:
        plot_sweep(rows, figure, title)
        info(f"wrote {figure}", quiet)
    if markdown is not None:
        text = (
            f"### {title}\n\n{table_markdown(rows)}\nChecks of the paper's claims (K={k}):\n\n"
            + "\n".join(claims(rows, k))
            + "\n"
        )
        with io.atomic_path(markdown) as tmp:
            tmp.write_text(text)
        info(f"wrote {markdown}", quiet)

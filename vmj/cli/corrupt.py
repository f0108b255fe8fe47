"""``vmj corrupt``: inject occlusion (Type-1) or mistracking (Type-2) outliers."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from vmj.cli._choices import Kind
from vmj.cli._common import command, info
from vmj.cli._options import Quiet, ShiftPx

__all__ = ["app", "corrupt_command"]

app = typer.Typer()


@command(app, "corrupt")
def corrupt_command(
    input: Annotated[Path, typer.Argument(help="Visual-motor Parquet file to corrupt.")],
    output: Annotated[Path, typer.Option("-o", "--output", help="Parquet file to write.")],
    type: Annotated[
        Kind, typer.Option("--type", help="occlusion (Type-1) or mistracking (Type-2).")
    ],
    fraction: Annotated[
        float, typer.Option(help="Fraction F in [0, 1): exactly round(F * P) rows are corrupted.")
    ],
    seed: Annotated[int, typer.Option(help="Seed of the row, marker and direction draws.")] = 0,
    shift_px: ShiftPx = 100.0,
    again: Annotated[
        bool,
        typer.Option(
            "--again",
            help="Allow corrupting an already corrupted file (new rows among the clean ones).",
        ),
    ] = False,
    quiet: Quiet = False,
) -> None:
    """Inject outliers: one marker in each of round(F * P) random rows."""
    from vmj.data import io
    from vmj.data.corrupt import corrupt_table

    io.check_writable(output)
    table = io.read_table(input)
    cols, step = corrupt_table(table, type, fraction, seed, shift_px, again)
    io.write_table(output, cols, io.provenance(step, [table.provenance]))
    info(
        f"wrote {output}: {step['rows_corrupted']} of {table.n_rows} rows corrupted ({type})",
        quiet,
    )

"""``vmj corrupt``: inject outliers (a kind of :data:`vmj.data.outliers.KINDS`) into a memory."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from vmj.cli._choices import Kind
from vmj.cli._common import OptionError, command, emit_json, info
from vmj.cli._options import JsonOption, Quiet, ShiftPx
from vmj.data.outliers import KINDS

__all__ = ["app", "corrupt_command"]

app = typer.Typer()


def _kinds_help() -> str:
    """``--type``'s help: every registered kind as ``NAME (HELP)``, the last after "or"."""
    parts = [f"{name} ({kind.help})" for name, kind in KINDS.items()]
    return (", ".join(parts[:-1]) + " or " if len(parts) > 1 else "") + parts[-1] + "."


@command(app, "corrupt", {"kind": "--type"}, inputs=("input",), outputs=("output",))
def corrupt_command(
    input: Annotated[
        Path, typer.Argument(help="Visual-motor Parquet file to corrupt (- for stdin).")
    ],
    output: Annotated[
        Path, typer.Option("-o", "--output", help="Parquet file to write (- for stdout).")
    ],
    type: Annotated[
        Kind,
        typer.Option(
            "--type",
            help=_kinds_help(),
        ),
    ],
    fraction: Annotated[
        float, typer.Option(help="Fraction F in [0, 1]: exactly round(F * P) rows are corrupted.")
    ],
    seed: Annotated[int, typer.Option(help="Seed of the row, marker and direction draws.")] = 0,
    shift_px: ShiftPx = 100.0,
    markers: Annotated[
        int,
        typer.Option(
            help="Markers corrupted in each picked row, each its own draw (all of them "
            "when a row has fewer visible); frame ignores it and moves every visible marker."
        ),
    ] = 1,
    again: Annotated[
        bool,
        typer.Option(
            "--again",
            help="Allow corrupting an already corrupted file (new rows among the clean ones).",
        ),
    ] = False,
    json_out: JsonOption = False,
    quiet: Quiet = False,
) -> None:
    """Inject outliers: markers of round(F * P) random rows lost, moved or swapped."""
    from vmj.data import io
    from vmj.data.corrupt import corrupt_table
    from vmj.data.outliers import outlier_counts

    if json_out and os.fspath(output) == io.STDIO:
        raise OptionError("--json and -o - both write to stdout: give -o a file name")
    io.check_writable(output)
    table = io.read_table(input)
    cols, step = corrupt_table(table, type, fraction, seed, shift_px, again, markers)
    io.write_table(output, cols, io.provenance(step, [table.provenance]))
    per_row = "" if markers == 1 or not KINDS[type].per_marker else f", {markers} markers a row"
    info(
        f"wrote {output}: {step['rows_corrupted']} of {table.n_rows} rows corrupted "
        f"({type}{per_row})",
        quiet,
    )
    if json_out:
        emit_json(
            {
                "input": input,
                "output": output,
                "rows": table.n_rows,
                "rows_corrupted": step["rows_corrupted"],
                "type": type,
                "fraction": fraction,
                "markers": step.get("markers", 1),
                "shift_px": step["shift_px"],
                "seed": seed,
                "again": again,
                "outlier_counts": outlier_counts(cols["outlier"]),
            }
        )

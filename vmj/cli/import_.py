"""``vmj import``: a robot's own log (CSV, TSV, NPZ, Parquet) as a vmj visual-motor table."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Literal

import typer

from vmj.cli._choices import names
from vmj.cli._common import command, emit_json, info, split_list
from vmj.cli._options import JsonOption, Quiet
from vmj.data.importer import IMPORT_CONSTRAINTS

__all__ = ["app", "import_command"]

app = typer.Typer()

if TYPE_CHECKING:
    Format = str
else:
    Format = Literal[names(IMPORT_CONSTRAINTS, "format")]

_COLS = "<col,...>"


@command(app, "import", inputs=("path",), outputs=("output",))
def import_command(
    path: Annotated[
        Path,
        typer.Argument(help="The log: .csv, .tsv, .npz or .parquet ('-' reads stdin; --format)."),
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="Parquet file to write.")],
    joints: Annotated[
        str,
        typer.Option(
            metavar=_COLS,
            help="Joint columns (NPZ: arrays), in joint order: names or globs, comma-separated "
            "('joint_*' matches in natural order: joint_2 before joint_10).",
        ),
    ],
    features: Annotated[
        str,
        typer.Option(
            metavar=_COLS, help="Image feature columns in the order u_0, v_0, u_1, v_1, ... (px)."
        ),
    ],
    reference: Annotated[
        str | None,
        typer.Option(
            metavar=_COLS,
            help="Reference Jacobian columns: M x N, row-major (ds_0/dq_0, ds_0/dq_1, ...).",
        ),
    ] = None,
    visible: Annotated[
        str | None,
        typer.Option(
            metavar=_COLS,
            help="Visibility columns, one per marker (feature pair): 1/0 or true/false.",
        ),
    ] = None,
    format: Annotated[
        Format | None, typer.Option(help="The log's format (default: from the suffix).")
    ] = None,
    degrees: Annotated[
        bool, typer.Option("--degrees", help="The joint columns are in degrees (written in rad).")
    ] = False,
    drop_missing: Annotated[
        bool,
        typer.Option(
            "--drop-missing", help="Drop rows with a missing value (empty, NA, NaN, inf)."
        ),
    ] = False,
    json_out: JsonOption = False,
    quiet: Quiet = False,
) -> None:
    """Import a logged arm: pick the joint, feature (and reference, visibility) columns.

    The output is a standard visual-motor table: vmj corrupt, estimate and report read
    it like a memory or query file from vmj collect.  The provenance records the log's
    hash and which column became which.
    """
    from vmj.data import io
    from vmj.data.importer import import_log

    io.check_writable(output)
    cols, step = import_log(
        path,
        split_list(joints, "--joints"),
        split_list(features, "--features"),
        None if reference is None else split_list(reference, "--reference"),
        None if visible is None else split_list(visible, "--visible"),
        format=format,
        degrees=degrees,
        drop_missing=drop_missing,
    )
    io.write_table(output, cols, io.provenance(step))
    n_joints = sum(1 for k in step["mapping"] if k.startswith("q_"))
    n_features = sum(1 for k in step["mapping"] if k.startswith("s_"))
    n_markers = sum(1 for k in step["mapping"] if k.startswith("visible_"))
    has_reference = any(k.startswith("J_") for k in step["mapping"])
    extra = (", reference J" if has_reference else "") + (
        f", {n_markers} visibility columns" if n_markers else ""
    )
    dropped = f"; {step['rows_dropped']} rows with missing values dropped" if drop_missing else ""
    info(
        f"wrote {output}: {step['rows']} rows, {n_joints} joints, {n_features} features"
        f"{extra} from {path} ({step['format']}){dropped}",
        quiet,
    )
    if json_out:
        emit_json(
            {
                "output": str(output),
                "input": str(path),
                "format": step["format"],
                "rows": step["rows"],
                "rows_read": step["rows_read"],
                "rows_dropped": step["rows_dropped"],
                "joints": n_joints,
                "features": n_features,
                "markers": n_markers or None,
                "reference": has_reference,
                "degrees": degrees,
                "mapping": step["mapping"],
            }
        )

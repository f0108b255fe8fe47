"""``vmj import``: a robot's own log (CSV, TSV, NPZ, Parquet), a ROS bag, or a joints and a
features table with times, as a vmj visual-motor table."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer

from vmj.cli._choices import names
from vmj.cli._common import OptionError, command, emit_json, info, split_list
from vmj.cli._options import JsonOption, Quiet
from vmj.data.align import DEFAULT_MAX_GAP
from vmj.data.importer import IMPORT_CONSTRAINTS
from vmj.data.timed import DEFAULT_TIME_COLUMN

__all__ = ["app", "import_command"]

app = typer.Typer()

if TYPE_CHECKING:
    Format = str
else:
    Format = Literal[names(IMPORT_CONSTRAINTS, "format")]

_COLS = "<col,...>"

DropMissing = Annotated[
    bool,
    typer.Option(
        "--drop-missing",
        help="Drop rows with a missing joint, visibility or reference value (empty, NA, "
        "NaN, inf); a missing feature is a lost marker.",
    ),
]

# the options of a recording with timed streams (a bag, or a joints and a features table)
JointsTopic = Annotated[str | None, typer.Option(help="A bag's sensor_msgs/JointState topic.")]
FeaturesTopic = Annotated[
    str | None,
    typer.Option(
        help="A bag's feature topic: Float64MultiArray of u, v pairs (NaN = lost), "
        "PoseArray or PolygonStamped."
    ),
]
VisibleTopic = Annotated[
    str | None,
    typer.Option(help="A bag's visibility topic: a MultiArray a frame, one value a marker."),
]
JointsFile = Annotated[
    Path | None, typer.Option(help="A joints table with a time column (with --features-file).")
]
FeaturesFile = Annotated[
    Path | None, typer.Option(help="A features table with a time column (with --joints-file).")
]
TimeColumn = Annotated[
    str, typer.Option(help="The time column (s) of --joints-file and --features-file.")
]
Latency = Annotated[
    float, typer.Option(help="Camera latency (s): a frame shows the arm this long before.")
]
MaxGap = Annotated[
    float, typer.Option(help="Drop frames without joint samples this close (s) on both sides.")
]


def _required(value: str | None, option: str, why: str = "") -> str:
    if value is None:
        raise OptionError(f"{option} is required{why}")
    return value


@dataclass(frozen=True)
class _Timed:
    """The options of a recording with two timed streams (a bag, or two tables)."""

    joints_topic: str | None
    features_topic: str | None
    visible_topic: str | None
    joints_file: Path | None
    features_file: Path | None
    time_column: str
    latency: float
    max_gap: float

    def mode(self, path: Path | None) -> str:
        """``log``, ``bag`` or ``tables``; a mix of the three is an error."""
        from vmj.data.bag import is_bag

        tables = self.joints_file is not None or self.features_file is not None
        topics = [
            o
            for o, v in (
                ("--joints-topic", self.joints_topic),
                ("--features-topic", self.features_topic),
                ("--visible-topic", self.visible_topic),
            )
            if v is not None
        ]
        if tables:
            if path is not None:
                raise OptionError("give PATH or --joints-file and --features-file, not both")
            if topics:
                raise OptionError(f"{topics[0]} is for a bag, not for --joints-file")
            if self.joints_file is None or self.features_file is None:
                given, other = (
                    ("--features-file", "--joints-file")
                    if self.joints_file is None
                    else ("--joints-file", "--features-file")
                )
                raise OptionError(f"{other} is required with {given}")
            return "tables"
        if path is None:
            raise OptionError("give PATH (a log or a bag) or --joints-file and --features-file")
        if topics or is_bag(path):
            return "bag"
        return "log"


@command(
    app,
    "import",
    inputs=("path", "joints_file", "features_file"),
    outputs=("output",),
    directories=("path",),
)
def import_command(
    output: Annotated[Path, typer.Option("-o", "--output", help="Parquet file to write.")],
    joints: Annotated[
        str,
        typer.Option(
            metavar=_COLS,
            help="Joint columns (NPZ: arrays; a bag: JointState names), in joint order: names "
            "or globs, comma-separated ('joint_*' matches in natural order: joint_2 before "
            "joint_10).",
        ),
    ],
    path: Annotated[
        Path | None,
        typer.Argument(
            help="The log: .csv, .tsv, .npz or .parquet ('-' reads stdin; --format), or a ROS "
            "bag (.bag, .mcap, a ROS 2 bag folder; --joints-topic, --features-topic).",
        ),
    ] = None,
    features: Annotated[
        str | None,
        typer.Option(
            metavar=_COLS, help="Image feature columns in the order u_0, v_0, u_1, v_1, ... (px)."
        ),
    ] = None,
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
    drop_missing: DropMissing = False,
    joints_topic: JointsTopic = None,
    features_topic: FeaturesTopic = None,
    visible_topic: VisibleTopic = None,
    joints_file: JointsFile = None,
    features_file: FeaturesFile = None,
    time_column: TimeColumn = DEFAULT_TIME_COLUMN,
    latency: Latency = 0.0,
    max_gap: MaxGap = DEFAULT_MAX_GAP,
    json_out: JsonOption = False,
    quiet: Quiet = False,
) -> None:
    """Import a logged arm: pick the joint, feature (and reference, visibility) columns.

    A recording with two timed streams, a ROS bag (--joints-topic, --features-topic) or
    two tables (--joints-file, --features-file), is aligned: the joints interpolated to
    each frame's time less --latency, frames without joint samples within --max-gap on
    both sides dropped.  A missing feature is a lost marker (not visible, 0), its row
    kept.  The output is a standard visual-motor table: vmj corrupt, estimate and report
    read it like a memory or query file from vmj collect.  The provenance records the
    inputs' hashes and which column became which.
    """
    from vmj.data import io

    io.check_writable(output)
    timed = _Timed(
        joints_topic,
        features_topic,
        visible_topic,
        joints_file,
        features_file,
        time_column,
        latency,
        max_gap,
    )
    if timed.mode(path) != "log":
        columns = (joints, features, visible)
        _import_timed(timed, path, output, columns, degrees, format, (json_out, quiet))
        return
    from vmj.data.importer import import_log

    assert path is not None  # mode() refused a missing PATH
    cols, step = import_log(
        path,
        split_list(joints, "--joints"),
        split_list(_required(features, "--features"), "--features"),
        None if reference is None else split_list(reference, "--reference"),
        None if visible is None else split_list(visible, "--visible"),
        format=format,
        degrees=degrees,
        drop_missing=drop_missing,
    )
    io.write_table(output, cols, io.provenance(step))
    _report_log(output, path, step, drop_missing, degrees, json_out, quiet)


def _report_log(
    output: Path,
    path: Path,
    step: dict[str, Any],
    drop_missing: bool,
    degrees: bool,
    json_out: bool,
    quiet: bool,
) -> None:
    """The summary line (and ``--json``) of a log's import."""
    n_joints = sum(1 for k in step["mapping"] if k.startswith("q_"))
    n_features = sum(1 for k in step["mapping"] if k.startswith("s_"))
    n_markers = sum(1 for k in step["mapping"] if k.startswith("visible_"))
    has_reference = any(k.startswith("J_") for k in step["mapping"])
    extra = (", reference J" if has_reference else "") + (
        f", {n_markers} visibility columns" if n_markers else ""
    )
    dropped = f"; {step['rows_dropped']} rows with missing values dropped" if drop_missing else ""
    if step.get("markers_lost"):
        dropped += f"; {step['markers_lost']} markers with missing features written as lost"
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


def _import_timed(
    timed: _Timed,
    path: Path | None,
    output: Path,
    columns: tuple[str, str | None, str | None],
    degrees: bool,
    format: str | None,
    report: tuple[bool, bool],
) -> None:
    """A bag, or a joints and a features table: aligned in time, written to ``output``."""
    from vmj.data import io
    from vmj.data.timed import import_bag, import_tables

    joints, features, visible = columns
    latency, max_gap = timed.latency, timed.max_gap
    json_out, quiet = report

    names = split_list(joints, "--joints")
    if path is not None:
        if features is not None or visible is not None:
            raise OptionError(
                "--features and --visible pick table columns; a bag has "
                "--features-topic and --visible-topic"
            )
        cols, step = import_bag(
            path,
            _required(timed.joints_topic, "--joints-topic", " to import a bag"),
            names,
            _required(timed.features_topic, "--features-topic", " to import a bag"),
            timed.visible_topic,
            latency=latency,
            max_gap=max_gap,
            degrees=degrees,
        )
        source = str(path)
    else:
        assert timed.joints_file is not None and timed.features_file is not None
        cols, step = import_tables(
            timed.joints_file,
            timed.features_file,
            names,
            split_list(_required(features, "--features", " with --features-file"), "--features"),
            None if visible is None else split_list(visible, "--visible"),
            time_column=timed.time_column,
            latency=latency,
            max_gap=max_gap,
            degrees=degrees,
            format=format,
        )
        source = f"{timed.joints_file} and {timed.features_file}"
    io.write_table(output, cols, io.provenance(step))
    n_joints = len(step["joint_names"])
    n_features = sum(1 for c in cols if c.startswith("s_"))
    clocks = step["time_source"]
    clock_words = {"header": "header stamps", "receive": "receive times"}
    said = {role: clock_words.get(c, c) for role, c in clocks.items()}
    info(
        f"wrote {output}: {step['rows']} frames, {n_joints} joints, {n_features} features from "
        f"{source} ({step['format']}); {step['rows_dropped']} of {step['frames_read']} frames "
        f"without joint samples within {max_gap:g} s dropped; {step['markers_lost']} lost "
        f"markers; clocks: joints {said['joints']}, features {said['features']}, "
        f"latency {step['latency_applied']:g} s applied",
        quiet,
    )
    if json_out:
        emit_json(
            {
                "output": str(output),
                "input": source,
                "format": step["format"],
                "rows": step["rows"],
                "rows_read": step["rows_read"],
                "rows_dropped": step["rows_dropped"],
                "markers_lost": step["markers_lost"],
                "joints": n_joints,
                "features": n_features,
                "joint_names": step["joint_names"],
                "latency": latency,
                "latency_applied": step["latency_applied"],
                "time_source": clocks,
                "max_gap": max_gap,
            }
        )

"""``vmj sweep``: a plan of experiments as one grid, in-process or on a Dask cluster.

The keys a plan's section takes are read here from the commands themselves (the
click parameters of ``vmj collect``, ``vmj corrupt``, ``vmj estimate``, ``vmj
servo``): an option a command gains is a plan key at once, with the command's type and
default.  Paths and the commands' output switches belong to the sweep, not the plan.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from pathlib import Path
from types import UnionType
from typing import (
    TYPE_CHECKING,
    Annotated,
    Any,
    Literal,
    Union,
    get_args,
    get_origin,
    get_type_hints,
)

import typer

from vmj.cli._common import command, emit_json, info, progress_bar
from vmj.cli._options import JsonOption, Quiet

if TYPE_CHECKING:
    from vmj.study.plan import Key, Schema

__all__ = ["app", "plan_schema", "sweep_command"]

app = typer.Typer()

#: options of the commands that only steer their own output or files, not the numbers
_NOT_PLAN_KEYS = frozenset(
    {"quiet", "json", "json_out", "again", "list_scenarios", "require_converged"}
)


def _base(annotation: Any) -> Any:
    """``Annotated[X | None, ...]`` -> ``X``."""
    if get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    args = [a for a in get_args(annotation) if a is not type(None)]
    if get_origin(annotation) in (Union, UnionType) and len(args) == 1:
        return args[0]
    return annotation


def _kind(annotation: Any) -> str | None:
    """The plan kind of a parameter's type (None: a path, which the sweep owns)."""
    base = _base(annotation)
    if base is Path:
        return None
    if get_origin(base) is Literal:
        return "str"
    return {bool: "bool", int: "int", float: "float", str: "str"}.get(base)


def _option(annotation: Any, name: str) -> str:
    for meta in get_args(annotation)[1:] if get_origin(annotation) is Annotated else ():
        decls = [d for d in getattr(meta, "param_decls", ()) or () if d.startswith("--")]
        if decls:
            return str(decls[0].split("/")[0])
    return "--" + name.replace("_", "-")


def _keys(func: Callable[..., Any]) -> dict[str, Key]:
    """The plan keys of a command: its parameters, but paths and output switches."""
    from vmj.study.plan import Key

    hints = get_type_hints(func, include_extras=True)
    keys: dict[str, Key] = {}
    for name, param in inspect.signature(func).parameters.items():
        kind = _kind(hints[name])
        if kind is None or name in _NOT_PLAN_KEYS:
            continue
        required = param.default is inspect.Parameter.empty
        default = None if required else param.default
        keys[name] = Key(name, _option(hints[name], name), kind, default, required)
    return keys


def plan_schema() -> Schema:
    """Every section's keys: the options of its command."""
    from vmj.cli.collect import collect_command
    from vmj.cli.corrupt import corrupt_command
    from vmj.cli.estimate import estimate_command
    from vmj.cli.servo import servo_command
    from vmj.study.plan import COMMANDS

    commands: dict[str, Callable[..., Any]] = {
        "collect": collect_command,
        "corrupt": corrupt_command,
        "estimate": estimate_command,
        "servo": servo_command,
    }
    return {section: _keys(commands[name]) for section, name in COMMANDS.items()}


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

    loaded = load(plan, plan_schema())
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

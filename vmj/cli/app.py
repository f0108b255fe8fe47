"""The ``vmj`` application: the commands of the command modules, joined.

Each command module (``vmj/cli/collect.py``, ...) builds its own :class:`typer.Typer`
with its one command; this module adds them to the root (typer's one file per
command), which owns ``--version``, shell completion and the usage shown by a bare
``vmj``.  :func:`main` is the console entry point: it records the command line for
the provenance and turns usage errors into one line ending with the command's help.
"""

from __future__ import annotations

import sys

import typer

from vmj import __version__
from vmj.cli import collect, corrupt, estimate, report, servo, servo_plot, servo_stats
from vmj.cli._common import help_hint

__all__ = ["app", "main"]

app = typer.Typer(
    name="vmj",
    help="Robust visual-motor Jacobian estimation for uncalibrated visual servoing.",
    invoke_without_command=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

for _module in (collect, corrupt, estimate, servo, servo_stats, servo_plot, report):
    app.add_typer(_module.app)


def _version(value: bool) -> None:
    if value:
        print(f"vmj {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    ctx: typer.Context,
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Show the version."
    ),
) -> None:
    """Robust visual-motor Jacobian estimation for uncalibrated visual servoing."""
    if ctx.invoked_subcommand is None:
        print(ctx.get_help())
        raise typer.Exit()


# Options whose value may be left out: ``--reference`` alone means ``--reference exact``.
_OPTIONAL_VALUE = {"--reference": "exact"}


def _fill_optional_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    for i, arg in enumerate(argv):
        out.append(arg)
        if arg in _OPTIONAL_VALUE:
            nxt = argv[i + 1] if i + 1 < len(argv) else None
            if nxt is None or nxt.startswith("-"):
                out.append(_OPTIONAL_VALUE[arg])
    return out


def main(argv: list[str] | None = None) -> int:
    """Run ``vmj ARGV`` (default: the process's arguments); returns the exit code.

    A usage error (an unknown option, a value of the wrong type or not among the
    choices) is one line on stderr naming the command's help, exit code 2.
    """
    from vmj.data.io import set_command_line

    argv = list(sys.argv[1:] if argv is None else argv)
    set_command_line(argv)
    try:
        rc = app(args=_fill_optional_values(argv), prog_name="vmj", standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        print("vmj: interrupted", file=sys.stderr)
        return 130
    except typer.TyperException as exc:  # click's usage errors (vendored by typer)
        ctx = getattr(exc, "ctx", None)
        path = ctx.command_path if ctx is not None else "vmj"
        message = " ".join(exc.format_message().split())
        print(f"vmj: error: {message} {help_hint(path)}", file=sys.stderr)
        return 2
    return rc if isinstance(rc, int) else 0

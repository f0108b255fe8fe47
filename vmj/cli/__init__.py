"""The ``vmj`` command line: one module per subcommand, joined here."""

from __future__ import annotations

import sys

import typer

from vmj import __version__
from vmj.data.io import set_command_line

app = typer.Typer(
    name="vmj",
    help="Robust visual-motor Jacobian estimation for uncalibrated visual servoing.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)


def _version(value: bool) -> None:
    if value:
        print(f"vmj {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Show the version."),
) -> None:
    """Robust visual-motor Jacobian estimation for uncalibrated visual servoing."""


def _register() -> None:
    from vmj.cli import collect, corrupt, estimate, report, servo

    for module in (collect, corrupt, estimate, servo, report):
        module.register(app)


_register()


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
    """Console entry point; click usage errors become one line on stderr."""
    argv = list(sys.argv[1:] if argv is None else argv)
    set_command_line(argv)
    argv = _fill_optional_values(argv)
    try:
        rc = app(args=argv, standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        print("vmj: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        # usage errors (typer's vendored click: UsageError, BadParameter, ...)
        if hasattr(exc, "format_message") and hasattr(exc, "exit_code"):
            message = " ".join(str(exc.format_message()).split())
            print(f"vmj: error: {message} (see 'vmj --help')", file=sys.stderr)
            return 2
        raise
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":
    sys.exit(main())

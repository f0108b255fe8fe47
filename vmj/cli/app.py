"""The ``vmj`` application: the commands of the command modules, joined.

Each command module (``vmj/cli/collect.py``, ...) builds its own :class:`typer.Typer`
with its one command; this module adds them to the root (typer's one file per
command), which owns ``--version``, shell completion and the usage shown by a bare
``vmj``.  :func:`main` is the console entry point: it sets the command line of the
provenance for the call (:func:`vmj.data.io.run_context`) and turns usage errors into
one line ending with the command's help.

A process imports only the command it runs: ``vmj estimate ...`` builds a root with
the ``estimate`` module alone (the others, and what they import, stay unloaded);
``app``, a bare ``vmj``, ``--help`` and shell completion load every command.  A new
command is one entry of :data:`COMMANDS`.
"""

from __future__ import annotations

import functools
import importlib
import os
import sys
from collections.abc import Iterable
from typing import Any

import typer
from typer.models import TyperInfo

from vmj import __version__
from vmj.cli._common import INTERRUPT_TOLD, help_hint

__all__ = ["COMMANDS", "app", "build_app", "main"]

#: command -> its module in ``vmj.cli``, in the order ``vmj --help`` lists them
COMMANDS = {
    "collect": "collect",
    "import": "import_",
    "corrupt": "corrupt",
    "estimate": "estimate",
    "servo": "servo",
    "servo-stats": "servo_stats",
    "servo-plot": "servo_plot",
    "report": "report",
    "sweep": "sweep",
}


def _command_apps(names: Iterable[str]) -> list[TyperInfo]:
    return [TyperInfo(importlib.import_module(f"vmj.cli.{COMMANDS[name]}").app) for name in names]


class _Root(typer.Typer):
    """The root app; its commands are imported when typer first asks for them."""

    def __init__(self, names: Iterable[str], **kwargs: Any) -> None:
        self._names = list(names)
        self._groups: list[TyperInfo] | None = None
        super().__init__(**kwargs)

    @property
    def registered_groups(self) -> list[TyperInfo]:
        if self._groups is None:
            self._groups = _command_apps(self._names)
        return self._groups

    @registered_groups.setter
    def registered_groups(self, value: list[TyperInfo]) -> None:
        if value:  # typer's __init__ sets [], before anything is loaded
            self._groups = list(value)


def build_app(names: Iterable[str] = tuple(COMMANDS)) -> typer.Typer:
    """The ``vmj`` root with the commands ``names`` (imported on first use)."""
    root = _Root(
        names,
        name="vmj",
        help="Robust visual-motor Jacobian estimation for uncalibrated visual servoing.",
        invoke_without_command=True,
        pretty_exceptions_enable=False,
        rich_markup_mode=None,
    )
    root.callback()(_root)
    return root


def _version(value: bool) -> None:
    if value:
        print(f"vmj {__version__}")
        raise typer.Exit()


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
    choices) is one line on stderr naming the command's help, exit code 2.  A Ctrl-C
    at any statement of it (the start-up imports, the run context, the command) is the
    one interrupt line and exit code 130.
    """
    try:
        return _main(argv)
    except KeyboardInterrupt:  # outside a command's own guard: the same one line
        print("vmj: interrupted; no output written", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
    from vmj.data._run import run_context
    from vmj.plugins import PluginError

    process = argv is None  # the process's own command: it ends when this returns
    argv = list(sys.argv[1:] if argv is None else argv)
    with run_context(["vmj", *argv]):  # the provenance's command line, for this call only
        try:
            return _run(argv)
        except PluginError as e:  # a broken plugin met while the commands load
            print(f"vmj: error: {e}", file=sys.stderr)
            return 2
        finally:
            if process:
                # free what reference cycles hold (an error's traceback keeps the frames of
                # a pyarrow table) now, while pyarrow's threads run: freed at interpreter
                # exit instead, pyarrow aborts the process in about one run of eight
                # ("terminate called without an active exception", exit -6)
                import gc

                gc.collect()


def _run(argv: list[str]) -> int:
    completing = any(key.endswith("_COMPLETE") for key in os.environ if key.startswith("_VMJ"))
    names: tuple[str, ...] | None = None  # every command
    if argv[:1] == ["--version"]:
        names = ()  # the version needs no command
    elif argv and argv[0] in COMMANDS and not completing:
        names = (argv[0],)
    told = INTERRUPT_TOLD.set(False)
    try:  # the command is built in here: a Ctrl-C while typer builds it is the one line too
        root = _command(names)
        rc = root(args=_fill_optional_values(argv), prog_name="vmj", standalone_mode=False)
        if rc == 130 and not INTERRUPT_TOLD.get():
            # typer turns a Ctrl-C while it parses (before the command's guard) into a
            # silent exit code 130: the same one line as everywhere else
            print("vmj: interrupted; no output written", file=sys.stderr)
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except (typer.Abort, KeyboardInterrupt):  # before a command's own guard (start-up)
        print("vmj: interrupted; no output written", file=sys.stderr)
        return 130
    except typer.TyperException as exc:  # click's usage errors (vendored by typer)
        ctx = getattr(exc, "ctx", None)
        path = ctx.command_path if ctx is not None else "vmj"
        message = " ".join(exc.format_message().split())
        print(f"vmj: error: {message} {help_hint(path)}", file=sys.stderr)
        return 2
    except Exception as exc:  # a Ctrl-C wrapped by the import it hit (RuntimeError of
        if not _from_interrupt(exc):  # __set_name__, typer's lazy imports at start-up)
            raise
        print("vmj: interrupted; no output written", file=sys.stderr)
        return 130
    finally:
        INTERRUPT_TOLD.reset(told)
    return rc if isinstance(rc, int) else 0


@functools.cache
def _command(names: tuple[str, ...] | None) -> Any:
    """The click command of the root with the commands ``names`` (``None``: :data:`app`),
    built once a process.  Built afresh, each call would pay typer's construction of the
    command and of every parameter's converter again (about 40 ms; what an in-process
    caller of :func:`main`, such as the tests, would pay on each call)."""
    return typer.main.get_command(app if names is None else build_app(names))


def _from_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` was caused by a Ctrl-C (a ``KeyboardInterrupt`` in its chain)."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


#: the whole application (every command): for tests, completion and the usage
app = build_app()

"""The guards every command runs under: path checks, signals, missing extras, OS errors.

Used by :func:`vmj.cli._common.command`; nothing here is called by a command itself.
"""

from __future__ import annotations

import functools
import inspect
import itertools
import os
import signal
import sys
import threading
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from typing import Any

__all__ = [
    "END_SIGNALS",
    "Signalled",
    "check_paths",
    "missing_module",
    "os_error",
    "print_notes",
    "remove_killed_temporaries",
    "signals_end_the_command",
    "silence_stdout",
]


class Signalled(BaseException):
    """SIGTERM or SIGHUP arrived: unwinds the command like ``KeyboardInterrupt``."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        self.name = signal.Signals(signum).name
        super().__init__(self.name)


def _raise_signalled(signum: int, frame: object) -> None:
    for sig in END_SIGNALS:  # a second signal must not interrupt the clean-up
        signal.signal(sig, signal.SIG_IGN)
    raise Signalled(signum)


#: the signals that end a command like Ctrl-C does
END_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


@contextmanager
def signals_end_the_command() -> Iterator[None]:
    """SIGTERM and SIGHUP raise :class:`Signalled` while the command runs (main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _raise_signalled) for sig in END_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _path_items(value: Any) -> list[str]:
    if value is None:
        return []
    if isinstance(value, (list, tuple)):
        return [os.fspath(v) for v in value if v is not None]
    return [os.fspath(value)]


def _raw_spelling(path: str, decls: Sequence[str] = ()) -> str:
    """The path as typed on the command line (a ``Path`` drops a trailing ``/`` and makes
    an empty one ``.``; ``decls``, the option's names, find an empty one)."""
    from vmj.data._files import command_line

    tokens = command_line()[1:]
    if path == ".":
        for before, token in itertools.pairwise(tokens):
            if token == "" and before in decls:
                return ""
        if any(t.endswith("=") and t[:-1] in decls for t in tokens):
            return ""
    for token in tokens:
        for text in (token, token.partition("=")[2] if token.startswith("--") else ""):
            same = os.path.normpath(text) == os.path.normpath(path)
            if text.endswith("/") and len(text) > 1 and same:
                return text
    return path


@functools.cache
def _typer_params(func: Any) -> dict[str, Any]:
    """typer's view of the function's parameters (their Option/Argument infos), once."""
    from typer.utils import get_params_from_function

    return get_params_from_function(func)


def _param_label(func: Any, param: str, names: Mapping[str, str], short: bool = False) -> str:
    """The option (``--output``; ``short``: ``-o``) or argument (``MEMORY``) of ``param``."""
    from typer.models import ArgumentInfo, OptionInfo

    info = _typer_params(func).get(param)
    default = info.default if info is not None else None
    if isinstance(default, OptionInfo):
        decls = [d for d in default.param_decls or () if d.startswith("-")]
        if decls:
            return min(decls, key=len) if short else max(decls, key=len)
        return "--" + param.replace("_", "-")
    if isinstance(default, ArgumentInfo) or inspect.signature(func).parameters[param].default is (
        inspect.Parameter.empty
    ):
        return param.upper()  # typer makes a parameter without a default an argument
    return names.get(param, "--" + param.replace("_", "-"))


def check_paths(
    func: Any,
    bound: Mapping[str, Any],
    inputs: Sequence[str],
    outputs: Sequence[str],
    directories: Sequence[str],
    names: Mapping[str, str],
) -> str | None:
    """Check the paths (see :func:`vmj.data._files.check_distinct`).

    Returns the option of an output ``-`` when ``--json`` is also given (both would be
    stdout: the caller refuses it as a usage error), else None.
    """
    if not inputs and not outputs:
        return None
    from vmj.data._files import check_distinct

    def listed(params: Sequence[str]) -> list[tuple[str, str]]:
        return [
            (_param_label(func, p, names), _raw_spelling(path, _decls(func, p)))
            for p in params
            for path in _path_items(bound.get(p))
        ]

    dirs = [_param_label(func, p, names) for p in directories]
    out = listed(outputs)
    check_distinct(listed(inputs), out, directories=dirs)
    for p in outputs:
        if "-" in _path_items(bound.get(p)) and _json_requested(func, bound):
            return _param_label(func, p, names, short=True)
    return None


def _decls(func: Any, param: str) -> tuple[str, ...]:
    """The option names of ``param`` (none for an argument)."""
    from typer.models import OptionInfo

    info = _typer_params(func).get(param)
    default = info.default if info is not None else None
    if isinstance(default, OptionInfo):
        decls = tuple(d for d in default.param_decls or () if d.startswith("-"))
        return decls or ("--" + param.replace("_", "-"),)
    return ()


def _json_requested(func: Any, bound: Mapping[str, Any]) -> bool:
    """Whether the command's ``--json`` flag (if it has one) is set."""
    from typer.models import OptionInfo

    for name, info in _typer_params(func).items():
        default = info.default
        if isinstance(default, OptionInfo) and "--json" in (default.param_decls or ()):
            return bool(bound.get(name, False))
    return False


def remove_killed_temporaries(bound: Mapping[str, Any], outputs: Sequence[str]) -> None:
    """The temporary files a killed vmj writer left in the folders this command writes
    into (``.NAME.vmj-PID-*.tmp`` whose process is gone), removed as the command starts."""
    from pathlib import Path

    from vmj.data._files import STDIO, remove_stale_temporaries

    folders = set()
    for param in outputs:
        for path in _path_items(bound.get(param)):
            if path != STDIO:
                target = Path(path)
                folders.add(target if target.is_dir() else target.parent)
    for folder in sorted(folders):
        remove_stale_temporaries(folder)


def missing_module(exc: ModuleNotFoundError) -> str:
    """The line for a missing optional module; any other missing module is a bug."""
    from vmj._extras import missing_extra

    message = missing_extra(exc)
    if message is None:
        raise exc
    return message


def os_error(exc: OSError) -> str:
    reason = os.strerror(exc.errno) if exc.errno else str(exc)
    where = f"{os.fsdecode(exc.filename)}: " if exc.filename is not None else ""
    return f"{where}{reason}"


def silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's last flush does not fail again."""
    with suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def print_notes(done: bool) -> None:
    """The warnings the data layer noted (malformed provenance, ...), after a success."""
    from vmj.data._files import take_notes

    notes = take_notes()
    if done:
        for note in notes:
            print(f"vmj: warning: {note}", file=sys.stderr)

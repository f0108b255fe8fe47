"""What every command shares: registration with one-line errors, lists, progress bars.

A command module builds its own :class:`typer.Typer` and registers its command with
:func:`command`, which turns every :class:`vmj.errors.VmjError` raised below into one
line on stderr (``vmj: error: <message>``, exit code 2).  A
:class:`vmj.errors.ParameterError` names the parameter by its library name
(``max_iter``); the line names the option instead (``--max-iter``), through the
command's map where the two differ (``method`` -> ``--estimator``).

The CLI parses and reports; it does not validate.  The parsers here only turn text
into values (a comma list into items, items into numbers); every rule a value must
satisfy is checked by the layer that owns the parameter.  A parse error is an
:class:`OptionError`: a usage error, which ends with the command's own help.
"""

from __future__ import annotations

import functools
import inspect
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from contextvars import ContextVar
from typing import TYPE_CHECKING, Any, TypeVar

import typer

from vmj.cli._guard import (
    Signalled,
    check_paths,
    missing_module,
    os_error,
    print_notes,
    remove_killed_temporaries,
    signals_end_the_command,
    silence_stdout,
)
from vmj.errors import ParameterError, VmjError

if TYPE_CHECKING:
    from pathlib import Path

    from rich.console import Console

    from vmj._types import Array
    from vmj.sim.scene import Scene

__all__ = [
    "INTERRUPT_TOLD",
    "OptionError",
    "command",
    "complete_names",
    "emit_json",
    "fail",
    "help_hint",
    "info",
    "kernel_note",
    "one_value",
    "option_name",
    "parse_floats",
    "parse_ints",
    "progress_bar",
    "read_memory",
    "split_list",
    "stderr",
]

#: set when a command's guard has told of a Ctrl-C (``vmj.cli.app`` says it otherwise)
INTERRUPT_TOLD: ContextVar[bool] = ContextVar("vmj_interrupt_told", default=False)

F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")


#: the console width when stderr is not a terminal (tables take their natural width)
_UNCUT_WIDTH = 1000


class _LazyConsole:
    """The rich console on stderr, made on first use (rich takes a while to import)."""

    def __init__(self) -> None:
        self._console: Console | None = None

    def get(self) -> Console:
        if self._console is None:
            from rich import console

            out = console.Console(stderr=True, highlight=False, soft_wrap=True)
            if not out.is_terminal and "COLUMNS" not in os.environ:
                # a file or a pipe has no width: never cut a table to 80 columns there
                out = console.Console(
                    stderr=True, highlight=False, soft_wrap=True, width=_UNCUT_WIDTH
                )
            self._console = out
        return self._console

    def __getattr__(self, name: str) -> Any:
        return getattr(self.get(), name)


#: rich output on stderr: ``stderr.print(table)``
stderr = _LazyConsole()


class OptionError(VmjError):
    """The command line itself is wrong (a malformed list): a usage error.

    Printed as any error, followed by the command's help hint.
    """


def fail(message: str) -> None:
    """One line on stderr, exit code 2."""
    print(f"vmj: error: {message}", file=sys.stderr)
    raise typer.Exit(2)


def help_hint(command_path: str) -> str:
    """The pointer every usage error ends with: ``(see 'vmj collect --help')``."""
    return f"(see '{command_path} --help')"


def info(message: str, quiet: bool = False) -> None:
    """A summary line on stderr (rich), unless ``quiet``."""
    if not quiet:
        stderr.print(message)


def kernel_note(backend: str, work: int, *, online: bool = False, quiet: bool = False) -> None:
    """One line before numba compiles the IRLS kernel for the first time on this machine.

    The first compile takes about ten seconds (cached on disk afterwards); without the line
    a first run looks stuck.  Printed only when the run will use numba (``backend`` and
    ``work`` as :func:`vmj.estimation.params.resolve_backend` decides) and its on-disk
    cache is not there yet; numba itself is not imported here.
    """
    if quiet or backend == "numpy":
        return
    from importlib.util import find_spec

    from vmj.estimation.params import NUMBA_MIN_WORK, kernels_compiled

    if backend == "auto" and not online and work < NUMBA_MIN_WORK:
        return
    if find_spec("numba") is None or kernels_compiled():
        return
    info("compiling the IRLS kernel (numba) for its first use here: about 10 s, cached afterwards")


def _kept() -> str:
    """What an interrupted command leaves (:attr:`vmj.data.io.RunContext.kept`)."""
    from vmj.data._run import current_run

    return current_run().kept or "no output written"


def option_name(param: str, options: Mapping[str, str]) -> str:
    """The option of the library parameter ``param``: the command's map, else ``--param``."""
    return options.get(param, "--" + param.replace("_", "-"))


def command(
    app: typer.Typer,
    name: str,
    options: Mapping[str, str] | None = None,
    *,
    inputs: Sequence[str] = (),
    outputs: Sequence[str] = (),
    directories: Sequence[str] = (),
) -> Callable[[F], F]:
    """Register the decorated function as ``vmj NAME`` with one-line errors.

    ``options`` maps library parameter names to this command's options where the
    option is not ``--`` + the name with dashes (``{"method": "--estimator"}``).
    ``inputs`` and ``outputs`` name the function's parameters that hold paths
    (``Path``, ``Path | None`` or a list of them): before the function runs, an
    output that is one of the inputs or another output (links followed, ``..``
    normalised, hard links by inode), a path ending in ``/`` (except the parameters
    in ``directories``) and two inputs from stdin (``-``) are one-line errors.
    SIGTERM and SIGHUP end the command like Ctrl-C (temporary files removed, exit
    128 + the signal); a missing optional module names the extra to install.  The
    command runs in a fresh run context (:func:`vmj.data.io.run_context`: the command
    line in force, nothing read from stdin yet, no notes), reset when it returns.
    The function itself is returned unchanged (called directly, it raises).
    """
    names = dict(options or {})

    def register(func: F) -> F:
        signature = inspect.signature(func)
        unknown = [p for p in (*inputs, *outputs) if p not in signature.parameters]
        if unknown:
            raise TypeError(f"vmj {name}: no parameter {unknown[0]!r} to check as a path")

        @functools.wraps(func)
        def run(*args: Any, **kwargs: Any) -> Any:
            from vmj.data._run import run_context

            with run_context():  # this command's stdin and notes; the command line kept
                return call(*args, **kwargs)

        def call(*args: Any, **kwargs: Any) -> Any:
            done = False
            try:
                with signals_end_the_command():
                    bound = signature.bind_partial(*args, **kwargs).arguments
                    stdout = check_paths(func, bound, inputs, outputs, directories, names)
                    if stdout is not None:
                        raise OptionError(
                            f"--json and {stdout} - both write to stdout: give {stdout} a file name"
                        )
                    remove_killed_temporaries(bound, outputs)
                    result = func(*args, **kwargs)
                done = True
                return result
            except OptionError as exc:
                fail(f"{exc} {help_hint('vmj ' + name)}")
            except ParameterError as exc:
                fail(exc.message_for(option_name(exc.param, names)))
            except VmjError as exc:
                fail(str(exc))
            except ModuleNotFoundError as exc:
                fail(missing_module(exc))
            except BrokenPipeError:
                silence_stdout()  # the reader of stdout left: end quietly, as a pipe does
                raise typer.Exit(128 + 13) from None
            except OSError as exc:
                fail(os_error(exc))
            except MemoryError:
                fail(f"vmj {name} ran out of memory; no output written")
            except KeyboardInterrupt:
                print(f"vmj: interrupted; {_kept()}", file=sys.stderr)
                INTERRUPT_TOLD.set(True)
                raise typer.Exit(130) from None
            except Signalled as exc:
                print(f"vmj: terminated by {exc.name}; {_kept()}", file=sys.stderr)
                raise typer.Exit(128 + exc.signum) from None
            finally:
                print_notes(done)
            return None

        app.command(name)(run)
        return func

    return register


# ----------------------------------------------------------------------------- json


def _jsonable(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays as Python values, non-finite floats as None."""
    if isinstance(obj, Mapping):
        return {str(key): _jsonable(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(item) for item in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, int):
        return int(obj)
    tolist = getattr(obj, "tolist", None)  # numpy scalars and arrays, without importing numpy
    if callable(tolist):
        return _jsonable(tolist())
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def emit_json(obj: Any) -> None:
    """Print ``obj`` as one JSON document on stdout (the ``--json`` summary).

    Keys keep their insertion order; numpy scalars and arrays become Python numbers and
    lists; NaN and infinities become ``null`` (the output is strict JSON).
    """
    text = json.dumps(_jsonable(obj), allow_nan=False)
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


# -------------------------------------------------------------------------- parsing


def split_list(text: str, option: str, *, unique: bool = False) -> list[str]:
    """``"lls, irls-gm"`` -> ``["lls", "irls-gm"]``: the one parser of comma lists.

    Items are stripped of spaces.  An empty item (``"100,,200"``, a trailing comma)
    and an empty list are errors naming ``option``; with ``unique`` (a list of
    distinct things: estimators, K), so is an item given twice.
    """
    if not text.strip():
        raise OptionError(f"{option}: expected a comma list, got an empty string")
    items = [item.strip() for item in text.split(",")]
    if "" in items:
        raise OptionError(f"{option}: empty item in {text!r}")
    if unique:
        repeated = [item for i, item in enumerate(items) if item in items[:i]]
        if repeated:
            raise OptionError(f"{option}: {repeated[0]!r} given twice in {text!r}")
    return items


def parse_ints(text: str, option: str, *, unique: bool = True) -> tuple[int, ...]:
    """A comma list of integers: ``"50,200"`` -> ``(50, 200)`` (distinct, by default)."""
    items = split_list(text, option, unique=unique)
    try:
        return tuple(int(item) for item in items)
    except ValueError:
        raise OptionError(f"{option}: expected comma-separated integers, got {text!r}") from None


def parse_floats(text: str | None, option: str) -> Array | None:
    """A comma list of numbers as an array (``None`` stays ``None``): a joint vector.

    Only the syntax is checked here; how many values, and which, is the rule of the
    function that takes the vector.
    """
    if text is None:
        return None
    import numpy as np

    items = split_list(text, option)
    try:
        return np.array([float(item) for item in items], dtype=np.float64)
    except ValueError:
        raise OptionError(f"{option}: expected comma-separated numbers, got {text!r}") from None


def one_value(items: Sequence[T], option: str, command_name: str, what: str) -> T:
    """The one item of a list option of a command that takes a single value."""
    if len(items) != 1:
        raise OptionError(
            f"{option}: vmj {command_name} runs one {what}, got {len(items)} "
            f"({','.join(map(str, items))})"
        )
    return items[0]


def complete_names(names: Sequence[str]) -> Callable[[str], list[str]]:
    """Shell completion of a comma list of ``names``: completes the last item."""

    def complete(incomplete: str) -> list[str]:
        head, comma, last = incomplete.rpartition(",")
        given = set(head.split(",")) if comma else set()
        return [f"{head}{comma}{n}" for n in names if n.startswith(last) and n not in given]

    return complete


# ------------------------------------------------------------------------- progress


#: seconds between two progress lines when stderr is not a terminal
PLAIN_INTERVAL_S = 5.0


@contextmanager
def progress_bar(
    description: str, total: int, enabled: bool = True
) -> Iterator[Callable[[int], None]]:
    """Progress on stderr; yields ``advance(n)``.

    A rich bar when stderr is a terminal; otherwise (a log, a pipe) one plain line every
    :data:`PLAIN_INTERVAL_S` seconds, ``collect (geometric): 1200/5000 (24%), 5 s``,
    and a last one at the end, so work shorter than that interval prints nothing.
    """
    if not enabled:
        yield lambda n: None
        return
    if not stderr.is_terminal:
        with _plain_progress(description, total) as advance:
            yield advance
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=stderr.get(),
        transient=False,
    ) as progress:
        task = progress.add_task(description, total=total)
        yield lambda n: progress.advance(task, n)


@contextmanager
def _plain_progress(description: str, total: int) -> Iterator[Callable[[int], None]]:
    start = time.monotonic()
    state = {"done": 0, "last": start}

    def line(now: float) -> None:
        done = state["done"]
        share = f" ({done / total:.0%})" if total > 0 else ""
        print(f"{description}: {done}/{total}{share}, {now - start:.0f} s", file=sys.stderr)
        sys.stderr.flush()
        state["last"] = now

    def advance(n: int) -> None:
        state["done"] += n
        now = time.monotonic()
        if now - state["last"] >= PLAIN_INTERVAL_S:
            line(now)

    yield advance
    now = time.monotonic()
    if now - start >= PLAIN_INTERVAL_S:
        line(now)


def read_memory(
    path: Path, scene: Scene
) -> tuple[tuple[Array, Array], dict[str, Any], list[dict[str, Any]]]:
    """A starting memory file for ``scene``: the pairs, the provenance inputs, the parents."""
    from vmj.data.memory import load_memory

    mem, provenance, digest = load_memory(path, scene)
    pairs = int(mem[0].shape[0])
    return mem, {"memory": {"path": str(path), "hash": digest, "pairs": pairs}}, [provenance]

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
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any, TypeVar

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from vmj.errors import ParameterError, VmjError

if TYPE_CHECKING:
    from pathlib import Path

    from vmj._types import Array
    from vmj.sim.scene import Scene

__all__ = [
    "OptionError",
    "command",
    "complete_names",
    "fail",
    "help_hint",
    "info",
    "one_value",
    "option_name",
    "parse_floats",
    "parse_ints",
    "progress_bar",
    "read_memory",
    "split_list",
    "stderr",
]

F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")

stderr = Console(stderr=True, highlight=False, soft_wrap=True)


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


def option_name(param: str, options: Mapping[str, str]) -> str:
    """The option of the library parameter ``param``: the command's map, else ``--param``."""
    return options.get(param, "--" + param.replace("_", "-"))


def command(
    app: typer.Typer, name: str, options: Mapping[str, str] | None = None
) -> Callable[[F], F]:
    """Register the decorated function as ``vmj NAME`` with one-line errors.

    ``options`` maps library parameter names to this command's options where the
    option is not ``--`` + the name with dashes (``{"method": "--estimator"}``).
    The function itself is returned unchanged (called directly, it raises).
    """
    names = dict(options or {})

    def register(func: F) -> F:
        @functools.wraps(func)
        def run(*args: Any, **kwargs: Any) -> Any:
            try:
                return func(*args, **kwargs)
            except OptionError as exc:
                fail(f"{exc} {help_hint('vmj ' + name)}")
            except ParameterError as exc:
                fail(exc.message_for(option_name(exc.param, names)))
            except VmjError as exc:
                fail(str(exc))
            except KeyboardInterrupt:
                print("vmj: interrupted; no output written", file=sys.stderr)
                raise typer.Exit(130) from None
            return None

        app.command(name)(run)
        return func

    return register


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


@contextmanager
def progress_bar(
    description: str, total: int, enabled: bool = True
) -> Iterator[Callable[[int], None]]:
    """A rich progress bar on stderr; yields ``advance(n)``."""
    if not enabled:
        yield lambda n: None
        return
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=stderr,
        transient=False,
    ) as progress:
        task = progress.add_task(description, total=total)
        yield lambda n: progress.advance(task, n)


def read_memory(
    path: Path, scene: Scene
) -> tuple[tuple[Array, Array], dict[str, Any], list[dict[str, Any]]]:
    """A starting memory file for ``scene``: the pairs, the provenance inputs, the parents."""
    from vmj.data.memory import load_memory

    mem, provenance, digest = load_memory(path, scene)
    pairs = int(mem[0].shape[0])
    return mem, {"memory": {"path": str(path), "hash": digest, "pairs": pairs}}, [provenance]

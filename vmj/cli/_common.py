"""What every subcommand shares: error reporting, progress bars, list parsing."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

import numpy as np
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

from vmj.errors import VmjError

F = TypeVar("F", bound=Callable[..., Any])

stderr = Console(stderr=True, highlight=False, soft_wrap=True)


def fail(message: str) -> None:
    """One line on stderr, exit code 2."""
    print(f"vmj: error: {message}", file=sys.stderr)
    raise typer.Exit(2)


def info(message: str, quiet: bool = False) -> None:
    if not quiet:
        stderr.print(message)


def handle_errors(func: F) -> F:
    """Turn user-facing errors into one line on stderr and a non-zero exit."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except VmjError as exc:
            fail(str(exc))
        except KeyboardInterrupt:
            print("vmj: interrupted; no output written", file=sys.stderr)
            raise typer.Exit(130) from None
        return None

    return wrapper  # type: ignore[return-value]


@contextmanager
def progress_bar(description: str, total: int, enabled: bool = True) -> Iterator[Callable[[int], None]]:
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


def parse_floats(text: str | None, what: str, n: int | None = None) -> np.ndarray | None:
    """``"0,0.6,0,1.3"`` -> array; one clear error otherwise."""
    if text is None:
        return None
    try:
        values = np.array([float(x) for x in text.replace(" ", "").split(",") if x != ""])
    except ValueError:
        raise VmjError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if n is not None and values.size != n:
        raise VmjError(f"{what}: expected {n} values, got {values.size}")
    if not np.all(np.isfinite(values)):
        raise VmjError(f"{what}: values must be finite")
    return values


def parse_ints(text: str, what: str) -> list[int]:
    try:
        return [int(x) for x in text.replace(" ", "").split(",") if x != ""]
    except ValueError:
        raise VmjError(f"{what}: expected comma-separated integers, got {text!r}") from None

"""The run context: what one command's provenance and messages come from.

Re-exported by :mod:`vmj.data.io` (``io.run_context``, ``io.command_line``, ...).  A
:class:`RunContext` holds the command line (written into every provenance step), the
bytes of stdin once read (``-`` as an input: read whole, once, so the content hash and
the reader see the same bytes) and the notes (warnings the CLI prints after a
success, e.g. a malformed provenance ignored).

The current context lives in a :class:`contextvars.ContextVar`, as :mod:`decimal`
keeps its arithmetic context: the CLI sets a fresh one for the duration of each
command with :func:`run_context` and resets it afterwards, so two commands run in one
process (tests, a notebook) never see each other's command line, stdin or notes.  A
context variable rather than an argument because the readers sit at the bottom of
long call chains (``io.provenance`` in every library function that writes a file,
``io.note`` under ``io.read_table``); threading a context through all of them would
touch every signature.  Outside any command (library use), the first access creates a
context for the current thread (or task), which lasts like the old process globals.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator, Sequence
from contextvars import ContextVar
from dataclasses import dataclass, field

__all__ = [
    "RunContext",
    "command_line",
    "current_run",
    "note",
    "run_context",
    "set_command_line",
    "take_notes",
]


@dataclass
class RunContext:
    """One command's command line (``None``: the process's), stdin bytes and notes."""

    argv: list[str] | None = None
    stdin: bytes | None = None
    notes: list[str] = field(default_factory=list)
    #: what an interrupted command leaves on purpose (a sweep's finished cells), for the
    #: CLI's last line; None: nothing (no output written)
    kept: str | None = None

    def command_line(self) -> list[str]:
        """The full command line, as typed (program name reduced to ``vmj``)."""
        if self.argv is not None:
            return list(self.argv)
        argv = list(sys.argv)
        if argv:
            argv[0] = "vmj"
        return argv


_RUN: ContextVar[RunContext] = ContextVar("vmj_run")


def current_run() -> RunContext:
    """The run context in force (outside any command: this thread's, made on first use)."""
    run = _RUN.get(None)
    if run is None:
        run = RunContext()
        _RUN.set(run)
    return run


@contextlib.contextmanager
def run_context(argv: Sequence[str] | None = None) -> Iterator[RunContext]:
    """A fresh run context (command line ``argv``, ``vmj`` first) for the ``with`` block.

    ``None`` keeps the command line of the context in force.  Stdin and notes start
    empty; on leaving, the context in force before is restored.
    """
    line = current_run().command_line() if argv is None else list(argv)
    run = RunContext(argv=line)
    token = _RUN.set(run)
    try:
        yield run
    finally:
        _RUN.reset(token)


def set_command_line(argv: list[str]) -> None:
    """Start a new command in the context in force: command line ``vmj ARGV``, stdin and
    notes forgotten (for callers without a ``with`` block; the CLI uses :func:`run_context`)."""
    _RUN.set(RunContext(argv=["vmj", *argv]))


def command_line() -> list[str]:
    """The full command line of the current run, as typed (program name ``vmj``)."""
    return current_run().command_line()


def note(message: str) -> None:
    """Record a warning for the CLI to print (a problem ignored, e.g. bad provenance)."""
    notes = current_run().notes
    if message not in notes:
        notes.append(message)


def take_notes() -> list[str]:
    """The warnings recorded in the current run since the last call (and forget them)."""
    run = current_run()
    notes, run.notes = run.notes, []
    return notes

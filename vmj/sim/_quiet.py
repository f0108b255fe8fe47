"""Keep stdout for data: send C-level prints of third-party libraries to stderr."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Redirect file descriptor 1 to 2 for the duration (C code ignores ``sys.stdout``)."""
    try:
        fd = sys.stdout.fileno()
        sys.stdout.flush()
    except (AttributeError, OSError, ValueError):  # no real stdout (e.g. captured)
        yield
        return
    saved = os.dup(fd)
    try:
        os.dup2(2, fd)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, fd)
        os.close(saved)

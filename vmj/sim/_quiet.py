"""Keep stdout for data: send C-level prints of third-party libraries to stderr.

In a worker process (:func:`silence_worker`) stdout is not the command's: it is
closed to C and Python prints alike (pointed at the null device), and the prints
:func:`stdout_to_stderr` would move to stderr (PyBullet's build-time banner, once per
worker) are dropped too, so a pool of workers adds nothing to the command's output.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

__all__ = ["silence_worker", "stdout_to_stderr"]

#: where :func:`stdout_to_stderr` sends file descriptor 1 (stderr; the null device in a
#: silenced worker)
_TARGET: int = 2


def silence_worker() -> None:
    """In a worker process: stdout to the null device for good, banners dropped."""
    global _TARGET
    if _TARGET != 2:
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    with contextlib.suppress(AttributeError, OSError, ValueError):
        sys.stdout.flush()
    os.dup2(devnull, 1)
    _TARGET = devnull


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Redirect file descriptor 1 to 2 for the duration (C code ignores ``sys.stdout``).

    In a silenced worker (:func:`silence_worker`), descriptors 1 and 2 both go to the
    null device for the duration (some builds of PyBullet print their banner on
    stderr); stderr is back afterwards, for real errors.
    """
    try:
        fd = sys.stdout.fileno()
        sys.stdout.flush()
    except (AttributeError, OSError, ValueError):  # no real stdout (e.g. captured)
        yield
        return
    fds = [fd] if _TARGET == 2 else [fd, 2]
    saved = [os.dup(f) for f in fds]
    try:
        for f in fds:
            os.dup2(_TARGET, f)
        yield
    finally:
        sys.stdout.flush()
        for f, old in zip(fds, saved, strict=True):
            os.dup2(old, f)
            os.close(old)

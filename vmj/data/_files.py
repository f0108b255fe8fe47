"""File-system helpers of the file contract: content hashes, atomic writes, early checks.

Re-exported by :mod:`vmj.data.io` (``io.atomic_path``, ...), where callers find them.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

from vmj.errors import VmjError

__all__ = ["atomic_path", "check_writable", "file_hash"]


def file_hash(path: str | os.PathLike[str]) -> str:
    """``sha256:<hex>`` of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return "sha256:" + h.hexdigest()


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    An exception (or an interrupt) leaves no partial output: the temporary file is
    removed and ``path`` is untouched.
    """
    dest = Path(path)
    parent = dest.parent if str(dest.parent) else Path(".")
    if not parent.exists():
        raise VmjError(f"{dest}: directory {parent} does not exist")
    if dest.is_dir():
        raise VmjError(f"{dest}: is a directory")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=parent)
    except OSError as exc:
        raise VmjError(f"{dest}: cannot write here ({exc.strerror or exc})") from None
    os.close(fd)
    tmp_path = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp_path, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal permissions
    try:
        yield tmp_path
        os.replace(tmp_path, dest)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def check_writable(path: str | os.PathLike[str]) -> None:
    """Fail early (before long work) if ``path`` cannot be written."""
    dest = Path(path)
    parent = dest.parent if str(dest.parent) else Path(".")
    if dest.is_dir():
        raise VmjError(f"{dest}: is a directory")
    if not parent.is_dir():
        raise VmjError(f"{dest}: directory {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise VmjError(f"{dest}: directory {parent} is not writable")
    if dest.exists() and not os.access(dest, os.W_OK):
        raise VmjError(f"{dest}: file exists and is not writable")

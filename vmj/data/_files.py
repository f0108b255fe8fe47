"""File-system helpers of the file contract: hashes, atomic writes, stdin, path checks.

Re-exported by :mod:`vmj.data.io` (``io.atomic_path``, ...), where callers find them.
The command line, stdin bytes and notes belong to the current run
(:mod:`vmj.data._run`); ``command_line``, ``note``, ``take_notes`` and
``set_command_line`` are re-exported from there.

``-`` as a path means stdin (read whole, once: Parquet needs its footer, and the
content hash must see the same bytes) or stdout.  An output path is written through
a symbolic link (the link stays, its target is replaced atomically in the target's
own directory); a device, a FIFO or ``/dev/stdout`` is written directly, after the
whole content is ready.  Every OS error of a write is one :class:`VmjError` naming the
path, and no temporary file is left behind.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import shutil
import stat
import sys
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from vmj.data._run import command_line, current_run, note, set_command_line, take_notes
from vmj.errors import VmjError

__all__ = [
    "FIGURE_FORMATS",
    "STDIO",
    "atomic_path",
    "atomic_paths",
    "check_distinct",
    "check_writable",
    "command_line",
    "figure_format",
    "file_hash",
    "link_target",
    "note",
    "read_parquet",
    "read_schema",
    "read_stdin",
    "remove_stale_temporaries",
    "reset_stdin",
    "set_command_line",
    "take_notes",
    "write_error",
]

#: the path that means stdin (as an input) or stdout (as an output)
STDIO = "-"

#: the temporary file's name keeps at most this much of the target's name
_TMP_NAME_KEEP = 48


def read_stdin() -> bytes:
    """The whole of stdin, read once per command (later calls return the same bytes)."""
    run = current_run()
    if run.stdin is None:
        stream = sys.stdin
        if stream is None or stream.isatty():
            raise VmjError("-: stdin is a terminal; pipe a file in, e.g. 'vmj ... -o - | vmj ...'")
        data = stream.buffer.read()
        if not data:
            raise VmjError("-: stdin is empty, expected a Parquet file")
        run.stdin = data
    return run.stdin


def reset_stdin() -> None:
    """Forget the stdin read so far in the current run."""
    current_run().stdin = None


def file_hash(path: str | os.PathLike[str]) -> str:
    """``sha256:<hex>`` of a file's bytes (``-``: of the bytes read from stdin)."""
    if os.fspath(path) == STDIO:
        return "sha256:" + hashlib.sha256(read_stdin()).hexdigest()
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return "sha256:" + h.hexdigest()


def write_error(path: str | os.PathLike[str], exc: OSError) -> VmjError:
    """The one-line error of a failed write of ``path``."""
    code = exc.errno
    if code is not None and code in errno.errorcode:
        reason = f"{os.strerror(code)} ({errno.errorcode[code]})"
    else:
        lines = str(exc).strip().splitlines()
        reason = lines[0] if lines else type(exc).__name__
    return VmjError(f"{os.fspath(path)}: cannot write: {reason}")


def _direct_target(dest: Path) -> bool:
    """Whether ``dest`` is written in place: stdout, a device, a FIFO, ``/proc`` fds."""
    if os.fspath(dest) == STDIO:
        return True
    try:
        st = os.stat(dest)
    except OSError:
        return False
    if stat.S_ISDIR(st.st_mode):
        return False
    return not stat.S_ISREG(st.st_mode) or os.path.realpath(dest).startswith("/proc/")


def _copy_out(tmp: Path, dest: Path) -> None:
    with open(tmp, "rb") as src:
        if os.fspath(dest) == STDIO:
            out = sys.stdout.buffer
            shutil.copyfileobj(src, out, 1 << 20)
            out.flush()
        else:
            with open(dest, "wb") as out_file:
                shutil.copyfileobj(src, out_file, 1 << 20)


#: the temporary file of a write: ``.NAME.vmj-PID-RANDOM.tmp`` beside the target
_TMP_PATTERN = re.compile(r"\.(?P<name>.*)\.vmj-(?P<pid>[0-9]+)-[^.]+\.tmp")


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process (EPERM): alive
        return True
    return True


def remove_stale_temporaries(directory: Path, name: str | None = None) -> list[Path]:
    """Remove the temporary files of earlier writes to ``directory/name`` (``None``: to any
    file of ``directory``) whose writer is gone (killed by SIGKILL or a power cut, which no
    program can clean up after); the temporary files of a writer still running stay.
    Returns the files removed."""
    prefix = "." if name is None else f".{name[:_TMP_NAME_KEEP]}.vmj-"
    removed = []
    try:
        entries = [e for e in os.scandir(directory) if e.name.startswith(prefix)]
    except OSError:
        return []
    for entry in entries:
        match = _TMP_PATTERN.fullmatch(entry.name)
        if match is None or (name is not None and match["name"] != name[:_TMP_NAME_KEEP]):
            continue
        if not _pid_alive(int(match["pid"])) and entry.is_file(follow_symlinks=False):
            with contextlib.suppress(OSError):
                os.unlink(entry.path)
                removed.append(Path(entry.path))
    return removed


def _temporary(directory: Path | None, name: str) -> Path:
    if directory is not None:
        remove_stale_temporaries(directory, name)
    prefix = f".{name[:_TMP_NAME_KEEP]}.vmj-{os.getpid()}-"
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=directory)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal permissions
    return Path(tmp)


def link_target(dest: Path) -> Path:
    """Where a write to ``dest`` lands: the file a symbolic link points to (which may not
    exist yet), else ``dest``; a loop of links is a :class:`VmjError`."""
    if not os.path.islink(dest):
        return dest
    try:
        return Path(os.path.realpath(dest, strict=True))
    except FileNotFoundError:  # a link to a file still to be made
        return Path(os.path.realpath(dest))
    except OSError as exc:
        reason = os.strerror(exc.errno) if exc.errno else str(exc)
        raise VmjError(f"{dest}: cannot follow the symbolic link: {reason}") from None


def _start(path: str | os.PathLike[str]) -> tuple[Path, Path, bool]:
    """``(tmp, target, direct)``: where the content goes first, and where it ends."""
    dest = Path(path)
    if _direct_target(dest):
        try:
            return _temporary(None, "vmj-out"), dest, True
        except OSError as exc:
            raise write_error(dest, exc) from None
    target = link_target(dest)
    parent = target.parent if str(target.parent) else Path(".")
    if not os.path.exists(parent):
        raise VmjError(f"{dest}: directory {parent} does not exist")
    if os.path.isdir(target):
        raise VmjError(f"{dest}: is a directory")
    try:
        return _temporary(parent, target.name), target, False
    except OSError as exc:
        raise write_error(dest, exc) from None


def _commit(tmp: Path, target: Path, direct: bool) -> None:
    if direct:
        _copy_out(tmp, target)
        tmp.unlink()
    else:
        os.replace(tmp, target)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path; on success its content becomes ``path``.

    A regular file is replaced by a rename (through a symbolic link: its target, the
    link stays); stdout (``-``), a device or a FIFO gets the finished content copied
    in.  An exception, an interrupt or a signal leaves no partial output and no
    temporary file; an OS error becomes one :class:`VmjError` naming ``path``.
    """
    with atomic_paths([path]) as (tmp,):
        yield tmp


@contextlib.contextmanager
def atomic_paths(paths: Sequence[str | os.PathLike[str]]) -> Iterator[tuple[Path, ...]]:
    """:func:`atomic_path` for several outputs at once: all are written, or none."""
    started: list[tuple[Path, Path, bool]] = []
    try:
        for path in paths:
            started.append(_start(path))
        try:
            yield tuple(tmp for tmp, _, _ in started)
        except BrokenPipeError:
            raise
        except OSError as exc:
            raise write_error(_culprit(paths, started, exc), exc) from None
        for path, (tmp, target, direct) in zip(paths, started, strict=True):
            try:
                _commit(tmp, target, direct)
            except BrokenPipeError:
                raise
            except OSError as exc:
                raise write_error(path, exc) from None
    except BaseException:
        _remove(started)
        raise


def _culprit(
    paths: Sequence[str | os.PathLike[str]], started: list[tuple[Path, Path, bool]], exc: OSError
) -> str | os.PathLike[str]:
    """The output whose temporary file ``exc`` names (else the first output)."""
    for path, (tmp, _, _) in zip(paths, started, strict=True):
        if exc.filename is not None and os.fspath(exc.filename) == os.fspath(tmp):
            return path
    return paths[0]


def _remove(started: list[tuple[Path, Path, bool]]) -> None:
    for tmp, _, _ in started:
        with contextlib.suppress(OSError):
            tmp.unlink()


def _name_max(directory: Path) -> int:
    try:
        return int(os.pathconf(directory, "PC_NAME_MAX"))
    except (OSError, ValueError):
        return 255


def check_writable(path: str | os.PathLike[str], *, binary: bool = True) -> None:
    """Fail early (before long work) if ``path`` cannot be written.

    ``-`` is stdout; with ``binary`` (a Parquet file, a figure) it must not be a
    terminal.
    """
    text = os.fspath(path)
    if text == STDIO:
        if binary and sys.stdout is not None and sys.stdout.isatty():
            raise VmjError("-: stdout is a terminal; pipe it into a command or give a file name")
        return
    if text.endswith("/"):
        raise VmjError(f"{text}: ends in '/': expected a file name, not a directory")
    dest = Path(text)
    if _direct_target(dest):
        if not os.access(dest, os.W_OK):
            raise VmjError(f"{dest}: is not writable")
        return
    target = link_target(dest)
    parent = target.parent if str(target.parent) else Path(".")
    if os.path.isdir(target):
        raise VmjError(f"{dest}: is a directory")
    if not os.path.isdir(parent):
        raise VmjError(f"{dest}: directory {parent} does not exist")
    limit = _name_max(parent)
    if len(os.fsencode(target.name)) > limit:
        raise VmjError(f"{dest}: file name is longer than {limit} bytes (ENAMETOOLONG)")
    if not os.access(parent, os.W_OK):
        raise VmjError(f"{dest}: directory {parent} is not writable")
    if os.path.exists(target) and not os.access(target, os.W_OK):
        raise VmjError(f"{dest}: file exists and is not writable")


# ------------------------------------------------------------------ reading, names


def _source(p: Path) -> Any:
    """What pyarrow reads for ``p``: the path, or stdin's bytes for ``-``."""
    import pyarrow as pa

    if os.fspath(p) == STDIO:
        return pa.BufferReader(read_stdin())
    if not os.path.exists(p):
        raise VmjError(f"{p}: no such file")
    if os.path.isdir(p):
        raise VmjError(f"{p}: is a directory, expected a Parquet file")
    return p


def read_parquet(p: Path) -> Any:
    """A Parquet file (``-``: stdin) as a pyarrow table; one-line errors."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    source = _source(p)
    try:
        # ParquetFile reads the same table as pq.read_table without importing
        # pyarrow.dataset and pandas (about half a second of a process's start)
        with pq.ParquetFile(source) as f:
            return f.read()
    except (pa.ArrowException, OSError) as exc:
        raise VmjError(f"{p}: not a readable Parquet file ({_first_line(exc)})") from None


def read_schema(p: Path) -> Any:
    """The schema of a Parquet file (``-``: stdin); one-line errors."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    source = _source(p)
    try:
        return pq.read_schema(source)
    except (pa.ArrowException, OSError) as exc:
        raise VmjError(f"{p}: not a readable Parquet file ({_first_line(exc)})") from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


#: figure file suffixes and the matplotlib format each one writes
FIGURE_FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}


def figure_format(path: str | os.PathLike[str]) -> str:
    """``"png"``, ``"svg"`` or ``"pdf"`` from the suffix of a figure path (any case)."""
    suffix = Path(path).suffix.lower()
    if suffix not in FIGURE_FORMATS:
        shown = f"'{suffix}'" if suffix else "no suffix"
        raise VmjError(
            f"{os.fspath(path)}: unknown figure format ({shown}): use .png, .svg or .pdf"
        )
    return FIGURE_FORMATS[suffix]


# ------------------------------------------------------------------- path checks


def _identity(path: str) -> tuple[str, tuple[int, int] | None, bool]:
    """``(real path, (st_dev, st_ino) or None, is a character device)``."""
    real = os.path.realpath(path)
    try:
        st = os.stat(path)
    except OSError:
        return real, None, False
    return real, (st.st_dev, st.st_ino), stat.S_ISCHR(st.st_mode)


def check_distinct(
    inputs: Sequence[tuple[str, str]],
    outputs: Sequence[tuple[str, str]],
    *,
    directories: Sequence[str] = (),
) -> None:
    """Refuse an output that is an input or another output; a trailing ``/``; two stdins;
    an empty path; ``-`` for a directory.

    ``inputs`` and ``outputs`` are ``(name, path as typed)`` (``name`` is the option,
    ``--queries``, or the argument, ``MEMORY``, for the message).  Paths are compared
    after following links and normalising ``..``, and by device and inode for files that
    exist (hard links).
    ``-`` (stdin, stdout) and character devices (``/dev/null``) are not files and
    never collide, except two outputs to stdout.  A path of a name in ``directories``
    may end in ``/``, and so may an input that is an existing directory.
    """
    for name, path in [*inputs, *outputs]:
        if path == "":
            raise VmjError(f"{name}: the path is empty: expected a file name")
    for name, path in outputs:
        if path == STDIO and name in directories:
            raise VmjError(f"{name} -: a directory cannot be stdout: give a directory name")
    stdin = [name for name, path in inputs if path == STDIO]
    if len(stdin) > 1:
        raise VmjError(f"only one input can be read from stdin ('-'), got {' and '.join(stdin)}")
    for name, path in [*inputs, *outputs]:
        if not path.endswith("/") or path == "/" or name in directories:
            continue
        if (name, path) in inputs and os.path.isdir(path):
            continue  # an existing directory read as an input (``vmj report DIR/``)
        raise VmjError(f"{name} {path}: ends in '/': expected a file name")
    stdout = [name for name, path in outputs if path == STDIO]
    if len(stdout) > 1:
        raise VmjError(f"{' and '.join(stdout)} both write to stdout ('-'): give one a file name")
    seen_in = [(name, path, *_identity(path)) for name, path in inputs if path != STDIO]
    seen_out: list[tuple[str, str, str, tuple[int, int] | None, bool]] = []
    for name, path in outputs:
        if path == STDIO:
            continue
        real, ident, chardev = _identity(path)
        if chardev:
            continue
        for in_name, in_path, in_real, in_ident, in_chr in seen_in:
            if not in_chr and (real == in_real or (ident is not None and ident == in_ident)):
                what = f"{in_name} {in_path}" if in_name.startswith("-") else in_path
                raise VmjError(
                    f"{name} {path} is the input {what}: an output never replaces an input"
                )
        for out_name, out_path, out_real, out_ident, _ in seen_out:
            if real == out_real or (ident is not None and ident == out_ident):
                raise VmjError(
                    f"{name} {path} and {out_name} {out_path} are the same file: "
                    "each output needs its own"
                )
        seen_out.append((name, path, real, ident, chardev))

"""File-system rules of the file contract: links, devices, stdin, OS errors, path checks."""

from __future__ import annotations

import errno
import io as stdio
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from vmj.data import _files, io
from vmj.errors import VmjError


def _tmp_files(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir() if p.name.endswith(".tmp"))


def _write(path: str | Path, data: bytes) -> None:
    with io.atomic_path(path) as tmp:
        tmp.write_bytes(data)


# ----------------------------------------------------------------- links, devices


def test_a_symlink_is_written_through_and_stays_a_link(tmp_path: Path) -> None:
    (tmp_path / "d").mkdir()
    target = tmp_path / "d" / "target.bin"
    target.write_bytes(b"old")
    link = tmp_path / "link.bin"
    link.symlink_to(Path("d") / "target.bin")
    _write(link, b"new")
    assert link.is_symlink() and os.readlink(link) == os.path.join("d", "target.bin")
    assert target.read_bytes() == b"new"
    assert _tmp_files(tmp_path) == [] and _tmp_files(tmp_path / "d") == []


def test_a_dangling_symlink_creates_its_target(tmp_path: Path) -> None:
    link = tmp_path / "link.bin"
    link.symlink_to(tmp_path / "made.bin")
    _write(link, b"abc")
    assert link.is_symlink() and (tmp_path / "made.bin").read_bytes() == b"abc"


def test_a_chain_of_links_is_followed_to_the_end(tmp_path: Path) -> None:
    target = tmp_path / "t.bin"
    target.write_bytes(b"")
    (tmp_path / "a").symlink_to(target)
    (tmp_path / "b").symlink_to(tmp_path / "a")
    _write(tmp_path / "b", b"xyz")
    assert (tmp_path / "b").is_symlink() and (tmp_path / "a").is_symlink()
    assert target.read_bytes() == b"xyz"


def test_a_fifo_is_written_directly(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()))
    reader.start()
    _write(fifo, b"through the fifo")
    reader.join(timeout=10)
    assert got == [b"through the fifo"]
    assert fifo.exists() and not fifo.is_file()  # still a FIFO, not replaced
    assert _tmp_files(tmp_path) == []


def test_dev_null_is_written_directly() -> None:
    _write("/dev/null", b"discarded")
    assert Path("/dev/null").is_char_device()


@pytest.mark.parametrize("target", ["/dev/stdout", "/proc/self/fd/1"])
def test_dev_stdout_is_written_directly_to_a_pipe(tmp_path: Path, target: str) -> None:
    code = (
        "from vmj.data import io\n"
        f"with io.atomic_path({target!r}) as tmp:\n"
        "    tmp.write_bytes(b'through the link')\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, timeout=60
    )
    assert (out.returncode, out.stdout, out.stderr) == (0, b"through the link", b"")
    assert Path("/dev/stdout").is_symlink() and list(tmp_path.iterdir()) == []


def test_dash_writes_to_stdout(monkeypatch: pytest.MonkeyPatch) -> None:
    buffer = stdio.BytesIO()
    monkeypatch.setattr(sys, "stdout", stdio.TextIOWrapper(buffer))
    _write("-", b"\x00binary\xff")
    assert buffer.getvalue() == b"\x00binary\xff"


def test_a_failed_write_to_stdout_writes_nothing(monkeypatch: pytest.MonkeyPatch) -> None:
    buffer = stdio.BytesIO()
    monkeypatch.setattr(sys, "stdout", stdio.TextIOWrapper(buffer))
    with pytest.raises(RuntimeError), io.atomic_path("-") as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("boom")
    assert buffer.getvalue() == b"" and not tmp.exists()


# ------------------------------------------------------------------------ stdin


def _stdin(monkeypatch: pytest.MonkeyPatch, data: bytes) -> None:
    monkeypatch.setattr(sys, "stdin", stdio.TextIOWrapper(stdio.BytesIO(data)))
    _files.reset_stdin()


def test_stdin_is_read_once_and_hashed_like_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, rng: np.random.Generator
) -> None:
    path = tmp_path / "t.parquet"
    q, s = rng.normal(size=(7, 3)), rng.normal(size=(7, 4))
    io.write_table(path, io.visual_motor_columns(q, s), {"steps": []})
    _stdin(monkeypatch, path.read_bytes())
    t = io.read_table("-")
    np.testing.assert_array_equal(t.q, q)
    np.testing.assert_array_equal(t.s, s)
    assert t.path == "-"
    assert io.file_hash("-") == io.file_hash(path)  # the same bytes, read once
    assert io.read_table("-").n_rows == 7
    io.set_command_line([])  # a new command forgets what the last one read
    with pytest.raises(VmjError, match="stdin is empty"):
        io.read_table("-")


def test_results_and_provenance_from_stdin(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "r.parquet"
    cols: dict[str, np.ndarray] = {c: np.zeros(2) for c in io.RESULT_COLUMNS}
    prov = {"steps": [{"step": "estimate", "command": ["vmj", "estimate"]}]}
    io.write_table(path, cols, prov)
    _stdin(monkeypatch, path.read_bytes())
    t = io.read_results("-", scored=False)
    assert (t.path, t.provenance) == ("-", prov)
    assert io.read_provenance("-") == prov and io.file_hash("-") == io.file_hash(path)


def test_stdin_errors(monkeypatch: pytest.MonkeyPatch) -> None:
    _stdin(monkeypatch, b"")
    with pytest.raises(VmjError, match=r"^-: stdin is empty, expected a Parquet file$"):
        io.read_table("-")
    _stdin(monkeypatch, b"not parquet at all")
    with pytest.raises(VmjError, match=r"^-: not a readable Parquet file"):
        io.read_table("-")

    class Terminal(stdio.TextIOWrapper):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stdin", Terminal(stdio.BytesIO(b"x")))
    _files.reset_stdin()
    with pytest.raises(VmjError, match="stdin is a terminal"):
        io.file_hash("-")


# -------------------------------------------------------------------- OS errors

CODES = [errno.ENOSPC, errno.EFBIG, errno.ENAMETOOLONG, errno.EACCES, errno.EROFS, errno.EDQUOT]


@pytest.mark.parametrize("code", CODES, ids=[errno.errorcode[c] for c in CODES])
def test_an_os_error_on_rename_is_one_line_and_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, code: int
) -> None:
    dest = tmp_path / "out.parquet"

    def refuse(src: object, dst: object) -> None:
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(VmjError) as info:
        _write(dest, b"data")
    assert str(info.value) == (
        f"{dest}: cannot write: {os.strerror(code)} ({errno.errorcode[code]})"
    )
    assert not dest.exists() and _tmp_files(tmp_path) == []


@pytest.mark.parametrize("code", CODES, ids=[errno.errorcode[c] for c in CODES])
def test_an_os_error_while_writing_is_one_line_and_leaves_nothing(
    tmp_path: Path, code: int
) -> None:
    dest = tmp_path / "out.parquet"
    dest.write_bytes(b"the old file")
    pattern = rf"^{dest}: cannot write: .*\({errno.errorcode[code]}\)$"
    with pytest.raises(VmjError, match=pattern), io.atomic_path(dest) as tmp:
        tmp.write_bytes(b"half")
        raise OSError(code, os.strerror(code), str(tmp))
    assert dest.read_bytes() == b"the old file" and _tmp_files(tmp_path) == []


def test_an_arrow_error_without_errno_is_one_line(tmp_path: Path) -> None:
    pattern = r"cannot write: Error writing bytes to file\. Detail: \[errno 28\] No space$"
    with pytest.raises(VmjError, match=pattern), io.atomic_path(tmp_path / "x.parquet"):
        raise OSError("Error writing bytes to file. Detail: [errno 28] No space\nmore")
    assert _tmp_files(tmp_path) == []


def test_a_real_file_size_limit_is_one_line(tmp_path: Path) -> None:
    code = (
        "import resource, numpy as np\n"
        "from vmj.data import io\n"
        "from vmj.errors import VmjError\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))\n"
        "q = np.random.default_rng(0).normal(size=(20000, 4))\n"
        "try:\n"
        "    io.write_table('big.parquet', io.visual_motor_columns(q, q), {})\n"
        "except VmjError as exc:\n"
        "    print(exc)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout == "big.parquet: cannot write: File too large (EFBIG)\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_a_long_legal_name_works_and_a_too_long_one_is_refused(tmp_path: Path) -> None:
    legal = tmp_path / ("a" * 242 + ".parquet")  # 250 characters
    io.check_writable(legal)
    _write(legal, b"ok")
    assert legal.read_bytes() == b"ok"
    too_long = tmp_path / ("b" * 252 + ".parquet")  # 260 characters
    with pytest.raises(VmjError, match=r"file name is longer than 255 bytes \(ENAMETOOLONG\)"):
        io.check_writable(too_long)
    with pytest.raises(VmjError, match=r"cannot write: .*\(ENAMETOOLONG\)$"):
        _write(too_long, b"no")
    assert _tmp_files(tmp_path) == []


def test_temporary_names_are_short(tmp_path: Path) -> None:
    with io.atomic_path(tmp_path / ("c" * 250)) as tmp:
        assert tmp.parent == tmp_path and len(tmp.name) <= 80
        assert tmp.name.startswith(".ccc") and tmp.name.endswith(".tmp")


def test_check_writable_refuses_a_trailing_slash(tmp_path: Path) -> None:
    with pytest.raises(VmjError, match="ends in '/'"):
        io.check_writable(f"{tmp_path}/out.parquet/")
    io.check_writable("/dev/null")


def test_binary_data_is_not_written_to_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    class Terminal(stdio.TextIOWrapper):
        def isatty(self) -> bool:
            return True

    monkeypatch.setattr(sys, "stdout", stdio.TextIOWrapper(stdio.BytesIO()))
    io.check_writable("-")  # a pipe or a file
    monkeypatch.setattr(sys, "stdout", Terminal(stdio.BytesIO()))
    with pytest.raises(VmjError, match=r"^-: stdout is a terminal; pipe it into a command"):
        io.check_writable("-")
    io.check_writable("-", binary=False)  # text (a markdown table) may go to a terminal


def test_atomic_paths_writes_all_or_none(tmp_path: Path) -> None:
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    with pytest.raises(RuntimeError), io.atomic_paths([a, b]) as (ta, tb):
        ta.write_bytes(b"a")
        tb.write_bytes(b"b")
        raise RuntimeError("second output failed")
    assert not a.exists() and not b.exists() and _tmp_files(tmp_path) == []
    with io.atomic_paths([a, b]) as (ta, tb):
        ta.write_bytes(b"a")
        tb.write_bytes(b"b")
    assert a.read_bytes() == b"a" and b.read_bytes() == b"b"


# ----------------------------------------------------------------- path checks


def _distinct(inputs: list[str], outputs: list[str], directories: tuple[str, ...] = ()) -> None:
    _files.check_distinct(
        [(f"IN{i}", p) for i, p in enumerate(inputs)],
        [(f"--out{i}", p) for i, p in enumerate(outputs)],
        directories=directories,
    )


def test_an_output_is_never_an_input(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    Path("m.parquet").write_bytes(b"memory")
    Path("sub").mkdir()
    Path("link.parquet").symlink_to("m.parquet")
    os.link("m.parquet", "hard.parquet")
    for output in ("m.parquet", "sub/../m.parquet", "./m.parquet", "link.parquet",
                   "hard.parquet", str(tmp_path / "m.parquet")):  # fmt: skip
        with pytest.raises(VmjError, match=r"is the input m\.parquet: an output never"):
            _distinct(["m.parquet"], [output])
    _distinct(["m.parquet"], ["other.parquet"])
    assert Path("m.parquet").read_bytes() == b"memory"


def test_two_outputs_are_never_one_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(VmjError, match=r"^--out1 sub/\.\./x\.png and --out0 x\.png are the same"):
        _distinct([], ["x.png", "sub/../x.png"])
    with pytest.raises(VmjError, match=r"--out0 and --out1 both write to stdout"):
        _distinct([], ["-", "-"])
    _distinct([], ["/dev/null", "/dev/null"])  # a character device is not a file
    _distinct(["-"], ["-"])  # stdin in, stdout out


def test_one_stdin_and_no_trailing_slash() -> None:
    with pytest.raises(VmjError, match=r"^only one input can be read from stdin \('-'\)"):
        _distinct(["-", "-"], [])
    with pytest.raises(VmjError, match=r"^--out0 out\.parquet/: ends in '/'"):
        _distinct([], ["out.parquet/"])
    with pytest.raises(VmjError, match=r"^IN0 m\.parquet/: ends in '/'"):
        _distinct(["m.parquet/"], [])
    _distinct([], ["results/"], directories=("--out0",))


def test_an_existing_directory_input_may_end_in_a_slash(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    Path("sweep").mkdir()
    _distinct(["sweep/"], ["report.md"])
    with pytest.raises(VmjError, match=r"^IN0 missing/: ends in '/'"):
        _distinct(["missing/"], [])


# ---------------------------------------------------------------- figure format


@pytest.mark.parametrize(
    ("name", "fmt"), [("f.png", "png"), ("f.SVG", "svg"), ("a.b/f.pdf", "pdf")]
)
def test_figure_format_follows_the_suffix(name: str, fmt: str) -> None:
    assert io.figure_format(name) == fmt


@pytest.mark.parametrize(("name", "shown"), [("f.jpg", "'.jpg'"), ("figure", "no suffix")])
def test_an_unknown_figure_format_is_an_error(name: str, shown: str) -> None:
    with pytest.raises(VmjError) as info:
        io.figure_format(name)
    assert str(info.value) == f"{name}: unknown figure format ({shown}): use .png, .svg or .pdf"


def _dead_pid() -> int:
    """The pid of a process that has ended (and been reaped)."""
    proc = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)  # fmt: skip
    return int(proc.stdout)


def test_a_write_removes_the_temporaries_of_dead_writers_only(tmp_path: Path) -> None:
    dead, alive = _dead_pid(), os.getppid()
    stale = tmp_path / f".out.parquet.vmj-{dead}-abcd1234.tmp"
    running = tmp_path / f".out.parquet.vmj-{alive}-abcd1234.tmp"
    other = tmp_path / f".other.parquet.vmj-{dead}-abcd1234.tmp"
    foreign = tmp_path / ".out.parquet.abcd1234.tmp"  # not vmj's name: never touched
    for p in (stale, running, other, foreign):
        p.write_bytes(b"partial")
    with io.atomic_path(tmp_path / "out.parquet") as tmp:
        assert tmp.name.startswith(f".out.parquet.vmj-{os.getpid()}-")
        assert not stale.exists()
        tmp.write_bytes(b"ok")
    assert (tmp_path / "out.parquet").read_bytes() == b"ok"
    assert running.exists() and other.exists() and foreign.exists()


def test_a_loop_of_links_is_refused_and_left_as_it_is(tmp_path: Path) -> None:
    (tmp_path / "a.parquet").symlink_to("b.parquet")
    (tmp_path / "b.parquet").symlink_to("a.parquet")
    for check in (io.check_writable, lambda p: _write(p, b"no")):
        with pytest.raises(VmjError, match="cannot follow the symbolic link: Too many levels"):
            check(tmp_path / "a.parquet")
    assert os.readlink(tmp_path / "a.parquet") == "b.parquet"
    assert _tmp_files(tmp_path) == []

"""What every command shares: path guards, signals, missing extras, JSON, progress, pipes."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import typer
from typer.testing import CliRunner

from tests.conftest import RunVmj, default_sigint
from vmj.cli import _common
from vmj.cli._common import command, emit_json, progress_bar
from vmj.cli._options import JsonOption
from vmj.data import io


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _toy() -> typer.Typer:
    """A command with one input argument, a list of inputs and two outputs."""
    toy = typer.Typer()

    @command(toy, "toy", inputs=("src", "extra"), outputs=("output", "plot"))
    def toy_command(
        src: Path,
        output: Path = typer.Option(..., "-o", "--output"),
        plot: Path | None = typer.Option(None, "--plot"),
        extra: list[Path] | None = typer.Option(None, "--extra"),
    ) -> None:
        io.read_table(src)
        for out in (output, plot):
            if out is not None:
                with io.atomic_path(out) as tmp:
                    tmp.write_bytes(b"out")

    @command(toy, "other", outputs=("output",))
    def other_command(
        output: Path = typer.Option(..., "-o", "--output"), json_out: JsonOption = False
    ) -> None:
        with io.atomic_path(output) as tmp:
            tmp.write_bytes(b"out")

    return toy


def _invoke(app: typer.Typer, *args: str) -> tuple[int, str]:
    io.set_command_line(list(args))
    r = CliRunner().invoke(app, list(args), prog_name="vmj")
    return r.exit_code, r.stderr


@pytest.fixture
def files(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)
    io.write_table("m.parquet", io.visual_motor_columns(np.zeros((3, 2)), np.ones((3, 2))), {})
    Path("sub").mkdir()
    return tmp_path


REFUSED = [
    (["m.parquet", "-o", "m.parquet"], "--output m.parquet is the input m.parquet"),
    (["m.parquet", "-o", "sub/../m.parquet"], "--output sub/../m.parquet is the input m.parquet"),
    (["m.parquet", "-o", "link.parquet"], "--output link.parquet is the input m.parquet"),
    (["m.parquet", "-o", "hard.parquet"], "--output hard.parquet is the input m.parquet"),
    (["m.parquet", "-o", "o.png", "--extra", "x", "--extra", "o.png"],
     "--output o.png is the input --extra o.png"),
    (["m.parquet", "-o", "o.png", "--plot", "./o.png"],
     "--plot o.png and --output o.png are the same file: each output needs its own"),
    (["m.parquet", "-o", "out.parquet/"], "--output out.parquet/: ends in '/': expected a file"),
    (["m.parquet", "-o", "o", "--output=p/"], "--output p/: ends in '/'"),
    (["-", "-o", "o", "--extra", "-"], "only one input can be read from stdin ('-')"),
]  # fmt: skip


def test_json_and_stdout_exclude_each_other(files: Path) -> None:
    code, err = _invoke(_toy(), "other", "-o", "-", "--json")
    assert (code, err) == (
        2, "vmj: error: --json and -o - both write to stdout: give -o a file name "
        "(see 'vmj other --help')\n"
    )  # fmt: skip
    assert _invoke(_toy(), "other", "-o", "x.bin", "--json") == (0, "")


@pytest.mark.parametrize(("args", "line"), REFUSED)
def test_paths_are_checked_before_any_work(files: Path, args: list[str], line: str) -> None:
    Path("link.parquet").symlink_to("m.parquet")
    os.link("m.parquet", "hard.parquet")
    before = _sha(Path("m.parquet"))
    code, err = _invoke(_toy(), "toy", *args)
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("vmj: error: ") and line in err, err
    assert _sha(Path("m.parquet")) == before
    assert sorted(p.name for p in files.iterdir()) == [
        "hard.parquet", "link.parquet", "m.parquet", "sub"
    ]  # fmt: skip


def test_distinct_paths_run(files: Path) -> None:
    code, err = _invoke(_toy(), "toy", "m.parquet", "-o", "a.bin", "--plot", "b.bin")
    assert (code, err) == (0, "")
    assert Path("a.bin").read_bytes() == Path("b.bin").read_bytes() == b"out"


def test_a_path_parameter_that_does_not_exist_is_a_bug() -> None:
    with pytest.raises(TypeError, match="vmj toy: no parameter 'outptu' to check as a path"):
        command(typer.Typer(), "toy", outputs=("outptu",))(lambda output: None)


def test_malformed_provenance_is_a_warning_after_success(files: Path) -> None:
    table = pa.table({"q_0": [0.0], "s_0": [1.0]}).replace_schema_metadata({b"vmj": b"[]"})
    pq.write_table(table, "bad.parquet")
    code, err = _invoke(_toy(), "toy", "bad.parquet", "-o", "a.bin")
    assert code == 0
    assert err == (
        "vmj: warning: bad.parquet: the 'vmj' metadata is malformed: it is an array, "
        "expected an object; ignored\n"
    )


# ----------------------------------------------------------------- error lines


def _raiser(exc: BaseException) -> typer.Typer:
    app = typer.Typer()

    @command(app, "boom")
    def boom() -> None:
        raise exc

    @command(app, "other")
    def other() -> None:
        raise AssertionError("not called")

    return app


@pytest.mark.parametrize(
    ("exc", "line"),
    [
        (ModuleNotFoundError("No module named 'pybullet'", name="pybullet"),
         "pybullet is not installed: this needs the 'sim' extra, pip install 'vmj[sim]'"),
        (ModuleNotFoundError("No module named 'matplotlib.pyplot'", name="matplotlib.pyplot"),
         "matplotlib is not installed: this needs the 'plot' extra, pip install 'vmj[plot]'"),
        (FileNotFoundError(2, "No such file or directory", "x.parquet"),
         "x.parquet: No such file or directory"),
        (PermissionError(13, "Permission denied"), "Permission denied"),
        (MemoryError(), "vmj boom ran out of memory; no output written"),
    ],
)  # fmt: skip
def test_missing_extras_and_stray_os_errors_are_one_line(exc: BaseException, line: str) -> None:
    code, err = _invoke(_raiser(exc), "boom")
    assert (code, err) == (2, f"vmj: error: {line}\n")


def test_a_really_missing_extra_is_one_line(tmp_path: Path) -> None:
    code = textwrap.dedent(
        """
        import sys
        sys.modules["matplotlib"] = None  # as if the 'plot' extra were not installed
        import typer
        from vmj.cli._common import command

        app = typer.Typer()

        @command(app, "plot")
        def plot() -> None:
            import matplotlib.pyplot  # noqa: F401

        @command(app, "other")
        def other() -> None:
            pass

        app(["plot"], prog_name="vmj")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60
    )
    assert (out.returncode, out.stdout) == (2, "")
    assert out.stderr == (
        "vmj: error: matplotlib is not installed: this needs the 'plot' extra, "
        "pip install 'vmj[plot]'\n"
    )


def test_a_missing_core_module_is_a_bug_not_a_user_error() -> None:
    r = CliRunner().invoke(_raiser(ModuleNotFoundError("x", name="vmj_no_such")), ["boom"])
    assert r.exit_code == 1 and isinstance(r.exception, ModuleNotFoundError)


def test_signal_handlers_are_restored_after_a_command() -> None:
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGHUP)}
    _invoke(_raiser(RuntimeError("x")), "boom")
    assert {sig: signal.getsignal(sig) for sig in before} == before


_SLOW = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    import typer
    from vmj.cli._common import command
    from vmj.data import io

    app = typer.Typer()

    @command(app, "slow", outputs=("output",))
    def slow(output: Path) -> None:
        with io.atomic_path(output) as tmp:
            tmp.write_bytes(b"x" * 100_000)
            print("writing", flush=True)
            time.sleep(60)

    @command(app, "other")
    def other() -> None:
        pass

    app(["slow", sys.argv[1]], prog_name="vmj")
    """
)


@pytest.mark.parametrize(
    ("sig", "line"),
    [
        (signal.SIGTERM, "vmj: terminated by SIGTERM; no output written"),
        (signal.SIGHUP, "vmj: terminated by SIGHUP; no output written"),
        (signal.SIGINT, "vmj: interrupted; no output written"),
    ],
)
def test_a_signal_mid_write_leaves_no_file(tmp_path: Path, sig: int, line: str) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", _SLOW, "out.parquet"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_sigint,
    )
    assert proc.stdout is not None and proc.stdout.readline() == "writing\n"
    assert next(p.name for p in tmp_path.iterdir()).endswith(".tmp")  # the write is under way
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 128 + sig
    assert err == line + "\n"
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------------ json


def test_emit_json_is_one_strict_document(capsys: pytest.CaptureFixture[str]) -> None:
    emit_json(
        {
            "b": np.float64("nan"),
            "a": np.int64(3),
            "c": [np.inf, 1.5, np.array([1, 2])],
            "d": (np.bool_(True), None, Path("x/y")),
            "e": {"nested": -np.inf, "f32": np.float32(0.5)},
        }
    )
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    assert list(json.loads(out)) == ["b", "a", "c", "d", "e"]  # insertion order
    assert json.loads(out) == {
        "b": None,
        "a": 3,
        "c": [None, 1.5, [1, 2]],
        "d": [True, None, "x/y"],
        "e": {"nested": None, "f32": 0.5},
    }
    with pytest.raises(TypeError, match="not JSON serialisable: object"):
        emit_json({"x": object()})


# -------------------------------------------------------------------- progress


def test_progress_lines_when_stderr_is_not_a_terminal(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert not _common.stderr.is_terminal  # captured: not a terminal
    monkeypatch.setattr(_common, "PLAIN_INTERVAL_S", 0.0)
    with progress_bar("work", 4) as advance:
        advance(1)
        advance(3)
    assert capsys.readouterr().err.splitlines() == [
        "work: 1/4 (25%), 0 s",
        "work: 4/4 (100%), 0 s",
        "work: 4/4 (100%), 0 s",
    ]
    monkeypatch.setattr(_common, "PLAIN_INTERVAL_S", 3600.0)
    with progress_bar("work", 4) as advance:
        advance(4)
    assert capsys.readouterr().err == ""  # quicker than the interval: silent
    with progress_bar("work", 4, enabled=False) as advance:
        advance(4)
    assert capsys.readouterr().err == ""


# ---------------------------------------------------------------- pipelines


def _sh(script: str, cwd: Path, strict: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["bash", "-c", ("set -euo pipefail\n" if strict else "") + script],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow
def test_a_pipeline_through_stdin_and_stdout_equals_the_file_chain(tmp_path: Path) -> None:
    vmj = f"{sys.executable} -m vmj"
    collect = "collect --n 300 --seed 1 --noise-px 1.0 -q"
    corrupt = "corrupt --type occlusion --fraction 0.2 --seed 3 -q"
    script = f"""
    {vmj} collect --n 30 --seed 2 --reference exact -o q.parquet -q
    {vmj} {collect} -o m.parquet
    {vmj} {corrupt} m.parquet -o mc.parquet
    {vmj} estimate mc.parquet --queries q.parquet --k 50 -o files.parquet -q
    {vmj} {collect} -o - | {vmj} {corrupt} - -o - | tee piped-memory.parquet \\
        | {vmj} estimate - --queries q.parquet --k 50 -o piped.parquet -q
    """
    r = _sh(script, tmp_path)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    files, piped = (
        pq.read_table(tmp_path / "files.parquet"),
        pq.read_table(tmp_path / "piped.parquet"),
    )
    assert files.num_rows == 3 * 30 and files.equals(piped)  # 3 estimators; same numbers
    step = json.loads(piped.schema.metadata[b"vmj"])["steps"][-1]
    memory = step["inputs"]["memory"]
    assert memory["path"] == "-"
    assert memory["hash"] == "sha256:" + _sha(tmp_path / "piped-memory.parquet")  # bytes read
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "files.parquet", "m.parquet", "mc.parquet", "piped-memory.parquet", "piped.parquet",
        "q.parquet",
    ]  # fmt: skip


@pytest.mark.slow
def test_a_reader_that_left_ends_the_writer_quietly(tmp_path: Path) -> None:
    r = _sh(
        f"{sys.executable} -m vmj collect --n 3000 --seed 1 -o - -q | true"
        "\necho ${PIPESTATUS[0]} >&2",
        tmp_path,
        strict=False,
    )
    assert r.stderr == "141\n"  # 128 + SIGPIPE, and no message, no traceback
    assert list(tmp_path.iterdir()) == []


# -- the note before numba's first compile -------------------------------------------------


@pytest.mark.parametrize(
    ("backend", "work", "online", "compiled", "expected"),
    [
        ("auto", 10**7, False, False, True),  # a big batch: numba, not cached yet
        ("auto", 10**7, False, True, False),  # cached: nothing to say
        ("auto", 10, False, False, False),  # a small batch runs on numpy
        ("auto", 0, True, False, True),  # the servo (online) uses numba
        ("numba", 10, False, False, True),
        ("numpy", 10**7, False, False, False),
    ],
)
def test_kernel_note(
    backend: str,
    work: int,
    online: bool,
    compiled: bool,
    expected: bool,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    import importlib.util

    from vmj.cli import _common
    from vmj.estimation import params

    monkeypatch.setattr(params, "kernels_compiled", lambda: compiled)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: object())
    _common.kernel_note(backend, work, online=online)
    err = capsys.readouterr().err
    assert ("compiling the IRLS kernel" in err) is expected
    _common.kernel_note(backend, work, online=online, quiet=True)
    assert capsys.readouterr().err == ""


def test_kernel_note_without_numba(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import importlib.util

    from vmj.cli import _common
    from vmj.estimation import params

    monkeypatch.setattr(params, "kernels_compiled", lambda: False)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    _common.kernel_note("auto", 10**7)
    assert capsys.readouterr().err == ""


def test_summaries_keep_their_width_when_stderr_is_not_a_terminal(
    tmp_path: Path, vmj: RunVmj, monkeypatch: pytest.MonkeyPatch
) -> None:
    from vmj.cli import _common

    monkeypatch.delenv("COLUMNS", raising=False)
    monkeypatch.setattr(_common.stderr, "_console", None)  # made anew, for a captured stderr
    mem, qry = tmp_path / "m.parquet", tmp_path / "q.parquet"
    assert vmj("collect", "--n", 300, "--seed", 1, "-o", mem, "-q").code == 0
    assert vmj("collect", "--n", 20, "--seed", 2, "--reference", "-o", qry, "-q").code == 0
    bad = tmp_path / "bad.parquet"  # large errors: a table wider than 80 columns
    assert vmj("corrupt", mem, "--type", "occlusion", "--fraction", 0.3, "-o", bad, "-q").code == 0
    r = vmj("estimate", bad, "--queries", qry, "--estimator", "lls,irls-gm", "--k", "25,100",
            "-o", tmp_path / "r.parquet")  # fmt: skip
    assert r.code == 0, r.err
    header = next(line for line in r.err.splitlines() if "estimator" in line and " K " in line)
    assert header.split() == ["estimator", "K", "mean", "error", "median", "rel", "worst",
                              "conv.", "iter", "not", "ok"]  # fmt: skip
    assert "…" not in r.err


def test_a_command_removes_what_killed_writers_left_in_its_folders(
    tmp_path: Path, vmj: RunVmj
) -> None:
    """At the start of any command writing into a folder: the temporary files of vmj
    writers that are gone (SIGKILL) go, whatever file they were for; a running writer's
    stay, and so do files vmj did not name, and other folders."""
    from tests.data.test_files import _dead_pid

    dead, alive = _dead_pid(), os.getppid()
    out, other = tmp_path / "out", tmp_path / "other"
    out.mkdir()
    other.mkdir()
    stale = [out / f".results.parquet.vmj-{dead}-k1ll3d.tmp", out / f".m.md.vmj-{dead}-x.tmp"]
    kept = [
        out / f".results.parquet.vmj-{alive}-running.tmp",
        out / ".results.parquet.k1ll3d.tmp",  # not vmj's name
        other / f".results.parquet.vmj-{dead}-k1ll3d.tmp",  # not written into
    ]
    for p in stale + kept:
        p.write_bytes(b"partial")
    r = vmj("collect", "--n", 5, "--seed", 1, "-o", out / "memory.parquet", "-q")
    assert r.code == 0, r.err
    assert [p.exists() for p in stale] == [False, False]
    assert all(p.exists() for p in kept)

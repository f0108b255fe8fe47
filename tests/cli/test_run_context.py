"""Each command runs in its own run context: commands run back to back in one process
never see each other's command line, stdin or notes."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import typer
from typer.testing import CliRunner, Result

from tests.conftest import RunVmj
from vmj.cli._common import command
from vmj.cli.app import app
from vmj.data import _files, _run, io


def _copy_app() -> typer.Typer:
    """``copy SRC -o OUT``: read a table (``-``: stdin), write it with one more step."""
    copy = typer.Typer()

    @command(copy, "copy", inputs=("src",), outputs=("output",))
    def copy_command(src: Path, output: Path = typer.Option(..., "-o", "--output")) -> None:
        t = io.read_table(src)
        io.write_table(output, t.columns, io.provenance({"step": "copy"}, [t.provenance]))

    return copy


def _copy(*args: str, stdin: bytes | None = None) -> Result:
    return CliRunner().invoke(_copy_app(), list(args), input=stdin, prog_name="vmj")


def _table(path: Path, rows: int) -> Path:
    q = np.arange(2.0 * rows).reshape(rows, 2)
    io.write_table(path, io.visual_motor_columns(q, q + 1), io.provenance({"step": "make"}))
    return path


def _tampered(path: Path) -> Path:
    _table(path, 3)
    table = pq.read_table(path)
    pq.write_table(table.replace_schema_metadata({b"vmj": b"[]"}), path)
    return path


def test_a_second_command_reads_its_own_stdin(tmp_path: Path) -> None:
    first, second = _table(tmp_path / "a.parquet", 3), _table(tmp_path / "b.parquet", 5)
    for src in (first, second):
        out = tmp_path / f"out-{src.name}"
        r = _copy("-", "-o", str(out), stdin=src.read_bytes())
        assert r.exit_code == 0, r.output
        assert io.read_table(out).n_rows == io.read_table(src).n_rows
        np.testing.assert_array_equal(io.read_table(out).q, io.read_table(src).q)


def test_notes_belong_to_the_command_that_made_them(tmp_path: Path) -> None:
    bad, good = _tampered(tmp_path / "bad.parquet"), _table(tmp_path / "good.parquet", 2)
    warning = f"vmj: warning: {bad}: the 'vmj' metadata is "
    r = _copy(str(bad), "-o", str(tmp_path / "c.parquet"))
    assert r.exit_code == 0 and warning in r.stderr  # the command's own note, printed
    assert warning not in _copy(str(good), "-o", str(tmp_path / "d.parquet")).stderr
    with io.run_context() as outside:  # library calls outside any command ...
        io.read_table(bad)  # ... note the problem here, ...
        r = _copy(str(good), "-o", str(tmp_path / "e.parquet"))
    assert r.exit_code == 0 and warning not in r.stderr  # ... not in the next command
    assert len(outside.notes) == 1 and outside.notes[0].startswith(f"{bad}: the 'vmj' metadata")


def test_the_command_line_does_not_outlive_its_call(vmj: RunVmj, tmp_path: Path) -> None:
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    before = io.command_line()
    assert vmj("collect", "--n", 5, "--seed", 1, "-o", a).code == 0
    first = ["vmj", "collect", "--n", "5", "--seed", "1", "-o", str(a)]
    assert io.read_provenance(a)["steps"][-1]["command"] == first
    assert io.command_line() == before != first  # restored after the call
    # run without main (no command line given): the one in force, not the last call's
    r = CliRunner().invoke(app, ["collect", "--n", "5", "-o", str(b)], prog_name="vmj")
    assert r.exit_code == 0, r.output
    assert io.read_provenance(b)["steps"][-1]["command"] == before
    with io.run_context(["vmj", "outer"]):
        assert vmj("collect", "--n", 5, "-o", b).code == 0
        assert io.command_line() == ["vmj", "outer"]
    second = ["vmj", "collect", "--n", "5", "-o", str(b)]
    assert io.read_provenance(b)["steps"][-1]["command"] == second


def test_a_run_context_is_fresh_and_restored(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import io as stdio

    with io.run_context(["vmj", "one"]) as one:
        _run.note("first")
        monkeypatch.setattr(sys, "stdin", stdio.TextIOWrapper(stdio.BytesIO(b"bytes one")))
        assert _files.read_stdin() == b"bytes one" == one.stdin
        with io.run_context() as two:
            assert io.command_line() == ["vmj", "one"]  # kept
            assert two.notes == [] and two.stdin is None  # the rest is fresh
            _run.note("second")
            monkeypatch.setattr(sys, "stdin", stdio.TextIOWrapper(stdio.BytesIO(b"bytes two")))
            assert _files.read_stdin() == b"bytes two"
        assert _run.current_run() is one and one.notes == ["first"]
        assert _files.read_stdin() == b"bytes one"  # read once per run
    assert "first" not in _run.current_run().notes

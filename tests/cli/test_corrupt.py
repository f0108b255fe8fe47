"""``vmj corrupt`` through the command line: the choice of --type, --markers, --json, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import RunVmj
from vmj.data import io


@pytest.fixture
def memory(tmp_path: Path, vmj: RunVmj) -> Path:
    path = tmp_path / "m.parquet"
    assert vmj("collect", "--n", 200, "--seed", 1, "-o", path, "-q").code == 0
    return path


def test_options_reach_the_file(tmp_path: Path, vmj: RunVmj, memory: Path) -> None:
    out = tmp_path / "c.parquet"
    r = vmj("corrupt", memory, "-o", out, "--type", "mistracking", "--fraction", 0.25,
            "--seed", 4, "--shift-px", 30)  # fmt: skip
    assert r.code == 0, r.err
    assert r.err == f"wrote {out}: 50 of 200 rows corrupted (mistracking)\n"
    t = io.read_table(out)
    step = t.provenance["steps"][-1]
    assert (step["type"], step["fraction"], step["seed"], step["shift_px"]) == (
        "mistracking", 0.25, 4, 30.0
    )  # fmt: skip
    shift = np.linalg.norm((t.s - t.matrix(t.indexed("s_clean"))).reshape(200, -1, 2), axis=2)
    assert int((shift > 0).sum()) == 50 and int((shift > 0).any(axis=1).sum()) == 50
    np.testing.assert_allclose(shift[shift > 0], 30.0)


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["--type", "glare", "--fraction", 0.1], "Invalid value for '--type'"),
        (["--type", "occlusion", "--fraction", 1.5],
         "--fraction must be a finite number in [0, 1], got 1.5"),
        (["--type", "swap", "--fraction", 0.1, "--markers", 0],
         "--markers must be an integer >= 1, got 0"),
        (["--type", "swap", "--fraction", 0.1, "--markers", 9],
         "--markers must be at most 8, the markers of"),
        (["--type", "swap", "--fraction", 0.1, "--markers", "two"],
         "Invalid value for '--markers'"),
        (["--type", "mistracking", "--fraction", 0.1, "--shift-px", 0],
         "--shift-px must be a finite number > 0, got 0.0"),
        (["--type", "occlusion", "--fraction", 0.1, "--seed", -2],
         "--seed must be an integer >= 0, got -2"),
        (["--fraction", 0.1], "Missing option '--type'"),
    ],
)  # fmt: skip
def test_errors_are_one_line_naming_the_option(
    tmp_path: Path, vmj: RunVmj, memory: Path, args: list[object], line: str
) -> None:
    out = tmp_path / "c.parquet"
    r = vmj("corrupt", memory, "-o", out, *args)
    assert r.code == 2 and r.out == ""
    assert r.err.startswith(f"vmj: error: {line}") and r.err.count("\n") == 1
    assert not out.exists()


def test_a_bad_type_lists_the_kinds(tmp_path: Path, vmj: RunVmj, memory: Path) -> None:
    r = vmj("corrupt", memory, "-o", tmp_path / "c.parquet", "--type", "glare", "--fraction", 0.1)
    assert "'occlusion', 'mistracking', 'frame', 'swap'" in r.err
    assert r.err.rstrip().endswith("(see 'vmj corrupt --help')")


def test_markers_and_the_summary(tmp_path: Path, vmj: RunVmj, memory: Path) -> None:
    out = tmp_path / "c.parquet"
    r = vmj("corrupt", memory, "-o", out, "--type", "occlusion", "--fraction", 0.3,
            "--markers", 3, "--seed", 5)  # fmt: skip
    assert r.code == 0, r.err
    assert r.err == f"wrote {out}: 60 of 200 rows corrupted (occlusion, 3 markers a row)\n"
    assert r.out == ""  # data only to files
    t = io.read_table(out)
    assert t.visible is not None
    lost = (~t.visible).sum(axis=1)
    assert np.all(lost[t.columns["outlier"] == 1] == 3) and np.all(
        lost[t.columns["outlier"] == 0] == 0
    )
    assert t.provenance["steps"][-1]["markers"] == 3
    assert t.provenance["steps"][-1]["command"][-4:] == ["--markers", "3", "--seed", "5"]


def test_json_summary_is_one_document_on_stdout(tmp_path: Path, vmj: RunVmj, memory: Path) -> None:
    once, twice = tmp_path / "once.parquet", tmp_path / "twice.parquet"
    r = vmj("corrupt", memory, "-o", once, "--type", "frame", "--fraction", 0.25, "--json", "-q")
    assert r.code == 0 and r.err == ""
    assert json.loads(r.out) == {
        "input": str(memory),
        "output": str(once),
        "rows": 200,
        "rows_corrupted": 50,
        "type": "frame",
        "fraction": 0.25,
        "markers": None,
        "shift_px": 100.0,
        "seed": 0,
        "again": False,
        "outlier_counts": {
            "none": 150,
            "occlusion": 0,
            "mistracking": 0,
            "frame": 50,
            "swap": 0,
            "impulsive": 0,
        },
    }
    r = vmj("corrupt", once, "-o", twice, "--type", "swap", "--fraction", 0.5, "--markers", 2,
            "--again", "--seed", 3, "--json")  # fmt: skip
    assert r.code == 0 and r.out.count("\n") == 1 and r.err.startswith(f"wrote {twice}")
    doc = json.loads(r.out)
    assert (doc["markers"], doc["shift_px"], doc["again"], doc["rows_corrupted"]) == (
        2,
        None,
        True,
        100,
    )
    assert doc["outlier_counts"] == {
        "none": 50, "occlusion": 0, "mistracking": 0, "frame": 50, "swap": 100, "impulsive": 0
    }  # fmt: skip
    r = vmj("corrupt", twice, "-o", tmp_path / "x.parquet", "--type", "occlusion",
            "--fraction", 0.5, "--again", "--json")  # fmt: skip
    assert r.code == 2 and r.out == "" and "only 50 of 200 rows are still clean" in r.err


def test_an_output_never_replaces_the_input(tmp_path: Path, vmj: RunVmj, memory: Path) -> None:
    before = memory.read_bytes()
    (tmp_path / "sub").mkdir()
    link = tmp_path / "link.parquet"
    link.symlink_to(memory)
    for out in (memory, tmp_path / "sub" / ".." / "m.parquet", link):
        r = vmj("corrupt", memory, "-o", out, "--type", "swap", "--fraction", 0.5)
        assert r.code == 2 and r.err.startswith("vmj: error: ") and r.err.count("\n") == 1
        assert "Traceback" not in r.err
    assert memory.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.parquet", "m.parquet", "sub"]


@pytest.mark.slow
def test_a_pipe_gives_the_same_data(tmp_path: Path, vmj: RunVmj, memory: Path) -> None:
    r = vmj("corrupt", memory, "-o", "-", "--type", "occlusion", "--fraction", 0.1, "--json")
    assert r.code == 2 and r.out == ""
    assert r.err.startswith("vmj: error: --json and -o - both write to stdout: give -o a file name")
    args = ["--type", "swap", "--fraction", "0.3", "--markers", "2", "--seed", "4", "-q"]
    direct = tmp_path / "direct.parquet"
    assert vmj("corrupt", memory, "-o", direct, *args).code == 0
    vmj_exe = [sys.executable, "-m", "vmj", "corrupt"]
    out = subprocess.run([*vmj_exe, str(memory), "-o", "-", *args], capture_output=True, check=True)
    to_stdout = tmp_path / "stdout.parquet"
    to_stdout.write_bytes(out.stdout)
    from_stdin = tmp_path / "stdin.parquet"
    stdin = memory.read_bytes()
    subprocess.run([*vmj_exe, "-", "-o", str(from_stdin), *args], input=stdin, check=True)
    a = io.read_table(direct)
    for path in (to_stdout, from_stdin):
        b = io.read_table(path)
        assert a.s.tobytes() == b.s.tobytes()
        np.testing.assert_array_equal(a.columns["outlier"], b.columns["outlier"])
    b = io.read_table(from_stdin)
    assert b.provenance["steps"][-1]["inputs"]["input"]["path"] == "-"

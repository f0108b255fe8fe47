"""``vmj corrupt`` through the command line: the choice of --type, errors naming options."""

from __future__ import annotations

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
         "--fraction must be a finite number in [0, 1), got 1.5"),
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
    assert "'occlusion', 'mistracking'" in r.err
    assert r.err.rstrip().endswith("(see 'vmj corrupt --help')")

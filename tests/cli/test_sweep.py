"""``vmj sweep`` through the command line: dry run, JSON, resuming, one-line errors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests.conftest import RunVmj
from tests.study.conftest import SMALL_PLAN


@pytest.fixture
def plan(tmp_path: Path) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text(SMALL_PLAN)
    return path


def test_dry_run_lists_the_cells_and_writes_nothing(
    tmp_path: Path, vmj: RunVmj, plan: Path
) -> None:
    out = tmp_path / "out"
    r = vmj("sweep", plan, "-o", out, "--dry-run")
    assert r.code == 0, r.err
    lines = r.out.splitlines()
    assert len(lines) == 8
    assert lines[0] == "memory_seed=1/corrupt_type=occlusion/corrupt_fraction=0.0  to compute"
    assert r.err.startswith("8 cells, 8 to compute; about ")
    assert not out.exists()
    r = vmj("sweep", plan, "-o", out, "--dry-run", "--json")
    doc = json.loads(r.out)
    assert doc["to_compute"] == 8 and doc["estimate_s"] > 0 and len(doc["cells"]) == 8


def test_run_then_resume(tmp_path: Path, vmj: RunVmj, plan: Path) -> None:
    out = tmp_path / "out"
    r = vmj("sweep", plan, "-o", f"{out}/", "--json", "-q")
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert (doc["cells"], doc["computed"], doc["skipped"]) == (8, 8, 0)
    assert {"collect", "neighbours", "estimate", "write"} <= set(doc["stages_s"])
    r = vmj("sweep", plan, "-o", out)
    assert r.code == 0, r.err
    assert "wrote " + str(out) + ": 0 cells computed, 8 already done" in r.err
    r = vmj("sweep", plan, "-o", out, "--dry-run")
    assert r.out.splitlines()[0].endswith("  done")
    # the plan given from the directory itself resumes too (its copy is not rewritten)
    assert vmj("sweep", out / "plan.toml", "-o", out, "-q").code == 0


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["--workers", 0], "vmj: error: --workers must be an integer >= 1, got 0"),
        (["--workers", 2, "--scheduler", "tcp://127.0.0.1:1"],
         "vmj: error: give workers or scheduler, not both"),
    ],
)  # fmt: skip
def test_execution_options(
    tmp_path: Path, vmj: RunVmj, plan: Path, args: list[object], line: str
) -> None:
    r = vmj("sweep", plan, "-o", tmp_path / "out", *args)
    assert r.code == 2 and r.err == line + "\n"


def test_bad_plans_are_one_line_errors(tmp_path: Path, vmj: RunVmj, plan: Path) -> None:
    out = tmp_path / "out"
    for text, line in [
        (SMALL_PLAN.replace("[corrupt]", "[corupt]"), "unknown section [corupt]"),
        (SMALL_PLAN.replace("shift", "x").replace("seed = 3", "shift = 1"),
         "[corrupt] unknown key 'shift': vmj corrupt has no option --shift"),
        (SMALL_PLAN.replace("k = [20, 40]", "k = []"), "[estimate] k: empty axis"),
        (SMALL_PLAN.replace("n = 150", 'n = "150"'), "[memory] n: expected an integer"),
        (SMALL_PLAN.replace("fraction = [0.0, 0.3]", "fraction = [0.0, 2.0]"),
         "[corrupt] fraction must be a finite number in [0, 1], got 2.0"),
    ]:  # fmt: skip
        plan.write_text(text)
        r = vmj("sweep", plan, "-o", out)
        assert r.code == 2
        assert r.err == f"vmj: error: {plan}: {line}" + r.err.split(line, 1)[1]
        assert r.err.count("\n") == 1
    assert not out.exists()  # checked before any work
    r = vmj("sweep", tmp_path / "none.toml", "-o", out)
    assert (r.code, r.err) == (2, f"vmj: error: {tmp_path / 'none.toml'}: no such file\n")


def test_missing_dask_names_the_extra(
    tmp_path: Path, vmj: RunVmj, plan: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)
    r = vmj("sweep", plan, "-o", tmp_path / "out", "--workers", 2)
    assert r.code == 2
    assert r.err.count("\n") == 1 and "vmj[distributed]" in r.err, r.err
    assert not (tmp_path / "out").exists()

"""``vmj report`` through the command line: what it refuses (tests/report runs the sweep)."""

from __future__ import annotations

from pathlib import Path

from tests.conftest import RunVmj


def test_nothing_to_do_is_a_usage_error(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("report", tmp_path / "r.parquet")
    assert r.code == 2 and r.out == ""
    assert r.err == (
        "vmj: error: nothing to do: give --figure and/or --markdown (see 'vmj report --help')\n"
    )


def test_no_results_file(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("report", "--markdown", tmp_path / "x.md")
    assert r.code == 2
    assert r.err == "vmj: error: Missing argument 'results'. (see 'vmj report --help')\n"
    assert not (tmp_path / "x.md").exists()


def test_k_main_is_one_integer(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("report", tmp_path / "r.parquet", "--markdown", tmp_path / "x.md", "--k-main", "50,100")
    assert r.code == 2 and "Invalid value for '--k-main'" in r.err

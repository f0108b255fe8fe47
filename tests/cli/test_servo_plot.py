"""``vmj servo-plot`` through the command line: figures from run logs, --labels."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import RunVmj


@pytest.fixture(scope="module")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from vmj.cli import main

    path = tmp_path_factory.mktemp("servo") / "run.parquet"
    assert main(["servo", "--estimator", "analytic", "--steps", "30", "-o", str(path), "-q"]) == 0
    return path


def test_plot_of_two_runs(tmp_path: Path, vmj: RunVmj, run_log: Path) -> None:
    fig = tmp_path / "fig.png"
    r = vmj("servo-plot", run_log, run_log, "--labels", "a, b", "--title", "T", "-o", fig)
    assert (r.code, r.err) == (0, f"wrote {fig}: 2 run(s)\n")
    assert fig.read_bytes()[:4] == b"\x89PNG" and fig.stat().st_size > 1000


@pytest.mark.parametrize(
    ("labels", "line"),
    [
        ("a", "--labels: 1 labels for 2 runs"),
        ("a,b,c", "--labels: 3 labels for 2 runs"),
        ("a,", "--labels: empty item in 'a,'"),
    ],
)
def test_labels_errors(tmp_path: Path, vmj: RunVmj, run_log: Path, labels: str, line: str) -> None:
    fig = tmp_path / "fig.png"
    r = vmj("servo-plot", run_log, run_log, "--labels", labels, "-o", fig)
    assert r.code == 2
    assert r.err == f"vmj: error: {line} (see 'vmj servo-plot --help')\n"
    assert not fig.exists()


def test_a_file_that_is_no_run_log(tmp_path: Path, vmj: RunVmj) -> None:
    missing = tmp_path / "nothing.parquet"
    r = vmj("servo-plot", missing, "-o", tmp_path / "fig.png")
    assert r.code == 2 and r.err.startswith("vmj: error: ") and "no such file" in r.err

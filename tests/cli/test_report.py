"""``vmj report`` through the command line: what it refuses (tests/report runs the sweep)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.conftest import RunVmj
from tests.report.test_sweep import write_dataset


def test_nothing_to_do_is_a_usage_error(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("report", tmp_path / "r.parquet")
    assert r.code == 2 and r.out == ""
    assert r.err == (
        "vmj: error: nothing to do: give --figure, --markdown and/or --json "
        "(see 'vmj report --help')\n"
    )


def test_no_results_file(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("report", "--markdown", tmp_path / "x.md")
    assert r.code == 2
    assert r.err == "vmj: error: Missing argument 'results'. (see 'vmj report --help')\n"
    assert not (tmp_path / "x.md").exists()


def test_k_main_is_one_integer(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("report", tmp_path / "r.parquet", "--markdown", tmp_path / "x.md", "--k-main", "50,100")
    assert r.code == 2 and "Invalid value for '--k-main'" in r.err


@pytest.fixture
def sweep(tmp_path: Path) -> Path:
    write_dataset(tmp_path / "sweep", seeds=(1, 2))
    return tmp_path / "sweep"


def test_k_main_must_be_in_the_results(tmp_path: Path, sweep: Path, vmj: RunVmj) -> None:
    md = tmp_path / "x.md"
    r = vmj("report", sweep, "--markdown", md, "--k-main", 999)
    assert r.code == 2 and not md.exists()
    assert r.err == (
        "vmj: error: --k-main: K=999 is not in the results (K: [100]) (see 'vmj report --help')\n"
    )
    assert vmj("report", sweep, "--markdown", md, "--k-main", 100, "-q").code == 0
    assert "Checks of the paper's claims (K=100)" in md.read_text()


@pytest.mark.parametrize(
    ("suffix", "magic"),
    [(".png", b"\x89PNG"), pytest.param(".pdf", b"%PDF", marks=pytest.mark.slow)],
)
def test_figure_format_follows_the_suffix(
    tmp_path: Path, sweep: Path, vmj: RunVmj, suffix: str, magic: bytes
) -> None:
    fig = tmp_path / f"fig{suffix}"
    r = vmj("report", sweep, "--figure", fig, "-q")
    assert r.code == 0, r.err
    assert fig.read_bytes().startswith(magic)


def test_unknown_figure_suffix_fails_before_any_work(
    tmp_path: Path, sweep: Path, vmj: RunVmj
) -> None:
    md, fig = tmp_path / "x.md", tmp_path / "fig.jpeg"
    r = vmj("report", sweep, "--figure", fig, "--markdown", md)
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1 and "fig.jpeg" in r.err
    assert not md.exists() and not fig.exists()


def test_json_only_and_outputs_never_replace_inputs(
    tmp_path: Path, sweep: Path, vmj: RunVmj
) -> None:
    r = vmj("report", sweep, "--json")
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert doc["seeds"] == 2 and {row["estimator"] for row in doc["rows"]} == {"lls", "irls-gm"}
    part = next((sweep / "results").rglob("*.parquet"))
    before = part.read_bytes()
    r = vmj("report", part, "--markdown", part)
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1
    assert part.read_bytes() == before
    fig = tmp_path / "same.png"
    r = vmj("report", sweep, "--markdown", fig, "--figure", fig)
    assert r.code == 2 and not fig.exists()
    r = vmj("report", sweep, part, "--json")
    assert r.code == 2 and "one vmj sweep directory, or results files" in r.err


def test_outputs_are_written_all_or_none(tmp_path: Path, sweep: Path, vmj: RunVmj) -> None:
    fig, md = tmp_path / "fig.png", tmp_path / "no-such-dir" / "r.md"
    r = vmj("report", sweep, "--figure", fig, "--markdown", md)
    assert r.code == 2 and len(r.err.strip().splitlines()) == 1, r.err
    assert not fig.exists() and list(tmp_path.iterdir()) == [sweep]


def test_a_labelled_memory_gives_its_natural_outliers_by_kind(tmp_path: Path, vmj: RunVmj) -> None:
    import numpy as np

    from vmj.data import io
    from vmj.sim.labels import LABELS

    codes = np.array([[0, 1, 2], [0, 0, 3], [4, 0, 0], [0, 0, 0]], dtype=np.int64)
    memory = tmp_path / "m.parquet"
    columns = io.visual_motor_columns(np.zeros((4, 2)), np.ones((4, 6)), labels=codes)
    io.write_table(memory, columns, io.provenance({"step": "collect", "command": "vmj collect"}))
    md = tmp_path / "m.md"
    r = vmj("report", memory, "--markdown", md, "--json")
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    counts = {name: int((codes == k.code).sum()) for name, k in LABELS.items()}
    assert doc["natural_outliers"]["counts"] == counts
    assert doc["natural_outliers"]["rates"] == {
        "lost": 1 / 12, "jumped": 1 / 12, "drifted": 1 / 12, "phantom": 1 / 12, "rows": 0.75
    }  # fmt: skip
    text = md.read_text()
    assert "### Natural outliers of m.parquet" in text and "| jumped | 1 | 8.33% |" in text
    assert "| ok | 8 | 66.67% |" in text and "75.00% of 4" in text
    # a figure of a memory is refused, and nothing is written
    r = vmj("report", memory, "--figure", tmp_path / "f.png", "--markdown", tmp_path / "n.md")
    assert r.code == 2 and r.err.startswith("vmj: error: ") and r.err.count("\n") == 1
    assert not (tmp_path / "f.png").exists() and not (tmp_path / "n.md").exists()

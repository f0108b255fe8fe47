"""``vmj servo-stats`` through the command line: the grid, the table, the shared options."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from tests.conftest import RunVmj

HELP = "(see 'vmj servo-stats --help')"


def test_servo_stats_tiny(tmp_path: Path, vmj: RunVmj) -> None:
    out = tmp_path / "stats.parquet"
    md = tmp_path / "stats.md"
    r = vmj("servo-stats", "--trials", 2, "--estimator", "analytic,broyden", "--conditions",
            "none", "--memory-n", 0, "--steps", 80, "--k", 50, "--jobs", 1, "-o", out,
            "--table", md, "-q")  # fmt: skip
    assert (r.code, r.out, r.err) == (0, "", "")
    table = pq.read_table(out).to_pydict()  # a results table, not a visual-motor file
    assert len(table["status"]) == 4 and set(table["estimator"]) == {"analytic", "broyden"}
    step = json.loads(pq.read_schema(out).metadata[b"vmj"])["steps"][-1]
    assert step["options"]["estimators"] == ["analytic", "broyden"]
    assert step["options"]["servo_options"]["k"] == 50 and step["inputs"] == {}
    text = md.read_text()
    assert text.startswith("# Servo statistics\n\n2 random start/goal pairs (seed 0)")
    assert (
        "an empty memory; K = 50, gain 0.3" in text
        and "| none | plain | broyden | 2 | 100 % | 34-100 % |" in text
    )
    assert "Produced by: `vmj servo-stats --trials 2 --estimator analytic,broyden" in text


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["--estimator", "lls,magic"], "--estimator must be one of lls, irls-ls"),
        (["--estimator", "lls,,analytic"], f"--estimator: empty item in 'lls,,analytic' {HELP}"),
        (["--k", "100,200"], f"--k: vmj servo-stats runs one K, got 2 (100,200) {HELP}"),
        (["--k", 2], "--k must be at least 4, the number of joints"),
        (["--trials", 0], "--trials must be an integer >= 1, got 0"),
        (["--jobs", 0], "--jobs must be an integer >= 1, got 0"),
        (["--memory-n", -5], "--memory-n must be an integer >= 0, got -5"),
        (["--memory-half-width", "0.1,0.1"], "--memory-half-width must be 4 finite values"),
        (["--conditions", "none;glare:0.3@0"], "--conditions: unknown kind 'glare'"),
        (["--estimators", "lls"],
         f"No such option: --estimators (Possible options: --distractors, --estimator) {HELP}"),
    ],
)  # fmt: skip
def test_errors_are_one_line(tmp_path: Path, vmj: RunVmj, args: list[object], line: str) -> None:
    out = tmp_path / "stats.parquet"
    r = vmj("servo-stats", "--trials", 1, "--memory-n", 50, "--steps", 5, "--jobs", 1, *args,
            "-o", out)  # fmt: skip
    assert r.code == 2 and r.out == ""
    assert r.err.startswith(f"vmj: error: {line}") and r.err.count("\n") == 1
    assert not out.exists()


def test_outputs_must_differ_and_conditions_cover_live_outliers(
    tmp_path: Path, vmj: RunVmj
) -> None:
    out = tmp_path / "stats.parquet"
    r = vmj("servo-stats", "--trials", 1, "--memory-n", 0, "-o", out, "--table", out)
    assert r.code == 2 and "are the same file" in r.err and r.err.count("\n") == 1
    assert not out.exists()
    md = tmp_path / "t.md"
    r = vmj("servo-stats", "--trials", 2, "--estimator", "analytic", "--conditions",
            "live:mistracking:0.3@0", "--control", "plain,robust", "--memory-n", 0,
            "--jobs", 1, "-o", out, "--table", md, "-q")  # fmt: skip
    assert r.code == 0, r.err
    table = pq.read_table(out).to_pydict()
    assert table["control"] == ["plain", "plain", "robust", "robust"]
    assert set(table["condition"]) == {"live:mistracking:0.3@0"}
    assert "| live:mistracking:0.3@0 | robust | analytic | 2 |" in md.read_text()
    r = vmj("servo-stats", "--trials", 1, "--memory-n", 0, "--control", "plain,fancy", "-o", out)
    assert r.code == 2 and r.err.startswith("vmj: error: --control must be one of plain, robust")


def test_the_trials_can_see_through_a_live_tracker(tmp_path: Path, vmj: RunVmj) -> None:
    out = tmp_path / "stats.parquet"
    r = vmj("servo-stats", "--trials", 2, "--estimator", "analytic", "--conditions", "none",
            "--memory-n", 0, "--steps", 60, "--max-step", 0.005, "--source", "image",
            "--tracker", "template", "--distractors", 2, "--jobs", 1, "-o", out, "-q")  # fmt: skip
    assert r.code == 0, r.err
    prov = json.loads(pq.read_schema(out).metadata[b"vmj"])
    options = prov["steps"][-1]["options"]["servo_options"]
    assert options["tracker"] == "template" and options["distractors"] == 2
    assert options["source"] == "image"


def test_the_online_filters_take_their_options(tmp_path: Path, vmj: RunVmj) -> None:
    base = ("servo-stats", "--trials", 2, "--estimator", "kf,broyden-forget", "--conditions",
            "none", "--memory-n", 0, "--steps", 40, "--jobs", 1, "-q")  # fmt: skip
    given = {"--process-noise": 4.0, "--measurement-noise": 0.5, "--kernel-bw": 3.0,
             "--fpi-tol": 0.001, "--fpi-max-iter": 7, "--forget": 0.5, "--alpha": 0.8,
             "--rho": 0.9}  # fmt: skip
    out, ref = tmp_path / "stats.parquet", tmp_path / "ref.parquet"
    args = [x for kv in given.items() for x in kv]
    assert vmj(*base, *args, "-o", out).code == 0 and vmj(*base, "-o", ref).code == 0
    step = json.loads(pq.read_schema(out).metadata[b"vmj"])["steps"][-1]
    loop = step["options"]["servo_options"]
    assert {k: loop[k[2:].replace("-", "_")] for k in given} == given
    got, default = pq.read_table(out).to_pydict(), pq.read_table(ref).to_pydict()
    assert got["estimator"] == default["estimator"] == ["kf"] * 2 + ["broyden-forget"] * 2
    assert got["start_error_px"] == default["start_error_px"]  # the same trials
    for rows in ([0, 1], [2, 3]):  # each filter's runs changed with its options
        errors = [
            (got["final_image_error_px"][i], default["final_image_error_px"][i]) for i in rows
        ]
        assert all(a != b for a, b in errors)
    bad = vmj(*base, "--forget", 1.5, "-o", tmp_path / "bad.parquet")
    assert (
        bad.code == 2
        and bad.err.startswith("vmj: error: --forget must be")
        and not (tmp_path / "bad.parquet").exists()
    )


def test_the_heading_names_the_memory_a_scenario_gave(tmp_path: Path, vmj: RunVmj) -> None:
    md = tmp_path / "s.md"
    r = vmj("servo-stats", "--trials", 1, "--scenario", "sparse-memory-wam4", "--estimator",
            "analytic", "--conditions", "none", "--steps", 3, "--jobs", 1,
            "-o", tmp_path / "s.parquet", "--table", md, "-q")  # fmt: skip
    assert r.code == 0
    assert "region; the scenario's memory (300 babbled pairs, seed 1); K = 200" in md.read_text()

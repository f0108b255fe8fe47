"""`vmj report`: a small outlier sweep aggregated from the results files' provenance."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.conftest import RunVmj
from vmj.errors import VmjError
from vmj.report.sweep import SweepRow, _corruption, claims, load_sweep, table_markdown


def test_sweep_report(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry = tmp_path / "m.parquet", tmp_path / "q.parquet"
    assert vmj("collect", "--n", 800, "--seed", 1, "--noise-px", 1, "-o", mem, "-q").code == 0
    assert vmj("collect", "--n", 60, "--seed", 2, "--reference", "-o", qry, "-q").code == 0
    results = []
    for kind in ("occlusion", "mistracking"):
        for f in ("0.0", "0.3"):
            c, r = tmp_path / f"m-{kind}-{f}.parquet", tmp_path / f"r-{kind}-{f}.parquet"
            corrupt = ("corrupt", mem, "--type", kind, "--fraction", f, "--seed", 3)
            assert vmj(*corrupt, "-o", c, "-q").code == 0
            ests = ("--estimator", "lls,irls-bw,irls-gm", "--k", "50,100")
            assert vmj("estimate", c, "--queries", qry, *ests, "-o", r, "-q").code == 0
            results.append(r)
    rows = load_sweep(results)
    by = {(r.kind, r.fraction, r.estimator, r.k): r.mean for r in rows}
    # the robust estimator holds at 30 % where least squares does not
    for kind in ("occlusion", "mistracking"):
        assert by[(kind, 0.3, "irls-gm", 100)] < 1.5 * by[(kind, 0.0, "irls-gm", 100)]
        assert by[(kind, 0.3, "lls", 100)] > 2.0 * by[(kind, 0.0, "lls", 100)]
    fig, md = tmp_path / "fig.png", tmp_path / "table.md"
    res = vmj("report", *results, "--figure", fig, "--markdown", md)
    assert res.code == 0, res.err
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = md.read_text()
    assert "| 30 % |" in text and "irls-gm K=100" in text and "GM vs BW" in text


def _row(kind: str, fraction: float, estimator: str, k: int, mean: float) -> SweepRow:
    return SweepRow("", kind, fraction, estimator, k, mean, mean / 2, 2 * mean, 10, 1.0, 3.0, 0)


def test_table_and_claims_from_rows() -> None:
    rows = [
        _row(kind, f, "lls", 100, 100 + 1000 * f)
        for kind in ("occlusion",)
        for f in (0.0, 0.1, 0.2, 0.4)
    ]
    rows += [_row("occlusion", f, "irls-gm", 100, m) for f, m in ((0.0, 50), (0.1, 52), (0.2, 55))]
    rows += [_row("occlusion", 0.4, "irls-gm", 100, 60)]
    text = table_markdown(rows)
    assert "| outliers | lls K=100 | irls-gm K=100 |" in text
    assert "| 40 % | 500 (250) | 60 (30) |" in text
    lines = claims(rows, 100)
    # a straight line through (0, 100) .. (0.4, 500): R^2 = 1
    assert lines[0] == (
        "- Type-1 (occlusion), LLS K=100: error rises from 100 to 500 (5.0x); "
        "a straight line fits it with R^2 = 1.000."
    )
    assert lines[1] == (
        "- Type-1 (occlusion), GM K=100: 50 clean, at most 60 up to 40 % "
        "(1.20x the clean error), 60 at 40 %."
    )


def test_a_sweep_needs_estimate_results_of_one_corruption(tmp_path: Path) -> None:
    path = tmp_path / "r.parquet"
    with pytest.raises(VmjError, match="no estimate step in its provenance"):
        _corruption({"steps": [{"step": "collect"}]}, path)
    corrupt = {"step": "corrupt", "type": "occlusion", "fraction": 0.2}
    memory = {"provenance": {"steps": [{"step": "collect"}, corrupt, corrupt]}}
    twice = {"steps": [{"step": "estimate", "inputs": {"memory": memory}}]}
    with pytest.raises(VmjError, match="corrupted 2 times; a sweep needs one corruption"):
        _corruption(twice, path)
    memory["provenance"]["steps"].pop()
    assert _corruption(twice, path) == ("occlusion", 0.2)
    clean = {"steps": [{"step": "estimate", "inputs": {"memory": {}}}]}
    assert _corruption(clean, path) == ("none", 0.0)


def test_report_rejects_other_files(tmp_path: Path, vmj: RunVmj) -> None:
    mem = tmp_path / "m.parquet"
    assert vmj("collect", "--n", 50, "-o", mem, "-q").code == 0
    r = vmj("report", mem, "--markdown", tmp_path / "x.md")
    assert r.code == 2 and "not a scored vmj estimate results file" in r.err
    r = vmj("report", mem)
    assert r.code == 2 and "nothing to do" in r.err


def test_report_missing_file(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("report", tmp_path / "nope.parquet", "--markdown", tmp_path / "x.md")
    assert r.code == 2 and "no such file" in r.err

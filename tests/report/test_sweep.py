"""`vmj report`: a small outlier sweep aggregated from the results files' provenance."""

from __future__ import annotations

from pathlib import Path

import pytest

from vmj.report.sweep import load_sweep


def test_sweep_report(tmp_path: Path, vmj) -> None:  # type: ignore[no-untyped-def]
    mem, qry = tmp_path / "m.parquet", tmp_path / "q.parquet"
    assert vmj("collect", "--n", 800, "--seed", 1, "--noise-px", 1, "-o", mem, "-q").code == 0
    assert vmj("collect", "--n", 60, "--seed", 2, "--reference", "-o", qry, "-q").code == 0
    results = []
    for kind in ("occlusion", "mistracking"):
        for f in ("0.0", "0.3"):
            c, r = tmp_path / f"m-{kind}-{f}.parquet", tmp_path / f"r-{kind}-{f}.parquet"
            assert vmj("corrupt", mem, "--type", kind, "--fraction", f, "--seed", 3, "-o", c, "-q").code == 0
            assert vmj("estimate", c, "--queries", qry, "--estimator", "lls,irls-bw,irls-gm", "--k", "50,100", "-o", r, "-q").code == 0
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


def test_report_rejects_other_files(tmp_path: Path, vmj) -> None:  # type: ignore[no-untyped-def]
    mem = tmp_path / "m.parquet"
    assert vmj("collect", "--n", 50, "-o", mem, "-q").code == 0
    r = vmj("report", mem, "--markdown", tmp_path / "x.md")
    assert r.code == 2 and "not a scored vmj estimate results file" in r.err
    r = vmj("report", mem)
    assert r.code == 2 and "nothing to do" in r.err


@pytest.mark.parametrize("missing", ["nope.parquet"])
def test_report_missing_file(tmp_path: Path, vmj, missing: str) -> None:  # type: ignore[no-untyped-def]
    r = vmj("report", tmp_path / missing, "--markdown", tmp_path / "x.md")
    assert r.code == 2 and "no such file" in r.err

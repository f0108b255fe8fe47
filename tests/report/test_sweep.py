"""`vmj report`: a small outlier sweep aggregated from the results files' provenance."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import RunVmj
from vmj.errors import VmjError
from vmj.report.seeds import claims_over_seeds, load_dataset, over_seeds, replicates
from vmj.report.sweep import SweepRow, _corruption, claims, load_sweep, table_markdown


@pytest.mark.slow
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
    corrupt = {"step": "corrupt", "type": "occlusion", "fraction": 0.2, "seed": 0}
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


# ------------------------------------------------------------------ sweep datasets (seeds)

GM_RATIO = {1: 1.2, 2: 1.4, 3: 1.6}  # GM's error at 40 % over its clean error, per seed


def _error(seed: int, est: str, f: float) -> float:
    if est == "irls-gm":
        return 100.0 * (1 + (GM_RATIO[seed] - 1) * f / 0.4)
    return (200.0 + 1000.0 * f) * (1 + 0.1 * seed)  # lls: a straight line, grows with the seed


def write_dataset(root: Path, seeds: tuple[int, ...] = (1, 2, 3), n: int = 4) -> None:
    """A sweep dataset written by hand, as vmj sweep lays it out (hive partitions)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    for seed in seeds:
        for f in (0.0, 0.2, 0.4):
            d = root / "results" / f"memory_seed={seed}" / "corrupt_type=occlusion"
            d = d / f"corrupt_fraction={f!r}"
            d.mkdir(parents=True)
            ests = ["lls"] * n + ["irls-gm"] * n
            err = [_error(seed, e, f) for e in ests]
            cols = {
                "query": list(range(n)) * 2,
                "estimator": ests,
                "k": [100] * (2 * n),
                "error": err,
                "rel_error": [e / 8500 for e in err],
                "worst_direction_error": [e / 150 for e in err],
                "iterations": [1] * (2 * n),
                "converged": [True] * (2 * n),
                "status": ["ok"] * (2 * n),
                "corruption_type": ["occlusion"] * (2 * n),
                "corruption_fraction": [f] * (2 * n),
                "corruption_markers": [1] * (2 * n),
                "corruption_seed": [3] * (2 * n),
                "cell": [d.relative_to(root).as_posix()] * (2 * n),
            }
            pq.write_table(pa.table(cols), d / "part-0.parquet")


def test_dataset_means_and_confidence_over_seeds(tmp_path: Path) -> None:
    write_dataset(tmp_path)
    per_seed = load_dataset(tmp_path)
    assert replicates(per_seed) == ["memory_seed=1", "memory_seed=2", "memory_seed=3"]
    rows = {(r.estimator, r.fraction): r for r in over_seeds(per_seed)}
    lls = rows["lls", 0.2]
    x = np.array([_error(s, "lls", 0.2) for s in (1, 2, 3)])
    assert lls.mean == pytest.approx(x.mean()) and lls.n_seeds == 3
    # Student t, 2 degrees of freedom: t_0.975 = 4.302652729911275
    assert lls.ci == pytest.approx(4.302652729911275 * x.std(ddof=1) / np.sqrt(3))
    assert lls.mean_rel == pytest.approx(x.mean() / 8500)
    assert rows["irls-gm", 0.0].ci == 0.0  # the same clean error in every seed
    text = table_markdown(list(rows.values()))
    assert "mean ± 95 % CI over 3 seeds" in text
    assert f"| 20 % | {lls.mean:.0f} ± {lls.ci:.0f} |" in text
    lines = claims_over_seeds(per_seed, 100)
    assert (
        "- occlusion: GM K=100 within 1.5x of its clean error up to 40 %: held in 2 of 3 seeds "
        "(1.20, 1.40, 1.60)." in lines
    )
    assert (
        "- occlusion: LLS K=100 grows linearly with the outliers (R^2 >= 0.9): held in 3 of 3 "
        "seeds (1.00, 1.00, 1.00)." in lines
    )


def test_dataset_refuses_other_varying_axes(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    write_dataset(tmp_path, seeds=(1,))
    d = tmp_path / "results" / "memory_n=500"
    d.mkdir()
    part = tmp_path / "results" / "memory_seed=1" / "corrupt_type=occlusion"
    t = pq.read_table(part / "corrupt_fraction=0.0" / "part-0.parquet")
    pq.write_table(t.append_column("memory_n", pa.array([500] * t.num_rows)), d / "x.parquet")
    with pytest.raises(VmjError, match="plan key memory_n varies; vmj report averages over"):
        load_dataset(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(VmjError, match="column estimator is missing: not a sweep dataset"):
        load_dataset(empty)
    with pytest.raises(VmjError, match="nothing-here: no such directory"):
        load_dataset(tmp_path / "nothing-here")


def test_report_of_a_dataset(tmp_path: Path, vmj: RunVmj) -> None:
    write_dataset(tmp_path / "sweep")
    fig, md = tmp_path / "f.svg", tmp_path / "r.md"
    r = vmj("report", tmp_path / "sweep", "--figure", fig, "--markdown", md, "--json")
    assert r.code == 0, r.err
    assert b"<svg" in fig.read_bytes()[:500]
    doc = json.loads(r.out)
    assert doc["seeds"] == 3 and doc["k_main"] == 100
    assert doc["claims"] == md.read_text().split("(K=100):\n\n")[1].strip().splitlines()
    gm = [row for row in doc["rows"] if row["estimator"] == "irls-gm" and row["fraction"] == 0.4]
    assert gm[0]["mean"] == pytest.approx(np.mean([100 * GM_RATIO[s] for s in (1, 2, 3)]))


# ------------------------------------------------- honest claims, labels, styles, bytes


def test_claims_of_results_without_a_clean_memory_say_so() -> None:
    means = (("lls", 25, 5454), ("lls", 100, 2114), ("irls-gm", 25, 250), ("irls-gm", 100, 185))
    rows = [_row("occlusion", 0.3, e, k, m) for e, k, m in means]
    lines = claims(rows, 100)
    assert lines[0] == (
        "- Type-1 (occlusion), GM K=100: no clean memory in these results; 185 - 185 over "
        "1 outlier level (30 %), 185 at 30 %."
    )
    assert "(at 30 %: 185 vs 250)" in lines[1] and "(at 30 %: 2114 vs 5454)" in lines[2]
    assert not any("clean," in line or "(clean:" in line for line in lines)
    # GM and BW at 0 % only: no comparison "at the outlier levels" (there are none)
    clean = [_row("occlusion", 0.0, e, 100, 50) for e in ("irls-gm", "irls-bw")]
    assert claims(clean, 100) == ["- Type-1 (occlusion), GM K=100: 50 clean, 50 at 0 %."]


def test_variant_tags_name_every_option_that_is_not_the_papers() -> None:
    from vmj.report.sweep import estimator_label, variant_tag

    assert variant_tag({}) == "" == variant_tag({"weighting": "pair", "init": "centred"})
    assert variant_tag({"weighting": "marker", "init": "ransac"}) == (
        "[weighting=marker,init=ransac]"
    )
    assert variant_tag({"model": "linear"}) == ""  # a missing model key is linear too
    assert variant_tag({"model": "quadratic", "weighting": "marker"}, "lls") == (
        "[model=quadratic]"  # least squares has no weights: only its model makes a variant
    )
    assert estimator_label("irls-gm[weighting=marker]") == "IRLS-GM [weighting=marker]"
    assert estimator_label("lls") == "LLS"


def test_a_report_labels_the_variants_of_its_columns(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry = tmp_path / "m.parquet", tmp_path / "q.parquet"
    assert vmj("collect", "--n", 300, "--seed", 1, "-o", mem, "-q").code == 0
    assert vmj("collect", "--n", 10, "--seed", 2, "--reference", "-o", qry, "-q").code == 0
    paths = []
    for weighting in ("pair", "marker"):
        path = tmp_path / f"r-{weighting}.parquet"
        args = ("--estimator", "lls,irls-gm", "--k", "50", "--weighting", weighting)
        assert vmj("estimate", mem, "--queries", qry, *args, "-o", path, "-q").code == 0
        paths.append(path)
    md, svg = tmp_path / "r.md", tmp_path / "r.svg"
    r = vmj("report", *paths, "--markdown", md, "--figure", svg, "-q")
    assert r.code == 0, r.err
    header = md.read_text().splitlines()[4]
    assert header == "| outliers | lls K=50 | irls-gm K=50 | irls-gm[weighting=marker] K=50 |"
    assert "IRLS-GM [weighting=marker] K=50" in svg.read_text()  # the legend


def test_every_k_has_its_own_line_style() -> None:
    from vmj.report.sweep import k_style

    assert [k_style([100, 200], k) for k in (200, 100)] == [("-", "o"), (":", "o")]  # paper's
    ks = list(range(10, 330, 10))  # 32 values of K
    assert len({k_style(ks, k) for k in ks}) == len(ks)


#: svg and pdf carry dates (pdf here; svg and png, no date to drop, run with ``-m slow``:
#: four figures a format, about 2 s)
@pytest.mark.parametrize(
    "fmt",
    [
        pytest.param("svg", marks=pytest.mark.slow),
        pytest.param("pdf", marks=pytest.mark.slow),
        "png",
    ],
)
def test_figures_are_the_same_bytes_on_rerun(tmp_path: Path, fmt: str) -> None:
    from vmj.report.servo_plot import RunCurve, plot_runs
    from vmj.report.sweep import plot_sweep

    rows = [_row("occlusion", f, e, 100, 100 + 1000 * f) for e in ("lls", "irls-gm")
            for f in (0.0, 0.2)]  # fmt: skip
    t = np.arange(5.0)
    curve = RunCurve("lls", t, 10.0 / (t + 1.0), 0.01 / (t + 1.0), status="converged")
    made = []
    for i in (1, 2):
        plot_sweep(rows, tmp_path / f"s{i}.{fmt}", "title")
        plot_runs([curve], tmp_path / f"c{i}.{fmt}", "title")
        made.append(
            ((tmp_path / f"s{i}.{fmt}").read_bytes(), (tmp_path / f"c{i}.{fmt}").read_bytes())
        )
    assert made[0] == made[1]
    sweep_bytes = made[0][0]
    assert b"<dc:date>" not in sweep_bytes and b"/CreationDate" not in sweep_bytes


def test_a_datasets_fixed_plan_options_label_its_variants(tmp_path: Path) -> None:
    write_dataset(tmp_path, seeds=(1,))
    plan = {"estimate": {"estimator": ["lls", "irls-gm"], "weighting": "marker"}}
    (tmp_path / "sweep.json").write_text(json.dumps({"plan": plan}))
    names = {r.estimator for r in load_dataset(tmp_path)}
    assert names == {"lls", "irls-gm[weighting=marker]"}

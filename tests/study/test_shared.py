"""A cell's estimate from its pair's shared neighbourhoods equals ``batch.run``'s own search."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vmj.data import io
from vmj.data.corrupt import corrupt_table
from vmj.errors import VmjError
from vmj.estimation import batch
from vmj.estimation.options import EstimateOptions
from vmj.study import shared, work
from vmj.study.build import CollectSpec, EstimateSpec, collect_spec


def _table(spec: CollectSpec, path: Path, what: str) -> io.Table:
    cols, _ = work.collect_columns(spec)
    io.write_table(path, cols, io.provenance({"step": "collect"}))
    return io.read_table(path, kind=what)


@pytest.fixture(scope="module")
def tables(tmp_path_factory: pytest.TempPathFactory) -> tuple[io.Table, io.Table, io.Table]:
    """A clean memory, the same memory 30 % mistracked, and scored queries."""
    tmp = tmp_path_factory.mktemp("shared")
    mem = _table(collect_spec({"n": 300, "seed": 1, "noise_px": 1.0}), tmp / "m.parquet",
                 "memory")  # fmt: skip
    qry = _table(collect_spec({"n": 70, "seed": 2, "noise_px": 1.0, "reference": "exact"}),
                 tmp / "q.parquet", "queries")  # fmt: skip
    cols, step = corrupt_table(mem, kind="mistracking", fraction=0.3, seed=3)
    bad = io.Table(columns=cols, provenance=io.provenance(step, [mem.provenance]), path=mem.path)
    return mem, bad, qry


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert list(a) == list(b)
    for key in a:
        assert a[key].dtype == b[key].dtype, key
        if a[key].dtype == object:
            assert a[key].tolist() == b[key].tolist(), key
        else:  # the same bytes (NaN where NaN)
            assert a[key].tobytes() == b[key].tobytes(), key


def _both(spec: EstimateSpec, mem: io.Table, bad: io.Table, qry: io.Table) -> tuple[Any, Any]:
    """(the shared road's columns, batch.run's with its own search) for the memory ``bad``."""
    found, _ = work.search(spec, mem, qry)
    nbh = shared.neighbourhoods(mem, qry, found)
    cols, seconds, step = shared.estimate_columns(spec, bad, qry, nbh)
    want, seconds_b, step_b = work.estimate_columns(spec, bad, qry, None)
    assert len(cols) == len(want) == 1
    return (cols[0], seconds, step), (want[0], seconds_b, step_b)


OPTIONS = [
    {},  # the Fig. 5 settings: lls, bw, gm x two K
    {"init": "literal", "scale": "residual", "tol": 1e-9, "max_iter": 7},
    {"weighting": "marker"},
    {"weighting": "feature", "init": "ransac", "seed": 4},
    {"backend": "numba"},
]


@pytest.mark.parametrize("extra", OPTIONS)
def test_the_shared_road_equals_batch_run(tables: Any, extra: dict[str, Any]) -> None:
    mem, bad, qry = tables
    if extra.get("backend") == "numba":
        pytest.importorskip("numba")
    opts = EstimateOptions(methods=("lls", "irls-bw", "irls-gm"), ks=(15, 40)) if not extra \
        else EstimateOptions(methods=("irls-gm", "lls"), ks=(40, 12), **extra)  # fmt: skip
    spec = EstimateSpec(opts)
    (got, seconds, step), (want, _, step_b) = _both(spec, mem, bad, qry)
    _same(got, want)
    assert step == step_b == {} and seconds > 0
    n_methods = len(opts.methods)
    assert got["corruption_type"][0] == "mistracking" and len(got["query"]) == n_methods * 2 * 70


def test_chunks_jacobians_and_unscored_queries(
    tables: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    mem, bad, qry = tables
    monkeypatch.setattr(batch, "CHUNK", 32)  # three predict calls a (estimator, K)
    unscored = io.Table(columns={k: v for k, v in qry.columns.items() if not k.startswith("J_")},
                        provenance=qry.provenance, path=qry.path)  # fmt: skip
    assert not unscored.has_reference
    spec = EstimateSpec(EstimateOptions(methods=("lls", "irls-bw"), ks=(10, 25)), True)
    for queries in (qry, unscored):
        (got, _, _), (want, _, _) = _both(spec, mem, bad, queries)
        _same(got, want)
        assert ("error" in got) is queries.has_reference and "J_0_0" in got
        assert got["query"].tolist() == list(range(70)) * 4


def test_radius_and_auto_share_the_neighbourhoods_too(tables: Any) -> None:
    mem, bad, qry = tables
    for opts in (EstimateOptions(methods=("irls-bw",), ks=(), radius=0.3),
                 EstimateOptions(methods=("lls", "irls-gm"), ks=(), k_auto=True)):  # fmt: skip
        spec = EstimateSpec(opts)
        found = work.search(spec, mem, qry)[0]
        assert shared.neighbourhoods(mem, qry, found).neighbourhoods.dq is not None
        (got, _, step), (want, _, step_b) = _both(spec, mem, bad, qry)
        _same(got, want)
        assert step == step_b


def test_a_memory_with_other_joints_searches_its_own(tables: Any) -> None:
    mem, bad, qry = tables
    spec = EstimateSpec(EstimateOptions(methods=("irls-bw",), ks=(30,)))
    nbh = shared.neighbourhoods(mem, qry, work.search(spec, mem, qry)[0])
    moved = dict(bad.columns) | {"q_0": bad.columns["q_0"] + 1e-3}  # not the pair's memory
    other = io.Table(columns=moved, provenance=bad.provenance, path=bad.path)
    (got,), _, _ = shared.estimate_columns(spec, other, qry, nbh)
    (want,), _, _ = work.estimate_columns(spec, other, qry, None)
    _same(got, want)
    (wrong,), _, _ = work.estimate_columns(spec, other, qry, nbh.neighbourhoods)
    assert not np.array_equal(got["error"], wrong["error"])  # the stale neighbours differ


def test_queries_of_another_shape_fail_as_the_command(tables: Any) -> None:
    mem, bad, qry = tables
    spec = EstimateSpec(EstimateOptions(methods=("lls",), ks=(20,)))
    nbh = shared.neighbourhoods(mem, qry, work.search(spec, mem, qry)[0])
    fewer = io.Table(columns={k: v for k, v in qry.columns.items()
                              if k != "s_15" and not k.startswith("J_")},
                     provenance=qry.provenance, path=qry.path)  # fmt: skip
    with pytest.raises(VmjError, match="the memory has M=16 features but the queries have M=15"):
        shared.estimate_columns(spec, bad, fewer, nbh)


def test_dq_is_the_clean_memory_difference(tables: Any) -> None:
    mem, bad, qry = tables
    spec = EstimateSpec(EstimateOptions(methods=("lls",), ks=(9, 17)))
    idx, valid = work.search(spec, mem, qry)[0]
    dq = shared.neighbourhoods(mem, qry, (idx, valid)).neighbourhoods.dq
    assert dq is not None and dq.shape == (70, 17, mem.q.shape[1])
    b, j = 5, 11  # one neighbour by hand
    assert np.array_equal(dq[b, j], qry.q[b] - mem.q[idx[b, j]])
    assert np.array_equal(bad.q, mem.q)  # the corruption moved no joint
    # a search narrower than the widest K is refused, not silently used
    narrow = EstimateSpec(dataclasses.replace(spec.options, ks=(9, 30)))
    with pytest.raises(VmjError, match="neighbours has 17 columns but k = 30"):
        work.estimate_columns(narrow, bad, qry, shared.neighbourhoods(mem, qry, (idx, valid))
                              .neighbourhoods)  # fmt: skip


def test_one_estimate_serves_memories_with_the_same_numbers(tables: Any) -> None:
    mem, bad, qry = tables
    spec = EstimateSpec(EstimateOptions(methods=("lls", "irls-bw"), ks=(10, 25)))
    nbh = shared.neighbourhoods(mem, qry, work.search(spec, mem, qry)[0])
    copies = []
    for kind in ("occlusion", "swap"):
        cols, step = corrupt_table(mem, kind=kind, fraction=0.0, seed=3)
        copies.append(io.Table(columns=cols, provenance=io.provenance(step, [mem.provenance]),
                               path=mem.path))  # fmt: skip
        assert np.array_equal(copies[-1].s, mem.s)  # nothing corrupted
    provs = [mem.provenance, copies[0].provenance, bad.provenance, copies[1].provenance]
    many, _, _ = shared.estimate_columns(spec, mem, qry, nbh, provs)
    assert [c["corruption_type"][0] for c in many] == ["none", "occlusion", "mistracking", "swap"]
    for table, got in zip([mem, *copies], [many[0], many[1], many[3]], strict=True):
        (want,), _, _ = work.estimate_columns(spec, table, qry, None)
        _same(got, want)
    # the provenance names the corruption only: the numbers are the memory's given
    assert np.array_equal(many[2]["error"], many[0]["error"])
    (by_batch,), _, _ = work.estimate_columns(spec, mem, qry, None, [bad.provenance])
    _same(many[2], by_batch)


def test_a_sweep_estimates_equal_memories_once(
    tmp_path: Path, schema: Any, small_plan: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from tests.study.conftest import dataset
    from vmj.study.sweep import load, sweep

    calls: list[int] = []
    real = shared.estimate_columns

    def counted(*args: Any) -> Any:
        calls.append(len(args[4]))
        return real(*args)

    monkeypatch.setattr(shared, "estimate_columns", counted)
    summary = sweep(load(small_plan, schema), tmp_path / "s")
    assert summary.computed == 8 and sorted(calls) == [1, 1, 1, 1, 2, 2]  # fraction 0: one each
    t = dataset(tmp_path / "s").to_pandas()
    zero = t[(t.memory_seed == 1) & (t.corrupt_fraction == "0.0")]
    named = ["cell", "corrupt_type", "corruption_type"]
    occ, mis = (zero[zero.corrupt_type == k].drop(columns=named).reset_index(drop=True)
                for k in ("occlusion", "mistracking"))  # fmt: skip
    assert len(occ) == 120 and occ.equals(mis)
    assert set(zero.corruption_type) == {"occlusion", "mistracking"}

"""Properties of ``vmj corrupt`` that hold for every memory, kind and marker count.

hypothesis draws the memories (rows, markers, lost markers, extra columns) and the
corruptions (type, fraction, markers, seed); the library call behind the command
(:func:`vmj.data.corrupt.corrupt_table`) must then keep its promises:

- exactly ``round(F * P)`` rows get the kind's ``outlier`` code, the others stay 0;
- every row not picked is bit-identical (``s_*``, ``visible_*``), every column other than
  ``s_*``, ``visible_*``, ``outlier`` and ``s_clean_*`` is carried over bit for bit, and
  ``s_clean_*`` holds the features from before;
- a picked row changes in exactly the markers the kind promises (the requested number,
  or all the eligible ones when the row has fewer; frame: every visible marker);
- ``again`` composes: a second corruption picks its rows among the rows still clean,
  leaves the first one's rows as they were and keeps ``s_clean_*`` from before the first;
- the same inputs and seed give the same bytes.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vmj.data import io
from vmj.data.corrupt import corrupt_table
from vmj.data.outliers import KINDS, corrupt_rows, n_picked
from vmj.errors import VmjError

memories = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**31 - 1),
        "n_rows": st.integers(1, 60),
        "n_markers": st.integers(1, 6),
        "p_lost": st.sampled_from([0.0, 0.25, 0.7, 1.0]),
    }
)
corruptions = st.fixed_dictionaries(
    {
        "kind": st.sampled_from(list(KINDS)),
        "fraction": st.floats(0.0, 1.0),
        "markers": st.integers(1, 6),
        "seed": st.integers(0, 2**32),
        "shift_px": st.sampled_from([0.5, 100.0, 1e4]),
    }
)


def _write_memory(path: Path, m: dict[str, Any]) -> None:
    """A memory with lost markers at (0, 0), the visible_* columns and extra columns."""
    rng = np.random.default_rng(m["seed"])
    P, L = m["n_rows"], m["n_markers"]
    s = rng.uniform(1.0, 640.0, (P, 2 * L))
    vis = rng.random((P, L)) >= m["p_lost"]
    s.reshape(P, L, 2)[~vis] = 0.0
    cols: dict[str, np.ndarray] = {"sample": np.arange(P, dtype=np.int64)}
    cols.update({name: rng.uniform(-1, 1, P) for name in io.q_columns(3)})
    cols.update({name: s[:, i] for i, name in enumerate(io.s_columns(2 * L))})
    cols.update({name: vis[:, i] for i, name in enumerate(io.visible_columns(L))})
    cols["extra"] = rng.normal(size=P)
    io.write_table(path, cols, {"steps": [{"step": "collect"}]})


def _write_columns(path: Path, cols: dict[str, np.ndarray], step: dict[str, Any]) -> None:
    io.write_table(
        path, cols, io.provenance(step, [io.read_table(path.parent / "m.parquet").provenance])
    )


def _call(table: io.Table, c: dict[str, Any], again: bool = False) -> Any:
    markers = min(c["markers"], table.n_features // 2)
    args = (table, c["kind"], c["fraction"], c["seed"], c["shift_px"], again, markers)
    return corrupt_table(*args)


def _swap_rows(vis: np.ndarray, candidates: np.ndarray) -> int:
    return int(np.count_nonzero(vis[candidates].sum(axis=1) >= 2))


def _check_corruption(
    before: io.Table, cols: dict[str, np.ndarray], c: dict[str, Any], candidates: np.ndarray
) -> np.ndarray:
    """The promises of one corruption of ``before``; returns the newly corrupted rows."""
    P, L = before.n_rows, before.n_features // 2
    old = np.asarray(before.columns.get("outlier", np.zeros(P, np.int8)))
    new = np.flatnonzero(cols["outlier"] != old)
    assert new.size == n_picked(c["fraction"], P)  # exactly round(F * P)
    assert np.isin(new, candidates).all() and np.all(cols["outlier"][new] == KINDS[c["kind"]].code)
    assert cols["outlier"].dtype == np.int8
    s0, v0 = before.s, before.visible
    assert v0 is not None
    s1 = np.column_stack([cols[n] for n in io.s_columns(2 * L)])
    v1 = np.column_stack([cols[n] for n in io.visible_columns(L)])
    rest = np.setdiff1d(np.arange(P), new)
    assert s1[rest].tobytes() == s0[rest].tobytes() and v1[rest].tobytes() == v0[rest].tobytes()
    for name, values in before.columns.items():
        if not name.startswith(("s_", "visible_", "outlier")):
            assert cols[name].tobytes() == values.tobytes()
    changed = np.any((s1 != s0).reshape(P, L, 2), axis=2) | (v1 != v0)
    n_vis = v0[new].sum(axis=1)
    eligible = np.where(n_vis > 0, n_vis, L)
    markers = min(c["markers"], L)
    if c["kind"] in ("frame", "impulsive"):
        want = eligible
    elif c["kind"] == "occlusion":  # occluding a marker already lost changes nothing
        want = np.where(n_vis > 0, np.minimum(markers, n_vis), 0)
    elif c["kind"] == "swap":
        want = np.minimum(markers, n_vis)
        assert np.all(n_vis >= 2)
    else:
        want = np.minimum(markers, eligible)
    np.testing.assert_array_equal(changed[new].sum(axis=1), want)
    if c["kind"] != "occlusion":
        assert v1.tobytes() == v0.tobytes()
    return new


@settings(max_examples=80, deadline=None, database=None)
@given(m=memories, c=corruptions)
def test_one_corruption_keeps_every_promise(m: dict[str, Any], c: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.parquet"
        _write_memory(path, m)
        table = io.read_table(path)
        assert table.visible is not None
        P = table.n_rows
        n = n_picked(c["fraction"], P)
        if c["kind"] == "swap" and n > _swap_rows(table.visible, np.arange(P)):
            with pytest.raises(VmjError, match=f"cannot corrupt {n} rows by swap"):
                _call(table, c)
            return
        cols, step = _call(table, c)
        _check_corruption(table, cols, c, np.arange(P))
        clean = np.column_stack([cols[n] for n in io.clean_columns(table.n_features)])
        assert clean.tobytes() == table.s.tobytes()
        assert step["rows_corrupted"] == n
        again, _ = _call(table, c)  # the same inputs and seed: the same bytes
        assert all(again[k].tobytes() == v.tobytes() for k, v in cols.items())


@settings(max_examples=60, deadline=None, database=None)
@given(m=memories, c1=corruptions, c2=corruptions)
def test_again_composes(m: dict[str, Any], c1: dict[str, Any], c2: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path, once = Path(tmp) / "m.parquet", Path(tmp) / "once.parquet"
        _write_memory(path, m)
        table = io.read_table(path)
        P, vis = table.n_rows, table.visible
        assert vis is not None
        if c1["kind"] == "swap" and n_picked(c1["fraction"], P) > _swap_rows(vis, np.arange(P)):
            return  # one corruption's refusal is the other test's
        cols, step = _call(table, c1)
        _write_columns(once, cols, step)
        first = io.read_table(once)
        with pytest.raises(VmjError, match="already corrupted"):
            _call(first, c2)
        clean_rows = np.flatnonzero(first.columns["outlier"] == 0)
        n = n_picked(c2["fraction"], P)
        assert first.visible is not None
        if n > clean_rows.size or (
            c2["kind"] == "swap" and n > _swap_rows(first.visible, clean_rows)
        ):
            with pytest.raises(VmjError, match=f"cannot corrupt {n} rows"):
                _call(first, c2, again=True)
            return
        cols2, _ = _call(first, c2, again=True)
        new = _check_corruption(first, cols2, c2, clean_rows)
        old = np.flatnonzero(first.columns["outlier"] != 0)
        assert not np.isin(new, old).any()
        np.testing.assert_array_equal(cols2["outlier"][old], first.columns["outlier"][old])
        clean = np.column_stack([cols2[n] for n in io.clean_columns(table.n_features)])
        assert clean.tobytes() == table.s.tobytes()  # from before the first corruption
        untouched = np.setdiff1d(np.arange(P), np.concatenate([old, new]))
        s2 = np.column_stack([cols2[n] for n in io.s_columns(table.n_features)])
        assert s2[untouched].tobytes() == table.s[untouched].tobytes()


@settings(max_examples=80, deadline=None, database=None)
@given(m=memories, c=corruptions, share=st.floats(0.0, 1.0))
def test_the_kernel_changes_only_the_marked_markers_of_its_rows(
    m: dict[str, Any], c: dict[str, Any], share: float
) -> None:
    rng = np.random.default_rng(m["seed"])
    P, L = m["n_rows"], m["n_markers"]
    s = rng.uniform(1.0, 640.0, (P, 2 * L))
    vis = rng.random((P, L)) >= m["p_lost"]
    s.reshape(P, L, 2)[~vis] = 0.0
    rows = rng.permutation(P)[: int(share * P)]
    markers = min(c["markers"], L)
    out = corrupt_rows(s, vis, rows, KINDS[c["kind"]], rng, c["shift_px"], markers)
    assert out.marker_mask.shape == (rows.size, L) and out.markers.shape == (rows.size,)
    changed = np.any((out.s != s).reshape(P, L, 2), axis=2) | (out.visible != vis)
    expected = np.zeros((P, L), bool)
    expected[rows] = out.marker_mask
    if c["kind"] == "occlusion":
        expected &= vis  # a lost marker occluded again stays as it was
    np.testing.assert_array_equal(changed, expected)
    ok = out.markers >= 0
    assert out.marker_mask[np.flatnonzero(ok), out.markers[ok]].all()
    assert not out.marker_mask[~ok].any()
    n_vis = vis[rows].sum(axis=1)
    if c["kind"] == "swap":
        eligible = np.where(n_vis >= 2, n_vis, 0)
    else:
        eligible = np.where(n_vis > 0, n_vis, L)
    whole = c["kind"] in ("frame", "impulsive")
    want = eligible if whole else np.minimum(markers, eligible)
    np.testing.assert_array_equal(out.marker_mask.sum(axis=1), want)

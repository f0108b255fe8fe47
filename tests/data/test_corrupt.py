"""`vmj corrupt`: exact count, the markers of each row, the shift, untouched values identical."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.conftest import RunVmj
from vmj.data import io
from vmj.data.corrupt import corrupt_table
from vmj.data.outliers import (
    CORRUPT_CONSTRAINTS,
    FRAME,
    KINDS,
    MISTRACKING,
    OCCLUSION,
    SWAP,
    OutlierKind,
    candidate_rows,
    corrupt_fraction,
    corrupt_rows,
    n_picked,
    visible_from_features,
)
from vmj.errors import ParameterError, VmjError


@pytest.fixture(scope="module")
def memory(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from vmj.cli import main

    path = tmp_path_factory.mktemp("mem") / "memory.parquet"
    args = ["collect", "--n", "1001", "--seed", "1", "--noise-px", "0.3", "-o", str(path), "-q"]
    assert main(args) == 0
    return path


@pytest.mark.parametrize(("kind", "code"), [("occlusion", 1), ("mistracking", 2)])
@pytest.mark.parametrize("fraction", [0.0, 0.05, 0.3, 0.5])
def test_invariants(
    tmp_path: Path, vmj: RunVmj, memory: Path, kind: str, code: int, fraction: float
) -> None:
    out = tmp_path / "c.parquet"
    r = vmj("corrupt", memory, "-o", out, "--type", kind, "--fraction", fraction, "--seed", 7)
    assert r.code == 0, r.err
    before, after = io.read_table(memory), io.read_table(out)
    P = before.n_rows
    picked = np.flatnonzero(after.columns["outlier"] != 0)
    assert picked.size == int(np.floor(fraction * P + 0.5))  # exactly round(F * P)
    assert set(np.unique(after.columns["outlier"][picked])) <= {code}
    assert after.columns["outlier"].dtype == np.int8
    np.testing.assert_array_equal(after.matrix(after.indexed("s_clean")), before.s)
    # every column other than s_*, visible_* is unchanged, bit for bit
    for name, values in before.columns.items():
        if not (name.startswith("s_") or name.startswith("visible_")):
            np.testing.assert_array_equal(after.columns[name], values)
    ds = (after.s - before.s).reshape(P, -1, 2)
    changed = np.any(ds != 0, axis=2)  # (P, L): which markers moved
    clean_rows = np.setdiff1d(np.arange(P), picked)
    assert not changed[clean_rows].any()
    assert after.visible is not None and before.visible is not None
    np.testing.assert_array_equal(after.visible[clean_rows], before.visible[clean_rows])
    assert np.all(changed[picked].sum(axis=1) == 1)  # one marker per picked row
    marker = np.argmax(changed[picked], axis=1)
    if kind == "occlusion":
        uv = after.s.reshape(P, -1, 2)[picked, marker]
        np.testing.assert_array_equal(uv, 0.0)
        assert not after.visible[picked, marker].any()
    else:
        shift = np.linalg.norm(ds[picked, marker], axis=1)
        np.testing.assert_allclose(shift, 100.0, rtol=1e-12)
        np.testing.assert_array_equal(after.visible, before.visible)
    prov = after.provenance["steps"]
    assert [p["step"] for p in prov] == ["collect", "corrupt"]
    assert prov[-1]["inputs"]["input"]["hash"] == io.file_hash(memory)


def test_directions_and_markers_are_uniform() -> None:
    rng = np.random.default_rng(0)
    P, L = 40000, 8
    s = rng.uniform(100, 500, size=(P, 2 * L))
    vis = np.ones((P, L), bool)
    c = corrupt_fraction(s, vis, 0.5, MISTRACKING, rng)
    d = (c.s - s)[c.rows].reshape(-1, L, 2)[np.arange(c.rows.size), c.markers]
    angle = np.arctan2(d[:, 1], d[:, 0])
    hist = np.histogram(angle, bins=8, range=(-np.pi, np.pi))[0] / c.rows.size
    np.testing.assert_allclose(hist, 1 / 8, atol=0.01)
    np.testing.assert_allclose(np.bincount(c.markers, minlength=L) / c.rows.size, 1 / L, atol=0.01)


def test_visible_from_features_reads_the_lost_marker_convention() -> None:
    s = np.array([[0.0, 0.0, 0.0, 5.0, 3.0, 0.0], [1.0, 2.0, 0.0, 0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(
        visible_from_features(s), [[False, True, True], [True, False, False]]
    )
    np.testing.assert_array_equal(visible_from_features(s[1]), [True, False, False])
    rng = np.random.default_rng(4)
    s = rng.uniform(10, 600, (200, 16))
    c = corrupt_rows(s, np.ones((200, 8), bool), np.arange(200), OCCLUSION, rng)
    np.testing.assert_array_equal(visible_from_features(c.s), c.visible)


def test_occlusion_picks_a_visible_marker() -> None:
    rng = np.random.default_rng(1)
    s = np.full((1000, 6), 50.0)
    vis = np.zeros((1000, 3), bool)
    vis[:, 1] = True  # only marker 1 is visible
    s[:, [0, 1, 4, 5]] = 0.0
    c = corrupt_fraction(s, vis, 0.5, OCCLUSION, rng)
    assert np.all(c.markers == 1)
    assert not c.visible[c.rows].any()


def test_rounding_is_half_up() -> None:
    assert n_picked(0.05, 1001) == 50  # 50.05
    assert n_picked(0.5, 3) == 2  # 1.5 -> 2, not banker's 2 (and 2.5 -> 3)
    assert n_picked(0.5, 5) == 3


def test_same_seed_same_output(tmp_path: Path, vmj: RunVmj, memory: Path) -> None:
    a = tmp_path / "a.parquet"
    args = ("corrupt", memory, "-o", a, "--type", "mistracking", "--fraction", 0.2, "--seed", 3)
    assert vmj(*args).code == 0
    first = a.read_bytes()
    assert vmj(*args).code == 0
    assert a.read_bytes() == first


def test_corrupting_twice(tmp_path: Path, vmj: RunVmj, memory: Path) -> None:
    once, twice = tmp_path / "once.parquet", tmp_path / "twice.parquet"
    assert vmj("corrupt", memory, "-o", once, "--type", "occlusion", "--fraction", 0.3).code == 0
    r = vmj("corrupt", once, "-o", twice, "--type", "mistracking", "--fraction", 0.3)
    assert r.code == 2 and "--again must be True" in r.err and "already corrupted" in r.err
    assert not twice.exists()
    r = vmj("corrupt", once, "-o", twice, "--type", "mistracking", "--fraction", 0.3, "--again")
    assert r.code == 0, r.err
    t1, t2 = io.read_table(once), io.read_table(twice)
    o1, o2 = t1.columns["outlier"], t2.columns["outlier"]
    assert np.sum(o2 == 1) == np.sum(o1 == 1) == 300 and np.sum(o2 == 2) == 300
    np.testing.assert_array_equal(t2.matrix(t2.indexed("s_clean")), io.read_table(memory).s)
    x = tmp_path / "x.parquet"
    r = vmj("corrupt", twice, "-o", x, "--type", "occlusion", "--fraction", 0.45, "--again")
    assert r.code == 2 and "cannot corrupt 450 rows: only 401 of 1001 rows are still clean" in r.err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ("--type", "occlusion", "--fraction", 1.01),
            "--fraction must be a finite number in [0, 1], got 1.01",
        ),
        (("--type", "occlusion", "--fraction", -0.1), "got -0.1"),
        (
            ("--type", "glare", "--fraction", 0.1),
            "'glare' is not one of 'occlusion', 'mistracking', 'frame', 'swap'",
        ),
        (("--type", "mistracking", "--fraction", 0.1, "--shift-px", 0), "--shift-px must be"),
        (
            ("--type", "occlusion", "--fraction", 0.1, "--seed", -2),
            "--seed must be an integer >= 0",
        ),
        (
            ("--type", "swap", "--fraction", 0.1, "--markers", 0),
            "--markers must be an integer >= 1",
        ),
        (
            ("--type", "occlusion", "--fraction", 0.1, "--markers", 9),
            "--markers must be at most 8, the markers of",
        ),
    ],
)
def test_bad_parameters(
    tmp_path: Path, vmj: RunVmj, memory: Path, args: tuple[object, ...], message: str
) -> None:
    out = tmp_path / "c.parquet"
    r = vmj("corrupt", memory, "-o", out, *args)
    assert r.code == 2 and message in r.err and len(r.err.strip().splitlines()) == 1
    assert not out.exists()


def test_foreign_and_missing_inputs(tmp_path: Path, vmj: RunVmj) -> None:
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"PAR1 but not really")
    out = tmp_path / "c.parquet"
    bad = ((junk, "not a readable Parquet"), (tmp_path / "none.parquet", "no such file"))
    for path, message in bad:
        r = vmj("corrupt", path, "-o", out, "--type", "occlusion", "--fraction", 0.1)
        assert r.code == 2 and message in r.err and "Traceback" not in r.err
    nan = tmp_path / "nan.parquet"
    cols = {"q_0": np.zeros(3), "s_0": np.array([1.0, np.nan, 2.0]), "s_1": np.zeros(3)}
    io.write_table(nan, cols, {})
    r = vmj("corrupt", nan, "-o", out, "--type", "occlusion", "--fraction", 0.1)
    assert r.code == 2 and "NaN" in r.err
    assert not out.exists()


@pytest.mark.parametrize(
    ("kwargs", "param", "message"),
    [
        (
            {"kind": "glare"},
            "kind",
            "kind must be one of occlusion, mistracking, frame, swap, impulsive, got 'glare'",
        ),
        ({"fraction": 1.5}, "fraction", "fraction must be a finite number in [0, 1], got 1.5"),
        ({"fraction": float("nan")}, "fraction", "got nan"),
        ({"seed": -1}, "seed", "seed must be an integer >= 0, got -1"),
        ({"seed": 1.5}, "seed", "seed must be an integer >= 0, got 1.5"),
        ({"shift_px": 0.0}, "shift_px", "shift_px must be a finite number > 0, got 0.0"),
        ({"shift_px": float("inf")}, "shift_px", "got inf"),
        ({"again": 1}, "again", "again must be True or False, got 1"),
        ({"markers": 0}, "markers", "markers must be an integer >= 1, got 0"),
        ({"markers": 2.0}, "markers", "markers must be an integer >= 1, got 2.0"),
        ({"markers": True}, "markers", "got True"),
        ({"markers": 9}, "markers", "markers must be at most 8, the markers of"),
    ],
)
def test_the_library_call_has_the_same_rules(
    memory: Path, kwargs: dict[str, Any], param: str, message: str
) -> None:
    args: dict[str, Any] = {"kind": "occlusion", "fraction": 0.1, "seed": 0, **kwargs}
    with pytest.raises(ParameterError) as info:
        corrupt_table(io.read_table(memory), **args)
    assert info.value.param == param and message in str(info.value)


def test_the_rules_table_names_the_parameters_of_the_file() -> None:
    assert list(CORRUPT_CONSTRAINTS) == ["kind", "fraction", "seed", "shift_px", "markers", "again"]
    # the codes stored in files: unchanged, whatever else changes
    assert {name: k.code for name, k in KINDS.items()} == {
        "occlusion": 1,
        "mistracking": 2,
        "frame": 3,
        "swap": 4,
        "impulsive": 5,
    }
    for kind in KINDS:  # every kind the kernels know is a type the table admits
        assert any(c is not None and c.is_satisfied_by(kind) for c in CORRUPT_CONSTRAINTS["kind"])


def test_corrupt_table_columns_and_step(memory: Path) -> None:
    table = io.read_table(memory)
    cols, step = corrupt_table(table, "mistracking", 0.25, 4, shift_px=30.0)
    names = [*table.columns, "outlier", *io.clean_columns(16)]
    assert list(cols) == names  # the input's columns in their order, then the new ones
    assert step == {
        "step": "corrupt",
        "type": "mistracking",
        "fraction": 0.25,
        "rows_corrupted": 250,
        "shift_px": 30.0,
        "seed": 4,
        "again": False,
        "inputs": {"input": {"path": str(memory), "hash": io.file_hash(memory)}},
    }
    occluded, occlusion_step = corrupt_table(table, "occlusion", 0.1, 4)
    assert occlusion_step["shift_px"] is None  # no shift for Type-1 outliers
    assert np.sum(occluded["outlier"] == OCCLUSION.code) == 100
    assert np.sum(cols["outlier"] == MISTRACKING.code) == 250


def test_kernels_refuse_impossible_requests() -> None:
    rng = np.random.default_rng(0)
    s, vis = np.zeros((4, 6)), np.ones((4, 3), bool)
    with pytest.raises(VmjError, match="5 features do not make 3 markers"):
        corrupt_rows(s[:, :5], vis, np.array([0]), OCCLUSION, rng)
    with pytest.raises(VmjError, match="unknown outlier kind 7"):
        corrupt_rows(s, vis, np.array([0]), 7, rng)  # type: ignore[arg-type]
    with pytest.raises(VmjError, match="unknown outlier kind 'occlusion'"):
        corrupt_rows(s, vis, np.array([0]), "occlusion", rng)  # type: ignore[arg-type]
    with pytest.raises(VmjError, match="cannot pick 2 rows from 1 candidates"):
        corrupt_fraction(s, vis, 0.5, OCCLUSION, rng, candidates=np.array([3]))
    with pytest.raises(VmjError, match="cannot corrupt 4 markers a row: the features make 3"):
        corrupt_rows(s, vis, np.array([0]), OCCLUSION, rng, markers=4)
    with pytest.raises(VmjError, match="rows must be distinct"):
        corrupt_rows(s, vis, np.array([1, 1]), MISTRACKING, rng)
    with pytest.raises(VmjError, match="rows must be indices of the 4 rows"):
        corrupt_rows(s, vis, np.array([4]), SWAP, rng)
    with pytest.raises(VmjError, match="markers must be an integer >= 1, got 0"):
        corrupt_rows(s, vis, np.array([0]), FRAME, rng, markers=0)
    one = np.zeros((4, 3), bool)
    one[:, 0] = True
    with pytest.raises(VmjError, match="from 0 candidates with two visible markers"):
        corrupt_fraction(s, one, 0.5, SWAP, rng)


# ------------------------------------------------------------------ markers, frame, swap


def _features(rng: np.random.Generator, P: int, L: int, p_lost: float) -> tuple[Any, Any]:
    """Random features with markers lost at random (their (u, v) at 0, the convention)."""
    s = rng.uniform(10.0, 600.0, (P, 2 * L))
    vis = rng.random((P, L)) >= p_lost
    s.reshape(P, L, 2)[~vis] = 0.0
    return s, vis


def _old_corrupt_rows(
    s: Any, visible: Any, rows: Any, kind: OutlierKind, rng: np.random.Generator, shift_px: float
) -> tuple[Any, Any, Any]:
    """The one-marker kernel as it was before ``markers``, frame and swap existed."""
    s, visible = s.copy(), visible.copy()
    u = rng.random(rows.size)
    vis_rows = visible[rows]
    counts = vis_rows.sum(axis=1)
    eligible = np.where(counts[:, None] > 0, vis_rows, True)
    k = np.floor(u * eligible.sum(axis=1)).astype(np.int64)
    markers = np.argmax(np.cumsum(eligible, axis=1) > k[:, None], axis=1)
    if kind == OCCLUSION:
        s[rows, 2 * markers] = 0.0
        s[rows, 2 * markers + 1] = 0.0
        visible[rows, markers] = False
    else:
        angle = rng.uniform(0.0, 2 * np.pi, rows.size)
        s[rows, 2 * markers] += shift_px * np.cos(angle)
        s[rows, 2 * markers + 1] += shift_px * np.sin(angle)
    return s, visible, markers


@pytest.mark.parametrize("kind", [OCCLUSION, MISTRACKING])
def test_one_marker_draws_exactly_what_it_always_did(kind: OutlierKind) -> None:
    s, vis = _features(np.random.default_rng(2), 3000, 8, 0.6)  # some rows see nothing
    assert (vis.sum(axis=1) == 0).any()
    rows = np.random.default_rng(3).permutation(3000)[:2000]
    old = _old_corrupt_rows(s, vis, rows, kind, np.random.default_rng(5), 37.0)
    rng = np.random.default_rng(5)
    new = corrupt_rows(s, vis, rows, kind, rng, 37.0)
    assert new.s.tobytes() == old[0].tobytes() and new.visible.tobytes() == old[1].tobytes()
    np.testing.assert_array_equal(new.markers, old[2])
    after = np.random.default_rng(5)
    _old_corrupt_rows(s, vis, rows, kind, after, 37.0)
    assert rng.random() == after.random()  # the stream goes on from the same place


@pytest.mark.parametrize("n", [2, 3, 8])
def test_n_markers_are_distinct_uniform_draws(n: int) -> None:
    rng = np.random.default_rng(7)
    P, L = 20000, 8
    s = rng.uniform(100, 500, (P, 2 * L))
    vis = np.ones((P, L), bool)
    c = corrupt_fraction(s, vis, 0.5, MISTRACKING, rng, shift_px=40.0, markers=n)
    d = (c.s - s)[c.rows].reshape(-1, L, 2)
    moved = np.linalg.norm(d, axis=2)
    np.testing.assert_array_equal(moved > 0, c.marker_mask)
    assert np.all(c.marker_mask.sum(axis=1) == n)  # n distinct markers in every row
    np.testing.assert_allclose(moved[c.marker_mask], 40.0, rtol=1e-12)
    assert c.marker_mask[np.arange(c.rows.size), c.markers].all()  # markers: the first drawn
    np.testing.assert_allclose(c.marker_mask.mean(axis=0), n / L, atol=0.015)
    if n < L:  # the first draw is uniform too
        np.testing.assert_allclose(
            np.bincount(c.markers, minlength=L) / c.rows.size, 1 / L, atol=0.01
        )
    # each marker its own direction: the angles of two moved markers of a row are independent
    two = np.argsort(~c.marker_mask, axis=1, kind="stable")[:, :2]
    a = np.arctan2(d[..., 1], d[..., 0])[np.arange(c.rows.size)[:, None], two]
    assert abs(np.corrcoef(np.cos(a[:, 0]), np.cos(a[:, 1]))[0, 1]) < 0.03


def test_a_row_with_fewer_visible_markers_than_asked_has_all_of_them_corrupted() -> None:
    rng = np.random.default_rng(8)
    s, vis = _features(rng, 600, 6, 0.0)
    vis[:200, 1:] = False  # one visible marker
    vis[200:400] = False  # none: every marker is eligible (a picked row changes)
    s.reshape(600, 6, 2)[~vis] = 0.0
    c = corrupt_rows(s, vis, np.arange(600), OCCLUSION, rng, markers=3)
    np.testing.assert_array_equal(c.marker_mask[:200], vis[:200])
    assert not c.visible[:200].any()
    assert np.all(c.marker_mask[200:].sum(axis=1) == 3)
    m = corrupt_rows(s, vis, np.arange(600), MISTRACKING, rng, markers=3)
    assert np.all(m.marker_mask[:200].sum(axis=1) == 1) and np.all(m.marker_mask[200:].sum(1) == 3)
    np.testing.assert_array_equal(m.visible, vis)


def test_frame_moves_every_visible_marker_of_the_row_by_one_shift() -> None:
    rng = np.random.default_rng(9)
    P, L = 20000, 8
    s, vis = _features(rng, P, L, 0.2)
    c = corrupt_fraction(s, vis, 0.7, FRAME, rng, shift_px=25.0, markers=3)  # markers: no effect
    assert c.rows.size == 14000 and c.kind == FRAME
    seen = vis[c.rows]
    has_any = seen.any(axis=1)
    np.testing.assert_array_equal(c.marker_mask[has_any], seen[has_any])
    assert c.marker_mask[~has_any].all()  # nothing visible: every marker moves
    d = (c.s - s)[c.rows].reshape(-1, L, 2)
    np.testing.assert_array_equal(d[~c.marker_mask], 0.0)  # the others are untouched
    first = d[np.arange(c.rows.size), c.markers]
    np.testing.assert_allclose(np.linalg.norm(first, axis=1), 25.0, rtol=1e-12)
    for i in range(L):  # one common shift: every moved marker moved by the same vector
        on = c.marker_mask[:, i]
        np.testing.assert_allclose(d[on, i], first[on], rtol=0, atol=1e-9)
    angle = np.arctan2(first[:, 1], first[:, 0])
    hist = np.histogram(angle, bins=8, range=(-np.pi, np.pi))[0] / c.rows.size
    np.testing.assert_allclose(hist, 1 / 8, atol=0.01)
    np.testing.assert_array_equal(c.visible, vis)


def _nearest_other_loop(uv: Any, vis: Any, a: int) -> Any:
    """The (u, v) of the visible marker nearest to marker ``a``, other than ``a``."""
    best, best_d = -1, np.inf
    for b in range(vis.size):
        if b != a and vis[b]:
            dist = float(np.hypot(*(uv[b] - uv[a])))
            if dist < best_d:
                best, best_d = b, dist
    return uv[best]


@pytest.mark.parametrize("n", [1, 2, 5])
def test_swap_takes_the_nearest_other_visible_marker(n: int) -> None:
    rng = np.random.default_rng(10)
    P, L = 3000, 5
    s, vis = _features(rng, P, L, 0.35)
    swappable = vis.sum(axis=1) >= 2
    np.testing.assert_array_equal(candidate_rows(vis, SWAP), np.flatnonzero(swappable))
    c = corrupt_fraction(s, vis, 0.5, SWAP, rng, markers=n)
    assert c.rows.size == 1500 and swappable[c.rows].all()  # only rows a swap can change
    np.testing.assert_array_equal(c.visible, vis)
    before = s.reshape(P, L, 2)
    after = c.s.reshape(P, L, 2)
    for i, r in enumerate(c.rows):
        picked = np.flatnonzero(c.marker_mask[i])
        assert picked.size == min(n, int(vis[r].sum())) and vis[r, picked].all()
        for a in range(L):
            want = _nearest_other_loop(before[r], vis[r], a) if a in picked else before[r, a]
            np.testing.assert_array_equal(after[r, a], want)
    untouched = np.setdiff1d(np.arange(P), c.rows)
    assert c.s[untouched].tobytes() == s[untouched].tobytes()


def test_swap_leaves_a_row_without_a_second_visible_marker_alone() -> None:
    s = np.array([[5.0, 6.0, 0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 9.0, 9.0, 2.0, 2.0]])
    vis = visible_from_features(s)
    c = corrupt_rows(s, vis, np.array([0, 1]), SWAP, np.random.default_rng(0), markers=3)
    np.testing.assert_array_equal(c.markers[0], -1)
    assert not c.marker_mask[0].any() and c.marker_mask[1].all()
    np.testing.assert_array_equal(c.s[0], s[0])
    # all three swap at once, each to its nearest neighbour of the frame as it was seen
    np.testing.assert_array_equal(c.s[1], [2.0, 2.0, 2.0, 2.0, 1.0, 1.0])


@pytest.mark.parametrize(("kind", "code"), [("frame", 3), ("swap", 4)])
@pytest.mark.parametrize("markers", [1, 3])
def test_new_kinds_keep_the_invariants(
    tmp_path: Path, vmj: RunVmj, memory: Path, kind: str, code: int, markers: int
) -> None:
    out = tmp_path / "c.parquet"
    r = vmj("corrupt", memory, "-o", out, "--type", kind, "--fraction", 0.4, "--seed", 2,
            "--markers", markers, "--shift-px", 60)  # fmt: skip
    assert r.code == 0, r.err
    before, after = io.read_table(memory), io.read_table(out)
    P = before.n_rows
    picked = np.flatnonzero(after.columns["outlier"] != 0)
    assert picked.size == n_picked(0.4, P) == 400
    assert set(after.columns["outlier"][picked]) == {code}
    np.testing.assert_array_equal(after.matrix(after.indexed("s_clean")), before.s)
    for name, values in before.columns.items():
        if not name.startswith("s_"):  # visible_* too: neither kind changes visibility
            np.testing.assert_array_equal(after.columns[name], values)
    clean = np.setdiff1d(np.arange(P), picked)
    assert after.s[clean].tobytes() == before.s[clean].tobytes()
    changed = np.any((after.s - before.s).reshape(P, -1, 2) != 0, axis=2)
    assert changed[picked].any(axis=1).all()  # every picked row really changed
    want = 8 if kind == "frame" else markers  # every marker is visible in this memory
    assert np.all(changed[picked].sum(axis=1) == want)
    step = after.provenance["steps"][-1]
    assert step["markers"] == (None if kind == "frame" else markers)
    assert step["shift_px"] == (60.0 if kind == "frame" else None)


def test_the_whole_memory_can_be_corrupted(tmp_path: Path, vmj: RunVmj, memory: Path) -> None:
    for kind in KINDS:
        out = tmp_path / f"{kind}.parquet"
        r = vmj("corrupt", memory, "-o", out, "--type", kind, "--fraction", 1.0)
        assert r.code == 0, r.err
        assert np.all(io.read_table(out).columns["outlier"] == KINDS[kind].code)


def test_the_step_records_markers_only_when_they_mean_something(memory: Path) -> None:
    table = io.read_table(memory)
    _, one = corrupt_table(table, "occlusion", 0.1, 1)
    assert "markers" not in one  # as every file written before --markers existed
    _, two = corrupt_table(table, "occlusion", 0.1, 1, markers=2)
    assert two["markers"] == 2 and two["shift_px"] is None
    _, frame = corrupt_table(table, "frame", 0.1, 1, shift_px=12.0, markers=2)
    assert frame["markers"] is None and frame["shift_px"] == 12.0
    _, swap = corrupt_table(table, "swap", 0.1, 1)
    assert swap["markers"] == 1 and swap["shift_px"] is None
    cols, _ = corrupt_table(table, "frame", 0.1, 1, markers=2)
    same, _ = corrupt_table(table, "frame", 0.1, 1, markers=5)
    np.testing.assert_array_equal(cols["outlier"], same["outlier"])  # markers: no effect
    for name in io.s_columns(16):
        assert cols[name].tobytes() == same[name].tobytes()


def test_a_swap_needs_rows_with_two_visible_markers(tmp_path: Path) -> None:
    path = tmp_path / "m.parquet"
    s = np.random.default_rng(0).uniform(10, 600, (10, 6))
    s[:7, 2:] = 0.0  # rows 0..6 see one marker
    vis = visible_from_features(s)
    cols: dict[str, np.ndarray] = {"q_0": np.zeros(10), **{f"s_{i}": s[:, i] for i in range(6)}}
    cols.update({name: vis[:, i] for i, name in enumerate(io.visible_columns(3))})
    io.write_table(path, cols, {})
    table = io.read_table(path)
    with pytest.raises(VmjError, match="cannot corrupt 4 rows by swap: only 3 of 10 rows"):
        corrupt_table(table, "swap", 0.4, 0)
    out, _ = corrupt_table(table, "swap", 0.3, 0)
    np.testing.assert_array_equal(np.flatnonzero(out["outlier"]), [7, 8, 9])

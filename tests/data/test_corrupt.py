"""`vmj corrupt`: exact count, one marker per row, the shift, untouched values identical."""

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
    KINDS,
    MISTRACKING,
    OCCLUSION,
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
            ("--type", "occlusion", "--fraction", 1.0),
            "--fraction must be a finite number in [0, 1)",
        ),
        (("--type", "occlusion", "--fraction", -0.1), "got -0.1"),
        (
            ("--type", "glare", "--fraction", 0.1),
            "'glare' is not one of 'occlusion', 'mistracking'",
        ),
        (("--type", "mistracking", "--fraction", 0.1, "--shift-px", 0), "--shift-px must be"),
        (
            ("--type", "occlusion", "--fraction", 0.1, "--seed", -2),
            "--seed must be an integer >= 0",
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
        ({"kind": "glare"}, "type", "type must be one of occlusion, mistracking, got 'glare'"),
        ({"fraction": 1.0}, "fraction", "fraction must be a finite number in [0, 1), got 1.0"),
        ({"fraction": float("nan")}, "fraction", "got nan"),
        ({"seed": -1}, "seed", "seed must be an integer >= 0, got -1"),
        ({"seed": 1.5}, "seed", "seed must be an integer >= 0, got 1.5"),
        ({"shift_px": 0.0}, "shift_px", "shift_px must be a finite number > 0, got 0.0"),
        ({"shift_px": float("inf")}, "shift_px", "got inf"),
        ({"again": 1}, "again", "again must be True or False, got 1"),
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
    assert list(CORRUPT_CONSTRAINTS) == ["type", "fraction", "seed", "shift_px", "again"]
    for kind in KINDS:  # every kind the kernels know is a type the table admits
        assert any(c is not None and c.is_satisfied_by(kind) for c in CORRUPT_CONSTRAINTS["type"])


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
    assert np.sum(occluded["outlier"] == OCCLUSION) == 100
    assert np.sum(cols["outlier"] == MISTRACKING) == 250


def test_kernels_refuse_impossible_requests() -> None:
    rng = np.random.default_rng(0)
    s, vis = np.zeros((4, 6)), np.ones((4, 3), bool)
    with pytest.raises(VmjError, match="5 features do not make 3 markers"):
        corrupt_rows(s[:, :5], vis, np.array([0]), OCCLUSION, rng)
    with pytest.raises(VmjError, match="unknown outlier kind 7"):
        corrupt_rows(s, vis, np.array([0]), 7, rng)
    with pytest.raises(VmjError, match="cannot pick 2 rows from 1 candidates"):
        corrupt_fraction(s, vis, 0.5, OCCLUSION, rng, candidates=np.array([3]))

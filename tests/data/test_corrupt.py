"""`vmj corrupt`: exact count, one marker per row, the shift, untouched values identical."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vmj.data import io
from vmj.data.outliers import MISTRACKING, OCCLUSION, corrupt_fraction, n_picked


@pytest.fixture(scope="module")
def memory(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from vmj.cli import main

    path = tmp_path_factory.mktemp("mem") / "memory.parquet"
    assert main(["collect", "--n", "1001", "--seed", "1", "--noise-px", "0.3", "-o", str(path), "-q"]) == 0
    return path


@pytest.mark.parametrize(("kind", "code"), [("occlusion", 1), ("mistracking", 2)])
@pytest.mark.parametrize("fraction", [0.0, 0.05, 0.3, 0.5])
def test_invariants(tmp_path: Path, vmj, memory: Path, kind: str, code: int, fraction: float) -> None:  # type: ignore[no-untyped-def]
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


def test_same_seed_same_output(tmp_path: Path, vmj, memory: Path) -> None:  # type: ignore[no-untyped-def]
    a = tmp_path / "a.parquet"
    args = ("corrupt", memory, "-o", a, "--type", "mistracking", "--fraction", 0.2, "--seed", 3)
    assert vmj(*args).code == 0
    first = a.read_bytes()
    assert vmj(*args).code == 0
    assert a.read_bytes() == first


def test_corrupting_twice(tmp_path: Path, vmj, memory: Path) -> None:  # type: ignore[no-untyped-def]
    once, twice = tmp_path / "once.parquet", tmp_path / "twice.parquet"
    assert vmj("corrupt", memory, "-o", once, "--type", "occlusion", "--fraction", 0.3).code == 0
    r = vmj("corrupt", once, "-o", twice, "--type", "mistracking", "--fraction", 0.3)
    assert r.code == 2 and "already corrupted" in r.err and not twice.exists()
    r = vmj("corrupt", once, "-o", twice, "--type", "mistracking", "--fraction", 0.3, "--again")
    assert r.code == 0, r.err
    t1, t2 = io.read_table(once), io.read_table(twice)
    o1, o2 = t1.columns["outlier"], t2.columns["outlier"]
    assert np.sum(o2 == 1) == np.sum(o1 == 1) == 300 and np.sum(o2 == 2) == 300
    np.testing.assert_array_equal(t2.matrix(t2.indexed("s_clean")), io.read_table(memory).s)
    r = vmj("corrupt", twice, "-o", tmp_path / "x.parquet", "--type", "occlusion", "--fraction", 0.45, "--again")
    assert r.code == 2 and "still clean" in r.err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--type", "occlusion", "--fraction", 1.0), "[0, 1)"),
        (("--type", "occlusion", "--fraction", -0.1), "[0, 1)"),
        (("--type", "glare", "--fraction", 0.1), "unknown --type"),
        (("--type", "mistracking", "--fraction", 0.1, "--shift-px", 0), "--shift-px"),
    ],
)
def test_bad_parameters(tmp_path: Path, vmj, memory: Path, args: tuple[object, ...], message: str) -> None:  # type: ignore[no-untyped-def]
    out = tmp_path / "c.parquet"
    r = vmj("corrupt", memory, "-o", out, *args)
    assert r.code == 2 and message in r.err and len(r.err.strip().splitlines()) == 1
    assert not out.exists()


def test_foreign_and_missing_inputs(tmp_path: Path, vmj) -> None:  # type: ignore[no-untyped-def]
    junk = tmp_path / "junk.parquet"
    junk.write_bytes(b"PAR1 but not really")
    out = tmp_path / "c.parquet"
    for path, message in ((junk, "not a readable Parquet"), (tmp_path / "none.parquet", "no such file")):
        r = vmj("corrupt", path, "-o", out, "--type", "occlusion", "--fraction", 0.1)
        assert r.code == 2 and message in r.err and "Traceback" not in r.err
    nan = tmp_path / "nan.parquet"
    io.write_table(nan, {"q_0": np.zeros(3), "s_0": np.array([1.0, np.nan, 2.0]), "s_1": np.zeros(3)}, {})
    r = vmj("corrupt", nan, "-o", out, "--type", "occlusion", "--fraction", 0.1)
    assert r.code == 2 and "NaN" in r.err
    assert not out.exists()

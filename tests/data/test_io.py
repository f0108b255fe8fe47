"""The file contract (vmj.data.io): columns, round trips, provenance, refusals, atomic writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from vmj import SCHEMA_VERSION, __version__
from vmj.data import io
from vmj.errors import VmjError


def _pairs(rng: np.random.Generator, P: int = 7, N: int = 3, M: int = 4) -> dict[str, np.ndarray]:
    q = rng.normal(size=(P, N))
    s = rng.uniform(0, 640, size=(P, M))
    vis = rng.random((P, M // 2)) > 0.2
    J = rng.normal(size=(P, M, N))
    return io.visual_motor_columns(
        q, s, visible=vis, sample=np.arange(P), episode=np.zeros(P, np.int64), t=np.ones(P), J=J
    )


def test_column_names_and_canonical_order(rng: np.random.Generator) -> None:
    cols = _pairs(rng, N=2, M=4)
    assert list(cols) == [
        "sample",
        "episode",
        "t",
        "q_0",
        "q_1",
        "s_0",
        "s_1",
        "s_2",
        "s_3",
        "visible_0",
        "visible_1",
        *(f"J_{i}_{j}" for i in range(4) for j in range(2)),
    ]
    assert io.j_columns(2, 3) == ["J_0_0", "J_0_1", "J_0_2", "J_1_0", "J_1_1", "J_1_2"]
    assert io.clean_columns(2) == ["s_clean_0", "s_clean_1"]


def test_write_then_read_gives_the_same_arrays(tmp_path: Path, rng: np.random.Generator) -> None:
    P, N, M = 9, 3, 6
    q, s = rng.normal(size=(P, N)), rng.uniform(0, 640, size=(P, M))
    vis = rng.random((P, M // 2)) > 0.3
    J = rng.normal(size=(P, M, N))
    path = tmp_path / "t.parquet"
    io.write_table(path, io.visual_motor_columns(q, s, visible=vis, J=J), {"steps": []})
    t = io.read_table(path)
    assert (t.n_rows, t.n_joints, t.n_features) == (P, N, M)
    np.testing.assert_array_equal(t.q, q)
    np.testing.assert_array_equal(t.s, s)
    assert t.visible is not None
    np.testing.assert_array_equal(t.visible, vis)
    assert t.has_reference
    np.testing.assert_array_equal(t.jacobians(), J)  # J_i_j = ds_i/dq_j, row-major
    schema = pq.read_schema(path)
    assert str(schema.field("q_0").type) == "double"
    assert str(schema.field("visible_0").type) == "bool"
    assert t.path == str(path) and t.provenance == {"steps": []}


def test_same_columns_same_bytes(tmp_path: Path, rng: np.random.Generator) -> None:
    cols = _pairs(rng)
    a, b = tmp_path / "a.parquet", tmp_path / "b.parquet"
    io.write_table(a, cols, {"x": 1})
    io.write_table(b, cols, {"x": 1})
    assert a.read_bytes() == b.read_bytes()
    assert io.file_hash(a) == io.file_hash(b)
    assert io.file_hash(a).startswith("sha256:") and len(io.file_hash(a)) == 7 + 64
    io.write_table(b, cols, {"x": 2})
    assert io.file_hash(a) != io.file_hash(b)


def test_provenance_chains_the_steps_of_the_inputs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(io, "_COMMAND_LINE", None)
    io.set_command_line(["corrupt", "m.parquet"])
    parent = {"steps": [{"command": ["vmj", "collect"], "step": "collect", "seed": 1}]}
    prov = io.provenance({"step": "corrupt", "seed": np.int64(3)}, [parent])
    assert prov["vmj_version"] == __version__ and prov["schema_version"] == SCHEMA_VERSION
    assert [s["step"] for s in prov["steps"]] == ["collect", "corrupt"]
    assert prov["steps"][-1]["command"] == ["vmj", "corrupt", "m.parquet"]
    path = tmp_path / "p.parquet"
    io.write_table(path, {"q_0": np.zeros(2), "s_0": np.zeros(2)}, prov)
    meta = json.loads(pq.read_schema(path).metadata[b"vmj"])
    assert meta["steps"][-1]["seed"] == 3  # numpy scalars are written as JSON numbers
    assert io.read_table(path).provenance == meta


def test_narrower_numbers_are_read_as_float64(tmp_path: Path) -> None:
    path = tmp_path / "f32.parquet"
    table = pa.table({"q_0": pa.array(np.array([0.5, 1.5], np.float32)), "s_0": pa.array([1, 2])})
    pq.write_table(table, path)
    t = io.read_table(path)
    assert t.columns["q_0"].dtype == np.float64
    np.testing.assert_array_equal(t.q, [[0.5], [1.5]])
    np.testing.assert_array_equal(t.s, [[1.0], [2.0]])


def test_read_rejects_foreign_files(tmp_path: Path) -> None:
    junk = tmp_path / "junk.parquet"
    junk.write_text("not parquet")
    with pytest.raises(VmjError, match="not a readable Parquet file"):
        io.read_table(junk)
    with pytest.raises(VmjError, match="no such file"):
        io.read_table(tmp_path / "nope.parquet")
    with pytest.raises(VmjError, match="is a directory"):
        io.read_table(tmp_path)
    io.write_table(tmp_path / "other.parquet", {"a": np.arange(3.0)}, {})
    with pytest.raises(VmjError, match="no joint columns"):
        io.read_table(tmp_path / "other.parquet")
    io.write_table(tmp_path / "noq.parquet", {"q_0": np.arange(3.0)}, {})
    with pytest.raises(VmjError, match="no feature columns"):
        io.read_table(tmp_path / "noq.parquet")
    gap = {"q_0": np.zeros(2), "q_2": np.zeros(2), "s_0": np.zeros(2)}
    io.write_table(tmp_path / "gap.parquet", gap, {})
    with pytest.raises(VmjError, match="q_1 is missing"):
        io.read_table(tmp_path / "gap.parquet")
    nan = {"q_0": np.array([0.0, np.nan]), "s_0": np.zeros(2)}
    io.write_table(tmp_path / "nan.parquet", nan, {})
    with pytest.raises(VmjError, match=r"NaN or inf \(1 rows, first at row 1\)"):
        io.read_table(tmp_path / "nan.parquet")
    text = {"q_0": np.zeros(2), "s_0": np.array(["a", "b"])}
    io.write_table(tmp_path / "text.parquet", text, {})
    with pytest.raises(VmjError, match=r"column s_0 is .*, expected float64"):
        io.read_table(tmp_path / "text.parquet")
    io.write_table(tmp_path / "empty.parquet", {"q_0": np.zeros(0), "s_0": np.zeros(0)}, {})
    with pytest.raises(VmjError, match="has no rows"):
        io.read_table(tmp_path / "empty.parquet")


def test_bad_metadata_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "meta.parquet"
    table = pa.table({"q_0": [0.0], "s_0": [0.0]}).replace_schema_metadata({b"vmj": b"{oops"})
    pq.write_table(table, path)
    with pytest.raises(VmjError, match="'vmj' metadata is not valid JSON"):
        io.read_table(path)


def test_reference_columns_must_be_complete(tmp_path: Path) -> None:
    base = {"q_0": np.zeros(2), "q_1": np.zeros(2), "s_0": np.zeros(2)}
    io.write_table(tmp_path / "some.parquet", {**base, "J_0_0": np.zeros(2)}, {})
    t = io.read_table(tmp_path / "some.parquet")
    assert t.has_reference
    with pytest.raises(VmjError, match=r"J_0_1 is missing \(1 of 2 J columns absent\)"):
        t.jacobians()
    extra = {**base, "J_0_0": np.zeros(2), "J_0_1": np.zeros(2), "J_1_0": np.zeros(2)}
    io.write_table(tmp_path / "extra.parquet", extra, {})
    with pytest.raises(VmjError, match="J_1_0 does not fit 1 features x 2 joints"):
        io.read_table(tmp_path / "extra.parquet").jacobians()
    inf = {**base, "J_0_0": np.array([0.0, np.inf]), "J_0_1": np.zeros(2)}
    io.write_table(tmp_path / "inf.parquet", inf, {})
    with pytest.raises(VmjError, match="reference Jacobian contains NaN or inf"):
        io.read_table(tmp_path / "inf.parquet").jacobians()


def test_check_finite_counts_rows() -> None:
    a = np.zeros((5, 3))
    a[1, 0] = a[1, 2] = np.nan
    a[4, 1] = -np.inf
    with pytest.raises(VmjError, match=r"^x contain NaN or inf \(2 rows, first at row 1\)$"):
        io.check_finite(a, "x")
    io.check_finite(np.zeros((2, 2)), "fine")


def test_read_results_checks_the_core_columns(tmp_path: Path) -> None:
    cols: dict[str, np.ndarray] = {c: np.zeros(2) for c in io.RESULT_COLUMNS}
    io.write_table(tmp_path / "unscored.parquet", cols, {"steps": [{"step": "estimate"}]})
    with pytest.raises(VmjError, match="column error is missing"):
        io.read_results(tmp_path / "unscored.parquet")
    t = io.read_results(tmp_path / "unscored.parquet", scored=False)
    assert t.provenance == {"steps": [{"step": "estimate"}]} and t.columns == {}
    with pytest.raises(VmjError, match="no such file"):
        io.read_results(tmp_path / "none.parquet")


def test_interrupted_write_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "x.parquet"
    with pytest.raises(RuntimeError), io.atomic_path(out) as tmp:
        tmp.write_bytes(b"partial")
        raise RuntimeError("killed")
    assert not out.exists() and not list(tmp_path.iterdir())


def test_atomic_write_replaces_the_old_file_only_at_the_end(tmp_path: Path) -> None:
    out = tmp_path / "x.bin"
    out.write_bytes(b"old")
    with io.atomic_path(out) as tmp:
        tmp.write_bytes(b"new")
        assert out.read_bytes() == b"old"
    assert out.read_bytes() == b"new" and list(tmp_path.iterdir()) == [out]


def test_check_writable(tmp_path: Path) -> None:
    io.check_writable(tmp_path / "fine.parquet")
    with pytest.raises(VmjError, match="does not exist"):
        io.check_writable(tmp_path / "missing" / "x.parquet")
    with pytest.raises(VmjError, match="is a directory"):
        io.check_writable(tmp_path)
    with pytest.raises(VmjError, match="does not exist"), io.atomic_path(tmp_path / "a" / "b"):
        pass

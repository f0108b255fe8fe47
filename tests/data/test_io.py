"""The file contract (vmj.data.io): columns, round trips, provenance, refusals, atomic writes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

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


def test_provenance_chains_the_steps_of_the_inputs(tmp_path: Path) -> None:
    parent = {"steps": [{"command": ["vmj", "collect"], "step": "collect", "seed": 1}]}
    with io.run_context(["vmj", "corrupt", "m.parquet"]):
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


def _with_metadata(path: Path, raw: bytes) -> Path:
    table = pa.table({"q_0": [0.0], "s_0": [0.0]}).replace_schema_metadata({b"vmj": raw})
    pq.write_table(table, path)
    return path


GOOD = {"vmj_version": "1", "schema_version": 1, "steps": [{"step": "collect", "command": ["vmj"]}]}
NESTED = {"inputs": {"memory": {"path": "m", "provenance": {"steps": "collect"}}}}

_BAD = "the 'vmj' metadata is malformed: "
MALFORMED = [
    (b"{oops", "the 'vmj' metadata is not valid JSON"),
    (b"[1, 2]", _BAD + "it is an array, expected an object"),
    (b'"text"', _BAD + "it is a string, expected an object"),
    (b"null", _BAD + "it is null, expected an object"),
    (b'{"steps": null}', _BAD + "steps is null, expected an array"),
    (b'{"steps": {}}', _BAD + "steps is an object, expected an array"),
    (b'{"steps": [[]]}', _BAD + "steps[0] is an array, expected an object"),
    (b'{"steps": ["x"]}', _BAD + "steps[0] is a string, expected an object"),
    (b'{"steps": [{"step": null}]}', _BAD + "steps[0].step is null, expected a string"),
    (b'{"steps": [{"command": "vmj"}]}', _BAD + "steps[0].command is a string, expected an array"),
    (b'{"steps": [{"command": [1]}]}', _BAD + "steps[0].command is not an array of strings"),
    (b'{"steps": [{"inputs": []}]}', _BAD + "steps[0].inputs is an array, expected an object"),
    (b'{"steps": [{"inputs": {"m": 3}}]}',
     _BAD + "steps[0].inputs.m is an integer, expected an object"),
    (b'{"steps": [{"options": null}]}', _BAD + "steps[0].options is null, expected an object"),
    (b'{"steps": [{"scene": [1]}]}', _BAD + "steps[0].scene is an array, expected an object"),
    (b'{"schema_version": "1"}', _BAD + "schema_version is a string, expected an integer"),
    (b'{"schema_version": true}', _BAD + "schema_version is a boolean, expected an integer"),
    (b'{"vmj_version": 1.5}', _BAD + "vmj_version is a number, expected a string"),
    (json.dumps({"steps": [NESTED]}).encode(),
     _BAD + "steps[0].inputs.memory.provenance.steps is a string, expected an array"),
]  # fmt: skip


@pytest.mark.parametrize(("raw", "problem"), MALFORMED)
def test_malformed_provenance_is_reported_and_ignored_where_informational(
    tmp_path: Path, raw: bytes, problem: str
) -> None:
    path = _with_metadata(tmp_path / "meta.parquet", raw)
    t = io.read_table(path)
    assert t.provenance == {} and t.provenance_error == f"{path}: {problem}"
    assert t.n_rows == 1  # the data is still read
    from vmj.data._files import take_notes

    assert take_notes() == [f"{path}: {problem}; ignored"]
    for source in (t, path):  # where a command needs it: one line
        with pytest.raises(VmjError) as info:
            io.read_provenance(source)
        assert str(info.value) == f"{path}: {problem}"


def test_valid_provenance_shapes_are_accepted(tmp_path: Path) -> None:
    nested = {"steps": [{"step": "estimate", "inputs": {"memory": {"provenance": GOOD}}}]}
    values: list[dict[str, Any]] = [GOOD, {}, {"steps": []}, {"x": [1]}, nested]
    for value in values:
        path = _with_metadata(tmp_path / "ok.parquet", json.dumps(value).encode())
        t = io.read_table(path)
        assert t.provenance == value and t.provenance_error is None
        assert io.check_provenance(value) is None
    assert io.read_provenance(path) == nested
    assert io.find_step(nested, "estimate") == nested["steps"][0]
    assert io.find_step(nested, "collect") is None
    from vmj.data._files import take_notes

    assert take_notes() == []


def test_a_file_without_provenance_is_refused_only_where_it_is_needed(tmp_path: Path) -> None:
    path = tmp_path / "foreign.parquet"
    pq.write_table(pa.table({"q_0": [0.0], "s_0": [0.0]}), path)
    t = io.read_table(path)
    assert t.provenance == {} and t.provenance_error is None
    with pytest.raises(VmjError, match=r"has no 'vmj' provenance metadata: not written by vmj$"):
        io.read_provenance(t)


def test_results_provenance_is_checked_too(tmp_path: Path) -> None:
    cols: dict[str, np.ndarray] = {c: np.zeros(2) for c in io.RESULT_COLUMNS}
    path = tmp_path / "r.parquet"
    table = pa.table(cols).replace_schema_metadata({b"vmj": b'{"steps": [null]}'})
    pq.write_table(table, path)
    t = io.read_results(path, scored=False)
    assert t.provenance == {}
    assert t.provenance_error == (
        f"{path}: the 'vmj' metadata is malformed: steps[0] is null, expected an object"
    )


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


COLUMNS = [
    np.array([1.5, np.nan, -np.inf, 0.0]),
    np.arange(5, dtype=np.int64),
    np.arange(3, dtype=np.int32),
    np.arange(4, dtype=np.uint8),
    np.array([1.0, 2.0], dtype=np.float32),
    np.array([True, False, True] * 5),
    np.array(["lls", "irls-gm", ""]),
    np.array(["lls", "é"], dtype=object),
    np.array([None, "a"], dtype=object),
    np.zeros(0),
    np.zeros(0, dtype=bool),
]


@pytest.mark.parametrize("values", COLUMNS, ids=lambda v: f"{v.dtype}-{len(v)}")
def test_arrow_columns_are_pyarrows_own(values: np.ndarray) -> None:
    ours, theirs = io.arrow_array(values), pa.array(values)
    ours.validate(full=True)
    assert ours.type == theirs.type and ours.null_count == theirs.null_count
    assert repr(ours.to_pylist()) == repr(theirs.to_pylist())  # NaN-aware equality
    chunked = pa.chunked_array([theirs, theirs.slice(1)])
    back, expected = io.numpy_column(chunked), chunked.to_numpy()
    assert back.dtype == expected.dtype and back.shape == expected.shape
    assert repr(back.tolist()) == repr(expected.tolist())
    one = pa.chunked_array([theirs.slice(1)])
    assert io.numpy_column(one).flags.writeable == one.to_numpy().flags.writeable


def test_reading_and_writing_never_import_pandas(tmp_path: Path) -> None:
    code = (
        "import sys, numpy as np\n"
        "from vmj.data import io\n"
        "vis = np.ones((3, 1), bool)\n"
        "cols = io.visual_motor_columns(np.zeros((3, 2)), np.ones((3, 2)), visible=vis)\n"
        "cols['estimator'] = np.array(['lls', 'irls-gm', 'lls'], dtype=object)\n"
        "io.write_table('t.parquet', cols, {'steps': []})\n"
        "t = io.read_table('t.parquet')\n"
        "assert list(t.columns['estimator']) == ['lls', 'irls-gm', 'lls']\n"
        "print(sorted({'pandas', 'pyarrow.dataset'} & set(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=True
    )
    assert out.stdout == "[]\n"

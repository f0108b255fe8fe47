"""vmj.data.importer: foreign logs (CSV, TSV, NPZ, Parquet) into the file contract."""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from vmj._types import Array, BoolArray
from vmj.data import io
from vmj.data.importer import import_log, natural_key
from vmj.errors import ParameterError, VmjError

P, N, L = 12, 3, 2
M = 2 * L


class Arrays(NamedTuple):
    q: Array
    s: Array
    vis: BoolArray
    J: Array


@pytest.fixture
def arrays(rng: np.random.Generator) -> Arrays:
    q = rng.uniform(-1.5, 1.5, (P, N))
    s = rng.uniform(0.0, 640.0, (P, M))
    vis = rng.random((P, L)) > 0.2
    s[np.repeat(~vis, 2, axis=1)] = 0.0  # the contract: lost features are 0
    J = rng.normal(0.0, 300.0, (P, M, N))
    return Arrays(q, s, vis, J)


JOINTS = [f"joint_{j + 1}" for j in range(N)]
FEATS = [f"mk{m}_{c}" for m in range(L) for c in "uv"]
SEEN = [f"seen_{m}" for m in range(L)]
JACS = [f"d{i}_{j}" for i in range(M) for j in range(N)]


def write_csv(path: Path, header: list[str], rows: list[list[str]], sep: str = ",") -> Path:
    path.write_text("\n".join(sep.join(r) for r in [header, *rows]) + "\n")
    return path


def log_rows(q: Array, s: Array, vis: BoolArray, J: Array) -> list[list[str]]:
    return [
        [repr(float(x)) for x in (*q[i], *s[i])]
        + [str(int(v)) for v in vis[i]]
        + [repr(float(x)) for x in J[i].ravel()]
        for i in range(q.shape[0])
    ]


def check_native(cols: dict[str, np.ndarray], q: Array, s: Array, vis: BoolArray, J: Array) -> None:
    """The imported columns hold exactly the arrays, under the contract's names."""
    native = io.visual_motor_columns(q, s, visible=vis, sample=np.arange(P), J=J)
    assert list(cols) == list(native)
    for name, values in native.items():
        assert cols[name].dtype == values.dtype, name
        np.testing.assert_array_equal(cols[name], values, err_msg=name)


def test_natural_order() -> None:
    names = ["joint_10", "joint_2", "joint_1", "joint_1b"]
    assert sorted(names, key=natural_key) == ["joint_1", "joint_1b", "joint_2", "joint_10"]


def test_csv_with_its_own_names_is_exact(tmp_path: Path, arrays: Arrays) -> None:
    q, s, vis, J = arrays
    # a column the import does not use (text) may sit anywhere
    header = ["stamp", *JOINTS, *FEATS, *SEEN, *JACS]
    rows = [[f"t{i}", *r] for i, r in enumerate(log_rows(q, s, vis, J))]
    log = write_csv(tmp_path / "log.csv", header, rows)
    cols, step = import_log(log, ["joint_*"], ["mk*_?"], ["d*"], ["seen_*"])
    check_native(cols, q, s, vis, J)
    assert step["mapping"]["q_2"] == "joint_3" and step["mapping"]["s_3"] == "mk1_v"
    assert step["mapping"]["J_3_1"] == "d3_1" and step["mapping"]["visible_1"] == "seen_1"
    assert step["inputs"]["input"] == {"path": str(log), "hash": io.file_hash(log)}
    assert (step["rows_read"], step["rows_dropped"], step["rows"]) == (P, 0, P)
    assert step["joint_names"] == JOINTS and step["format"] == "csv"


def test_natural_order_reaches_the_columns(tmp_path: Path, rng: np.random.Generator) -> None:
    q = rng.normal(size=(4, 11))
    names = [f"j{j}" for j in range(11)]
    header = [*names[::-1], "u", "v"]
    rows = [[repr(float(x)) for x in q[i, ::-1]] + ["1", "2"] for i in range(4)]
    cols, step = import_log(write_csv(tmp_path / "a.csv", header, rows), ["j*"], ["u", "v"])
    np.testing.assert_array_equal(np.column_stack([cols[f"q_{j}"] for j in range(11)]), q)
    assert step["joint_names"] == names  # j2 before j10


def test_tsv_by_suffix_and_by_format(tmp_path: Path, arrays: Arrays) -> None:
    q, s, vis, J = arrays
    header = [*JOINTS, *FEATS, *SEEN, *JACS]
    tsv = write_csv(tmp_path / "log.tsv", header, log_rows(q, s, vis, J), sep="\t")
    check_native(import_log(tsv, JOINTS, FEATS, JACS, SEEN)[0], q, s, vis, J)
    txt = tmp_path / "log.txt"
    txt.write_bytes(tsv.read_bytes())
    check_native(import_log(txt, JOINTS, FEATS, JACS, SEEN, format="tsv")[0], q, s, vis, J)


def test_npz_arrays_2d_1d_and_3d_reference(tmp_path: Path, arrays: Arrays) -> None:
    q, s, vis, J = arrays
    path = tmp_path / "log.npz"
    np.savez(path, angles=q, u0=s[:, 0], v0=s[:, 1], rest=s[:, 2:], seen=vis, jac=J)
    cols, step = import_log(path, ["angles"], ["u0", "v0", "rest"], ["jac"], ["seen"])
    check_native(cols, q, s, vis, J)
    assert step["mapping"]["q_1"] == "angles[:, 1]" and step["mapping"]["s_2"] == "rest[:, 0]"
    assert step["mapping"]["J_1_2"] == "jac[:, 1, 2]"


def test_parquet_with_other_names(tmp_path: Path, arrays: Arrays) -> None:
    q, s, vis, J = arrays
    data: dict[str, np.ndarray] = {n: q[:, j] for j, n in enumerate(JOINTS)}
    data |= {n: s[:, i] for i, n in enumerate(FEATS)}
    data |= {n: vis[:, m] for m, n in enumerate(SEEN)}
    data |= {n: J.reshape(P, -1)[:, k] for k, n in enumerate(JACS)}
    path = tmp_path / "log.parquet"
    pq.write_table(pa.table(data), path)
    check_native(import_log(path, ["joint_*"], FEATS, ["d*"], ["seen_*"])[0], q, s, vis, J)


def test_degrees_are_converted(tmp_path: Path, arrays: Arrays) -> None:
    q, s, _, _ = arrays
    deg = np.degrees(q)
    rows = [[repr(float(x)) for x in (*deg[i], *s[i])] for i in range(P)]
    log = write_csv(tmp_path / "deg.csv", [*JOINTS, *FEATS], rows)
    cols, step = import_log(log, JOINTS, FEATS, degrees=True)
    got = np.column_stack([cols[f"q_{j}"] for j in range(N)])
    np.testing.assert_array_equal(got, deg * (math.pi / 180.0))
    np.testing.assert_allclose(got, q, rtol=1e-14, atol=1e-15)
    assert step["degrees"] is True and step["units"]["q"] == "rad"


def test_lost_markers_may_be_empty_and_become_zero(tmp_path: Path) -> None:
    rows = [["0.1", "10", "20", "", "", "1", "0"], ["0.2", "11", "21", "31", "41", "true", "yes"]]
    log = write_csv(tmp_path / "v.csv", ["q", "a", "b", "c", "d", "va", "vc"], rows)
    cols, _ = import_log(log, ["q"], ["a", "b", "c", "d"], visible=["va", "vc"])
    np.testing.assert_array_equal(cols["s_2"], [0.0, 31.0])
    np.testing.assert_array_equal(cols["visible_1"], [False, True])
    assert cols["visible_0"].dtype == np.bool_


def test_drop_missing_counts_and_keeps_row_numbers(tmp_path: Path) -> None:
    rows = [["1", "2"], ["", "3"], ["4", "NaN"], ["5", "inf"], ["6", " 7 "], ["NA", "8"]]
    rows = [[*r, "0"] for r in rows]
    log = write_csv(tmp_path / "m.csv", ["q", "s", "t"], rows)
    with pytest.raises(ParameterError) as info:
        import_log(log, ["q"], ["s", "t"])
    assert info.value.param == "drop_missing"
    assert "column 'q', row 1 (line 3) has a missing or non-finite value ''" in str(info.value)
    # the non-finite features (rows 2 and 3) are lost markers, not missing values
    assert "(2 of 6 rows have one)" in str(info.value)
    cols, step = import_log(log, ["q"], ["s", "t"], drop_missing=True)
    np.testing.assert_array_equal(cols["sample"], [0, 2, 3, 4])
    np.testing.assert_array_equal(cols["q_0"], [1.0, 4.0, 5.0, 6.0])
    np.testing.assert_array_equal(cols["s_0"], [2.0, 0.0, 0.0, 7.0])
    np.testing.assert_array_equal(cols["visible_0"], [True, False, False, True])
    assert (step["rows_read"], step["rows_dropped"], step["rows"]) == (6, 2, 4)
    assert step["markers_lost"] == 2


@pytest.mark.parametrize(
    ("text", "kwargs", "message"),
    [
        ("q,s\n1,2\n3\n", {}, "line 3 has 1 fields but the header has 2 (a ragged CSV file)"),
        ("q,s\n1,2\n3,x2\n", {}, "column 's', row 1 (line 3): 'x2' is not a number"),
        ("q,s\n", {}, "has no rows"),
        ("", {}, "is empty, expected a header line"),
        ("q,q\n1,2\n", {}, "column name 'q' appears twice"),
        ("q,s\n1,2\n", {"joints": ["r"]}, "no column 'r' for joints (the file has q, s)"),
        ("q,s\n1,2\n", {"joints": ["j*"]}, "joints pattern 'j*' matches no column"),
        ("q,s\n1,2\n", {"features": ["q"]}, "'q' is selected as joints and features"),
        ("q,s\n1,2\n", {"joints": ["q", "q"]}, "column 'q' is selected twice for joints"),
        ("q,s\n1,2\n", {"reference": ["s"]}, "'s' is selected as features and reference"),
        ("q,s,t,u\n1,2,3,4\n", {"features": ["s", "t"], "reference": ["u"]},
         "1 reference columns for 2 features x 1 joints: expected 2"),
        ("q,s,t\n1,2,1\n", {"visible": ["t"]}, "1 visible columns for 1 features"),
        ("q,s,t,v\n1,2,3,0.5\n", {"features": ["s", "t"], "visible": ["v"]},
         "visible column 'v', row 0 (line 2) holds 0.5: visibility is 1 or 0"),
        ("q,s,t,u\n1,2,3,4\n", {"features": ["s", "t", "u"]},
         "3 feature columns (s, t, u): features are (u, v) pairs"),
        ("q,s,t\n1e300,2,3\n", {"features": ["s", "t"], "degrees": True},
         "the joints (in rad, from --degrees): row 0 holds 1.74533e+298"),
        ("q,s\nNaN,2\n", {"drop_missing": True}, "no rows left: every row has a missing value"),
    ],
)  # fmt: skip
def test_csv_errors(tmp_path: Path, text: str, kwargs: dict[str, object], message: str) -> None:
    log = tmp_path / "bad.csv"
    log.write_text(text)
    args: dict[str, object] = {"joints": ["q"], "features": ["s"], **kwargs}
    with pytest.raises(VmjError) as info:
        import_log(log, **args)  # type: ignore[arg-type]
    assert message in str(info.value)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("arrays", "joints", "message"),
    [
        ({"q": np.zeros((3, 2, 2)), "s": np.zeros(3)}, ["q"], "array 'q' for joints has shape"),
        ({"q": np.zeros(3), "s": np.zeros(4)}, ["q"], "differ in length (joints 3, features 4"),
        ({"q": np.zeros(()), "s": np.zeros(3)}, ["q"], "array 'q' for joints has shape ()"),
        ({"q": np.array(["a", "b"]), "s": np.zeros(2)}, ["q"], "array 'q' is <U1"),
        ({"q": np.zeros(3), "s": np.zeros(3)}, ["x"], "no array 'x' for joints"),
    ],
)  # fmt: skip
def test_npz_shape_errors(
    tmp_path: Path, arrays: dict[str, np.ndarray], joints: list[str], message: str
) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)  # type: ignore[arg-type]
    with pytest.raises(VmjError, match=None) as info:
        import_log(path, joints, ["s"])
    assert message in str(info.value)


def test_files_that_are_not_logs(tmp_path: Path) -> None:
    with pytest.raises(ParameterError) as info:
        import_log(tmp_path / "log.dat", ["q"], ["s"])
    assert info.value.param == "format" and "'.dat' is not one of .csv" in str(info.value)
    with pytest.raises(VmjError, match="no such file"):
        import_log(tmp_path / "none.csv", ["q"], ["s"])
    fake = tmp_path / "fake.npz"
    fake.write_text("q,s\n")
    with pytest.raises(VmjError, match="not a readable NPZ file"):
        import_log(fake, ["q"], ["s"])
    with pytest.raises(VmjError, match="not a readable Parquet file"):
        import_log(fake, ["q"], ["s"], format="parquet")
    obj = tmp_path / "obj.npz"
    np.savez(obj, q=np.array([{"a": 1}], dtype=object))
    with pytest.raises(VmjError, match="not a readable NPZ file"):
        import_log(obj, ["q"], ["s"])
    pq.write_table(pa.table({"q": [1.0], "s": ["x"]}), tmp_path / "t.parquet")
    with pytest.raises(VmjError, match="column 's' is string, expected numbers"):
        import_log(tmp_path / "t.parquet", ["q"], ["s"])


def test_parameter_rules(tmp_path: Path) -> None:
    log = write_csv(tmp_path / "a.csv", ["q", "s"], [["1", "2"]])
    with pytest.raises(ParameterError, match="format must be one of csv, tsv, npz, parquet"):
        import_log(log, ["q"], ["s"], format="xlsx")
    with pytest.raises(ParameterError, match="degrees must be True or False, got 1"):
        import_log(log, ["q"], ["s"], degrees=1)  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match="joints must be a non-empty list"):
        import_log(log, [], ["s"])
    with pytest.raises(ParameterError, match="format must be given to read a log from stdin"):
        import_log("-", ["q"], ["s"])


def test_missing_features_are_lost_markers_not_dropped_rows(tmp_path: Path) -> None:
    rows = [
        ["1", "10", "11", "12", "13"],
        ["2", "", "21", "22", "23"],
        ["3", "30", "31", "NaN", "x"],
    ]
    log = write_csv(tmp_path / "log.csv", ["q", "u0", "v0", "u1", "v1"], rows[:2])
    cols, step = import_log(log, ["q"], ["u0", "v0", "u1", "v1"])
    np.testing.assert_array_equal(cols["visible_0"], [True, False])
    np.testing.assert_array_equal(cols["visible_1"], [True, True])
    np.testing.assert_array_equal(cols["s_0"], [10.0, 0.0])
    np.testing.assert_array_equal(cols["s_1"], [11.0, 0.0])  # both features of the marker
    assert (step["rows"], step["rows_dropped"], step["markers_lost"]) == (2, 0, 1)
    # with a visibility column, a marker already not visible is not counted again
    vis = write_csv(tmp_path / "vis.csv", ["q", "u0", "v0", "ok0"], [["1", "", "", "0"]])
    cols, step = import_log(vis, ["q"], ["u0", "v0"], visible=["ok0"])
    assert "markers_lost" not in step and not cols["visible_0"][0]
    # a text cell is still an error, and so is a missing feature of an odd feature count
    bad = write_csv(tmp_path / "bad.csv", ["q", "u0", "v0", "u1", "v1"], rows)
    with pytest.raises(VmjError, match="'x' is not a number"):
        import_log(bad, ["q"], ["u0", "v0", "u1", "v1"])
    odd = write_csv(tmp_path / "odd.csv", ["q", "s"], [["1", ""]])
    with pytest.raises(ParameterError, match="drop_missing"):
        import_log(odd, ["q"], ["s"])

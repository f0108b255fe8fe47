"""``vmj import``: foreign logs estimate like native files; JSON, stdin, one-line errors."""

from __future__ import annotations

import io as stdio
import json
import math
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tests.conftest import RunVmj
from vmj.data import io

ESTIMATE = ("--estimator", "lls,irls-gm", "--k", "40,80")


@pytest.fixture(scope="module")
def native(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from vmj.cli import main

    d = tmp_path_factory.mktemp("native")
    memory, queries = d / "memory.parquet", d / "queries.parquet"
    assert main(["collect", "--n", "300", "--seed", "1", "-o", str(memory), "-q"]) == 0
    args = ["collect", "--n", "15", "--seed", "2", "--reference", "-o", str(queries), "-q"]
    assert main(args) == 0
    return memory, queries


def joint_names(n: int) -> list[str]:
    return [f"joint_{j + 1}" for j in range(n)]


def feature_names(m: int) -> list[str]:
    return [f"marker{i // 2}_{'uv'[i % 2]}" for i in range(m)]


def memory_csv(path: Path, table: io.Table, *, degrees: bool = False) -> Path:
    """The memory as a robot's CSV log: its own names, its own column order, a time column."""
    q = np.degrees(table.q) if degrees else table.q
    s, vis = table.s, table.visible
    assert vis is not None
    L = vis.shape[1]
    header = ["time_s", *[f"seen_{m}" for m in range(L)]]
    header += joint_names(q.shape[1]) + feature_names(s.shape[1])
    lines = [",".join(header)]
    for i in range(table.n_rows):
        cells = [f"{i / 60:.4f}", *("1" if v else "0" for v in vis[i])]
        cells += [repr(float(x)) for x in (*q[i], *s[i])]
        lines.append(",".join(cells))
    path.write_text("\n".join(lines) + "\n")
    return path


def queries_npz(path: Path, table: io.Table) -> Path:
    seen = table.visible
    assert seen is not None
    np.savez(path, angles=table.q, pixels=table.s, seen=seen, jac=table.jacobians())
    return path


def results(path: Path) -> dict[str, list[object]]:
    columns: dict[str, list[object]] = pq.read_table(path).to_pydict()
    return columns


def estimate(vmj: RunVmj, memory: Path, queries: Path, out: Path) -> dict[str, list[object]]:
    r = vmj("estimate", memory, "--queries", queries, *ESTIMATE, "-o", out, "-q")
    assert r.code == 0, r.err
    return results(out)


def test_csv_and_npz_logs_estimate_like_the_native_files(
    tmp_path: Path, vmj: RunVmj, native: tuple[Path, Path]
) -> None:
    memory, queries = native
    mem, qry = io.read_table(memory), io.read_table(queries)
    log = memory_csv(tmp_path / "arm-log.csv", mem)
    npz = queries_npz(tmp_path / "arm-queries.npz", qry)
    m_out, q_out = tmp_path / "m.parquet", tmp_path / "q.parquet"
    r = vmj("import", log, "-o", m_out, "--joints", "joint_*", "--features", "marker*",
            "--visible", "seen_*")  # fmt: skip
    assert r.code == 0, r.err
    assert r.err == f"wrote {m_out}: 300 rows, 4 joints, 16 features, 8 visibility columns " \
        f"from {log} (csv)\n"  # fmt: skip
    r = vmj("import", npz, "-o", q_out, "--joints", "angles", "--features", "pixels",
            "--reference", "jac", "--visible", "seen")  # fmt: skip
    assert r.code == 0, r.err
    want = estimate(vmj, memory, queries, tmp_path / "want.parquet")
    got = estimate(vmj, m_out, q_out, tmp_path / "got.parquet")
    assert got == want  # every column, every row, bit for bit
    assert len(want["error"]) == 2 * 2 * 15 and all(e > 0 for e in want["error"])  # type: ignore[operator]


def test_a_log_in_degrees(tmp_path: Path, vmj: RunVmj, native: tuple[Path, Path]) -> None:
    memory, queries = native
    log = memory_csv(tmp_path / "deg.csv", io.read_table(memory), degrees=True)
    out = tmp_path / "m.parquet"
    r = vmj("import", log, "-o", out, "--joints", "joint_*", "--features", "marker*",
            "--visible", "seen_*", "--degrees")  # fmt: skip
    assert r.code == 0, r.err
    np.testing.assert_allclose(io.read_table(out).q, io.read_table(memory).q, rtol=1e-14)
    want = estimate(vmj, memory, queries, tmp_path / "want.parquet")
    got = estimate(vmj, out, queries, tmp_path / "got.parquet")
    np.testing.assert_allclose(got["error"], want["error"], rtol=1e-9)  # type: ignore[arg-type]
    assert got["status"] == want["status"]


def test_corrupt_estimate_and_report_take_the_import(
    tmp_path: Path, vmj: RunVmj, native: tuple[Path, Path]
) -> None:
    memory, queries = native
    log = memory_csv(tmp_path / "log.csv", io.read_table(memory))
    imported, corrupted = tmp_path / "m.parquet", tmp_path / "m-20.parquet"
    args = ("--joints", "joint_*", "--features", "marker*", "--visible", "seen_*")
    assert vmj("import", log, "-o", imported, *args).code == 0
    assert vmj("corrupt", memory, "-o", tmp_path / "n-20.parquet", "--type", "occlusion",
               "--fraction", 0.2, "--seed", 3, "-q").code == 0  # fmt: skip
    r = vmj("corrupt", imported, "-o", corrupted, "--type", "occlusion", "--fraction", 0.2,
            "--seed", 3, "-q")  # fmt: skip
    assert r.code == 0, r.err
    a, b = io.read_table(corrupted), io.read_table(tmp_path / "n-20.parquet")
    np.testing.assert_array_equal(a.s, b.s)
    steps = [s["step"] for s in a.provenance["steps"]]
    assert steps == ["import", "corrupt"]
    res = tmp_path / "r.parquet"
    want = estimate(vmj, tmp_path / "n-20.parquet", queries, tmp_path / "want.parquet")
    assert estimate(vmj, corrupted, queries, res) == want
    md = tmp_path / "report.md"
    r = vmj("report", res, "--markdown", md, "-q")
    assert r.code == 0, r.err
    assert "irls-gm" in md.read_text()


def test_provenance_records_the_log_and_the_mapping(tmp_path: Path, vmj: RunVmj) -> None:
    log = tmp_path / "log.csv"
    log.write_text("a,b,c,d\n1,2,3,4\n5,6,7,8\n9,NaN,11,12\n")
    out = tmp_path / "t.parquet"
    r = vmj("import", log, "-o", out, "--joints", "b,a", "--features", "c,d", "--drop-missing")
    assert r.code == 0, r.err
    assert "; 1 rows with missing values dropped" in r.err
    t = io.read_table(out)
    step = t.provenance["steps"][-1]
    assert step["command"][:3] == ["vmj", "import", str(log)]
    assert step["inputs"]["input"] == {"path": str(log), "hash": io.file_hash(log)}
    assert step["mapping"] == {"q_0": "b", "q_1": "a", "s_0": "c", "s_1": "d"}
    np.testing.assert_array_equal(t.q, [[2.0, 1.0], [6.0, 5.0]])
    np.testing.assert_array_equal(t.columns["sample"], [0, 1])


def test_json_summary_is_the_only_stdout(tmp_path: Path, vmj: RunVmj) -> None:
    log = tmp_path / "log.tsv"
    log.write_text("j1\tj2\tu\tv\n0\t90\t1\t2\n180\t45\t3\t4\n")
    out = tmp_path / "t.parquet"
    r = vmj("import", log, "-o", out, "--joints", "j*", "--features", "u,v", "--degrees",
            "--json", "-q")  # fmt: skip
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert doc["rows"] == 2 and doc["joints"] == 2 and doc["features"] == 2
    assert doc["format"] == "tsv" and doc["markers"] is None and doc["reference"] is False
    assert doc["mapping"] == {"q_0": "j1", "q_1": "j2", "s_0": "u", "s_1": "v"}
    np.testing.assert_allclose(io.read_table(out).q, [[0, math.pi / 2], [math.pi, math.pi / 4]])


def test_a_log_from_stdin(tmp_path: Path, vmj: RunVmj, monkeypatch: pytest.MonkeyPatch) -> None:
    data = b"q,s,t\n1.5,2,0\n2.5,3,0\n"
    monkeypatch.setattr(sys, "stdin", stdio.TextIOWrapper(stdio.BytesIO(data)))
    out = tmp_path / "t.parquet"
    r = vmj("import", "-", "--format", "csv", "-o", out, "--joints", "q", "--features", "s,t")
    assert r.code == 0, r.err
    t = io.read_table(out)
    np.testing.assert_array_equal(t.q[:, 0], [1.5, 2.5])
    step = t.provenance["steps"][-1]
    assert step["inputs"]["input"]["path"] == "-"


@pytest.mark.parametrize(
    ("name", "text", "args", "line"),
    [
        ("a.csv", "q,s\n1,2\n", ["--joints", "r"],
         "a.csv: no column 'r' for joints (the file has q, s)"),
        ("a.csv", "q,s\n1,2\n", ["--joints", "joint_*"],
         "a.csv: joints pattern 'joint_*' matches no column (the file has q, s)"),
        ("a.csv", "q,s\n1,2\n3\n", [],
         "a.csv: line 3 has 1 fields but the header has 2 (a ragged CSV file)"),
        ("a.csv", "q,s\n1,2\nNaN,3\n", [],
         "--drop-missing must be True to import "),
        ("a.csv", "q,s\n1,two\n", [], "a.csv: column 's', row 0 (line 2): 'two' is not a number"),
        ("a.csv", "q,s\n", [], "a.csv: has no rows"),
        ("a.log", "q,s\n1,2\n", [], "--format must be given for "),
        ("a.csv", "q,s\n1,2\n", ["--format", "xlsx"], "Invalid value for '--format'"),
        ("a.csv", "q,s\n1,2\n", ["--joints", "q,,s"], "--joints: empty item in 'q,,s'"),
    ],
)  # fmt: skip
def test_errors_are_one_line_and_write_nothing(
    tmp_path: Path, vmj: RunVmj, name: str, text: str, args: list[str], line: str
) -> None:
    log = tmp_path / name
    log.write_text(text)
    out = tmp_path / "t.parquet"
    opts = {"--joints": "q", "--features": "s"}
    for key, value in zip(args[::2], args[1::2], strict=True):
        opts[key] = value
    r = vmj("import", log, "-o", out, *[x for kv in opts.items() for x in kv])
    assert r.code == 2 and r.out == ""
    assert r.err.startswith("vmj: error: ") and r.err.count("\n") == 1
    assert line in r.err
    assert not out.exists()


def test_wrong_npz_shapes(tmp_path: Path, vmj: RunVmj) -> None:
    path = tmp_path / "a.npz"
    np.savez(path, q=np.zeros((5, 2)), s=np.zeros((4, 2)), j=np.zeros((5, 2, 2, 2)))
    out = tmp_path / "t.parquet"
    r = vmj("import", path, "-o", out, "--joints", "q", "--features", "s")
    assert r.code == 2
    assert "the selected arrays differ in length (joints 5, features 4 rows)" in r.err
    r = vmj("import", path, "-o", out, "--joints", "j", "--features", "s")
    assert "array 'j' for joints has shape (5, 2, 2, 2), expected 1-D (P,) or 2-D (P, k)" in r.err
    assert not out.exists()


def test_an_output_may_not_be_the_log(tmp_path: Path, vmj: RunVmj) -> None:
    log = tmp_path / "a.parquet"
    log.write_bytes(b"not parquet")
    r = vmj("import", log, "-o", log, "--joints", "q", "--features", "s")
    assert r.code == 2 and r.err.count("\n") == 1
    assert log.read_bytes() == b"not parquet"

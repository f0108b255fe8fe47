"""The streaming writer: pieces make the file written at once; sizes refused up front."""

from __future__ import annotations

import itertools
import re
import shutil
from collections import namedtuple
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from vmj.data import io, stream
from vmj.errors import ParameterError, VmjError

PROV = {"steps": [{"step": "test", "seed": np.int64(3), "path": Path("x")}]}


def _columns(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    s = rng.random(n) * 600
    s[rng.random(n) < 0.2] = 0.0  # lost markers
    return {
        "sample": np.arange(n, dtype=np.int64),
        "q_0": rng.random(n),
        "s_0": s,
        "visible_0": s != 0,
    }


def _write_in_pieces(path: Path, cols: dict[str, np.ndarray], cuts: list[int]) -> None:
    n = len(next(iter(cols.values())))
    bounds = [0, *cuts, n]
    with stream.stream_table(path, PROV, rows=n, float_columns=2) as out:
        for a, b in itertools.pairwise(bounds):
            out.write({k: v[a:b] for k, v in cols.items()})
        assert out.rows == n


@pytest.mark.parametrize(
    ("n", "cuts"),
    [
        (1, []),
        (5000, [1, 1000, 1001, 4096]),
        (stream.ROW_GROUP_ROWS + 70_001, [70_000, 131_072, stream.ROW_GROUP_ROWS - 3, 1_100_000]),
    ],
    ids=["one-row", "small", "two-row-groups"],
)
def test_pieces_give_the_bytes_of_write_table(tmp_path: Path, n: int, cuts: list[int]) -> None:
    cols = _columns(n)
    streamed, at_once = tmp_path / "streamed.parquet", tmp_path / "at-once.parquet"
    _write_in_pieces(streamed, cols, cuts)
    io.write_table(at_once, cols, PROV)
    assert streamed.read_bytes() == at_once.read_bytes()
    meta = pq.ParquetFile(streamed).metadata
    assert meta.num_rows == n
    groups = [meta.row_group(i).num_rows for i in range(meta.num_row_groups)]
    assert groups == [min(stream.ROW_GROUP_ROWS, n - a) for a in range(0, n, stream.ROW_GROUP_ROWS)]
    assert io.read_table(streamed).provenance == {
        "steps": [{"step": "test", "seed": 3, "path": "x"}]
    }


def test_a_failure_leaves_nothing(tmp_path: Path) -> None:
    out = tmp_path / "m.parquet"
    cols = _columns(100)
    with pytest.raises(RuntimeError), stream.stream_table(out, PROV, rows=100) as w:
        w.write(cols)
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    out.write_bytes(b"old")  # an existing file survives a failed rewrite
    with (
        pytest.raises(VmjError, match="50 rows written, expected 100"),
        stream.stream_table(out, PROV, rows=100) as w,
    ):
        w.write({k: v[:50] for k, v in cols.items()})
    assert out.read_bytes() == b"old" and list(tmp_path.iterdir()) == [out]


@pytest.mark.parametrize(
    ("piece", "message"),
    [
        ({"sample": np.arange(3), "q_0": np.zeros(2)}, "columns of different lengths"),
        ({"sample": np.arange(3), "q_1": np.zeros(3)}, "a piece's columns differ"),
        ({"sample": np.arange(3.0), "q_0": np.zeros(3)}, "a piece's columns differ"),
    ],
)
def test_pieces_must_match_the_first(
    tmp_path: Path, piece: dict[str, np.ndarray], message: str
) -> None:
    out = tmp_path / "m.parquet"
    with pytest.raises(VmjError, match=message), stream.stream_table(out, PROV) as w:
        w.write({"sample": np.arange(3), "q_0": np.zeros(3)})
        w.write(piece)
    assert list(tmp_path.iterdir()) == []


def test_no_rows_is_an_error(tmp_path: Path) -> None:
    with (
        pytest.raises(VmjError, match="no rows to write"),
        stream.stream_table(tmp_path / "m.parquet", PROV),
    ):
        pass
    assert list(tmp_path.iterdir()) == []


_Usage = namedtuple("_Usage", "total used free")


def test_sizes_are_checked_against_the_format_and_the_disk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with pytest.raises(ParameterError) as info:
        stream.check_size(2**63, 1.0, tmp_path)
    assert info.value.param == "n"
    assert str(info.value) == (
        "n must be at most 9223372036854775807 (the rows a Parquet file can count), "
        "got 9223372036854775808"
    )
    stream.check_size(2**63 - 1, 0.0, tmp_path)  # no size estimate: only the format's limit
    monkeypatch.setattr(shutil, "disk_usage", lambda _: _Usage(10**7, 0, 10**6))
    stream.check_size(12_500, 80.0, tmp_path)  # exactly fits
    with pytest.raises(ParameterError) as info:
        stream.check_size(12_501, 80.0, tmp_path, param="rows")
    assert str(info.value) == (
        "rows must be at most about 12500 here: the file would take at least 1.0 MB "
        f"(80 bytes a row) and {tmp_path} has 1.0 MB free, got 12501"
    )
    with (
        pytest.raises(ParameterError, match="at most about 125000 here"),
        stream.stream_table(tmp_path / "m.parquet", PROV, rows=200_000, float_columns=2),
    ):
        pass
    assert list(tmp_path.iterdir()) == []


def test_a_file_that_will_not_fit_stops_after_its_first_row_group(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(stream, "ROW_GROUP_ROWS", 1000)
    cols = _columns(1000)
    usage = {"free": 10**9}
    monkeypatch.setattr(shutil, "disk_usage", lambda _: _Usage(10**10, 0, usage["free"]))
    out = tmp_path / "m.parquet"
    with pytest.raises(VmjError) as info, stream.stream_table(out, PROV, rows=10**6) as w:
        usage["free"] = 10**6  # the disk fills while the first row group is written
        for _ in range(3):
            w.write(cols)
    assert w.written_rows == 1000
    assert re.match(
        rf"^{re.escape(str(out))}: stopped after 1000 of 1000000 rows: at \d+ bytes a row "
        r"the rest needs about [\d.]+ MB and .* has 1\.0 MB free$",
        str(info.value),
    )
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("n", "text"),
    [(0, "0 B"), (999, "999 B"), (1000, "1.0 kB"), (1.5e9, "1.5 GB"), (8e16, "80.0 PB"),
     (9.2e21, "9.2 ZB"), (3e24, "3000.0 ZB")],
)  # fmt: skip
def test_human_bytes(n: float, text: str) -> None:
    assert stream.human_bytes(n) == text

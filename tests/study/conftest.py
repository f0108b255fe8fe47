"""Fixtures of the study tests: the plan keys of the commands, a small plan."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.dataset as ds
import pytest

from vmj.study.keys import plan_schema
from vmj.study.plan import Schema

#: a small Fig. 5 plan: 2 memories x 2 types x 2 fractions, LLS / BW x K = 20, 40
SMALL_PLAN = """
[memory]
n = 150
seed = [1, 2]
noise_px = 1.0
[queries]
n = 30
seed = 5
noise_px = 1.0
reference = "exact"
[corrupt]
type = ["occlusion", "mistracking"]
fraction = [0.0, 0.3]
seed = 3
[estimate]
estimator = ["lls", "irls-bw"]
k = [20, 40]
"""


@pytest.fixture(scope="session")
def schema() -> Schema:
    return plan_schema()


@pytest.fixture
def small_plan(tmp_path: Path) -> Path:
    path = tmp_path / "plan.toml"
    path.write_text(SMALL_PLAN)
    return path


def dataset(root: Path) -> pa.Table:
    """The rows of a sweep directory, in a fixed order (as a reader sees them)."""
    t = ds.dataset(root / "results", format="parquet", partitioning="hive").to_table()
    keys = [c for c in ("cell", "estimator", "k", "query") if c in t.column_names]
    return t.sort_by([(c, "ascending") for c in keys])

"""A sweep computes what the same commands compute by hand, once, and resumes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from tests.conftest import RunVmj
from tests.study.conftest import SMALL_PLAN, dataset
from vmj.data import io
from vmj.errors import VmjError
from vmj.study.plan import Schema
from vmj.study.sweep import load, sweep


def _by_hand(vmj: RunVmj, tmp: Path, mem_seed: int, kind: str, fraction: float) -> pa.Table:
    """The cell's results through vmj collect, corrupt and estimate, files between."""
    mem, qry = tmp / f"m{mem_seed}.parquet", tmp / "q.parquet"
    assert (
        vmj("collect", "--n", 150, "--seed", mem_seed, "--noise-px", 1.0, "-o", mem, "-q").code == 0
    )
    assert vmj("collect", "--n", 30, "--seed", 5, "--noise-px", 1.0, "--reference", "exact",
               "-o", qry, "-q").code == 0  # fmt: skip
    bad, out = tmp / "c.parquet", tmp / "r.parquet"
    r = vmj("corrupt", mem, "--type", kind, "--fraction", fraction, "--seed", 3, "-o", bad, "-q")
    assert r.code == 0, r.err
    r = vmj("estimate", bad, "--queries", qry, "--estimator", "lls,irls-bw", "--k", "20,40",
            "-o", out, "-q")  # fmt: skip
    assert r.code == 0, r.err
    return pq.read_table(out)


def test_cells_equal_the_commands_by_hand(
    tmp_path: Path, vmj: RunVmj, schema: Schema, small_plan: Path
) -> None:
    out = tmp_path / "sweep"
    summary = sweep(load(small_plan, schema), out)
    assert (summary.cells, summary.computed, summary.skipped) == (8, 8, 0)
    # shared work: two memories and one query set collected; one search per memory
    assert len(list((out / "inputs").glob("memory-*.parquet"))) == 2
    assert len(list((out / "inputs").glob("queries-*.parquet"))) == 1
    t = dataset(out)
    assert t.num_rows == 8 * 2 * 2 * 30
    # (2, mistracking, 0.0) has the numbers of (2, occlusion, 0.0): one estimate serves both
    for mem_seed, kind, fraction in [(1, "occlusion", 0.3), (2, "mistracking", 0.3),
                                     (2, "occlusion", 0.0), (2, "mistracking", 0.0)]:  # fmt: skip
        cell = f"memory_seed={mem_seed}/corrupt_type={kind}/corrupt_fraction={fraction!r}"
        files = list((out / "results" / cell).glob("part-*.parquet"))
        assert len(files) == 1
        got = pq.read_table(files[0])
        assert set(got.column("cell").to_pylist()) == {cell}
        want = _by_hand(vmj, tmp_path, mem_seed, kind, fraction)
        assert got.drop(["cell"]).equals(want)  # bit-identical, every column
        assert want.column("corruption_type").to_pylist()[0] == kind
    # the partition columns as a reader sees them
    sel = t.filter(pa.compute.equal(t.column("memory_seed"), 2))
    assert sel.num_rows == 4 * 120
    assert set(t.column("corrupt_type").to_pylist()) == {"occlusion", "mistracking"}
    prov = json.loads((out / "sweep.json").read_text())
    assert prov["partition_schema"] == {"memory_seed": "int64", "corrupt_type": "string",
                                        "corrupt_fraction": "float64"}  # fmt: skip
    assert prov["plan"]["corrupt"]["fraction"] == [0.0, 0.3] and prov["complete"] is True
    assert (out / "plan.toml").read_text() == SMALL_PLAN


def test_resume_force_and_another_plan(tmp_path: Path, schema: Schema, small_plan: Path) -> None:
    out = tmp_path / "sweep"
    loaded = load(small_plan, schema)
    sweep(loaded, out)
    first = dataset(out)
    files = sorted((out / "results").rglob("*.parquet"))
    stamps = [f.stat().st_mtime_ns for f in files]
    again = sweep(loaded, out)
    assert (again.computed, again.skipped) == (0, 8)
    assert [f.stat().st_mtime_ns for f in files] == stamps  # nothing rewritten
    # a lost cell is computed again, and only it; so is a part file cut short (a copy or a
    # disk that failed) or one without its provenance: checked when the sweep resumes
    files[3].unlink()
    files[5].write_bytes(files[5].read_bytes()[: files[5].stat().st_size // 2])
    pq.write_table(pq.read_table(files[6]).replace_schema_metadata({}), files[6])
    assert sweep(loaded, out).computed == 3
    assert dataset(out).equals(first)
    assert [f.stat().st_mtime_ns for f in files[:3]] == stamps[:3]  # the others untouched
    forced = sweep(loaded, out, force=True)
    assert forced.computed == 8 and dataset(out).equals(first)
    other = tmp_path / "other.toml"
    other.write_text(SMALL_PLAN.replace("seed = 3", "seed = 4"))
    with pytest.raises(VmjError, match="holds the results of another plan"):
        sweep(load(other, schema), out)
    replaced = sweep(load(other, schema), out, force=True)
    assert replaced.computed == 8
    assert not dataset(out).equals(first)
    assert len(list((out / "results").rglob("*.parquet"))) == 8


def test_not_a_sweep_directory(tmp_path: Path, schema: Schema, small_plan: Path) -> None:
    out = tmp_path / "full"
    out.mkdir()
    (out / "mine.txt").write_text("x")
    with pytest.raises(VmjError, match="exists and is not a vmj sweep directory"):
        sweep(load(small_plan, schema), out)
    with pytest.raises(VmjError, match=r"directory .* does not exist"):
        sweep(load(small_plan, schema), tmp_path / "no" / "dir")
    assert not (tmp_path / "no").exists()


SERVO_PLAN = """
[memory]
n = 200
seed = 1
[servo]
estimator = ["lls", "broyden"]
seed = [0, 1]
steps = 60
outliers = "occlusion:0.3@0"
"""


def test_servo_rows_equal_the_runs_by_hand(tmp_path: Path, vmj: RunVmj, schema: Schema) -> None:
    plan = tmp_path / "servo.toml"
    plan.write_text(SERVO_PLAN)
    out = tmp_path / "sweep"
    assert sweep(load(plan, schema), out).computed == 4
    t = ds.dataset(out / "results", format="parquet", partitioning="hive").to_table()
    assert t.num_rows == 4
    (memory,) = (out / "inputs").glob("memory-*.parquet")
    for est, seed in [("lls", 1), ("broyden", 0)]:
        log = tmp_path / "log.parquet"
        r = vmj("servo", "--memory", memory, "--estimator", est, "--seed", seed, "--steps", 60,
                "--outliers", "occlusion:0.3@0", "-o", log, "-q")  # fmt: skip
        assert r.code == 0, r.err
        want = io.read_provenance(log)["steps"][-1]["result"]
        row = t.filter(
            pa.compute.and_(
                pa.compute.equal(t.column("servo_estimator"), est),
                pa.compute.equal(t.column("servo_seed"), seed),
            )
        ).to_pylist()[0]
        assert row["status"] == want["status"] and row["steps"] == want["steps"]
        assert row["final_image_error_px"] == want["final_image_error_px"]
        assert row["converged"] == (want["status"] == "converged")
        np.testing.assert_array_equal([row[f"start_{j}"] for j in range(4)], want["start"])


def test_a_scenario_gives_what_the_plan_leaves_out(
    tmp_path: Path, vmj: RunVmj, schema: Schema
) -> None:
    plan = tmp_path / "scenario.toml"
    plan.write_text('[servo]\nscenario = "paper-fig8"\nestimator = "lls"\nsteps = 40\nseed = 1\n')
    out = tmp_path / "sweep"
    loaded = load(plan, schema)
    (cell,) = loaded.cells
    assert cell.servo is not None and cell.servo.options.steps == 40  # the plan's value
    assert cell.servo.options.outliers  # the scenario's 30 % occlusion from step 60
    sweep(loaded, out)
    (row,) = (
        ds.dataset(out / "results", format="parquet", partitioning="hive").to_table().to_pylist()
    )
    log = tmp_path / "log.parquet"
    r = vmj("servo", "--scenario", "paper-fig8", "--estimator", "lls", "--steps", 40, "--seed", 1,
            "-o", log, "-q")  # fmt: skip
    assert r.code == 0, r.err
    want = io.read_provenance(log)["steps"][-1]["result"]
    assert (row["status"], row["steps"]) == (want["status"], want["steps"])
    assert row["final_image_error_px"] == want["final_image_error_px"]
    assert row["memory_size_start"] == want["memory_size_start"] == 300


def test_a_cell_the_data_refuses_fails_after_the_cells_before_it(
    tmp_path: Path, schema: Schema
) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(SMALL_PLAN.replace("seed = [1, 2]", "seed = 1").replace(
        'type = ["occlusion", "mistracking"]', 'type = "occlusion"\nmarkers = [1, 9]'))  # fmt: skip
    out = tmp_path / "sweep"
    loaded = load(plan, schema)
    first = ["corrupt_markers=1/corrupt_fraction=0.0", "corrupt_markers=1/corrupt_fraction=0.3"]
    assert [c.path for c in loaded.cells][:2] == first
    with pytest.raises(VmjError, match="marker"):
        sweep(loaded, out)
    done = sorted(p.parent.relative_to(out / "results").as_posix()
                  for p in (out / "results").rglob("part-*.parquet"))  # fmt: skip
    assert done == first  # the cells before the refused one are kept


def test_cell_keys_follow_the_code(monkeypatch: pytest.MonkeyPatch) -> None:
    """A resumed sweep recomputes its cells when vmj's source changed (not only its version)."""
    from vmj.study import dataset

    key = dataset.digest({"corrupt": {"fraction": 0.1}})
    assert key == dataset.digest({"corrupt": {"fraction": 0.1}})
    assert key != dataset.digest({"corrupt": {"fraction": 0.2}})
    monkeypatch.setattr(dataset, "code_fingerprint", lambda: "another checkout")
    assert dataset.digest({"corrupt": {"fraction": 0.1}}) != key


def test_code_fingerprint_hashes_the_package_source() -> None:
    import hashlib
    from pathlib import Path

    import vmj
    from vmj.study.dataset import code_fingerprint

    root = Path(vmj.__file__).resolve().parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(path.read_bytes())
    assert code_fingerprint() == h.hexdigest()[:16]

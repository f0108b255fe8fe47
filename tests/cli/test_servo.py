"""vmj servo, servo-stats and servo-plot through the command line."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vmj.cli import main
from vmj.data import io
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import Scene

LOG_COLUMNS = {
    "step", "t", "leg", "image_error_px", "position_error_m", "cond", "memory_size",
    "estimator", "n_inliers", "iterations", "status", "n_visible", "outlier",
}  # fmt: skip

def _write_memory(path: Path, scene: Scene, n_joints: int | None = None) -> None:
    data = collect(scene, CollectOptions(n=300, seed=1))
    q = data["q"] if n_joints is None else data["q"][:, :n_joints]
    io.write_table(
        path,
        io.visual_motor_columns(q, data["s"]),
        io.provenance({"step": "collect", "scene": scene.to_dict()}),
    )


def _one_error_line(capsys: Any) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("vmj: error:")
    return err[0]


def test_cli_servo_writes_a_log(tmp_path: Path, scene: Scene, capsys: Any) -> None:
    mem = tmp_path / "memory.parquet"
    _write_memory(mem, scene)
    out = tmp_path / "run.parquet"
    png = tmp_path / "run.png"
    rc = main(["servo", "--memory", str(mem), "--estimator", "irls-gm", "--k", "200",
               "--steps", "400", "--seed", "1", "--outliers", "occlusion:0.3@60",
               "-o", str(out), "--plot", str(png)])  # fmt: skip
    assert rc == 0
    err = capsys.readouterr().err
    assert "servo irls-gm: converged" in err
    t = io.read_table(out)
    assert set(t.columns) >= LOG_COLUMNS
    step = t.provenance["steps"][-1]
    assert step["step"] == "servo" and step["result"]["status"] == "converged"
    assert step["inputs"]["memory"]["hash"] == io.file_hash(mem)
    assert t.provenance["steps"][0]["step"] == "collect"
    assert png.read_bytes()[:4] == b"\x89PNG"
    # servo-plot over the written log
    fig = tmp_path / "fig.png"
    assert main(["servo-plot", str(out), str(out), "--labels", "a,b", "-o", str(fig), "-q"]) == 0
    assert fig.stat().st_size > 1000


def test_cli_start_goal_and_estimator_names(tmp_path: Path, capsys: Any) -> None:
    out = tmp_path / "run.parquet"
    rc = main(["servo", "--estimator", "analytic", "--start", "0,0.6,0,1.3",
               "--goal", "0.03,0.62,-0.02,1.31",
               "-o", str(out), "-q"])  # fmt: skip
    assert rc == 0
    t = io.read_table(out)
    np.testing.assert_allclose(t.q[0], [0, 0.6, 0, 1.3])
    assert t.provenance["steps"][-1]["result"]["status"] == "converged"


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--outliers", "occlusion:lots@60"], "--outliers"),
        (["--outliers", "glare:0.3@60"], "unknown kind"),
        (["--estimator", "magic"], "unknown --estimator"),
        (["--goal", "0,2.5,0,1.3"], "outside its limits"),
        (["--start", "0,0.6"], "expected 4 values"),
        (["--gain", "-1"], "--gain"),
    ],
)
def test_cli_errors_are_one_line(tmp_path: Path, capsys: Any, args: list[str], match: str) -> None:
    rc = main(["servo", "-o", str(tmp_path / "run.parquet"), *args])
    assert rc == 2
    assert match in _one_error_line(capsys)
    assert not (tmp_path / "run.parquet").exists()


def test_cli_memory_mismatch(tmp_path: Path, scene: Scene, capsys: Any) -> None:
    mem = tmp_path / "m3.parquet"
    _write_memory(mem, scene, n_joints=3)
    rc = main(["servo", "--memory", str(mem), "-o", str(tmp_path / "run.parquet")])
    assert rc == 2
    assert "N=3 joints" in _one_error_line(capsys)
    rc = main(
        [
            "servo",
            "--memory",
            str(tmp_path / "missing.parquet"),
            "-o",
            str(tmp_path / "run.parquet"),
        ]
    )
    assert rc == 2
    assert "no such file" in _one_error_line(capsys)


def test_cli_servo_stats_tiny(tmp_path: Path, capsys: Any) -> None:
    out = tmp_path / "stats.parquet"
    md = tmp_path / "stats.md"
    rc = main(["servo-stats", "--trials", "2", "--estimators", "analytic,broyden",
               "--conditions", "none", "--memory-n", "0", "--steps", "80", "--jobs", "1",
               "-o", str(out), "--table", str(md), "-q"])  # fmt: skip
    assert rc == 0
    import pyarrow.parquet as pq  # a results table, not a visual-motor file

    table = pq.read_table(out).to_pydict()
    assert len(table["status"]) == 4 and set(table["estimator"]) == {"analytic", "broyden"}
    text = md.read_text()
    assert text.startswith("# Servo statistics") and "| none | broyden | 2 |" in text
    rc = main(["servo-stats", "--estimators", "lls,magic", "-o", str(out)])
    assert rc == 2
    assert "magic" in _one_error_line(capsys)

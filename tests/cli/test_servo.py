"""``vmj servo`` through the command line: a run, its options, its errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.conftest import RunVmj
from vmj.data import io
from vmj.servo import loop
from vmj.servo.options import ServoOptions
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import Scene

LOG_COLUMNS = {
    "step", "t", "leg", "image_error_px", "position_error_m", "cond", "memory_size",
    "estimator", "n_inliers", "iterations", "status", "n_visible", "outlier",
}  # fmt: skip
HELP = "(see 'vmj servo --help')"


def write_memory(path: Path, scene: Scene, n_joints: int | None = None) -> None:
    data = collect(scene, CollectOptions(n=300, seed=1))
    q = data["q"] if n_joints is None else data["q"][:, :n_joints]
    io.write_table(
        path,
        io.visual_motor_columns(q, data["s"]),
        io.provenance({"step": "collect", "scene": scene.to_dict()}),
    )


def _one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("vmj: error:") and "Traceback" not in err
    return lines[0]


def test_servo_writes_a_log(tmp_path: Path, scene: Scene, vmj: RunVmj) -> None:
    mem = tmp_path / "memory.parquet"
    write_memory(mem, scene)
    out = tmp_path / "run.parquet"
    png = tmp_path / "run.png"
    r = vmj("servo", "--memory", mem, "--estimator", "irls-gm", "--k", 200, "--steps", 400,
            "--seed", 1, "--outliers", "occlusion:0.3@60", "-o", out, "--plot", png)  # fmt: skip
    assert r.code == 0, r.err
    assert r.out == "" and "servo irls-gm: converged" in r.err and "s at 60 Hz" in r.err
    t = io.read_table(out)
    assert set(t.columns) >= LOG_COLUMNS
    step = t.provenance["steps"][-1]
    assert step["step"] == "servo" and step["result"]["status"] == "converged"
    assert step["inputs"]["memory"]["hash"] == io.file_hash(mem)
    assert t.provenance["steps"][0]["step"] == "collect"
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_start_goal_and_estimator_names(tmp_path: Path, vmj: RunVmj) -> None:
    out = tmp_path / "run.parquet"
    r = vmj("servo", "--estimator", "analytic", "--start", "0,0.6,0,1.3",
            "--goal", "0.03,0.62,-0.02,1.31", "-o", out, "-q")  # fmt: skip
    assert (r.code, r.err) == (0, "")
    t = io.read_table(out)
    np.testing.assert_allclose(t.q[0], [0, 0.6, 0, 1.3])
    assert t.provenance["steps"][-1]["result"]["status"] == "converged"


def test_estimator_options_reach_the_run(
    tmp_path: Path, vmj: RunVmj, monkeypatch: pytest.MonkeyPatch
) -> None:
    """--tol, --max-iter and --backend (ServoOptions fields no option reached before)."""
    seen: list[ServoOptions] = []
    real = loop.servo

    def spy(scene: Scene, opts: ServoOptions, *args: Any, **kwargs: Any) -> loop.ServoResult:
        seen.append(opts)
        return real(scene, opts, *args, **kwargs)

    monkeypatch.setattr(loop, "servo", spy)
    out = tmp_path / "run.parquet"
    args = ("servo", "--estimator", "irls-gm", "--steps", 15, "--seed", 1, "-o", out, "-q")
    assert vmj(*args, "--tol", 0.5, "--max-iter", 1, "--backend", "numpy").code == 0
    assert (seen[0].tol, seen[0].max_iter, seen[0].backend) == (0.5, 1, "numpy")
    t = io.read_table(out)
    options = t.provenance["steps"][-1]["options"]
    assert (options["tol"], options["max_iter"], options["backend"]) == (0.5, 1, "numpy")
    assert options == {**ServoOptions().to_dict(), "estimator": "irls-gm", "steps": 15,
                       "seed": 1, "tol": 0.5, "max_iter": 1, "backend": "numpy"}  # fmt: skip
    estimated = np.asarray(t.columns["iterations"])[:-1]  # the last row has no estimate
    assert estimated.size == 15 and set(estimated.tolist()) == {1}
    # --model reaches the memory estimator
    assert vmj(*args, "--model", "affine").code == 0
    assert seen[1].model == "affine"
    assert io.read_table(out).provenance["steps"][-1]["options"]["model"] == "affine"
    seen.pop()
    # the defaults: IRLS iterates to convergence
    assert vmj(*args).code == 0
    assert (seen[1].tol, seen[1].max_iter, seen[1].backend) == (1e-6, 100, "auto")
    assert np.asarray(io.read_table(out).columns["iterations"])[:-1].max() > 1


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["--estimator", "lls,irls-gm"],
         f"--estimator: vmj servo runs one estimator, got 2 (lls,irls-gm) {HELP}"),
        (["--k", "100,200"], f"--k: vmj servo runs one K, got 2 (100,200) {HELP}"),
        (["--k", "100,,200"], f"--k: empty item in '100,,200' {HELP}"),
        (["--estimator", ""], f"--estimator: expected a comma list, got an empty string {HELP}"),
        (["--k", 3], "--k must be at least 4, the number of joints"),
        (["--estimator", "magic"], "--estimator must be one of lls, irls-ls"),
        (["--outliers", "occlusion:lots@60"], "--outliers: expected KIND:FRACTION@STEP"),
        (["--outliers", "glare:0.3@60"], "--outliers: unknown kind 'glare'"),
        (["--goal", "0,2.5,0,1.3"], "--goal: joint 2 = 2.5 rad is outside its limits"),
        (["--start", "0,0.6"], "--start: expected 4 joint values, got 2"),
        (["--start", "0,0.6,,1"], f"--start: empty item in '0,0.6,,1' {HELP}"),
        (["--gain", -1], "--gain must be a finite number > 0, got -1.0"),
        (["--tol", -1], "--tol must be a finite number >= 0, got -1.0"),
        (["--max-iter", 0], "--max-iter must be an integer >= 1, got 0"),
        (["--alpha", 2], "--alpha must be a finite number in (0, 1], got 2.0"),
        (["--nominal", "0,0.6"], "--nominal must be 4 finite values"),
        (["--backend", "gpu"], "Invalid value for '--backend'"),
        (["--source", "radar"], "Invalid value for '--source'"),
        (["--model", "magic"], "Invalid value for '--model'"),
        (["--model", "auto"], "model=auto chooses the local model on the starting memory, and "
                              "this run has none"),
    ],
)  # fmt: skip
def test_errors_are_one_line(tmp_path: Path, vmj: RunVmj, args: list[object], line: str) -> None:
    r = vmj("servo", "-o", tmp_path / "run.parquet", *args)
    assert r.code == 2 and r.out == ""
    assert _one_error_line(r.err).startswith(f"vmj: error: {line}")
    assert not (tmp_path / "run.parquet").exists()


def test_memory_mismatch(tmp_path: Path, scene: Scene, vmj: RunVmj) -> None:
    mem = tmp_path / "m3.parquet"
    write_memory(mem, scene, n_joints=3)
    r = vmj("servo", "--memory", mem, "-o", tmp_path / "run.parquet")
    assert r.code == 2
    assert "N=3 joints" in _one_error_line(r.err)
    r = vmj("servo", "--memory", tmp_path / "missing.parquet", "-o", tmp_path / "run.parquet")
    assert r.code == 2
    assert "no such file" in _one_error_line(r.err)


# ----------------------------------------------------------------------------- issue 9


def test_json_summary_matches_the_log(tmp_path: Path, vmj: RunVmj) -> None:
    import json

    out = tmp_path / "run.parquet"
    r = vmj("servo", "--estimator", "analytic", "--seed", 2, "--control", "robust",
            "--measurement-outliers", "mistracking:0.2@0", "-o", out, "--json", "-q")  # fmt: skip
    assert r.code == 0 and r.err == ""
    summary = json.loads(r.out)  # one document, nothing else on stdout
    t = io.read_table(out)
    cols = t.columns
    result = t.provenance["steps"][-1]["result"]
    assert summary["status"] == result["status"] == "converged"
    assert summary["steps"] == int(np.count_nonzero(cols["status"] != -1))
    assert summary["final_image_error_px"] == float(cols["image_error_px"][-1])
    assert summary["final_position_error_m"] == float(cols["position_error_m"][-1])
    assert summary["log_rows"] == len(cols["step"])
    assert summary["measurement_outliers"] == int(cols["measurement_outlier"].sum())
    assert (summary["estimator"], summary["control"], summary["seed"]) == ("analytic", "robust", 2)
    assert summary["scenario"] is None and summary["wall_time_s"] > 0
    assert summary["corrupted_memory_rows"] == result["corrupted_memory_rows"]
    assert list(summary) == _documented_json_keys()


def _documented_json_keys() -> list[str]:
    """The keys docs/servo.md lists for ``--json`` (the paragraph before "Exit status")."""
    import re

    doc = (Path(__file__).parents[2] / "docs" / "servo.md").read_text()
    section = doc.split("## JSON summary", 1)[1]
    listed = section.split("prints one JSON object", 1)[1].split("Exit status", 1)[0]
    return re.findall(r"`([a-z_]+)`", listed)


def test_require_converged_sets_the_exit_status(tmp_path: Path, vmj: RunVmj) -> None:
    out = tmp_path / "run.parquet"
    args = ("servo", "--estimator", "analytic", "--steps", 3, "-o", out, "-q")
    assert vmj(*args).code == 0  # max_steps, but the run completed
    assert vmj(*args, "--require-converged").code == 1 and out.exists()
    assert vmj("servo", "--estimator", "analytic", "-o", out, "-q", "--require-converged").code == 0


def test_scenarios_listed_and_overridden(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("servo", "--list-scenarios")
    names = [line.split("\t")[0] for line in r.out.splitlines()]
    assert r.code == 0 and {"default", "marker-leaves", "paper-fig7", "paper-fig8"} <= set(names)
    out = tmp_path / "run.parquet"
    r = vmj("servo", "--scenario", "paper-fig8", "--estimator", "analytic", "--steps", 30,
            "-o", out, "-q")  # fmt: skip
    assert r.code == 0, r.err
    step = io.read_table(out).provenance["steps"][-1]
    opts = step["options"]
    assert (opts["gain"], opts["max_step"], opts["outliers"]) == (0.05, 0.005, ["occlusion:0.3@60"])
    assert (opts["estimator"], opts["steps"]) == ("analytic", 30)  # given here: they win
    assert step["scenario"] == "paper-fig8"
    assert step["inputs"]["memory"]["babbled"] == 300


def test_a_scenario_file_of_ones_own(tmp_path: Path, vmj: RunVmj) -> None:
    mine = tmp_path / "mine.toml"
    mine.write_text(
        'description = "mine"\n[servo]\nestimator = "analytic"\ngain = 0.5\n[poses]\n'
        "start = [0.02, 0.6, 0.01, 1.3]\ngoal = [-0.02, 0.58, 0.0, 1.28]\n"
    )
    out = tmp_path / "run.parquet"
    r = vmj("servo", "--scenario", mine, "-o", out, "-q")
    assert r.code == 0, r.err
    result = io.read_table(out).provenance["steps"][-1]["result"]
    assert result["start"] == [0.02, 0.6, 0.01, 1.3] and result["status"] == "converged"
    bad = tmp_path / "bad.toml"
    bad.write_text("[servo]\nspeed = 3\n")
    r = vmj("servo", "--scenario", bad, "-o", out)
    assert r.code == 2 and "unknown key 'speed' in [servo]" in _one_error_line(r.err)
    bad.write_text("[servo\n")
    assert "is not valid TOML" in _one_error_line(vmj("servo", "--scenario", bad, "-o", out).err)
    line = _one_error_line(vmj("servo", "--scenario", "nope", "-o", out).err)
    assert line.startswith(
        "vmj: error: unknown scenario 'nope'; choose default, large-motion, large-motion-iiwa, "
        "large-motion-panda, large-motion-ur5e, large-motion-wam4, large-motion-xarm6, "
        "marker-leaves, moving-target, "
    )


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--plot", "{out}"], "are the same file"),
        (["--plot", "{dir}/fig.jpg"], "unknown figure format ('.jpg')"),
        (["--steps", 10**9], "--steps must be an integer in [0, 1000000], got 1000000000"),
        (["--control", "fancy"], "Invalid value for '--control'"),
        (["--measurement-outliers", "glare:0.3@0"], "--measurement-outliers: unknown kind"),
        (["--reset-at", 40, "--legs", 2], "--reset-at must be 0 when legs > 1"),
    ],
)
def test_issue_9_errors_are_one_line(
    tmp_path: Path, vmj: RunVmj, args: list[Any], words: str
) -> None:
    out = tmp_path / "run.parquet"
    typed = [str(a).format(out=out, dir=tmp_path) for a in args]
    r = vmj("servo", "--estimator", "analytic", "-o", out, *typed)
    assert r.code == 2 and words in _one_error_line(r.err), r.err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("suffix", [pytest.param(".svg", marks=pytest.mark.slow), ".pdf"])
def test_plot_format_from_the_suffix(tmp_path: Path, vmj: RunVmj, suffix: str) -> None:
    out, fig = tmp_path / "run.parquet", tmp_path / f"fig{suffix}"
    r = vmj("servo", "--estimator", "analytic", "-o", out, "--plot", fig, "-q")
    assert r.code == 0, r.err
    head = fig.read_bytes()[:5]
    assert head == (b"%PDF-" if suffix == ".pdf" else b"<?xml")


def test_a_live_tracker_reports_its_natural_outliers(tmp_path: Path, vmj: RunVmj) -> None:
    out = tmp_path / "run.parquet"
    r = vmj("servo", "--source", "image", "--tracker", "klt", "--estimator", "analytic",
            "--max-step", 0.005, "--steps", 40, "--json", "-o", out)  # fmt: skip
    assert r.code == 0, r.err
    doc = json.loads(r.out)
    assert doc["status"] == "converged" and doc["tracker"] == "klt"
    counts = doc["natural_outliers"]["counts"]
    # one frame a step (and the first): every marker-frame labelled
    assert sum(counts.values()) == 8 * doc["log_rows"] and counts["ok"] > 0


def test_a_tracker_needs_the_image_source(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("servo", "--tracker", "dot", "--steps", 5, "-o", tmp_path / "run.parquet")
    assert r.code == 2 and "tracker 'dot' tracks rendered frames" in r.err, r.err

"""``model="auto"`` in the closed loop: the local model chosen once on the starting memory."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tests.conftest import RunVmj
from vmj._types import Array
from vmj.errors import VmjError
from vmj.estimation.kselect import select_k
from vmj.servo.loop import servo
from vmj.servo.options import ServoOptions
from vmj.servo.sources import choose_model, memory_estimator
from vmj.servo.stats import StatsOptions, choose_models, run_stats
from vmj.servo.stats_options import Condition
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import Scene


def _synthetic(curved: bool) -> tuple[Array, Array]:
    """400 pairs of 4 joints and 16 features: exactly linear, or with square and cross terms."""
    rng = np.random.default_rng(0)
    Q = rng.uniform(-0.3, 0.3, (400, 4))
    S = Q @ rng.normal(0.0, 100.0, (16, 4)).T
    if curved:
        S = S + (Q**2) @ rng.normal(0.0, 300.0, (16, 4)).T + 200.0 * (Q[:, :1] * Q[:, 1:2])
    return Q, S


@pytest.fixture(scope="module")
def memory(scene: Scene) -> tuple[Array, Array]:
    data = collect(scene, CollectOptions(n=300, seed=3))
    return data["q"], data["s"]


@pytest.mark.parametrize(("curved", "model"), [(False, "linear"), (True, "quadratic")])
def test_the_choice_finds_the_model_of_noise_free_data(curved: bool, model: str) -> None:
    Q, S = _synthetic(curved)
    opts, est, choice = choose_model(ServoOptions(estimator="lls", k=50, model="auto"), (Q, S))
    assert est is None and choice is not None
    assert opts.model == choice.model == model and opts.estimator == "lls" and opts.k == 50
    losses = choice.model_losses
    assert set(losses) == {"linear:50", "affine:50", "quadratic:50"}
    if curved:  # the curvature terms predict the held-out differences best
        assert losses["quadratic:50"] < 0.8 * min(losses["linear:50"], losses["affine:50"])
    else:  # every model fits exactly: the tie goes to the simplest
        assert max(losses.values()) < 1e-9


def test_a_run_with_auto_is_the_run_with_the_chosen_model(
    scene: Scene, memory: tuple[Array, Array]
) -> None:
    base = ServoOptions(estimator="lls", k=50, steps=25, seed=4)
    auto = servo(scene, replace(base, model="auto"), memory=memory)
    expect = select_k({"method": "lls", "k": 50, "model": "auto"}, *memory, ks=(50,))
    assert auto.summary["model"] == expect.model == "quadratic"
    assert auto.summary["model_choice"] == expect.to_dict()
    given = servo(scene, replace(base, model="quadratic"), memory=memory)
    assert "model" not in given.summary
    assert auto.log.keys() == given.log.keys()
    for name, column in given.log.items():
        np.testing.assert_array_equal(auto.log[name], column, err_msg=name)


def test_a_given_estimator_gets_the_chosen_model_on_a_copy(memory: tuple[Array, Array]) -> None:
    from vmj.estimation.estimator import LocalJacobianEstimator

    mine = LocalJacobianEstimator("lls", k=50)
    _, est, choice = choose_model(ServoOptions(model="auto"), memory, mine)
    assert est is not None and est is not mine and choice is not None
    assert (est.model, est.k, mine.model) == (choice.model, 50, "linear")


def test_sources_without_a_memory_ignore_auto(scene: Scene) -> None:
    opts = ServoOptions(estimator="analytic", model="auto", steps=5)
    assert choose_model(opts, None) == (opts, None, None)
    assert "model" not in servo(scene, opts).summary


@pytest.mark.parametrize(
    ("rows", "words"),
    [
        (None, "model=auto chooses the local model on the starting memory, and this run has none"),
        (55, "it needs a memory of at least 59 pairs; this one has P=55"),
    ],
)
def test_auto_needs_a_memory_to_choose_on(
    scene: Scene, memory: tuple[Array, Array], rows: int | None, words: str
) -> None:
    mem = None if rows is None else (memory[0][:rows], memory[1][:rows])
    with pytest.raises(VmjError, match=words):
        servo(scene, ServoOptions(estimator="lls", k=50, model="auto", steps=5), memory=mem)
    with pytest.raises(VmjError, match="chosen on the memory first"):
        memory_estimator(ServoOptions(model="auto"))


def test_stats_choose_once_and_record_the_model_of_each_trial(
    scene: Scene, memory: tuple[Array, Array]
) -> None:
    opts = StatsOptions(
        trials=2,
        estimators=("analytic", "lls"),
        conditions=(Condition(),),
        base=ServoOptions(k=50, steps=10, model="auto"),
    )
    models = choose_models(scene, memory, opts)
    assert list(models) == ["lls"] and models["lls"].model == "quadratic"
    results = run_stats(scene, memory, opts, models=models)
    assert [(r["estimator"], r["model"]) for r in results] == [
        ("analytic", ""),
        ("analytic", ""),
        ("lls", "quadratic"),
        ("lls", "quadratic"),
    ]
    fixed = run_stats(scene, memory, replace(opts, base=replace(opts.base, model="quadratic")))
    assert [r["steps"] for r in fixed] == [r["steps"] for r in results]
    # every run ends at the step limit: the final errors tell the models apart
    errors = [r["final_image_error_px"] for r in results]
    assert [r["final_image_error_px"] for r in fixed] == errors
    linear = run_stats(scene, memory, replace(opts, base=replace(opts.base, model="linear")))
    assert [r["final_image_error_px"] for r in linear][2:] != errors[2:]
    assert "model" not in fixed[0]
    assert (
        choose_models(scene, memory, replace(opts, base=replace(opts.base, model="linear"))) == {}
    )


def test_servo_stats_records_the_choice(tmp_path: Path, vmj: RunVmj) -> None:
    out, md = tmp_path / "s.parquet", tmp_path / "s.md"
    r = vmj("servo-stats", "--trials", 1, "--estimator", "lls", "--model", "auto",
            "--conditions", "none", "--memory-n", 300, "--steps", 5, "--k", 50, "--jobs", 1,
            "-o", out, "--table", md, "-q")  # fmt: skip
    assert (r.code, r.err) == (0, "")
    step = json.loads(pq.read_schema(out).metadata[b"vmj"])["steps"][-1]
    assert step["options"]["servo_options"]["model"] == "auto"
    chosen = step["model_auto"]["lls"]["model"]
    assert pq.read_table(out).column("model").to_pylist() == [chosen]
    assert f"Model auto, chosen on the starting memory with K = 50: lls {chosen}." in md.read_text()
    r = vmj("servo-stats", "--trials", 1, "--estimator", "lls", "--model", "auto",
            "--memory-n", 0, "-o", tmp_path / "none.parquet", "-q")  # fmt: skip
    assert r.code == 2 and r.err.startswith("vmj: error: model=auto chooses the local model")
    assert len(r.err.splitlines()) == 1 and not (tmp_path / "none.parquet").exists()

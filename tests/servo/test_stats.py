"""Servo statistics (vmj.servo.stats): paired trials, jobs, legs, the table, the options."""

from __future__ import annotations

import dataclasses
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from vmj._types import Array
from vmj.errors import ParameterError
from vmj.servo.options import ESTIMATORS, InputError, ServoOptions, parse_outliers
from vmj.servo.stats import (
    STATS_CONSTRAINTS,
    StatsOptions,
    markdown_table,
    parse_conditions,
    run_stats,
    summarise,
    trial_seed,
    wilson_interval,
)
from vmj.servo.stats_options import Condition
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import Scene


@pytest.fixture(scope="module")
def memory(scene: Scene) -> tuple[Array, Array]:
    data = collect(scene, CollectOptions(n=500, seed=3))
    return data["q"], data["s"]


@pytest.mark.slow
def test_stats_are_paired_and_independent_of_jobs(
    scene: Scene, memory: tuple[Array, Array]
) -> None:
    opts = StatsOptions(
        trials=2,
        estimators=("analytic", "lls"),
        conditions=(Condition(), Condition(parse_outliers("occlusion:0.3@0"))),
        seed=5,
        base=ServoOptions(steps=60),
    )
    one = run_stats(scene, memory, opts)
    two = run_stats(scene, memory, replace(opts, jobs=2))
    assert one == two
    assert len(one) == 8
    assert one[0]["trial_seed"] == trial_seed(5, 0)
    # every estimator and condition sees the same start/goal pairs
    starts = {(r["trial"], tuple(r["start"])) for r in one}
    assert len(starts) == 2
    rows = summarise(one)
    assert {(r["estimator"], r["condition"]) for r in rows} == {
        ("analytic", "none"), ("lls", "none"),
        ("analytic", "occlusion:0.3@0"), ("lls", "occlusion:0.3@0"),
    }  # fmt: skip
    table = markdown_table(rows)
    assert "| none | plain | analytic | 2 | 100 % | 34-100 % |" in table


def test_stats_with_legs(scene: Scene) -> None:
    opts = StatsOptions(
        trials=2,
        estimators=("analytic",),
        conditions=(Condition(),),
        base=ServoOptions(steps=100, legs=2),
    )
    results = run_stats(scene, None, opts)
    assert all(r["converged"] for r in results)
    assert all(r["first_leg_steps"] > 0 and r["last_leg_steps"] > 0 for r in results)
    assert all(r["steps"] == r["first_leg_steps"] + r["last_leg_steps"] for r in results)
    table = markdown_table(summarise(results), legs=2)
    assert "median steps, leg 1 | median steps, last leg |" in table


def test_trial_seeds_are_fixed() -> None:
    seeds = [trial_seed(0, i) for i in range(5)]
    assert len(set(seeds)) == 5 and all(0 <= s < 2**32 for s in seeds)
    assert seeds[0] == int(np.random.SeedSequence([0, 0]).generate_state(1)[0])
    assert trial_seed(1, 0) != seeds[0]


def test_parse_conditions() -> None:
    assert parse_conditions("none; occlusion:0.3@0") == (
        Condition(),
        Condition(parse_outliers("occlusion:0.3@0")),
    )
    (c,) = parse_conditions("occlusion:0.3@60, live:mistracking:0.3@0,LIVE:frame:0.1@5")
    assert c.outliers == parse_outliers("occlusion:0.3@60")
    assert c.measurement_outliers == parse_outliers("mistracking:0.3@0,frame:0.1@5")
    assert str(c) == "occlusion:0.3@60,live:mistracking:0.3@0,live:frame:0.1@5"
    assert parse_conditions(str(c)) == (c,)
    with pytest.raises(ParameterError, match=r"^conditions must be at least one condition"):
        parse_conditions(" ; ")
    with pytest.raises(InputError, match=r"^conditions: unknown kind 'glare'"):
        parse_conditions("none;glare:0.3@0")


@pytest.mark.parametrize(
    ("change", "param", "words"),
    [
        ({"trials": 0}, "trials", "an integer >= 1, got 0"),
        ({"trials": 2.0}, "trials", "an integer >= 1, got 2.0"),
        ({"jobs": 0}, "jobs", "an integer >= 1, got 0"),
        ({"seed": -1}, "seed", "an integer >= 0, got -1"),
        ({"estimators": ["lls"]}, "estimators", "a tuple, got ['lls']"),
        ({"estimators": ()}, "estimators", "at least one estimator, got ()"),
        ({"estimators": ("lls", "magic")}, "estimators", "one of lls, irls-ls"),
        ({"conditions": ()}, "conditions", "at least one condition, got ()"),
        ({"base": ServoOptions(gain=0.0)}, "gain", "a finite number > 0, got 0.0"),
        ({"base": ServoOptions(k=2)}, "k", "got 2"),
    ],
)
def test_options_rules_name_the_parameter(change: dict[str, Any], param: str, words: str) -> None:
    opts = replace(StatsOptions(), **change)
    with pytest.raises(ParameterError) as info:
        opts.validate(4)
    assert info.value.param == param
    assert str(info.value).startswith(f"{param} must be ")
    assert words in str(info.value)


def test_every_option_has_a_rule() -> None:
    assert list(STATS_CONSTRAINTS) == [f.name for f in dataclasses.fields(StatsOptions)]
    StatsOptions(estimators=ESTIMATORS).validate(4)


def test_summary_and_table_from_results() -> None:
    def trial(est: str, status: str, steps: int, err_m: float) -> dict[str, Any]:
        return {
            "estimator": est, "condition": "none", "condition_index": 0, "control": "plain",
            "status": status,
            "converged": status == "converged", "steps": steps, "first_leg_steps": steps,
            "last_leg_steps": steps, "final_position_error_m": err_m,
            "frames": steps + 8, "start_error_px": 100.0 + steps,  # 2N = 8 probing frames
        }  # fmt: skip

    results = [
        trial("lls", "converged", 10, 0.001),
        trial("lls", "converged", 30, 0.002),
        trial("lls", "diverged", 5, 0.1),
        trial("lls", "max_steps", 400, 0.05),
    ]
    (row,) = summarise(results)
    assert row["trials"] == 4 and row["success_rate"] == 0.5
    assert row["median_steps"] == 20.0  # over the converged trials only
    assert row["median_frames"] == 28.0  # the probing frames counted
    assert row["median_start_error_px"] == 120.0  # over all trials
    assert row["median_final_position_error_mm"] == pytest.approx(26.0)  # over all trials
    assert (row["converged"], row["diverged"], row["lost"], row["max_steps"]) == (2, 1, 0, 1)
    table = markdown_table([row])
    # Wilson 95 %: 2 of 4 -> [0.150, 0.850]
    assert (row["success_low"], row["success_high"]) == pytest.approx((0.15004, 0.84996), abs=1e-5)
    assert table.splitlines()[2] == (
        "| none | plain | lls | 4 | 50 % | 15-85 % | 28 | 2 / 1 / 0 / 1 | 26.00 |"
    )
    none = summarise([trial("rls", "lost", 3, 0.2)])
    assert "| none | plain | rls | 1 | 0 % | 0-79 % | - |" in markdown_table(none)


@pytest.mark.parametrize(("k", "n"), [(0, 10), (3, 10), (10, 10), (57, 100), (1, 1), (99, 100)])
def test_wilson_interval_agrees_with_statsmodels(k: int, n: int) -> None:
    from statsmodels.stats.proportion import proportion_confint

    low, high = proportion_confint(k, n, alpha=0.05, method="wilson")
    assert wilson_interval(k, n) == pytest.approx((low, high), abs=1e-12)


def test_controls_are_a_grid_axis_with_paired_trials(
    scene: Scene, memory: tuple[Array, Array]
) -> None:
    opts = StatsOptions(
        trials=3,
        estimators=("irls-gm",),
        conditions=parse_conditions("live:mistracking:0.3@0"),
        controls=("plain", "robust"),
        base=ServoOptions(steps=150),
    )
    results = run_stats(scene, memory, opts)
    assert [(r["control"], r["trial"]) for r in results] == [
        ("plain", 0), ("plain", 1), ("plain", 2), ("robust", 0), ("robust", 1), ("robust", 2),
    ]  # fmt: skip
    assert [r["start"] for r in results[:3]] == [r["start"] for r in results[3:]]
    rows = summarise(results)
    assert [(r["control"], r["trials"]) for r in rows] == [("plain", 3), ("robust", 3)]
    with pytest.raises(ParameterError, match=r"^controls must be one of plain, robust"):
        replace(opts, controls=("plain", "fancy")).validate(4)


@pytest.mark.slow
def test_an_interrupt_terminates_the_workers(scene: Scene) -> None:
    """Ctrl-C (here raised by the progress callback) ends the pool at once: no worker
    is left to finish its tasks."""
    import multiprocessing

    opts = StatsOptions(
        trials=40, estimators=("analytic",), conditions=(Condition(),), jobs=2,
        base=ServoOptions(steps=50),
    )  # fmt: skip

    def interrupt(_: int) -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_stats(scene, None, opts, progress=interrupt)
    assert multiprocessing.active_children() == []

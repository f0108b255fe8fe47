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
)
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import Scene


@pytest.fixture(scope="module")
def memory(scene: Scene) -> tuple[Array, Array]:
    data = collect(scene, CollectOptions(n=500, seed=3))
    return data["q"], data["s"]


def test_stats_are_paired_and_independent_of_jobs(
    scene: Scene, memory: tuple[Array, Array]
) -> None:
    opts = StatsOptions(
        trials=2,
        estimators=("analytic", "lls"),
        conditions=((), parse_outliers("occlusion:0.3@0")),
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
    assert "| none | analytic | 2 | 100 % |" in table


def test_stats_with_legs(scene: Scene) -> None:
    opts = StatsOptions(
        trials=2, estimators=("analytic",), conditions=((),), base=ServoOptions(steps=100, legs=2)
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
    assert parse_conditions("none; occlusion:0.3@0") == ((), parse_outliers("occlusion:0.3@0"))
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
            "estimator": est, "condition": "none", "condition_index": 0, "status": status,
            "converged": status == "converged", "steps": steps, "first_leg_steps": steps,
            "last_leg_steps": steps, "final_position_error_m": err_m,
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
    assert row["median_final_position_error_mm"] == pytest.approx(26.0)  # over all trials
    assert (row["converged"], row["diverged"], row["lost"], row["max_steps"]) == (2, 1, 0, 1)
    table = markdown_table([row])
    assert table.splitlines()[2] == "| none | lls | 4 | 50 % | 20 | 2 / 1 / 0 / 1 | 26.00 |"
    none = summarise([trial("rls", "lost", 3, 0.2)])
    assert "| none | rls | 1 | 0 % | - |" in markdown_table(none)

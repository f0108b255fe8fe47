"""The loop's options: the outlier grammar, the rule table, the one K rule, the provenance."""

from __future__ import annotations

import dataclasses
from dataclasses import replace
from typing import Any

import pytest

from vmj.errors import ParameterError, VmjError
from vmj.estimation.params import METHODS, check_k
from vmj.servo.options import (
    ESTIMATORS,
    SERVO_CONSTRAINTS,
    InputError,
    OutlierSpec,
    ServoOptions,
    check_outlier_spec,
    parse_outliers,
)

# ----------------------------------------------------------------------------- outliers


def test_parse_outliers() -> None:
    assert parse_outliers(None) == ()
    assert parse_outliers("none") == ()
    assert parse_outliers("  ") == ()
    assert parse_outliers("occlusion:0.3@60") == (OutlierSpec("occlusion", 0.3, 60),)
    two = parse_outliers("occlusion:0.3@60, Mistracking:0.1@0")
    assert two == (OutlierSpec("occlusion", 0.3, 60), OutlierSpec("mistracking", 0.1, 0))
    assert [str(o) for o in two] == ["occlusion:0.3@60", "mistracking:0.1@0"]
    assert parse_outliers("occlusion:1@0") == (OutlierSpec("occlusion", 1.0, 0),)


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("occlusion", "expected KIND:FRACTION@STEP (e.g. occlusion:0.3@60), got 'occlusion'"),
        ("occlusion:0.3", "expected KIND:FRACTION@STEP"),
        ("occlusion:x@1", "expected KIND:FRACTION@STEP"),
        ("occlusion:0.3@1.5", "expected KIND:FRACTION@STEP"),
        ("smudge:0.3@1", "unknown kind 'smudge'; choose occlusion or mistracking"),
        ("occlusion:1.5@0", "the fraction must be a finite number in [0, 1], got 1.5"),
        ("occlusion:nan@0", "the fraction must be a finite number in [0, 1], got nan"),
        ("occlusion:0.3@-1", "the start step must be an integer >= 0, got -1"),
    ],
)
def test_parse_outliers_errors_name_the_parameter(text: str, problem: str) -> None:
    with pytest.raises(InputError) as info:
        parse_outliers(text)
    err = info.value
    assert isinstance(err, ParameterError) and isinstance(err, ValueError)
    assert err.param == "outliers"
    assert str(err).startswith(f"outliers: {problem}")
    # the CLI names its option instead (servo-stats: --conditions)
    assert err.message_for("--outliers").startswith(f"--outliers: {problem}")
    with pytest.raises(InputError, match=r"^conditions: "):
        parse_outliers(text, "conditions")


def test_outlier_specs_given_directly_are_checked() -> None:
    check_outlier_spec(OutlierSpec("mistracking", 0.0, 0))
    with pytest.raises(InputError, match=r"^outliers: unknown kind 'glare'"):
        ServoOptions(outliers=(OutlierSpec("glare", 0.3, 0),)).validate()
    with pytest.raises(InputError, match=r"the fraction must be .* got -0.1"):
        ServoOptions(outliers=(OutlierSpec("occlusion", -0.1, 0),)).validate()
    bad: Any = ("occlusion:0.3@0",)  # a string is not a parsed condition
    with pytest.raises(ParameterError, match=r"^outliers must be a tuple of OutlierSpec"):
        ServoOptions(outliers=bad).validate()


# ----------------------------------------------------------------------------- the table

#: one value that breaks each field's rule, and the rule's words
BAD: dict[str, tuple[Any, str]] = {
    "estimator": ("magic", "one of lls, irls-ls"),
    "k": (0, "an integer >= 1"),
    "steps": (-1, "an integer in [0, 1000000]"),
    "seed": (-1, "an integer >= 0"),
    "gain": (-1.0, "a finite number > 0"),
    "max_step": (0.0, "a finite number > 0"),
    "threshold_px": (float("inf"), "a finite number > 0"),
    "source": ("sonar", "one of geometric, image"),
    "noise_px": (-0.5, "a finite number >= 0"),
    "outliers": ([], "a tuple"),
    "shift_px": (0, "a finite number > 0"),
    "legs": (0, "an integer >= 1"),
    "probe_step": (float("nan"), "a finite number > 0"),
    "alpha": (1.5, "a finite number in (0, 1]"),
    "rho": (0.0, "a finite number in (0, 1]"),
    "warm_start": (1, "True or False"),
    "diverge_window": (2.5, "an integer >= 1"),
    "diverge_ratio": (-2.0, "a finite number > 0"),
    "diverge_margin_px": (-1.0, "a finite number >= 0"),
    "detect_divergence": ("yes", "True or False"),
    "diverge_min_memory": (-1, "an integer >= 0"),
    "tol": (-1e-6, "a finite number >= 0"),
    "max_iter": (0, "an integer >= 1"),
    "backend": ("cuda", "one of auto, numpy, numba"),
    "measurement_outliers": ("mistracking:0.3@0", "a tuple"),
    "control": ("fancy", "one of plain, robust"),
    "control_norm": ("l2", "one of ls, l1, huber, bw, gm, cauchy"),
    "control_scale_px": (0.0, "a finite number > 0"),
    "reset_at": (-5, "an integer in [0, 1000000]"),
    "weighting": ("row", "one of pair, marker, feature"),
    "model": ("magic", "one of linear, affine, quadratic, cubic, auto"),
    "tracker": ("sift", "one of detect, dot, template, klt"),
    "track_window": (1, "an integer in [3, 1001]"),
    "track_patch": (2, "an integer in [3, 201]"),
    "track_score": (1.5, "a finite number in [-1, 1]"),
    "track_match": ("sad", "one of ncc, ssd"),
    "track_gray": (0, "an integer in [1, 255]"),
    "track_levels": (9, "an integer in [0, 8]"),
    "track_error": (0.0, "a finite number > 0"),
    "label_px": (0.0, "a finite number > 0"),
    "distractors": (-1, "an integer in [0, 32]"),
    "occluder": ("hand", "one of none, bar, box"),
    "occluder_speed": (-1.0, "a finite number in (0, 200]"),
    "exposure_s": (2.0, "a finite number in [0, 1]"),
    "subframes": (0, "an integer in [1, 32]"),
    "noise_gray": (-1.0, "a finite number in [0, 64]"),
    "lighting": (1.0, "a finite number in [0, 0.9]"),
    "draw_arm": (1, "True or False"),
    "damping": ("-1", "auto, auto-all or a number >= 0 (px/rad)"),
    "adaptive_gain": ("4,0.4", "none or L0,LINF,SLOPE"),
    "joint_limit_gain": (-0.1, "a finite number >= 0"),
    "acceleration_limits": ("on", "True or False"),
    "process_noise": (-1.0, "a finite number >= 0"),
    "measurement_noise": (0.0, "a finite number > 0"),
    "kernel_bw": (0.0, "a finite number > 0"),
    "fpi_tol": (-0.1, "a finite number > 0"),
    "fpi_max_iter": (0, "an integer >= 1"),
    "forget": (1.5, "a finite number in (0, 1]"),
}


def test_every_field_has_one_rule() -> None:
    fields = [f.name for f in dataclasses.fields(ServoOptions)]
    assert list(SERVO_CONSTRAINTS) == fields
    assert set(BAD) == set(fields)


@pytest.mark.parametrize("name", list(BAD))
def test_each_rule_names_its_parameter(name: str) -> None:
    value, words = BAD[name]
    with pytest.raises(ParameterError) as info:
        replace(ServoOptions(), **{name: value}).validate(4)
    err = info.value
    assert err.param == name
    assert str(err).startswith(f"{name} must be {words}")
    assert str(err).endswith(f"got {value!r}")
    assert err.message_for("--" + name.replace("_", "-")).startswith(f"--{name.replace('_', '-')}")


def test_edge_values_pass() -> None:
    ok = ServoOptions(
        steps=0,
        noise_px=0.0,
        alpha=1.0,
        rho=1.0,
        diverge_margin_px=0,
        diverge_window=1,
        gain=1,  # an integer is a number
        tol=0.0,
        max_iter=1,
        backend="numpy",
        source="image",
    )
    ok.validate(4)
    for estimator in ESTIMATORS:
        replace(ok, estimator=estimator).validate(4)


def test_estimators() -> None:
    online = ("broyden", "rls", "kf", "mckf", "rmckf", "broyden-forget", "broyden-dynamic")
    assert (*METHODS, *online, "analytic") == ESTIMATORS
    assert ESTIMATORS[0] == "lls" and "irls-gm" in ESTIMATORS


# ----------------------------------------------------------------------------- K


def test_k_below_n_is_refused_with_the_estimation_rule() -> None:
    with pytest.raises(ParameterError) as ours:
        ServoOptions(k=3).validate(4)
    with pytest.raises(ParameterError) as theirs:
        check_k(3, 4)
    assert str(ours.value) == str(theirs.value)
    assert ours.value.param == "k" and "4" in str(ours.value)
    # K = N is enough (the servo used to ask for N + 1); without N only k >= 1 is checked
    ServoOptions(k=4).validate(4)
    ServoOptions(k=3).validate()
    with pytest.raises(VmjError, match=r"^k must be an integer >= 1, got 200\.0"):
        ServoOptions(k=200.0).validate()  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- provenance


def test_to_dict_is_the_provenance_record() -> None:
    assert ServoOptions().to_dict() == {
        "estimator": "irls-gm",
        "k": 200,
        "steps": 400,
        "seed": 0,
        "gain": 0.3,
        "max_step": 0.02,
        "threshold_px": 1.0,
        "source": "geometric",
        "noise_px": 0.0,
        "outliers": [],
        "shift_px": 100.0,
        "legs": 1,
        "probe_step": 0.01,
        "alpha": 1.0,
        "rho": 0.99,
        "warm_start": True,
        "diverge_window": 10,
        "diverge_ratio": 2.0,
        "diverge_margin_px": 5.0,
        "detect_divergence": True,
        "diverge_min_memory": 100,
        "tol": 1e-6,
        "max_iter": 100,
        "backend": "auto",
        "measurement_outliers": [],
        "control": "plain",
        "control_norm": "bw",
        "control_scale_px": 1.0,
        "reset_at": 0,
        "weighting": "pair",
        "model": "linear",
        "damping": "auto",
        "adaptive_gain": "none",
        "joint_limit_gain": 0.0,
        "process_noise": 1.0,
        "measurement_noise": 1.0,
        "kernel_bw": 20.0,
        "fpi_tol": 0.01,
        "fpi_max_iter": 100,
        "forget": 0.95,
    }
    assert ServoOptions(acceleration_limits=True).to_dict()["acceleration_limits"] is True
    d = ServoOptions(outliers=parse_outliers("occlusion:0.3@60,mistracking:0.25@0")).to_dict()
    assert d["outliers"] == ["occlusion:0.3@60", "mistracking:0.25@0"]
    names = [f.name for f in dataclasses.fields(ServoOptions)]
    # the acceleration limits, the live tracker's and the world's fields: only when set
    assert list(d) == [n for n in names[: names.index("tracker")] if n != "acceleration_limits"]
    d = ServoOptions(source="image", tracker="klt", distractors=2).to_dict()
    assert d["tracker"] == "klt" and d["distractors"] == 2 and "occluder" not in d


def test_measurement_outliers_are_checked_under_their_name() -> None:
    with pytest.raises(InputError, match=r"^measurement_outliers: unknown kind 'glare'"):
        ServoOptions(measurement_outliers=(OutlierSpec("glare", 0.3, 0),)).validate()
    specs = parse_outliers("frame:0.2@5,swap:0.1@0", "measurement_outliers")
    d = ServoOptions(measurement_outliers=specs).to_dict()
    assert d["measurement_outliers"] == ["frame:0.2@5", "swap:0.1@0"]


def test_a_reset_makes_two_legs_and_excludes_more_legs() -> None:
    assert ServoOptions(reset_at=40).n_legs == 2 and ServoOptions(legs=3).n_legs == 3
    with pytest.raises(ParameterError, match=r"^reset_at must be 0 when legs > 1"):
        ServoOptions(reset_at=40, legs=2).validate()

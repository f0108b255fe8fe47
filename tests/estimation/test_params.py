"""The estimation layer's rules: the table, the K rule, the one meaning of backend="auto"."""

from __future__ import annotations

import sys
from typing import Any

import pytest

from vmj.errors import ParameterError, VmjError
from vmj.estimation import params
from vmj.estimation.params import (
    ESTIMATOR_CONSTRAINTS,
    METHODS,
    NUMBA_MIN_WORK,
    check_estimator_params,
    check_k,
    resolve_backend,
)

GOOD: dict[str, Any] = {
    "method": "irls-gm",
    "k": 200,
    "radius": None,
    "tol": 1e-6,
    "max_iter": 100,
    "init": "centred",
    "scale": "fixed",
    "backend": "auto",
    "exclude_self": False,
    "weighting": "pair",
    "seed": 0,
    "model": "quadratic",
}

#: (parameter, a value its rule rejects, the rule as the message states it)
BAD: list[tuple[str, Any, str]] = [
    ("method", "irls-tukey", "one of lls, irls-ls, irls-l1, irls-huber, irls-bw, irls-gm"),
    ("method", "IRLS-GM", "one of lls"),
    ("k", 0, "an integer >= 1 or None"),
    ("k", 2.0, "an integer >= 1 or None"),
    ("k", True, "an integer >= 1 or None"),
    ("radius", 0.0, "a finite number > 0 or None"),
    ("radius", float("inf"), "a finite number > 0 or None"),
    ("tol", -1e-9, "a finite number >= 0"),
    ("tol", float("nan"), "a finite number >= 0"),
    ("max_iter", 0, "an integer >= 1"),
    ("max_iter", 10.0, "an integer >= 1"),
    ("init", "median", "one of centred, literal, ones, ransac"),
    ("scale", "mad", "one of fixed, residual"),
    ("backend", "cuda", "one of auto, numpy, numba"),
    ("exclude_self", 1, "True or False"),
    ("weighting", "row", "one of pair, marker, feature"),
    ("seed", -1, "an integer >= 0"),
    ("seed", 1.5, "an integer >= 0"),
    ("model", "spline", "one of linear, affine, quadratic, cubic"),
    ("model", "auto", "one of linear, affine, quadratic, cubic"),
]


def test_the_table_has_one_rule_for_each_estimator_parameter() -> None:
    assert list(ESTIMATOR_CONSTRAINTS) == list(GOOD)
    assert METHODS == (
        "lls",
        "irls-ls",
        "irls-l1",
        "irls-huber",
        "irls-bw",
        "irls-gm",
        "irls-cauchy",
    )
    check_estimator_params(GOOD)  # the defaults of LocalJacobianEstimator pass
    check_estimator_params(GOOD | {"k": None, "radius": 0.25, "tol": 0, "backend": "numba"})


@pytest.mark.parametrize(("name", "value", "rule"), BAD)
def test_each_rule_rejects_a_bad_value_naming_the_parameter(
    name: str, value: Any, rule: str
) -> None:
    with pytest.raises(ParameterError) as info:
        check_estimator_params(GOOD | {name: value, **({"k": None} if name == "radius" else {})})
    assert info.value.param == name
    assert str(info.value).startswith(f"{name} must be {rule}")
    assert str(info.value).endswith(f"got {value!r}")
    assert info.value.message_for("--option").startswith("--option must be")


def test_exactly_one_of_k_and_radius() -> None:
    for k, radius in [(None, None), (10, 0.5)]:
        with pytest.raises(VmjError, match=r"exactly one of k .* and radius") as info:
            check_estimator_params(GOOD | {"k": k, "radius": radius})
        assert f"k={k!r}, radius={radius!r}" in str(info.value)
    check_estimator_params({"tol": 0.1})  # neither named: the cross rule is not asked
    check_estimator_params({"radius": 0.1})  # an absent k counts as None


def test_unknown_names_are_refused() -> None:
    with pytest.raises(VmjError, match="unknown parameter 'kk'"):
        check_estimator_params(GOOD | {"kk": 3})


def test_check_k_needs_n_differences_and_at_most_the_memory() -> None:
    check_k(4, 4)
    check_k(4, 4, 4)
    check_k(200, 4, None)  # a growing memory: no upper bound yet
    with pytest.raises(ParameterError, match=r"^k must be at least 4, the number of joints") as lo:
        check_k(3, 4, 100)
    assert lo.value.param == "k" and lo.value.value == 3
    assert lo.value.message_for("--k").startswith("--k must be at least 4")
    with pytest.raises(ParameterError, match=r"^k must be at most 100, the number of pairs"):
        check_k(101, 4, 100)
    for bad in (0, 2.5, True):
        with pytest.raises(ParameterError, match=r"^k must be an integer >= 1"):
            check_k(bad, 1)  # type: ignore[arg-type]


@pytest.mark.parametrize(("model", "unknowns"), [("affine", 5), ("quadratic", 15), ("cubic", 35)])
def test_check_k_needs_the_models_unknowns(model: str, unknowns: int) -> None:
    """One rule: K below what the model needs (its unknowns a feature; N for linear)."""
    from vmj.estimation.models import MODELS

    assert MODELS[model].n_unknowns(4) == unknowns and MODELS["linear"].n_unknowns(4) == 4
    check_k(unknowns, 4, 100, model)
    with pytest.raises(ParameterError, match=rf"^k must be at least {unknowns}, the unknowns of "
                       rf"the {model} model for 4 joints") as lo:  # fmt: skip
        check_k(unknowns - 1, 4, 100, model)
    assert lo.value.message_for("--k").startswith(f"--k must be at least {unknowns}")
    with pytest.raises(ParameterError, match=r"^k must be at least 4, the number of joints"):
        check_k(3, 4, 100, model)  # below N: the joints' rule, named first


def test_resolve_backend_numpy_and_numba_pass_through() -> None:
    assert resolve_backend("numpy", 10**9) == "numpy"
    assert resolve_backend("numpy", 0, online=True) == "numpy"
    assert resolve_backend("numba", 0) == "numba"
    with pytest.raises(ParameterError, match=r"^backend must be one of auto, numpy, numba"):
        resolve_backend("gpu", 0)


def test_resolve_backend_auto_follows_the_work_and_the_online_rule() -> None:
    assert resolve_backend("auto", NUMBA_MIN_WORK - 1) == "numpy"
    assert resolve_backend("auto", NUMBA_MIN_WORK) == "numba"
    assert resolve_backend("auto", 1, online=True) == "numba"
    assert resolve_backend("auto", 1000 * 200) == "numpy"  # vmj estimate's usual batch


def test_resolve_backend_without_numba(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(params, "numba_available", lambda: False)
    assert resolve_backend("auto", NUMBA_MIN_WORK) == "numpy"
    assert resolve_backend("auto", 1, online=True) == "numpy"
    assert resolve_backend("numpy", 1) == "numpy"
    with pytest.raises(VmjError, match="backend 'numba' needs the numba package"):
        resolve_backend("numba", 1)


def test_numba_is_imported_only_when_it_would_be_used(monkeypatch: pytest.MonkeyPatch) -> None:
    asked: list[bool] = []

    def available() -> bool:
        asked.append(True)
        return True

    monkeypatch.setattr(params, "numba_available", available)
    resolve_backend("auto", 10)
    resolve_backend("numpy", 10**9)
    assert asked == []
    resolve_backend("auto", 10, online=True)
    assert asked == [True]


def test_numba_available_is_false_when_the_import_fails(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "numba", None)  # makes ``import numba`` raise ImportError
    assert params.numba_available() is False
    monkeypatch.undo()
    assert params.numba_available() is True

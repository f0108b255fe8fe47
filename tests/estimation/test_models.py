"""Local models: the design, exact recovery of polynomial maps, backends, layouts, starts."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from vmj.errors import ParameterError, VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.irls import Backend, differences, irls, lls
from vmj.estimation.kselect import select_k
from vmj.estimation.models import MODELS, scaled_design

from .test_irls import add_outliers

B, N, M = 6, 4, 16
LAYOUTS = ["pair", "marker", "feature"]
STARTS = ["centred", "literal", "ones", "ransac"]


class Poly:
    """``s(q) = c + A q + sum_ij H_mij q_i q_j + sum_ijl T_mijl q_i q_j q_l`` and its
    analytic Jacobian."""

    def __init__(self, rng: np.random.Generator, order: int) -> None:
        self.c = rng.uniform(0, 640, size=M)
        self.A = rng.normal(0, 300, size=(M, N))
        self.H = rng.normal(0, 300, size=(M, N, N)) if order >= 2 else np.zeros((M, N, N))
        self.T = rng.normal(0, 300, size=(M, N, N, N)) if order >= 3 else np.zeros((M, N, N, N))

    def s(self, q: np.ndarray) -> np.ndarray:
        quad = np.einsum("mij,...i,...j->...m", self.H, q, q)
        cub = np.einsum("mijl,...i,...j,...l->...m", self.T, q, q, q)
        out: np.ndarray = self.c + q @ self.A.T + quad + cub
        return out

    def J(self, q: np.ndarray) -> np.ndarray:
        dH = np.einsum("mij,bj->bmi", self.H + np.swapaxes(self.H, 1, 2), q)
        T = self.T
        Ts = T + np.moveaxis(T, 2, 1) + np.moveaxis(T, 3, 1)  # d/dq_i: i in every slot
        dT = np.einsum("mijl,bj,bl->bmi", Ts, q, q)
        out: np.ndarray = self.A + dH + dT
        return out


def poly_stack(
    rng: np.random.Generator, order: int, k: int = 80, noise: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neighbourhoods of ``B`` queries on a polynomial map: ``dQ``, ``dS``, exact J."""
    f = Poly(rng, order)
    q_c = rng.uniform(-0.5, 0.5, size=(B, N))
    q_nb = q_c[:, None, :] + rng.normal(0.0, 0.05, size=(B, k, N))
    s_nb = f.s(q_nb) + rng.normal(0.0, noise, size=(B, k, M))
    dQ, dS = differences(q_c, f.s(q_c), q_nb, s_nb)
    return dQ, dS, f.J(q_c)


def test_the_design_columns() -> None:
    dQ = np.arange(1.0, 4.0).reshape(1, 1, 3)  # dq = (1, 2, 3)
    assert MODELS["linear"].design(dQ) is not None
    np.testing.assert_array_equal(MODELS["linear"].design(dQ), dQ)
    np.testing.assert_array_equal(MODELS["affine"].design(dQ)[0, 0], [1, 2, 3, 1])
    np.testing.assert_array_equal(
        MODELS["quadratic"].design(dQ)[0, 0], [1, 2, 3, 1, 1, 2, 3, 4, 6, 9]
    )
    cubic = MODELS["cubic"].design(dQ)[0, 0]
    assert cubic.shape == (20,) and cubic[10] == 1 and cubic[-1] == 27
    assert [MODELS[m].n_unknowns(4) for m in MODELS] == [4, 5, 15, 35]
    X, c = scaled_design(MODELS["quadratic"], np.full((1, 3, 3), 0.05), np.ones((1, 3), bool))
    np.testing.assert_allclose(np.sqrt((X**2).mean(axis=1)), 1.0)  # unit RMS columns
    np.testing.assert_allclose(c[0, :3], 0.05)
    np.testing.assert_allclose(c[0, 4:], 0.0025)


@pytest.mark.parametrize(("order", "model"), [(1, "affine"), (2, "quadratic"), (3, "cubic")])
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_polynomial_map_is_recovered_exactly_by_its_model(
    order: int, model: str, backend: str
) -> None:
    dQ, dS, J = poly_stack(np.random.default_rng(order), order)
    tol = 1e-8 * np.abs(J).max()
    np.testing.assert_allclose(lls(dQ, dS, model=model).J, J, rtol=0, atol=tol)
    fit = irls(dQ, dS, "gm", model=model, backend=backend)  # type: ignore[arg-type]
    np.testing.assert_allclose(fit.J, J, rtol=0, atol=tol)
    assert set(fit.status_names()) <= {"ok", "zero_scale"}
    # a poorer model cannot: the curvature biases the linear fit
    if order >= 2:
        lin = irls(dQ, dS, "gm", model="linear", backend=backend)  # type: ignore[arg-type]
        assert np.abs(lin.J - J).max() > 100 * tol


#: every (start, layout, model); the cubic model's feature and marker layouts (the numpy
#: path: 35 unknowns a block) run with ``-m slow`` (the quadratic model keeps every start
#: and layout fast, the cubic model every start with pair weighting)
EXACT = [
    pytest.param(i, w, m, marks=[pytest.mark.slow] if m == "cubic" and w != "pair" else [])
    for i in STARTS
    for w in LAYOUTS
    for m in ("affine", "quadratic", "cubic")
]


@pytest.mark.parametrize(("init", "weighting", "model"), EXACT)
def test_every_layout_and_start_runs_every_model_exactly(
    model: str, weighting: str, init: str
) -> None:
    order = MODELS[model].order
    dQ, dS, J = poly_stack(np.random.default_rng(7), order, k=90)
    fit = irls(dQ, dS, "gm", model=model, weighting=weighting, init=init)  # type: ignore[arg-type]
    np.testing.assert_allclose(fit.J, J, rtol=0, atol=1e-8 * np.abs(J).max())
    assert fit.J.shape == (B, M, N)


#: every model with every layout, every start with the richer models; the numpy feature
#: layout of the quadratic and cubic models (16 solves of 15 or 35 unknowns an iteration, to
#: the iteration cap) and the cubic marker layout are slow: ``-m slow`` (linear and affine
#: keep those layouts' fast cases, quadratic the marker layout)
_SLOW_AGREE = {("quadratic", "feature"), ("cubic", "feature"), ("cubic", "marker")}
AGREE = [
    pytest.param(m, w, "centred", marks=[pytest.mark.slow] if (m, w) in _SLOW_AGREE else [])
    for m in MODELS
    for w in LAYOUTS
] + [
    pytest.param(m, w, i, marks=[pytest.mark.slow] if m == "cubic" else [])
    for m, w in (("affine", "marker"), ("quadratic", "pair"), ("cubic", "pair"))
    for i in ("literal", "ones", "ransac", "warm")
]  # the cubic model's other starts: -m slow (quadratic keeps every start fast)


@pytest.mark.parametrize(("model", "weighting", "init"), AGREE)
def test_numpy_and_numba_agree_for_every_model(model: str, weighting: str, init: str) -> None:
    rng = np.random.default_rng(11)
    dQ, dS, J = poly_stack(rng, 2, k=160, noise=1.0)
    dQ, dS, J = dQ[:3], dS[:3], J[:3]
    dS, _ = add_outliers(rng, dS, 0.3)
    kw: dict[str, Any] = {"model": model, "weighting": weighting}
    if init == "warm":
        kw["J0"] = J + rng.normal(0, 5.0, size=J.shape)
    else:
        kw["init"] = init
    a = irls(dQ, dS, "gm", backend="numpy", **kw)
    b = irls(dQ, dS, "gm", backend="numba", **kw)
    np.testing.assert_allclose(a.J, b.J, rtol=0, atol=1e-9 * np.nanmax(np.abs(a.J)))
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    # the robust fit is close to the truth despite 30 % outliers
    assert np.nanmedian(np.abs(a.J - J)) < 0.05 * np.abs(J).max()


@pytest.mark.parametrize("weighting", LAYOUTS)
@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_neighbourhood_smaller_than_the_unknowns_gets_a_status(
    weighting: str, backend: str
) -> None:
    dQ, dS, _ = poly_stack(np.random.default_rng(2), 2, k=20, noise=0.5)
    valid = np.ones(dQ.shape[:2], dtype=bool)
    valid[0, 10:] = False  # 10 valid < 15 unknowns of the quadratic model (but >= N)
    fit = irls(dQ, dS, "gm", model="quadratic", valid=valid, weighting=weighting,  # type: ignore[arg-type]
               backend=backend)  # type: ignore[arg-type]  # fmt: skip
    assert fit.status_names()[0] == "too_few_neighbours" and np.isnan(fit.J[0]).all()
    assert fit.status_names().count("too_few_neighbours") == 1
    # 20 neighbours: enough for one weight a neighbour, not for 2 p inliers a block
    if weighting == "pair":
        assert np.isfinite(fit.J[1:]).all() and set(fit.status_names()[1:]) == {"ok"}
    else:
        assert set(fit.status_names()[1:]) == {"rows_unestimated"}
    assert lls(dQ, dS, valid=valid, model="quadratic").status_names()[0] == "too_few_neighbours"
    # the linear model estimates it
    assert irls(dQ, dS, "gm", valid=valid).status_names()[0] != "too_few_neighbours"


def test_a_non_finite_neighbour_keeps_its_status() -> None:
    dQ, dS, J = poly_stack(np.random.default_rng(4), 2)
    dS[2, 5, 3] = np.nan
    fit = irls(dQ, dS, "gm", model="quadratic")
    assert fit.status_names()[2] == "non_finite" and np.isnan(fit.J[2]).all()
    np.testing.assert_allclose(fit.J[0], J[0], rtol=0, atol=1e-8 * np.abs(J).max())


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_design_that_overflows_is_non_finite_not_a_crash(backend: Backend) -> None:
    dQ, dS, _ = poly_stack(np.random.default_rng(4), 3)
    dQ[1, 7] = 1e120  # finite, but its cube is not
    for fit in (
        irls(dQ, dS, "gm", model="cubic", backend=backend),
        lls(dQ, dS, model="cubic"),
    ):
        assert fit.status_names()[1] == "non_finite" and np.isnan(fit.J[1]).all()
        assert fit.status_names()[0] != "non_finite" and np.isfinite(fit.J[0]).all()
        assert fit.status_names()[2] != "non_finite"


def test_the_estimator_takes_the_model_and_refuses_an_unknown_one() -> None:
    rng = np.random.default_rng(5)
    f = Poly(rng, 2)
    Q = rng.uniform(-0.3, 0.3, size=(600, N))
    q = rng.uniform(-0.1, 0.1, size=(5, N))
    for method in ("lls", "irls-gm"):
        est = LocalJacobianEstimator(method, k=60, model="quadratic").fit(Q, f.s(Q))
        fit = est.predict(q, f.s(q))
        np.testing.assert_allclose(fit.J, f.J(q), rtol=0, atol=1e-7 * np.abs(f.J(q)).max())
    with pytest.raises(ParameterError, match=r"^model must be one of linear, affine"):
        LocalJacobianEstimator(model="spline").fit(Q, f.s(Q))
    with pytest.raises(VmjError, match="unknown model 'spline'"):
        from vmj.estimation.models import model_of

        model_of("spline")


@pytest.mark.slow  # a K grid to 800 for four models (the fast case: tests/cli/test_estimate.py)
def test_model_auto_chooses_the_model_with_k_and_keeps_every_loss() -> None:
    rng = np.random.default_rng(6)
    f = Poly(rng, 2)
    Q = rng.uniform(-0.4, 0.4, size=(1000, N))
    S = f.s(Q) + rng.normal(0, 0.05, size=(1000, M))
    params = LocalJacobianEstimator(backend="numba", model="auto").get_params()
    choice = select_k(params, Q, S)
    assert choice.model == "quadratic"
    d = choice.to_dict()
    assert set(d["model_losses"]) >= {"linear:100", "affine:100", "quadratic:800"}
    assert d["model_losses"][f"quadratic:{choice.k}"] == min(d["model_losses"].values())
    # a fixed K: the model alone is chosen
    fixed = select_k(params, Q, S, ks=(100,))
    assert fixed.k == 100 and fixed.model == "quadratic" and len(fixed.model_losses) == 3
    # a linear estimator's k=auto is the paper's grid (up to 400), as before
    lin = select_k(params | {"model": "linear"}, Q, S)
    assert lin.model is None and max(lin.losses) == 400


def test_report_labels_name_the_model() -> None:
    from vmj.estimation.norms import method_label
    from vmj.report.sweep import sweep_rows

    assert method_label("irls-gm") == "IRLS-GM" and method_label("lls") == "LLS"
    assert method_label("irls-gm[model=quadratic]") == "IRLS-GM [model=quadratic]"
    cols: dict[str, Any] = {
        "estimator": np.array(["irls-gm", "irls-gm", "lls"], dtype=object),
        "k": np.array([400, 400, 100]),
        "model": np.array(["quadratic", "quadratic", "linear"], dtype=object),
        "error": np.array([1.0, 3.0, 5.0]),
        "iterations": np.array([3, 3, 1]),
        "converged": np.array([True, True, True]),
        "status": np.array(["ok", "ok", "ok"], dtype=object),
    }
    rows = sweep_rows(cols, "occlusion", 0.0)
    assert [(r.estimator, r.mean) for r in rows] == [
        ("irls-gm[model=quadratic]", 2.0),
        ("lls", 5.0),
    ]

"""M-estimators: psi = d rho/dz, weights = psi/z, symmetry, known values."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.estimation.norms import (
    L1,
    NORMS,
    Cauchy,
    GemanMcClure,
    Huber,
    LeastSquares,
    Norm,
    TukeyBiweight,
)

# beyond every rejection point (Tukey c = 4.685, Huber t = 1.345)
GRID = np.concatenate([np.linspace(-12.0, -0.05, 500), np.linspace(0.05, 12.0, 500)])


def _kinks(norm: Norm) -> list[float]:
    if isinstance(norm, Huber):
        return [norm.t]
    if isinstance(norm, TukeyBiweight):
        return [norm.c]
    return []


@pytest.mark.parametrize("key", list(NORMS))
def test_weights_are_psi_over_z(key: str) -> None:
    norm = NORMS[key]
    np.testing.assert_allclose(norm.weights(GRID) * GRID, norm.psi(GRID), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("key", list(NORMS))
def test_psi_is_derivative_of_rho(key: str) -> None:
    norm = NORMS[key]
    h = 1e-6
    z = GRID
    for kink in _kinks(norm):  # rho is C1 there but the difference straddles a C2 break
        z = z[np.abs(np.abs(z) - kink) > 1e-3]
    numeric = (norm.rho(z + h) - norm.rho(z - h)) / (2 * h)
    np.testing.assert_allclose(numeric, norm.psi(z), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("key", list(NORMS))
def test_symmetry(key: str) -> None:
    norm = NORMS[key]
    np.testing.assert_array_equal(norm.rho(-GRID), norm.rho(GRID))
    np.testing.assert_array_equal(norm.psi(-GRID), -norm.psi(GRID))
    np.testing.assert_array_equal(norm.weights(-GRID), norm.weights(GRID))
    assert norm.rho(0.0) == 0.0


@pytest.mark.parametrize("key", [k for k in NORMS if k != "l1"])
def test_weight_has_finite_limit_at_zero(key: str) -> None:
    norm = NORMS[key]
    w0 = float(norm.weights(0.0))
    assert np.isfinite(w0) and w0 > 0
    assert float(norm.weights(1e-7)) == pytest.approx(w0, rel=1e-10)
    # and the limit is psi'(0), the slope of psi at 0
    assert float(norm.psi(1e-6)) / 1e-6 == pytest.approx(w0, rel=1e-8)


def test_l1_weight_is_capped_by_eps() -> None:
    norm = L1(eps=1e-3)
    assert float(norm.weights(0.0)) == pytest.approx(1e3)
    assert float(norm.weights(5e-4)) == pytest.approx(1e3)
    assert float(norm.weights(0.5)) == pytest.approx(2.0)
    assert norm.inlier_weight() == 0.5


def test_known_values() -> None:
    gm = GemanMcClure()
    assert float(gm.rho(1.0)) == pytest.approx(0.5)  # e**2/(e**2+sigma**2) at e = sigma
    assert float(gm.weights(0.0)) == pytest.approx(2.0)
    bw = TukeyBiweight()
    assert float(bw.rho(10.0)) == pytest.approx(4.6851**2 / 6)
    assert float(bw.weights(4.7)) == 0.0
    assert float(bw.psi(-5.0)) == 0.0
    hub = Huber()
    assert float(hub.weights(2 * 1.345)) == pytest.approx(0.5)
    assert float(hub.psi(10.0)) == pytest.approx(1.345)
    assert float(Cauchy().weights(2.3849)) == pytest.approx(0.5)
    ls = LeastSquares()
    np.testing.assert_array_equal(ls.weights(GRID), np.ones_like(GRID))
    assert float(ls.rho(3.0)) == 4.5


def test_inflection_points_match_the_paper() -> None:
    """Section III-A: influence starts to decrease at 0.577 sigma (GM), 2.0952 sigma (BW)."""
    z = np.linspace(0.0, 6.0, 600001)
    assert z[np.argmax(GemanMcClure().psi(z))] == pytest.approx(1 / np.sqrt(3), abs=1e-4)
    assert z[np.argmax(TukeyBiweight().psi(z))] == pytest.approx(4.6851 / np.sqrt(5), abs=1e-4)
    assert 4.6851 / np.sqrt(5) == pytest.approx(2.0952, abs=1e-4)


def test_parameters_stored_unchanged_and_registry() -> None:
    assert Huber(t=2.0).t == 2.0
    assert TukeyBiweight(c=3.0).c == 3.0
    assert Cauchy(c=1.5).c == 1.5
    assert GemanMcClure(c=0.5).c == 0.5
    assert L1(eps=1e-4).eps == 1e-4
    assert set(NORMS) == {"ls", "l1", "huber", "bw", "gm", "cauchy"}
    for key, norm in NORMS.items():
        assert norm.name == key
        assert norm.KERNEL_CODE >= 0
    assert "c=4.6851" in repr(TukeyBiweight())


def test_scalar_and_array_inputs_give_float64() -> None:
    for norm in NORMS.values():
        assert norm.weights(np.array([1, 2, 3])).dtype == np.float64
        assert np.ndim(norm.rho(1.0)) == 0


def test_inlier_weight_is_half_the_weight_at_zero() -> None:
    gm = GemanMcClure()
    assert gm.inlier_weight() == pytest.approx(1.0)
    # GM reaches half its zero weight at z = sqrt(sqrt(2) - 1)
    z_half = np.sqrt(np.sqrt(2.0) - 1.0)
    assert float(gm.weights(z_half)) == pytest.approx(gm.inlier_weight())

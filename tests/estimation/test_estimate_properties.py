"""Properties of the estimator that hold for every memory (hypothesis draws the memories).

- Permuting the memory's rows changes nothing: the neighbours are found by distance,
  so the same pairs enter the same solves in the same order; the Jacobians are equal
  bit for bit.
- Scaling the features by c scales every Jacobian by c: LLS is linear in ds, and the
  IRLS weights depend on residual / scale only (eq. 7 scale is proportional to c).
  With c a power of two every floating-point operation scales exactly, so the
  Jacobians are equal bit for bit; for any other c, to rounding.
- Shifting the features by a constant changes nothing (only differences enter).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from vmj.estimation.estimator import LocalJacobianEstimator

METHODS = ("lls", "irls-ls", "irls-l1", "irls-huber", "irls-bw", "irls-gm")


def _memory(seed: int, n_joints: int, n_features: int, n_rows: int) -> tuple[np.ndarray, ...]:
    """A smooth non-linear visual-motor map with noise and a few gross outliers."""
    rng = np.random.default_rng(seed)
    A = rng.normal(0.0, 300.0, (n_features, n_joints))
    B = rng.normal(0.0, 2.0, (n_features, n_joints))
    Q = rng.uniform(-0.5, 0.5, (n_rows, n_joints))
    S = Q @ A.T + 20.0 * np.sin(Q @ B.T) + rng.normal(0.0, 1.0, (n_rows, n_features))
    bad = rng.random(n_rows) < 0.1
    S[bad] += rng.normal(0.0, 100.0, (int(bad.sum()), n_features))
    q_c = rng.uniform(-0.3, 0.3, (7, n_joints))
    s_c = q_c @ A.T + 20.0 * np.sin(q_c @ B.T)
    return Q, S, q_c, s_c


memories = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**31 - 1),
        "n_joints": st.integers(1, 6),
        "n_features": st.integers(1, 12),
        "n_rows": st.integers(60, 250),
        "method": st.sampled_from(METHODS),
        "k_share": st.floats(0.2, 1.0),
    }
)


def _fit(m: Mapping[str, object], Q: np.ndarray, S: np.ndarray) -> LocalJacobianEstimator:
    n_rows, n_joints = Q.shape
    k = max(n_joints + 1, int(float(m["k_share"]) * n_rows))  # type: ignore[arg-type]
    est = LocalJacobianEstimator(method=str(m["method"]), k=k, backend="numpy")
    return est.fit(Q, S)


@settings(max_examples=25, deadline=None)
@given(m=memories)
def test_permuting_the_memory_changes_nothing(m: dict[str, int]) -> None:
    Q, S, q_c, s_c = _memory(m["seed"], m["n_joints"], m["n_features"], m["n_rows"])
    perm = np.random.default_rng(m["seed"] + 1).permutation(Q.shape[0])
    a = _fit(m, Q, S).predict(q_c, s_c)
    b = _fit(m, Q[perm], S[perm]).predict(q_c, s_c)
    np.testing.assert_array_equal(a.J, b.J)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    # the same pairs were used: b's indices map back through the permutation
    assert a.neighbours is not None and b.neighbours is not None
    np.testing.assert_array_equal(a.neighbours, np.where(b.neighbours >= 0, perm[b.neighbours], -1))


@settings(max_examples=25, deadline=None)
@given(m=memories, exponent=st.integers(-6, 6))
def test_scaling_features_by_a_power_of_two_scales_J_exactly(
    m: dict[str, int], exponent: int
) -> None:
    Q, S, q_c, s_c = _memory(m["seed"], m["n_joints"], m["n_features"], m["n_rows"])
    c = 2.0**exponent
    a = _fit(m, Q, S).predict(q_c, s_c)
    b = _fit(m, Q, c * S).predict(q_c, c * s_c)
    np.testing.assert_array_equal(b.J, c * a.J)
    np.testing.assert_array_equal(a.status, b.status)


@settings(max_examples=20, deadline=None)
@given(m=memories, c=st.floats(0.01, 100.0).filter(lambda x: abs(np.log2(x) % 1) > 1e-3))
def test_scaling_features_scales_J(m: dict[str, int], c: float) -> None:
    Q, S, q_c, s_c = _memory(m["seed"], m["n_joints"], m["n_features"], m["n_rows"])
    a = _fit(m, Q, S).predict(q_c, s_c)
    b = _fit(m, Q, c * S).predict(q_c, c * s_c)
    ok = a.ok & b.ok & (a.iterations == b.iterations)
    scale = np.abs(a.J[ok]).max() if ok.any() else 1.0
    np.testing.assert_allclose(b.J[ok], c * a.J[ok], rtol=1e-6, atol=1e-9 * c * scale)


@settings(max_examples=15, deadline=None)
@given(m=memories, shift=st.floats(-1e3, 1e3))
def test_shifting_features_changes_nothing_but_rounding(m: dict[str, int], shift: float) -> None:
    Q, S, q_c, s_c = _memory(m["seed"], m["n_joints"], m["n_features"], m["n_rows"])
    a = _fit(m, Q, S).predict(q_c, s_c)
    b = _fit(m, Q, S + shift).predict(q_c, s_c + shift)
    ok = a.ok & b.ok & (a.iterations == b.iterations)
    scale = np.abs(a.J[ok]).max() if ok.any() else 1.0
    np.testing.assert_allclose(b.J[ok], a.J[ok], rtol=1e-6, atol=1e-7 * scale)

"""The Jacobian sources of the loop: memory estimators, secant updates, the exact J."""

from __future__ import annotations

import numpy as np
import pytest

from vmj._types import Array, FeatureMap
from vmj.errors import ParameterError, VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.params import METHODS, resolve_backend
from vmj.servo.options import OutlierSpec, ServoOptions
from vmj.servo.sources import (
    AnalyticSource,
    MemorySource,
    SecantSource,
    make_jacobian_source,
    memory_estimator,
    probe_motions,
)
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.scene import Scene


def _probe(scene: Scene) -> FeatureMap:
    def features(q: Array) -> Array:
        return geometric_features(scene, q)[0]

    return features


def _memory(scene: Scene, n: int, seed: int = 3) -> tuple[Array, Array]:
    data = collect(scene, CollectOptions(n=n, seed=seed))
    return data["q"], data["s"]


def _memory_source(
    scene: Scene, method: str, k: int, memory: tuple[Array, Array] | None
) -> MemorySource:
    r = scene.robot
    est = LocalJacobianEstimator(method, k=k)
    return MemorySource(est, memory, 0.01, r.lower_array, r.upper_array)


def test_probe_motions_stay_inside_the_limits(scene: Scene) -> None:
    r = scene.robot
    q = np.array(scene.nominal)
    plus, minus = probe_motions(q, 0.01, r.lower_array, r.upper_array)
    np.testing.assert_allclose(plus - q, 0.01 * np.eye(4), atol=1e-15)
    np.testing.assert_allclose(q - minus, 0.01 * np.eye(4), atol=1e-15)
    at_limit = r.upper_array.copy()
    plus, minus = probe_motions(at_limit, 0.01, r.lower_array, r.upper_array)
    np.testing.assert_array_equal(plus, np.tile(at_limit, (4, 1)))  # clipped: no motion up
    np.testing.assert_allclose(at_limit - minus, 0.01 * np.eye(4), atol=1e-15)


def test_secant_sources_start_from_central_differences(scene: Scene) -> None:
    q = np.array(scene.nominal)
    s = geometric_features(scene, q[None])[0][0]
    J_exact = exact_jacobian(scene, q[None])[0]
    for rls in (False, True):
        src = SecantSource(rls, 1.0, 0.99, 1e-4, scene.robot.lower_array, scene.robot.upper_array)
        assert src.start(q, s, _probe(scene)) == 8
        assert src.name == ("rls" if rls else "broyden") and src.memory_size == 0
        np.testing.assert_allclose(src.J, J_exact, rtol=1e-4, atol=1e-2)
        first = src.step(q, s, s)
        np.testing.assert_array_equal(first.J, src.J)  # no motion yet: no update
        assert first.status == 0 and first.iterations == -1 and first.n_inliers == -1
    # Broyden with alpha = 1 meets the secant condition J dq = ds after one motion
    src = SecantSource(False, 1.0, 0.99, 1e-4, scene.robot.lower_array, scene.robot.upper_array)
    src.start(q, s, _probe(scene))
    src.step(q, s, s)
    q1 = q + np.array([0.01, -0.004, 0.002, 0.006])
    s1 = geometric_features(scene, q1[None])[0][0]
    J1 = src.step(q1, s1, s1).J
    np.testing.assert_allclose(J1 @ (q1 - q), s1 - s, rtol=1e-10, atol=1e-9)
    src.jump(q, s)  # a jump is not a motion: the next step does not update
    np.testing.assert_array_equal(src.step(q1 + 0.05, s, s).J, J1)


def test_analytic_source_is_the_exact_jacobian(scene: Scene) -> None:
    q = np.array(scene.nominal) + 0.01
    src = AnalyticSource(scene)
    est = src.step(q, np.zeros(16), np.zeros(16))
    np.testing.assert_array_equal(est.J, exact_jacobian(scene, q[None])[0])
    rng = np.random.default_rng(0)
    assert src.corrupt_memory(OutlierSpec("occlusion", 1.0, 0), rng, 100.0) == 0


def test_memory_source_fits_the_memory_and_grows(scene: Scene) -> None:
    mem = _memory(scene, 300)
    src = _memory_source(scene, "irls-gm", 100, mem)
    q = np.array(scene.nominal)
    s = geometric_features(scene, q[None])[0][0]
    assert src.memory_size == 0
    assert src.start(q, s, _probe(scene)) == 0
    assert src.memory_size == 300
    est = src.step(q, s, s)
    assert src.memory_size == 301  # the new pair is appended (A.7)
    assert 0 < est.n_inliers <= 100 and est.iterations >= 1 and est.status >= 0
    J_exact = exact_jacobian(scene, q[None])[0]
    assert np.linalg.norm(est.J - J_exact) < 0.05 * np.linalg.norm(J_exact)
    # the memory given is not modified (the estimator holds its own copy)
    assert mem[0].shape == (300, 4)


def test_memory_source_uses_min_k_p_through_set_params(scene: Scene) -> None:
    src = _memory_source(scene, "lls", 200, None)
    est = src.est
    q = np.array(scene.nominal)
    s = geometric_features(scene, q[None])[0][0]
    assert src.start(q, s, _probe(scene)) == 8  # an empty memory: 2N probing motions
    assert src.memory_size == 9 and src.est is est
    assert est.get_params()["k"] == 9
    src.step(q, s, s)
    assert est.get_params()["k"] == 9 and src.memory_size == 10
    src.step(q, s, s)
    assert est.get_params()["k"] == 10
    assert src.k == 200  # the asked-for K is kept


def test_memory_source_gets_a_concrete_backend(scene: Scene) -> None:
    online = resolve_backend("auto", 0, online=True)
    assert _memory_source(scene, "irls-bw", 50, None).est.get_params()["backend"] == online
    r = scene.robot
    given = LocalJacobianEstimator("irls-bw", k=50, backend="numpy")
    numpy_src = MemorySource(given, None, 0.01, r.lower_array, r.upper_array)
    assert numpy_src.est.get_params()["backend"] == "numpy"
    with pytest.raises(ParameterError, match=r"^backend must be one of auto, numpy, numba"):
        MemorySource(given.set_params(backend="gpu"), None, 0.01, r.lower_array, r.upper_array)


def test_memory_source_works_on_a_clone_of_any_estimator(scene: Scene) -> None:
    # as RANSACRegressor(estimator=...): every parameter holds, init and scale too, and the
    # estimator given is never fitted or changed
    r = scene.robot
    mem = _memory(scene, 300)
    given = LocalJacobianEstimator("irls-gm", k=60, init="ransac", scale="residual", seed=2)
    before = given.get_params()
    src = MemorySource(given, mem, 0.01, r.lower_array, r.upper_array)
    assert src.est is not given and src.name == "irls-gm" and src.k == 60
    # the one backend rule: online, auto is the compiled kernel (every start runs on it)
    want = before | {"backend": resolve_backend("auto", 0, online=True)}
    assert src.est.get_params() == want
    q = np.array(scene.nominal)
    s = geometric_features(scene, q[None])[0][0]
    src.start(q, s, _probe(scene))
    src.warm_start = False  # the first step: the same as one predict of that estimator
    got = src.step(q, s, s)
    ref = LocalJacobianEstimator(**want).fit(*mem).predict(q[None], s[None])
    np.testing.assert_array_equal(got.J, ref.J[0])
    assert got.iterations == int(ref.iterations[0])
    assert given.get_params() == before and not hasattr(given, "index_")
    with pytest.raises(ParameterError, match=r"^k must be an integer >= 1"):
        MemorySource(LocalJacobianEstimator("lls", k=None, radius=0.2), mem, 0.01,
                     r.lower_array, r.upper_array)  # fmt: skip


def test_memory_estimator_is_the_options_estimator(scene: Scene) -> None:
    opts = ServoOptions(estimator="irls-bw", k=40, tol=1e-8, max_iter=9, backend="numpy",
                        weighting="marker")  # fmt: skip
    est = memory_estimator(opts)
    assert (
        est.get_params()
        == LocalJacobianEstimator(
            "irls-bw", k=40, tol=1e-8, max_iter=9, backend="numpy", weighting="marker"
        ).get_params()
    )
    given = LocalJacobianEstimator("irls-gm", k=25, scale="residual")
    src = make_jacobian_source(scene, ServoOptions(estimator="lls"), None, given)
    assert isinstance(src, MemorySource) and src.name == "irls-gm" and src.k == 25
    with pytest.raises(VmjError, match="an estimator object is a memory estimator"):
        make_jacobian_source(scene, ServoOptions(estimator="broyden"), None, given)


def test_memory_corruption_keeps_k(scene: Scene) -> None:
    mem = _memory(scene, 200)
    src = _memory_source(scene, "irls-gm", 50, mem)
    q = np.array(scene.nominal)
    s = geometric_features(scene, q[None])[0][0]
    src.start(q, s, _probe(scene))
    n = src.corrupt_memory(OutlierSpec("occlusion", 0.3, 0), np.random.default_rng(1), 100.0)
    assert n == 60
    assert src.memory_size == 200 and src.est.get_params()["k"] == 50
    S = src.est.memory_s_
    changed = np.any(mem[1] != S, axis=1)
    assert int(changed.sum()) == 60  # round(0.3 * 200) rows ...
    lost = (S[:, 0::2] == 0.0) & (S[:, 1::2] == 0.0)
    np.testing.assert_array_equal(lost.sum(axis=1), changed.astype(int))  # ... lose a marker
    np.testing.assert_array_equal(src.est.memory_q_, mem[0])


def test_make_jacobian_source(scene: Scene) -> None:
    for method in METHODS:
        src = make_jacobian_source(scene, ServoOptions(estimator=method, k=30), None)
        assert isinstance(src, MemorySource) and src.name == method
        assert isinstance(src.est, LocalJacobianEstimator)
        assert src.est.get_params()["method"] == method and src.k == 30
        assert src.warm_start == (method != "lls")  # LLS has no iterations to warm-start
    rls = make_jacobian_source(scene, ServoOptions(estimator="rls", rho=0.9), None)
    assert isinstance(rls, SecantSource) and rls.rls and rls.rho == 0.9
    assert make_jacobian_source(scene, ServoOptions(estimator="broyden"), None).name == "broyden"
    assert isinstance(
        make_jacobian_source(scene, ServoOptions(estimator="analytic"), None), AnalyticSource
    )
    with pytest.raises(ParameterError, match=r"^estimator must be one of"):
        make_jacobian_source(scene, ServoOptions(estimator="magic"), None)


def test_auto_is_numpy_online_for_a_norm_without_a_kernel_code(
    scene: Scene, monkeypatch: pytest.MonkeyPatch
) -> None:
    # a plugin's norm has no kernel code: the servo's memory must run it on numpy, not
    # pick numba (whose kernel refuses the norm) because the loop is online
    from vmj.estimation import params
    from vmj.estimation.norms import NORMS

    monkeypatch.setattr(params, "numba_available", lambda: True)
    bw = NORMS["bw"]
    assert _memory_source(scene, "irls-bw", 50, None).est.get_params()["backend"] == "numba"
    monkeypatch.setattr(type(bw), "KERNEL_CODE", -1)  # bw as a plugin's numpy-only norm
    mem, r = _memory(scene, 80), scene.robot
    src = _memory_source(scene, "irls-bw", 50, mem)
    assert src.est.get_params()["backend"] == "numpy"
    given = LocalJacobianEstimator("irls-bw", k=50, backend="numpy")
    numpy_src = MemorySource(given, mem, 0.01, r.lower_array, r.upper_array)
    q = np.array(scene.nominal)
    s = geometric_features(scene, q[None])[0][0]
    for a in (src, numpy_src):
        a.start(q, s, _probe(scene))
    np.testing.assert_array_equal(src.step(q, s, s).J, numpy_src.step(q, s, s).J)
    assert resolve_backend("auto", 0, online=True, norm=bw) == "numpy"
    assert resolve_backend("auto", 10**9, norm=bw) == "numpy"
    with pytest.raises(VmjError, match=r"^the numba backend does not know the norm TukeyBiweight$"):
        resolve_backend("numba", 0, norm=bw)

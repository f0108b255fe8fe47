"""The online sources offline (``vmj estimate --online``): a filter along a trajectory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tests.conftest import RunVmj
from vmj.data import io
from vmj.errors import VmjError
from vmj.servo.filters import kf_update, prior_blocks
from vmj.servo.offline import initial_jacobian, run_online
from vmj.servo.options import ServoOptions
from vmj.servo.secant import broyden_update
from vmj.sim.features import exact_jacobian, geometric_features
from vmj.sim.scene import Scene


def _trajectory(scene: Scene, n: int = 60) -> tuple[np.ndarray, ...]:
    """The 2N probing motions about the box's centre, then a smooth path."""
    lo, hi = scene.region
    c, h, N = (lo + hi) / 2, (hi - lo) / 2, lo.size
    probe = [c, *(c + 0.01 * e for e in np.eye(N)), *(c - 0.01 * e for e in np.eye(N))]
    t = np.linspace(0, 1, n)[:, None]
    path = c + 0.5 * h * np.sin(2 * np.pi * t * (1 + 0.2 * np.arange(N)))
    Q = np.vstack([np.array(probe), path])
    S = geometric_features(scene, Q)[0]
    return Q, S, exact_jacobian(scene, Q)


def test_each_row_holds_the_update_chain_from_the_initial_j(scene: Scene) -> None:
    Q, S, J_ref = _trajectory(scene)
    N = Q.shape[1]
    res = run_online(["broyden", "kf"], Q, S, J_ref)
    P = Q.shape[0]
    n = P - 2 * N - 1
    assert res.method == ["broyden"] * n + ["kf"] * n
    np.testing.assert_array_equal(res.query[:n], np.arange(2 * N + 1, P))
    J0 = initial_jacobian(Q, S)
    o = ServoOptions()
    Jb, Jk, Pk = (
        J0,
        J0,
        prior_blocks(J0.shape[0], J0.shape[1], 2 * o.measurement_noise / (2 * o.probe_step) ** 2),
    )
    for i, t in enumerate(range(2 * N + 1, P)):
        dq, ds = Q[t] - Q[t - 1], S[t] - S[t - 1]
        Jb = broyden_update(Jb, dq, ds)
        Jk, Pk = kf_update(Jk, Pk, dq, ds, o.process_noise, o.measurement_noise)
        np.testing.assert_allclose(res.fit.J[i], Jb, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(res.fit.J[n + i], Jk, rtol=1e-12, atol=1e-9)
    assert res.error is not None
    want = np.linalg.norm(res.fit.J - np.tile(J_ref[2 * N + 1 :], (2, 1, 1)), axis=(1, 2))
    np.testing.assert_allclose(res.error, want, rtol=1e-12)


def test_the_initial_j_of_central_probes_is_the_probes_least_squares(scene: Scene) -> None:
    Q, S, J_ref = _trajectory(scene)
    J0 = initial_jacobian(Q, S)
    # near the exact J at the first row (central-difference-like motions of 0.01 rad)
    assert np.linalg.norm(J0 - J_ref[0]) / np.linalg.norm(J_ref[0]) < 0.02


def test_memory_estimators_and_short_trajectories_are_refused(scene: Scene) -> None:
    Q, S, _ = _trajectory(scene)
    with pytest.raises(VmjError, match=r"^--online runs the online sources \(broyden, rls, kf"):
        run_online(["irls-gm"], Q, S)
    with pytest.raises(VmjError, match=r"^a trajectory of 9 rows is too short: it needs 10"):
        run_online(["kf"], Q[:9], S[:9])
    still = np.repeat(Q[:1], 12, axis=0)
    with pytest.raises(VmjError, match=r"span 0 of 4 joint directions"):
        run_online(["kf"], still, np.repeat(S[:1], 12, axis=0))


def test_the_cli_writes_one_scored_row_per_row_and_estimator(
    scene: Scene,
    tmp_path: Path,
    vmj: RunVmj,
) -> None:
    Q, S, J_ref = _trajectory(scene, n=30)
    traj = tmp_path / "traj.parquet"
    io.write_table(traj, io.visual_motor_columns(Q, S, J=J_ref), io.provenance({"step": "test"}))
    out = tmp_path / "res.parquet"
    r = vmj("estimate", "--online", traj, "--estimator", "kf,rmckf", "-o", out, "-q")
    assert r.code == 0, r.err
    io.read_results(out)  # a scored results file
    res = pq.read_table(out).to_pydict()
    n = Q.shape[0] - 2 * Q.shape[1] - 1
    assert list(res["estimator"]) == ["kf"] * n + ["rmckf"] * n
    assert np.all(np.isfinite(res["error"])) and set(res["k"]) == {0}
    bad = vmj("estimate", traj, "--online", traj, "-o", tmp_path / "x.parquet")
    assert bad.code == 2 and bad.err.startswith("vmj: error: give MEMORY and --queries, or")
    assert not (tmp_path / "x.parquet").exists()

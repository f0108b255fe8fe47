"""The run log: one row a step, grown as the run goes, the file's columns at the end."""

from __future__ import annotations

import tracemalloc
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from vmj.errors import ParameterError
from vmj.servo.log import RunLog
from vmj.servo.loop import servo
from vmj.servo.options import MAX_STEPS, NO_ESTIMATE, ServoOptions
from vmj.sim.scene import Scene

N, M = 4, 16
L = M // 2

#: the run log's columns for N = 4 joints and M = 16 features, in the file's order
COLUMNS = [
    "step", "frame", "t", "leg",
    *(f"q_{j}" for j in range(N)), *(f"s_{i}" for i in range(M)),
    *(f"visible_{i}" for i in range(L)), *(f"dq_{j}" for j in range(N)),
    "image_error_px", "position_error_m", "cond", "memory_size", "estimator",
    "n_inliers", "iterations", "status", "n_visible", "outlier", "clamped", "limited",
    *(f"seen_s_{i}" for i in range(M)), *(f"seen_visible_{i}" for i in range(L)),
    *(f"weight_{i}" for i in range(L)), "seen_error_px", "control_error_px",
    "measurement_outlier", "damping", "gain",
]  # fmt: skip


def _fill(log: RunLog, n: int, rng: np.random.Generator) -> dict[str, list[Any]]:
    """Append ``n`` random rows (every third without a command); the rows as lists."""
    rows: dict[str, list[Any]] = {k: [] for k in ("q", "s", "vis", "leg", "mem", "err")}
    rows |= {k: [] for k in ("dq", "cond", "inl", "it", "status", "out", "clamped", "limited")}
    for i in range(n):
        q, s = rng.normal(size=N), rng.normal(size=M) * 100
        vis = rng.random(L) < 0.8
        leg, mem, err = i // 50, 500 + i, float(rng.random() * 300)
        log.append(q, s, vis, leg, mem, err)
        cmd: tuple[Any, ...] = (np.zeros(N), np.nan, -1, -1, NO_ESTIMATE, False, False, False)
        if i % 3:
            cmd = (
                rng.normal(size=N) * 0.01,
                float(rng.random() * 1e3),
                int(rng.integers(4, 200)),
                int(rng.integers(1, 100)),
                int(rng.integers(0, 5)),
                bool(rng.random() < 0.3),
                bool(rng.random() < 0.5),
                bool(rng.random() < 0.2),
            )
            dq, cond, inl, it, status, out, clamped, limited = cmd
            log.command(dq, cond, inl, it, status, outlier=out, clamped=clamped, limited=limited)
        for key, value in zip(
            ("q", "s", "vis", "leg", "mem", "err"), (q, s, vis, leg, mem, err), strict=True
        ):
            rows[key].append(value)
        for key, value in zip(
            ("dq", "cond", "inl", "it", "status", "out", "clamped", "limited"), cmd, strict=True
        ):
            rows[key].append(value)
    return rows


def _reference(rows: dict[str, list[Any]], pos: NDArray[np.float64]) -> dict[str, NDArray[Any]]:
    """The columns as the loop built them before the log grew: from whole arrays."""
    n = len(rows["leg"])
    q, s, vis, dq = (np.array(rows[k]) for k in ("q", "s", "vis", "dq"))
    ref: dict[str, NDArray[Any]] = {
        "step": np.arange(n, dtype=np.int64),
        "frame": np.arange(n, dtype=np.int64),
        "t": np.arange(n, dtype=np.float64) / 60.0,
        "leg": np.array(rows["leg"], dtype=np.int64),
    }
    ref |= {f"q_{j}": q[:, j] for j in range(N)} | {f"s_{i}": s[:, i] for i in range(M)}
    ref |= {f"visible_{i}": vis[:, i] for i in range(L)} | {f"dq_{j}": dq[:, j] for j in range(N)}
    ref |= {
        "image_error_px": np.array(rows["err"], dtype=np.float64),
        "position_error_m": pos,
        "cond": np.array(rows["cond"], dtype=np.float64),
        "memory_size": np.array(rows["mem"], dtype=np.int64),
        "estimator": np.array(["irls-gm"] * n, dtype=object),
        "n_inliers": np.array(rows["inl"], dtype=np.int64),
        "iterations": np.array(rows["it"], dtype=np.int64),
        "status": np.array(rows["status"], dtype=np.int8),
        "n_visible": vis.sum(axis=1).astype(np.int64),
        "outlier": np.array(rows["out"], dtype=bool),
        "clamped": np.array(rows["clamped"], dtype=bool),
        "limited": np.array(rows["limited"], dtype=bool),
    }
    # nothing was given of what the controller saw: it saw the truth, weights 1 if seen
    ref |= {f"seen_s_{i}": s[:, i] for i in range(M)}
    ref |= {f"seen_visible_{i}": vis[:, i] for i in range(L)}
    ref |= {f"weight_{i}": vis[:, i].astype(np.float64) for i in range(L)}
    ref |= {
        "seen_error_px": np.array(rows["err"], dtype=np.float64),
        "control_error_px": np.array(rows["err"], dtype=np.float64),
        "measurement_outlier": np.zeros(n, dtype=bool),
        # the test's commands give no damping or gain: NaN
        "damping": np.full(n, np.nan),
        "gain": np.full(n, np.nan),
    }
    return ref


@pytest.mark.parametrize("n", [1, 7, 64, 65, 300])
def test_columns_equal_the_reference(n: int) -> None:
    rng = np.random.default_rng(n)
    log = RunLog(N, M, capacity=8)
    rows = _fill(log, n, rng)
    assert len(log) == n
    pos = rng.random(n)
    cols = log.columns("irls-gm", pos)
    ref = _reference(rows, pos)
    assert list(cols) == COLUMNS == list(ref)
    for name in COLUMNS:
        a, b = cols[name], ref[name]
        assert a.dtype == b.dtype, name
        assert a.shape == (n,) and a.flags.c_contiguous and a.flags.writeable, name
        if a.dtype == object:
            assert list(a) == list(b)
        else:
            assert a.tobytes() == b.tobytes(), name  # bit for bit (NaNs included)


def test_the_log_grows_by_doubling() -> None:
    log = RunLog(N, M, capacity=4)
    rng = np.random.default_rng(0)
    capacities = []
    for i in range(100):
        log.append(rng.normal(size=N), rng.normal(size=M), np.ones(L, bool), 0, i, 1.0)
        capacities.append(log.capacity)
    assert capacities[:5] == [4, 4, 4, 4, 8]
    assert sorted(set(capacities)) == [4, 8, 16, 32, 64, 128]
    # the rows written before a growth are kept
    np.testing.assert_array_equal(log.view("memory_size"), np.arange(100))


def test_memory_is_proportional_to_the_rows() -> None:
    row_bytes = RunLog(N, M, capacity=1).nbytes
    # the truth, the seen features and the weights: 429 bytes a step
    # (and the law's damping and gain: 16 more)
    assert row_bytes == 8 * (N + M + N) + L + 8 * 6 + 1 + 3 + 8 * M + L + 8 * L + 8 * 2 + 1 + 16
    for n in (10, 1000, 20000):
        log = RunLog(N, M)
        rng = np.random.default_rng(n)
        q, s, vis = rng.normal(size=N), rng.normal(size=M), np.ones(L, bool)
        for _ in range(n):
            log.append(q, s, vis, 0, 0, 0.0)
        assert log.nbytes <= max(2 * n, 64) * row_bytes


def test_a_huge_step_budget_allocates_only_the_steps_run(scene: Scene) -> None:
    """--steps 10**6 would be 430 MB of log up front; the run converges in about 100 steps."""
    tracemalloc.start()
    try:
        r = servo(scene, ServoOptions(estimator="analytic", seed=1, steps=MAX_STEPS))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert r.status == "converged"
    assert len(r.log["step"]) < 300
    assert peak < 20e6


def test_views_and_misuse() -> None:
    log = RunLog(N, M)
    with pytest.raises(ValueError, match="before the first row"):
        log.command(np.zeros(N), 1.0, 1, 1, 0, outlier=False, clamped=False, limited=False)
    log.append(np.ones(N), np.ones(M), np.ones(L, bool), 0, 5, 2.0)
    assert log.n_commands == 0
    log.command(np.ones(N), 1.0, 1, 1, 0, outlier=True, clamped=False, limited=False)
    assert log.n_commands == 1
    v = log.view("q")
    assert v.shape == (1, N) and not v.flags.writeable
    with pytest.raises(ValueError, match="position_error_m"):
        log.columns("lls", np.zeros(2))
    with pytest.raises(ValueError, match="capacity"):
        RunLog(N, M, capacity=0)


def test_steps_beyond_the_bound_are_refused_up_front(scene: Scene) -> None:
    with pytest.raises(ParameterError, match=r"steps must be an integer in \[0, 1000000\]"):
        servo(scene, ServoOptions(estimator="analytic", steps=MAX_STEPS + 1))

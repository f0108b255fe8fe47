"""`vmj estimate`: long-form results, any N and M, options, error paths."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from tests.conftest import RunVmj, default_sigint
from vmj._types import Array
from vmj.data import io

ALL = "lls,irls-gm,irls-bw,irls-huber,irls-cauchy,irls-l1,irls-ls"


def _linear_files(
    tmp_path: Path, N: int, M: int, P: int = 400, B: int = 30, seed: int = 0
) -> tuple[Path, Path, Array]:
    """A memory and scored queries of an exactly linear map s = A q + b (any N, M)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(0, 300, size=(M, N))
    b = rng.uniform(100, 400, size=M)
    Q = rng.uniform(-0.1, 0.1, size=(P, N))
    Qc = rng.uniform(-0.05, 0.05, size=(B, N))
    mem, qry = tmp_path / f"mem{N}x{M}.parquet", tmp_path / f"qry{N}x{M}.parquet"
    io.write_table(mem, io.visual_motor_columns(Q, Q @ A.T + b), {})
    J = np.broadcast_to(A, (B, M, N)).copy()
    io.write_table(qry, io.visual_motor_columns(Qc, Qc @ A.T + b, J=J), {})
    return mem, qry, A


def _options(path: Path) -> dict[str, object]:
    """The options the results file records (a results file is not a visual-motor table)."""
    provenance = json.loads(pq.read_schema(path).metadata[b"vmj"])
    options = provenance["steps"][-1]["options"]
    assert isinstance(options, dict)
    return options


@pytest.mark.parametrize(("N", "M"), [(4, 16), (6, 10), (2, 3)])
def test_exact_recovery_for_any_n_and_m(tmp_path: Path, vmj: RunVmj, N: int, M: int) -> None:
    mem, qry, A = _linear_files(tmp_path, N, M)
    out = tmp_path / "r.parquet"
    r = vmj("estimate", mem, "--queries", qry, "--estimator", ALL, "--k", f"{N + 4},50",
            "-o", out, "--save-jacobians")  # fmt: skip
    assert r.code == 0, r.err
    t = pq.read_table(out).to_pydict()
    assert {"query", "estimator", "k", "error", "iterations", "converged", "status"} <= set(t)
    assert len(t["query"]) == 7 * 2 * 30
    assert max(t["error"]) < 1e-6 * np.linalg.norm(A)
    assert set(t["status"]) == {"ok"}
    J = np.column_stack([t[f"J_{i}_{j}"] for i in range(M) for j in range(N)]).reshape(-1, M, N)
    np.testing.assert_allclose(J, np.broadcast_to(A, J.shape), atol=1e-6 * np.abs(A).max())
    assert "mean error" in r.err  # the summary table


def test_unscored_queries_have_no_error_column(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry, _ = _linear_files(tmp_path, 4, 16)
    t = io.read_table(qry)
    plain = tmp_path / "plain.parquet"
    io.write_table(plain, io.visual_motor_columns(t.q, t.s), {})
    out = tmp_path / "r.parquet"
    r = vmj("estimate", mem, "--queries", plain, "--estimator", "irls-gm", "--k", 40, "-o", out)
    assert r.code == 0, r.err
    assert "error" not in pq.read_schema(out).names


def test_results_are_deterministic(tmp_path: Path, vmj: RunVmj) -> None:
    mem = tmp_path / "m.parquet"
    qry = tmp_path / "q.parquet"
    assert vmj("collect", "--n", 600, "--seed", 1, "--noise-px", 0.5, "-o", mem).code == 0
    assert vmj("collect", "--n", 50, "--seed", 2, "--reference", "-o", qry).code == 0
    out = tmp_path / "r.parquet"
    args = ("estimate", mem, "--queries", qry, "--estimator", "lls,irls-gm", "--k", 100, "-o", out)
    assert vmj(*args, "-q").code == 0
    first = out.read_bytes()
    assert vmj(*args, "-q").code == 0
    assert out.read_bytes() == first


def test_radius_neighbourhoods(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry, A = _linear_files(tmp_path, 4, 16)
    out = tmp_path / "r.parquet"
    r = vmj("estimate", mem, "--queries", qry, "--estimator", "lls,irls-gm", "--radius", 0.1,
            "-o", out)  # fmt: skip
    assert r.code == 0, r.err
    t = pq.read_table(out).to_pydict()
    assert set(t["k"]) == {-1} and max(t["error"]) < 1e-6 * np.linalg.norm(A)
    assert min(t["n_neighbours"]) > 4
    assert _options(out)["ks"] == [] and _options(out)["radius"] == 0.1
    both = tmp_path / "both.parquet"
    r = vmj("estimate", mem, "--queries", qry, "--k", 10, "--radius", 0.1, "-o", both)
    assert r.code == 2 and "exactly one of" in r.err and len(r.err.strip().splitlines()) == 1
    assert not both.exists()


def test_defaults_and_options_reach_the_run(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry, _ = _linear_files(tmp_path, 4, 16)
    out = tmp_path / "r.parquet"
    assert vmj("estimate", mem, "--queries", qry, "-o", out, "-q").code == 0
    assert _options(out) == {
        "methods": ["lls", "irls-gm", "irls-bw"], "ks": [100, 200], "radius": None,
        "tol": 1e-6, "max_iter": 100, "init": "centred", "scale": "fixed", "backend": "auto",
        "k_auto": False, "weighting": "pair", "seed": 0, "model": "linear",
    }  # fmt: skip
    r = vmj("estimate", mem, "--queries", qry, "--estimator", " irls-bw , lls", "--k", "30, 60",
            "--tol", 1e-3, "--max-iter", 2, "--init", "ones", "--scale", "residual",
            "--backend", "numpy", "--model", "affine", "-o", out, "-q")  # fmt: skip
    assert r.code == 0, r.err
    assert _options(out) == {
        "methods": ["irls-bw", "lls"], "ks": [30, 60], "radius": None,
        "tol": 1e-3, "max_iter": 2, "init": "ones", "scale": "residual", "backend": "numpy",
        "k_auto": False, "weighting": "pair", "seed": 0, "model": "affine",
    }  # fmt: skip
    t = pq.read_table(out).to_pydict()
    assert len(t["query"]) == 2 * 2 * 30
    irls = [i for e, i in zip(t["estimator"], t["iterations"], strict=True) if e == "irls-bw"]
    assert max(irls) <= 2


def _bad(tmp_path: Path, name: str, cols: dict[str, np.ndarray]) -> Path:
    p = tmp_path / name
    io.write_table(p, cols, {})
    return p


HELP = "(see 'vmj estimate --help')"


def test_error_paths(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry, _ = _linear_files(tmp_path, 4, 16)
    mem6, _, _ = _linear_files(tmp_path, 6, 16)
    mem4x10, _, _ = _linear_files(tmp_path, 4, 10)
    t = io.read_table(mem)
    q_nan = t.q.copy()
    q_nan[3, 1] = np.nan
    s_inf = t.s.copy()
    s_inf[5, 2] = np.inf
    junk = tmp_path / "junk.parquet"
    junk.write_text("hello")
    qnan = _bad(tmp_path, "qnan.parquet", io.visual_motor_columns(q_nan, t.s))
    sinf = _bad(tmp_path, "sinf.parquet", io.visual_motor_columns(t.q, s_inf))
    nos = _bad(tmp_path, "nos.parquet", {"q_0": t.q[:, 0]})
    cases: list[tuple[tuple[object, ...], str]] = [
        ((mem6, "--queries", qry), "N=6 joints but the queries have N=4"),
        ((mem4x10, "--queries", qry), "M=10 features but the queries have M=16"),
        ((mem, "--queries", qry, "--k", 401),
         "--k must be at most 400, the number of pairs in the memory, got 401"),
        ((mem, "--queries", qry, "--k", 3), "--k must be at least 4, the number of joints"),
        ((qnan, "--queries", qry), "NaN or inf"),
        ((sinf, "--queries", qry), "NaN or inf"),
        ((nos, "--queries", qry), "no feature columns"),
        ((junk, "--queries", qry), "not a readable Parquet file"),
        ((mem, "--queries", tmp_path / "missing.parquet"), "no such file"),
        ((mem, "--queries", qry, "--estimator", "irls-magic"),
         "--estimator must be one of lls, irls-ls, irls-l1, irls-huber, irls-bw, irls-gm, "
         "irls-cauchy, got 'irls-magic'"),
        ((mem, "--queries", qry, "--radius", -1),
         "--radius must be a finite number > 0 or None, got -1.0"),
        ((mem, "--queries", qry, "--tol", -1), "--tol must be a finite number >= 0, got -1.0"),
        ((mem, "--queries", qry, "--max-iter", 0), "--max-iter must be an integer >= 1, got 0"),
        ((mem, "--queries", qry, "--init", "magic"), "Invalid value for '--init'"),
        ((mem, "--queries", qry, "--backend", "gpu"), "Invalid value for '--backend'"),
        ((mem, "--queries", qry, "--k", "100,,200"), f"--k: empty item in '100,,200' {HELP}"),
        ((mem, "--queries", qry, "--k", ""),
         f"--k: expected a comma list, got an empty string {HELP}"),
        ((mem, "--queries", qry, "--k", "50,x"),
         f"--k: expected comma-separated integers, got '50,x' {HELP}"),
        ((mem, "--queries", qry, "--k", "50,50"), f"--k: '50' given twice in '50,50' {HELP}"),
        ((mem, "--queries", qry, "--estimator", "lls,"),
         f"--estimator: empty item in 'lls,' {HELP}"),
        ((mem, "--queries", qry, "--estimator", "lls,lls"),
         f"--estimator: 'lls' given twice in 'lls,lls' {HELP}"),
        ((mem, "--queries", qry, "--k", "auto,100"),
         f"--k: auto stands alone (one K per estimator), got 'auto,100' {HELP}"),
        ((mem, "--queries", qry, "--k", "auto", "--radius", 0.1),
         "--k must be alone: k=auto takes no other k and no radius, got 'auto'"),
        ((mem, "--queries", qry, "--k", "AUTO"),
         f"--k: expected comma-separated integers, got 'AUTO' {HELP}"),
        ((mem, "--queries", qry, "--k", "auto", "--estimator", "lls",
          "--max-iter", 0), "--max-iter must be an integer >= 1, got 0"),
    ]  # fmt: skip
    out = tmp_path / "out.parquet"
    for args, message in cases:
        r = vmj("estimate", *args, "-o", out)
        assert r.code == 2, (args, r.err)
        assert message in r.err, (message, r.err)
        assert len(r.err.strip().splitlines()) == 1 and "Traceback" not in r.err
        assert not out.exists()
    # a reference with the wrong number of J columns
    cols = dict(io.read_table(qry).columns)
    del cols["J_15_3"]
    r = vmj("estimate", mem, "--queries", _bad(tmp_path, "badref.parquet", cols), "-o", out)
    assert r.code == 2 and "J_15_3 is missing" in r.err


def _sim_files(tmp_path: Path, vmj: RunVmj) -> tuple[Path, Path]:
    mem, qry = tmp_path / "m.parquet", tmp_path / "q.parquet"
    assert vmj("collect", "--n", 600, "--seed", 1, "--noise-px", 1, "-o", mem, "-q").code == 0
    assert vmj("collect", "--n", 40, "--seed", 2, "--reference", "-o", qry, "-q").code == 0
    return mem, qry


def test_k_auto_and_the_json_summary(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry = _sim_files(tmp_path, vmj)
    out = tmp_path / "r.parquet"
    r = vmj("estimate", mem, "--queries", qry, "--k", "auto", "--estimator", "lls,irls-gm",
            "-o", out, "--json")  # fmt: skip
    assert r.code == 0, r.err
    doc = json.loads(r.out)  # one document, nothing else on stdout
    t = pq.read_table(out).to_pydict()
    chosen = {m: doc["k_auto"][m]["k"] for m in ("lls", "irls-gm")}
    for m, k in chosen.items():
        assert k in (25, 50, 100, 200, 400)
        losses = doc["k_auto"][m]["losses"]
        assert losses[str(k)] == min(losses.values())
        ks = {kk for e, kk in zip(t["estimator"], t["k"], strict=True) if e == m}
        assert ks == {k}  # the k column holds the K used
    assert _options(out)["k_auto"] is True and _options(out)["ks"] == []
    provenance = json.loads(pq.read_schema(out).metadata[b"vmj"])
    assert provenance["steps"][-1]["k_auto"] == doc["k_auto"]
    assert doc["queries"] == 40 and doc["rows"] == 80 and doc["scored"] is True
    for row in doc["summary"]:
        err = np.array([e for e, m in zip(t["error"], t["estimator"], strict=True)
                        if m == row["estimator"]])  # fmt: skip
        assert row["mean_error"] == pytest.approx(err.mean())
        assert row["p95_error"] == pytest.approx(np.percentile(err, 95))
        assert row["status_counts"]["ok"] + row["not_ok"] == row["queries"] == 40
        assert 0 < row["mean_rel_error"] < row["mean_worst_direction_error"]
    # the rule "same inputs, same bytes" holds for auto too
    first = out.read_bytes()
    assert vmj("estimate", mem, "--queries", qry, "--k", "auto", "--estimator", "lls,irls-gm",
               "-o", out, "--json").out == r.out  # fmt: skip
    assert out.read_bytes() == first


def test_corruption_columns(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry = _sim_files(tmp_path, vmj)
    bad, out = tmp_path / "bad.parquet", tmp_path / "r.parquet"
    r = vmj("corrupt", mem, "--type", "mistracking", "--fraction", 0.2, "--seed", 7, "-o", bad)
    assert r.code == 0, r.err
    assert vmj("estimate", bad, "--queries", qry, "--k", 50, "-o", out, "-q").code == 0
    t = pq.read_table(out).to_pydict()
    assert set(t["corruption_type"]) == {"mistracking"} and set(t["corruption_seed"]) == {7}
    assert set(t["corruption_fraction"]) == {0.2} and set(t["corruption_markers"]) == {1}
    assert vmj("estimate", mem, "--queries", qry, "--k", 50, "-o", out, "-q").code == 0
    t = pq.read_table(out).to_pydict()
    assert set(t["corruption_type"]) == {"none"} and set(t["corruption_seed"]) == {-1}
    # errors: rel and worst-direction against the query's own reference
    J = io.read_table(qry).jacobians()
    err = np.asarray(t["error"][:40])
    rel = np.asarray(t["rel_error"][:40])
    np.testing.assert_allclose(rel, err / np.linalg.norm(J, axis=(1, 2)), rtol=1e-12)


def test_an_output_never_replaces_an_input(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry, _ = _linear_files(tmp_path, 4, 16)
    before = mem.read_bytes(), qry.read_bytes()
    for target in (mem, qry, tmp_path / "x" / ".." / mem.name):
        r = vmj("estimate", mem, "--queries", qry, "-o", target)
        assert r.code == 2 and len(r.err.strip().splitlines()) == 1, r.err
    assert (mem.read_bytes(), qry.read_bytes()) == before


def test_weighting_init_and_seed_options(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry, A = _linear_files(tmp_path, 4, 16)
    out = tmp_path / "r.parquet"
    r = vmj("estimate", mem, "--queries", qry, "--estimator", "irls-gm", "--k", 60,
            "--weighting", "marker", "--init", "ransac", "--seed", 4, "-o", out, "-q")  # fmt: skip
    assert r.code == 0, r.err
    options = _options(out)
    assert (options["weighting"], options["init"], options["seed"]) == ("marker", "ransac", 4)
    assert max(pq.read_table(out).to_pydict()["error"]) < 1e-6 * np.linalg.norm(A)
    r = vmj("estimate", mem, "--queries", qry, "--weighting", "magic", "-o", out)
    assert r.code == 2 and "Invalid value for '--weighting'" in r.err
    r = vmj("estimate", mem, "--queries", qry, "--seed", -1, "-o", out)
    assert r.code == 2 and "--seed must be" in r.err


def test_model_option_fits_the_local_model(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry, A = _linear_files(tmp_path, 4, 16)
    out = tmp_path / "r.parquet"
    r = vmj("estimate", mem, "--queries", qry, "--estimator", "lls,irls-gm", "--k", 40,
            "--model", "quadratic", "-o", out, "--json")  # fmt: skip
    assert r.code == 0, r.err
    t = pq.read_table(out).to_pydict()
    assert set(t["model"]) == {"quadratic"} and max(t["error"]) < 1e-6 * np.linalg.norm(A)
    assert {row["model"] for row in json.loads(r.out)["summary"]} == {"quadratic"}
    plain = tmp_path / "plain.parquet"
    assert vmj("estimate", mem, "--queries", qry, "--k", 40, "-o", plain, "-q").code == 0
    assert "model" not in pq.read_schema(plain).names  # linear: the paper's columns
    bad = tmp_path / "bad.parquet"
    r = vmj("estimate", mem, "--queries", qry, "--model", "spline", "-o", bad)
    assert r.code == 2 and "--model" in r.err and len(r.err.strip().splitlines()) == 1
    assert not bad.exists()


def test_model_auto_records_every_loss(tmp_path: Path, vmj: RunVmj) -> None:
    mem, qry, _ = _linear_files(tmp_path, 4, 16, P=900)
    out = tmp_path / "r.parquet"
    r = vmj("estimate", mem, "--queries", qry, "--estimator", "irls-gm", "--k", "auto",
            "--model", "auto", "-o", out, "-q")  # fmt: skip
    assert r.code == 0, r.err
    provenance = json.loads(pq.read_schema(out).metadata[b"vmj"])
    choice = provenance["steps"][-1]["k_auto"]["irls-gm"]
    assert {"linear:100", "affine:800", "quadratic:800"} <= set(choice["model_losses"])
    losses = choice["model_losses"]
    assert losses[f"{choice['model']}:{choice['k']}"] == min(losses.values())  # the least loss
    t = pq.read_table(out).to_pydict()
    assert set(t["model"]) == {choice["model"]} and set(t["k"]) == {choice["k"]}


#: runs of the interrupt test (the issue's floor: 20 of 20 without a crash)
INTERRUPT_RUNS = 20


@pytest.mark.slow  # 20 processes estimating 200,000 queries (about 2 minutes on 2 cores)
def test_ctrl_c_during_a_long_estimate_exits_130_without_a_crash(
    tmp_path: Path, vmj: RunVmj
) -> None:
    """SIGINT at times spread over the neighbour search and the fits: every run prints
    the one interrupt line and exits 130 (no segmentation fault of the search's threads at
    shutdown: exit -11 in 5 of 8 runs before), and leaves no output or temporary file."""
    import signal
    import subprocess
    import sys
    import time

    assert vmj("collect", "--n", 300, "--seed", 1, "-o", tmp_path / "m.parquet", "-q").code == 0
    assert vmj("collect", "--n", 200_000, "--seed", 2, "-o", tmp_path / "q.parquet", "-q").code == 0
    # the command line's own process, saying from inside main's guard (main calls _main
    # there) that it runs, so that the first signal may come at once: the interpreter looks
    # for a signal as it enters a function, before main's first statement can guard it
    script = "\n".join([
        "import importlib, signal, sys",
        "cli = importlib.import_module('vmj.cli.app')",
        "inner = cli._main",
        "def ready(argv):",
        "    print('ready', signal.getsignal(signal.SIGINT) is signal.default_int_handler,",
        "          file=sys.stderr, flush=True)",
        "    return inner(argv)",
        "cli._main = ready",
        "sys.exit(cli.main())",
    ])  # fmt: skip
    argv = [sys.executable, "-c", script, "estimate", "m.parquet",
            "--queries", "q.parquet", "--k", "50", "-o", "r.parquet"]  # fmt: skip
    codes = []
    for run in range(INTERRUPT_RUNS):
        proc = subprocess.Popen(
            argv, cwd=tmp_path, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint
        )
        assert proc.stderr is not None and proc.stderr.readline() == "ready True\n"
        time.sleep(0.25 * run)  # from the start-up through the search into the fits
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        codes.append(proc.returncode)
        assert proc.returncode == 130, (run, proc.returncode, err[-2000:])
        assert err.strip().splitlines()[-1] == "vmj: interrupted; no output written", err
        assert sorted(p.name for p in tmp_path.iterdir()) == ["m.parquet", "q.parquet"]
    assert codes == [130] * INTERRUPT_RUNS

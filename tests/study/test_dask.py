"""The same plan on a real Dask cluster, and a sweep killed halfway, give the same dataset."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import RunVmj
from tests.study.conftest import SMALL_PLAN, dataset

#: clusters and processes of their own: run by `pytest -m slow` (and .ci/run)
pytestmark = pytest.mark.slow

_BIN = Path(sys.executable).parent


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture
def scheduler(tmp_path: Path) -> Iterator[str]:
    """A scheduler and one worker started as a user does: ``dask scheduler``, ``dask worker``."""
    address = f"tcp://127.0.0.1:{_free_port()}"
    log = (tmp_path / "dask.log").open("wb")
    procs = [
        subprocess.Popen(
            [
                _BIN / "dask",
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                address.rsplit(":")[-1],
                "--no-dashboard",
            ],
            stdout=log,
            stderr=log,
        ),
    ]
    try:
        procs.append(
            subprocess.Popen(
                [
                    _BIN / "dask",
                    "worker",
                    address,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--preload",  # as docs/sweep.md says
                    "vmj.study.shared",
                    "--no-dashboard",
                ],
                stdout=log,
                stderr=log,
            )
        )
        yield address
    finally:
        for p in reversed(procs):
            _stop(p)
        log.close()


def test_a_cluster_matches_one_process(
    tmp_path: Path, vmj: RunVmj, small_plan: Path, scheduler: str
) -> None:
    one, dask = tmp_path / "one", tmp_path / "dask"
    r = vmj("sweep", small_plan, "-o", one, "-q")
    assert r.code == 0, r.err
    r = vmj("sweep", small_plan, "-o", dask, "--scheduler", scheduler, "-q")
    assert r.code == 0, r.err
    assert dataset(dask).equals(dataset(one))
    assert dataset(one).num_rows == 8 * 2 * 2 * 30


@pytest.fixture
def busy_dashboard_port() -> Iterator[None]:
    """Port 8787 (Dask's dashboard) busy, as when another cluster runs on the machine: held
    here for the test if it is free (and left alone if something holds it already)."""
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", 8787))
            s.listen()
        except OSError:
            pass  # busy already
        yield


def test_a_local_cluster_matches_one_process(
    tmp_path: Path, vmj: RunVmj, small_plan: Path, busy_dashboard_port: None
) -> None:
    one, local = tmp_path / "one", tmp_path / "local"
    assert vmj("sweep", small_plan, "-o", one, "-q").code == 0
    r = vmj("sweep", small_plan, "-o", local, "--workers", 2, "-q")
    assert (r.code, r.err) == (0, "")  # no warning of a busy port
    assert dataset(local).equals(dataset(one))


def test_a_local_cluster_starts_no_dashboard(busy_dashboard_port: None) -> None:
    """The scheduler's HTTP server listens on a free port of the loopback, without the
    dashboard's pages (a warning would be an error here: filterwarnings = error)."""
    from urllib.error import HTTPError
    from urllib.request import urlopen

    from vmj.study.runners import dask_runner

    with dask_runner(1, None, ()) as runner:
        port = runner.client.scheduler_info()["services"]["dashboard"]
        assert port != 8787
        with urlopen(f"http://127.0.0.1:{port}/health", timeout=10) as health:
            assert health.read() == b"ok"  # the server is there, and is the scheduler's
        with pytest.raises(HTTPError) as missing:
            urlopen(f"http://127.0.0.1:{port}/status", timeout=10)
        missing.value.close()
        assert missing.value.code == 404


#: one memory, 2 types x 20 fractions: 40 cells
KILL_PLAN = SMALL_PLAN.replace("fraction = [0.0, 0.3]", f"fraction = {[i / 40 for i in range(20)]}")
KILL_PLAN = KILL_PLAN.replace("seed = [1, 2]", "seed = 1")


def test_a_killed_sweep_resumes_to_the_same_dataset(tmp_path: Path, vmj: RunVmj) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(KILL_PLAN)
    killed, whole = tmp_path / "killed", tmp_path / "whole"
    proc = subprocess.Popen(
        [sys.executable, "-m", "vmj", "sweep", plan, "-o", killed, "-q"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while len(list((killed / "results").rglob("part-*.parquet"))) < 3:
        assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended too soon"
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(list((killed / "results").rglob("part-*.parquet")))
    assert 3 <= done < 40, done  # killed halfway: some cells written, whole ones only
    r = vmj("sweep", plan, "-o", killed, "-q", "--json")
    assert r.code == 0, r.err
    assert f'"computed": {40 - done}' in r.out and f'"skipped": {done}' in r.out
    assert not list((killed / "results").rglob(".*.tmp"))
    assert vmj("sweep", plan, "-o", whole, "-q").code == 0
    assert dataset(killed).equals(dataset(whole))


def test_a_terminated_sweep_says_how_many_cells_it_keeps(tmp_path: Path) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text(KILL_PLAN)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "vmj", "sweep", plan, "-o", out, "-q"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while len(list((out / "results").rglob("part-*.parquet"))) < 2:
        assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended too soon"
        time.sleep(0.005)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    done = len(list((out / "results").rglob("part-*.parquet")))
    assert proc.returncode == 128 + signal.SIGTERM
    assert err == (
        f"vmj: terminated by SIGTERM; {done} of 40 cells finished and kept in {out}; "
        "rerun the same command to resume\n"
    )
    assert not list(out.rglob("*.tmp"))


def _imported(names: tuple[str, ...]) -> list[bool]:
    return [name in sys.modules for name in names]


def test_local_workers_import_the_cells_modules_as_they_start() -> None:
    from vmj.study.execute import worker_modules
    from vmj.study.runners import dask_runner

    modules = worker_modules([])  # an estimate plan's
    assert "vmj.study.shared" in modules
    with dask_runner(1, None, modules) as runner:
        (seen,) = runner.client.run(_imported, (*modules, "vmj.servo.loop")).values()
    assert seen == [True] * len(modules) + [False]  # before any task, and only those


SERVO_PLAN = """
[servo]
estimator = ["lls", "broyden"]
seed = [0, 1]
steps = 40
outliers = "occlusion:0.3@0"
"""


def test_a_servo_plan_on_a_local_cluster_matches_one_process(tmp_path: Path) -> None:
    """A servo plan shares nothing before its first task (the cluster may still be starting)."""
    from vmj.study.keys import plan_schema
    from vmj.study.sweep import load, sweep

    plan = tmp_path / "servo.toml"
    plan.write_text(SERVO_PLAN)
    loaded = load(plan, plan_schema())
    one = sweep(loaded, tmp_path / "one")
    two = sweep(loaded, tmp_path / "two", workers=2)
    assert one.computed == two.computed == 4
    assert dataset(tmp_path / "two").equals(dataset(tmp_path / "one"))

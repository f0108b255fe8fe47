"""Fixtures shared by every test: the default scene, a seeded generator, the CLI."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from typing import Protocol

# The suite keeps its compiled modules (vmj's bytecode, pytest's rewritten test modules) in
# the checkout's __pycache__ folders even where PYTHONDONTWRITEBYTECODE is set (as it is on
# machines of the kind CI runs on): without them each test worker compiles and rewrites
# every module again on every run (collection in one process: 8.4-9.7 s of CPU cold,
# 4.2 s warm).  Set before vmj is first imported here, so that its modules are kept too.
sys.dont_write_bytecode = False

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

from vmj.cli import main  # noqa: E402
from vmj.sim.scene import Scene, default_scene  # noqa: E402

# One BLAS/OpenMP/numba thread a process: the suite runs as two pytest-xdist workers on a
# 2-core machine, and a thread pool in each worker spins against the other's (the filter
# tests' dense 112 x 112 oracles took 8.7 s with the default pools, 1.4 s with one thread).
# The workers inherit the variables (they start after this module is imported); this
# process, whose BLAS a plugin has loaded already, takes the limit from threadpoolctl.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
threadpool_limits(1)


def default_sigint() -> None:
    """``preexec_fn`` of a child a test interrupts: Ctrl-C at its default, whatever this
    process inherited (a shell starts background jobs with SIGINT ignored, and a Python
    started with it ignored never raises KeyboardInterrupt)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture(scope="session")
def scene() -> Scene:
    return default_scene()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@dataclass(frozen=True)
class CliResult:
    """What one in-process ``vmj`` run gave: exit code, stdout, stderr."""

    code: int
    out: str
    err: str


class RunVmj(Protocol):
    """The ``vmj`` fixture: ``vmj("collect", "--n", 10, ...)``; arguments go through ``str``."""

    def __call__(self, *args: object) -> CliResult: ...


@pytest.fixture
def vmj(capsys: pytest.CaptureFixture[str]) -> RunVmj:
    """Run ``vmj ARGS`` in-process through the real entry point (:func:`vmj.cli.main`)."""

    def run(*args: object) -> CliResult:
        code = main([str(a) for a in args])
        cap = capsys.readouterr()
        return CliResult(code, cap.out, cap.err)

    return run

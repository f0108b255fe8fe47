from __future__ import annotations

import numpy as np
import pytest

from vmj.cli import main
from vmj.sim.scene import Scene, default_scene


@pytest.fixture(scope="session")
def scene() -> Scene:
    return default_scene()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


class CliResult:
    def __init__(self, code: int, out: str, err: str) -> None:
        self.code, self.out, self.err = code, out, err


@pytest.fixture
def vmj(capsys: pytest.CaptureFixture[str]):  # type: ignore[no-untyped-def]
    """Run ``vmj ARGS`` in-process through the real entry point."""

    def run(*args: object) -> CliResult:
        code = main([str(a) for a in args])
        cap = capsys.readouterr()
        return CliResult(code, cap.out, cap.err)

    return run

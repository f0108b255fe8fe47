"""``vmj collect`` through the command line: options reach the library, errors name options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.conftest import RunVmj
from vmj.data import io


def test_collect_options_reach_the_file(tmp_path: Path, vmj: RunVmj) -> None:
    out = tmp_path / "m.parquet"
    r = vmj("collect", "--n", 40, "--seed", 3, "--mode", "walk", "--episode-length", 10,
            "--noise-px", 0.5, "--reference", "--nominal", "0,0.6,0,1.3",
            "--half-width", "0.1,0.1,0.1,0.1", "--width", 320, "--height", 240,
            "-o", out)  # fmt: skip
    assert r.code == 0, r.err
    assert r.out == "" and f"wrote {out}: 40 pairs, N=4 joints, M=16 features" in r.err
    t = io.read_table(out)
    step = t.provenance["steps"][-1]
    assert step["options"] == {
        "n": 40, "seed": 3, "mode": "walk", "source": "geometric", "noise_px": 0.5,
        "reference": "exact", "reference_step": 0.005, "episode_length": 10, "walk_step": 0.02,
        "jobs": 1,
    }  # fmt: skip
    assert step["scene"]["intrinsics"]["width"] == 320 and t.has_reference
    np.testing.assert_array_equal(np.asarray(t.columns["episode"])[:12], [0] * 10 + [1] * 2)
    lo, hi = np.array([-0.1, 0.5, -0.1, 1.2]), np.array([0.1, 0.7, 0.1, 1.4])
    assert np.all(t.q >= lo - 1e-12) and np.all(t.q <= hi + 1e-12)


def test_quiet_prints_nothing(tmp_path: Path, vmj: RunVmj) -> None:
    r = vmj("collect", "--n", 10, "-o", tmp_path / "m.parquet", "-q")
    assert (r.code, r.out, r.err) == (0, "", "")


@pytest.mark.parametrize(
    ("args", "line"),
    [
        (["--n", 0], "--n must be an integer >= 1, got 0"),
        (["--noise-px", -1], "--noise-px must be a finite number >= 0, got -1.0"),
        (["--episode-length", 0], "--episode-length must be an integer >= 1, got 0"),
        (["--seed", -1], "--seed must be an integer >= 0, got -1"),
        (["--jobs", 0], "--jobs must be an integer >= 1, got 0"),
        (["--width", 0], "--width must be an integer >= 1, got 0"),
        (["--nominal", "0,0.6"],
         "--nominal must be 4 finite values (rad, one per joint), got [0.0, 0.6]"),
        (["--half-width", "0,0,-1,0"], "--half-width must be 4 finite values >= 0"),
        (["--nominal", "0,,0,1"], "--nominal: empty item in '0,,0,1' (see 'vmj collect --help')"),
        (["--nominal", "0,a,0,1"],
         "--nominal: expected comma-separated numbers, got '0,a,0,1' (see 'vmj collect --help')"),
        (["--mode", "spiral"], "Invalid value for '--mode'"),
    ],
)  # fmt: skip
def test_errors_are_one_line_naming_the_option(
    tmp_path: Path, vmj: RunVmj, args: list[object], line: str
) -> None:
    out = tmp_path / "m.parquet"
    r = vmj("collect", *args, "-o", out)
    assert r.code == 2 and r.out == ""
    assert r.err.startswith(f"vmj: error: {line}") and r.err.count("\n") == 1
    assert not out.exists()

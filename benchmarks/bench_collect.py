"""Collection throughput: geometric pairs/s (with the Parquet write) and Parquet size;
peak memory of the streaming ``vmj collect`` against the whole-array write.

    python benchmarks/bench_collect.py [--quick] [--big]

``--big`` adds the peak memory of ``vmj collect --n 10000000`` (about a minute and
1.4 GB of disk).  Image-source frames/s are printed by benchmarks/bench_image.py.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def run(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "vmj", *args], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


#: the whole-array road: every array in memory, then one io.write_table (the baseline)
_AT_ONCE = """
import sys
from vmj.data import io
from vmj.sim.babble import CollectOptions, collect
from vmj.sim.scene import default_scene
d = collect(default_scene(), CollectOptions(n=int(sys.argv[1]), seed=1))
cols = io.visual_motor_columns(d["q"], d["s"], visible=d["visible"], sample=d["sample"])
io.write_table(sys.argv[2], cols, io.provenance({"step": "collect"}))
"""


def peak_mib(cmd: list[str]) -> float:
    """Peak resident memory (MiB) of one child process (its own, from wait4)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"failed: {' '.join(cmd)}")
    return usage.ru_maxrss / 1024  # kB on Linux


def memory(d: str, sizes: list[int]) -> None:
    """Peak memory of the streaming command and of the whole-array baseline, same run."""
    print(f"\n{'peak memory (RSS)':<40} {'stream':>10} {'at once':>10} {'ratio':>7}")
    for n in sizes:
        out = str(Path(d) / f"m{n}.parquet")
        streamed = peak_mib(
            [sys.executable, "-m", "vmj", "collect", "--n", str(n), "-q", "-o", out]
        )
        if n <= 2_000_000:
            at_once = peak_mib([sys.executable, "-c", _AT_ONCE, str(n), out])
            ratio = f"{at_once / streamed:6.1f}x"
            base = f"{at_once:7.0f} MiB"
        else:
            base, ratio = "(skipped)", ""
        print(
            f"{'vmj collect --n ' + format(n, ','):<40} {streamed:6.0f} MiB {base:>10} {ratio:>7}"
        )
        os.remove(out)


def line(what: str, value: str, rate: str = "") -> None:
    print(f"{what:<58} {value:>9} {rate}")


def main() -> None:
    quick = "--quick" in sys.argv
    from vmj.sim.babble import CollectOptions, collect
    from vmj.sim.scene import default_scene

    scene = default_scene()
    n_big = 200_000 if quick else 1_000_000
    with tempfile.TemporaryDirectory() as d:
        print(f"{'what':<58} {'time':>9} {'rate':>16}")
        # in-process: features only, then features + write
        t0 = time.perf_counter()
        collect(scene, CollectOptions(n=n_big, seed=1))
        t = time.perf_counter() - t0
        line(f"features only, in process, n={n_big:,}", f"{t:8.2f}s", f"{n_big / t:13,.0f}/s")
        out = Path(d) / "big.parquet"
        startup = run(["--version"])
        t = run(["collect", "--n", str(n_big), "--seed", "1", "-o", str(out), "-q"])
        line(
            "vmj collect (whole process incl. Parquet write)", f"{t:8.2f}s", f"{n_big / t:13,.0f}/s"
        )
        line("  of which interpreter + import start-up (vmj --version)", f"{startup:8.2f}s")
        kib = os.path.getsize(out) / n_big * 1000 / 1024
        line("Parquet size per 1,000 pairs (N=4, M=16, 8 visible cols)", f"{kib:8.1f} KiB")
        small = Path(d) / "small.parquet"
        run(["collect", "--n", "2000", "--seed", "1", "--reference", "-o", str(small), "-q"])
        kib = os.path.getsize(small) / 2 / 1024
        line("  with reference J (64 more columns), per 1,000 pairs", f"{kib:8.1f} KiB")
        # baseline in the same run: a per-row Python loop over the same model
        from vmj.sim.features import geometric_features

        q = np.random.default_rng(0).uniform(*scene.region, size=(2000, 4))
        t0 = time.perf_counter()
        for row in q:
            geometric_features(scene, row[None])
        t_loop = time.perf_counter() - t0
        t0 = time.perf_counter()
        geometric_features(scene, q)
        t_vec = time.perf_counter() - t0
        line(
            "baseline: per-row loop of the same numpy model, 2,000 rows",
            f"{t_loop:8.3f}s",
            f"{2000 / t_loop:13,.0f}/s",
        )
        line(
            "vectorised, same 2,000 rows",
            f"{t_vec:8.3f}s",
            f"{2000 / t_vec:13,.0f}/s  ({t_loop / t_vec:.0f}x)",
        )

    sizes = [100_000, 1_000_000] if not quick else [100_000, 400_000]
    if "--big" in sys.argv:
        sizes.append(10_000_000)
    with tempfile.TemporaryDirectory() as d:
        memory(d, sizes)


if __name__ == "__main__":
    main()

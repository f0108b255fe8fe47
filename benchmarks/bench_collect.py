"""Collection throughput: geometric pairs/s (with the Parquet write) and Parquet size.

    python benchmarks/bench_collect.py [--quick]

Image-source frames/s are printed by benchmarks/bench_image.py.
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


if __name__ == "__main__":
    main()

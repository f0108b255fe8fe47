"""The whole `vmj estimate` process vs a per-query loop and statsmodels RLM, and its imports.

    python benchmarks/bench_estimate_process.py [--quick]

1000 queries, K = 200, P = 2000 (20 % Type-2 outliers), GM and BW.  Each whole
process is run RUNS times and the median is reported (the first, numba-cache-filling
run is not counted).  The baselines are measured in the same run: (a) the bare
interpreter (`python -c pass`) and `vmj --version`; (b) `irls_loop`, a straightforward
per-query loop of the same algorithm with np.linalg.lstsq; (c) statsmodels RLM with
TukeyBiweight fitted feature by feature (16 column fits per query), timed on a subset
of the queries and scaled to 1000.  Then where the process's time goes: the import
split of one `vmj estimate` run (`python -X importtime`), grouped by top-level
package.  Without --quick, also 1000 queries on a memory of 1,000,000 pairs.
"""

from __future__ import annotations

import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

# run as `python benchmarks/...`, sys.path[0] is benchmarks/: the root makes `tests` importable
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RUNS = 7
#: modules whose presence after an estimate run is worth printing (each costs an import)
WATCH = ("pandas", "pyarrow.dataset", "scipy.spatial", "numba", "matplotlib", "rich.progress")


def seconds(*cmd: str) -> float:
    return timed(*cmd)[0]


def timed(*cmd: str) -> tuple[float, float]:
    """Wall seconds and CPU seconds (user + system) of one run of ``cmd``.

    The CPU time hardly depends on what else the machine runs; the wall time does.
    """
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def vmj(*args: str) -> float:
    return seconds(sys.executable, "-m", "vmj", *args)


def estimate_args(memory: Path, queries: Path, estimator: str, out: Path) -> list[str]:
    files = [str(memory), "--queries", str(queries), "-o", str(out)]
    return ["estimate", *files, "--estimator", estimator, "--k", "200", "-q"]


def median_of(runs: int, *cmd: str) -> tuple[float, float, float, float]:
    """Median, min and max wall seconds of ``runs`` runs of ``cmd``, and the median CPU."""
    walls, cpus = zip(*(timed(*cmd) for _ in range(runs)), strict=True)
    return statistics.median(walls), min(walls), max(walls), statistics.median(cpus)


def import_split(args: list[str]) -> None:
    """Self time of the imports of one run, by top-level package, and what got loaded."""
    code = (
        "import sys, runpy\n"
        f"sys.argv = ['vmj', *{args!r}]\n"
        "try:\n"
        "    runpy.run_module('vmj', run_name='__main__')\n"
        "except SystemExit:\n"
        "    pass\n"
        f"print('LOADED', sorted(m for m in {WATCH!r} if m in sys.modules), file=sys.stderr)\n"
    )
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", code],
        capture_output=True,
        text=True,
        check=True,
    )
    by_package: Counter[str] = Counter()
    for line in out.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+\d+ \|\s*(\S+)", line)
        if m:
            by_package[m.group(2).split(".")[0]] += int(m.group(1))
        elif line.startswith("LOADED"):
            loaded = line.removeprefix("LOADED ")
    total = sum(by_package.values()) / 1e6
    print(f"  imports of one `vmj estimate` run (python -X importtime, self time): {total:.2f} s")
    for name, us in by_package.most_common(8):
        print(f"    {name:<14} {us / 1e6:.3f} s")
    print(f"  optional heavy modules loaded: {loaded}")


def statsmodels_seconds(dQ: object, dS: object, n_sub: int) -> float:
    """statsmodels RLM (BW), 16 column fits per query, ``n_sub`` queries scaled to 1000."""
    import warnings

    import numpy as np
    import statsmodels.api as sm

    dq, ds = np.asarray(dQ), np.asarray(dS)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for b in range(n_sub):
            for i in range(ds.shape[2]):
                sm.RLM(ds[b, :, i], dq[b], M=sm.robust.norms.TukeyBiweight()).fit()
    return (time.perf_counter() - t0) / n_sub * 1000


def main() -> None:
    quick = "--quick" in sys.argv
    from tests.estimation.oracle import irls_loop
    from vmj.data import io
    from vmj.estimation.estimator import LocalJacobianEstimator
    from vmj.estimation.irls import differences
    from vmj.estimation.norms import NORMS

    with tempfile.TemporaryDirectory() as d:
        D = Path(d)
        noisy = ("--noise-px", "1", "-q")
        vmj("collect", "--n", "2000", "--seed", "1", *noisy, "-o", str(D / "m.parquet"))
        mistrack = ("--type", "mistracking", "--fraction", "0.2")
        vmj("corrupt", str(D / "m.parquet"), *mistrack, "-o", str(D / "mc.parquet"), "-q")
        reference = ("--reference", "-o", str(D / "q.parquet"))
        vmj("collect", "--n", "1000", "--seed", "2", *noisy, *reference)
        mem_path, qry_path = D / "mc.parquet", D / "q.parquet"
        vmj(*estimate_args(mem_path, qry_path, "irls-gm", D / "warm.parquet"))  # numba cache
        runs = 3 if quick else RUNS
        load = os.getloadavg()[0]
        python = median_of(runs, sys.executable, "-c", "pass")
        version = median_of(runs, sys.executable, "-m", "vmj", "--version")
        proc = {
            est: median_of(
                runs, sys.executable, "-m", "vmj", *estimate_args(mem_path, qry_path, est, D / "r")
            )
            for est in ("irls-bw", "irls-gm")
        }
        mem, qry = io.read_table(mem_path), io.read_table(qry_path)
        index = LocalJacobianEstimator(k=200).fit(mem.q, mem.s).index_  # as vmj estimate
        idx, _ = index.knn(qry.q, 200)
        dQ, dS = differences(qry.q, qry.s, mem.q[idx], mem.s[idx])
        loop = {}
        for est, norm in (("irls-gm", "gm"), ("irls-bw", "bw")):
            t0 = time.perf_counter()
            irls_loop(dQ, dS, NORMS[norm])
            loop[est] = time.perf_counter() - t0
        n_sub = 10 if quick else 30
        t_sm = statsmodels_seconds(dQ, dS, n_sub)
        print("1000 queries, K=200, P=2000, N=4, M=16 (20 % Type-2 outliers)")
        print(f"  load average before: {load:.1f} on {os.cpu_count()} cores")
        print(f"  whole processes, median of {runs} runs: wall (min-max), CPU user+system:")
        for label, t in (("python -c pass", python), ("vmj --version", version)):
            print(f"    {label}: {t[0]:.3f} s ({t[1]:.3f}-{t[2]:.3f}), CPU {t[3]:.3f} s")
        for est in ("irls-bw", "irls-gm"):
            med, lo, hi, cpu = proc[est]
            print(
                f"    vmj estimate {est}: {med:.3f} s ({lo:.3f}-{hi:.3f}), CPU {cpu:.3f} s"
                f" | per-query loop {loop[est]:.2f} s ({loop[est] / med:.1f}x)"
                f" | statsmodels RLM (BW, 16 column fits/query, {n_sub} queries scaled"
                f" to 1000) {t_sm:.1f} s ({t_sm / med:.0f}x)"
            )
        import_split(estimate_args(mem_path, qry_path, "irls-bw", D / "split.parquet"))
        if quick:
            return
        n_big = 1_000_000
        vmj("collect", "--n", str(n_big), "--seed", "5", *noisy, "-o", str(D / "big.parquet"))
        big = vmj(*estimate_args(D / "big.parquet", qry_path, "irls-gm", D / "rb.parquet"))
        print(
            f"  memory of {n_big:,} pairs: whole `vmj estimate` process, 1000 queries,"
            f" irls-gm K=200: {big:.2f} s"
        )


if __name__ == "__main__":
    main()

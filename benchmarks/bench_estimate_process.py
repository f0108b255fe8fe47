"""The whole `vmj estimate` process vs a per-query loop and statsmodels RLM.

    python benchmarks/bench_estimate_process.py [--quick]

1000 queries, K = 200, P = 2000 (20 % Type-2 outliers), GM and BW.  The baselines
are measured in the same run: (a) `irls_loop`, a straightforward per-query loop of
the same algorithm with np.linalg.lstsq; (b) statsmodels RLM with TukeyBiweight
fitted feature by feature (16 column fits per query), timed on a subset of the
queries and scaled to 1000.  Then 1000 queries on a memory of 1,000,000 pairs.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path


def vmj(*args: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "vmj", *args], check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def estimate(memory: Path, queries: Path, estimator: str, out: Path) -> float:
    """Seconds of one whole ``vmj estimate`` process (K = 200)."""
    files = [str(memory), "--queries", str(queries), "-o", str(out)]
    return vmj("estimate", *files, "--estimator", estimator, "--k", "200", "-q")


def main() -> None:
    quick = "--quick" in sys.argv
    import warnings

    from vmj.data import io
    from vmj.estimation.irls import differences
    from vmj.estimation.neighbours import NeighbourIndex
    from vmj.estimation.norms import NORMS
    from vmj.estimation.reference import irls_loop

    with tempfile.TemporaryDirectory() as d:
        D = Path(d)
        noisy = ("--noise-px", "1", "-q")
        vmj("collect", "--n", "2000", "--seed", "1", *noisy, "-o", str(D / "m.parquet"))
        mistrack = ("--type", "mistracking", "--fraction", "0.2")
        vmj("corrupt", str(D / "m.parquet"), *mistrack, "-o", str(D / "mc.parquet"), "-q")
        reference = ("--reference", "-o", str(D / "q.parquet"))
        vmj("collect", "--n", "1000", "--seed", "2", *noisy, *reference)
        # fills numba's cache
        estimate(D / "mc.parquet", D / "q.parquet", "irls-gm", D / "warm.parquet")
        proc = {}
        for est in ("irls-gm", "irls-bw"):
            proc[est] = min(
                estimate(D / "mc.parquet", D / "q.parquet", est, D / "r.parquet") for _ in range(2)
            )
        startup = vmj("--version")
        mem, qry = io.read_table(D / "mc.parquet"), io.read_table(D / "q.parquet")
        idx, _ = NeighbourIndex(mem.q).knn(qry.q, 200)
        dQ, dS = differences(qry.q, qry.s, mem.q[idx], mem.s[idx])
        loop = {}
        for est, norm in (("irls-gm", "gm"), ("irls-bw", "bw")):
            t0 = time.perf_counter()
            irls_loop(dQ, dS, NORMS[norm])
            loop[est] = time.perf_counter() - t0
        import statsmodels.api as sm

        n_sub = 10 if quick else 30
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            for b in range(n_sub):
                for i in range(dS.shape[2]):
                    sm.RLM(dS[b, :, i], dQ[b], M=sm.robust.norms.TukeyBiweight()).fit()
        t_sm = (time.perf_counter() - t0) / n_sub * 1000
        print("1000 queries, K=200, P=2000, N=4, M=16 (20 % Type-2 outliers)")
        print(f"  interpreter + imports alone (vmj --version): {startup:.2f} s")
        for est in ("irls-gm", "irls-bw"):
            print(
                f"  {est}: whole `vmj estimate` process {proc[est]:.2f} s"
                f" | per-query loop {loop[est]:.2f} s ({loop[est] / proc[est]:.1f}x)"
                f" | statsmodels RLM (BW, 16 column fits/query, {n_sub} queries scaled to 1000)"
                f" {t_sm:.1f} s ({t_sm / proc[est]:.0f}x)"
            )
        n_big = 200_000 if quick else 1_000_000
        vmj("collect", "--n", str(n_big), "--seed", "5", *noisy, "-o", str(D / "big.parquet"))
        t = estimate(D / "big.parquet", D / "q.parquet", "irls-gm", D / "rb.parquet")
        print(
            f"  memory of {n_big:,} pairs: whole `vmj estimate` process, 1000 queries,"
            f" irls-gm K=200: {t:.2f} s"
        )


if __name__ == "__main__":
    main()

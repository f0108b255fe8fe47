"""The Fig. 5 study as separate processes (the old shell loop) vs one `vmj sweep`.

    python benchmarks/bench_sweep.py [--quick] [--repeat N] [--doc FILE]

The study of datasets/paper-fig5-6/fig5.toml: 2 outlier types x 11 fractions x LLS /
IRLS-BW / IRLS-GM x K = 100, 200 on a memory of P = 2000 pairs and 1000 queries
(--quick: 3 fractions, 300 queries).  Measured side by side in this run:

(a) the baseline: `vmj collect` twice, then `vmj corrupt` and `vmj estimate` per type and
    fraction, each a process of its own, one after the other (the loop the reproduction
    pipeline ran before plans);
(b) `vmj sweep --workers 1` (in-process), (c) `vmj sweep --workers 2` (a local Dask
    cluster of two processes, its start-up included), (d) (c) run again on its finished
    directory (the resumed run).

(b) and (c) run ``--repeat`` times (default 3) and their median is printed (the
machine's other work moves single runs by seconds); (a) runs once (it takes one core
for half a minute).  Printed: wall seconds, the per-stage split (a: per command; b, c:
the worker seconds of collect, neighbours, corrupt, estimate (IRLS) and write from the
sweep's JSON summary), the ratios against (a), the CPU seconds of every process, and
the floor the arithmetic sets: (b)'s estimate seconds shared by the cores.  The results
of (a), (b) and (c) are checked equal (one cell against the command's file; (b) against
(c) whole).

``--doc FILE`` also writes the table into FILE between the lines
``<!-- bench_sweep: begin -->`` and ``<!-- bench_sweep: end -->`` (docs/sweep.md).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

import pyarrow.dataset as ds
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
PLAN = ROOT / "datasets" / "paper-fig5-6" / "fig5.toml"


def cpu_seconds() -> float:
    """User + system seconds of the finished child processes so far (their children too)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def vmj(*args: object) -> tuple[float, str]:
    """Run ``vmj ARGS`` as a process: wall seconds and stdout."""
    t0 = time.perf_counter()
    r = subprocess.run(
        [sys.executable, "-m", "vmj", *map(str, args)],
        check=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    return time.perf_counter() - t0, r.stdout


def collect_args(section: dict[str, Any]) -> list[str]:
    out = []
    for key, value in section.items():
        out += [f"--{key.replace('_', '-')}", str(value)]
    return out


def shell_loop(plan: dict[str, Any], tmp: Path) -> tuple[float, dict[str, float]]:
    """(a): one process per command, as the old pipeline's loop."""
    stages = {"collect": 0.0, "corrupt": 0.0, "estimate": 0.0}
    t0 = time.perf_counter()
    mem, qry = tmp / "memory.parquet", tmp / "queries.parquet"
    stages["collect"] += vmj("collect", *collect_args(plan["memory"]), "-o", mem, "-q")[0]
    stages["collect"] += vmj("collect", *collect_args(plan["queries"]), "-o", qry, "-q")[0]
    c, e = plan["corrupt"], plan["estimate"]
    methods, ks = ",".join(e["estimator"]), ",".join(map(str, e["k"]))
    for kind in c["type"]:
        for f in c["fraction"]:
            bad, res = tmp / f"memory-{kind}-{f}.parquet", tmp / f"results-{kind}-{f}.parquet"
            stages["corrupt"] += vmj("corrupt", mem, "--type", kind, "--fraction", f,
                                     "--seed", c["seed"], "-o", bad, "-q")[0]  # fmt: skip
            stages["estimate"] += vmj("estimate", bad, "--queries", qry, "--estimator", methods,
                                      "--k", ks, "-o", res, "-q")[0]  # fmt: skip
    return time.perf_counter() - t0, stages


def sweep(plan_path: Path, out: Path, workers: int) -> tuple[float, dict[str, Any]]:
    seconds, stdout = vmj("sweep", plan_path, "-o", out, "--workers", workers, "--json", "-q")
    return seconds, json.loads(stdout)


def rows(out: Path) -> Any:
    t = ds.dataset(out / "results", format="parquet", partitioning="hive").to_table()
    return t.sort_by([(c, "ascending") for c in ("cell", "estimator", "k", "query")])


def plan_text(quick: bool) -> str:
    text = PLAN.read_text()
    if quick:
        text = text.replace("n = 1000", "n = 300")
        text = text.replace(
            "fraction = [0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5]",
            "fraction = [0.0, 0.25, 0.5]",
        )
    return text


def line(name: str, seconds: float, base: float, split: dict[str, float]) -> str:
    parts = ", ".join(f"{k} {v:.2f}" for k, v in split.items())
    return f"{name:<34} {seconds:7.2f} s  {base / seconds:6.1f}x   ({parts})"


def median_run(
    runs: list[tuple[float, dict[str, Any], float]],
) -> tuple[float, dict[str, Any], float]:
    """The run of median wall time (of an odd count; the lower middle of an even one)."""
    return sorted(runs, key=lambda r: r[0])[(len(runs) - 1) // 2]


def timed_sweeps(plan_path: Path, tmp: Path, workers: int, repeat: int) -> list[Any]:
    """``repeat`` sweeps into fresh directories: (wall, JSON summary, CPU seconds) each."""
    runs = []
    for i in range(repeat):
        cpu = cpu_seconds()
        seconds, summary = sweep(plan_path, tmp / f"w{workers}-{i}", workers)
        runs.append((seconds, summary, cpu_seconds() - cpu))
    return runs


def write_doc(path: Path, lines: list[str]) -> None:
    """Replace the block between the bench_sweep markers of ``path`` by ``lines``."""
    begin, end = "<!-- bench_sweep: begin -->", "<!-- bench_sweep: end -->"
    text = path.read_text()
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    block = "\n".join(["", "```", *lines, "```", ""])
    path.write_text(head + begin + "\n" + block + end + tail)


def option(name: str, default: str | None) -> str | None:
    args = sys.argv[1:]
    return args[args.index(name) + 1] if name in args else default


def main() -> None:
    quick = "--quick" in sys.argv[1:]
    repeat = int(option("--repeat", "3") or 3)
    doc = option("--doc", None)
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        plan_path = tmp / "fig5.toml"
        plan_path.write_text(plan_text(quick))
        plan = tomllib.loads(plan_path.read_text())
        n_cells = len(plan["corrupt"]["type"]) * len(plan["corrupt"]["fraction"])
        # fill the numba cache and the OS file cache (not counted)
        sweep(plan_path, tmp / "warm", 1)
        loop_dir = tmp / "loop"
        loop_dir.mkdir()
        cpu = cpu_seconds()
        base, loop_split = shell_loop(plan, loop_dir)
        base_cpu = cpu_seconds() - cpu
        one_s, one, one_cpu = median_run(ones := timed_sweeps(plan_path, tmp, 1, repeat))
        two_s, two, two_cpu = median_run(twos := timed_sweeps(plan_path, tmp, 2, repeat))
        two_dir = tmp / f"w2-{twos.index((two_s, two, two_cpu))}"
        resumed_s, resumed = sweep(plan_path, two_dir, 2)
        assert resumed["computed"] == 0 and resumed["skipped"] == n_cells
        assert rows(tmp / "w1-0").equals(rows(two_dir)), "workers 1 and 2 differ"
        kind, f = plan["corrupt"]["type"][-1], plan["corrupt"]["fraction"][-1]
        cell = f"corrupt_type={kind}/corrupt_fraction={f!r}"
        (part,) = (two_dir / "results" / cell).glob("part-*.parquet")
        by_hand = pq.read_table(loop_dir / f"results-{kind}-{f}.parquet")
        assert pq.read_table(part).drop(["cell"]).equals(by_hand), "sweep != commands"

    q = plan["queries"]["n"]
    cores = os.cpu_count() or 1
    floor = one["stages_s"]["estimate"] / 2
    out = [
        f"{cores} cores; load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after "
        "(other work on the machine slows (c) most)",
        f"Fig. 5 study: {n_cells} cells (types x fractions) x 3 estimators x K = 100, 200; "
        f"P = {plan['memory']['n']}, {q} queries{' (quick)' if quick else ''}",
        f"(b), (c): median of {repeat} runs (walls (b) "
        + ", ".join(f"{r[0]:.2f}" for r in ones)
        + "; (c) "
        + ", ".join(f"{r[0]:.2f}" for r in twos)
        + ")",
        f"{'':<34} {'wall':>9}  {'vs (a)':>7}   (per stage, s)",
        line("(a) separate processes", base, base, loop_split),
        line("(b) vmj sweep --workers 1", one_s, base, one["stages_s"]),
        line("(c) vmj sweep --workers 2", two_s, base, two["stages_s"]),
        line("(d) (c) resumed, finished", resumed_s, base, {}),
        f"CPU seconds (all processes): (a) {base_cpu:.1f}, (b) {one_cpu:.1f}, (c) {two_cpu:.1f}",
        f"arithmetic: the estimate of (b) takes {one['stages_s']['estimate']:.2f} s of one core; "
        f"shared by 2 cores {floor:.2f} s: (a) / that = {base / floor:.1f}x, the speed-up of (c) "
        "were start-up, collection, search and writing free",
        f"resumed / first run (c): {resumed_s / two_s:.3f} (floor < 0.2)",
        f"speed-up of (c) over (a): {base / two_s:.1f}x (floor >= 5x)",
        "results: (b) == (c) row for row; a sweep cell == its vmj corrupt + estimate file",
    ]
    print("\n".join(out))
    if doc is not None:
        write_doc(Path(doc), ["$ python benchmarks/bench_sweep.py" + (" --quick" if quick else ""),
                              *out])  # fmt: skip


if __name__ == "__main__":
    main()

"""The study beyond the paper, run by datasets/beyond-paper/study.sh.

1. Error against outlier fraction for pair / marker / feature weighting, with the paper's
   centred start and with the ransac start, for occlusion, mistracking, swap (1, 2 and 4
   markers a row) and whole-frame shifts; IRLS-GM, K = 200, as in Fig. 5.
2. K chosen by cross-validation (``--k auto``) against every fixed K over memory sizes,
   noise-free and with 1 px noise; errors and cost.
3. The size of J_ref in the default scene (||J_ref||_F and its singular values).

Everything is computed here from the files study.sh collected; the markdown fragment
(``DOCS/beyond-paper.md``), the figures (``DOCS/figures/beyond-*.png``) and the raw tables
(``OUT/*.csv``) are written by this script, never typed.
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from vmj.data import io
from vmj.data.corrupt import corrupt_table
from vmj.errors import VmjError
from vmj.estimation.batch import EstimateOptions, run
from vmj.estimation.kselect import CANDIDATES

K = 200
METHOD = "irls-gm"
CONFIGS = [(t, m) for t in ("occlusion", "mistracking", "swap") for m in (1, 2, 4)]
CONFIGS.append(("frame", 1))
FRACTIONS = (0.0, 0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 1.0)
RANSAC_FRACTIONS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
WEIGHTINGS = ("pair", "marker", "feature")
INITS = ("centred", "ransac")
STYLE = {"pair": "tab:green", "marker": "tab:blue", "feature": "tab:purple"}


def _s(cols: dict[str, np.ndarray], m: int) -> np.ndarray:
    return np.column_stack([cols[c] for c in io.s_columns(m)])


def _estimate(q: np.ndarray, s: np.ndarray, qry: io.Table, n: int, **opts: Any) -> dict[str, Any]:
    J = qry.jacobians()[:n]
    t0 = time.perf_counter()
    res = run(EstimateOptions(**opts), q, s, qry.q[:n], qry.s[:n], J)
    dt = time.perf_counter() - t0
    e = res.error
    assert e is not None and res.rel_error is not None and res.worst_error is not None
    ok = np.isfinite(e)
    return {
        "mean": float(e[ok].mean()) if ok.any() else float("nan"),
        "median": float(np.median(e[ok])) if ok.any() else float("nan"),
        "rel": float(np.nanmean(res.rel_error)) if ok.any() else float("nan"),
        "worst": float(np.nanmean(res.worst_error)) if ok.any() else float("nan"),
        "unestimated": int((~ok).sum()),
        "queries": n,
        "seconds": dt,
        "k": int(res.k[0]),
    }


def weighting_study(out: Path, n_ransac: int) -> list[dict[str, Any]]:
    mem = io.read_table(out / "memory.parquet")
    qry = io.read_table(out / "queries.parquet")
    rows: list[dict[str, Any]] = []
    for kind, markers in CONFIGS:
        for f in FRACTIONS:
            try:
                cols, _ = corrupt_table(mem, kind, f, seed=3, markers=markers)
            except VmjError as exc:  # e.g. swap: too few rows with two visible markers
                print(f"skip {kind} x{markers} {f}: {exc}", flush=True)
                continue
            s = _s(cols, mem.n_features)
            for init in INITS:
                if init == "ransac" and f not in RANSAC_FRACTIONS:
                    continue
                n = n_ransac if init == "ransac" else qry.n_rows
                for w in WEIGHTINGS:
                    r = _estimate(mem.q, s, qry, n, methods=(METHOD,), ks=(K,), weighting=w,
                                  init=init)  # fmt: skip
                    rows.append({"type": kind, "markers": markers, "fraction": f,
                                 "weighting": w, "init": init} | r)  # fmt: skip
            print(f"{kind} x{markers} {f:.1f} done", flush=True)
    _write_csv(out / "weighting.csv", rows)
    return rows


def k_study(out: Path, sizes: list[int]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for noise in (0, 1):
        qry = io.read_table(out / f"kqueries-{noise}.parquet")
        for P in sizes:
            mem = io.read_table(out / f"kmemory-{P}-{noise}.parquet")
            row: dict[str, Any] = {"P": P, "noise_px": noise, "queries": qry.n_rows}
            for k in CANDIDATES:
                if k <= P:
                    r = _estimate(mem.q, mem.s, qry, qry.n_rows, methods=(METHOD,), ks=(k,))
                    row[f"K={k}"], row[f"t{k}"] = r["mean"], r["seconds"]
            a = _estimate(mem.q, mem.s, qry, qry.n_rows, methods=(METHOD,), ks=(), k_auto=True)
            row |= {"auto": a["mean"], "auto_k": a["k"], "t_auto": a["seconds"]}
            rows.append(row)
            print(f"K study P={P} noise={noise}: auto K={a['k']}", flush=True)
    _write_csv(out / "k_auto.csv", rows)
    return rows


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    names = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=names)
        w.writeheader()
        w.writerows(rows)


def _find(rows: list[dict[str, Any]], **key: Any) -> dict[str, Any] | None:
    for r in rows:
        if all(r[k] == v for k, v in key.items()):
            return r
    return None


def plot_weightings(rows: list[dict[str, Any]], clean: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 3, figsize=(13, 14), sharex=True, squeeze=False)
    panels = {c: divmod(i, 3) for i, c in enumerate(CONFIGS)}
    for (kind, markers), (i, j) in panels.items():
        ax = axes[i][j]
        for w in WEIGHTINGS:
            for init, style in (("centred", "-"), ("ransac", "--")):
                sel = [r for r in rows if (r["type"], r["markers"], r["weighting"], r["init"])
                       == (kind, markers, w, init)]  # fmt: skip
                x = [100 * r["fraction"] for r in sel]
                ax.plot(x, [r["mean"] for r in sel], style, marker="o", ms=3,
                        color=STYLE[w], label=f"{w}, {init}")  # fmt: skip
        ax.axhline(1.5 * clean, color="grey", lw=0.8, ls=":", label="1.5x paper clean")
        ax.set_yscale("log")
        ax.set_title(f"{kind}, {markers} marker{'s' if markers > 1 else ''} a row"
                     if kind != "frame" else "frame (every marker, one shift)")  # fmt: skip
        ax.grid(True, alpha=0.3)
        if j == 0:
            ax.set_ylabel(r"mean $\|\hat J - J_{ref}\|_F$ (px/rad)")
        if i == 3 or (i == 2 and j > 0):
            ax.set_xlabel("rows corrupted (%)")
    axes[0][0].legend(fontsize=7)
    for j in (1, 2):
        axes[3][j].set_visible(False)
    fig.suptitle(f"IRLS-GM, K={K}: weighting and start against outliers (P=2000, 1 px noise)")
    fig.tight_layout()
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def plot_k(rows: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), squeeze=False)
    for ax, noise in zip(axes[0], (0, 1), strict=True):
        sel = [r for r in rows if r["noise_px"] == noise]
        P = [r["P"] for r in sel]
        for k in CANDIDATES:
            ax.plot(P, [r.get(f"K={k}", np.nan) for r in sel], ":", marker=".", label=f"K={k}")
        ax.plot(P, [r["auto"] for r in sel], "k-", marker="o", label="K auto")
        for r in sel:
            ax.annotate(str(r["auto_k"]), (r["P"], r["auto"]), fontsize=7,
                        textcoords="offset points", xytext=(3, 4))  # fmt: skip
        ax.set_xscale("log")
        ax.set_title(f"{'noise-free' if noise == 0 else '1 px noise'} memories")
        ax.set_xlabel("memory size P")
        ax.set_ylabel(r"mean $\|\hat J - J_{ref}\|_F$ (px/rad)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"{METHOD.upper()}: K chosen by cross-validation against fixed K")
    fig.tight_layout()
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def j_size(out: Path) -> dict[str, float]:
    J = io.read_table(out / "kqueries-0.parquet").jacobians()
    fro = np.linalg.norm(J, axis=(1, 2))
    sv = np.linalg.svd(J, compute_uv=False)
    return {"n": float(len(J)), "fro_mean": float(fro.mean()), "fro_median": float(np.median(fro)),
            "fro_min": float(fro.min()), "fro_max": float(fro.max()),
            **{f"sigma{i}": float(np.median(sv[:, i])) for i in range(sv.shape[1])}}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--docs", type=Path, required=True)
    ap.add_argument("--ransac-queries", type=int, default=60)
    ap.add_argument("--sizes", default="500 1000 2000 5000 10000")
    a = ap.parse_args()
    sys.path.insert(0, str(Path(__file__).parent))
    from fragment import write_fragment  # the markdown, beside this script

    t0 = time.perf_counter()
    wrows = weighting_study(a.out, a.ransac_queries)
    krows = k_study(a.out, [int(x) for x in a.sizes.split()])
    size = j_size(a.out)
    clean = _find(wrows, type="occlusion", markers=1, fraction=0.0, weighting="pair",
                  init="centred")  # fmt: skip
    assert clean is not None
    mem = io.read_table(a.out / "memory.parquet")
    qry = io.read_table(a.out / "queries.parquet")
    clean_sub = _estimate(mem.q, mem.s, qry, a.ransac_queries, methods=(METHOD,), ks=(K,))
    plot_weightings(wrows, clean["mean"], a.docs / "figures" / "beyond-weighting.png")
    plot_k(krows, a.docs / "figures" / "beyond-k-auto.png")
    seconds = time.perf_counter() - t0
    text = write_fragment(wrows, krows, size, clean_sub["mean"], a.ransac_queries, seconds)
    with io.atomic_path(a.docs / "beyond-paper.md") as tmp:
        tmp.write_text(text)
    print(f"wrote {a.docs / 'beyond-paper.md'} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()

"""Outlier sweeps: aggregate ``vmj estimate`` results into Figures 5/6 and a report.

Each results file knows, from its provenance, which outlier type and fraction its
memory was corrupted with; nothing about the sweep is passed on the side.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vmj._types import Array
from vmj.data import io
from vmj.errors import VmjError

__all__ = [
    "ORDER",
    "TYPE_LABEL",
    "SweepRow",
    "claims",
    "kinds_of",
    "load_sweep",
    "plot_sweep",
    "table_markdown",
]

TYPE_LABEL = {"occlusion": "Type-1 (occlusion)", "mistracking": "Type-2 (mistracking)"}
ORDER = ("lls", "irls-ls", "irls-l1", "irls-huber", "irls-cauchy", "irls-bw", "irls-gm")


@dataclass
class SweepRow:
    label: str
    kind: str
    fraction: float
    estimator: str
    k: int
    mean: float
    median: float
    p90: float
    queries: int
    converged: float
    median_iterations: float
    not_ok: int


def _corruption(prov: dict[str, Any], path: Path) -> tuple[str, float]:
    steps = prov.get("steps", [])
    if not steps or steps[-1].get("step") != "estimate":
        raise VmjError(
            f"{path}: not a vmj estimate results file (no estimate step in its provenance)"
        )
    mem_steps = steps[-1].get("inputs", {}).get("memory", {}).get("provenance", {}).get("steps", [])
    corr = [s for s in mem_steps if s.get("step") == "corrupt"]
    if not corr:
        return "none", 0.0
    if len(corr) > 1:
        raise VmjError(
            f"{path}: its memory was corrupted {len(corr)} times; a sweep needs one corruption"
        )
    return str(corr[0]["type"]), float(corr[0]["fraction"])


def load_sweep(paths: list[Path], label: str = "") -> list[SweepRow]:
    import pyarrow.parquet as pq

    rows: list[SweepRow] = []
    for path in paths:
        t = io.read_results(path)
        kind, fraction = _corruption(t.provenance, path)
        data = pq.read_table(
            path, columns=["estimator", "k", "error", "iterations", "converged", "status"]
        ).to_pydict()
        est = np.asarray(data["estimator"])
        ks = np.asarray(data["k"])
        err = np.asarray(data["error"], dtype=np.float64)
        it = np.asarray(data["iterations"])
        conv = np.asarray(data["converged"], dtype=bool)
        status = np.asarray(data["status"])
        for e in dict.fromkeys(est.tolist()):
            for k in dict.fromkeys(ks[est == e].tolist()):
                sel = (est == e) & (ks == k)
                x = err[sel]
                x = x[np.isfinite(x)]
                rows.append(
                    SweepRow(
                        label=label,
                        kind=kind,
                        fraction=fraction,
                        estimator=str(e),
                        k=int(k),
                        mean=float(x.mean()) if x.size else float("nan"),
                        median=float(np.median(x)) if x.size else float("nan"),
                        p90=float(np.percentile(x, 90)) if x.size else float("nan"),
                        queries=int(sel.sum()),
                        converged=float(conv[sel].mean()),
                        median_iterations=float(np.median(it[sel])),
                        not_ok=int((status[sel] != "ok").sum()),
                    )
                )
    if not rows:
        raise VmjError("no results to report")
    return rows


def _series(rows: list[SweepRow], kind: str, est: str, k: int) -> tuple[Array, Array]:
    sel = sorted(
        (
            r
            for r in rows
            if r.estimator == est and r.k == k and (r.kind == kind or r.kind == "none")
        ),
        key=lambda r: r.fraction,
    )
    return np.array([r.fraction for r in sel]), np.array([r.mean for r in sel])


def kinds_of(rows: list[SweepRow]) -> list[str]:
    return [k for k in ("occlusion", "mistracking") if any(r.kind == k for r in rows)]


def plot_sweep(rows: list[SweepRow], path: Path, title: str, ks: list[int] | None = None) -> None:
    """Mean error vs outlier %: one panel per outlier type, one line per estimator and K
    (solid: the largest K, dotted: smaller K), as in the paper's Figures 5 and 6."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = kinds_of(rows)
    all_k = sorted({r.k for r in rows}) if ks is None else ks
    ests = [e for e in ORDER if any(r.estimator == e for r in rows)]
    colors = {"lls": "tab:red", "irls-bw": "tab:blue", "irls-gm": "tab:green"}
    fig, axes = plt.subplots(1, len(kinds), figsize=(5.2 * len(kinds), 4.0), squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=True):
        for e in ests:
            for k in all_k:
                x, y = _series(rows, kind, e, k)
                if x.size == 0:
                    continue
                style = "-" if k == max(all_k) else ":"
                ax.plot(
                    100 * x,
                    y,
                    style,
                    marker="o",
                    ms=3,
                    color=colors.get(e),
                    label=f"{e.upper()} K={k}",
                )
        ax.set_title(TYPE_LABEL.get(kind, kind))
        ax.set_xlabel("outliers in the memory (%)")
        ax.set_ylabel(r"mean $\|\hat J - J_{ref}\|_F$ (px/rad)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with io.atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def table_markdown(rows: list[SweepRow]) -> str:
    """Mean (median) error per outlier %, one column per estimator and K."""
    out: list[str] = []
    combos = sorted(
        {(r.estimator, r.k) for r in rows},
        key=lambda c: (ORDER.index(c[0]) if c[0] in ORDER else 99, c[1]),
    )
    for kind in kinds_of(rows):
        out.append(
            f"**{TYPE_LABEL.get(kind, kind)}** — mean (median) ||J_hat - J_ref||_F, px/rad\n"
        )
        out.append("| outliers | " + " | ".join(f"{e} K={k}" for e, k in combos) + " |")
        out.append("|---:|" + "---:|" * len(combos))
        fracs = sorted({r.fraction for r in rows if r.kind in (kind, "none")})
        for f in fracs:
            cells = []
            for e, k in combos:
                m = [
                    r
                    for r in rows
                    if r.estimator == e
                    and r.k == k
                    and r.fraction == f
                    and r.kind in (kind, "none")
                ]
                cells.append(f"{m[0].mean:.0f} ({m[0].median:.0f})" if m else "")
            out.append(f"| {100 * f:.0f} % | " + " | ".join(cells) + " |")
        out.append("")
    return "\n".join(out)


def claims(rows: list[SweepRow], k_main: int) -> list[str]:
    """The paper's claims, checked against the sweep (computed, not asserted)."""
    lines: list[str] = []
    for kind in kinds_of(rows):
        label = TYPE_LABEL.get(kind, kind)
        x, lls = _series(rows, kind, "lls", k_main)
        if x.size >= 3:
            A = np.vstack([x, np.ones_like(x)]).T
            coef, *_ = np.linalg.lstsq(A, lls, rcond=None)
            pred = A @ coef
            r2 = 1 - np.sum((lls - pred) ** 2) / np.sum((lls - lls.mean()) ** 2)
            lines.append(
                f"- {label}, LLS K={k_main}: error rises from {lls[0]:.0f} to {lls[-1]:.0f} "
                f"({lls[-1] / lls[0]:.1f}x); a straight line fits it with R^2 = {r2:.3f}."
            )
        xg, gm = _series(rows, kind, "irls-gm", k_main)
        if xg.size:
            upto40 = gm[xg <= 0.4 + 1e-9]
            lines.append(
                f"- {label}, GM K={k_main}: {gm[0]:.0f} clean, "
                f"at most {upto40.max():.0f} up to 40 % "
                f"({upto40.max() / gm[0]:.2f}x the clean error), "
                f"{gm[-1]:.0f} at {100 * xg[-1]:.0f} %."
            )
        xb, bw = _series(rows, kind, "irls-bw", k_main)
        if xb.size and xg.size and xb.size == xg.size:
            dirty = xg > 0
            ratio = bw[dirty] / gm[dirty]
            lines.append(
                f"- {label}, GM vs BW (K={k_main}): "
                f"GM lower at {int((ratio > 1).sum())} of {int(dirty.sum())} outlier levels; "
                f"BW/GM error ratio {ratio.min():.1f} - {ratio.max():.1f} "
                f"(median {np.median(ratio):.1f})."
            )
        ks = sorted({r.k for r in rows})
        if len(ks) >= 2:
            lo_k, hi_k = ks[0], ks[-1]
            for e in ("irls-gm", "lls"):
                xa, a = _series(rows, kind, e, lo_k)
                xb2, b = _series(rows, kind, e, hi_k)
                if xa.size and xa.size == xb2.size:
                    better = int((b < a).sum())
                    lines.append(
                        f"- {label}, {e.upper()}: K={hi_k} has lower mean error than K={lo_k} at "
                        f"{better} of {xa.size} outlier levels (clean: {b[0]:.0f} vs {a[0]:.0f})."
                    )
    return lines

"""Outlier sweeps: aggregate ``vmj estimate`` results into Figures 5/6 and a report.

Each results file knows, from its provenance, which outlier type and fraction its
memory was corrupted with; nothing about the sweep is passed on the side.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vmj._types import Array
from vmj.data import io
from vmj.data.outliers import KINDS, kind_label
from vmj.errors import VmjError
from vmj.estimation.batch_results import memory_corruption
from vmj.estimation.norms import method_label, report_order
from vmj.estimation.options import EstimateOptions
from vmj.report._figures import save_figure

__all__ = [
    "ORDER",
    "VARIANT_OPTIONS",
    "SweepRow",
    "claims",
    "estimator_label",
    "kinds_of",
    "load_sweep",
    "plot_sweep",
    "table_markdown",
    "variant_tag",
]

ORDER = report_order()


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
    mean_rel: float = float("nan")
    mean_worst: float = float("nan")
    #: 95 % confidence half-width of ``mean`` over seeds (0 for one seed)
    ci: float = 0.0
    n_seeds: int = 1
    #: the seed values of the replicate (``"memory_seed=1"``; "" for a single replicate)
    replicate: str = ""


#: the results columns a sweep reads (rel_error, worst_direction_error when present)
SWEEP_COLUMNS = ("estimator", "k", "error", "iterations", "converged", "status")
OPTIONAL_COLUMNS = ("rel_error", "worst_direction_error", "model")


def _corruption(prov: dict[str, Any], path: Path) -> tuple[str, float]:
    """The outlier type and fraction of the memory a results file was estimated from, as
    its provenance records them (checked by
    :func:`vmj.estimation.batch_results.memory_corruption`: a missing, NaN or string
    fraction, a type that is not a string, are one-line errors)."""
    steps = prov.get("steps", [])
    if not steps or steps[-1].get("step") != "estimate":
        raise VmjError(
            f"{path}: not a vmj estimate results file (no estimate step in its provenance)"
        )
    memory = steps[-1].get("inputs", {}).get("memory", {}).get("provenance", {})
    corr = [s for s in memory.get("steps", []) if s.get("step") == "corrupt"]
    if len(corr) > 1:
        raise VmjError(
            f"{path}: its memory was corrupted {len(corr)} times; a sweep needs one corruption"
        )
    try:
        found = memory_corruption(memory)
    except VmjError as exc:
        raise VmjError(f"{path}: {exc}") from None
    if found.type != "none" and found.type not in KINDS:
        raise VmjError(
            f"{path}: the memory's provenance has a corrupt step of unknown type "
            f"{found.type!r} (known: {', '.join(KINDS)})"
        )
    return found.type, found.fraction


#: the estimate options that make a variant of an estimator, with the value of the paper's
#: estimators (a results file without the key has that value: ``model`` is linear in files
#: from before local models); a report labels every other value (``irls-gm[weighting=marker]``)
VARIANT_OPTIONS: dict[str, Any] = {
    "weighting": EstimateOptions.weighting,
    "init": EstimateOptions.init,
    "scale": EstimateOptions.scale,
    "model": "linear",
}


#: the variant options that least squares has (it has no weights, start or scale)
LLS_OPTIONS = ("model",)


def variant_tag(options: Mapping[str, Any], method: str = "irls") -> str:
    """``"[weighting=marker]"``: the options of ``method``'s variant that are not the
    paper's (``""``: the paper's estimator)."""
    names = LLS_OPTIONS if method == "lls" else tuple(VARIANT_OPTIONS)
    tags = [
        f"{name}={options[name]}"
        for name in names
        if options.get(name, VARIANT_OPTIONS[name]) != VARIANT_OPTIONS[name]
    ]
    return f"[{','.join(tags)}]" if tags else ""


def base_estimator(name: str) -> str:
    """The estimator of a (possibly tagged) column name: ``irls-gm[weighting=marker]``
    -> ``irls-gm``."""
    return name.partition("[")[0]


def estimator_label(name: str) -> str:
    """The legend label of an estimator column: ``IRLS-GM``, ``IRLS-GM [weighting=marker]``."""
    base, _, tags = name.partition("[")
    return method_label(base) + (f" [{tags}" if tags else "")


def _mean(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def sweep_rows(
    data: dict[str, np.ndarray], kind: str, fraction: float, label: str = "", replicate: str = ""
) -> list[SweepRow]:
    """One :class:`SweepRow` per (estimator, K) of a results table's columns; a local
    model other than ``linear`` (the ``model`` column) names a variant, ``irls-gm[model=...]``."""
    est = np.asarray(data["estimator"])
    if "model" in data:
        model = np.asarray(data["model"]).astype(str)
        named = (model == "linear") | (np.char.find(est.astype(str), "model=") >= 0)
        est = np.where(named, est, np.char.add(est.astype(str),
                       np.char.add("[model=", np.char.add(model, "]"))))  # fmt: skip
    ks = np.asarray(data["k"])
    err = np.asarray(data["error"], dtype=np.float64)
    nan = np.full(err.shape, np.nan)
    rel = np.asarray(data.get("rel_error", nan), dtype=np.float64)
    worst = np.asarray(data.get("worst_direction_error", nan), dtype=np.float64)
    it = np.asarray(data["iterations"])
    conv = np.asarray(data["converged"], dtype=bool)
    status = np.asarray(data["status"])
    rows: list[SweepRow] = []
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
                    mean_rel=_mean(rel[sel]),
                    mean_worst=_mean(worst[sel]),
                    replicate=replicate,
                )
            )
    return rows


def load_sweep(paths: list[Path], label: str = "") -> list[SweepRow]:
    """The rows of results files, one corrupted memory each (kind and fraction: provenance)."""
    import pyarrow.parquet as pq

    rows: list[SweepRow] = []
    for path in paths:
        t = io.read_results(path)
        kind, fraction = _corruption(t.provenance, path)
        step = t.provenance["steps"][-1]
        options = dict(step.get("options", {}))
        if "model" in step:  # the local model, where the step records it beside the options
            options.setdefault("model", step["model"])
        names = pq.read_schema(path).names
        cols = list(SWEEP_COLUMNS) + [c for c in OPTIONAL_COLUMNS if c in names]
        data = {c: np.asarray(v) for c, v in pq.read_table(path, columns=cols).to_pydict().items()}
        tags = {e: variant_tag(options, e) for e in set(data["estimator"].tolist())}
        if any(tags.values()):
            data["estimator"] = np.array([f"{e}{tags[e]}" for e in data["estimator"]], dtype=object)
        rows.extend(sweep_rows(data, kind, fraction, label))
    if not rows:
        raise VmjError("no results to report")
    return rows


def _rows_of(rows: list[SweepRow], kind: str, est: str, k: int) -> list[SweepRow]:
    return sorted(
        (
            r
            for r in rows
            if r.estimator == est and r.k == k and (r.kind == kind or r.kind == "none")
        ),
        key=lambda r: r.fraction,
    )


def _series(rows: list[SweepRow], kind: str, est: str, k: int) -> tuple[Array, Array]:
    sel = _rows_of(rows, kind, est, k)
    return np.array([r.fraction for r in sel]), np.array([r.mean for r in sel])


def kinds_of(rows: list[SweepRow]) -> list[str]:
    """The outlier kinds of ``rows`` in the order of the registry
    (:data:`vmj.data.outliers.KINDS`), then any other; ``["none"]`` when every memory
    was clean (one panel, one table)."""
    seen = list(dict.fromkeys(r.kind for r in rows if r.kind != "none"))
    kinds = [k for k in KINDS if k in seen] + [k for k in seen if k not in KINDS]
    return kinds or ["none"]


#: line styles of the K of a figure, the largest first (two K: solid and dotted, as in
#: the paper), then markers once the styles are used up: every K its own look
K_STYLES = ("-", ":", "--", "-.")
K_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*")


def k_style(ks: list[int], k: int) -> tuple[str, str]:
    """``(line style, marker)`` of ``k`` among ``ks``: distinct for every K (up to 32)."""
    i = sorted(ks, reverse=True).index(k)
    return K_STYLES[i % len(K_STYLES)], K_MARKERS[(i // len(K_STYLES)) % len(K_MARKERS)]


def plot_sweep(
    rows: list[SweepRow],
    path: Path,
    title: str,
    ks: list[int] | None = None,
    *,
    fmt: str | None = None,
) -> None:
    """Mean error vs outlier %: one panel per outlier type, one line per estimator and K
    (solid: the largest K, then dotted, dashed, ...: :func:`k_style`), as in the paper's
    Figures 5 and 6.

    Rows averaged over seeds (``n_seeds > 1``) draw their 95 % confidence band.  The format
    follows the suffix of ``path`` (:func:`vmj.data.io.figure_format`), written atomically;
    with ``fmt`` the figure goes straight to ``path`` (the temporary file of a caller's
    atomic write of several outputs).
    """
    direct = fmt is not None
    fmt = fmt if fmt is not None else io.figure_format(path)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = kinds_of(rows)
    all_k = sorted({r.k for r in rows}) if ks is None else ks
    seen = list(dict.fromkeys(r.estimator for r in rows))
    ests = [e for e in ORDER if e in seen] + [e for e in seen if e not in ORDER]
    colors = {"lls": "tab:red", "irls-bw": "tab:blue", "irls-gm": "tab:green"}
    fig, axes = plt.subplots(1, len(kinds), figsize=(5.2 * len(kinds), 4.0), squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=True):
        for e in ests:
            for k in all_k:
                sel = _rows_of(rows, kind, e, k)
                if not sel:
                    continue
                x = np.array([r.fraction for r in sel])
                y = np.array([r.mean for r in sel])
                style, marker = k_style(all_k, k)
                ci = np.array([r.ci for r in sel])
                if any(r.n_seeds > 1 for r in sel):
                    ax.fill_between(100 * x, y - ci, y + ci, color=colors.get(e), alpha=0.15)
                ax.plot(
                    100 * x,
                    y,
                    style,
                    marker=marker,
                    ms=3,
                    color=colors.get(e),
                    label=f"{estimator_label(e)} K={k}",
                )
        ax.set_title(kind_label(kind))
        ax.set_xlabel("outliers in the memory (%)")
        ax.set_ylabel(r"mean $\|\hat J - J_{ref}\|_F$ (px/rad)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    seeds = max(r.n_seeds for r in rows)
    fig.suptitle(title + (f" (bands: 95 % CI over {seeds} seeds)" if seeds > 1 else ""))
    fig.tight_layout()
    try:
        if direct:
            save_figure(fig, path, fmt, 110)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            with io.atomic_path(path) as tmp:
                save_figure(fig, tmp, fmt, 110)
    finally:
        plt.close(fig)


def _cell(r: SweepRow) -> str:
    if r.n_seeds > 1:
        return f"{r.mean:.0f} ± {r.ci:.0f}"
    return f"{r.mean:.0f} ({r.median:.0f})"


def _table(rows: list[SweepRow], kind: str, combos: list[tuple[str, int]], cell: Any) -> list[str]:
    out = ["| outliers | " + " | ".join(f"{e} K={k}" for e, k in combos) + " |"]
    out.append("|---:|" + "---:|" * len(combos))
    for f in sorted({r.fraction for r in rows if r.kind in (kind, "none")}):
        cells = []
        for e, k in combos:
            m = [
                r
                for r in rows
                if r.estimator == e and r.k == k and r.fraction == f and r.kind in (kind, "none")
            ]
            cells.append(cell(m[0]) if m else "")
        out.append(f"| {100 * f:.0f} % | " + " | ".join(cells) + " |")
    return out


def table_markdown(rows: list[SweepRow]) -> str:
    """Per outlier type: mean (median) error per outlier %, one column per estimator and K
    (mean ± 95 % half-width over seeds when averaged), then the relative and worst-direction
    errors (means, %) when the results have them."""
    out: list[str] = []
    combos = sorted(
        {(r.estimator, r.k) for r in rows},
        key=lambda c: (
            ORDER.index(base_estimator(c[0])) if base_estimator(c[0]) in ORDER else 99,
            c[0] != base_estimator(c[0]),
            c[0],
            c[1],
        ),
    )
    seeds = max(r.n_seeds for r in rows)
    what = f"mean ± 95 % CI over {seeds} seeds" if seeds > 1 else "mean (median)"
    for kind in kinds_of(rows):
        label = kind_label(kind)
        out.append(f"**{label}** — {what} ||J_hat - J_ref||_F, px/rad\n")
        out.extend(_table(rows, kind, combos, _cell))
        out.append("")
        if any(np.isfinite(r.mean_rel) for r in rows):
            out.append(f"**{label}** — mean relative error / mean worst-direction error, %\n")
            out.extend(
                _table(
                    rows,
                    kind,
                    combos,
                    lambda r: f"{100 * r.mean_rel:.1f} / {100 * r.mean_worst:.0f}",
                )
            )
            out.append("")
    return "\n".join(out)


def claims(rows: list[SweepRow], k_main: int) -> list[str]:
    """The paper's claims, checked against the sweep (computed, not asserted)."""
    lines: list[str] = []
    for kind in kinds_of(rows):
        label = kind_label(kind)
        x, lls = _series(rows, kind, "lls", k_main)
        if x.size >= 3 and np.ptp(lls) > 0:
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
            lines.append(f"- {label}, GM K={k_main}: {_gm_claim(xg, gm)}")
        xb, bw = _series(rows, kind, "irls-bw", k_main)
        if xb.size and xg.size and xb.size == xg.size and (xg > 0).any():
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
                    at = "clean" if xa[0] == 0 else f"at {100 * xa[0]:.0f} %"
                    lines.append(
                        f"- {label}, {method_label(e)}: K={hi_k} has lower mean error than "
                        f"K={lo_k} at "
                        f"{better} of {xa.size} outlier levels ({at}: {b[0]:.0f} vs {a[0]:.0f})."
                    )
    return lines


def _gm_claim(x: Array, gm: Array) -> str:
    """GM's error with the outliers: against its clean error when the results hold a
    clean memory, else only the range the results hold."""
    last = f"{gm[-1]:.0f} at {100 * x[-1]:.0f} %"
    upto40 = gm[x <= 0.4 + 1e-9]
    if x[0] != 0:
        span = f"{100 * x[0]:.0f} - {100 * x[-1]:.0f} %" if x.size > 1 else f"{100 * x[0]:.0f} %"
        return (
            f"no clean memory in these results; {gm.min():.0f} - {gm.max():.0f} "
            f"over {x.size} outlier level{'s' if x.size > 1 else ''} ({span}), {last}."
        )
    if upto40.size < 2:
        return f"{gm[0]:.0f} clean, {last}."
    return (
        f"{gm[0]:.0f} clean, at most {upto40.max():.0f} up to 40 % "
        f"({upto40.max() / gm[0]:.2f}x the clean error), {last}."
    )

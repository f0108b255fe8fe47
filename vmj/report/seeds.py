"""Sweep datasets (``vmj sweep -o DIR``) and seeds as replicates: means, 95 % CIs, claims.

A sweep dataset is ``DIR/results/``, hive-partitioned Parquet whose rows are ``vmj
estimate`` results plus the plan's varying keys as ``<section>_<key>`` columns.  The outlier
type and fraction of each row are its ``corruption_type`` and ``corruption_fraction``
columns.  Every ``*_seed`` plan column with more than one value (``memory_seed``,
``corrupt_seed``, ...) is a replicate axis: each replicate's rows are aggregated as one
results file would be (:func:`vmj.report.sweep.sweep_rows`), then :func:`over_seeds`
averages the replicates: the mean and the 95 % confidence half-width of the mean
(Student t with ``n - 1`` degrees of freedom).  Any other plan key that varies is refused.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from vmj.errors import VmjError
from vmj.report.sweep import (
    OPTIONAL_COLUMNS,
    SWEEP_COLUMNS,
    SweepRow,
    _series,
    kinds_of,
    sweep_rows,
    variant_tag,
)

__all__ = ["claims_over_seeds", "load_dataset", "over_seeds", "replicates"]

#: plan columns a report groups by itself (the rest, except seeds, must not vary)
_GROUPED = {"corrupt_type", "corrupt_fraction", "estimate_estimator", "estimate_k", "cell"}
_CORRUPTION = ("corruption_type", "corruption_fraction")


def _results_dir(path: Path) -> Path:
    sub = path / "results"
    return sub if sub.is_dir() else path


def _partition_types(root: Path) -> dict[str, str]:
    """``partition_schema`` of the sweep's ``sweep.json`` (column -> type alias), if any."""
    meta = root.parent / "sweep.json"
    try:
        schema = json.loads(meta.read_text()).get("partition_schema", {})
    except (OSError, ValueError, AttributeError):
        return {}
    known = {"int64", "float64", "string", "bool"}
    ok = isinstance(schema, dict) and all(
        isinstance(v, str) and v in known for v in schema.values()
    )
    return dict(schema) if ok else {}


def load_dataset(path: Path, label: str = "") -> list[SweepRow]:
    """The rows of a sweep dataset, one set per replicate (``SweepRow.replicate``)."""
    import pyarrow as pa
    import pyarrow.dataset as ds

    if not path.is_dir():
        raise VmjError(f"{path}: no such directory")
    root = _results_dir(path)
    keys: list[str] = []
    for _, dirs, _ in os.walk(root):
        keys.extend(d.split("=")[0] for d in dirs if "=" in d and d.split("=")[0] not in keys)
    try:
        plain = ds.dataset(root, format="parquet")
        schema = plain.schema
        types = _partition_types(root)
        fields = [
            schema.field(k)
            if k in schema.names
            else pa.field(k, pa.type_for_alias(types.get(k, "string")))
            for k in keys
        ]
        part = ds.partitioning(pa.schema(fields), flavor="hive")
        table = ds.dataset(root, format="parquet", partitioning=part).to_table()
    except (pa.ArrowException, OSError) as exc:
        raise VmjError(
            f"{path}: not a readable sweep dataset ({str(exc).splitlines()[0]})"
        ) from None
    names = table.column_names
    missing = [c for c in (*SWEEP_COLUMNS, *_CORRUPTION) if c not in names]
    if table.num_rows == 0 or missing:
        what = f"column {missing[0]} is missing" if missing else "no rows"
        raise VmjError(f"{path}: {what}: not a sweep dataset of scored vmj estimate results")
    data = {c: table.column(c).to_numpy(zero_copy_only=False) for c in names}
    return _split(data, path, label, _fixed_estimate(root))


def _fixed_estimate(root: Path) -> dict[str, Any]:
    """The plan's ``[estimate]`` values given as scalars (``sweep.json``): not columns, but
    a variant of the estimators all the same (``weighting = "marker"``)."""
    try:
        plan = json.loads((root.parent / "sweep.json").read_text()).get("plan", {})
        section = plan.get("estimate", {})
    except (OSError, ValueError, AttributeError):
        return {}
    if not isinstance(section, dict):
        return {}
    return {k: v for k, v in section.items() if isinstance(v, str | int | float | bool)}


def _split(
    data: dict[str, np.ndarray], path: Path, label: str, fixed: dict[str, Any] | None = None
) -> list[SweepRow]:
    plan = [c for c in data if "_" in c and c.split("_")[0] in _SECTIONS]
    seeds = [c for c in plan if c.endswith("_seed") and len(set(data[c])) > 1]
    varying = [c for c in plan if c not in seeds and c not in _GROUPED and len(set(data[c])) > 1]
    variant = [c for c in varying if c.startswith("estimate_")]
    other = [c for c in varying if c not in variant]
    if other:
        raise VmjError(
            f"{path}: plan key {other[0]} varies; vmj report averages over seeds only "
            "(report each value of it separately)"
        )
    rep = np.array([",".join(f"{c}={data[c][i]}" for c in seeds) for i in range(len(data["k"]))])
    cell = np.char.add(
        np.asarray(data["corruption_type"]).astype(str),
        np.char.add("|", np.asarray(data["corruption_fraction"]).astype(str)),
    )
    used = [*SWEEP_COLUMNS, *(c for c in OPTIONAL_COLUMNS if c in data)]
    # other estimate axes (weighting, init, ...), and the paper's options set otherwise in
    # the plan, name variants of an estimator
    names = [_variant(data, variant, fixed or {}, i) for i in range(len(rep))]
    if names != list(data["estimator"]):
        data = dict(data)
        data["estimator"] = np.array(names)
    rows: list[SweepRow] = []
    for r in dict.fromkeys(rep.tolist()):
        for c in dict.fromkeys(cell[rep == r].tolist()):
            sel = (rep == r) & (cell == c)
            kind, fraction = c.split("|")
            part = {name: data[name][sel] for name in used}
            rows.extend(sweep_rows(part, kind, float(fraction), label, r))
    return rows


def _variant(data: dict[str, Any], columns: list[str], fixed: dict[str, Any], i: int) -> str:
    """The estimator of row ``i`` tagged with the axes ``columns`` and with any option of
    :data:`~vmj.report.sweep.VARIANT_OPTIONS` not the paper's (plan columns, ``fixed``)."""
    method = str(data["estimator"][i])
    tags = [f"{c.removeprefix('estimate_')}={data[c][i]}" for c in columns]
    given = {
        **fixed,
        **{c.removeprefix("estimate_"): data[c][i] for c in data if c.startswith("estimate_")},
    }
    extra = variant_tag({k: v for k, v in given.items() if f"estimate_{k}" not in columns}, method)
    tags += extra[1:-1].split(",") if extra else []
    return f"{method}[{','.join(tags)}]" if tags else method


#: the plan's sections (``vmj sweep``): their keys are the plan columns
_SECTIONS = ("memory", "queries", "corrupt", "estimate", "servo")


def replicates(rows: list[SweepRow]) -> list[str]:
    return list(dict.fromkeys(r.replicate for r in rows))


def _half_width(x: np.ndarray) -> float:
    if x.size < 2:
        return 0.0
    from scipy.stats import t

    return float(t.ppf(0.975, x.size - 1) * x.std(ddof=1) / np.sqrt(x.size))


def over_seeds(rows: list[SweepRow]) -> list[SweepRow]:
    """One row per (type, fraction, estimator, K): means over the replicates, with ``ci``."""
    groups: dict[tuple[str, float, str, int], list[SweepRow]] = {}
    for r in rows:
        groups.setdefault((r.kind, r.fraction, r.estimator, r.k), []).append(r)
    out = []
    for (kind, fraction, est, k), g in groups.items():
        means = np.array([r.mean for r in g])
        out.append(
            SweepRow(
                label=g[0].label,
                kind=kind,
                fraction=fraction,
                estimator=est,
                k=k,
                mean=float(means.mean()),
                median=float(np.median([r.median for r in g])),
                p90=float(np.mean([r.p90 for r in g])),
                queries=sum(r.queries for r in g),
                converged=float(np.mean([r.converged for r in g])),
                median_iterations=float(np.median([r.median_iterations for r in g])),
                not_ok=sum(r.not_ok for r in g),
                mean_rel=float(np.mean([r.mean_rel for r in g])),
                mean_worst=float(np.mean([r.mean_worst for r in g])),
                ci=_half_width(means),
                n_seeds=len(g),
            )
        )
    return out


def _checks(rows: list[SweepRow], kind: str, k: int) -> dict[str, tuple[bool, float]]:
    """The paper's claims on one replicate: name -> (held, the figure it rests on)."""
    out: dict[str, tuple[bool, float]] = {}
    x, lls = _series(rows, kind, "lls", k)
    if x.size >= 3 and np.ptp(lls) > 0:
        A = np.vstack([x, np.ones_like(x)]).T
        coef, *_ = np.linalg.lstsq(A, lls, rcond=None)
        r2 = float(1 - np.sum((lls - A @ coef) ** 2) / np.sum((lls - lls.mean()) ** 2))
        out[f"LLS K={k} grows linearly with the outliers (R^2 >= 0.9)"] = (r2 >= 0.9, r2)
    xg, gm = _series(rows, kind, "irls-gm", k)
    if xg.size >= 2 and xg[0] == 0:
        ratio = float(gm[xg <= 0.4 + 1e-9].max() / gm[0])
        out[f"GM K={k} within 1.5x of its clean error up to 40 %"] = (ratio <= 1.5, ratio)
    xb, bw = _series(rows, kind, "irls-bw", k)
    if xb.size == xg.size and xg.size and (xg > 0).any():
        dirty = xg > 0
        share = float((bw[dirty] > gm[dirty]).mean())
        out[f"GM K={k} lower than BW at most outlier levels"] = (share > 0.5, share)
    return out


def claims_over_seeds(rows: list[SweepRow], k: int) -> list[str]:
    """Each claim of the paper as "held in n of m seeds", with its figure per seed."""
    reps = replicates(rows)
    lines: list[str] = []
    for kind in kinds_of(rows):
        per = [_checks([r for r in rows if r.replicate == rep], kind, k) for rep in reps]
        for name in dict.fromkeys(n for p in per for n in p):
            got = [p[name] for p in per if name in p]
            held = sum(h for h, _ in got)
            figures = ", ".join(f"{v:.2f}" for _, v in got)
            lines.append(f"- {kind}: {name}: held in {held} of {len(got)} seeds ({figures}).")
    return lines

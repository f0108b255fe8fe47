"""The results of ``vmj estimate`` as data: long-form columns and the per-(estimator, K) summary.

:class:`Results` holds one entry per (estimator, K, query); :meth:`Results.columns` is the
one definition of the columns of a results file (``docs/data-format.md``), so every writer
(``vmj estimate``, the sweep) writes the same.  :func:`memory_corruption` reads what the
memory's provenance says about its corruption (the ``corruption_*`` columns).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from vmj._types import Array, IntArray
from vmj.errors import VmjError
from vmj.estimation.result import STATUS_NAMES, Fit

__all__ = ["CLEAN", "Corruption", "Results", "memory_corruption", "summary"]


@dataclass(frozen=True)
class Corruption:
    """What was done to a memory: type (``"none"`` when clean), fraction, markers, seed."""

    type: str = "none"
    fraction: float = 0.0
    markers: int = 0
    seed: int = -1


#: a clean memory
CLEAN = Corruption()


def _field(step: Mapping[str, Any], name: str, kind: type, default: Any = None) -> Any:
    value = step.get(name, default)
    ok = isinstance(value, kind) and not isinstance(value, bool)
    if kind is float:  # a fraction of the rows
        ok = isinstance(value, int | float) and not isinstance(value, bool) and 0 <= value <= 1
    if not ok:
        what = (
            "a number in [0, 1]" if kind is float else "an integer" if kind is int else "a string"
        )
        raise VmjError(
            f"the memory's provenance has a corrupt step whose {name!r} is {value!r}, not {what}"
        )
    return value


def memory_corruption(provenance: Any) -> Corruption:
    """The corruption recorded in a memory's provenance (``{"steps": [...]}``).

    No ``corrupt`` step: :data:`CLEAN`.  Several (``vmj corrupt --again``): the types joined
    by ``+``, the fractions summed (each picks among the still clean rows), the markers and
    seed of the last.  Markers: the markers changed a row, -1 for every visible marker
    (``frame``).  A malformed provenance (not an object, steps not a list, a corrupt
    step without its fields) is a :class:`VmjError`.
    """
    if provenance is None or provenance == {}:
        return CLEAN
    steps = provenance.get("steps", []) if isinstance(provenance, Mapping) else None
    if not isinstance(steps, list) or not all(isinstance(s, Mapping) for s in steps):
        raise VmjError("the memory's provenance is malformed: 'steps' is not a list of objects")
    corr = [s for s in steps if s.get("step") == "corrupt"]
    if not corr:
        return CLEAN
    types = [str(_field(s, "type", str)) for s in corr]
    fraction = float(sum(float(_field(s, "fraction", float)) for s in corr))
    last = corr[-1]
    # no key: one marker a row (files before --markers); null: every visible marker (frame)
    markers = -1 if last.get("markers", 1) is None else int(_field(last, "markers", int, 1))
    seed = int(_field(last, "seed", int))
    return Corruption("+".join(types), fraction, markers, seed)


@dataclass
class Results:
    """Long-form results: one entry per (estimator, K, query).

    ``error``, ``rel_error`` and ``worst_error`` (:mod:`vmj.estimation.metrics`) are set when
    the queries carry a reference; ``k_choice`` holds, per estimator, the
    :class:`~vmj.estimation.kselect.KChoice` of ``k="auto"`` as a dict.
    """

    method: list[str]
    k: IntArray
    query: IntArray
    fit: Fit
    error: Array | None
    rel_error: Array | None = None
    worst_error: Array | None = None
    k_choice: dict[str, dict[str, Any]] | None = None
    #: the local model of every entry (None: all ``linear``, no ``model`` column)
    model: list[str] | None = None

    def columns(
        self, save_jacobians: bool, corruption: Corruption = CLEAN
    ) -> dict[str, np.ndarray]:
        """The columns of the results file (``docs/data-format.md``), in their order."""
        f = self.fit
        B = len(self.method)
        cols: dict[str, np.ndarray] = {
            "query": self.query,
            "estimator": np.asarray(self.method, dtype=object),
            "k": self.k,
        }
        if self.model is not None:
            cols["model"] = np.asarray(self.model, dtype=object)
        if self.error is not None:
            cols["error"] = self.error
            if self.rel_error is not None and self.worst_error is not None:
                cols["rel_error"] = self.rel_error
                cols["worst_direction_error"] = self.worst_error
        cols.update(
            iterations=f.iterations.astype(np.int64),
            converged=f.converged.astype(bool),
            status=np.asarray([STATUS_NAMES[int(s)] for s in f.status], dtype=object),
            sigma=f.sigma,
            n_inliers=f.n_inliers.astype(np.int64),
            n_neighbours=_n_valid(f),
            cond=f.cond,
            corruption_type=np.full(B, corruption.type, dtype=object),
            corruption_fraction=np.full(B, corruption.fraction, dtype=np.float64),
            corruption_markers=np.full(B, corruption.markers, dtype=np.int64),
            corruption_seed=np.full(B, corruption.seed, dtype=np.int64),
        )
        if save_jacobians:
            _, M, N = f.J.shape
            flat = f.J.reshape(B, M * N)
            for c in range(M * N):
                cols[f"J_{c // N}_{c % N}"] = flat[:, c]
        return cols


def _n_valid(f: Fit) -> IntArray:
    if f.neighbours is None:
        return np.full(len(f), f.weights.shape[1], dtype=np.int64)
    counts: IntArray = (f.neighbours >= 0).sum(axis=1).astype(np.int64)
    return counts


def _stats(x: Array, name: str) -> dict[str, float]:
    finite = x[np.isfinite(x)]
    if not finite.size:
        return {f"mean_{name}": float("nan"), f"median_{name}": float("nan")}
    return {f"mean_{name}": float(np.mean(finite)), f"median_{name}": float(np.median(finite))}


def summary(res: Results) -> list[dict[str, Any]]:
    """Per (estimator, K): error statistics (if scored), convergence and statuses.

    Keys: ``estimator, k, queries`` (and ``model`` when not all linear); scored:
    ``mean_error, median_error, p95_error, mean_rel_error, median_rel_error,
    mean_worst_direction_error, median_worst_direction_error`` (over finite values); then
    ``converged`` (fraction), ``median_iterations``, ``not_ok`` and ``status_counts``
    (name -> count, every status).
    """
    rows = []
    methods = np.asarray(res.method)
    models = np.asarray(res.model if res.model is not None else [""] * len(res.method))
    seen: list[tuple[str, int, str]] = []
    for m, k, mo in zip(res.method, res.k.tolist(), models.tolist(), strict=True):
        if (m, k, mo) not in seen:
            seen.append((m, k, mo))
    for m, k, mo in seen:
        sel = (methods == m) & (res.k == k) & (models == mo)
        row: dict[str, Any] = {"estimator": m, "k": k, "queries": int(sel.sum())}
        if res.model is not None:
            row["model"] = mo
        if res.error is not None:
            e = res.error[sel]
            row |= _stats(e, "error")
            finite = e[np.isfinite(e)]
            row["p95_error"] = float(np.percentile(finite, 95)) if finite.size else float("nan")
            if res.rel_error is not None and res.worst_error is not None:
                row |= _stats(res.rel_error[sel], "rel_error")
                row |= _stats(res.worst_error[sel], "worst_direction_error")
        row["converged"] = float(res.fit.converged[sel].mean())
        row["median_iterations"] = float(np.median(res.fit.iterations[sel]))
        row["not_ok"] = int((res.fit.status[sel] != 0).sum())
        codes = res.fit.status[sel]
        row["status_counts"] = {name: int((codes == c).sum()) for c, name in STATUS_NAMES.items()}
        rows.append(row)
    return rows

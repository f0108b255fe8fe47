"""``vmj estimate`` as a library call: every estimator and K on every query.

The computation goes through :class:`~vmj.estimation.estimator.LocalJacobianEstimator`
(the same road as the servo and library users).  One estimator holds the memory; the
neighbours of all queries are searched once (for the largest K, or the radius ball)
and every (estimator, K) pair reuses them through ``predict(..., neighbours=...)``:
the K nearest are the first K of the largest-K answer.  ``backend="auto"`` is
resolved once for the whole batch (:func:`~vmj.estimation.params.resolve_backend`
with the work ``queries x width``).  The kernels run batched over queries, in chunks
that also drive the progress bar.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.options import EstimateOptions
from vmj.estimation.params import check_estimator_params, check_k, resolve_backend
from vmj.estimation.result import STATUS_NAMES, Fit

__all__ = ["CHUNK", "EstimateOptions", "Results", "check_options", "run", "summary"]

#: queries per predict call (and per progress-bar step)
CHUNK = 1024


@dataclass
class Results:
    """Long-form results: one entry per (estimator, K, query)."""

    method: list[str]
    k: IntArray
    query: IntArray
    fit: Fit
    error: Array | None

    def columns(self, save_jacobians: bool) -> dict[str, np.ndarray]:
        f = self.fit
        cols: dict[str, np.ndarray] = {
            "query": self.query,
            "estimator": np.asarray(self.method, dtype=object),
            "k": self.k,
        }
        if self.error is not None:
            cols["error"] = self.error
        cols.update(
            iterations=f.iterations.astype(np.int64),
            converged=f.converged.astype(bool),
            status=np.asarray([STATUS_NAMES[int(s)] for s in f.status], dtype=object),
            sigma=f.sigma,
            n_inliers=f.n_inliers.astype(np.int64),
            n_neighbours=_n_valid(f),
            cond=f.cond,
        )
        if save_jacobians:
            B, M, N = f.J.shape
            flat = f.J.reshape(B, M * N)
            for c in range(M * N):
                cols[f"J_{c // N}_{c % N}"] = flat[:, c]
        return cols


def _n_valid(f: Fit) -> IntArray:
    if f.neighbours is None:
        return np.full(len(f), f.weights.shape[1], dtype=np.int64)
    counts: IntArray = (f.neighbours >= 0).sum(axis=1).astype(np.int64)
    return counts


def _concat(fits: list[Fit], width: int) -> Fit:
    """Stack fits whose neighbour counts may differ (pad weights/neighbours)."""

    def pad(a: np.ndarray, fill: float) -> np.ndarray:
        out = np.full((a.shape[0], width), fill, dtype=a.dtype)
        out[:, : a.shape[1]] = a
        return out

    return Fit(
        J=np.concatenate([f.J for f in fits]),
        iterations=np.concatenate([f.iterations for f in fits]),
        converged=np.concatenate([f.converged for f in fits]),
        status=np.concatenate([f.status for f in fits]),
        sigma=np.concatenate([f.sigma for f in fits]),
        n_inliers=np.concatenate([f.n_inliers for f in fits]),
        cond=np.concatenate([f.cond for f in fits]),
        weights=np.concatenate([pad(f.weights, 0.0) for f in fits]),
        flags=np.concatenate([f.flags for f in fits]),
        rank=np.concatenate([f.rank for f in fits]),
        neighbours=np.concatenate(
            [pad(f.neighbours, -1) for f in fits if f.neighbours is not None]
        ),
    )


def check_options(opts: EstimateOptions, n_joints: int, n_rows: int) -> None:
    """Every (method, k) pair against the estimator's table, and :func:`check_k`."""
    if not opts.methods:
        raise VmjError("give at least one estimator (method)")
    if opts.radius is not None and opts.ks:  # both given: the table's cross rule refuses
        check_estimator_params(opts.estimator_params(opts.methods[0], opts.ks[0]))
    settings = opts.settings() or [None]  # no ks and no radius: the table's cross rule
    for method in opts.methods:
        for k in settings:
            check_estimator_params(opts.estimator_params(method, k))
            if k is not None:
                check_k(k, n_joints, n_rows)


def _check_data(mem_q: Array, mem_s: Array, q_c: Array, s_c: Array, J_ref: Array | None) -> None:
    N, M = mem_q.shape[1], mem_s.shape[1]
    if q_c.shape[1] != N:
        raise VmjError(f"the memory has N={N} joints but the queries have N={q_c.shape[1]}")
    if s_c.shape[1] != M:
        raise VmjError(f"the memory has M={M} features but the queries have M={s_c.shape[1]}")
    if J_ref is not None and J_ref.shape[1:] != (M, N):
        raise VmjError(f"reference Jacobians are {J_ref.shape[1:]}, expected ({M}, {N})")


def _predict_chunks(
    est: LocalJacobianEstimator,
    q_c: Array,
    s_c: Array,
    idx: IntArray,
    valid: BoolArray,
    progress: Callable[[int], None] | None,
) -> Fit:
    B = q_c.shape[0]
    parts: list[Fit] = []
    for lo in range(0, B, CHUNK):
        sl = slice(lo, min(lo + CHUNK, B))
        parts.append(est.predict(q_c[sl], s_c[sl], neighbours=(idx[sl], valid[sl])))
        if progress is not None:
            progress(sl.stop - sl.start)
    return _concat(parts, idx.shape[1]) if len(parts) > 1 else parts[0]


def run(
    opts: EstimateOptions,
    mem_q: Array,
    mem_s: Array,
    q_c: Array,
    s_c: Array,
    J_ref: Array | None = None,
    progress: Callable[[int], None] | None = None,
) -> Results:
    """Estimate every query's Jacobian with every estimator and K (or the radius)."""
    _check_data(mem_q, mem_s, q_c, s_c, J_ref)
    check_options(opts, mem_q.shape[1], mem_q.shape[0])
    B = q_c.shape[0]
    settings = opts.settings()
    widest = max(opts.ks) if opts.radius is None else None  # one search serves every k
    search = opts.estimator_params(opts.methods[0], widest)
    est = LocalJacobianEstimator(**search).fit(mem_q, mem_s)
    idx_all, valid_all = est.neighbours(q_c)
    backend = resolve_backend(opts.backend, B * idx_all.shape[1])
    fits: list[Fit] = []
    method_col: list[str] = []
    k_col: list[IntArray] = []
    for method in opts.methods:
        for k in settings:
            est.set_params(**opts.estimator_params(method, k) | {"backend": backend})
            idx = idx_all if k is None else idx_all[:, :k]
            valid = valid_all if k is None else valid_all[:, :k]
            fits.append(_predict_chunks(est, q_c, s_c, idx, valid, progress))
            method_col.extend([method] * B)
            k_col.append(np.full(B, -1 if k is None else k, dtype=np.int64))
    width = max(f.weights.shape[1] for f in fits)
    fit = _concat(fits, width) if len(fits) > 1 else fits[0]
    error = None
    if J_ref is not None:
        J_rep = np.tile(J_ref, (len(fits), 1, 1))
        error = np.linalg.norm(fit.J - J_rep, axis=(1, 2))
    return Results(
        method=method_col,
        k=np.concatenate(k_col),
        query=np.tile(np.arange(B, dtype=np.int64), len(fits)),
        fit=fit,
        error=error,
    )


def summary(res: Results) -> list[dict[str, Any]]:
    """Mean and median error (if scored), convergence and statuses per (estimator, K)."""
    rows = []
    methods = np.asarray(res.method)
    seen: list[tuple[str, int]] = []
    for m, k in zip(res.method, res.k.tolist(), strict=True):
        if (m, k) not in seen:
            seen.append((m, k))
    for m, k in seen:
        sel = (methods == m) & (res.k == k)
        row: dict[str, Any] = {"estimator": m, "k": k, "queries": int(sel.sum())}
        if res.error is not None:
            e = res.error[sel]
            finite = np.isfinite(e)
            row["mean_error"] = float(np.mean(e[finite])) if finite.any() else float("nan")
            row["median_error"] = float(np.median(e[finite])) if finite.any() else float("nan")
        row["converged"] = float(res.fit.converged[sel].mean())
        row["median_iterations"] = float(np.median(res.fit.iterations[sel]))
        row["not_ok"] = int((res.fit.status[sel] != 0).sum())
        rows.append(row)
    return rows

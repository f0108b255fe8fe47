"""``vmj estimate`` as a library call: every estimator and K on every query.

The neighbours of all queries are found once (for the largest K, or the radius
ball), and every (estimator, K) pair reuses them: the K nearest are the first K
of the largest-K answer.  The kernels run batched over queries, in chunks that
also drive the progress bar.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj.estimation.irls import STATUS_NAMES, Fit, differences, irls, lls
from vmj.estimation.neighbours import NeighbourIndex
from vmj.errors import VmjError
from vmj.estimation.estimator import METHODS, method_norm

Array = NDArray[np.float64]
CHUNK = 1024
# With backend "auto", the compiled kernel is used only when the batch is big enough
# to repay loading numba (about 0.5 s of imports and cached-code loading per process):
# at 1000 queries x K = 200 the numpy backend finishes the whole process sooner.
NUMBA_MIN_WORK = 2_000_000  # queries x K per estimator


@dataclass(frozen=True)
class EstimateOptions:
    methods: tuple[str, ...] = ("lls", "irls-gm", "irls-bw")
    ks: tuple[int, ...] = (100, 200)
    radius: float | None = None
    tol: float = 1e-6
    max_iter: int = 100
    init: str = "centred"
    scale: str = "fixed"
    backend: str = "auto"
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "methods": list(self.methods),
            "ks": list(self.ks),
            "radius": self.radius,
            "tol": self.tol,
            "max_iter": self.max_iter,
            "init": self.init,
            "scale": self.scale,
            "backend": self.backend,
        }


@dataclass
class Results:
    """Long-form results: one entry per (estimator, K, query)."""

    method: list[str]
    k: NDArray[np.int64]
    query: NDArray[np.int64]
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


def _n_valid(f: Fit) -> NDArray[np.int64]:
    if f.neighbours is None:
        return np.full(len(f), f.weights.shape[1], dtype=np.int64)
    return (f.neighbours >= 0).sum(axis=1).astype(np.int64)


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
        neighbours=np.concatenate([pad(f.neighbours, -1) for f in fits if f.neighbours is not None]),
    )


def validate(
    opts: EstimateOptions,
    mem_q: Array,
    mem_s: Array,
    q_c: Array,
    s_c: Array,
    J_ref: Array | None,
) -> None:
    P, N = mem_q.shape
    M = mem_s.shape[1]
    if q_c.shape[1] != N:
        raise VmjError(f"the memory has N={N} joints but the queries have N={q_c.shape[1]}")
    if s_c.shape[1] != M:
        raise VmjError(f"the memory has M={M} features but the queries have M={s_c.shape[1]}")
    if J_ref is not None and J_ref.shape[1:] != (M, N):
        raise VmjError(f"reference Jacobians are {J_ref.shape[1:]}, expected ({M}, {N})")
    for name in opts.methods:
        if name not in METHODS:
            raise VmjError(f"unknown estimator {name!r}; choose from {', '.join(METHODS)}")
    if opts.radius is not None:
        if not (np.isfinite(opts.radius) and opts.radius > 0):
            raise VmjError(f"--radius must be > 0, got {opts.radius}")
    else:
        if not opts.ks:
            raise VmjError("give --k (one or more neighbour counts) or --radius")
        for k in opts.ks:
            if k < N:
                raise VmjError(f"K={k} is smaller than N={N} joints: the fit would be underdetermined")
            if k > P:
                raise VmjError(f"K={k} is larger than the memory (P={P} pairs)")
    if opts.tol <= 0 or not np.isfinite(opts.tol):
        raise VmjError(f"--tol must be > 0, got {opts.tol}")
    if opts.max_iter < 1:
        raise VmjError(f"--max-iter must be >= 1, got {opts.max_iter}")
    if opts.init not in ("centred", "literal", "ones"):
        raise VmjError(f"unknown --init {opts.init!r}; choose centred, literal or ones")
    if opts.scale not in ("fixed", "residual"):
        raise VmjError(f"unknown --scale {opts.scale!r}; choose fixed or residual")
    if opts.backend not in ("auto", "numpy", "numba"):
        raise VmjError(f"unknown --backend {opts.backend!r}; choose auto, numpy or numba")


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
    validate(opts, mem_q, mem_s, q_c, s_c, J_ref)
    B = q_c.shape[0]
    index = NeighbourIndex(mem_q)
    settings: list[int] = list(opts.ks) if opts.radius is None else [0]
    if opts.radius is None:
        idx_all, _ = index.knn(q_c, max(opts.ks))
        valid_all = np.ones(idx_all.shape, dtype=bool)
    else:
        idx_all, valid_all = index.radius(q_c, opts.radius)
    backend = opts.backend
    if backend == "auto":
        backend = "numba" if B * idx_all.shape[1] >= NUMBA_MIN_WORK else "numpy"
    fits: list[Fit] = []
    method_col: list[str] = []
    k_col: list[np.ndarray] = []
    for method in opts.methods:
        norm = method_norm(method)
        for k in settings:
            idx = idx_all if k == 0 else idx_all[:, :k]
            valid = valid_all if k == 0 else valid_all[:, :k]
            parts: list[Fit] = []
            for lo in range(0, B, CHUNK):
                sl = slice(lo, min(lo + CHUNK, B))
                safe = np.where(valid[sl], idx[sl], 0)
                dQ, dS = differences(q_c[sl], s_c[sl], mem_q[safe], mem_s[safe])
                if norm is None:
                    f = lls(dQ, dS, valid=valid[sl])
                else:
                    f = irls(
                        dQ,
                        dS,
                        norm,
                        valid=valid[sl],
                        init=opts.init,  # type: ignore[arg-type]
                        scale=opts.scale,  # type: ignore[arg-type]
                        tol=opts.tol,
                        max_iter=opts.max_iter,
                        backend=backend,  # type: ignore[arg-type]
                    )
                f.neighbours = np.where(valid[sl], idx[sl], -1)
                parts.append(f)
                if progress is not None:
                    progress(sl.stop - sl.start)
            fits.append(_concat(parts, idx.shape[1]) if len(parts) > 1 else parts[0])
            method_col.extend([method] * B)
            k_col.append(np.full(B, k if k else -1, dtype=np.int64))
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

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

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import ParameterError, VmjError
from vmj.estimation.batch_results import CLEAN, Corruption, Results, memory_corruption, summary
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.kselect import CANDIDATES, VALIDATION, KChoice, candidates, check_auto, select_k
from vmj.estimation.metrics import frobenius_error, rel_error, worst_direction_error
from vmj.estimation.options import EstimateOptions
from vmj.estimation.params import check_estimator_params, check_k, resolve_backend
from vmj.estimation.result import Fit, concat_fits

__all__ = [
    "CHUNK",
    "CLEAN",
    "Corruption",
    "EstimateOptions",
    "Results",
    "check_options",
    "choose_ks",
    "memory_corruption",
    "run",
    "search",
    "summary",
]

#: queries per predict call (and per progress-bar step)
CHUNK = 1024


def check_options(opts: EstimateOptions, n_joints: int, n_rows: int) -> None:
    """Every (method, k) pair against the estimator's table, and :func:`check_k`."""
    if not opts.methods:
        raise VmjError("give at least one estimator (method)")
    if opts.k_auto:
        if opts.ks or opts.radius is not None:
            raise ParameterError("k", "auto", "alone: k=auto takes no other k and no radius")
        for method in opts.methods:
            check_estimator_params(opts.estimator_params(method, 200))
        check_auto(n_joints, n_rows)
        return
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
    return concat_fits(parts, idx.shape[1]) if len(parts) > 1 else parts[0]


def _backend(opts: EstimateOptions, work: int) -> str:
    """``backend="auto"`` resolved once (the ransac start runs on numpy: left to irls)."""
    return opts.backend if opts.init == "ransac" else resolve_backend(opts.backend, work)


def choose_ks(opts: EstimateOptions, mem_q: Array, mem_s: Array) -> dict[str, KChoice]:
    """``k="auto"``: the K of each estimator, chosen on the memory (:func:`select_k`, seed 0)."""
    backend = _backend(opts, min(mem_q.shape[0], VALIDATION) * max(CANDIDATES))
    return {
        m: select_k(opts.estimator_params(m, None) | {"backend": backend}, mem_q, mem_s)
        for m in opts.methods
    }


def search(
    opts: EstimateOptions,
    mem_q: Array,
    mem_s: Array,
    q_c: Array,
    ks: dict[str, KChoice] | None = None,
) -> tuple[IntArray, BoolArray]:
    """The one neighbour search of :func:`run`: the largest K (or the radius ball).

    With ``k_auto`` the largest K is that of ``ks`` (from :func:`choose_ks`), or, without
    them, the largest candidate the memory serves.
    """
    if opts.radius is not None:
        widest: int | None = None
    elif opts.k_auto:
        n_rows, n_joints = mem_q.shape
        widest = max(c.k for c in ks.values()) if ks else max(candidates(n_joints, n_rows))
    else:
        widest = max(opts.ks)
    params = opts.estimator_params(opts.methods[0], widest)
    return LocalJacobianEstimator(**params).fit(mem_q, mem_s).neighbours(q_c)


def run(
    opts: EstimateOptions,
    mem_q: Array,
    mem_s: Array,
    q_c: Array,
    s_c: Array,
    J_ref: Array | None = None,
    progress: Callable[[int], None] | None = None,
    *,
    neighbours: tuple[IntArray, BoolArray] | None = None,
) -> Results:
    """Estimate every query's Jacobian with every estimator and K (or the radius, or auto).

    ``neighbours`` = :func:`search`'s answer for these options (for at least the largest K)
    skips the search; the numbers are the same.
    """
    _check_data(mem_q, mem_s, q_c, s_c, J_ref)
    check_options(opts, mem_q.shape[1], mem_q.shape[0])
    B = q_c.shape[0]
    chosen = choose_ks(opts, mem_q, mem_s) if opts.k_auto else None
    idx_all, valid_all = neighbours or search(opts, mem_q, mem_s, q_c, chosen)
    backend = _backend(opts, B * idx_all.shape[1])
    widest = idx_all.shape[1] if opts.radius is None else None
    est = LocalJacobianEstimator(**opts.estimator_params(opts.methods[0], widest))
    est.fit(mem_q, mem_s)
    fits: list[Fit] = []
    method_col: list[str] = []
    k_col: list[IntArray] = []
    for method in opts.methods:
        settings = [chosen[method].k] if chosen is not None else opts.settings()
        for k in settings:
            est.set_params(**opts.estimator_params(method, k) | {"backend": backend})
            idx = idx_all if k is None else idx_all[:, :k]
            valid = valid_all if k is None else valid_all[:, :k]
            fits.append(_predict_chunks(est, q_c, s_c, idx, valid, progress))
            method_col.extend([method] * B)
            k_col.append(np.full(B, -1 if k is None else k, dtype=np.int64))
    width = max(f.weights.shape[1] for f in fits)
    fit = concat_fits(fits, width) if len(fits) > 1 else fits[0]
    res = Results(
        method=method_col,
        k=np.concatenate(k_col),
        query=np.tile(np.arange(B, dtype=np.int64), len(fits)),
        fit=fit,
        error=None,
        k_choice=None if chosen is None else {m: c.to_dict() for m, c in chosen.items()},
    )
    if J_ref is not None:
        J_rep = np.tile(J_ref, (len(fits), 1, 1))
        res.error = frobenius_error(fit.J, J_rep)
        res.rel_error = rel_error(fit.J, J_rep)
        res.worst_error = worst_direction_error(fit.J, J_rep)
    return res

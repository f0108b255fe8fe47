"""Local Jacobian estimation: LLS (eq. 5) and IRLS M-estimation (eq. 6, Fig. 4).

Pure functions on stacks of neighbourhoods: ``dQ`` ``(B, K, N)`` and ``dS`` ``(B, K, M)``
hold, for each of ``B`` queries, the differences ``dq_k = q_c - q_k`` and
``ds_k = s_c - s_k`` to its ``K`` neighbours; ``valid`` ``(B, K)`` masks padded
entries (radius neighbourhoods).  The result is a :class:`~vmj.estimation.result.Fit`
with one Jacobian ``(M, N)`` per query and per-query diagnostics.  Degenerate
neighbourhoods never raise: they get a :class:`~vmj.estimation.result.Status` code
(see ``docs/estimation.md``).

The IRLS core is one algorithm over plain values resolved once (:func:`resolve`, an
:class:`~vmj.estimation.config.IrlsConfig`): the norm (:data:`~vmj.estimation.norms.NORMS`),
the start (:data:`~vmj.estimation.starts.STARTS`, or the warm start of a ``J0``), the
scale rule, the block layout (:data:`~vmj.estimation.layouts.LAYOUTS`), tol and max_iter,
and the backend (:func:`~vmj.estimation.params.resolve_backend`).  :func:`run` takes the
queries in passes; each pass is started in numpy (:func:`~vmj.estimation.starts.start_of`)
and iterated by the numpy loop (:mod:`vmj.estimation._loop`) or the compiled kernel
(:mod:`vmj.estimation._kernel`, imported only when used); the per-block outputs become
one :class:`~vmj.estimation.result.Fit` (:func:`~vmj.estimation.result.finish`, then
:func:`~vmj.estimation.layouts.merge` for marker/feature weighting).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Literal

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.estimation import _loop
from vmj.estimation.config import CHUNK, IrlsConfig, LoopOut, Problem
from vmj.estimation.layouts import LAYOUTS, merge, wls
from vmj.estimation.models import LINEAR, Model, fit_design, model_of
from vmj.estimation.norms import NORMS, Norm
from vmj.estimation.params import ESTIMATOR_CONSTRAINTS, check_weighting, resolve_backend
from vmj.estimation.result import (
    COND_LIMIT,
    F_NON_FINITE,
    F_TOO_FEW,
    RCOND,
    Fit,
    concat_fits,
    finish,
    stack_flags,
)
from vmj.estimation.scale import mad_scale
from vmj.estimation.starts import consensus_refit, rule_of, start_of
from vmj.params import validate

Init = Literal["centred", "literal", "ones", "ransac"]
Scale = Literal["fixed", "residual"]
Backend = Literal["auto", "numpy", "numba"]
Weighting = Literal["pair", "marker", "feature"]

__all__ = [
    "CHUNK",
    "Backend",
    "Init",
    "Scale",
    "Weighting",
    "check_stack",
    "differences",
    "irls",
    "lls",
    "mad_scale",
    "resolve",
    "resolve_norm",
    "run",
    "run_by_reference",
]


def differences(q_c: Array, s_c: Array, q_nb: Array, s_nb: Array) -> tuple[Array, Array]:
    """The paper's ``dq_k = q_c - q_k`` and ``ds_k = s_c - s_k``: ``(B, K, N)``, ``(B, K, M)``."""
    q_c = np.asarray(q_c, dtype=np.float64)
    s_c = np.asarray(s_c, dtype=np.float64)
    q_nb = np.asarray(q_nb, dtype=np.float64)
    s_nb = np.asarray(s_nb, dtype=np.float64)
    if q_c.ndim != 2 or s_c.ndim != 2 or q_nb.ndim != 3 or s_nb.ndim != 3:
        raise VmjError("differences needs q_c (B,N), s_c (B,M), q_nb (B,K,N) and s_nb (B,K,M).")
    if q_nb.shape[0] != q_c.shape[0] or q_nb.shape[2] != q_c.shape[1]:
        raise VmjError(f"q_nb {q_nb.shape} does not match q_c {q_c.shape}.")
    if (
        s_nb.shape[:2] != q_nb.shape[:2]
        or s_nb.shape[2] != s_c.shape[1]
        or s_c.shape[0] != q_c.shape[0]
    ):
        raise VmjError(f"s_nb {s_nb.shape} / s_c {s_c.shape} do not match q_nb {q_nb.shape}.")
    return q_c[:, None, :] - q_nb, s_c[:, None, :] - s_nb


def check_stack(
    dQ: Array, dS: Array, valid: BoolArray | None, J0: Array | None
) -> tuple[Array, Array, BoolArray, Array | None, IntArray]:
    """Validate shapes, zero masked rows, detect non-finite valid rows.

    Returns float64 C-contiguous ``dQ``, ``dS`` with invalid and non-finite queries'
    rows set to 0, ``valid`` and the initial flags ``(B,)``.
    """
    dQ = np.asarray(dQ, dtype=np.float64)
    dS = np.asarray(dS, dtype=np.float64)
    if dQ.ndim != 3 or dS.ndim != 3 or dQ.shape[:2] != dS.shape[:2]:
        raise VmjError(f"dQ {dQ.shape} and dS {dS.shape} must be (B,K,N) and (B,K,M) stacks.")
    B, K, N = dQ.shape
    M = dS.shape[2]
    if N < 1 or M < 1:
        raise VmjError("dQ and dS need at least one joint and one feature.")
    if valid is None:
        valid = np.ones((B, K), dtype=bool)
    else:
        valid = np.asarray(valid)
        if valid.shape != (B, K) or valid.dtype != np.bool_:
            raise VmjError(
                f"valid must be a boolean ({B}, {K}) mask, got {valid.dtype} {valid.shape}."
            )
    J0 = _check_J0(J0, B, M, N)
    finite = np.isfinite(dQ).all(axis=2) & np.isfinite(dS).all(axis=2)
    bad: BoolArray = np.asarray((valid & ~finite).any(axis=1), dtype=bool)
    flags = stack_flags(valid, bad, N)
    keep = valid & ~bad[:, None]
    if keep.all():
        dQ, dS = np.ascontiguousarray(dQ), np.ascontiguousarray(dS)
    else:  # padded or non-finite rows -> 0 (a copy; the caller's arrays are untouched)
        dQ = np.where(keep[..., None], dQ, 0.0)
        dS = np.where(keep[..., None], dS, 0.0)
    return dQ, dS, valid, J0, flags


def _check_J0(J0: Array | None, B: int, M: int, N: int) -> Array | None:
    """A warm start ``J0``: finite, ``(B, M, N)``, as float64 C-contiguous (or None)."""
    if J0 is None:
        return None
    J0 = np.asarray(J0, dtype=np.float64)
    if J0.shape != (B, M, N):
        raise VmjError(f"J0 must be ({B}, {M}, {N}), got {J0.shape}.")
    if not np.all(np.isfinite(J0)):
        raise VmjError("J0 contains NaN or infinite entries.")
    return np.ascontiguousarray(J0)


def resolve_norm(norm: Norm | str) -> Norm:
    if isinstance(norm, str):
        try:
            return NORMS[norm]
        except KeyError:
            raise VmjError(f"unknown norm {norm!r}; choose one of {', '.join(NORMS)}.") from None
    if not isinstance(norm, Norm):
        raise VmjError(f"norm must be a vmj.estimation.norms.Norm, got {type(norm).__name__}.")
    return norm


def resolve(
    norm: Norm | str,
    *,
    model: Model | str = "linear",
    init: str = "centred",
    scale: str = "fixed",
    weighting: str = "pair",
    tol: float = 1e-6,
    max_iter: int = 100,
    backend: str = "auto",
    seed: int = 0,
    work: int = 0,
    online: bool = False,
    rcond: float = RCOND,
    cond_limit: float = COND_LIMIT,
    chunk: int = CHUNK,
    checked: bool = False,
) -> IrlsConfig:
    """The :class:`IrlsConfig` of these parameters, each checked against its one rule
    (:data:`~vmj.estimation.params.ESTIMATOR_CONSTRAINTS`) unless ``checked`` says the
    caller did (the estimator checks its parameters once, in ``fit``/``predict``);
    ``backend="auto"`` resolved for ``work`` (queries x neighbours of one batch) and
    ``online``.  A norm without a kernel code runs on numpy (``backend="numba"`` is then
    an error)."""
    norm = resolve_norm(norm)
    if not checked:
        validate(
            {
                "tol": tol,
                "max_iter": max_iter,
                "init": init,
                "scale": scale,
                "backend": backend,
                "weighting": weighting,
                "seed": seed,
            }
            | ({"model": model} if isinstance(model, str) else {}),
            ESTIMATOR_CONSTRAINTS,
        )
    kernel = resolve_backend(backend, work, online=online, norm=norm)
    return IrlsConfig(
        norm=norm,
        start=init,
        scale=scale,
        layout=LAYOUTS[weighting],
        tol=float(tol),
        max_iter=int(max_iter),
        backend=kernel,
        seed=int(seed),
        rcond=float(rcond),
        cond_limit=float(cond_limit),
        chunk=int(chunk),
        model=model_of(model),
    )


# --------------------------------------------------------------------------- public API


def lls(
    dQ: Array,
    dS: Array,
    valid: BoolArray | None = None,
    rcond: float = RCOND,
    cond_limit: float = COND_LIMIT,
    model: Model | str = LINEAR,
) -> Fit:
    """Local least squares, eq. (5): ``J = argmin sum_k ||ds_k - J dq_k||**2`` per query.

    Batched; minimum-norm solution when rank deficient.  ``sigma`` is the eq. (7)
    scale (for information), ``iterations`` is 1, ``weights`` are 1 on valid rows.
    A richer ``model`` (:data:`~vmj.estimation.models.MODELS`) fits its design instead
    of ``dq``; ``J`` is its first-order part.
    """
    model = model_of(model)
    dQ, dS, valid, _, flags = check_stack(dQ, dS, valid, None)
    if not model.linear:
        core = lambda X, S, v, _J, f, _N: _lls_checked(X, S, v, f, rcond, cond_limit)  # noqa: E731
        return fit_design(model, (dQ, dS, valid, None, flags), core)
    return _lls_checked(dQ, dS, valid, flags, rcond, cond_limit)


def _lls_checked(
    dQ: Array, dS: Array, valid: BoolArray, flags: IntArray, rcond: float, cond_limit: float
) -> Fit:
    """:func:`lls` on stacks as :func:`check_stack` returns them, with their flags."""
    B, _, N = dQ.shape
    M = dS.shape[2]
    w = valid.astype(np.float64)
    x = np.sqrt(np.einsum("bkm,bkm->bk", dS, dS))
    sigma, _, _ = mad_scale(x, valid)
    J = np.zeros((B, M, N))
    rank = np.zeros(B, dtype=np.int64)
    cond = np.full(B, np.nan)
    for lo in range(0, B, CHUNK):
        sl = slice(lo, min(lo + CHUNK, B))
        J[sl], rank[sl], cond[sl] = wls(dQ[sl], dS[sl], w[sl], rcond)
    skipped = (flags & (F_NON_FINITE | F_TOO_FEW)) != 0
    out = LoopOut(
        J,
        np.where(skipped, 0, 1).astype(np.int64),
        ~skipped,
        flags,
        sigma,
        cond,
        rank,
        w,
    )
    return finish(out, np.zeros_like(flags), valid, 0.5, cond_limit)


def irls(
    dQ: Array,
    dS: Array,
    norm: Norm | str,
    *,
    valid: BoolArray | None = None,
    init: Init = "centred",
    scale: Scale = "fixed",
    tol: float = 1e-6,
    max_iter: int = 100,
    J0: Array | None = None,
    backend: Backend = "auto",
    rcond: float = RCOND,
    cond_limit: float = COND_LIMIT,
    chunk: int = CHUNK,
    weighting: Weighting = "pair",
    seed: int = 0,
    model: Model | str = "linear",
) -> Fit:
    """Robust M-estimation of one Jacobian per query by IRLS (eq. 6, Fig. 4).

    :func:`resolve` then :func:`run`.  See the module docstring and
    ``docs/estimation.md`` for the algorithm and the reading of the paper it
    implements.  Every query is independent: the result of a query does not depend on
    the other queries of the batch.  ``weighting`` = ``"marker"``/``"feature"`` fits each
    marker's (or feature's) rows of J with its own weights (``Fit.rows_ok`` says which
    rows could be estimated); ``init="ransac"`` starts from random minimal subsets drawn
    from ``seed`` (:mod:`vmj.estimation._ransac`); ``model`` is the local model
    (:data:`~vmj.estimation.models.MODELS`; J its first-order part).
    """
    dQ = np.asarray(dQ)
    work = int(dQ.shape[0] * dQ.shape[1]) if dQ.ndim == 3 else 0
    cfg = resolve(
        norm,
        init=init,
        scale=scale,
        weighting=weighting,
        tol=tol,
        max_iter=max_iter,
        backend=backend,
        seed=seed,
        model=model,
        work=work,
        rcond=rcond,
        cond_limit=cond_limit,
        chunk=chunk,
    )
    return run(cfg, dQ, dS, valid, J0)


def run(
    cfg: IrlsConfig,
    dQ: Array,
    dS: Array,
    valid: BoolArray | None = None,
    J0: Array | None = None,
) -> Fit:
    """IRLS of every query under the resolved ``cfg`` (no option is checked again).

    The queries go in passes (:meth:`IrlsConfig.queries_per_pass`); each is started
    (:func:`~vmj.estimation.starts.start_of`) and iterated by ``cfg.backend``.  A richer
    ``cfg.model`` runs the same core on its design
    (:func:`~vmj.estimation.models.fit_design`).
    """
    dQ, dS, valid, J0, flags0 = check_stack(dQ, dS, valid, J0)
    if not cfg.model.linear:
        core = lambda X, S, v, J, f, N: _run_checked(replace(cfg, joints=N), X, S, v, J, f)  # noqa: E731
        return fit_design(cfg.model, (dQ, dS, valid, J0, flags0), core)
    return _run_checked(cfg, dQ, dS, valid, J0, flags0)


def _run_checked(
    cfg: IrlsConfig, dQ: Array, dS: Array, valid: BoolArray, J0: Array | None, flags0: IntArray
) -> Fit:
    """:func:`run` on stacks as :func:`check_stack` returns them, with their flags."""
    B, _K, _N = dQ.shape
    M = dS.shape[2]
    check_weighting(cfg.layout.name, M)
    skip = (flags0 & (F_NON_FINITE | F_TOO_FEW)) != 0
    d = cfg.block_width(M)
    L = M // d
    if cfg.backend == "numba":
        from vmj.estimation import _kernel

        p = Problem(dQ, dS, valid, skip, J0)  # one pass: the kernel holds no stack temporaries
        rule = rule_of(p, cfg)
        st = None if rule.kernel_code >= 0 else start_of(p, cfg)  # a model's scale too
        return _fit(_refit(p, cfg, _kernel.run(p, st, cfg, rule.kernel_code)), p, flags0, cfg)
    fits = []
    step = cfg.queries_per_pass(L)
    for lo in range(0, max(B, 1), step):
        sl = slice(lo, min(lo + step, B))
        p = Problem(dQ[sl], dS[sl], valid[sl], skip[sl], None if J0 is None else J0[sl])
        out = _refit(p, cfg, _loop.run(p, start_of(p, cfg), cfg))
        fits.append(_fit(out, p, flags0[sl], cfg))
    return concat_fits(fits)


def run_by_reference(
    cfg: IrlsConfig,
    memory: tuple[Array, Array],
    queries: tuple[Array, Array],
    idx: IntArray,
    valid: BoolArray,
    J0: Array | None = None,
) -> Fit:
    """:func:`run` on the neighbourhoods ``memory[idx]`` of ``queries``, the compiled
    kernel forming their differences itself (no ``(B, K, M)`` stack is made).

    The same bytes as :func:`run` on :func:`differences` of the same rows.  For
    ``cfg.backend == "numba"`` and a start with a compiled twin; any other configuration
    forms the stacks and calls :func:`run`.  The rows and queries must be finite (the
    estimator's checks); ``idx`` may hold anything where ``valid`` is False.
    """
    q, s = memory
    q_c, s_c = queries
    safe = np.where(valid, idx, 0)
    B = valid.shape[0]
    N, M = q.shape[1], s.shape[1]
    p = Problem(np.zeros((B, 0, N)), np.zeros((B, 0, M)), valid, np.zeros(B, bool), J0)
    if cfg.backend != "numba" or rule_of(p, cfg).kernel_code < 0 or not cfg.model.linear:
        dQ, dS = differences(q_c, s_c, q[safe], s[safe])
        return run(cfg, dQ, dS, valid, J0)
    from vmj.estimation import _kernel

    check_weighting(cfg.layout.name, M)
    flags0 = np.where(valid.sum(axis=1) < N, F_TOO_FEW, 0).astype(np.int64)
    p = p._replace(skip=flags0 != 0, J0=_check_J0(J0, B, M, N))
    mem = _kernel.Memory(q, s, q_c, s_c, safe.astype(np.int64, copy=False))
    out = _kernel.run(p, None, cfg, rule_of(p, cfg).kernel_code, mem)
    bad = (out.flags[:, 0] & F_NON_FINITE) != 0  # a difference overflowed
    if bad.any():
        flags0 = np.where(bad, F_NON_FINITE, flags0)
        out.flags[bad] = 0
        p = p._replace(skip=p.skip | bad)
    return _fit(out, p, flags0, cfg)


def _refit(p: Problem, cfg: IrlsConfig, out: LoopOut) -> LoopOut:
    """The ransac start's consensus refit (:func:`~vmj.estimation.starts.consensus_refit`)."""
    if cfg.start != "ransac" or p.J0 is not None:
        return out
    return consensus_refit(p, cfg, out)


def _fit(out: LoopOut, p: Problem, flags0: IntArray, cfg: IrlsConfig) -> Fit:
    """The per-block outputs of a pass as one :class:`Fit` per query."""
    B, K = p.valid.shape
    N = out.J.shape[2]
    L = out.iterations.shape[1]
    flat = LoopOut(
        out.J.reshape(B * L, -1, N),
        out.iterations.reshape(-1),
        out.converged.reshape(-1),
        out.flags.reshape(-1),
        out.sigma.reshape(-1),
        out.cond.reshape(-1),
        out.rank.reshape(-1),
        out.weights.reshape(B * L, K),
    )
    valid = p.valid if L == 1 else np.repeat(p.valid, L, axis=0)
    fb = finish(flat, np.repeat(flags0, L), valid, cfg.norm.inlier_weight(), cfg.cond_limit)
    if not cfg.layout.blocked:
        return fb
    return merge(fb, B, L, out.J.shape[1] // L, flags0, p.skip)

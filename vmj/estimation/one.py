"""One query's estimate in one compiled call: a servo frame's :meth:`predict`.

:func:`predict_one` is :meth:`LocalJacobianEstimator.predict
<vmj.estimation.estimator.LocalJacobianEstimator.predict>` of one query ``(q (N,), s
(M,))``, the same :class:`~vmj.estimation.result.Fit` bit for bit, with the batch path's
per-call work done once: the parameters are checked again only when one of them changed
(compared by value), and after the neighbour search's candidates and their canonical
distances (:meth:`vmj.estimation.neighbours.GrowingIndex.ranked`) one compiled call
(:func:`vmj.estimation._kernel_one.estimate`) picks the ``k`` nearest, runs the batch
kernel's own body on them and derives the flags, status and inliers.

It applies to what :func:`vmj.estimation.irls.run_by_reference` runs compiled, with
pair weighting: a ``k``-nearest IRLS estimator of the numba backend, the linear model,
a start with a kernel code (the warm start of a ``J0`` has one), no ``exclude_self``.
Any other estimator, and a query the kernel could not solve (a difference that
overflowed), takes :meth:`predict` itself.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from vmj._types import Array, IntArray
from vmj.estimation._sklearn import as_rows
from vmj.estimation.config import IrlsConfig, LoopOut
from vmj.estimation.estimator import LocalJacobianEstimator, _param_names
from vmj.estimation.result import Fit
from vmj.estimation.scale import SCALES
from vmj.estimation.starts import STARTS, WARM

__all__ = ["predict_one"]


class _Plan(NamedTuple):
    """What a query of an estimator with unchanged parameters reuses: ``k`` (at most the
    memory, which only grows until a fit, which forgets the plan), the kernel's configs
    (no ``J0``, warm), the finish's constants."""

    k: int
    cold: Any
    warm: Any
    finish: tuple[float, float, IntArray]
    #: the start's given weights, scale and flags, and the J0 of no J0 (read, never written)
    given: tuple[Array, Array, IntArray, Array]


def _kernel_cfg(cfg: IrlsConfig, start_code: int, n_features: int) -> Any:
    """:func:`vmj.estimation._kernel.run`'s ``Cfg`` of the linear model (no design core)."""
    from vmj.estimation._kernel_block import Cfg

    p = float(cfg.norm.kernel_params()[0])
    code = int(type(cfg.norm).KERNEL_CODE)
    d = cfg.block_width(n_features)
    return Cfg(code, p, SCALES.index(cfg.scale), float(cfg.tol), int(cfg.max_iter),
               float(cfg.rcond), int(d), int(start_code), False, 0,
               float(cfg.model.scale_factor))  # fmt: skip


def _plan(est: LocalJacobianEstimator) -> _Plan | None:
    """The plan of ``est`` (checked now, as :meth:`predict` checks), or None when the
    one-query path does not apply (module docstring)."""
    est._check_params(est.n_joints_, est.index_.size, est.n_features_)
    if est.k is None or est.exclude_self:
        return None
    cfg = est._knn_config(1)
    if cfg is None or cfg.backend != "numba" or not cfg.model.linear or cfg.layout.blocked:
        return None
    from vmj.estimation import _kernel, _kernel_one

    cold = STARTS[cfg.start].kernel_code
    if cold < 0 or WARM.kernel_code < 0 or type(cfg.norm).KERNEL_CODE not in _kernel.KERNEL_CODES:
        return None
    M = est.n_features_
    finish = (cfg.norm.inlier_weight(), float(cfg.cond_limit), _kernel_one.PRECEDENCE_CODES)
    k = int(est.k)
    given = (np.zeros((1, 1, 1)), np.full((1, 1), np.nan), np.zeros((1, 1), np.int64),
             np.zeros((1, 1, 1)))  # fmt: skip
    cfgs = (_kernel_cfg(cfg, cold, M), _kernel_cfg(cfg, WARM.kernel_code, M))
    return _Plan(k, *cfgs, finish, given)


def _key(est: LocalJacobianEstimator) -> tuple[Any, ...]:
    """The parameters' values (what the plan was made from)."""
    return tuple([getattr(est, name) for name in _param_names(type(est))])


def predict_one(est: LocalJacobianEstimator, q: Array, s: Array, J0: Array | None = None) -> Fit:
    """``est.predict(q[None], s[None], J0=J0[None])`` (``J0`` ``(M, N)`` or None) for a
    fitted ``est``: the same :class:`Fit` of one query (module docstring)."""
    est._check_fitted()
    J0b = None if J0 is None else np.asarray(J0, dtype=np.float64)[None]
    N, M = est.n_joints_, est.n_features_
    key = _key(est)
    kept = est._kept.get("one")
    if (kept is None or kept[0] != key) and not (est.k is not None and est.k > est.index_.size):
        kept = est._kept["one"] = (key, _plan(est))
    if (
        kept is None
        or kept[0] != key  # k capped to the memory: predict warns and checks
        or kept[1] is None
        or (J0b is not None and (J0b.shape != (1, M, N) or not np.isfinite(J0b).all()))
    ):
        return est.predict(np.asarray(q)[None], np.asarray(s)[None], J0=J0b)
    plan = kept[1]
    K = plan.k
    q_c = as_rows(np.asarray(q, dtype=np.float64)[None], "q_c", N)
    s_c = as_rows(np.asarray(s, dtype=np.float64)[None], "s_c", M)
    from vmj.estimation import _kernel_one

    index = est.index_
    cand, dist = index.ranked(q_c, K, True)
    idx = np.empty((1, K), dtype=np.int64)
    out = _outputs(M, N, K)
    w0, sig0, flags0, none = plan.given
    J0a = none if J0b is None else np.ascontiguousarray(J0b)
    start = (w0, sig0, flags0, J0a, J0b is not None)
    mem = (index.data, est.memory_s_, q_c, s_c, idx)
    cfg = plan.cold if J0b is None else plan.warm
    outs = tuple(out)
    flags, status, n_in = _kernel_one.estimate(
        cand[0],
        dist[0],
        mem,
        start,
        cfg,
        outs,  # type: ignore[arg-type]
        plan.finish,
    )
    if status < 0:  # not solved: the batch path's flags and NaNs
        return est.predict(q_c, s_c, J0=J0b)
    return Fit(
        J=out.J,
        iterations=out.iterations.reshape(1),
        converged=out.converged.reshape(1),
        status=np.array([status], dtype=np.int8),
        sigma=out.sigma.reshape(1),
        n_inliers=np.array([n_in], dtype=np.int64),
        cond=out.cond.reshape(1),
        weights=out.weights.reshape(1, K),
        flags=np.array([flags], dtype=np.int64),
        rank=out.rank.reshape(1),
        neighbours=idx,
    )


def _outputs(M: int, N: int, K: int) -> LoopOut:
    """The kernel's outputs of one query and one block, as :func:`_kernel.run` makes them."""
    return LoopOut(
        np.zeros((1, M, N)),
        np.zeros((1, 1), dtype=np.int64),
        np.zeros((1, 1), dtype=bool),
        np.zeros((1, 1), dtype=np.int64),
        np.full((1, 1), np.nan),
        np.full((1, 1), np.nan),
        np.zeros((1, 1), dtype=np.int64),
        np.zeros((1, 1, K)),
    )

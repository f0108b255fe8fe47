"""A cell's estimate from the neighbourhoods its (memory, queries) pair shares.

``vmj estimate`` (:func:`vmj.estimation.batch.run`) gathers the neighbours and forms
the differences ``dq_k = q_c - q_k``, ``ds_k = s_c - s_k`` again for every estimator
and K (each ``predict`` call).  In a sweep most of that is the same from call to call:

- the corruption moves features, never joints, so the neighbours and ``dQ`` are those of
  the clean memory for every cell of the pair (:func:`neighbourhoods`, once a pair);
- within a cell, ``dS`` of the widest K serves every estimator, and its first K columns
  every smaller K (:func:`estimate_columns`, once a cell).

The fits are then :meth:`~vmj.estimation.estimator.LocalJacobianEstimator.fit_stacks`,
the kernel call ``predict`` makes after its search, on the same chunks of queries, so the
numbers are the same bytes (``tests/study`` checks them
against ``vmj corrupt`` and ``vmj estimate`` run by hand).  Options this road does not
know (a radius, ``k = "auto"``, an estimator parameter it does not pass on) go through
:func:`~vmj.estimation.batch.run` with the shared neighbours, as before.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.data import io
from vmj.estimation.options import EstimateOptions
from vmj.study import work
from vmj.study.build import EstimateSpec

__all__ = ["Neighbourhoods", "direct", "estimate_columns", "neighbourhoods"]

#: the estimator parameters this road knows: the neighbourhood and what ``predict`` passes
#: to the kernels (any other makes a cell go through ``batch.run``)
_NEIGHBOURHOOD = {"method", "k", "radius"}
_KERNEL = {"tol", "max_iter", "init", "scale", "backend", "weighting", "seed"}


@dataclass(frozen=True)
class Neighbourhoods:
    """The widest neighbour search of a pair; ``dq`` its ``q_c - q_k`` (None off this road).

    ``q`` is the memory's joints it was made from: a cell whose memory's joints differ
    (not one bit may) searches its own neighbours.
    """

    idx: IntArray  # (B, K) memory rows
    valid: BoolArray  # (B, K)
    dq: Array | None = None  # (B, K, N)
    q: Array | None = None  # (P, N)


def direct(opts: EstimateOptions) -> bool:
    """Whether cells with these options take this road (a list of K, known parameters)."""
    if opts.k_auto or opts.radius is not None or not opts.ks or not opts.methods:
        return False
    keys = set(opts.estimator_params(opts.methods[0], opts.ks[0]))
    return keys == _NEIGHBOURHOOD | _KERNEL


def _float(a: Array) -> Array:
    return np.asarray(a, dtype=np.float64)


def neighbourhoods(
    opts: EstimateOptions, mem: io.Table, qry: io.Table, found: tuple[IntArray, BoolArray]
) -> Neighbourhoods:
    """``found`` (:func:`vmj.study.work.search`) with the pair's ``dQ`` when :func:`direct`."""
    idx, valid = found
    if not direct(opts) or idx.shape[1] != max(opts.ks):
        return Neighbourhoods(idx, valid)
    mem_q = _float(mem.q)
    dq = _float(qry.q)[:, None, :] - mem_q[np.where(valid, idx, 0)]
    return Neighbourhoods(idx, valid, dq, mem_q)


def _fits_of(
    opts: EstimateOptions, method: str, dq: Array, ds: Array, valid: BoolArray, backend: str
) -> list[Any]:
    """The fits of one (estimator, K), a ``predict`` call per chunk as ``batch.run`` makes."""
    from vmj.estimation.batch import CHUNK
    from vmj.estimation.estimator import LocalJacobianEstimator

    est = LocalJacobianEstimator(
        **opts.estimator_params(method, dq.shape[1]) | {"backend": backend}
    )
    fits = []
    for lo in range(0, dq.shape[0], CHUNK):
        sl = slice(lo, min(lo + CHUNK, dq.shape[0]))
        fits.append(est.fit_stacks(dq[sl], ds[sl], valid[sl]))
    return fits


def _columns(
    spec: EstimateSpec,
    arrays: tuple[Array, Array, Array, Array, Array | None],
    provenances: Sequence[Any],
    nbh: Neighbourhoods,
) -> list[dict[str, np.ndarray]]:
    """The result columns of ``vmj estimate``, block by block (estimator, K, chunk)."""
    from vmj.estimation.batch import CHUNK, Results, check_options, memory_corruption
    from vmj.estimation.metrics import frobenius_error, rel_error, worst_direction_error
    from vmj.estimation.params import resolve_backend

    opts = spec.options
    assert nbh.dq is not None
    mem_q, mem_s, _, s_c, J_ref = arrays
    check_options(opts, mem_q.shape[1], mem_q.shape[0])
    B, width = nbh.idx.shape
    backend = opts.backend if opts.init == "ransac" else resolve_backend(opts.backend, B * width)
    ds_all = _float(s_c)[:, None, :] - _float(mem_s)[np.where(nbh.valid, nbh.idx, 0)]
    corruptions = [memory_corruption(p) for p in provenances]
    stacks = {  # every K's first columns, once for all estimators
        k: (np.ascontiguousarray(nbh.dq[:, :k]), np.ascontiguousarray(ds_all[:, :k]),
            nbh.valid[:, :k], np.where(nbh.valid[:, :k], nbh.idx[:, :k], -1))
        for k in opts.ks
    }  # fmt: skip
    blocks: list[list[dict[str, np.ndarray]]] = [[] for _ in corruptions]
    for method in opts.methods:
        for k in opts.ks:
            dq, ds, valid, used = stacks[k]
            for i, fit in enumerate(_fits_of(opts, method, dq, ds, valid, backend)):
                lo = i * CHUNK
                n = len(fit.J)
                fit.neighbours = used[lo : lo + n]
                res = Results([method] * n, np.full(n, k, dtype=np.int64),
                              np.arange(lo, lo + n, dtype=np.int64), fit, None)  # fmt: skip
                if J_ref is not None:
                    ref = J_ref[lo : lo + n]
                    res.error = frobenius_error(fit.J, ref)
                    res.rel_error = rel_error(fit.J, ref)
                    res.worst_error = worst_direction_error(fit.J, ref)
                for out, corruption in zip(blocks, corruptions, strict=True):
                    out.append(res.columns(spec.save_jacobians, corruption))
    return [{key: np.concatenate([b[key] for b in out]) for key in out[0]} for out in blocks]


def _shapes_match(
    arrays: tuple[Array, Array, Array, Array, Array | None], nbh: Neighbourhoods
) -> bool:
    """Whether the arrays have the shapes of the neighbourhoods (else batch.run says why)."""
    mem_q, mem_s, q_c, s_c, J_ref = arrays
    B, N, M = nbh.idx.shape[0], mem_q.shape[1], mem_s.shape[1]
    return (
        q_c.shape == (B, N) and s_c.shape == (B, M) and (J_ref is None or J_ref.shape == (B, M, N))
    )


def estimate_columns(
    spec: EstimateSpec,
    mem: io.Table,
    qry: io.Table,
    nbh: Neighbourhoods,
    provenances: Sequence[Any] | None = None,
) -> tuple[list[dict[str, np.ndarray]], float, dict[str, Any]]:
    """:func:`vmj.study.work.estimate_columns` of a cell from its pair's neighbourhoods."""
    t0 = time.perf_counter()
    arrays = work.checked_arrays(mem, qry)
    if nbh.q is not None and not np.array_equal(_float(arrays[0]), nbh.q):
        cols, _, step = work.estimate_columns(spec, mem, qry, None, provenances)  # own search
    elif nbh.dq is None or not _shapes_match(arrays, nbh):  # batch.run: its checks and messages
        cols, _, step = work.estimate_columns(spec, mem, qry, (nbh.idx, nbh.valid), provenances)
    else:
        given = [mem.provenance] if provenances is None else provenances
        cols, step = _columns(spec, arrays, given, nbh), {}
    return cols, time.perf_counter() - t0, step

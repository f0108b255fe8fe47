"""The online sources offline: a filter run along the rows of a memory in time order.

``vmj estimate --online TRAJECTORY --estimator kf,...``: the rows of a trajectory (a
servo log, an imported bag: pairs in the order they were seen) are the motions an
online source learns from.  Each source starts, as in the loop, from a J measured on
the first ``2N`` motions (the least-squares J of the first ``2N`` differences, the
offline twin of the ``2N`` probing motions), then takes one step a row; the J it holds
after row ``t`` is its estimate at row ``t``.  Rows ``2N + 1 ...`` are the queries: where
the trajectory has reference Jacobians (``J_i_j`` columns) they are scored as ``vmj
estimate`` scores a memory estimator, in the same results file.

Pure: arrays in, :class:`~vmj.estimation.batch_results.Results` out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from vmj._types import Array
from vmj.errors import VmjError
from vmj.estimation.batch_results import Results
from vmj.estimation.metrics import frobenius_error, rel_error, worst_direction_error
from vmj.estimation.result import Fit, Status
from vmj.params import check
from vmj.servo.options import SERVO_CONSTRAINTS, ServoOptions
from vmj.servo.registry import SOURCES
from vmj.servo.sources import online_source

__all__ = ["ONLINE_KINDS", "initial_jacobian", "run_online"]

#: the registry kinds that run offline (a memory estimator is ``vmj estimate``'s own)
ONLINE_KINDS = ("online", "plugin")


def initial_jacobian(Q: Array, S: Array) -> Array:
    """The least-squares J ``(M, N)`` of the first ``2N`` differences of ``Q``, ``S``."""
    N = Q.shape[1]
    dQ, dS = np.diff(Q[: 2 * N + 1], axis=0), np.diff(S[: 2 * N + 1], axis=0)
    sol, _, rank, _ = np.linalg.lstsq(dQ, dS, rcond=None)
    if rank < N:
        raise VmjError(
            f"the first {2 * N} motions of the trajectory span {rank} of {N} joint "
            "directions: no initial J"
        )
    return np.asarray(sol.T, dtype=np.float64)


def _track(name: str, opts: ServoOptions, Q: Array, S: Array, J0: Array) -> tuple[Array, Array]:
    """The J ``(P - 2N - 1, M, N)`` source ``name`` holds after each row ``2N + 1 ...``,
    and its fixed-point passes a row (-1: it does not iterate)."""
    free = np.full(Q.shape[1], np.inf)
    src = online_source(replace(opts, estimator=name), -free, free)
    src.start_from(J0)
    first = 2 * Q.shape[1]
    src.step(Q[first], S[first], S[first])
    n = Q.shape[0] - first - 1
    out, passes = np.empty((n, *J0.shape)), np.full(n, -1, dtype=np.int64)
    for i, t in enumerate(range(first + 1, Q.shape[0])):
        est = src.step(Q[t], S[t], S[t])
        out[i], passes[i] = est.J, est.iterations
    return out, passes


def run_online(
    names: Sequence[str],
    Q: Array,
    S: Array,
    J_ref: Array | None = None,
    opts: ServoOptions | None = None,
) -> Results:
    """Every online source of ``names`` along the rows ``Q (P, N)``, ``S (P, M)`` (its
    parameters from ``opts``, default :class:`ServoOptions`), scored against ``J_ref``
    ``(P, M, N)`` when given."""
    opts = ServoOptions() if opts is None else opts
    for name in names:
        check("estimator", name, SERVO_CONSTRAINTS["estimator"])
        if SOURCES[name].kind not in ONLINE_KINDS:
            online = [e.name for e in SOURCES.values() if e.kind in ONLINE_KINDS]
            raise VmjError(f"--online runs the online sources ({', '.join(online)}), not {name!r}")
    P, N = Q.shape
    if P < 2 * N + 2:
        raise VmjError(f"a trajectory of {P} rows is too short: it needs {2 * N + 2} for N={N}")
    J0 = initial_jacobian(Q, S)
    tracks = [_track(n, opts, Q, S, J0) for n in names]
    J = np.concatenate([t[0] for t in tracks])
    B, rows = J.shape[0], np.arange(2 * N + 1, P, dtype=np.int64)
    fit = Fit(
        J=J,
        iterations=np.concatenate([t[1] for t in tracks]),
        converged=np.ones(B, dtype=bool),
        status=np.full(B, int(Status.OK), dtype=np.int8),
        sigma=np.full(B, np.nan),
        n_inliers=np.full(B, -1, dtype=np.int64),
        cond=np.full(B, np.nan),
        weights=np.zeros((B, 0)),
        flags=np.zeros(B, dtype=np.int64),
        rank=np.full(B, N, dtype=np.int64),
    )
    res = Results(
        method=[n for n in names for _ in rows],
        k=np.zeros(B, dtype=np.int64),  # no neighbours
        query=np.tile(rows, len(names)),
        fit=fit,
        error=None,
    )
    if J_ref is not None:
        ref = np.tile(J_ref[rows], (len(names), 1, 1))
        res.error = frobenius_error(J, ref)
        res.rel_error, res.worst_error = rel_error(J, ref), worst_direction_error(J, ref)
    return res

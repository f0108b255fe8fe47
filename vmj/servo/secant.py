"""Memory-less Jacobian updates: Broyden's rank-one secant update and RLS.

Pure functions on arrays.  Both use the last motion ``dq = q_t - q_{t-1}`` ``(N,)``
and the feature change it caused ``ds = s_t - s_{t-1}`` ``(M,)``:

- Broyden (Jagersand et al. 1997; Hosoda and Asada 1994)::

      J <- J + alpha (ds - J dq) dq^T / (dq^T dq),   0 < alpha <= 1

  With ``alpha = 1`` the new ``J`` satisfies the secant condition ``J dq = ds``
  exactly and is unchanged in directions orthogonal to ``dq``.

- Recursive least squares with forgetting factor ``rho`` (Hosoda and Asada style)::

      g = P dq / (rho + dq^T P dq)
      J <- J + (ds - J dq) g^T
      P <- (P - g dq^T P) / rho

  ``P`` ``(N, N)`` is the (scaled) inverse information matrix of the motions; with
  ``rho = 1`` the update is exact recursive least squares of ``ds = J dq``.

A motion with ``||dq|| <= min_step`` carries no information: both return their
inputs unchanged (the arm did not move; the quotient would be 0/0).
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array
from vmj.params import Interval, Table, check

__all__ = ["MIN_STEP", "SECANT_CONSTRAINTS", "broyden_update", "rls_update"]

#: motions at or below this norm (rad) are skipped
MIN_STEP = 1e-9

#: the rules of the secant updates' parameters: Broyden's step and RLS' forgetting factor
SECANT_CONSTRAINTS: Table = {
    "alpha": [Interval(float, 0, 1, closed="right")],
    "rho": [Interval(float, 0, 1, closed="right")],
}


def broyden_update(
    J: Array, dq: Array, ds: Array, alpha: float = 1.0, min_step: float = MIN_STEP
) -> Array:
    """One Broyden rank-one secant update of ``J`` ``(M, N)``; returns a new array."""
    check("alpha", alpha, SECANT_CONSTRAINTS["alpha"])
    J = np.asarray(J, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    ds = np.asarray(ds, dtype=np.float64)
    nq = float(dq @ dq)
    if not np.sqrt(nq) > min_step or not (np.all(np.isfinite(dq)) and np.all(np.isfinite(ds))):
        return J.copy()
    return J + (alpha / nq) * np.outer(ds - J @ dq, dq)


def rls_update(
    J: Array, P: Array, dq: Array, ds: Array, rho: float = 0.99, min_step: float = MIN_STEP
) -> tuple[Array, Array]:
    """One RLS update of ``(J, P)`` with forgetting factor ``0 < rho <= 1``."""
    check("rho", rho, SECANT_CONSTRAINTS["rho"])
    J = np.asarray(J, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    ds = np.asarray(ds, dtype=np.float64)
    if not np.linalg.norm(dq) > min_step or not (
        np.all(np.isfinite(dq)) and np.all(np.isfinite(ds))
    ):
        return J.copy(), P.copy()
    Pdq = P @ dq
    g = Pdq / (rho + float(dq @ Pdq))
    J_new = J + np.outer(ds - J @ dq, g)
    P_new = (P - np.outer(g, Pdq)) / rho
    # keep P symmetric against round-off drift
    P_new = 0.5 * (P_new + P_new.T)
    return J_new, P_new

"""Robust control: per-marker M-estimator weights on the features (``--control robust``).

Pure functions on arrays (no I/O).  The robust law (Comport et al., ViSP's
``vpRobust``, joined to the paper's robust Jacobian) is

    dq = -gain (W J_hat)^+ W (s - s*)

with ``W`` diagonal, one weight per marker repeated on its ``u`` and ``v`` rows:

- the weight of a marker seen now and in the previous frame comes from its
  *prediction residual* ``r_i = ||s_i(t) - (s_i(t-1) + J_hat_i(t-1) dq(t-1))||`` (px):
  what the marker did against what the last command's Jacobian said it would do;
  ``w_i = weights(r_i / sigma) / weights(0)`` of the M-estimator (1 for a residual of
  0), with the scale ``sigma = max(1.4826 median_i r_i, scale_floor_px)`` (the MAD of
  the markers' residuals, never below the floor: a clean, well-predicted step keeps
  its weights near 1);
- a marker not seen now (lost, occluded) has weight 0; so has a marker seen now but
  not in the previous frame (no prediction to judge it by), except in the first frame
  of a leg, when no marker has a prediction and every seen marker has weight 1;
- a marker whose Jacobian rows could not be estimated (``Fit.rows_ok``) has weight 0.

With every weight 1 the law is eq. (4) exactly (:func:`weighted_rows` multiplies by
1.0, which changes no bit).
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array, BoolArray
from vmj.estimation.norms import Norm

__all__ = ["MAD_SCALE", "marker_weights", "prediction_residuals", "weighted_rows"]

#: the MAD's consistency factor for a Gaussian
MAD_SCALE = 1.4826


def prediction_residuals(s_now: Array, s_prev: Array, J_prev: Array, dq_prev: Array) -> Array:
    """``||s_i(t) - s_i(t-1) - J_hat_i dq||`` per marker ``(L,)`` (px).

    ``s_now``, ``s_prev`` ``(M,)``, ``J_prev`` ``(M, N)``, ``dq_prev`` ``(N,)``.  Rows of a
    non-finite ``J_prev`` give NaN (the caller weighs such markers 0).
    """
    pred = s_prev + J_prev @ dq_prev
    d = (s_now - pred).reshape(-1, 2)
    r: Array = np.sqrt(np.einsum("ij,ij->i", d, d))
    return r


def marker_weights(
    residual: Array | None,
    seen_now: BoolArray,
    seen_prev: BoolArray | None,
    norm: Norm,
    scale_floor_px: float,
) -> Array:
    """The weight of each marker ``(L,)`` in ``[0, 1]`` (see the module docstring).

    ``residual`` ``(L,)`` is :func:`prediction_residuals` (``None`` in a leg's first
    frame, with ``seen_prev``), ``seen_now``/``seen_prev`` ``(L,)`` the markers seen.
    """
    seen_now = np.asarray(seen_now, dtype=bool)
    if residual is None or seen_prev is None:
        return seen_now.astype(np.float64)
    judged = seen_now & np.asarray(seen_prev, dtype=bool) & np.isfinite(residual)
    w = np.zeros(seen_now.shape, dtype=np.float64)
    if not judged.any():
        return w
    r = residual[judged]
    sigma = max(MAD_SCALE * float(np.median(r)), float(scale_floor_px))
    w0 = float(norm.weights(0.0))
    w[judged] = np.clip(norm.weights(r / sigma) / w0, 0.0, 1.0)
    return w


def weighted_rows(J: Array, error: Array, w_marker: Array) -> tuple[Array, Array]:
    """``(W J, W e)`` over the markers of non-zero weight (rows of weight 0 dropped).

    ``J`` ``(M, N)``, ``error`` ``(M,)`` and ``w_marker`` ``(M // 2,)``; every weight 1
    returns values bit-identical to ``J`` and ``error``.
    """
    w = np.repeat(np.asarray(w_marker, dtype=np.float64), 2)
    keep = w > 0
    wk = w[keep]
    return J[keep] * wk[:, None], error[keep] * wk

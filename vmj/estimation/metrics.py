"""Error measures of an estimated Jacobian against a reference: pure functions on stacks.

Every function takes ``J_hat`` and ``J_ref`` of shape ``(B, M, N)`` and returns one value a
query, ``(B,)``; a query whose ``J_hat`` holds a NaN (nothing estimated) gets NaN.

- :func:`frobenius_error`: ``||J_hat - J_ref||_F`` (px/rad), the paper's measure.
- :func:`rel_error`: the same divided by ``||J_ref||_F`` (dimensionless).
- :func:`worst_direction_error`: ``max_i ||(J_hat - J_ref) v_i|| / sigma_i`` over the singular
  triplets ``(sigma_i, v_i)`` of ``J_ref`` (dimensionless): the relative error of the image
  motion along the joint direction where it is worst.  The Frobenius error is dominated by
  the strong directions; this one shows the weak ones (where the servo feels an error).
  Directions whose ``sigma_i`` is zero (at most ``1e-12 sigma_max``) are left out; a zero
  ``J_ref`` gives NaN.
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array

__all__ = ["SIGMA_REL_TINY", "frobenius_error", "rel_error", "worst_direction_error"]

#: a singular value at or below this fraction of the largest counts as zero
SIGMA_REL_TINY = 1e-12


def _stacks(J_hat: Array, J_ref: Array) -> tuple[Array, Array]:
    a = np.asarray(J_hat, dtype=np.float64)
    b = np.asarray(J_ref, dtype=np.float64)
    if a.ndim != 3 or a.shape != b.shape:
        raise ValueError(f"J_hat and J_ref must be (B, M, N) stacks alike: {a.shape}, {b.shape}")
    return a, b


def frobenius_error(J_hat: Array, J_ref: Array) -> Array:
    """``||J_hat - J_ref||_F`` per query, ``(B,)``."""
    a, b = _stacks(J_hat, J_ref)
    out: Array = np.linalg.norm(a - b, axis=(1, 2))
    return out


def rel_error(J_hat: Array, J_ref: Array) -> Array:
    """``||J_hat - J_ref||_F / ||J_ref||_F`` per query (NaN where ``J_ref`` is 0)."""
    a, b = _stacks(J_hat, J_ref)
    ref = np.linalg.norm(b, axis=(1, 2))
    err = np.linalg.norm(a - b, axis=(1, 2))
    safe = np.where(ref > 0, ref, 1.0)
    out: Array = np.where(ref > 0, err / safe, np.nan)
    return out


def worst_direction_error(J_hat: Array, J_ref: Array) -> Array:
    """``max_i ||(J_hat - J_ref) v_i|| / sigma_i`` over ``J_ref``'s singular triplets, ``(B,)``."""
    a, b = _stacks(J_hat, J_ref)
    if a.shape[0] == 0:
        return np.zeros(0)
    _, sig, vt = np.linalg.svd(b, full_matrices=False)  # sig (B, r), vt (B, r, N)
    moved = np.linalg.norm(np.einsum("bmn,brn->brm", a - b, vt), axis=2)  # (B, r)
    keep = sig > SIGMA_REL_TINY * sig[:, :1]
    ratio = np.where(keep, moved / np.where(keep, sig, 1.0), -np.inf)
    worst = ratio.max(axis=1)
    nan = ~keep.any(axis=1) | ~np.isfinite(a).all(axis=(1, 2))
    out: Array = np.where(nan, np.nan, worst)
    return out

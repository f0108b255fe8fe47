"""The eq. (7) scale: ``sigma = 1.4826 med_k |x_k - med_j x_j|`` over valid entries.

One numpy implementation, used by the starts (:mod:`vmj.estimation.starts`), the
residual-scale rule of the loop (:mod:`vmj.estimation._loop`), the ransac start and LLS;
the compiled kernel's ``mad`` (:mod:`vmj.estimation._kernel_solve`) reproduces it statement
for statement.  The medians are sort-based so that the kernel can reproduce them exactly.
"""

from __future__ import annotations

import numpy as np

from vmj._types import Array, BoolArray
from vmj.estimation.result import MAD_CONSTANT, MEANAD_CONSTANT, SCALE_REL_TINY

__all__ = ["SCALES", "mad_scale", "masked_median"]

#: IRLS scale: eq. (7) fixed from the start, or re-estimated from the residuals every
#: iteration (the compiled kernel knows them by their index here)
SCALES: tuple[str, ...] = ("fixed", "residual")


def masked_median(x: Array, valid: BoolArray) -> Array:
    """Row medians of ``x`` ``(B, K)`` over ``valid`` entries (NaN for an empty row)."""
    n = valid.sum(axis=1)
    if x.shape[1] == 0:  # no neighbour at all (an empty radius ball)
        return np.full(x.shape[0], np.nan)
    xs = np.sort(np.where(valid, x, np.inf), axis=1)
    lo = np.maximum((n - 1) // 2, 0)[:, None]
    hi = np.minimum(n // 2, x.shape[1] - 1)[:, None]
    med = 0.5 * (np.take_along_axis(xs, lo, 1)[:, 0] + np.take_along_axis(xs, hi, 1)[:, 0])
    return np.where(n > 0, med, np.nan)


def mad_scale(x: Array, valid: BoolArray) -> tuple[Array, Array, BoolArray]:
    """Eq. (7) per row with the ZERO_SCALE fallback: ``(sigma, med, zero)``.

    ``sigma = 1.4826 med |x - med x|`` over valid entries.  Where that is 0 (at most
    ``1e-12`` of the largest valid ``|x|``), ``zero`` is True and ``sigma`` falls back
    to ``1.2533 mean |x - med x|`` (the mean absolute deviation, consistent for the
    normal), and to ``1.0`` if that is also 0 (all ``x`` equal: no scale information).
    """
    n = valid.sum(axis=1)
    med = masked_median(x, valid)
    dev = np.where(valid, np.abs(x - med[:, None]), 0.0)
    sigma = MAD_CONSTANT * masked_median(dev, valid)
    xmax = np.where(valid, np.abs(x), 0.0).max(axis=1, initial=0.0)
    floor = SCALE_REL_TINY * xmax
    zero = (n > 0) & ~(sigma > floor)
    if np.any(zero):
        meanad = MEANAD_CONSTANT * dev.sum(axis=1) / np.maximum(n, 1)
        fallback = np.where(meanad > floor, meanad, 1.0)
        sigma = np.where(zero, fallback, sigma)
    return sigma, med, zero

"""The starts of IRLS in one registry: initial weights and scale for every block.

A start is a function ``(problem, config) -> Start`` in numpy; it feeds the same loop on
either backend (the compiled backend runs the compiled twin of a start that has one, the
same numbers, and otherwise takes the numpy start's weights). The paper's (eq. 7 scale on
``x_k = ||ds_k||``, eq. 8 binary weights, computed on each block's ``ds``):

- ``centred`` (default): ``|x_k - med x| <= 2.5 sigma``;
- ``literal``: ``x_k <= 2.5 sigma``, the paper's text read literally;
- ``ones``: every valid neighbour;
- ``ransac``: the high-breakdown start from random minimal subsets
  (:mod:`vmj.estimation._ransac`), not in the paper;

and the warm start, taken whenever a ``J0`` is given: the norm's weights of ``J0``'s
residuals (scale from those residuals under ``scale="residual"``), ``J0`` also being the
previous J of the first stopping test.  Every start falls back to all-ones weights where
it keeps fewer than N neighbours (``INIT_DEGENERATE``).  A new start is one function
here and one entry in :data:`STARTS`; its compiled twin, if it has one, is a branch of
``_start`` in :mod:`vmj.estimation._kernel` (without one the compiled backend iterates from
the numpy start's weights, as for ransac).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.estimation import _ransac
from vmj.estimation.config import IrlsConfig, LoopOut, Problem, Start
from vmj.estimation.layouts import wls
from vmj.estimation.models import EXACT_FIT_REL
from vmj.estimation.result import (
    F_INIT_DEGENERATE,
    F_ZERO_SCALE,
    INIT_CUTOFF,
    MAD_CONSTANT,
)
from vmj.estimation.scale import mad_scale, masked_median

__all__ = ["STARTS", "WARM", "StartRule", "consensus_refit", "rule_of", "start_of"]

StartFn = Callable[[Problem, IrlsConfig], Start]


def _shape(p: Problem, cfg: IrlsConfig) -> tuple[int, int, int, int, int]:
    B, K, N = p.dQ.shape
    M = p.dS.shape[2]
    d = cfg.block_width(M)
    return B, K, N, M // d, d


def _blocks(p: Problem, cfg: IrlsConfig) -> tuple[Array, BoolArray]:
    """``x`` ``(B*L, K)``: the block norms of ``ds``; ``v``: the validity of each block."""
    B, K, _, L, d = _shape(p, cfg)
    x = cfg.layout.norms(p.dS, L, d).reshape(B * L, K)
    return x, np.repeat(p.valid, L, axis=0)


def _finish(
    p: Problem, cfg: IrlsConfig, w: Array, v: BoolArray, sigma: Array, flags: IntArray
) -> Start:
    """The all-ones fallback where fewer than N neighbours are kept; shapes per block."""
    B, K, N, L, _ = _shape(p, cfg)
    kept = (v & (w > 0)).sum(axis=1)
    degenerate = kept < N
    if np.any(degenerate):
        w = np.where(degenerate[:, None], v.astype(np.float64), w)
        flags[degenerate] |= F_INIT_DEGENERATE
    return Start(w.reshape(B, L, K), sigma.reshape(B, L), flags.reshape(B, L), p.J0)


def _paper(cut: Callable[[Array, Array, Array], BoolArray]) -> StartFn:
    """An eq. (7)/(8) start with the binary rule ``cut(x, med, sigma)``."""

    def start(p: Problem, cfg: IrlsConfig) -> Start:
        x, v = _blocks(p, cfg)
        sigma, med, zero = mad_scale(x, v)
        flags = np.where(zero, F_ZERO_SCALE, 0).astype(np.int64)
        w = (v & cut(x, med[:, None], sigma[:, None])).astype(np.float64)
        return _finish(p, cfg, w, v, sigma, flags)

    return start


def warm(p: Problem, cfg: IrlsConfig) -> Start:
    """The norm's weights of ``J0``'s residuals (see the module docstring)."""
    assert p.J0 is not None
    _B, _K, _, L, d = _shape(p, cfg)
    x, v = _blocks(p, cfg)
    sigma, _, zero = mad_scale(x, v)
    flags = np.where(zero, F_ZERO_SCALE, 0).astype(np.int64)
    e = _residual_norms(p, L, d)
    if cfg.scale == "residual":
        sig_e, _, zero_e = mad_scale(e, v)
        sigma = np.where(zero_e, sigma, sig_e)
    w = np.where(v, cfg.norm.weights(e / sigma[:, None]), 0.0)
    return _finish(p, cfg, w, v, sigma, flags)


def _residual_norms(p: Problem, L: int, d: int) -> Array:
    """``(B*L, K)`` norms ``||ds_kl - J0_l dq_k||`` of every block, each block's product
    formed on its own ``d`` columns (as the loop's first solve would see them)."""
    assert p.J0 is not None
    B, K, N = p.dQ.shape
    if L == 1:
        bQ, bS, bJ = p.dQ, p.dS, p.J0
    else:
        bQ = np.repeat(p.dQ, L, axis=0)
        bS = np.swapaxes(p.dS.reshape(B, K, L, d), 1, 2).reshape(B * L, K, d)
        bJ = p.J0.reshape(B * L, d, N)
    E = bS - bQ @ np.swapaxes(bJ, 1, 2)
    e: Array = np.sqrt(np.einsum("bkm,bkm->bk", E, E))
    return e


def ransac(p: Problem, cfg: IrlsConfig) -> Start:
    """The high-breakdown start of :mod:`vmj.estimation._ransac`, block by block."""
    B, K, _N, L, d = _shape(p, cfg)
    dQ = p.dQ  # a richer model's subsets are minimal for its affine part
    if cfg.joints:
        dQ = np.ascontiguousarray(dQ[:, :, : cfg.model.ransac_width(cfg.joints)])
    w0, sigma, flags = _ransac.start(dQ, p.dS, p.valid, p.skip, d, cfg.seed, cfg.rcond)
    return Start(w0.reshape(B, L, K), sigma.reshape(B, L), flags.reshape(B, L), None)


@dataclass(frozen=True)
class StartRule:
    """A start: its numpy function and the code of its compiled twin in the kernel's
    ``_start`` (``-1``: none; the compiled backend then takes the numpy start's weights)."""

    fn: StartFn
    kernel_code: int = -1


#: the starts by ``init`` name (``INITS`` and the CLI choices follow from the keys)
STARTS: dict[str, StartRule] = {
    "centred": StartRule(_paper(lambda x, med, sigma: np.abs(x - med) <= INIT_CUTOFF * sigma), 0),
    "literal": StartRule(_paper(lambda x, med, sigma: x <= INIT_CUTOFF * sigma), 1),
    "ones": StartRule(_paper(lambda x, med, sigma: np.ones(x.shape, dtype=bool)), 2),
    "ransac": StartRule(ransac),
}
#: the start taken whenever a warm ``J0`` is given
WARM = StartRule(warm, 3)


def rule_of(p: Problem, cfg: IrlsConfig) -> StartRule:
    """The start rule of ``p`` under ``cfg``: the warm start if ``p`` has a ``J0``."""
    return WARM if p.J0 is not None else STARTS[cfg.start]


def start_of(p: Problem, cfg: IrlsConfig) -> Start:
    """The numpy start of ``p`` under ``cfg`` (:func:`rule_of`); inside a richer model's
    core, with the model's start scale (:func:`model_scale`)."""
    st = rule_of(p, cfg).fn(p, cfg)
    return model_scale(p, cfg, st) if cfg.joints else st


def _block_stacks(p: Problem, L: int, d: int) -> tuple[Array, Array]:
    """``(B*L, K, p)`` designs and ``(B*L, K, d)`` feature differences of every block."""
    B, K, _ = p.dQ.shape
    if L == 1:
        return p.dQ, p.dS
    bS = np.swapaxes(p.dS.reshape(B, K, L, d), 1, 2).reshape(B * L, K, d)
    return np.repeat(p.dQ, L, axis=0), bS


def consensus_refit(p: Problem, cfg: IrlsConfig, out: LoopOut) -> LoopOut:
    """The ransac start's last step, after IRLS: each block refitted by least squares on
    its consensus set, the valid neighbours within the eq. (8) cut of the IRLS fit's
    residuals, ``e_k <= 2.5 sigma`` (as a RANSAC's final refit: the tight ransac scale
    weights the inliers unevenly, the refit weighs them alike).  Blocks with fewer than
    ``N`` such neighbours, or skipped, keep their IRLS fit."""
    B, K, N, L, d = _shape(p, cfg)
    if K == 0:  # no neighbour at all: nothing to refit
        return out
    v = np.repeat(p.valid, L, axis=0)
    bQ, bS = _block_stacks(p, L, d)
    J = out.J.reshape(B * L, d, N)
    E = bS - bQ @ np.swapaxes(J, 1, 2)
    e = np.sqrt(np.einsum("bkm,bkm->bk", E, E))
    # the cut's scale: the tighter of the IRLS scale and the ransac start's order statistic
    # (1.4826 e_(h), h = ceil(COVERAGE n)) of the IRLS fit's own residuals; the start's
    # scale, from its best minimal subset, can be wide under many outliers, and a wide cut
    # lets outliers into the least-squares refit
    n = v.sum(axis=1)
    h = np.clip(np.ceil(_ransac.COVERAGE * n).astype(np.int64), N + 1, K)
    s_fit = MAD_CONSTANT * _ransac._order_stat(np.where(v, e, np.inf), h)
    s_cut = np.fmin(out.sigma.reshape(B * L), s_fit)
    w = (v & (e <= INIT_CUTOFF * s_cut[:, None])).astype(np.float64)
    ok = ~np.repeat(p.skip, L) & (w.sum(axis=1) >= N) & np.isfinite(J).all(axis=(1, 2))
    if not ok.any():
        return out
    J1, rank, cond = wls(bQ[ok], bS[ok], w[ok], cfg.rcond)
    J = J.copy()
    J[ok] = J1
    weights = out.weights.reshape(B * L, K).copy()
    weights[ok] = w[ok]
    ranks, conds = out.rank.reshape(-1).copy(), out.cond.reshape(-1).copy()
    ranks[ok], conds[ok] = rank, cond
    its = out.iterations.reshape(-1) + ok
    return out._replace(
        J=J.reshape(B, L * d, N),
        weights=weights.reshape(B, L, K),
        rank=ranks.reshape(B, L),
        cond=conds.reshape(B, L),
        iterations=its.reshape(B, L),
    )


def _residual_scale(
    p: Problem, cfg: IrlsConfig, w: Array, v: BoolArray, L: int, d: int
) -> tuple[Array, Array]:
    """``(e, s)``: the residual norms ``(B*L, K)`` of the start fit (``J0``, or the weighted
    fit of the design on ``w``) and their scale by the model's rule."""
    bQ, bS = _block_stacks(p, L, d)
    B, _, P = p.dQ.shape
    J = p.J0.reshape(B * L, d, P) if p.J0 is not None else wls(bQ, bS, w, cfg.rcond)[0]
    E = bS - bQ @ np.swapaxes(J, 1, 2)
    e: Array = np.sqrt(np.einsum("bkm,bkm->bk", E, E))
    if cfg.model.scale == "mad":
        return e, mad_scale(e, v)[0]
    return e, cfg.model.scale_factor * MAD_CONSTANT * masked_median(e, v)


def model_scale(p: Problem, cfg: IrlsConfig, st: Start) -> Start:
    """A richer model's start: at least ``p`` (its unknowns) neighbours kept, else all
    (``INIT_DEGENERATE``); with the model's ``scale="residual"`` rule, ``sigma`` is
    ``1.4826 med_k e_k`` of the residual norms of one weighted fit of the design on the
    start's weights (of ``J0`` itself for the warm start, whose weights follow), or
    ``"mad"``: eq. (7) on those ``e_k``.  A zero such scale (an exact fit: at most
    ``EXACT_FIT_REL`` of the largest ``||ds_k||``, rounding) keeps the start's scale
    (``ZERO_SCALE``).  Skipped queries keep their start."""
    B, K, P, L, d = _shape(p, cfg)
    v = np.repeat(p.valid, L, axis=0)
    run = ~np.repeat(p.skip, L)
    w = st.w0.reshape(B * L, K).copy()
    sigma = st.sigma.reshape(B * L).copy()
    flags = st.flags.reshape(B * L).copy()
    degenerate = run & ((v & (w > 0)).sum(axis=1) < P)
    w[degenerate] = v[degenerate]
    flags[degenerate] |= F_INIT_DEGENERATE
    if cfg.model.scale != "paper":
        e, s = _residual_scale(p, cfg, w, v, L, d)
        bS = _block_stacks(p, L, d)[1]
        xmax = np.where(v, np.sqrt(np.einsum("bkm,bkm->bk", bS, bS)), 0.0).max(axis=1, initial=0.0)
        ok = run & (s > EXACT_FIT_REL * xmax)
        sigma = np.where(ok, s, sigma)
        flags[run & ~ok] |= F_ZERO_SCALE
        if p.J0 is not None:
            w = np.where(v & run[:, None], cfg.norm.weights(e / sigma[:, None]), w)
    return Start(w.reshape(B, L, K), sigma.reshape(B, L), flags.reshape(B, L), st.J_prev)

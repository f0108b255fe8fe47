"""``k="auto"``: the number of neighbours K chosen from the memory by cross-validation.

The paper leaves K open ("model selection algorithms such as cross-validation can be used
to find the optimal K", end of Sec. IV-B).  :func:`select_k` picks one K per memory and
estimator from :data:`CANDIDATES` (those the memory can serve):

1. ``VALIDATION`` memory pairs are drawn without replacement (a generator seeded with
   ``seed``: the choice is deterministic).
2. For each validation pair ``v``, its ``HELD_OUT`` nearest other pairs are held out; the
   Jacobian at ``(q_v, s_v)`` is estimated, with the estimator's own settings, from the
   next K nearest pairs (``v`` and the held-out pairs excluded) for every candidate K.
3. The estimate predicts the differences *between* the held-out pairs:
   ``r = (s_a - s_b) - J_v (q_a - q_b)`` for every pair ``a < b`` of them.  The query's own
   features are not in the target, so their noise cannot favour the K whose fit absorbed
   it.  A held-out pair being an outlier is absorbed by a robust loss: the median of
   ``||r||`` over the pairs of one validation point.
4. The loss of K is the mean of that median over the validation points; the smallest loss
   wins (ties: the smaller K).

Cost: ``VALIDATION`` fits per candidate, i.e. about ``sum(CANDIDATES) * VALIDATION``
neighbour-rows of IRLS (155,000 for the full set), against ``B * K`` for a fixed-K run
(200,000 for 1000 queries at K = 200), plus one neighbour search of the validation points.

Pure: arrays in, a :class:`KChoice` out, randomness only from ``seed``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vmj._types import Array, IntArray
from vmj.errors import VmjError
from vmj.estimation.estimator import LocalJacobianEstimator
from vmj.estimation.models import AUTO, MODELS

__all__ = [
    "AUTO_MODELS",
    "CANDIDATES",
    "HELD_OUT",
    "RICH_CANDIDATES",
    "VALIDATION",
    "KChoice",
    "candidates",
    "check_auto",
    "check_model_auto",
    "select_k",
]

#: the K tried (the linear model)
CANDIDATES: tuple[int, ...] = (25, 50, 100, 200, 400)
#: the K tried for a model richer than linear: its curvature terms let K grow
RICH_CANDIDATES: tuple[int, ...] = (*CANDIDATES, 800)
#: the models ``model="auto"`` chooses among (cubic is left out: see docs/estimation.md)
AUTO_MODELS: tuple[str, ...] = ("linear", "affine", "quadratic")
#: validation pairs drawn from the memory
VALIDATION = 200
#: nearest pairs held out around each validation pair (their pairwise differences are scored)
HELD_OUT = 8


@dataclass(frozen=True)
class KChoice:
    """The chosen ``k`` and the cross-validation loss of every candidate (px); with
    ``model="auto"`` also the chosen ``model`` and the losses of every (model, K), keyed
    ``"model:K"``."""

    k: int
    losses: dict[int, float] = field(default_factory=dict)
    model: str | None = None
    model_losses: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"k": self.k, "losses": {str(k): v for k, v in self.losses.items()}}
        if self.model is not None:
            out |= {"model": self.model, "model_losses": dict(self.model_losses)}
        return out


def candidates(n_joints: int, n_rows: int, model: str = "linear") -> tuple[int, ...]:
    """The candidates a memory of ``n_rows`` pairs serves for ``model``: at least its
    unknowns (``n_joints`` for linear), room held out; richer models also try 800."""
    room = n_rows - HELD_OUT - 1
    grid = CANDIDATES if model == "linear" else RICH_CANDIDATES
    p = MODELS[model].n_unknowns(n_joints)
    return tuple(k for k in grid if p <= k <= room)


def check_auto(n_joints: int, n_rows: int) -> None:
    """Raise :class:`VmjError` when a memory of ``n_rows`` pairs serves no candidate."""
    if not candidates(n_joints, n_rows):
        raise VmjError(
            f"k=auto needs a memory of at least {max(n_joints, CANDIDATES[0]) + HELD_OUT + 1} "
            f"pairs and at most {CANDIDATES[-1]} joints; this one has P={n_rows}, N={n_joints}"
        )


def check_model_auto(radius: float | None) -> None:
    """``model="auto"`` chooses the model with K, so not with a radius (the size of a ball
    is not known up front).  With K given, :func:`select_k` chooses among the models whose
    unknowns K covers (linear's ``N`` is :func:`vmj.estimation.params.check_k`'s rule)."""
    if radius is not None:
        raise VmjError(
            "model=auto chooses the model with k (k=auto or a number of neighbours), not with "
            f"a radius: give the model ({', '.join(AUTO_MODELS)}) with the radius"
        )


def _exclude_self(idx: IntArray, v: IntArray) -> IntArray:
    """Drop ``v`` from each row of ``idx`` (or, if absent, the farthest): one column fewer."""
    is_self = idx == v[:, None]
    drop = np.where(is_self.any(axis=1), is_self.argmax(axis=1), idx.shape[1] - 1)
    keep = np.ones(idx.shape, dtype=bool)
    keep[np.arange(idx.shape[0]), drop] = False
    out: IntArray = idx[keep].reshape(idx.shape[0], idx.shape[1] - 1)
    return out


def _fitting(ks: tuple[int, ...], n_joints: int, model: str) -> tuple[int, ...]:
    """The K of ``ks`` that determine ``model`` (at least its unknowns)."""
    p = MODELS[model].n_unknowns(n_joints)
    return tuple(k for k in ks if p <= k)


def select_k(
    params: dict[str, Any],
    mem_q: Array,
    mem_s: Array,
    *,
    seed: int = 0,
    ks: tuple[int, ...] | None = None,
) -> KChoice:
    """The K of :data:`CANDIDATES` with the lowest held-out loss for the estimator ``params``.

    ``params`` are :class:`LocalJacobianEstimator` parameters (``k`` and ``radius`` are
    replaced).  With ``params["model"] == "auto"`` the model is chosen with K, among
    :data:`AUTO_MODELS` (each with its :func:`candidates`); ``ks`` fixes the K tried
    instead (the model alone is chosen).  Raises :class:`VmjError` when the memory is
    too small for any candidate (or, with ``ks``, for the largest K and the held-out
    pairs).
    """
    P, N = mem_q.shape
    check_auto(N, P)
    auto = params.get("model", "linear") == AUTO
    models = AUTO_MODELS if auto else (str(params.get("model", "linear")),)
    grid = {m: _fitting(ks, N, m) if ks is not None else candidates(N, P, m) for m in models}
    grid = {m: g for m, g in grid.items() if g}
    if not grid:
        raise VmjError(
            f"no k of {list(ks or ())} fits the {models[0]} model: it has "
            f"{MODELS[models[0]].n_unknowns(N)} unknowns for N={N} joints"
        )
    width = max(max(g) for g in grid.values()) + HELD_OUT + 1
    if width > P:
        raise VmjError(
            f"choosing with k={width - HELD_OUT - 1} holds out {HELD_OUT} neighbours and the "
            f"validation pair itself: it needs a memory of at least {width} pairs; this one "
            f"has P={P}"
        )
    rng = np.random.default_rng(seed)
    v = np.sort(rng.choice(P, size=min(VALIDATION, P), replace=False))
    base: dict[str, Any] = params | {"k": width, "radius": None, "model": models[0]}
    est = LocalJacobianEstimator(**base).fit(mem_q, mem_s)
    idx, _ = est.neighbours(mem_q[v])
    idx = _exclude_self(idx, v)
    held, rest = idx[:, :HELD_OUT], idx[:, HELD_OUT:]
    a, b = np.triu_indices(HELD_OUT, 1)
    dq = mem_q[held[:, a]] - mem_q[held[:, b]]  # (V, pairs, N)
    ds = mem_s[held[:, a]] - mem_s[held[:, b]]  # (V, pairs, M)
    losses: dict[tuple[str, int], float] = {}
    for model, g in grid.items():
        for k in g:
            est.set_params(k=k, model=model)
            sub = np.ascontiguousarray(rest[:, :k])
            fit = est.predict(mem_q[v], mem_s[v], neighbours=(sub, np.ones(sub.shape, dtype=bool)))
            r = np.linalg.norm(ds - np.einsum("vmn,vpn->vpm", fit.J, dq), axis=2)
            per_point = np.median(r, axis=1)
            finite = per_point[np.isfinite(per_point)]
            losses[model, k] = float(finite.mean()) if finite.size else float("inf")
    order = {m: i for i, m in enumerate(models)}
    best_m, best_k = min(losses, key=lambda mk: (losses[mk], mk[1], order[mk[0]]))
    if not auto:
        return KChoice(k=best_k, losses={k: v for (_, k), v in losses.items()})
    return KChoice(
        k=best_k,
        losses={k: v for (m, k), v in losses.items() if m == best_m},
        model=best_m,
        model_losses={f"{m}:{k}": v for (m, k), v in losses.items()},
    )

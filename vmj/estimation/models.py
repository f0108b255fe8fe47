"""Local models of a neighbourhood's differences, in one registry: the design of the fit.

The paper fits ``ds_k = J dq_k`` through the origin (eq. 5/6, ``linear``).  A richer model
fits ``ds_k = B^T x(dq_k)`` with a design row ``x(dq)`` of ``p`` unknowns per feature:

- ``linear``: ``x = dq`` (``p = N``; the paper, the default);
- ``affine``: ``x = [dq, 1]`` (``p = N + 1``): the intercept absorbs the query's own
  measurement noise, which every difference ``ds_k = s_c - s_k`` shares;
- ``quadratic``: ``[dq, 1, dq_i dq_j (i <= j)]`` (``p = N + 1 + N (N + 1) / 2``);
- ``cubic``: ``quadratic`` and ``dq_i dq_j dq_l (i <= j <= l)``.

The first ``N`` columns are always ``dq``, so ``J``, the first-order coefficients at the
query (``dq = 0``), is the first ``N`` columns of ``B^T``; the first ``N + 1`` are the
affine part (what the ransac start draws its minimal subsets for).  For conditioning
(``dq ~ 0.05`` rad makes ``dq^3 ~ 1e-4``), :func:`scaled_design` divides every column
by its root mean square over the valid neighbours; the coefficients are scaled back.

Each model names its start-scale rule (``scale``): ``"paper"`` keeps eq. (7) on
``||ds_k||`` (the paper's rule, for ``linear``); ``"residual"`` re-estimates the scale
from the residual norms ``e_k`` of one weighted fit of the model on the start's weights,
``sigma = 1.4826 med_k e_k`` (see ``docs/estimation.md`` for the measurements that chose
it).  A new model is one :class:`Model` value in :data:`MODELS`.

Pure: arrays in, arrays out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import cache
from itertools import combinations_with_replacement

import numpy as np

from vmj import plugins
from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.estimation.result import F_NON_FINITE, Fit, stack_flags

__all__ = [
    "AUTO",
    "EXACT_FIT_REL",
    "LINEAR",
    "MODELS",
    "MODEL_CHOICES",
    "Model",
    "fit_design",
    "model_of",
    "scaled_design",
]

#: a start fit whose residual scale is at most this fraction of the largest ``||ds_k||`` is
#: exact (the residuals are rounding: a design of 35 columns loses about 1e-11 of it)
EXACT_FIT_REL = 1e-9
#: the start-scale rules of a model (see the module docstring)
SCALE_RULES: tuple[str, ...] = ("paper", "residual", "mad")


@dataclass(frozen=True)
class Model:
    """A local model: its name, whether it has an intercept, its order in ``dq``, and its
    start-scale rule (:data:`SCALE_RULES`)."""

    name: str
    intercept: bool
    order: int
    scale: str = "residual"
    #: the residual scale rule's factor on ``1.4826 med_k e_k``
    scale_factor: float = 1.0

    @property
    def linear(self) -> bool:
        """Whether the design is ``dQ`` itself (the paper's eq. 5/6)."""
        return not self.intercept and self.order == 1

    def n_unknowns(self, n_joints: int) -> int:
        """``p``: the design's columns for ``n_joints`` joints."""
        return n_joints + int(self.intercept) + len(_monomials(n_joints, self.order))

    def ransac_width(self, n_joints: int) -> int:
        """The design columns the ransac start fits its minimal subsets on: the affine part."""
        return n_joints + int(self.intercept)

    def design(self, dQ: Array) -> Array:
        """``X`` ``(B, K, p)``: ``[dq, 1, higher-order monomials]`` of ``dQ`` ``(B, K, N)``."""
        dQ = np.asarray(dQ, dtype=np.float64)
        if self.linear:
            return dQ
        B, K, N = dQ.shape
        X = np.empty((B, K, self.n_unknowns(N)))
        X[:, :, :N] = dQ
        col = N
        if self.intercept:
            X[:, :, col] = 1.0
            col += 1
        with np.errstate(over="ignore", invalid="ignore"):  # an overflow: scaled_design
            for mono in _monomials(N, self.order):
                c = X[:, :, col]
                np.multiply(dQ[:, :, mono[0]], dQ[:, :, mono[1]], out=c)
                for a in mono[2:]:
                    c *= dQ[:, :, a]
                col += 1
        return X


@cache
def _monomials(n_joints: int, order: int) -> tuple[tuple[int, ...], ...]:
    """The joint indices of every monomial of degree 2 .. ``order`` (``i <= j <= ...``)."""
    out: list[tuple[int, ...]] = []
    for deg in range(2, order + 1):
        out.extend(combinations_with_replacement(range(n_joints), deg))
    return tuple(out)


#: the paper's model
LINEAR = Model("linear", intercept=False, order=1, scale="paper")
#: the local models by name (``--model``); ``linear`` is the default
MODELS: dict[str, Model] = {
    "linear": LINEAR,
    "affine": Model("affine", intercept=True, order=1, scale="paper"),
    "quadratic": Model("quadratic", intercept=True, order=2, scale="residual"),
    "cubic": Model("cubic", intercept=True, order=3, scale="residual"),
}
# the models installed plugins add (entry-point group ``vmj.models``: a Model)
plugins.extend("vmj.models", MODELS, Model)
#: chosen with K from the memory by the held-out criterion (:mod:`vmj.estimation.kselect`)
AUTO = "auto"
#: the values of ``--model``
MODEL_CHOICES: tuple[str, ...] = (*MODELS, AUTO)


def scaled_design(model: Model, dQ: Array, valid: BoolArray) -> tuple[Array, Array]:
    """The design of ``dQ`` with unit root-mean-square columns over ``valid`` neighbours.

    Returns ``(X, c)``: ``X`` ``(B, K, p)`` (0 on invalid rows) and the column scales
    ``c`` ``(B, p)`` (1 for a column that is 0 on every valid neighbour, NaN for one
    that overflows), so that the coefficients of the unscaled design are those of ``X``
    divided by ``c``.
    """
    X = model.design(dQ)
    if model.linear:
        X = X.copy()  # the design is dQ itself: not changed in place
    X[~valid] = 0.0
    n = np.maximum(valid.sum(axis=1), 1)[:, None]
    with np.errstate(over="ignore", invalid="ignore"):
        c = np.sqrt(np.einsum("bkp,bkp->bp", X, X) / n)
    # 1 for a zero column; NaN where the design overflows (its query cannot be fitted)
    c = np.where(np.isfinite(c), np.where(c > 0, c, 1.0), np.nan)
    X /= c[:, None, :]
    return X, c


def model_of(model: Model | str) -> Model:
    """A model by name (:data:`MODELS`) or a :class:`Model` itself."""
    if isinstance(model, Model):
        return model
    if not isinstance(model, str) or model not in MODELS:
        raise VmjError(f"unknown model {model!r}; choose one of {', '.join(MODELS)}.")
    return MODELS[model]


#: a core on a checked design: ``(X, dS, valid, J0, flags, n_joints) -> Fit``
Core = Callable[[Array, Array, BoolArray, Array | None, IntArray, int], Fit]
#: a checked stack: ``dQ``, ``dS``, ``valid``, ``J0``, the data's flags
Checked = tuple[Array, Array, BoolArray, Array | None, IntArray]


def fit_design(model: Model, stack: Checked, core: Core) -> Fit:
    """``core`` run on the :func:`scaled_design` of the checked ``stack`` instead of its
    ``dQ``; the fit's J is the design's first-order coefficients, scaled back.

    A warm ``J0`` ``(B, M, N)`` starts the design's fit with zero higher-order terms.  The
    design reaches the core checked as :func:`~vmj.estimation.irls.check_stack` would
    leave it (so the core does not check it again): a query with a non-finite valid row,
    or whose design overflows, keeps ``non_finite`` (its rows 0); one with fewer valid
    neighbours than the model's unknowns gets ``too_few_neighbours``.
    """
    dQ, dS, valid, J0, flags0 = stack
    B, _, N = dQ.shape
    X, c = scaled_design(model, dQ, valid)
    overflow = np.isnan(c).any(axis=1)
    c[overflow] = 1.0
    bad = ((flags0 & F_NON_FINITE) != 0) | overflow
    X[bad] = 0.0
    flags = stack_flags(valid, bad, X.shape[2])
    J0x = None
    if J0 is not None:
        J0x = np.zeros((B, dS.shape[2], X.shape[2]))
        J0x[:, :, :N] = J0 * c[:, None, :N]
    fit = core(X, dS, valid, J0x, flags, N)
    J = np.ascontiguousarray(fit.J[:, :, :N] / c[:, None, :N])
    return replace(fit, J=J)

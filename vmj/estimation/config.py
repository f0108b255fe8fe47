"""The plain values the IRLS core runs on, resolved once before any work.

:class:`IrlsConfig` is frozen: the norm object, the start's name, the scale rule, the
block layout, the local model, the stopping rule, the backend (already resolved to ``"numpy"`` or
``"numba"``) and the seed.  :func:`vmj.estimation.irls.resolve` builds it from the
estimator's parameters, checking each against its one rule; the loops below it check
nothing.  :class:`Problem` (one pass of queries), :class:`Start` (what a start gives the
loop) and :class:`LoopOut` (what a loop returns, per block) are the named values that
travel between the start, the two backends and :func:`~vmj.estimation.result.finish`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from vmj._types import Array, BoolArray, IntArray
from vmj.estimation.layouts import Layout
from vmj.estimation.models import LINEAR, Model
from vmj.estimation.norms import Norm
from vmj.estimation.result import COND_LIMIT, RCOND, LoopOut

__all__ = ["CHUNK", "IrlsConfig", "LoopOut", "Problem", "Start"]

#: default number of block problems per vectorised pass of the numpy loop
CHUNK = 256


@dataclass(frozen=True)
class IrlsConfig:
    """Everything the IRLS loop needs besides the data (see the module docstring)."""

    norm: Norm
    start: str
    scale: str
    layout: Layout
    tol: float
    max_iter: int
    backend: str
    seed: int = 0
    rcond: float = RCOND
    cond_limit: float = COND_LIMIT
    chunk: int = CHUNK
    #: the local model (:data:`~vmj.estimation.models.MODELS`); ``linear`` is the paper's
    model: Model = LINEAR
    #: inside a richer model's core, the number of joints ``N`` of its design (0: the
    #: design is ``dQ`` itself)
    joints: int = 0

    def block_width(self, n_features: int) -> int:
        """``d``: rows of J per block for ``n_features`` features."""
        return self.layout.width(n_features)

    def queries_per_pass(self, n_blocks: int) -> int:
        """Queries a numpy pass: one pass for pair weighting's ``chunk`` queries, else
        ``2 * chunk / L`` queries (at least 1), so that a pass's arrays stay in cache."""
        if not self.layout.blocked:
            return max(int(self.chunk), 1)
        return max(1, (2 * max(int(self.chunk), 1)) // max(n_blocks, 1))


class Problem(NamedTuple):
    """A stack of neighbourhoods, checked: ``dQ`` ``(B, K, N)``, ``dS`` ``(B, K, M)``,
    ``valid`` ``(B, K)``, ``skip`` ``(B,)`` (not iterated), warm start ``J0`` or None."""

    dQ: Array
    dS: Array
    valid: BoolArray
    skip: BoolArray
    J0: Array | None


class Start(NamedTuple):
    """A start for the ``L`` blocks of ``B`` queries: weights ``w0`` ``(B, L, K)``, scale
    ``sigma`` ``(B, L)``, flags ``(B, L)``, and the previous J of the first stopping test
    ``J_prev`` ``(B, M, N)`` (None: zero)."""

    w0: Array
    sigma: Array
    flags: IntArray
    J_prev: Array | None

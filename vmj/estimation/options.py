"""The options of ``vmj estimate`` as data: which estimators, which K, the IRLS settings.

Kept apart from :mod:`vmj.estimation.batch` (which imports the neighbour search and
scipy with it) so that the command line reads its defaults from here at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["EstimateOptions"]


@dataclass(frozen=True)
class EstimateOptions:
    """Every estimator (``methods``) with every ``ks``, or with the ``radius`` ball (``ks=()``),
    or with K chosen from the memory (``k_auto``, ``ks=()``: :mod:`vmj.estimation.kselect`).

    Each (method, k) pair is a :class:`~vmj.estimation.estimator.LocalJacobianEstimator`
    whose parameters follow :data:`~vmj.estimation.params.ESTIMATOR_CONSTRAINTS`, checked by
    :func:`vmj.estimation.batch.check_options` (which refuses ``ks`` and ``radius`` together).
    """

    methods: tuple[str, ...] = ("lls", "irls-gm", "irls-bw")
    ks: tuple[int, ...] = (100, 200)
    radius: float | None = None
    tol: float = 1e-6
    max_iter: int = 100
    init: str = "centred"
    scale: str = "fixed"
    backend: str = "auto"
    k_auto: bool = False
    #: one weight per neighbour (``pair``, the paper), per (neighbour, marker) or feature
    weighting: str = "pair"
    #: seeds the random subsets of ``init="ransac"`` (ignored by the other inits)
    seed: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "methods": list(self.methods),
            "ks": list(self.ks),
            "radius": self.radius,
            "tol": self.tol,
            "max_iter": self.max_iter,
            "init": self.init,
            "scale": self.scale,
            "backend": self.backend,
            "k_auto": self.k_auto,
            "weighting": self.weighting,
            "seed": self.seed,
        }

    def settings(self) -> list[int | None]:
        """The neighbour counts to run: ``ks``, or ``[None]`` for the radius ball."""
        return list(self.ks) if self.radius is None else [None]

    def estimator_params(self, method: str, k: int | None) -> dict[str, Any]:
        """The :class:`LocalJacobianEstimator` parameters of one (method, k) pair."""
        return {
            "method": method,
            "k": k,
            "radius": self.radius,
            "tol": self.tol,
            "max_iter": self.max_iter,
            "init": self.init,
            "scale": self.scale,
            "backend": self.backend,
            "weighting": self.weighting,
            "seed": self.seed,
        }

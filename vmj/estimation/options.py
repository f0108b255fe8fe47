"""The options of ``vmj estimate`` as data: which estimators, which K, the IRLS settings.

Kept apart from :mod:`vmj.estimation.batch` (which imports the neighbour search and
scipy with it) so that the command line reads its defaults from here at start-up.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, get_type_hints

__all__ = ["EstimateOptions"]

#: the options that are the same estimator parameter for every (method, k) pair
_ESTIMATOR_FIELDS = (
    "radius",
    "tol",
    "max_iter",
    "init",
    "scale",
    "backend",
    "weighting",
    "seed",
    "model",
)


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
    #: the local model (:data:`vmj.estimation.models.MODELS`), or ``auto``: chosen per
    #: estimator on the memory with K (:mod:`vmj.estimation.kselect`)
    model: str = "linear"

    def to_dict(self) -> dict[str, Any]:
        """Every field, tuples as lists (the provenance of ``vmj estimate``)."""
        return {
            f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
            for f in fields(self)
        }

    @classmethod
    def plan_keys(cls) -> dict[str, tuple[Any, Any]]:
        """The options of ``vmj estimate`` by name, as typed: ``(type, default)`` each.

        ``estimator`` and ``k`` are the comma text of ``methods`` and ``ks`` (``k`` may
        be ``auto``: ``k_auto``); the others are the fields of the same name.  The keys
        of a sweep plan's ``[estimate]`` section (:mod:`vmj.study.keys`).
        """
        hints, d = get_type_hints(cls), cls()
        text = {"estimator": (str, ",".join(d.methods)), "k": (str | None, None)}
        return text | {n: (hints[n], getattr(d, n)) for n in _ESTIMATOR_FIELDS}

    def settings(self) -> list[int | None]:
        """The neighbour counts to run: ``ks``, or ``[None]`` for the radius ball."""
        return list(self.ks) if self.radius is None else [None]

    def estimator_params(self, method: str, k: int | None) -> dict[str, Any]:
        """The :class:`LocalJacobianEstimator` parameters of one (method, k) pair."""
        return {"method": method, "k": k} | {n: getattr(self, n) for n in _ESTIMATOR_FIELDS}

"""Local visual-motor Jacobian estimators over a memory of (q, s) pairs.

:class:`LocalJacobianEstimator` follows scikit-learn's conventions without depending
on it: ``__init__`` stores its parameters unchanged; :meth:`~LocalJacobianEstimator.get_params`
and :meth:`~LocalJacobianEstimator.set_params` are derived from the ``__init__``
signature (so ``sklearn.base.clone`` works); the parameters are validated in
:meth:`~LocalJacobianEstimator.fit` and again in
:meth:`~LocalJacobianEstimator.predict` against the one table,
:data:`vmj.estimation.params.ESTIMATOR_CONSTRAINTS`, and :func:`~vmj.estimation.params.check_k`;
fitted attributes end in ``_``.  :meth:`~LocalJacobianEstimator.predict` runs steps
A.2-A.5 of the paper for a batch of queries (neighbours, scale, initial weights,
IRLS) and returns a :class:`vmj.estimation.result.Fit`;
:meth:`~LocalJacobianEstimator.partial_fit` appends pairs (A.7, the servo loop)
without rebuilding the index every step.

An estimator name (``"irls-gm"``) has one form from the CLI to the kernel:
:func:`method_norm` maps it to its :class:`~vmj.estimation.norms.Norm` (``None`` for LLS).
"""

from __future__ import annotations

import inspect
from typing import Any, Self, overload

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.estimation._sklearn import as_rows as _as_rows
from vmj.estimation._sklearn import capped_k, check_width, not_fitted, predict_features, score, tags
from vmj.estimation.config import IrlsConfig
from vmj.estimation.irls import differences, lls, resolve, run, run_by_reference
from vmj.estimation.neighbours import GrowingIndex
from vmj.estimation.norms import NORMS, Norm
from vmj.estimation.params import (
    ESTIMATOR_CONSTRAINTS,
    METHODS,
    check_estimator_params,
    check_k,
    check_weighting,
)
from vmj.estimation.result import Fit
from vmj.params import check

__all__ = ["METHODS", "LocalJacobianEstimator", "check_neighbourhoods", "method_norm"]


def method_norm(method: str) -> Norm | None:
    """The :class:`Norm` of an ``irls-*`` method (``None`` for ``lls``)."""
    check("method", method, ESTIMATOR_CONSTRAINTS["method"])
    if method == "lls":
        return None
    return NORMS[method.removeprefix("irls-")]


def check_neighbourhoods(
    neighbours: tuple[Any, Any],
    n_queries: int,
    memory_size: int,
    k: int | None,
    at_least: bool = False,
) -> tuple[IntArray, BoolArray]:
    """Precomputed ``(idx, valid)`` checked: ``(n_queries, K)`` integer rows of a memory of
    ``memory_size`` pairs and their boolean mask, ``K == k`` (``K >= k`` when ``at_least``;
    any ``K`` when ``k`` is None).  Returns them with ``idx`` as int64."""
    idx, valid = np.asarray(neighbours[0]), np.asarray(neighbours[1])
    if idx.ndim != 2 or idx.shape[0] != n_queries or valid.shape != idx.shape:
        raise VmjError(
            f"neighbours must be (idx, valid) of shape ({n_queries}, K), "
            f"got {idx.shape} and {valid.shape}."
        )
    if valid.dtype != np.bool_ or not np.issubdtype(idx.dtype, np.integer):
        raise VmjError("neighbours must be integer indices and a boolean mask.")
    if k is not None and (idx.shape[1] < k if at_least else idx.shape[1] != k):
        raise VmjError(f"neighbours has {idx.shape[1]} columns but k = {k}.")
    used = idx[valid]
    if used.size and (used.min() < 0 or used.max() >= memory_size):
        raise VmjError(f"neighbours must index the memory's {memory_size} pairs.")
    return idx.astype(np.int64, copy=False), valid


_PARAM_NAMES: dict[type, tuple[str, ...]] = {}


def _param_names(cls: type) -> tuple[str, ...]:
    """The named parameters of ``cls``'s constructor, in order (scikit-learn's rule)."""
    if cls not in _PARAM_NAMES:
        params = inspect.signature(cls).parameters.values()
        _PARAM_NAMES[cls] = tuple(
            p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        )
    return _PARAM_NAMES[cls]


class LocalJacobianEstimator:
    """Jacobian at query points from a visual-motor memory: LLS (eq. 5) or IRLS (eq. 6).

    Parameters
    ----------
    method : one of :data:`~vmj.estimation.params.METHODS`.
    k : number of nearest neighbours (``K`` of A.2); give exactly one of ``k``/``radius``.
    radius : open-ball radius ``r`` of eq. (5) (varying neighbourhood sizes).
    tol, max_iter, init, scale, backend : passed to :func:`vmj.estimation.irls.irls`
        (``backend="auto"`` is resolved per call with the work ``B * K``).
    weighting : ``"pair"`` (one weight per neighbour, the paper), ``"marker"`` (per
        neighbour and marker; needs an even number of features) or ``"feature"``; for
        the ``irls-*`` methods only (``lls`` accepts and ignores it).
    seed : seeds the random subsets of ``init="ransac"`` (ignored by the other inits).
    model : the local model (:data:`~vmj.estimation.models.MODELS`): ``"linear"`` (the
        paper's ``ds = J dq``), ``"affine"``, ``"quadratic"`` or ``"cubic"``; J is the
        first-order coefficient at the query.
    exclude_self : ask for one neighbour more and drop the nearest when it is at
        distance 0 (the query itself is in the memory), else the farthest; in radius
        mode, drop the neighbours at distance 0.  The paper assumes ``d_c`` not in D.

    The rules of every parameter are :data:`~vmj.estimation.params.ESTIMATOR_CONSTRAINTS`.
    """

    def __init__(
        self,
        method: str = "irls-gm",
        k: int | None = 200,
        radius: float | None = None,
        tol: float = 1e-6,
        max_iter: int = 100,
        init: str = "centred",
        scale: str = "fixed",
        backend: str = "auto",
        exclude_self: bool = False,
        weighting: str = "pair",
        seed: int = 0,
        model: str = "linear",
    ) -> None:
        self.method = method
        self.k = k
        self.radius = radius
        self.tol = tol
        self.max_iter = max_iter
        self.init = init
        self.scale = scale
        self.backend = backend
        self.exclude_self = exclude_self
        self.weighting = weighting
        self.seed = seed
        self.model = model

    # ------------------------------------------------------------------ parameters

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor parameters by name (scikit-learn's protocol; ``deep`` has no effect)."""
        del deep  # no parameter is itself an estimator
        return {name: getattr(self, name) for name in _param_names(type(self))}

    def set_params(self, **params: Any) -> Self:
        """Set constructor parameters by name; returns ``self``.  Unknown names are an error.

        Values are checked when they are used (the next :meth:`fit` or :meth:`predict`).
        """
        known = _param_names(type(self))
        unknown = [name for name in params if name not in known]
        if unknown:
            raise VmjError(
                f"unknown parameter{'s' if len(unknown) > 1 else ''} "
                f"{', '.join(map(repr, unknown))} of {type(self).__name__}; "
                f"known: {', '.join(known)}"
            )
        for name, value in params.items():
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    def _check_params(self, n_joints: int, n_rows: int | None, n_features: int) -> None:
        """Every parameter against its rule, once per distinct (parameters, data shape)
        (a servo's predict per step repeats only the k-vs-memory rule)."""
        params = self.get_params()
        key = (tuple(map(repr, params.values())), n_joints, n_features)
        if getattr(self, "_checked", None) != key:
            check_estimator_params(params)
            if self.method != "lls":  # lls accepts and ignores the weighting
                check_weighting(self.weighting, n_features)
            self._checked = key
        if self.k is not None:  # the memory's size changes between calls
            check_k(capped_k(self, n_rows), n_joints, n_rows, self.model)

    def _check_fitted(self) -> None:
        if "index_" not in vars(self):
            raise not_fitted("the estimator has no memory yet: call fit (or partial_fit) first.")

    def __sklearn_tags__(self) -> Any:
        """scikit-learn's tags (scikit-learn >= 1.6): a regressor of ``S`` on ``Q``."""
        return tags(self)

    # ------------------------------------------------------------------ memory

    def fit(self, Q: Array, S: Array) -> Self:
        """Use the pairs ``(Q (P, N), S (P, M))`` as the memory (replacing any previous one).

        ``S`` may be 1-D ``(P,)`` (one feature; :meth:`predict` without ``s_c`` then
        returns 1-D rows, as a scikit-learn regressor of a 1-D target).
        """
        if S is None:
            raise VmjError(
                f"{type(self).__name__} requires y to be passed, but the target y is None "
                "(S: the memory's features)."
            )
        Q = _as_rows(Q, "Q")
        if Q.shape[1] == 0:  # (an empty memory breaks the k rule, which says so)
            raise VmjError(
                f"Q has 0 feature(s) (shape={Q.shape}) while a minimum of 1 is required."
            )
        S = S if hasattr(S, "toarray") else np.asarray(S)
        self._s_1d = S.ndim == 1
        S = _as_rows(S[:, None] if self._s_1d else S, "S")
        if Q.shape[0] != S.shape[0]:
            raise VmjError(f"Q has {Q.shape[0]} rows but S has {S.shape[0]}.")
        P, N = Q.shape
        self._check_params(N, P, S.shape[1])
        self._start(N, S.shape[1], max(1024, P + 1024))  # room for appends until a rebuild
        self._append(Q, S)
        if self.index_.n_tree < self.index_.size:
            self.index_.rebuild()
        return self

    def partial_fit(self, q: Array, s: Array) -> Self:
        """Append pairs ``(q (b, N), s (b, M))`` (one pair may be given as 1-D rows)."""
        fitted = "index_" in vars(self)
        if np.ndim(q) == 2 and np.ndim(s) == 1 and np.shape(q)[0] == np.size(s) != 1:
            s = np.asarray(s)[:, None]  # a 1-D target of many rows: one feature each
        if fitted:
            if np.ndim(q) == 2:
                check_width(self, q)
            q2 = _as_rows(q, "q", self.n_joints_)
            s2 = _as_rows(s, "s", self.n_features_)
        else:
            q2 = _as_rows(q, "q", np.asarray(q).shape[-1] if np.ndim(q) else None)
            s2 = _as_rows(s, "s", np.asarray(s).shape[-1] if np.ndim(s) else None)
        if q2.shape[0] != s2.shape[0]:
            raise VmjError(f"q has {q2.shape[0]} rows but s has {s2.shape[0]}.")
        if not fitted:
            self._check_params(q2.shape[1], None, s2.shape[1])  # the memory is still growing
            self._start(q2.shape[1], s2.shape[1], 1024)
        self._append(q2, s2)
        return self

    def _start(self, n_joints: int, n_features: int, capacity: int) -> None:
        self.index_ = GrowingIndex(n_joints, capacity=capacity, rebuild_every=1024)
        # what a predict may keep for the next (its entries change, the attribute never:
        # scikit-learn's check_dict_unchanged)
        self._kept: dict[str, Any] = {}
        self._s = np.empty((capacity, n_features))
        self.n_joints_ = n_joints
        self.n_features_ = n_features
        self.n_features_in_ = n_joints  # scikit-learn's name: X = Q

    def _append(self, Q: Array, S: Array) -> None:
        start = self.index_.size
        need = start + Q.shape[0]
        if need > self._s.shape[0]:
            cap = self._s.shape[0]
            while cap < need:
                cap *= 2
            new = np.empty((cap, self._s.shape[1]))
            new[:start] = self._s[:start]
            self._s = new
        self._s[start:need] = S
        self.index_.extend(Q)

    @property
    def memory_size_(self) -> int:
        self._check_fitted()
        return self.index_.size

    @property
    def memory_q_(self) -> Array:
        """Read-only view of the memory's joint rows ``(P, N)``."""
        self._check_fitted()
        return self.index_.data

    @property
    def memory_s_(self) -> Array:
        """Read-only view of the memory's feature rows ``(P, M)``."""
        self._check_fitted()
        v = self._s[: self.index_.size]
        v.flags.writeable = False
        return v

    # ------------------------------------------------------------------ estimation

    def neighbours(self, q_c: Array) -> tuple[IntArray, BoolArray]:
        """Step A.2: neighbour indices ``(B, K)`` into the memory and their validity mask."""
        self._check_fitted()
        self._check_params(self.n_joints_, self.index_.size, self.n_features_)
        q_c = _as_rows(q_c, "q_c", self.n_joints_)
        return self._neighbours(q_c, self._knn_config(q_c.shape[0]))

    def _knn_config(self, n_queries: int) -> IrlsConfig | None:
        """The config of a k-nearest batch of ``n_queries`` (its width is ``k``); None for
        lls or a radius ball.  Kept while the checked parameters and the work are the same."""
        if self.k is None:
            return None
        key = (getattr(self, "_checked", None), n_queries * capped_k(self, self.index_.size))
        kept = self._kept.get("knn_config")
        if kept is None or kept[0] != key:
            kept = self._kept["knn_config"] = (key, self.config(key[1]))
        cfg: IrlsConfig | None = kept[1]
        return cfg

    def _neighbours(self, q_c: Array, cfg: IrlsConfig | None) -> tuple[IntArray, BoolArray]:
        """Step A.2; an exhaustive search finds its candidates compiled when ``cfg`` runs
        compiled (the same neighbours)."""
        P = self.index_.size
        if self.k is not None:
            k = capped_k(self, P)
            compiled = cfg is not None and cfg.backend == "numba"
            if self.exclude_self and k < P:
                idx, dist = self.index_.knn_checked(q_c, k + 1, compiled)
                drop_first = dist[:, 0] == 0.0
                idx = np.where(drop_first[:, None], idx[:, 1:], idx[:, :-1])
            else:
                idx, _ = self.index_.knn_checked(q_c, k, compiled)
            return idx, np.ones(idx.shape, dtype=bool)
        assert self.radius is not None
        idx, valid = self.index_.radius(q_c, float(self.radius))
        if self.exclude_self and idx.shape[1] > 0:
            safe = np.where(valid, idx, 0)
            d = np.linalg.norm(q_c[:, None, :] - self.index_.data[safe], axis=2)
            valid = valid & (d > 0)
        return idx, valid

    def _given_neighbours(
        self, neighbours: tuple[IntArray, BoolArray], n_queries: int
    ) -> tuple[IntArray, BoolArray]:
        """Check precomputed ``(idx, valid)``: ``(B, K)`` memory indices and their mask."""
        return check_neighbourhoods(neighbours, n_queries, self.index_.size, self.k)

    @overload
    def predict(
        self,
        q_c: Array,
        s_c: Array,
        J0: Array | None = None,
        *,
        neighbours: tuple[IntArray, BoolArray] | None = None,
    ) -> Fit: ...

    @overload
    def predict(self, q_c: Array, s_c: None = None) -> Array: ...

    def predict(
        self,
        q_c: Array,
        s_c: Array | None = None,
        J0: Array | None = None,
        *,
        neighbours: tuple[IntArray, BoolArray] | None = None,
    ) -> Fit | Array:
        """Steps A.2-A.5 for queries ``(q_c (B, N), s_c (B, M))``: one Jacobian each.

        Without ``s_c`` (scikit-learn's ``predict(X)``): the features predicted at
        ``q_c`` ``(B, M)`` by the local linear model (:meth:`predict_features`).

        ``J0`` ``(B, M, N)`` warm-starts IRLS (initial weights from its residuals).
        ``neighbours`` = ``(idx, valid)`` ``(B, K)`` uses these memory indices instead
        of searching (e.g. the first ``k`` columns of a search for a larger ``k``, as
        ``vmj estimate`` does); the result equals a search's when they are the same.
        ``Fit.neighbours`` holds the memory indices used (-1 where padded).
        """
        if s_c is None:
            if J0 is not None or neighbours is not None:
                raise VmjError("J0 and neighbours need the queries' features s_c.")
            return self.predict_features(q_c)
        self._check_fitted()
        self._check_params(self.n_joints_, self.index_.size, self.n_features_)
        q_c = _as_rows(q_c, "q_c", self.n_joints_)
        s_c = _as_rows(s_c, "s_c", self.n_features_)
        if q_c.shape[0] != s_c.shape[0]:
            raise VmjError(f"q_c has {q_c.shape[0]} rows but s_c has {s_c.shape[0]}.")
        cfg = self._knn_config(q_c.shape[0])
        if neighbours is None:
            idx, valid = self._neighbours(q_c, cfg)
        else:
            idx, valid = self._given_neighbours(neighbours, q_c.shape[0])
        if self.k is None:  # a radius ball's width is known after the search
            cfg = self.config(int(idx.shape[0] * idx.shape[1]))
        if cfg is None:
            safe = np.where(valid, idx, 0)
            dQ, dS = differences(q_c, s_c, self.index_.data[safe], self.memory_s_[safe])
            fit = lls(dQ, dS, valid=valid, model=self.model)
        else:  # the compiled kernel forms the differences itself; numpy forms the stacks
            memory = (self.index_.data, self.memory_s_)
            fit = run_by_reference(cfg, memory, (q_c, s_c), idx, valid, J0)
        fit.neighbours = np.where(valid, idx, -1)
        return fit

    def fit_stacks(self, dQ: Array, dS: Array, valid: BoolArray, J0: Array | None = None) -> Fit:
        """Steps A.3-A.5 on difference stacks already formed: ``dQ (B, K, N)``, ``dS (B, K, M)``
        (:func:`~vmj.estimation.irls.differences` of the neighbours) and ``valid (B, K)``.

        The kernel call :meth:`predict` makes after its search, with this estimator's
        parameters; for callers that share the stacks across estimators (a sweep: the
        neighbours and ``dQ`` of one memory serve every cell).  No memory is needed.
        """
        check_estimator_params(self.get_params())
        return self._solve(dQ, dS, valid, J0)

    def config(self, work: int = 0, *, online: bool = False) -> IrlsConfig | None:
        """The resolved :class:`~vmj.estimation.config.IrlsConfig` of this estimator's
        parameters for a batch of ``work`` queries x neighbours (``None`` for ``lls``).

        Checks nothing: the parameters were checked by :meth:`fit`/:meth:`predict`."""
        norm = method_norm(self.method)
        if norm is None:
            return None
        return resolve(
            norm,
            init=self.init,
            scale=self.scale,
            weighting=self.weighting,
            tol=self.tol,
            max_iter=self.max_iter,
            backend=self.backend,
            seed=self.seed,
            model=self.model,
            work=work,
            online=online,
            checked=True,
        )

    def _solve(self, dQ: Array, dS: Array, valid: BoolArray, J0: Array | None) -> Fit:
        cfg = self.config(int(dQ.shape[0] * dQ.shape[1]))
        if cfg is None:
            return lls(dQ, dS, valid=valid, model=self.model)
        return run(cfg, dQ, dS, valid, J0)

    # ------------------------------------------------------------------ scikit-learn

    def predict_features(self, q_c: Array) -> Array:
        """The features at ``q_c`` ``(B, N)`` that the local linear model predicts ``(B, M)``
        (:func:`vmj.estimation._sklearn.predict_features`)."""
        return predict_features(self, q_c)

    def score(self, X: Array, y: Array) -> float:
        """Minus the held-out feature-difference prediction error per radian (px/rad) on
        the pairs ``(X = Q, y = S)``: greater is better (scikit-learn's convention;
        :func:`vmj.estimation._sklearn.score`)."""
        return score(self, X, y)

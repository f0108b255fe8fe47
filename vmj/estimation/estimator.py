"""Local visual-motor Jacobian estimators over a memory of (q, s) pairs.

:class:`LocalJacobianEstimator` follows scikit-learn conventions: ``__init__`` stores
its parameters unchanged, :meth:`fit` validates them and builds the memory and its
neighbour index, fitted attributes end in ``_``.  :meth:`predict` runs steps
A.2-A.5 of the paper for a batch of queries (neighbours, scale, initial weights,
IRLS) and returns a :class:`vmj.estimation.irls.Fit`; :meth:`partial_fit` appends pairs
(A.7, the servo loop) without rebuilding the index every step.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from vmj.estimation.irls import Fit, differences, irls, lls
from vmj.estimation.neighbours import GrowingIndex
from vmj.estimation.norms import NORMS, Norm
from vmj.errors import VmjError

Array = NDArray[np.float64]

__all__ = ["METHODS", "LocalJacobianEstimator", "method_norm", "parse_methods"]

METHODS: tuple[str, ...] = (
    "lls",
    "irls-ls",
    "irls-l1",
    "irls-huber",
    "irls-bw",
    "irls-gm",
    "irls-cauchy",
)


def method_norm(method: str) -> Norm | None:
    """The :class:`Norm` of an ``irls-*`` method (``None`` for ``lls``)."""
    if method not in METHODS:
        raise VmjError(f"unknown method {method!r}; choose from {', '.join(METHODS)}.")
    if method == "lls":
        return None
    return NORMS[method.removeprefix("irls-")]


def parse_methods(text: str) -> list[str]:
    """Split a comma-separated method list (``"lls,irls-gm,irls-bw"``), checking each name."""
    names = [t.strip().lower() for t in str(text).split(",") if t.strip()]
    if not names:
        raise VmjError(f"no method given; choose from {', '.join(METHODS)}.")
    unknown = [n for n in names if n not in METHODS]
    if unknown:
        raise VmjError(
            f"unknown method{'s' if len(unknown) > 1 else ''} {', '.join(map(repr, unknown))}; "
            f"choose from {', '.join(METHODS)}."
        )
    seen: list[str] = []
    for n in names:
        if n not in seen:
            seen.append(n)
    return seen


def _as_rows(a: Any, what: str, width: int | None = None) -> Array:
    try:
        arr = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise VmjError(f"{what} must be a numeric array.") from None
    if arr.ndim == 1 and width is not None and arr.shape[0] == width:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise VmjError(f"{what} must be a 2-D array of rows, got shape {arr.shape}.")
    if width is not None and arr.shape[1] != width:
        raise VmjError(f"{what} has {arr.shape[1]} columns but the memory has {width}.")
    if not np.all(np.isfinite(arr)):
        raise VmjError(f"{what} contains NaN or infinite values.")
    return arr


class LocalJacobianEstimator:
    """Jacobian at query points from a visual-motor memory: LLS (eq. 5) or IRLS (eq. 6).

    Parameters
    ----------
    method : one of :data:`METHODS`.
    k : number of nearest neighbours (``K`` of A.2); give exactly one of ``k``/``radius``.
    radius : open-ball radius ``r`` of eq. (5) (varying neighbourhood sizes).
    tol, max_iter, init, scale, backend : passed to :func:`vmj.estimation.irls.irls`.
    exclude_self : ask for one neighbour more and drop the nearest when it is at
        distance 0 (the query itself is in the memory), else the farthest; in radius
        mode, drop the neighbours at distance 0.  The paper assumes ``d_c`` not in D.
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

    # ------------------------------------------------------------------ validation

    def _validate_params(self, n_joints: int | None = None) -> None:
        method_norm(self.method)
        if (self.k is None) == (self.radius is None):
            raise VmjError("give exactly one of k (nearest neighbours) and radius (open ball).")
        if self.k is not None:
            if isinstance(self.k, bool) or int(self.k) != self.k or self.k < 1:
                raise VmjError(f"k must be a positive integer, got {self.k!r}.")
            if n_joints is not None and self.k < n_joints:
                raise VmjError(
                    f"k = {self.k} neighbours cannot determine a Jacobian with "
                    f"{n_joints} joints (need k >= {n_joints})."
                )
        if self.radius is not None and not (np.isfinite(self.radius) and self.radius > 0):
            raise VmjError(f"radius must be a finite number > 0, got {self.radius!r}.")
        if not (np.isfinite(self.tol) and self.tol >= 0):
            raise VmjError(f"tol must be a finite number >= 0, got {self.tol!r}.")
        if int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise VmjError(f"max_iter must be an integer >= 1, got {self.max_iter!r}.")
        if self.init not in ("centred", "literal", "ones"):
            raise VmjError(f"unknown init {self.init!r}; choose centred, literal or ones.")
        if self.scale not in ("fixed", "residual"):
            raise VmjError(f"unknown scale {self.scale!r}; choose fixed or residual.")
        if self.backend not in ("auto", "numpy", "numba"):
            raise VmjError(f"unknown backend {self.backend!r}; choose auto, numpy or numba.")

    def _check_fitted(self) -> None:
        if not hasattr(self, "index_"):
            raise VmjError("the estimator has no memory yet: call fit (or partial_fit) first.")

    # ------------------------------------------------------------------ memory

    def fit(self, Q: Array, S: Array) -> LocalJacobianEstimator:
        """Use the pairs ``(Q (P, N), S (P, M))`` as the memory (replacing any previous one)."""
        Q = _as_rows(Q, "Q")
        S = _as_rows(S, "S")
        if Q.shape[0] != S.shape[0]:
            raise VmjError(f"Q has {Q.shape[0]} rows but S has {S.shape[0]}.")
        P, N = Q.shape
        self._validate_params(N)
        if self.k is not None and self.k > P:
            raise VmjError(
                f"k = {self.k} neighbours requested but the memory holds only {P} pairs."
            )
        cap = max(1024, P)
        self.index_ = GrowingIndex(N, capacity=cap, rebuild_every=1024)
        self._s = np.empty((cap, S.shape[1]))
        self.n_joints_ = N
        self.n_features_ = S.shape[1]
        self._append(Q, S)
        if self.index_.n_tree < self.index_.size:
            self.index_.rebuild()
        return self

    def partial_fit(self, q: Array, s: Array) -> LocalJacobianEstimator:
        """Append pairs ``(q (b, N), s (b, M))`` (one pair may be given as 1-D rows)."""
        if not hasattr(self, "index_"):
            q2 = _as_rows(q, "q", np.asarray(q).shape[-1] if np.ndim(q) else None)
            s2 = _as_rows(s, "s", np.asarray(s).shape[-1] if np.ndim(s) else None)
            if q2.shape[0] != s2.shape[0]:
                raise VmjError(f"q has {q2.shape[0]} rows but s has {s2.shape[0]}.")
            self._validate_params(q2.shape[1])
            self.index_ = GrowingIndex(q2.shape[1], capacity=1024, rebuild_every=1024)
            self._s = np.empty((1024, s2.shape[1]))
            self.n_joints_ = q2.shape[1]
            self.n_features_ = s2.shape[1]
            self._append(q2, s2)
            return self
        q2 = _as_rows(q, "q", self.n_joints_)
        s2 = _as_rows(s, "s", self.n_features_)
        if q2.shape[0] != s2.shape[0]:
            raise VmjError(f"q has {q2.shape[0]} rows but s has {s2.shape[0]}.")
        self._append(q2, s2)
        return self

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

    def neighbours(self, q_c: Array) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """Step A.2: neighbour indices ``(B, K)`` into the memory and their validity mask."""
        self._check_fitted()
        q_c = _as_rows(q_c, "q_c", self.n_joints_)
        P = self.index_.size
        if self.k is not None:
            k = int(self.k)
            if k > P:
                raise VmjError(f"k = {k} neighbours requested but the memory holds only {P} pairs.")
            if self.exclude_self and k < P:
                idx, dist = self.index_.knn(q_c, k + 1)
                drop_first = dist[:, 0] == 0.0
                idx = np.where(drop_first[:, None], idx[:, 1:], idx[:, :-1])
            else:
                idx, _ = self.index_.knn(q_c, k)
            return idx, np.ones(idx.shape, dtype=bool)
        assert self.radius is not None
        idx, valid = self.index_.radius(q_c, float(self.radius))
        if self.exclude_self and idx.shape[1] > 0:
            safe = np.where(valid, idx, 0)
            d = np.linalg.norm(q_c[:, None, :] - self.index_.data[safe], axis=2)
            valid = valid & (d > 0)
        return idx, valid

    def predict(self, q_c: Array, s_c: Array, J0: Array | None = None) -> Fit:
        """Steps A.2-A.5 for queries ``(q_c (B, N), s_c (B, M))``: one Jacobian each.

        ``J0`` ``(B, M, N)`` warm-starts IRLS (initial weights from its residuals).
        ``Fit.neighbours`` holds the memory indices used (-1 where padded).
        """
        self._check_fitted()
        self._validate_params(self.n_joints_)
        q_c = _as_rows(q_c, "q_c", self.n_joints_)
        s_c = _as_rows(s_c, "s_c", self.n_features_)
        if q_c.shape[0] != s_c.shape[0]:
            raise VmjError(f"q_c has {q_c.shape[0]} rows but s_c has {s_c.shape[0]}.")
        idx, valid = self.neighbours(q_c)
        safe = np.where(valid, idx, 0)
        dQ, dS = differences(q_c, s_c, self.index_.data[safe], self.memory_s_[safe])
        norm = method_norm(self.method)
        if norm is None:
            fit = lls(dQ, dS, valid=valid)
        else:
            if J0 is not None:
                J0 = np.asarray(J0, dtype=np.float64)
                shape = (q_c.shape[0], self.n_features_, self.n_joints_)
                if J0.shape != shape:
                    raise VmjError(f"J0 must have shape {shape}, got {J0.shape}.")
            fit = irls(
                dQ,
                dS,
                norm,
                valid=valid,
                init=self.init,  # type: ignore[arg-type]
                scale=self.scale,  # type: ignore[arg-type]
                tol=self.tol,
                max_iter=self.max_iter,
                J0=J0,
                backend=self.backend,  # type: ignore[arg-type]
            )
        fit.neighbours = np.where(valid, idx, -1)
        return fit

    def get_params(self) -> dict[str, Any]:
        """The constructor parameters (scikit-learn style), e.g. for provenance."""
        return {
            "method": self.method,
            "k": self.k,
            "radius": self.radius,
            "tol": self.tol,
            "max_iter": self.max_iter,
            "init": self.init,
            "scale": self.scale,
            "backend": self.backend,
            "exclude_self": self.exclude_self,
        }

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"LocalJacobianEstimator({args})"

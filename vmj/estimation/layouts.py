"""Block layouts of IRLS: which rows of J share a weight (``weighting``), in one registry.

A layout cuts the ``M`` rows of J into ``L`` blocks of ``d`` rows; each block is its own
IRLS problem with one weight per (neighbour, block), from the norm of that block's
residual, its own eq. (7) scale and eq. (8) start, and the paper's stopping rule on its
own rows.  The one IRLS loop (:mod:`vmj.estimation._loop`, and the compiled kernel
:mod:`vmj.estimation._kernel`) runs every layout; a layout gives it the block width and
the numpy arithmetic of its solve, block norms and stopping norm.

- ``pair`` (the paper): one block of width ``M``, one weight per neighbour.  Its numpy
  solve is the eigen pseudo-inverse of the weighted normal equations every iteration.
- ``marker``: one block per marker's ``(u, v)`` rows (``d = 2``; ``M`` even).
- ``feature``: one block per row (``d = 1``).

For ``marker`` and ``feature`` the ``L`` blocks of a query share ``dQ``, so their normal
matrices are one product ``W (L, K) @ D (K, N*N)`` and are solved together, by their
inverse where ``tr(G) ||G^-1||_F`` proves the eigen pseudo-inverse would keep every
eigenvalue (the same solution to rounding) and by that pseudo-inverse elsewhere; their
rank and condition number come from one eigenvalue decomposition after the loop.
:func:`merge` then makes one :class:`~vmj.estimation.result.Fit` per query: a block with
fewer than :func:`min_inliers` ``= 2 N`` effective inliers is not estimated (its rows
NaN, ``rows_ok`` False there, status ``ROWS_UNESTIMATED``).  Why ``2 N`` and not
``N + 1``: any ``N`` neighbours are fitted exactly by some J, so a block whose few good
neighbours are joined by a few corrupted ones fitted exactly still shows ``N + 1`` small
residuals; ``2 N`` asks for ``N`` inliers beyond an exact fit.

A new layout is one :class:`Layout` subclass here and one entry in :data:`LAYOUTS`;
the compiled kernel needs nothing (it reads only the block width).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.estimation.result import F_ROWS_UNESTIMATED, Fit, status_from_flags

__all__ = [
    "LAYOUTS",
    "BlockLayout",
    "Layout",
    "PairLayout",
    "block_norms",
    "merge",
    "min_inliers",
    "solve_normal",
    "wls",
]

#: a block system solves by its inverse when ``tr(G) ||G^-1||_F`` (at least its
#: ``lam_max / lam_min``) is below ``SAFE_COND / rcond**2``: 100 times inside the
#: eigenvalue cut-off, so the inverse is the pseudo-inverse there
SAFE_COND = 1e-2


def min_inliers(n_joints: int) -> int:
    """Effective inliers a block needs to be estimated: ``2 N``."""
    return 2 * n_joints


def block_norms(E: Array, L: int, d: int) -> Array:
    """``(B, L, K)`` norms of each block of ``d`` rows of ``E`` ``(B, K, M)``."""
    B, K, _ = E.shape
    if d == 1:
        e: Array = np.abs(np.swapaxes(E, 1, 2))
        return e
    if d == 2:
        e2 = E[:, :, 0::2] ** 2 + E[:, :, 1::2] ** 2
    elif L == 1:
        e2 = np.einsum("bkm,bkm->bk", E, E)[:, :, None]
    else:
        e2 = (E * E).reshape(B, K, L, d).sum(axis=3)
    out: Array = np.sqrt(np.swapaxes(e2, 1, 2))
    return out


def solve_normal(G: Array, R: Array, rcond: float) -> tuple[Array, IntArray, Array]:
    """The minimum-norm solution ``J^T = G^+ R`` of normal equations ``G`` ``(B, N, N)``,
    ``R`` ``(B, N, M)`` by the eigen pseudo-inverse: ``(J (B, M, N), rank, cond)``.

    ``G = V diag(lam) V^T``; eigenvalues ``lam_i <= rcond**2 lam_max`` (singular values
    of ``sqrt(W) dQ`` at or below ``rcond`` times the largest) are dropped;
    ``cond = sqrt(lam_max / lam_min)`` (inf if rank < N).
    """
    N = G.shape[2]
    lam, V = np.linalg.eigh(G)
    lmax = lam[:, -1]
    keep = lam > (rcond * rcond) * lmax[:, None]
    inv = np.divide(1.0, lam, out=np.zeros_like(lam), where=keep)
    Jt = (V * inv[:, None, :]) @ (np.swapaxes(V, 1, 2) @ R)  # (B, N, M)
    rank = keep.sum(axis=1).astype(np.int64)
    full = rank == N
    lmin = lam[:, 0]
    ratio = np.divide(lmax, lmin, out=np.full_like(lmax, np.inf), where=full)
    cond = np.sqrt(ratio)
    return np.ascontiguousarray(np.swapaxes(Jt, 1, 2)), rank, cond


def wls(dQ: Array, dS: Array, w: Array, rcond: float) -> tuple[Array, IntArray, Array]:
    """Batched weighted least squares, one weight per neighbour ``w`` ``(B, K)``:
    ``G = dQ^T W dQ``, ``R = dQ^T W dS``, then :func:`solve_normal`."""
    A = np.swapaxes(dQ * w[..., None], 1, 2)  # (B, N, K)
    return solve_normal(A @ dQ, A @ dS, rcond)


class Layout:
    """How the rows of J are cut into blocks; the numpy arithmetic the loop uses.

    ``prepare`` gives the per-query data the solve reuses every iteration; ``solve``
    returns ``J`` ``(B, M, N)`` and, when it has them, the rank and condition number of
    every block's solve (else ``None``: :meth:`diagnostics` computes them once after the
    loop from the final weights).
    """

    name: ClassVar[str] = "layout"
    #: a block problem's report label and whether :func:`merge` makes the query's Fit
    blocked: ClassVar[bool] = True

    def width(self, n_features: int) -> int:
        """Rows of J per block, ``d``."""
        raise NotImplementedError

    def check(self, n_features: int) -> str | None:
        """Why this layout cannot cut ``n_features`` rows (``None``: it can)."""
        return None

    def norms(self, E: Array, L: int, d: int) -> Array:
        """``(B, L, K)`` norms of each block of the rows of ``E`` ``(B, K, M)``."""
        return block_norms(E, L, d)

    def fro(self, A: Array, L: int) -> Array:
        """``(B, L)`` Frobenius norms of each block's rows of ``A`` ``(B, M, N)``."""
        B = A.shape[0]
        f = A.reshape(B, L, -1)
        out: Array = np.sqrt(np.einsum("blj,blj->bl", f, f))
        return out

    def prepare(self, dQ: Array) -> Array | None:
        """``D`` ``(B, K, N*N)``: the outer products ``dq_k dq_k^T`` the block solve sums."""
        B, K, N = dQ.shape
        D: Array = (dQ[:, :, :, None] * dQ[:, :, None, :]).reshape(B, K, N * N)
        return D

    def solve(
        self, dQ: Array, dS: Array, D: Array | None, W: Array, d: int, rcond: float
    ) -> tuple[Array, IntArray | None, Array | None]:
        """Every block's weighted solve from ``W`` ``(B, L, K)``: ``(J, rank, cond)``."""
        assert D is not None
        B, _K, N = dQ.shape
        M = dS.shape[2]
        L = M // d
        G = (W @ D).reshape(B * L, N, N)
        WS = dS * np.repeat(np.swapaxes(W, 1, 2), d, axis=2)  # (B, K, M): w_kl on block l
        Rt = (np.swapaxes(WS, 1, 2) @ dQ).reshape(B * L, d, N)  # R^T of every block
        J: Array = np.swapaxes(_solve_small(G, np.swapaxes(Rt, 1, 2), rcond), 1, 2)
        return np.ascontiguousarray(J).reshape(B, M, N), None, None

    def diagnostics(self, D: Array | None, W: Array, rcond: float) -> tuple[IntArray, Array]:
        """Rank and ``cond`` ``(B, L)`` of each block's last solve, from its weights ``W``."""
        assert D is not None
        B, L, _K = W.shape
        N = round(D.shape[2] ** 0.5)
        G = (W @ D).reshape(B * L, N, N)
        lam = np.linalg.eigvalsh(G)
        lmax = lam[:, -1]
        rank = (lam > (rcond * rcond) * lmax[:, None]).sum(axis=1).astype(np.int64)
        ratio = np.divide(lmax, lam[:, 0], out=np.full_like(lmax, np.inf), where=rank == N)
        return rank.reshape(B, L), np.sqrt(ratio).reshape(B, L)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class PairLayout(Layout):
    """One weight per neighbour (the paper): a single block of all ``M`` rows."""

    name = "pair"
    blocked = False

    def width(self, n_features: int) -> int:
        return n_features

    def norms(self, E: Array, L: int, d: int) -> Array:
        e: Array = np.sqrt(np.einsum("bkm,bkm->bk", E, E))
        return e[:, None, :]

    def fro(self, A: Array, L: int) -> Array:
        out: Array = np.sqrt(np.einsum("bmn,bmn->b", A, A))
        return out[:, None]

    def prepare(self, dQ: Array) -> Array | None:
        return None

    def solve(
        self, dQ: Array, dS: Array, D: Array | None, W: Array, d: int, rcond: float
    ) -> tuple[Array, IntArray | None, Array | None]:
        J, rank, cond = wls(dQ, dS, W[:, 0, :], rcond)
        return J, rank[:, None], cond[:, None]


class BlockLayout(Layout):
    """Blocks of a fixed width ``d`` (``marker``: 2, ``feature``: 1)."""

    def __init__(self, name: str, d: int, unit: str) -> None:
        self._name = name
        self.d = d
        self.unit = unit

    @property
    def name(self) -> str:  # type: ignore[override]
        return self._name

    def width(self, n_features: int) -> int:
        return self.d

    def check(self, n_features: int) -> str | None:
        if n_features % self.d != 0:
            return (
                f"'{self._name}' needs the features in groups of {self.d} ({self.unit}), "
                f"got {n_features}"
            )
        return None

    def __repr__(self) -> str:
        return f"BlockLayout({self._name!r}, d={self.d})"


#: the block layouts by ``weighting`` name; ``WEIGHTINGS`` and the CLI choices follow
LAYOUTS: dict[str, Layout] = {
    "pair": PairLayout(),
    "marker": BlockLayout("marker", 2, "(u, v) pairs"),
    "feature": BlockLayout("feature", 1, "single features"),
}


def _solve_small(G: Array, R: Array, rcond: float) -> Array:
    """``G^+ R`` for many tiny systems ``G`` ``(n, N, N)``, ``R`` ``(n, N, d)``.

    The eigen pseudo-inverse keeps every eigenvalue of a ``G`` with
    ``tr(G) ||G^-1||_F < SAFE_COND / rcond**2``: that product bounds ``lam_max / lam_min``
    from above, so there the pseudo-inverse is the inverse, and ``G^-1 R`` (LU) is the
    same solution to rounding at a fraction of the cost.  A nearly singular ``G`` gives a
    computed inverse of huge norm whatever its signs, so it fails the test.  The other
    systems (and every system of a stack with an exactly singular one) take the eigen
    pseudo-inverse.
    """
    try:
        Gi = np.linalg.inv(G)
    except np.linalg.LinAlgError:
        return _eig_solve(G, R, rcond)
    with np.errstate(over="ignore", invalid="ignore"):
        gi = np.sqrt(np.einsum("nij,nij->n", Gi, Gi))  # ||G^-1||_F >= 1 / lam_min
        bound = np.trace(G, axis1=1, axis2=2) * gi
        X: Array = Gi @ R
    slow = ~(bound < SAFE_COND / (rcond * rcond))
    if slow.any():
        X[slow] = _eig_solve(G[slow], R[slow], rcond)
    return X


def _eig_solve(G: Array, R: Array, rcond: float) -> Array:
    """The eigen pseudo-inverse of :func:`solve_normal`, its products by broadcasting
    (numpy's stacked matmul is slow on ``(N, N) @ (N, d)``)."""
    lam, V = np.linalg.eigh(G)
    keep = lam > (rcond * rcond) * lam[:, -1:]
    inv = np.divide(1.0, lam, out=np.zeros_like(lam), where=keep)
    T = (V[:, :, :, None] * R[:, :, None, :]).sum(axis=1) * inv[:, :, None]  # (n, N, d)
    X: Array = (V[:, :, :, None] * T[:, None, :, :]).sum(axis=2)  # (n, N, d)
    return X


def merge(fb: Fit, B: int, L: int, d: int, flags0: IntArray, skip: BoolArray) -> Fit:
    """One :class:`Fit` per query from the :class:`Fit` of its ``L`` blocks (module doc)."""
    N = fb.J.shape[2]
    M = L * d
    n_in = fb.n_inliers.reshape(B, L)
    ok = ~skip[:, None] & (n_in >= min_inliers(N))
    rows_ok = np.repeat(ok, d, axis=1)
    J = fb.J.reshape(B, M, N).copy()
    J[~rows_ok] = np.nan
    bflags = np.where(ok, fb.flags.reshape(B, L), 0)
    flags = flags0 | np.bitwise_or.reduce(bflags, axis=1, initial=0)
    flags[~skip & ~ok.all(axis=1)] |= F_ROWS_UNESTIMATED
    any_ok = ok.any(axis=1)
    n_ok = np.maximum(ok.sum(axis=1), 1)
    K = fb.weights.shape[1]
    w = np.where(ok[..., None], fb.weights.reshape(B, L, K), 0.0).sum(axis=1) / n_ok[:, None]
    cond = np.where(ok, fb.cond.reshape(B, L), -np.inf).max(axis=1, initial=-np.inf)
    rank = np.where(ok, fb.rank.reshape(B, L), N).min(axis=1, initial=N)
    n_inliers = np.where(ok, n_in, np.iinfo(np.int64).max).min(axis=1)
    return Fit(
        J=J,
        iterations=fb.iterations.reshape(B, L).max(axis=1, initial=0).astype(np.int64),
        converged=np.asarray(
            any_ok & np.where(ok, fb.converged.reshape(B, L), True).all(axis=1), dtype=bool
        ),
        status=status_from_flags(flags),
        sigma=np.median(fb.sigma.reshape(B, L), axis=1) if L else np.full(B, np.nan),
        n_inliers=np.where(any_ok, n_inliers, 0).astype(np.int64),
        cond=np.where(any_ok, cond, np.nan),
        weights=w,
        flags=flags.astype(np.int64),
        rank=np.where(any_ok, rank, 0).astype(np.int64),
        rows_ok=rows_ok,
    )

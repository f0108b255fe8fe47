"""Joint-space neighbour search for the visual-motor memory (step A.2).

:class:`GrowingIndex` serves a memory that grows by one pair a step (A.7) as well as a
static one (:meth:`LocalJacobianEstimator.fit` extends it with every row, then rebuilds):
a k-d tree (``scipy.spatial.cKDTree``) over the older rows plus brute force over a buffer
of recent appends, merged, with preallocated storage and a rebuild every
``rebuild_every`` appends.  Small k-nearest searches before any tree is built are
exhaustive instead (no scipy import), with the same result.

Distances used to rank neighbours are always recomputed the same way
(``sqrt(sum((q_c - q_p)**2))`` in numpy) and ties are broken by the lower memory
index, so the index returns exactly what a brute-force search returns.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import numpy as np

from vmj._types import Array, BoolArray, IntArray
from vmj.errors import VmjError
from vmj.estimation.params import ESTIMATOR_CONSTRAINTS, check_k
from vmj.estimation.result import SEARCH_SLACK
from vmj.params import check

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

__all__ = ["GrowingIndex"]


#: queries one threaded tree search takes at a time: a held signal waits one block at most
QUERY_BLOCK = 1 << 14
_HELD = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
#: batches of at most this many queries (a servo loop's one) are searched in the calling
#: thread (the same neighbours: threads only share out the queries)
SERIAL_QUERIES = 4


@contextmanager
def _threads_finish() -> Iterator[Callable[[], bool]]:
    """Signals that end a command are held while scipy's query threads run, then delivered.

    ``tree.query(..., workers=-1)`` waits for its threads in the main thread; an interrupt
    there leaves them running into the interpreter's shutdown, which crashes the process
    (a segmentation fault after "vmj: interrupted").  Here a signal only notes itself; the
    block in progress finishes, and the signal is raised again once the handlers in force
    before are back (so Ctrl-C is still a ``KeyboardInterrupt``).  Yields ``held()``:
    whether a signal is waiting (the caller stops between blocks).
    """
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return
    caught: list[int] = []
    previous = {s: signal.getsignal(s) for s in _HELD}
    held = [s for s, h in previous.items() if h not in (signal.SIG_IGN, None)]
    for s in held:
        signal.signal(s, lambda signum, frame: caught.append(signum))
    try:
        yield lambda: bool(caught)
    finally:
        for s in held:
            signal.signal(s, previous[s])
        if caught:
            signal.raise_signal(caught[0])


def _in_blocks(n: int, query: Callable[[slice], None]) -> None:
    """``query(rows)`` over ``range(n)`` in blocks of :data:`QUERY_BLOCK`, signals held
    (:func:`_threads_finish`); the rest after a handler that returned (did not raise)."""
    done = 0
    with _threads_finish() as held:
        while done < n and not held():
            query(slice(done, min(done + QUERY_BLOCK, n)))
            done = min(done + QUERY_BLOCK, n)
    if done < n:
        query(slice(done, n))


#: points per leaf of the k-d tree: searches of k = 200 in 4-7 joints visit fewer nodes
#: than at scipy's 16 (the same neighbours: the leaf size only shapes the tree)
LEAF_SIZE = 32


def _tree(points: Array) -> Any:
    """A ``scipy.spatial.cKDTree`` over ``points`` (scipy imported here, on first use)."""
    from scipy.spatial import cKDTree

    return cKDTree(points, balanced_tree=False, leafsize=LEAF_SIZE)


def _as_queries(q_c: Array, n_dims: int) -> Array:
    q_c = np.asarray(q_c, dtype=np.float64)
    if q_c.ndim == 1:
        q_c = q_c[None, :]
    if q_c.ndim != 2 or q_c.shape[1] != n_dims:
        raise VmjError(f"queries must be (B, {n_dims}) joint rows, got shape {q_c.shape}.")
    if not np.all(np.isfinite(q_c)):
        raise VmjError("queries contain NaN or infinite joint values.")
    return q_c


def _dist(q_c: Array, pts: Array, idx: IntArray) -> Array:
    """``||q_c[b] - pts[idx[b, j]]||`` ``(B, J)`` computed one canonical way."""
    d = q_c[:, None, :] - pts[idx]
    dist: Array = np.sqrt(np.einsum("bjn,bjn->bj", d, d))
    return dist


def _select(idx: IntArray, dist: Array, k: int) -> tuple[IntArray, Array]:
    """The ``k`` smallest per row by (distance, index), sorted."""
    if idx.shape[0] == 1:  # one query (a servo frame's): the same order without the 2-D calls
        one = np.lexsort((idx[0], dist[0]))[:k]
        return idx[:, one], dist[:, one]
    order = np.lexsort((idx, dist), axis=-1)[:, :k]
    return np.take_along_axis(idx, order, 1), np.take_along_axis(dist, order, 1)


def _pad(lists: list[IntArray], max_k: int | None) -> tuple[IntArray, BoolArray]:
    if max_k is not None:
        lists = [a[:max_k] for a in lists]
    width = max((len(a) for a in lists), default=0)
    idx = np.full((len(lists), width), -1, dtype=np.int64)
    for b, a in enumerate(lists):
        idx[b, : len(a)] = a
    return idx, idx >= 0


def _check_k(k: int, size: int) -> int:
    # a search needs no more than one neighbour; a fit needs N (checked by the estimator)
    check_k(k, 1, size)
    return int(k)


def _check_r(r: float) -> float:
    check("radius", r, [c for c in ESTIMATOR_CONSTRAINTS["radius"] if c is not None])
    return float(r)


#: a k-nearest search of B queries in P rows, before any tree is built, is exhaustive (no
#: tree) up to B * P distances and P rows: below these, numpy does it faster than importing
#: scipy.spatial and building the tree (a one-shot ``vmj estimate`` of a 2,000-pair memory)
BRUTE_MAX_WORK = 1 << 23
BRUTE_MAX_ROWS = 1 << 12
#: queries per block of an exhaustive search (bounds its temporary arrays)
BRUTE_BLOCK = 256


def _brute(n_queries: int, n_rows: int) -> bool:
    """Whether a k-nearest search before any tree exists is exhaustive (see BRUTE_MAX_*)."""
    return n_rows <= BRUTE_MAX_ROWS and n_queries * n_rows <= BRUTE_MAX_WORK


def _brute_candidates(pts: Array, q_c: Array, kk: int) -> IntArray:
    """Every row of ``pts`` at most the ``kk``-th smallest distance from each query (with
    :data:`~vmj.estimation.result.SEARCH_SLACK`), in increasing row order, padded with
    -1: ``(B, W)``, ``W >= kk``.

    An exhaustive search in blocks of queries; :mod:`vmj.estimation._kernel_search` is
    the same search compiled."""
    blocks = []
    for lo in range(0, len(q_c), BRUTE_BLOCK):
        q = q_c[lo : lo + BRUTE_BLOCK]
        if kk >= len(pts):
            blocks.append(np.broadcast_to(np.arange(len(pts), dtype=np.int64), (len(q), len(pts))))
            continue
        d = q[:, None, :] - pts[None, :, :]
        d2 = np.einsum("bpn,bpn->bp", d, d)
        t = np.partition(d2, kk - 1, axis=1)[:, kk - 1]
        keep = d2 <= (t + SEARCH_SLACK * t)[:, None]
        count = keep.sum(axis=1)
        order = np.argsort(~keep, axis=1, kind="stable")[:, : int(count.max())]
        blocks.append(np.where(np.arange(order.shape[1]) < count[:, None], order, -1))
    width = max((b.shape[1] for b in blocks), default=kk)
    out = np.full((len(q_c), width), -1, dtype=np.int64)
    lo = 0
    for b in blocks:
        out[lo : lo + b.shape[0], : b.shape[1]] = b
        lo += b.shape[0]
    return out


class GrowingIndex:
    """Neighbour search over a memory that grows by appends (the servo loop, A.7).

    Rows live in preallocated storage (capacity doubles when full).  The first
    ``n_tree`` rows are in a k-d tree; the rest (at most ``rebuild_every``) are
    searched by brute force and merged, and the tree is rebuilt once the buffer
    reaches ``rebuild_every`` rows.  Results equal a brute-force search.
    """

    def __init__(self, n_dims: int, capacity: int = 1024, rebuild_every: int = 1024) -> None:
        if int(n_dims) != n_dims or n_dims < 1:
            raise VmjError(f"n_dims must be a positive integer, got {n_dims!r}.")
        if rebuild_every < 1:
            raise VmjError(f"rebuild_every must be >= 1, got {rebuild_every!r}.")
        self._n_dims = int(n_dims)
        self.rebuild_every = int(rebuild_every)
        self._data = np.empty((max(int(capacity), 1), self._n_dims))
        self._size = 0
        self._n_tree = 0
        self._tree_: cKDTree | None = None
        self.n_rebuilds = 0

    @property
    def size(self) -> int:
        return self._size

    @property
    def n_dims(self) -> int:
        return self._n_dims

    @property
    def n_tree(self) -> int:
        """Rows covered by the tree (the rest are in the brute-force buffer)."""
        return self._n_tree

    @property
    def data(self) -> Array:
        """A read-only view of the stored rows ``(size, N)``."""
        v = self._data[: self._size]
        v.flags.writeable = False
        return v

    def extend(self, q_rows: Array) -> None:
        """Append rows ``(b, N)`` (or one row ``(N,)``)."""
        q_rows = np.asarray(q_rows, dtype=np.float64)
        if q_rows.ndim == 1:
            q_rows = q_rows[None, :]
        if q_rows.ndim != 2 or q_rows.shape[1] != self._n_dims:
            raise VmjError(f"rows to append must be (b, {self._n_dims}), got {q_rows.shape}.")
        if not np.isfinite(q_rows).all():
            raise VmjError("rows to append contain NaN or infinite joint values.")
        b = q_rows.shape[0]
        need = self._size + b
        if need > self._data.shape[0]:
            cap = self._data.shape[0]
            while cap < need:
                cap *= 2
            new = np.empty((cap, self._n_dims))
            new[: self._size] = self._data[: self._size]
            self._data = new
        self._data[self._size : need] = q_rows
        self._size = need
        if self._size - self._n_tree >= self.rebuild_every:
            self.rebuild()

    def rebuild(self) -> None:
        """Put every stored row in the tree (empties the buffer)."""
        if self._size == 0:
            return
        # the tree itself is built on first need (_tree); rows below n_tree never change
        self._tree_ = None
        self._n_tree = self._size
        self.n_rebuilds += 1

    @property
    def _tree(self) -> cKDTree | None:
        """The k-d tree over the first ``n_tree`` rows (built here on first use)."""
        if self._tree_ is None and self._n_tree > 0:
            # a view, not a copy: rows below n_tree are never written again (appends go
            # after size; a larger storage is a new array), and the distances that rank
            # the tree's candidates then read the rows the search has just brought in
            self._tree_ = _tree(self._data[: self._n_tree])
        return self._tree_

    def _candidates(self, q_c: Array, k: int, compiled: bool = False) -> IntArray:
        B = len(q_c)
        parts = []
        if self._n_tree > 0:
            # one extra, so that a tie at the k-th place is resolved by index as in brute
            # force (the tree breaks ties its own way)
            kk = min(k + 1, self._n_tree)
            if self._tree_ is None and _brute(B, self._n_tree) and compiled:
                from vmj.estimation import _kernel_search

                parts.append(_kernel_search.candidates(self._data[: self._n_tree], q_c, kk))
            elif self._tree_ is None and _brute(B, self._n_tree):
                parts.append(_brute_candidates(self._data[: self._n_tree], q_c, kk))
            else:
                tree = self._tree
                assert tree is not None
                it = np.empty((B, kk), dtype=np.int64)

                def knn_rows(rows: slice, workers: int = -1) -> None:
                    _, found = tree.query(q_c[rows], k=kk, workers=workers)
                    it[rows] = np.asarray(found, dtype=np.int64).reshape(-1, kk)

                if B <= SERIAL_QUERIES:  # no threads to start, no signals to hold
                    knn_rows(slice(0, B), workers=1)
                else:
                    _in_blocks(B, knn_rows)
                parts.append(it)
        if self._size > self._n_tree:
            buf = np.arange(self._n_tree, self._size, dtype=np.int64)
            parts.append(np.broadcast_to(buf, (B, buf.size)))
        return np.ascontiguousarray(np.concatenate(parts, axis=1))

    def knn(self, q_c: Array, k: int, compiled: bool = False) -> tuple[IntArray, Array]:
        """``(idx, dist)`` ``(B, k)`` of the ``k`` nearest stored rows, nearest first.

        ``compiled``: an exhaustive search finds its candidates in the compiled kernel
        (:mod:`vmj.estimation._kernel_search`, numba); the same neighbours either way."""
        return self.knn_checked(_as_queries(q_c, self._n_dims), _check_k(k, self._size), compiled)

    def knn_checked(self, q_c: Array, k: int, compiled: bool = False) -> tuple[IntArray, Array]:
        """:meth:`knn` of queries already checked: finite float64 rows ``(B, N)`` and an
        integer ``1 <= k <= size`` (the estimator's own checks)."""
        idx, dist = self.ranked(q_c, k, compiled)
        return _select(idx, dist, k)

    def ranked(self, q_c: Array, k: int, compiled: bool = False) -> tuple[IntArray, Array]:
        """The candidates of :meth:`knn_checked` and their canonical distances ``(B, W)``,
        ``W >= k``: each query's ``k`` nearest are its ``k`` smallest by (distance, row)
        (an exhaustive search's padding: row -1 at distance inf)."""
        idx = self._candidates(q_c, k, compiled)
        dist = _dist(q_c, self._data, np.maximum(idx, 0))
        pad = idx < 0  # an exhaustive search's padding: never among the k nearest
        if pad.any():
            dist[pad] = np.inf
        return idx, dist

    def radius(self, q_c: Array, r: float, max_k: int | None = None) -> tuple[IntArray, BoolArray]:
        """Open ball ``||q_c - q_p|| < r`` of eq. (5): ``idx`` padded with -1 and ``valid``.

        Rows are sorted by distance, then index; with ``max_k`` only the ``max_k`` nearest
        are kept.  The width is the largest neighbourhood (after ``max_k``).  The tree
        covers the first ``n_tree`` rows, the buffer is searched exhaustively.
        """
        q_c = _as_queries(q_c, self._n_dims)
        r = _check_r(r)
        if self._size == 0:
            return np.zeros((len(q_c), 0), dtype=np.int64), np.zeros((len(q_c), 0), dtype=bool)
        cand: list[list[int]] = [[] for _ in range(len(q_c))]
        tree = self._tree
        if self._n_tree > 0 and tree is not None:
            cand = []

            def ball_rows(rows: slice) -> None:
                cand.extend(list(c) for c in tree.query_ball_point(q_c[rows], r, workers=-1))

            _in_blocks(len(q_c), ball_rows)
        buf = np.arange(self._n_tree, self._size, dtype=np.int64)
        out = []
        for b in range(len(q_c)):
            c = np.concatenate([np.asarray(cand[b], dtype=np.int64), buf])
            d = _dist(q_c[b : b + 1], self._data, c[None, :])[0]
            keep = d < r
            c, d = c[keep], d[keep]
            out.append(c[np.lexsort((c, d))])
        return _pad(out, max_k)

"""Neighbour search: k-d tree and growing index against brute force; the open ball."""

from __future__ import annotations

import numpy as np
import pytest

from vmj.errors import ParameterError, VmjError
from vmj.estimation.neighbours import GrowingIndex, NeighbourIndex, brute_knn, brute_radius


def _brute_knn_numpy(pts: np.ndarray, q: np.ndarray, k: int) -> np.ndarray:
    """An independent brute force: full distance matrix and a stable argsort."""
    d2 = ((q[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2)
    return np.argsort(d2, axis=1, kind="stable")[:, :k]


def test_knn_matches_brute_force_and_is_sorted() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(3000, 4))
    q = rng.uniform(-1, 1, size=(200, 4))
    index = NeighbourIndex(pts)
    idx, dist = index.knn(q, 50)
    assert idx.shape == (200, 50) and idx.dtype == np.int64
    np.testing.assert_array_equal(idx, _brute_knn_numpy(pts, q, 50))
    np.testing.assert_allclose(dist, np.linalg.norm(q[:, None, :] - pts[idx], axis=2), rtol=1e-15)
    assert (np.diff(dist, axis=1) >= 0).all()
    idx2, dist2 = index.knn(q, 50)  # deterministic
    np.testing.assert_array_equal(idx, idx2)
    np.testing.assert_array_equal(dist, dist2)
    i1, _ = index.knn(q[0], 1)  # one query as a 1-D row, k = 1
    assert i1.shape == (1, 1) and i1[0, 0] == idx[0, 0]


def test_knn_ties_are_broken_by_index() -> None:
    pts = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [3.0, 0.0]])
    idx, dist = NeighbourIndex(pts).knn(np.zeros((1, 2)), 3)
    np.testing.assert_array_equal(idx, [[0, 1, 2]])
    np.testing.assert_array_equal(dist, [[1.0, 1.0, 1.0]])


def test_radius_is_the_open_ball() -> None:
    # grid points at exactly representable distances 0.5, 1.0 from the origin
    pts = np.array([[0.5, 0.0], [0.0, -0.5], [0.25, 0.0], [1.0, 0.0], [0.0, 0.0], [0.3, 0.4]])
    index = NeighbourIndex(pts)
    idx, valid = index.radius(np.zeros((1, 2)), 0.5)
    # distance 0.5 (points 0, 1 and 5: 0.3-0.4-0.5) is NOT inside ||q_c - q_p|| < r
    assert sorted(idx[valid].tolist()) == [2, 4]
    idx, valid = index.radius(np.zeros((1, 2)), 0.5000001)
    np.testing.assert_array_equal(idx[0], [4, 2, 0, 1, 5])  # sorted by distance, then index


def test_radius_matches_brute_force_with_padding_and_max_k() -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, size=(2000, 4))
    q = rng.uniform(-1, 1, size=(60, 4))
    index = NeighbourIndex(pts)
    idx, valid = index.radius(q, 0.4)
    ref = brute_radius(pts, q, 0.4)
    assert idx.shape[1] == max(len(r) for r in ref)
    for b in range(len(q)):
        np.testing.assert_array_equal(idx[b][valid[b]], ref[b])
        assert (idx[b][~valid[b]] == -1).all()
    idx5, valid5 = index.radius(q, 0.4, max_k=5)
    assert idx5.shape[1] <= 5
    for b in range(len(q)):
        np.testing.assert_array_equal(idx5[b][valid5[b]], ref[b][:5])


def test_growing_index_equals_brute_force_at_every_step() -> None:
    rng = np.random.default_rng(2)
    n_dims, k = 4, 20
    index = GrowingIndex(n_dims, capacity=8, rebuild_every=256)
    start = rng.uniform(-1, 1, size=(500, n_dims))
    index.extend(start)  # batch append: beyond rebuild_every -> tree
    assert index.n_tree == 500
    walk = start[-1] + np.cumsum(rng.normal(0, 0.02, size=(2500, n_dims)), axis=0)
    for step, row in enumerate(walk):
        index.extend(row)
        if step % 3 == 0:
            q = row[None, :] + rng.normal(0, 0.05, size=(2, n_dims))
            idx, _ = index.knn(q, k)
            np.testing.assert_array_equal(idx, _brute_knn_numpy(index.data, q, k))
    assert index.size == 3000
    assert index.n_rebuilds >= 10  # the buffer path and the rebuilds were both exercised
    assert 0 < index.size - index.n_tree < 256
    np.testing.assert_array_equal(index.data, np.vstack([start, walk]))


def test_growing_index_radius_and_pure_buffer() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1, 1, size=(700, 3))
    index = GrowingIndex(3, rebuild_every=400)
    index.extend(pts[:100])  # buffer only, no tree yet
    assert index.n_tree == 0
    q = rng.uniform(-1, 1, size=(10, 3))
    np.testing.assert_array_equal(index.knn(q, 7)[0], brute_knn(pts[:100], q, 7)[0])
    index.extend(pts[100:])
    idx, valid = index.radius(q, 0.3)
    ref = brute_radius(pts, q, 0.3)
    for b in range(len(q)):
        np.testing.assert_array_equal(idx[b][valid[b]], ref[b])


def test_growing_index_data_is_read_only_and_storage_preallocated() -> None:
    index = GrowingIndex(2, capacity=4)
    index.extend(np.ones((3, 2)))
    store = index._data
    index.extend(np.zeros((1, 2)))
    assert index._data is store  # no reallocation within capacity
    index.extend(np.zeros((1, 2)))
    assert index._data.shape[0] == 8  # doubled
    with pytest.raises(ValueError):
        index.data[0, 0] = 5.0


def test_bad_inputs_raise_vmj_error() -> None:
    with pytest.raises(VmjError):
        NeighbourIndex(np.zeros((0, 4)))
    with pytest.raises(VmjError, match="NaN"):
        NeighbourIndex(np.array([[0.0, np.nan]]))
    index = NeighbourIndex(np.zeros((5, 2)))
    with pytest.raises(ParameterError, match="k must be at most 5"):
        index.knn(np.zeros((1, 2)), 6)
    with pytest.raises(ParameterError, match="k must be an integer >= 1"):
        index.knn(np.zeros((1, 2)), 0)
    with pytest.raises(VmjError, match=r"\(B, 2\)"):
        index.knn(np.zeros((1, 3)), 2)
    with pytest.raises(ParameterError, match=r"radius must be a finite number > 0, got 0\.0"):
        index.radius(np.zeros((1, 2)), 0.0)
    grow = GrowingIndex(2)
    with pytest.raises(ParameterError, match="at most 0"):
        grow.knn(np.zeros((1, 2)), 1)
    with pytest.raises(VmjError):
        grow.extend(np.zeros((1, 3)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exhaustive_small_searches_equal_the_tree(
    seed: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Small k-nearest searches skip the tree (and the scipy import): same neighbours."""
    from vmj.estimation import neighbours

    rng = np.random.default_rng(seed)
    q = rng.uniform(-1, 1, (700, 4))
    q[350:400] = q[:50]  # exact duplicates: ties broken by the lower index either way
    q_c = np.vstack([rng.uniform(-1, 1, (300, 4)), q[:20]])
    small = neighbours.NeighbourIndex(q)
    assert len(q_c) * small.size <= neighbours.BRUTE_MAX_WORK
    idx_b, dist_b = small.knn(q_c, 57)
    assert small._tree_ is None  # no tree was built
    monkeypatch.setattr(neighbours, "BRUTE_MAX_WORK", 0)
    idx_t, dist_t = neighbours.NeighbourIndex(q).knn(q_c, 57)
    np.testing.assert_array_equal(idx_b, idx_t)
    np.testing.assert_array_equal(dist_b, dist_t)
    ref_idx, ref_dist = neighbours.brute_knn(q, q_c, 57)
    np.testing.assert_array_equal(idx_b, ref_idx)
    np.testing.assert_array_equal(dist_b, ref_dist)
    # the whole memory as neighbours
    np.testing.assert_array_equal(small.knn(q_c, 700)[0], neighbours.brute_knn(q, q_c, 700)[0])


def test_growing_index_small_searches_equal_the_tree(monkeypatch: pytest.MonkeyPatch) -> None:
    """The estimator's index too: exhaustive before a tree is needed, the same neighbours."""
    from vmj.estimation import neighbours

    rng = np.random.default_rng(7)
    q = rng.uniform(-1, 1, (1500, 4))
    q[700:760] = q[:60]
    q_c = rng.uniform(-1, 1, (200, 4))

    def search() -> tuple[np.ndarray, np.ndarray, bool]:
        index = neighbours.GrowingIndex(4, rebuild_every=1024)
        index.extend(q[:1100])  # 1024 in the tree (rebuilt at 1024), the rest in the buffer
        index.extend(q[1100:])
        idx, dist = index.knn(q_c, 80)
        return idx, dist, index._tree_ is None

    idx_b, dist_b, no_tree = search()
    assert no_tree
    monkeypatch.setattr(neighbours, "BRUTE_MAX_ROWS", 0)
    idx_t, dist_t, no_tree = search()
    assert not no_tree
    np.testing.assert_array_equal(idx_b, idx_t)
    np.testing.assert_array_equal(dist_b, dist_t)
    np.testing.assert_array_equal(idx_b, neighbours.brute_knn(q, q_c, 80)[0])

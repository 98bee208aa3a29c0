"""Tests of mcrender.geometry.kdtree: build invariants, k-NN and fixed-radius queries.

References are brute force over all points, with the squared distances computed by the
same float32 expression as the tree's leaves (`_distance2`; XLA contracts it into fused
multiply-adds, so a numpy expression differs in the last bit) and the tie rule applied
by `np.lexsort`: the smallest `(d^2, index)` pairs. Every point set has `N_POINTS` rows
and every query batch `N_QUERIES` points, so each query compiles once per `k` for all
sets (the tree's shapes depend only on its capacity).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcrender.geometry import build_kdtree, knn, radius_search
from mcrender.geometry.kdtree import MAX_LEAF_SIZE, _distance2

N_POINTS = 2048
N_QUERIES = 256
K = 8
MAX_COUNT = 32


# ----------------------------------------------------------------------------- point sets


def _uniform(rng):
    return rng.random((N_POINTS, 3))


def _clustered(rng):
    centers = rng.random((8, 3))
    pts = centers[rng.integers(0, 8, N_POINTS)] + 0.02 * rng.normal(size=(N_POINTS, 3))
    background = rng.random(N_POINTS) < 0.1
    pts[background] = rng.random((background.sum(), 3))
    return pts


def _duplicates(rng):
    """256 distinct points of a grid of step 1/8, each stored 8 times, shuffled: the
    squared distances to queries on a grid of step 1/16 are exact, and tie in crowds."""
    distinct = rng.integers(0, 9, (N_POINTS // 8, 3)) / 8.0
    return rng.permutation(np.repeat(distinct, 8, axis=0))


def _plane(rng):
    """Points on the plane z = 0.5 (photons lie on surfaces: one axis has no extent)."""
    xy = rng.random((N_POINTS, 2))
    return np.concatenate([xy, np.full((N_POINTS, 1), 0.5)], axis=1)


def _box_walls(rng):
    """Photon-like: uniform on the floor, ceiling, back and side walls of the unit box."""
    face = rng.integers(0, 5, N_POINTS)
    u, v = rng.random(N_POINTS), rng.random(N_POINTS)
    axis = np.array([1, 1, 2, 0, 0])[face]  # the wall's normal axis
    level = np.array([0.0, 1.0, 1.0, 0.0, 1.0])[face]
    pts = np.empty((N_POINTS, 3))
    for a in range(3):
        others = [b for b in range(3) if b != a]
        on = axis == a
        pts[on, a] = level[on]
        pts[on, others[0]] = u[on]
        pts[on, others[1]] = v[on]
    return pts


POINT_SETS = {
    "uniform": _uniform,
    "clustered": _clustered,
    "duplicates": _duplicates,
    "plane": _plane,
    "box_walls": _box_walls,
}


def _queries(rng, points):
    """Half near the points (stored points jittered, some exactly on a point), half
    uniform in a box around them."""
    half = N_QUERIES // 2
    near = points[rng.integers(0, len(points), half)]
    near[half // 4 :] += 0.01 * rng.normal(size=(half - half // 4, 3))
    lo, hi = points.min(axis=0) - 0.2, points.max(axis=0) + 0.2
    return np.concatenate([near, lo + (hi - lo) * rng.random((N_QUERIES - half, 3))])


def _grid_queries(rng):
    return rng.integers(-2, 19, (N_QUERIES, 3)) / 16.0


@jax.jit
def _all_distance2(points, queries):
    """`(q, n)` squared distances, the tree's own float32 expression."""
    p = points.T
    return jax.vmap(lambda q: _distance2(p[0], p[1], p[2], q[0], q[1], q[2]))(queries)


def _reference_knn(points, queries, k, valid=None):
    """The k smallest `(d^2, index)` pairs of each query (brute force), valid rows only."""
    d2 = np.array(_all_distance2(jnp.asarray(points, jnp.float32), jnp.asarray(queries)))
    if valid is not None:
        d2[:, ~valid] = np.inf
    index = np.arange(d2.shape[1])
    order = np.stack([np.lexsort((index, row))[:k] for row in d2])
    return order, np.take_along_axis(d2, order, axis=1)


@pytest.fixture(scope="module", params=list(POINT_SETS))
def point_set(request):
    rng = np.random.default_rng(list(POINT_SETS).index(request.param))
    points = POINT_SETS[request.param](rng).astype(np.float32)
    queries = _grid_queries(rng) if request.param == "duplicates" else _queries(rng, points)
    tree = build_kdtree(points)
    return request.param, points, queries.astype(np.float32), tree


# ----------------------------------------------------------------------------- build


def test_build_invariants(point_set):
    """Every point is in exactly one leaf slot; leaves are balanced; boxes are tight and
    nested (a child's box inside its parent's)."""
    _, points, _, tree = point_set
    index = np.asarray(tree.leaf_index)
    used = index[index >= 0]
    assert np.array_equal(np.sort(used), np.arange(N_POINTS))
    per_leaf = (index >= 0).sum(axis=1)
    assert per_leaf.max() - per_leaf.min() <= 1
    assert int(tree.num_points) == N_POINTS
    box = np.asarray(tree.node_box).reshape(-1, 2, 3, 2)  # (row, lo/hi, axis, child)
    lo, hi = box[:, 0].transpose(0, 2, 1), box[:, 1].transpose(0, 2, 1)  # (row, child, 3)
    node_lo, node_hi = lo.reshape(-1, 3), hi.reshape(-1, 3)  # node ids 0 ... 2L - 1
    num_leaves = tree.num_leaves
    leaf_pts = np.asarray(tree.leaf_points).reshape(num_leaves, 3, -1)
    for j in range(num_leaves):
        p = leaf_pts[j][:, index[j] >= 0].T
        assert np.array_equal(p, points[index[j][index[j] >= 0]])
        assert np.array_equal(node_lo[num_leaves + j], p.min(axis=0))
        assert np.array_equal(node_hi[num_leaves + j], p.max(axis=0))
    parent = np.arange(2, 2 * num_leaves) // 2
    assert np.all(node_lo[2:] >= node_lo[parent]) and np.all(node_hi[2:] <= node_hi[parent])
    assert np.isinf(node_lo[0]).all() and np.array_equal(node_lo[1], points.min(axis=0))


def test_build_errors():
    good = np.zeros((10, 3), np.float32)
    with pytest.raises(ValueError, match="`points` must have shape"):
        build_kdtree(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="`points` must have shape"):
        build_kdtree(np.zeros((0, 3)))
    bad = good.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="row 3"):
        build_kdtree(bad)
    bad[3, 1] = 1e30
    with pytest.raises(ValueError, match="finite"):
        build_kdtree(bad)
    with pytest.raises(ValueError, match="`valid`"):
        build_kdtree(good, np.ones(9, bool))
    with pytest.raises(ValueError, match="`valid`"):
        build_kdtree(good, np.ones(10, np.int32))
    with pytest.raises(ValueError, match="`leaf_size`"):
        build_kdtree(good, leaf_size=MAX_LEAF_SIZE + 1)
    with pytest.raises(ValueError, match="`leaf_size`"):
        build_kdtree(good, leaf_size=0)
    bad[3, 1] = np.nan  # an invalid row may hold anything
    assert int(build_kdtree(bad, np.arange(10) != 3).num_points) == 9


# ----------------------------------------------------------------------------- k-NN


def test_knn_matches_brute_force(point_set):
    """The exact k nearest neighbours, sorted, ties to the smaller index; `radius` is
    the k-th distance."""
    name, points, queries, tree = point_set
    got = knn(tree, queries, K)
    want_index, want_d2 = _reference_knn(points, queries, K)
    np.testing.assert_array_equal(np.asarray(got.index), want_index)
    np.testing.assert_array_equal(np.asarray(got.distance2), want_d2)
    np.testing.assert_array_equal(np.asarray(got.radius), np.sqrt(want_d2[:, -1]))
    if name == "duplicates":  # the tie rule is exercised: equal distances in most lists
        assert np.mean(np.any(np.diff(want_d2, axis=1) == 0, axis=1)) > 0.9


def test_knn_tie_rule():
    """Six points at distance 1 around the query (axes, shuffled indices) and copies of
    one point at distance 2: the k nearest take the six by ascending index, then the
    copies by ascending index."""
    rng = np.random.default_rng(11)
    points = 100.0 + rng.random((N_POINTS, 3))  # far from the query
    slots = rng.permutation(N_POINTS)
    around, copies = slots[:6], slots[6:12]
    points[around] = np.concatenate([np.eye(3), -np.eye(3)])
    points[copies] = (2.0, 0.0, 0.0)
    queries = np.zeros((N_QUERIES, 3), np.float32)
    got = np.asarray(knn(build_kdtree(points.astype(np.float32)), queries, K).index)
    want = np.concatenate([np.sort(around), np.sort(copies)[: K - 6]])
    assert np.all(got == want)


def test_knn_k_equal_one(point_set):
    _, points, queries, tree = point_set
    got = knn(tree, queries, 1)
    want_index, want_d2 = _reference_knn(points, queries, 1)
    np.testing.assert_array_equal(np.asarray(got.index), want_index)
    np.testing.assert_array_equal(np.asarray(got.distance2), want_d2)


def test_knn_k_equal_number_of_points():
    """k = n: every point, in the order of distance (a tree of 40 points, 3 leaves)."""
    rng = np.random.default_rng(5)
    points = rng.random((40, 3)).astype(np.float32)
    queries = rng.random((16, 3)).astype(np.float32)
    tree = build_kdtree(points, leaf_size=16)
    got = knn(tree, queries, 40)
    want_index, want_d2 = _reference_knn(points, queries, 40)
    np.testing.assert_array_equal(np.asarray(got.index), want_index)
    np.testing.assert_array_equal(np.asarray(got.distance2), want_d2)


def test_knn_far_queries():
    """Queries 1e6 away from every point (the walk must reach the far leaves)."""
    rng = np.random.default_rng(3)
    points = rng.random((N_POINTS, 3)).astype(np.float32)
    direction = rng.normal(size=(N_QUERIES, 3))
    queries = 1e6 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    queries = queries.astype(np.float32)
    got = knn(build_kdtree(points), queries, K)
    want_index, want_d2 = _reference_knn(points, queries, K)
    np.testing.assert_array_equal(np.asarray(got.index), want_index)
    np.testing.assert_array_equal(np.asarray(got.distance2), want_d2)


def test_knn_with_padding():
    """A fixed-capacity array with invalid rows (NaN there) gives the neighbours among the
    valid rows, as row indices of the full array."""
    rng = np.random.default_rng(4)
    points = rng.random((N_POINTS, 3)).astype(np.float32)
    valid = rng.random(N_POINTS) < 0.6
    points[~valid] = np.nan
    queries = _queries(rng, points[valid]).astype(np.float32)
    tree = build_kdtree(points, valid)
    assert int(tree.num_points) == valid.sum()
    got = knn(tree, queries, K)
    want_index, want_d2 = _reference_knn(np.nan_to_num(points), queries, K, valid)
    np.testing.assert_array_equal(np.asarray(got.index), want_index)
    np.testing.assert_array_equal(np.asarray(got.distance2), want_d2)


def test_knn_fewer_points_than_k_under_jit():
    """Inside `jit` the number of stored points is not known: past it, index -1, distance
    inf, and `radius` inf."""
    rng = np.random.default_rng(6)
    points = rng.random((N_POINTS, 3)).astype(np.float32)
    valid = np.zeros(N_POINTS, bool)
    valid[rng.choice(N_POINTS, 5, replace=False)] = True
    queries = rng.random((N_QUERIES, 3)).astype(np.float32)
    tree = build_kdtree(points, valid)
    got = jax.jit(lambda t, q: knn(t, q, K))(tree, queries)
    want_index, _ = _reference_knn(points, queries, 5, valid)
    index = np.asarray(got.index)
    np.testing.assert_array_equal(index[:, :5], want_index)
    assert np.all(index[:, 5:] == -1) and np.all(np.isinf(np.asarray(got.distance2)[:, 5:]))
    assert np.all(np.isinf(np.asarray(got.radius)))


def test_knn_vmapped_single_queries(point_set):
    """One query per call under `vmap` (how per-sample kernels call it) equals the batch."""
    _, _, queries, tree = point_set
    batched = knn(tree, queries, K)
    vmapped = jax.vmap(lambda q: knn(tree, q, K))(queries)
    np.testing.assert_array_equal(np.asarray(vmapped.index), np.asarray(batched.index))
    np.testing.assert_array_equal(np.asarray(vmapped.distance2), np.asarray(batched.distance2))


def test_knn_errors():
    points = np.random.default_rng(0).random((20, 3)).astype(np.float32)
    tree = build_kdtree(points, np.arange(20) < 12)
    q = np.zeros((4, 3), np.float32)
    with pytest.raises(ValueError, match="`k` must be an int >= 1"):
        knn(tree, q, 0)
    with pytest.raises(ValueError, match="`k` must be an int >= 1"):
        knn(tree, q, 2.0)
    with pytest.raises(ValueError, match="capacity of 20"):
        knn(tree, q, 21)
    with pytest.raises(ValueError, match="exceeds the 12 points stored"):
        knn(tree, q, 13)
    with pytest.raises(ValueError, match=r"`query` must have shape \(..., 3\)"):
        knn(tree, np.zeros((4, 2)), 3)


# ----------------------------------------------------------------------------- radius


def _reference_ball(points, queries, radius):
    d2 = np.asarray(_all_distance2(jnp.asarray(points), jnp.asarray(queries)))
    return d2 <= np.float32(radius) ** 2, d2


def test_radius_search_matches_brute_force(point_set):
    """Exact counts; the listed points are exactly the points within r (no overflow),
    each once, with their squared distances; unused entries are -1 and inf."""
    name, points, queries, tree = point_set
    radius = 0.125 if name == "duplicates" else 0.06
    got = radius_search(tree, queries, radius, MAX_COUNT)
    inside, d2 = _reference_ball(points, queries, radius)
    count = np.asarray(got.count)
    np.testing.assert_array_equal(count, inside.sum(axis=1))
    assert count.max() > 4, "the radius should find several points"
    index, dist = np.asarray(got.index), np.asarray(got.distance2)
    for a in np.nonzero(count <= MAX_COUNT)[0]:
        listed = index[a, : count[a]]
        np.testing.assert_array_equal(np.sort(listed), np.nonzero(inside[a])[0])
        np.testing.assert_array_equal(dist[a, : count[a]], d2[a, listed])
        assert np.all(index[a, count[a] :] == -1) and np.all(np.isinf(dist[a, count[a] :]))
    np.testing.assert_array_equal(np.asarray(got.overflow), count > MAX_COUNT)


def test_radius_search_overflow_and_per_query_radius():
    """Per-query radii; more points than `max_count` within r: all counted, `overflow`
    set, and the listed ones are distinct points within r."""
    rng = np.random.default_rng(8)
    points = rng.random((N_POINTS, 3)).astype(np.float32)
    queries = rng.random((N_QUERIES, 3)).astype(np.float32)
    radius = np.where(np.arange(N_QUERIES) % 2 == 0, 0.3, 0.05).astype(np.float32)
    got = radius_search(build_kdtree(points), queries, radius, MAX_COUNT)
    d2 = np.asarray(_all_distance2(jnp.asarray(points), jnp.asarray(queries)))
    inside = d2 <= radius[:, None] ** 2
    count = np.asarray(got.count)
    np.testing.assert_array_equal(count, inside.sum(axis=1))
    overflow = np.asarray(got.overflow)
    assert overflow[::2].all() and not overflow[1::2].any()
    index = np.asarray(got.index)
    for a in np.nonzero(overflow)[0]:
        assert len(set(index[a].tolist())) == MAX_COUNT and inside[a, index[a]].all()


def test_radius_search_with_padding_and_far_queries():
    rng = np.random.default_rng(9)
    points = rng.random((N_POINTS, 3)).astype(np.float32)
    valid = rng.random(N_POINTS) < 0.5
    queries = rng.random((N_QUERIES, 3)).astype(np.float32)
    queries[::4] += 1e6
    got = radius_search(build_kdtree(points, valid), queries, 0.08, MAX_COUNT)
    inside, _ = _reference_ball(points, queries, 0.08)
    inside &= valid
    np.testing.assert_array_equal(np.asarray(got.count), inside.sum(axis=1))
    assert np.all(np.asarray(got.count)[::4] == 0)
    index = np.asarray(got.index)
    for a in range(N_QUERIES):
        listed = index[a, : inside[a].sum()]
        np.testing.assert_array_equal(np.sort(listed), np.nonzero(inside[a])[0])


def test_radius_search_errors():
    tree = build_kdtree(np.random.default_rng(0).random((20, 3)).astype(np.float32))
    q = np.zeros((4, 3), np.float32)
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(ValueError, match="`radius` must be positive and finite"):
            radius_search(tree, q, bad, 8)
    with pytest.raises(ValueError, match="`radius` must be positive"):
        radius_search(tree, q, np.array([0.1, 0.1, 0.0, 0.1]), 8)
    with pytest.raises(ValueError, match="does not broadcast"):
        radius_search(tree, q, np.ones(3), 8)
    with pytest.raises(ValueError, match="`max_count` must be an int >= 1"):
        radius_search(tree, q, 0.1, 0)
    with pytest.raises(ValueError, match="capacity of 20"):
        radius_search(tree, q, 0.1, 21)

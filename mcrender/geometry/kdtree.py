"""Photon kd-tree: a median-split kd-tree over points, built on the host, queried jitted.

**Structure.** A complete binary tree of `L = 2^D` leaves in heap order (root `1`,
children of node `i` are `2i` and `2i + 1`, leaves `L ... 2L - 1`). Every node is split
at the median of its points along the axis of their largest extent, the counts halved
exactly, so leaf `j` holds the points of ranks `[j n / L, (j + 1) n / L)` of the valid
count `n`: at most `S = ceil(capacity / L)` of them (`leaf_size` slots, padded). Every
node keeps the tight bounding box of its points; a node's row of `node_box` holds the
boxes of its two children side by side (one gathered row per visit; row 0 holds an
empty box and the root's, so a search starts at node 0). Leaves store their points as
structure of arrays, `x` slots then `y` then `z`, so a leaf is one gathered row too.

**Build** (`build_kdtree`): numpy on the host, one vectorized `argpartition` per level
(`O(n)` per level, `O(n log n)` in all), like `bvh.py`: 1.6-2.0 s for 1M points on
this shared machine, cKDTree 1.2-1.4 s (`benchmarks/RESULTS.md`). A build inside a
jitted program (for a photon map rebuilt every pass) would need a median selection per
level, which XLA does not have: its CPU sort of 2^20 keys takes 0.74 s (0.39 s as 1024
rows), so a build by one sort per level would take about 16 x 0.4 = 6 s; not done. The
tree's shapes depend only on the capacity and `leaf_size`, never on how many entries
are valid, so a photon mapper that keeps its photon-array capacity from pass to pass
compiles its queries once.

**Queries** (`knn`, `radius_search`) walk the tree near child first with a bounded
stack: a child is visited when the squared distance from the query to its box is at
most the current bound (the k-th best squared distance so far, or `r^2`), and a popped
entry is dropped when its stored box distance exceeds the bound by then. Queries run
on a pool of `pool` lanes (structure of arrays), as `traverse.py` does for rays: each
iteration every lane takes `NODE_STEPS` node steps (descend, or pop), then the lanes
at a leaf process its `S` slots (k-NN: insert each into the lane's k-best list;
fixed radius: count and append the points within `r`), and every `REFILL_EVERY`
iterations finished lanes take new queries, so a slow query holds only its lane.

**k-best list.** A sorted list of `k` pairs `(d^2, index)` per lane, stored `(k, pool)`.
An insertion counts the entries below the candidate, `p`, and in one pass keeps the
entries before `p`, writes the candidate at `p` and shifts the rest down by one: `O(k)`
vector operations over whole arrays, no gathers. Measured and not kept
(`benchmarks/kdtree.py --variants`, `benchmarks/RESULTS.md`): a max-heap (`O(log k)`
per insertion, but a data-dependent gather and scatter per level in every lane, which
XLA's CPU backend runs element by element); the same sorted insertion written with one
`(pool,)` array per entry (XLA made 100 fusions of it: their launches dominated the
search); inserting only the candidates still below the bound, from a per-lane block
of the leaf's accepted slots (fewer insertions, but lanes wait for their blocks).

**Ties.** Results are the `k` smallest pairs `(d^2, index)` in lexicographic order:
among points at the same squared distance (as computed in float32), the smaller index
comes first, whatever the tree's layout.

**Padding.** Points come as a fixed-capacity array with an optional validity mask
(photon maps: every traced path has a slot, only some store a photon). Indices refer to
the rows of that array; invalid rows are never returned.

Lookups are not differentiable (`stop_gradient` on the queries); the density
estimates built on them (`mcrender.integrators.density`) are, in the weights.
"""

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender._typing import Array, Bool, Float, Int
from mcrender._xla import materialize
from mcrender.geometry.traverse import _with_batched_rule

MAX_LEAF_SIZE = 64
"""Largest `leaf_size` accepted (16 is the default: 8-24 measured within noise of it, 32
slower; `benchmarks/RESULTS.md`)."""

NODE_STEPS = 6
"""Node steps (descend or pop) per iteration of the search loop, before the leaf step
(4: 10% slower, 8-10 the same; a k = 50 search takes about 4 per leaf it visits)."""

REFILL_EVERY = 2
"""Iterations between two refills of finished lanes with new queries."""

MAX_COORDINATE = 1e18
"""Largest point coordinate magnitude: squared distances stay finite in float32."""

_FAR = np.float32(np.finfo(np.float32).max)  # the empty list's bound: finite, above any d^2
_NO_INDEX = np.int32(np.iinfo(np.int32).max)  # an empty entry, after any real index on ties
_POP = np.int32(-1)  # the lane pops its stack next
_DONE = np.int32(-2)  # the lane's stack is empty: its walk is over
_SLACK = np.float32(1.0 - 8.0 * np.finfo(np.float32).eps)  # box tests: never prune by rounding


class KDTree(eqx.Module):
    """A kd-tree over points as flat arrays (an equinox Module, a pytree).

    - `node_box`: `(L, 12)` row `i` holds the boxes of nodes `2i` and `2i + 1`:
      `lo_x, lo_x', lo_y, lo_y', lo_z, lo_z', hi_x, hi_x', ..., hi_z'` (primed: the
      second child). An empty node has `lo = +inf, hi = -inf`. Row 0: an empty node 0
      and the root, node 1.
    - `leaf_points`: `(L, 3 S)` the points of leaf `j` (node `L + j`): `S` x values, then
      `S` y, then `S` z; unused slots `+inf` (at infinite distance from any query).
    - `leaf_index`: `(L, S)` the row of each slot's point in the array given to
      `build_kdtree`, `-1` for unused slots.
    - `num_points`: the number of valid points stored.

    Static: `capacity` (rows of the array given to `build_kdtree`), `leaf_size` (`S`),
    `depth` (`D`, with `L = 2^D`; bounds the search stack).
    """

    node_box: Float[Array, "L 12"]
    leaf_points: Float[Array, "L S3"]
    leaf_index: Int[Array, "L S"]
    num_points: Int[Array, ""]
    capacity: int = eqx.field(static=True)
    leaf_size: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)

    @property
    def num_leaves(self) -> int:
        """Number of leaves `L = 2^depth`."""
        return 1 << self.depth


def _validate(points, valid) -> tuple[np.ndarray, np.ndarray]:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 1:
        raise ValueError(f"`points` must have shape (n, 3) with n >= 1, got {points.shape}.")
    if not (np.issubdtype(points.dtype, np.floating) or np.issubdtype(points.dtype, np.integer)):
        raise ValueError(f"`points` must be real numbers, got dtype {points.dtype}.")
    if valid is None:
        valid = np.ones(points.shape[0], bool)
    else:
        valid = np.asarray(valid)
        if valid.shape != (points.shape[0],) or valid.dtype != bool:
            raise ValueError(
                f"`valid` must be a boolean mask of shape ({points.shape[0]},), got "
                f"{valid.dtype} of shape {valid.shape}."
            )
    ids = np.nonzero(valid)[0]
    stored = points if ids.size == points.shape[0] else points[ids]
    bad = ~np.all(np.abs(stored) <= MAX_COORDINATE, axis=1)  # also NaN
    if np.any(bad):
        raise ValueError(
            f"`points` must be finite with coordinates of magnitude at most "
            f"{MAX_COORDINATE:g}, but {int(bad.sum())} valid rows are not (the first is row "
            f"{int(ids[bad][0])}); mark padding rows invalid with `valid`."
        )
    return np.asarray(stored, np.float32), ids


def _median_order(points: np.ndarray, depth: int) -> np.ndarray:
    """The permutation of `points` `(n, 3)` into leaf order, level by level.

    At level `l` node `j` owns ranks `[j n / 2^l, (j + 1) n / 2^l)` (integer division;
    the sizes of a level differ by at most one, and the ranges nest). Each node's points
    are partitioned (`argpartition`) at its children's boundary along the axis of their
    largest extent. Points travel as 16-byte records `x, y, z, id` (one gather per
    level: 3x faster than three coordinate gathers).
    """
    n = points.shape[0]
    records = np.empty((n, 4), np.float32)
    records[:, :3] = points
    records[:, 3] = np.arange(n, dtype=np.int32).view(np.float32)
    for level in range(depth):
        j = np.arange(1 << level)
        start = (j * n) >> level
        size = (((j + 1) * n) >> level) - start
        split = (((2 * j + 1) * n) >> (level + 1)) - start
        m = int(size.max())
        if m <= 1:
            break
        xyz = records[:, :3]
        extent = np.maximum.reduceat(xyz, start, axis=0) - np.minimum.reduceat(xyz, start, axis=0)
        axis = np.argmax(extent, axis=1)
        key = records.ravel()[4 * np.arange(n) + np.repeat(axis, size)]
        kth = np.unique(split)
        if np.all(size == m):
            part = np.argpartition(key.reshape(-1, m), kth, axis=1)
            perm = (part + start[:, None]).ravel()
        else:  # sizes m and m - 1: pad the short nodes with a +inf key, last after `m - 1`
            inside = np.arange(m) < size[:, None]
            pos = np.where(inside, start[:, None] + np.arange(m), 0)
            kth = np.union1d(kth, m - 1)
            part = np.argpartition(np.where(inside, key[pos], np.inf), kth, axis=1)
            perm = np.take_along_axis(pos, part, axis=1)[inside]
        records = records.view(np.dtype((np.void, 16))).ravel()[perm].view(np.float32)
        records = records.reshape(n, 4)
    return records[:, 3].copy().view(np.int32).astype(np.int64)


def _node_boxes(lo: np.ndarray, hi: np.ndarray, depth: int) -> np.ndarray:
    """`node_box` rows from the leaves' boxes `(L, 3)`: parents' boxes by pairwise union."""
    num_leaves = 1 << depth
    node_lo = np.full((2 * num_leaves, 3), np.inf, np.float32)
    node_hi = np.full((2 * num_leaves, 3), -np.inf, np.float32)
    node_lo[num_leaves:], node_hi[num_leaves:] = lo, hi
    for level in reversed(range(depth)):
        a, b = 1 << level, 2 << level
        node_lo[a:b] = np.minimum(node_lo[2 * a : 2 * b : 2], node_lo[2 * a + 1 : 2 * b : 2])
        node_hi[a:b] = np.maximum(node_hi[2 * a : 2 * b : 2], node_hi[2 * a + 1 : 2 * b : 2])
    node_lo[0], node_hi[0] = np.inf, -np.inf  # node 0: empty, the parent of the root
    first = 2 * np.arange(num_leaves)
    children_lo = np.stack([node_lo[first], node_lo[first + 1]], axis=2)  # (L, 3, 2)
    children_hi = np.stack([node_hi[first], node_hi[first + 1]], axis=2)
    return np.concatenate([children_lo, children_hi], axis=1).reshape(num_leaves, 12)


def build_kdtree(
    points: Float[Array, "n 3"], valid: Bool[Array, " n"] | None = None, *, leaf_size: int = 16
) -> KDTree:
    """Build a median-split kd-tree over the valid rows of `points` (host, numpy).

    The tree has `L = 2^D` leaves, the fewest with `L * leaf_size >= n` (`n` the
    capacity, the number of rows), and each leaf holds `floor` or `ceil` of
    `num_points / L` points.

    **Arguments:**

    - `points`: `(n, 3)` positions, `n >= 1`; rows that are not `valid` may hold anything.
    - `valid`: `(n,)` booleans, the rows that hold a point (default: all). The tree's
      shapes depend on `n` and `leaf_size` only.
    - `leaf_size`: most points per leaf, `1 ... MAX_LEAF_SIZE`.

    **Returns:**

    A `KDTree`. Raises `ValueError` for malformed input, or a valid row that is not
    finite (or larger than `MAX_COORDINATE` in magnitude).
    """
    if not isinstance(leaf_size, int) or not 1 <= leaf_size <= MAX_LEAF_SIZE:
        raise ValueError(f"`leaf_size` must be an int in [1, {MAX_LEAF_SIZE}], got {leaf_size!r}.")
    stored, ids = _validate(points, valid)
    capacity = int(np.asarray(points).shape[0])
    nv = ids.size
    depth = max(0, int(np.ceil(np.log2(-(-capacity // leaf_size)))))
    num_leaves = 1 << depth
    slots = -(-capacity // num_leaves)
    order = _median_order(stored, depth)
    xyz = np.ascontiguousarray(stored[order].T)
    leaf = np.arange(num_leaves)
    start = (leaf * nv) >> depth
    local = np.arange(slots)
    inside = local < (((leaf + 1) * nv) >> depth)[:, None] - start[:, None]
    pos = np.where(inside, start[:, None] + local, 0)
    if nv:
        leaf_index = np.where(inside, ids[order[pos]], -1)
        leaf_points = np.where(inside, xyz[:, pos], np.inf).transpose(1, 0, 2)  # (L, 3, S)
    else:
        leaf_index = np.full((num_leaves, slots), -1)
        leaf_points = np.full((num_leaves, 3, slots), np.inf, np.float32)
    lo = leaf_points.min(axis=2)
    hi = np.where(inside[:, None, :], leaf_points, -np.inf).max(axis=2)
    return KDTree(
        node_box=jnp.asarray(_node_boxes(lo, hi, depth)),
        leaf_points=jnp.asarray(leaf_points.reshape(num_leaves, 3 * slots).astype(np.float32)),
        leaf_index=jnp.asarray(leaf_index.astype(np.int32)),
        num_points=jnp.asarray(nv, jnp.int32),
        capacity=capacity,
        leaf_size=slots,
        depth=depth,
    )


# ----------------------------------------------------------------------------- results


class Neighbors(eqx.Module):
    """The `k` nearest stored points of each query, nearest first.

    - `index`: `(..., k)` rows of the points given to `build_kdtree`; `-1` past the
      number of stored points.
    - `distance2`: `(..., k)` squared Euclidean distances (float32), ascending; `inf`
      where `index` is `-1`.
    - `radius`: `(...)` the distance to the `k`-th neighbour, `r_k` (`inf` when fewer
      than `k` points are stored).
    """

    index: Int[Array, "... k"]
    distance2: Float[Array, "... k"]
    radius: Float[Array, "..."]


class BallNeighbors(eqx.Module):
    """The stored points within a distance `r` of each query (a closed ball).

    - `index`: `(..., max_count)` rows of the points given to `build_kdtree`, in the
      order the search found them (deterministic for a given tree), then `-1`.
    - `distance2`: `(..., max_count)` their squared distances, `inf` where `index` is `-1`.
    - `count`: `(...)` how many stored points lie within `r` (`d^2 <= r^2`), all of them,
      also past `max_count`.
    - `overflow`: `(...)` whether `count > max_count` (then `index` lists only the first
      `max_count` found).
    """

    index: Int[Array, "... m"]
    distance2: Float[Array, "... m"]
    count: Int[Array, "..."]
    overflow: Bool[Array, "..."]


# ----------------------------------------------------------------------------- search


class _Lanes(NamedTuple):
    rid: Array  # query id of the lane, n when idle
    qx: Array
    qy: Array
    qz: Array
    r2: Array  # fixed-radius search: r^2 (k-NN: unused)
    list_d2: Array  # (k, pool): k-NN sorted list / fixed radius: found points, unsorted
    list_index: Array  # (k, pool)
    count: Array  # fixed radius: points found
    cur: Array  # node to visit, _POP or _DONE
    sp: Array  # stack size
    stack_node: Array  # (pool, depth + 2)
    stack_d2: Array  # squared distance to the stacked node's box


def _distance2(px, py, pz, qx, qy, qz):
    """Squared Euclidean distance `|p - q|^2`, written out (see DESIGN.md on `jnp.sum`)."""
    dx, dy, dz = px - qx, py - qy, pz - qz
    return dx * dx + dy * dy + dz * dz


def _box_distance2(row, child, qx, qy, qz):
    """Squared distance from the query to child `child` (0 or 1) of a `node_box` row."""

    def gap(lo, hi, q):
        return jnp.maximum(jnp.maximum(lo - q, q - hi), 0.0)

    gx = gap(row[child], row[6 + child], qx)
    gy = gap(row[2 + child], row[8 + child], qy)
    gz = gap(row[4 + child], row[10 + child], qz)
    return gx * gx + gy * gy + gz * gz


def _bound(st: _Lanes, ball: bool):
    """The pruning bound: `r^2`, or the k-th best squared distance so far."""
    return st.r2 if ball else st.list_d2[-1]


def _node_step(tree: KDTree, st: _Lanes, ball: bool) -> _Lanes:
    """Lanes at an interior node descend to the nearer child (pushing the farther one if
    it may hold a point within the bound); lanes that finished a leaf pop their stack."""
    lanes = jnp.arange(st.cur.shape[0])
    capacity = st.stack_node.shape[1]
    at_node = (st.cur >= 0) & (st.cur < tree.num_leaves)
    need_pop = st.cur == _POP
    bound = _bound(st, ball)
    node = jnp.where(at_node, st.cur, 0)
    row = materialize(tree.node_box[node].T, st.sp)  # (12, pool)
    d0 = _box_distance2(row, 0, st.qx, st.qy, st.qz)
    d1 = _box_distance2(row, 1, st.qx, st.qy, st.qz)
    second = (d1 < d0).astype(jnp.int32)
    near, far = 2 * node + second, 2 * node + 1 - second
    d_near = jnp.minimum(d0, d1) * _SLACK
    d_far = jnp.maximum(d0, d1) * _SLACK
    push = at_node & (d_far <= bound)
    slot = jnp.where(push, st.sp, capacity)
    stack_node = st.stack_node.at[lanes, slot].set(far, mode="drop")
    stack_d2 = st.stack_d2.at[lanes, slot].set(d_far, mode="drop")
    top = jnp.maximum(st.sp - 1, 0)
    popped = jnp.where(st.stack_d2[lanes, top] <= bound, st.stack_node[lanes, top], _POP)
    can_pop = need_pop & (st.sp > 0)
    cur = jnp.where(
        at_node,
        jnp.where(d_near <= bound, near, _POP),
        jnp.where(need_pop, jnp.where(can_pop, popped, _DONE), st.cur),
    )
    sp = st.sp + push.astype(jnp.int32) - can_pop.astype(jnp.int32)
    return st._replace(cur=cur, sp=sp, stack_node=stack_node, stack_d2=stack_d2)


def _leaf_distances(tree: KDTree, st: _Lanes, at_leaf):
    """Squared distances `(S, pool)` from each lane's query to its leaf's slots, and the
    slots' indices (`inf` and `-1` for unused slots)."""
    slots = tree.leaf_size
    leaf = jnp.where(at_leaf, st.cur - tree.num_leaves, 0)
    rows = materialize(tree.leaf_points[leaf].T, st.sp)  # (3 S, pool)
    index = materialize(tree.leaf_index[leaf].T, st.sp)  # (S, pool)
    q = (st.qx[None], st.qy[None], st.qz[None])
    d2 = _distance2(rows[:slots], rows[slots : 2 * slots], rows[2 * slots :], *q)
    return d2, index


def _ball_leaf_step(tree: KDTree, st: _Lanes) -> _Lanes:
    """Lanes at a leaf count its points within `r` and append them to their list."""
    at_leaf = st.cur >= tree.num_leaves
    d2, index = _leaf_distances(tree, st, at_leaf)
    inside = at_leaf[None] & (d2 <= st.r2[None])
    rank = st.count[None] + jnp.cumsum(inside.astype(jnp.int32), axis=0) - 1
    capacity = st.list_d2.shape[0]
    row = jnp.where(inside & (rank < capacity), rank, capacity)
    lanes = jnp.broadcast_to(jnp.arange(st.cur.shape[0]), row.shape)
    return st._replace(
        list_d2=st.list_d2.at[row, lanes].set(d2, mode="drop"),
        list_index=st.list_index.at[row, lanes].set(index, mode="drop"),
        count=st.count + jnp.sum(inside.astype(jnp.int32), axis=0),
        cur=jnp.where(at_leaf, _POP, st.cur),
    )


def _knn_leaf_step(tree: KDTree, st: _Lanes) -> _Lanes:
    """Lanes at a leaf insert each of its slots into their k-best list (one after the
    other; an unused slot, or a lane elsewhere, inserts nothing)."""
    at_leaf = st.cur >= tree.num_leaves
    d2, index = _leaf_distances(tree, st, at_leaf)
    d2 = jnp.where(at_leaf[None], d2, jnp.inf)

    def insert(j, lists):
        return _insert_sorted(*lists, d2[j], index[j])

    list_d2, list_index = jax.lax.fori_loop(0, tree.leaf_size, insert, (st.list_d2, st.list_index))
    return st._replace(list_d2=list_d2, list_index=list_index, cur=jnp.where(at_leaf, _POP, st.cur))


def _insert_sorted(list_d2, list_index, d2, index):
    """Insert `(d2, index)` into each lane's sorted `(k, pool)` list, dropping the last.

    With `p` the number of entries lexicographically below the candidate, entries
    `m < p` stay, entry `p` becomes the candidate and entries `m > p` take entry
    `m - 1`; an entry at least as large as every entry (`p = k`) changes nothing.
    Written on whole `(k, pool)` arrays: XLA compiles each result as one fusion.
    """
    below = (list_d2 < d2[None]) | ((list_d2 == d2[None]) & (list_index < index[None]))
    p = jnp.sum(below.astype(jnp.int32), axis=0)[None]
    m = jax.lax.broadcasted_iota(jnp.int32, list_d2.shape, 0)

    def shifted(x, fill):
        return jnp.concatenate([jnp.full_like(x[:1], fill), x[:-1]])

    def insert(x, value, fill):
        return jnp.where(m < p, x, jnp.where(m == p, value[None], shifted(x, fill)))

    return insert(list_d2, d2, 0.0), insert(list_index, index, 0)


def _search(tree: KDTree, queries, r2, k: int, pool: int):
    """All queries' lists `(n, k)` of squared distances and indices, and counts `(n,)`.

    k-NN when `r2` is None: the `k` best pairs, sorted; otherwise the fixed-radius search
    with per-query `r2`: the first `k` points found within `r`, and the number within `r`.
    """
    ball = r2 is not None
    n = queries.shape[0]
    pool = max(1, min(pool, n))
    qx, qy, qz = (queries[:, c] for c in range(3))
    start_bound = r2 if ball else jnp.full(n, _FAR)

    def load(rid):
        safe = jnp.minimum(rid, n - 1)
        return qx[safe], qy[safe], qz[safe], start_bound[safe]

    rid0 = jnp.arange(pool, dtype=jnp.int32)
    x, y, z, b = load(rid0)
    lanes0 = _Lanes(
        rid=rid0,
        qx=x,
        qy=y,
        qz=z,
        r2=b,
        list_d2=jnp.broadcast_to(b, (k, pool)),
        list_index=jnp.full((k, pool), _NO_INDEX),
        count=jnp.zeros(pool, jnp.int32),
        cur=jnp.zeros(pool, jnp.int32),
        sp=jnp.zeros(pool, jnp.int32),
        stack_node=jnp.zeros((pool, tree.depth + 2), jnp.int32),
        stack_d2=jnp.zeros((pool, tree.depth + 2), jnp.float32),
    )
    out0 = (
        jnp.zeros((n, k), jnp.float32),
        jnp.zeros((n, k), jnp.int32),
        jnp.zeros(n, jnp.int32),
    )

    def refill(st: _Lanes, next_rid, out):
        finished = (st.cur == _DONE) & (st.rid < n)
        dst = jnp.where(finished, st.rid, n)
        out = tuple(
            o.at[dst].set(v, mode="drop")
            for o, v in zip(out, (st.list_d2.T, st.list_index.T, st.count), strict=True)
        )
        rank = jnp.cumsum(finished) - 1
        rid = jnp.where(finished, next_rid + rank, st.rid).astype(jnp.int32)
        rid = jnp.where(finished & (rid >= n), n, rid)
        fresh = finished & (rid < n)
        x, y, z, b = load(rid)
        st = st._replace(
            rid=rid,
            qx=jnp.where(fresh, x, st.qx),
            qy=jnp.where(fresh, y, st.qy),
            qz=jnp.where(fresh, z, st.qz),
            r2=jnp.where(fresh, b, st.r2),
            list_d2=jnp.where(fresh[None], b[None], st.list_d2),
            list_index=jnp.where(fresh[None], _NO_INDEX, st.list_index),
            count=jnp.where(fresh, 0, st.count),
            cur=jnp.where(fresh, 0, st.cur),
            sp=jnp.where(fresh, 0, st.sp),
        )
        return st, jnp.minimum(next_rid + jnp.sum(finished), n), out

    def iteration(_, st):
        st = jax.lax.fori_loop(0, NODE_STEPS, lambda _, s: _node_step(tree, s, ball), st)
        if ball:
            return _ball_leaf_step(tree, st)
        return _knn_leaf_step(tree, st)

    def cond(carry):
        st, next_rid, _ = carry
        return (next_rid < n) | jnp.any(st.rid < n)

    def body(carry):
        st, next_rid, out = carry
        st = jax.lax.fori_loop(0, REFILL_EVERY, iteration, st)
        return refill(st, next_rid, out)

    _, _, out = jax.lax.while_loop(cond, body, (lanes0, jnp.int32(pool), out0))
    return out


@functools.cache
def _knn_fn(k: int, pool: int):
    """`(tree, queries) -> (d2, index)` with the batching rule of `traverse.py`."""

    @jax.custom_batching.custom_vmap
    def search(tree, queries):
        d2, index, _ = _search(tree, queries, None, k, pool)
        return d2, index

    return _with_batched_rule(search)


@functools.cache
def _ball_fn(max_count: int, pool: int):
    """`(tree, queries, r2) -> (d2, index, count)` with the batching rule."""

    @jax.custom_batching.custom_vmap
    def search(tree, queries, r2):
        return _search(tree, queries, r2, max_count, pool)

    return _with_batched_rule(search)


def _as_queries(query) -> Array:
    query = jax.lax.stop_gradient(jnp.asarray(query, jnp.float32))
    if query.ndim < 1 or query.shape[-1] != 3:
        raise ValueError(f"`query` must have shape (..., 3), got {query.shape}.")
    return query


def _check_count(name: str, value, tree: KDTree, what: str) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
        raise ValueError(f"`{name}` must be an int >= 1, got {value!r}.")
    if value > tree.capacity:
        raise ValueError(
            f"`{name}` = {value} exceeds the tree's capacity of {tree.capacity} points."
        )
    if what and not isinstance(tree.num_points, jax.core.Tracer):
        stored = int(tree.num_points)
        if value > stored:
            raise ValueError(f"`{name}` = {value} exceeds the {stored} points {what}.")
    return int(value)


@eqx.filter_jit
def _knn(tree: KDTree, query, k: int, pool: int) -> Neighbors:
    batch = query.shape[:-1]
    flat = query.reshape(-1, 3)
    if flat.shape[0] == 0:
        d2 = jnp.zeros((*batch, k))
        return Neighbors(index=d2.astype(jnp.int32), distance2=d2, radius=jnp.zeros(batch))
    d2, index = _knn_fn(k, pool)(tree, flat)
    found = index != _NO_INDEX
    d2 = jnp.where(found, d2, jnp.inf).reshape(*batch, k)
    index = jnp.where(found, index, -1).reshape(*batch, k)
    return Neighbors(index=index, distance2=d2, radius=jnp.sqrt(d2[..., -1]))


def knn(tree: KDTree, query: Float[Array, "... 3"], k: int, *, pool: int = 512) -> Neighbors:
    """The `k` nearest stored points of each query point (exact, nearest first).

    The `k` smallest pairs `(|p - q|^2, index)` in lexicographic order over the stored
    points `p`: ties in the squared distance go to the smaller index.

    **Arguments:**

    - `tree`: from `build_kdtree`.
    - `query`: `(..., 3)` query points; one point `(3,)` per call under `vmap` is
      traced as one batch (a `custom_vmap` rule, as for `intersect`).
    - `k`: neighbours per query, `1 <= k <= tree.capacity`; also at most
      `tree.num_points` when that is known (outside `jit`). Inside `jit` a `k` above the
      number of stored points gives `index = -1` and `distance2 = inf` past it.
    - `pool`: queries searched at once (lanes).

    **Returns:**

    `Neighbors` with `index`, `distance2` `(..., k)` and `radius` `r_k` `(...)`.
    Not differentiable (`stop_gradient`).
    """
    k = _check_count("k", k, tree, "stored in the tree")
    return _knn(tree, _as_queries(query), k, pool)


@eqx.filter_jit
def _radius_search(tree: KDTree, query, r2, max_count: int, pool: int) -> BallNeighbors:
    batch = query.shape[:-1]
    flat = query.reshape(-1, 3)
    if flat.shape[0] == 0:
        d2 = jnp.zeros((*batch, max_count))
        zero = jnp.zeros(batch, jnp.int32)
        return BallNeighbors(d2.astype(jnp.int32), d2, zero, zero.astype(bool))
    r2 = r2.reshape(-1)
    d2, index, count = _ball_fn(max_count, pool)(tree, flat, r2)
    found = index != _NO_INDEX
    return BallNeighbors(
        index=jnp.where(found, index, -1).reshape(*batch, max_count),
        distance2=jnp.where(found, d2, jnp.inf).reshape(*batch, max_count),
        count=count.reshape(batch),
        overflow=(count > max_count).reshape(batch),
    )


def radius_search(
    tree: KDTree,
    query: Float[Array, "... 3"],
    radius: Float[Array, "..."] | float,
    max_count: int,
    *,
    pool: int = 512,
) -> BallNeighbors:
    """The stored points within distance `radius` of each query point (`|p - q| <= r`).

    All of them are counted; the first `max_count` found are listed (a fixed size for
    `jit`), in the search's order, which is deterministic for a given tree but not
    sorted by distance.

    **Arguments:**

    - `tree`: from `build_kdtree`.
    - `query`: `(..., 3)` query points (one point per call under `vmap`, as for `knn`).
    - `radius`: `r > 0`, a scalar or one per query (broadcast to `query.shape[:-1]`).
      A concrete non-positive or non-finite radius raises `ValueError`; inside `jit` a
      radius that is not positive finds nothing.
    - `max_count`: list length, `1 <= max_count <= tree.capacity`.
    - `pool`: queries searched at once (lanes).

    **Returns:**

    `BallNeighbors` with `index`, `distance2` `(..., max_count)`, `count` and
    `overflow` `(...)`. Not differentiable (`stop_gradient`).
    """
    max_count = _check_count("max_count", max_count, tree, "")
    query = _as_queries(query)
    radius = jax.lax.stop_gradient(jnp.asarray(radius, jnp.float32))
    if not isinstance(radius, jax.core.Tracer):
        bad = ~(np.isfinite(np.asarray(radius)) & (np.asarray(radius) > 0))
        if np.any(bad):
            raise ValueError(f"`radius` must be positive and finite, got {radius}.")
    r2 = jnp.where(radius > 0, radius * radius, -1.0)
    try:  # one shape per query batch: a scalar radius compiles the same program
        r2 = jnp.broadcast_to(r2, query.shape[:-1])
    except ValueError:
        raise ValueError(
            f"`radius` of shape {radius.shape} does not broadcast to the queries' batch "
            f"shape {query.shape[:-1]}."
        ) from None
    return _radius_search(tree, query, r2, max_count, pool)

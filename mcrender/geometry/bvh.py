"""Bounding volume hierarchy: binned-SAH build on the host (numpy, vectorized).

The build splits all nodes of one tree level at once: every triangle of the level
is binned by its centroid into `num_bins` bins along its node's axis of widest
centroid extent (fewer bins for nodes of at most 16 triangles), the bins' boxes and
counts are reduced per node, and a prefix/suffix sweep gives the surface area
heuristic (SAH) cost of every candidate plane,

    C(split) = C_trav + (A_L N_L + A_R N_R) / A,      C(leaf) = N,

(intersection cost 1, `C_trav` the relative cost of a box test). Nodes of more than
`4 SAMPLE` triangles choose their plane on all three axes from a sample of `SAMPLE`
of their triangles. A node becomes a leaf when it holds at most `max_leaf_size`
triangles and the leaf is not dearer than the best split; a node whose centroids
all coincide is split at the median of its range. A level's triangles are kept
contiguous per node (float32 boxes, structure of arrays) and partitioned stably, so
no level gathers them at random: 1M triangles build in ~3 s (benchmarks/RESULTS.md).

For a tree walk, the largest triangles may be set apart (`build_bvh(dense_large=)`,
by default chosen by cost in `_large_triangles`): the root's first child holds them,
every ray tests them densely, and only rays whose segment meets the box of the
root's second child walk that subtree.

The binary tree is stored depth first (pbrt's `LinearBVHNode`): the first child
follows its parent, the second child's index is stored, and every leaf references
a contiguous range of the reordered triangle array `prim_index`. Traversal uses a
derived *wide* tree (`width` 2 or 4 children per node, collapsed from the binary
one by repeatedly opening the child of largest surface area) whose nodes store
the boxes of their children side by side (one gather fetches all `W`), and the
triangles as rows of precomputed, canonically ordered vertices in leaf order.
"""

import equinox as eqx
import numpy as np

from mcrender._typing import Array, Float, Int

SAMPLE = 4096
"""Items per node on which the SAH of nodes of more than `4 SAMPLE` items is evaluated."""

MAX_LEAF_SIZE = 16
"""Largest allowed `max_leaf_size`."""

WALK_COST = 384.0
"""A tree walk's cost per ray in dense triangle tests (for `_large_triangles`): walking
a small tree costs as much as testing `DENSE_TRIANGLES` triangles densely (the measured
crossover); walking the 100k sphere, as much as ~400 (0.9 Mrays/s, dense 256: 1.4)."""

HYBRID_COST = 20.0
"""The fixed cost per ray of a dense part ahead of the walk, in dense triangle tests."""

MAX_LARGE_TRIANGLES = 64
"""Most triangles tested densely ahead of the tree walk (`build_bvh(large=...)`)."""

DENSE_TRIANGLES = 384
"""Meshes of at most this many triangles are traversed densely by default (`build_bvh`):
testing a ray against every triangle (in a loop whose cost grows by one test per
triangle) beats walking the tree up to about this count (random soups, one core, 8k
and 131k incoherent rays: dense/tree 1.7x at 64, 1.5x at 128, 1.2-1.4x at 256, 1.0x
at 384, 0.8x at 512; benchmarks/RESULTS.md), so the switch costs no throughput.
"""


class BVH(eqx.Module):
    """A BVH over a triangle mesh as flat arrays (an equinox Module, a pytree).

    Binary tree, depth first (for inspection and tests):

    - `node_lo`, `node_hi`: `(N, 3)` box of every node.
    - `node_second`: `(N,)` index of the second child (`-1` for a leaf); the first
      child of interior node `i` is `i + 1`.
    - `node_start`, `node_count`: `(N,)` range of a leaf in `prim_index`
      (`node_count = 0` for interior nodes).
    - `prim_index`: `(F,)` the reordered triangle ids.

    Wide tree used by the traversal (`W = width` children per node):

    - `wide_box`: `(M, 6, W)` child boxes `lo_x, lo_y, lo_z, hi_x, hi_y, hi_z`; an
      empty slot has `lo = +inf, hi = -inf` and is never hit.
    - `wide_child`: `(M, W)` child references: `r >= 0` is wide node `r`, `r < 0` a
      leaf whose triangles start at row `-r - 1` of `tri_data`.
    - `tri_data`: `(F, 10)` the triangles in `prim_index` order, one row each:
      vertices `a, b, c` (9 floats) and a flag word `flip + 2 last` (exact in
      float32). Vertex `a` is the triangle's smallest vertex id (the cyclic order,
      hence the winding, is kept); `flip` says the id of `b` exceeds that of `c`: the
      traversal evaluates each edge function in one canonical vertex order, so two
      triangles sharing an edge compute exactly opposite values (watertight);
      `last` marks the last triangle of a leaf.
    - `tri_rot`: `(F,)` rotation `r`: stored vertex `a` is face vertex `r`.
    - `vertices`, `faces`: the mesh as given (float32, int32).

    Hybrid traversal (`mcrender.geometry.traverse`): rows `0 ... num_large - 1` of
    `tri_data` are tested densely by every ray, then the rays whose segment meets
    `walk_box` (`lo` and `hi` of the rest) walk the subtree at wide node `walk_root`.

    - `walk_box`: `(2, 3)` the box of the walked subtree.

    Static: `width`, `depth` (levels of the wide tree, bounds the traversal stack),
    `dense`: rays are tested against every triangle instead of traversing the tree
    (the default for meshes of at most `DENSE_TRIANGLES` triangles; then
    `num_large = F`), `num_large` and `walk_root` (above).
    """

    node_lo: Float[Array, "N 3"]
    node_hi: Float[Array, "N 3"]
    node_second: Int[Array, " N"]
    node_start: Int[Array, " N"]
    node_count: Int[Array, " N"]
    prim_index: Int[Array, " F"]
    wide_box: Float[Array, "M 6 W"]
    wide_child: Int[Array, "M W"]
    tri_data: Float[Array, "F 10"]
    tri_rot: Int[Array, " F"]
    vertices: Float[Array, "V 3"]
    faces: Int[Array, "F 3"]
    walk_box: Float[Array, "2 3"]
    width: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)
    dense: bool = eqx.field(static=True, default=False)
    num_large: int = eqx.field(static=True, default=0)
    walk_root: int = eqx.field(static=True, default=0)

    @property
    def num_triangles(self) -> int:
        """Number of triangles `F`."""
        return int(self.faces.shape[0])


def _validate(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"`vertices` must have shape (V, 3), got {vertices.shape}.")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"`faces` must have shape (F, 3), got {faces.shape}.")
    if faces.shape[0] == 0:
        raise ValueError("`faces` is empty: a BVH needs at least one triangle.")
    if not np.issubdtype(faces.dtype, np.integer):
        raise ValueError(f"`faces` must hold integer vertex indices, got dtype {faces.dtype}.")
    if not np.issubdtype(vertices.dtype, np.floating) and not np.issubdtype(
        vertices.dtype, np.integer
    ):
        raise ValueError(f"`vertices` must be real numbers, got dtype {vertices.dtype}.")
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise ValueError(
            f"`faces` must index the {vertices.shape[0]} vertices, got indices in "
            f"[{faces.min()}, {faces.max()}]."
        )
    big = np.finfo(np.float32).max
    if not np.all(np.isfinite(vertices)) or np.abs(vertices).max() > big:
        raise ValueError("`vertices` must be finite in float32, but some are NaN or infinite.")
    vertices = vertices.astype(np.float32)
    return vertices, faces.astype(np.int64)


def _half_area(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Half the surface area of boxes `(..., 3)`, 0 for empty boxes (float64)."""
    e = np.maximum(hi - lo, 0.0).astype(np.float64)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def _half_area_soa(lo: np.ndarray, hi: np.ndarray, dtype=np.float64) -> np.ndarray:
    """`_half_area` of boxes stored coordinates first, `(3, ...)`, in `dtype`."""
    e = np.maximum(hi - lo, 0.0).astype(dtype, copy=False)
    return e[0] * e[1] + e[1] * e[2] + e[2] * e[0]


def _segment_reduce(op, values: np.ndarray, seg: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """`op` (`np.minimum` or `np.maximum`) over each node's items: `(3, n)` to `(3, m)`.

    `reduceat` for a few long runs; `ufunc.at` when the runs are short (at the deep
    levels, hundreds of thousands of nodes of 1-4 items: 4-5x faster there).
    """
    if offsets.size * 16 < seg.size:
        return op.reduceat(values, offsets, axis=1)
    out = np.full((3, offsets.size), np.inf if op is np.minimum else -np.inf, values.dtype)
    for k in range(3):
        op.at(out[k], seg, values[k])
    return out


def _scan(op, values: np.ndarray, reverse: bool = False) -> np.ndarray:
    """Inclusive scan of `op` along axis 1 of `(k, B, m)`, in place, one step per bin.

    (`np.minimum.accumulate` along a middle axis ran 5-20x slower than these steps.)
    """
    steps = range(values.shape[1] - 2, -1, -1) if reverse else range(1, values.shape[1])
    for j in steps:
        k = j + 1 if reverse else j - 1
        op(values[:, j], values[:, k], out=values[:, j])
    return values


def _cell_boxes(cell, lo, hi, num_cells):
    """Per cell, the box and the count of the items (columns of `(3, n)` boxes) in it."""
    cell_lo = np.full((3, num_cells), np.inf, np.float32)
    cell_hi = np.full((3, num_cells), -np.inf, np.float32)
    for k in range(3):
        np.minimum.at(cell_lo[k], cell, lo[k])
        np.maximum.at(cell_hi[k], cell, hi[k])
    return cell_lo, cell_hi, np.bincount(cell, minlength=num_cells)


def _boundary_costs(cell_lo, cell_hi, cell_count, count, dtype):
    """SAH costs `A_L N_L + A_R N_R` of the bin boundaries of `m` nodes of `B` bins each.

    `cell_lo`, `cell_hi` are `(3, B, m)` bin boxes and `cell_count` `(B, m)` counts, bin
    first, so the prefix and suffix boxes are scans along the bins, vectorized over the
    nodes; boundary `j` puts bins `<= j` left. Areas and costs are computed in `dtype`.
    Returns `(cost, n_left)`, both `(B - 1, m)`; `cost` is `inf` where a side is empty.
    """
    right = _half_area_soa(
        _scan(np.minimum, cell_lo.copy(), reverse=True),
        _scan(np.maximum, cell_hi.copy(), reverse=True),
        dtype,
    )[1:]
    left = _half_area_soa(_scan(np.minimum, cell_lo), _scan(np.maximum, cell_hi), dtype)[:-1]
    n_left = _scan(np.add, cell_count[None].astype(dtype))[0, :-1]
    n_right = count.astype(dtype) - n_left
    cost = left * n_left + right * n_right
    cost[(n_left == 0) | (n_right == 0)] = np.inf
    return cost, n_left


def _bin_costs(seg, bins, lo, hi, num_bins, count, dtype):
    """`_boundary_costs` of items in node `seg` (of `count` items) and bin `bins`."""
    m = count.size
    cell_lo, cell_hi, cell_count = _cell_boxes(bins * m + seg, lo, hi, num_bins * m)
    return _boundary_costs(
        cell_lo.reshape(3, num_bins, m),
        cell_hi.reshape(3, num_bins, m),
        cell_count.reshape(num_bins, m),
        count,
        dtype,
    )


def _sampled_splits(nodes, offsets, count, lo, hi, centroid, c_lo, scale, num_bins, dtype):
    """`(axis, best_bin, best_cost)` of large nodes from `SAMPLE` of their items, all axes.

    The items of a node at regular steps through its range stand for all of them: the
    SAH of every boundary on each of the three axes is evaluated on the sample, and all
    items are then partitioned by the chosen boundary. Binning every item on the axis
    of widest extent only (the rule for smaller nodes) cost the Cornell box with a
    sphere 15 % in SAH; binning every item on all axes, three times the build.
    """
    k = nodes.size
    sub_seg = np.repeat(np.arange(k), SAMPLE)
    items = (
        offsets[nodes][sub_seg] + (np.tile(np.arange(SAMPLE), k) * count[nodes][sub_seg]) // SAMPLE
    )
    sample_lo, sample_hi = lo[:, items], hi[:, items]
    costs, picks = [], []
    for a in range(3):
        where = (centroid[a, items] - c_lo[a, nodes][sub_seg]) * scale[a, nodes][sub_seg]
        bins = np.minimum((where * num_bins).astype(np.int64), num_bins - 1)
        cost, _ = _bin_costs(
            sub_seg, bins, sample_lo, sample_hi, num_bins, np.full(k, SAMPLE), dtype
        )
        picks.append(np.argmin(cost, axis=0))
        costs.append(cost[picks[-1], np.arange(k)])
    axis = np.argmin(np.stack(costs), axis=0)  # the first axis on ties
    return axis, np.stack(picks)[axis, np.arange(k)], np.stack(costs)[axis, np.arange(k)]


def _best_splits(seg, where, lo, hi, num_bins, count, split, dtype, decided):
    """Every node's bins and its best boundary: `(bins, best_bin, best_cost)`.

    `where` places each item's centroid in `[0, 1]` along its node's axis. Nodes of
    `c <= 4` items use `c` bins, of at most 16 items 8 bins, larger ones `num_bins`: a
    small node gains little from more bins than items (the same SAH on the displaced
    spheres), and bin-first arrays would be mostly empty (the deep levels hold hundreds
    of thousands of nodes of 2-4 items). The bins of all nodes are cells of one array,
    reduced in one pass over the items, in which the `m_B` nodes of `B` bins own a
    `(B, m_B)` block, bin first. `best_cost` is `inf` where no boundary has items on both
    sides; with `split = "median"` the boundary is the one nearest the median instead.
    Nodes marked `decided` get their bins only (`best_bin = 0`, `best_cost = inf`).
    """
    m = count.size
    node_bins = np.minimum(
        num_bins, np.where(count <= 4, np.maximum(count, 2), np.where(count <= 16, 8, num_bins))
    )
    item_bins = node_bins[seg]
    bins = np.minimum((where * item_bins).astype(np.int64), item_bins - 1)
    best_bin = np.zeros(m, np.int64)
    best_cost = np.full(m, np.inf)
    # A single item cannot be split; sampled nodes are decided already.
    active = (count > 1) & ~decided
    if not active.any():
        return bins, best_bin, best_cost
    # The nodes of `B` bins own one `(B, m_B)` block of cells, bin first.
    classes = np.unique(node_bins[active])
    node_base = np.zeros(m, np.int64)
    node_stride = np.zeros(m, np.int64)
    blocks, start = [], 0
    for b in classes:
        nodes = np.nonzero(active & (node_bins == b))[0]
        node_base[nodes] = start + np.arange(nodes.size)
        node_stride[nodes] = nodes.size
        blocks.append((int(b), nodes, start))
        start += int(b) * nodes.size
    item_active = active[seg]
    spare = start  # one more cell, for the items of the other nodes
    cell = np.where(item_active, node_base[seg] + bins * node_stride[seg], spare)
    if 2 * np.count_nonzero(item_active) < seg.size:  # mostly decided: reduce the rest only
        keep = np.nonzero(item_active)[0]
        cell_lo, cell_hi, cell_count = _cell_boxes(cell[keep], lo[:, keep], hi[:, keep], spare + 1)
    else:
        cell_lo, cell_hi, cell_count = _cell_boxes(cell, lo, hi, spare + 1)
    for b, nodes, first in blocks:
        k = nodes.size
        block = slice(first, first + b * k)
        cost, n_left = _boundary_costs(
            cell_lo[:, block].reshape(3, b, k),
            cell_hi[:, block].reshape(3, b, k),
            cell_count[block].reshape(b, k),
            count[nodes],
            dtype,
        )
        if split == "median":
            score = np.where(np.isfinite(cost), np.abs(n_left - count[nodes] / 2), np.inf)
        else:
            score = cost
        pick = np.argmin(score, axis=0)  # the first minimum
        best_bin[nodes] = pick
        best_cost[nodes] = cost[pick, np.arange(k)]
    return bins, best_bin, best_cost


def _build_binary(tri_lo, tri_hi, num_bins, max_leaf, traversal_cost, split="sah"):
    """Level-by-level binned-SAH build; nodes in breadth-first creation order.

    Every level splits all of its nodes at once. The items of the level's nodes are kept
    contiguous per node in float32 structure-of-arrays boxes and partitioned in place
    (stably), so no level gathers the triangles at random. Each node bins the centroids
    on the axis of their widest extent (pbrt's rule; binning all three axes built trees
    that traced at the same speed, at three times the cost) and splits at the boundary
    of least SAH cost, the first on ties.
    """
    num = tri_lo.shape[0]
    ids = np.arange(num)
    lo = np.ascontiguousarray(tri_lo.T, np.float32)
    hi = np.ascontiguousarray(tri_hi.T, np.float32)
    perm = np.empty(num, np.int64)
    # SAH costs in float32 where they cannot overflow (A N < 3e24 * 2e9).
    span = float(np.max(hi.max(axis=1) - lo.min(axis=1)))
    dtype = np.float32 if span < 1e12 else np.float64
    # Per-node records, appended level by level.
    starts, counts, lefts, rights, los, his, levels = [], [], [], [], [], [], []
    level_start = np.array([0])
    level_count = np.array([num])
    next_id = 0
    level = 0
    while level_start.size:
        m = level_start.size
        next_id += m
        offsets = np.cumsum(level_count) - level_count
        seg = np.repeat(np.arange(m), level_count)
        node_lo = _segment_reduce(np.minimum, lo, seg, offsets)
        node_hi = _segment_reduce(np.maximum, hi, seg, offsets)
        centroid = lo + hi  # twice the centroid: the bins are the same
        c_lo = _segment_reduce(np.minimum, centroid, seg, offsets)
        extent = _segment_reduce(np.maximum, centroid, seg, offsets) - c_lo
        scale = np.where(extent > 0, 1 / np.where(extent > 0, extent, 1), 0)
        axis = np.argmax(extent, axis=0)  # the widest, first on ties
        sampled = (level_count > 4 * SAMPLE) & (split == "sah")
        if sampled.any():
            big = np.nonzero(sampled)[0]
            axis[big], big_bin, big_cost = _sampled_splits(
                big, offsets, level_count, lo, hi, centroid, c_lo, scale, num_bins, dtype
            )
        # Position of each centroid in its node's range on the node's axis, in [0, 1].
        nodes = np.arange(m)
        item_axis = axis[seg]
        c = np.where(
            item_axis == 0, centroid[0], np.where(item_axis == 1, centroid[1], centroid[2])
        )
        where = (c - c_lo[axis, nodes][seg]) * scale[axis, nodes][seg]
        bins, best_bin, best_cost = _best_splits(
            seg, where, lo, hi, num_bins, level_count, split, dtype, sampled
        )
        if sampled.any():
            best_bin[big], best_cost[big] = big_bin, big_cost
        has_split = np.isfinite(best_cost)
        node_area = _half_area_soa(node_lo, node_hi)
        split_cost = traversal_cost + best_cost / np.where(node_area > 0, node_area, 1.0)
        if split == "median":  # leaves only when small
            leaf = level_count <= max_leaf
        else:
            leaf = (level_count <= max_leaf) & (~has_split | (level_count <= split_cost))
        # The items of leaves are placed; those of split nodes are partitioned stably,
        # left items first (all centroids equal: the first half left).
        local = np.arange(seg.size) - np.repeat(offsets, level_count)
        go_left = np.where(
            np.repeat(has_split, level_count),
            bins <= np.repeat(best_bin, level_count),
            local < np.repeat(level_count // 2, level_count),
        )
        if leaf.any():
            in_leaf = np.repeat(leaf, level_count)
            perm[(np.repeat(level_start, level_count) + local)[in_leaf]] = ids[in_leaf]
        lefts_before = np.concatenate([[0], np.cumsum(go_left)])
        n_left_node = lefts_before[offsets + level_count] - lefts_before[offsets]
        rank_left = lefts_before[:-1] - np.repeat(lefts_before[offsets], level_count)
        new_local = np.where(
            go_left, rank_left, np.repeat(n_left_node, level_count) + local - rank_left
        )
        split_nodes = np.nonzero(~leaf)[0]
        # Positions in the next level's compact arrays (the split nodes' items only).
        kept_count = np.where(leaf, 0, level_count)
        dest = np.repeat(np.cumsum(kept_count) - kept_count, level_count) + new_local
        if leaf.any():
            keep = np.nonzero(~in_leaf)[0]
            source = np.empty(keep.size, np.int64)
            source[dest[keep]] = keep
        else:
            source = np.empty(seg.size, np.int64)
            source[dest] = np.arange(seg.size)
        ids, lo, hi = ids[source], np.take(lo, source, axis=1), np.take(hi, source, axis=1)
        # Children of split nodes form the next level.
        k = split_nodes.size
        child_left = next_id + 2 * np.arange(k)
        left = np.full(m, -1)
        right = np.full(m, -1)
        left[split_nodes] = child_left
        right[split_nodes] = child_left + 1
        starts.append(level_start)
        counts.append(np.where(leaf, level_count, 0))
        lefts.append(left)
        rights.append(right)
        los.append(node_lo.T)
        his.append(node_hi.T)
        levels.append(np.full(m, level))
        nl = n_left_node[split_nodes]
        s = level_start[split_nodes]
        c_all = level_count[split_nodes]
        level_start = np.stack([s, s + nl], axis=1).ravel()
        level_count = np.stack([nl, c_all - nl], axis=1).ravel()
        level += 1
    cat = np.concatenate
    return (
        perm,
        cat(starts),
        cat(counts),
        cat(lefts),
        cat(rights),
        cat(los),
        cat(his),
        cat(levels),
    )


def _depth_first_order(children: np.ndarray, levels: np.ndarray) -> np.ndarray:
    """New index of every node in depth-first order (children `(N, W)`, `-1` none).

    Nodes must be numbered so that children come after parents, level by level.
    """
    n, w = children.shape
    size = np.ones(n, dtype=np.int64)
    num_levels = levels.max() + 1
    by_level = [np.nonzero(levels == lv)[0] for lv in range(num_levels)]
    for nodes in reversed(by_level):
        ch = children[nodes]
        size[nodes] += np.where(ch >= 0, size[np.maximum(ch, 0)], 0).sum(axis=1)
    order = np.zeros(n, dtype=np.int64)
    for nodes in by_level:
        ch = children[nodes]
        ch_size = np.where(ch >= 0, size[np.maximum(ch, 0)], 0)
        first = order[nodes, None] + 1 + np.cumsum(ch_size, axis=1) - ch_size
        valid = ch >= 0
        order[ch[valid]] = first[valid]
    return order


def _collapse(left, right, area, width, keep_root=False):
    """Wide nodes from the binary tree: open the largest-area interior child until full.

    Returns the binary ids of the wide nodes' children `(M, W)` (`-1` empty) and the
    binary id of every wide node, in breadth-first order. With `keep_root` the root's
    two children are not opened (each stays the root of its own wide subtree).
    """
    interior = left >= 0
    if not interior[0]:  # a single leaf: one wide node holding it
        ch = np.full((1, width), -1)
        ch[0, 0] = 0
        return ch, np.array([0])
    wide_nodes = [np.array([0])]
    wide_children = []
    frontier = np.array([0])
    while frontier.size:
        ch = np.full((frontier.size, width), -1)
        ch[:, 0] = left[frontier]
        ch[:, 1] = right[frontier]
        for slot in range(2, width):
            open_area = np.where(
                (ch >= 0) & interior[np.maximum(ch, 0)], area[np.maximum(ch, 0)], -1.0
            )
            if keep_root and frontier[0] == 0:
                open_area[0] = -1.0
            pick = np.argmax(open_area, axis=1)
            rows = np.nonzero(open_area[np.arange(frontier.size), pick] >= 0)[0]
            opened = ch[rows, pick[rows]]
            ch[rows, pick[rows]] = left[opened]
            ch[rows, slot] = right[opened]
        wide_children.append(ch)
        flat = ch.ravel()
        frontier = flat[(flat >= 0) & interior[np.maximum(flat, 0)]]
        if frontier.size:
            wide_nodes.append(frontier)
    return np.concatenate(wide_children), np.concatenate(wide_nodes)


def _largest(values: np.ndarray, count: int) -> np.ndarray:
    """Indices of the `count` largest `values`, largest first (ties: lower index first)."""
    if count == 0:
        return np.zeros(0, np.int64)
    kth = -np.partition(-values, count - 1)[count - 1]
    above = np.nonzero(values > kth)[0]
    top = np.concatenate([above, np.nonzero(values == kth)[0][: count - above.size]])
    return top[np.lexsort((top, -values[top]))]


def _large_triangles(tri_lo, tri_hi, max_count: int) -> np.ndarray:
    """The triangles tested densely ahead of the tree walk: the `k` largest, `k` by cost.

    A ray that meets the scene's box `S` meets the box `B_k` of the triangles left to the
    tree after the `k` largest (by box area) with probability `P_k = A(B_k) / A(S)`
    (Cauchy-Crofton: the measure of lines meeting a convex body is proportional to its
    surface area). Testing those `k` densely costs `k` triangle tests per ray, walking
    the tree about `WALK_COST` of them, so `k` minimizes
    `k + WALK_COST P_k (+ HYBRID_COST if k > 0)`. A room around a detailed object (the
    Cornell box and a sphere) takes the room's walls; a mesh of similar triangles, none.
    Returns the chosen triangles' indices (largest first) and the cost per ray in
    triangle tests (`WALK_COST` when none are set apart).
    """
    count = min(max_count, tri_lo.shape[0] - MAX_LEAF_SIZE - 1)
    if count <= 0:
        return np.zeros(0, np.int64), WALK_COST
    order = _largest(_half_area(tri_lo, tri_hi), count)
    rest = np.ones(tri_lo.shape[0], bool)
    rest[order] = False
    # Boxes of order[k:] and the rest for k = 0 .. count, by suffix minima and maxima.
    rest = rest[:, None]
    lo = np.concatenate([tri_lo[order], tri_lo.min(axis=0, where=rest, initial=np.inf)[None]])
    hi = np.concatenate([tri_hi[order], tri_hi.max(axis=0, where=rest, initial=-np.inf)[None]])
    lo = np.minimum.accumulate(lo[::-1], axis=0)[::-1]
    hi = np.maximum.accumulate(hi[::-1], axis=0)[::-1]
    area = _half_area(lo, hi)
    if area[0] <= 0:
        return np.zeros(0, np.int64), WALK_COST
    k = np.arange(count + 1)
    cost = k + WALK_COST * area / area[0] + np.where(k > 0, HYBRID_COST, 0.0)
    best = int(np.argmin(cost))
    return order[:best], float(cost[best])


def _build_parts(tri_lo, tri_hi, large, num_bins, max_leaf, traversal_cost, split):
    """`_build_binary` of the `large` triangles and of the rest, joined under one root.

    The root's first child is the tree of the large triangles (their rows come first in
    `prim_index`), its second the tree of the rest; node ids and levels are renumbered.
    """
    num = tri_lo.shape[0]
    rest = np.setdiff1d(np.arange(num), large, assume_unique=True)
    parts = []
    for ids in (large, rest):
        parts.append(
            _build_binary(tri_lo[ids], tri_hi[ids], num_bins, max_leaf, traversal_cost, split)
        )
    (p_a, s_a, c_a, l_a, r_a, lo_a, hi_a, v_a), (p_b, s_b, c_b, l_b, r_b, lo_b, hi_b, v_b) = parts
    n_a = s_a.size

    def shift(child, by):
        return np.where(child >= 0, child + by, -1)

    cat = np.concatenate
    return (
        cat([large[p_a], rest[p_b]]),
        cat([[0], s_a, s_b + large.size]),
        cat([[0], c_a, c_b]),
        cat([[1], shift(l_a, 1), shift(l_b, 1 + n_a)]),
        cat([[1 + n_a], shift(r_a, 1), shift(r_b, 1 + n_a)]),
        cat([np.minimum(lo_a[:1], lo_b[:1]), lo_a, lo_b]),
        cat([np.maximum(hi_a[:1], hi_b[:1]), hi_a, hi_b]),
        cat([[0], v_a + 1, v_b + 1]),
    )


def build_bvh(
    vertices,
    faces,
    *,
    width: int = 4,
    num_bins: int = 16,
    max_leaf_size: int = 4,
    traversal_cost: float = 1.0,
    split: str = "sah",
    dense: bool | None = None,
    dense_large: int | None = None,
) -> BVH:
    """Build a binned-SAH BVH over a triangle mesh (host, numpy).

    Splits minimize the surface area heuristic
    `C = C_trav + (A_L N_L + A_R N_R) / A` over `num_bins` centroid bins on each axis;
    a node of at most `max_leaf_size` triangles becomes a leaf when `N <= C`.

    **Arguments:**

    - `vertices`: `(V, 3)` vertex positions (finite).
    - `faces`: `(F, 3)` vertex indices of each triangle, `F >= 1`.
    - `width`: children per node of the traversal tree, 2 or 4.
    - `num_bins`: SAH bins per axis.
    - `max_leaf_size`: most triangles in a leaf, `1 ... MAX_LEAF_SIZE`.
    - `traversal_cost`: cost of a box test relative to a triangle test.
    - `split`: `"sah"`, or `"median"` (the binned split nearest the median of the
      widest centroid axis, leaves only at `max_leaf_size`; for comparison).
    - `dense`: test every ray against every triangle rather than traverse the tree
      (`True`, `False`, or `None`: dense for at most `DENSE_TRIANGLES` triangles unless
      the walk with its large triangles set apart (`dense_large`) is estimated
      cheaper, e.g. a room with a small cluster of triangles; `benchmarks/RESULTS.md`).
      Either gives the same hits.
    - `dense_large`: for a tree walk, the number of largest triangles (by box area) that
      every ray tests densely first; the walk then covers the rest, and only rays whose
      segment meets the rest's box walk it (`None`: chosen by cost, e.g. the walls of a
      room around a detailed object; `0`: none). At most `MAX_LARGE_TRIANGLES`.

    **Returns:**

    A `BVH`. Raises `ValueError` for an empty or malformed mesh.
    """
    import jax.numpy as jnp

    if width not in (2, 4):
        raise ValueError(f"`width` must be 2 or 4, got {width}.")
    if not 1 <= max_leaf_size <= MAX_LEAF_SIZE:
        raise ValueError(f"`max_leaf_size` must be in [1, {MAX_LEAF_SIZE}], got {max_leaf_size}.")
    if split not in ("sah", "median"):
        raise ValueError(f'`split` must be "sah" or "median", got {split!r}.')
    if num_bins < 2:
        raise ValueError(f"`num_bins` must be at least 2, got {num_bins}.")
    if dense not in (None, True, False):
        raise ValueError(f"`dense` must be True, False or None, got {dense!r}.")
    vertices, faces = _validate(vertices, faces)
    num_faces = faces.shape[0]
    if dense_large is not None and not (
        0 <= dense_large <= min(MAX_LARGE_TRIANGLES, num_faces - MAX_LEAF_SIZE - 1)
        or dense_large == 0
    ):
        raise ValueError(
            f"`dense_large` must be None or in [0, {MAX_LARGE_TRIANGLES}] and leave more than "
            f"{MAX_LEAF_SIZE} triangles to the tree, got {dense_large} of {num_faces}."
        )
    tri = vertices[faces]  # (F, 3, 3) float32
    tri_lo = np.minimum(np.minimum(tri[:, 0], tri[:, 1]), tri[:, 2])
    tri_hi = np.maximum(np.maximum(tri[:, 0], tri[:, 1]), tri[:, 2])
    large = np.zeros(0, np.int64)
    if not dense and dense_large is None:
        large, walk_cost = _large_triangles(tri_lo, tri_hi, MAX_LARGE_TRIANGLES)
        # Densely up to the measured crossover, unless setting the large triangles
        # apart makes the walk cheaper still.
        dense = (
            dense is None
            and num_faces <= DENSE_TRIANGLES
            and (large.size == 0 or num_faces <= walk_cost)
        )
    elif not dense:
        large = _largest(_half_area(tri_lo, tri_hi), dense_large)
    dense = bool(dense)
    if dense:
        large = np.zeros(0, np.int64)
    if large.size:
        perm, start, count, left, right, lo, hi, levels = _build_parts(
            tri_lo, tri_hi, large, num_bins, max_leaf_size, traversal_cost, split
        )
    else:
        perm, start, count, left, right, lo, hi, levels = _build_binary(
            tri_lo, tri_hi, num_bins, max_leaf_size, traversal_cost, split
        )
    # Exact float32 boxes: reductions of float32 values are exact, so every triangle lies
    # inside its leaf box and every child box inside its parent's.
    lo = lo.astype(np.float32)
    hi = hi.astype(np.float32)
    # Binary tree, depth first.
    order = _depth_first_order(np.stack([left, right], axis=1), levels)
    n = left.size
    inv = np.empty(n, dtype=np.int64)
    inv[order] = np.arange(n)
    node_second = np.where(right[inv] >= 0, order[np.maximum(right[inv], 0)], -1)
    is_leaf = left < 0
    # Triangles in `prim_index` order, one row each: vertices a, b, c and a flag word
    # flip + 2 * last (last triangle of its leaf).
    fo = faces[perm]
    tri_rot = np.argmin(fo, axis=1)
    fo = np.take_along_axis(fo, (tri_rot[:, None] + np.arange(3)) % 3, axis=1)
    last = np.zeros(len(perm), bool)
    last[(start + count - 1)[is_leaf]] = True
    flags = (fo[:, 1] > fo[:, 2]).astype(np.float32) + 2.0 * last
    tri_data = np.empty((len(perm), 10), np.float32)
    tri_data[:, :9] = vertices[fo].reshape(-1, 9)
    tri_data[:, 9] = flags
    # Wide tree.
    area = _half_area(lo, hi)
    wide_ch, wide_ids = _collapse(left, right, area, width, keep_root=large.size > 0)
    wide_of_node = np.full(n, -1)
    wide_of_node[wide_ids] = np.arange(wide_ids.size)
    wide_levels = np.zeros(wide_ids.size, dtype=np.int64)
    ch_wide = np.where(
        wide_ch >= 0, np.where(left[np.maximum(wide_ch, 0)] >= 0, wide_of_node[wide_ch], -1), -1
    )
    # Levels of wide nodes (parents before children, breadth first).
    depth = 1
    frontier = np.array([0])
    while frontier.size:
        nxt = ch_wide[frontier].ravel()
        nxt = nxt[nxt >= 0]
        if nxt.size:
            wide_levels[nxt] = depth
            depth += 1
        frontier = nxt
    w_order = _depth_first_order(ch_wide, wide_levels)
    m = wide_ids.size
    w_inv = np.empty(m, dtype=np.int64)
    w_inv[w_order] = np.arange(m)
    ch_sorted = wide_ch[w_inv]  # binary ids, rows in depth-first order
    valid = ch_sorted >= 0
    safe = np.maximum(ch_sorted, 0)
    child_is_leaf = left[safe] < 0
    wide_child = np.where(
        child_is_leaf, -start[safe] - 1, w_order[np.maximum(wide_of_node[safe], 0)]
    )
    wide_child = np.where(valid, wide_child, 0).astype(np.int32)
    # The walk starts at the wide root, or at the root of the rest's tree (a hybrid).
    walk_node = right[0] if large.size else 0
    walk_root = int(w_order[wide_of_node[walk_node]])
    wide_box = np.empty((len(ch_sorted), 6, width), np.float32)  # lo_x .. hi_z per child
    wide_box[:, :3] = np.where(valid[..., None], lo[safe], np.inf).transpose(0, 2, 1)
    wide_box[:, 3:] = np.where(valid[..., None], hi[safe], -np.inf).transpose(0, 2, 1)
    return BVH(
        node_lo=jnp.asarray(lo[inv]),
        node_hi=jnp.asarray(hi[inv]),
        node_second=jnp.asarray(node_second.astype(np.int32)),
        node_start=jnp.asarray(start[inv].astype(np.int32)),
        node_count=jnp.asarray(count[inv].astype(np.int32)),
        prim_index=jnp.asarray(perm.astype(np.int32)),
        wide_box=jnp.asarray(wide_box),
        wide_child=jnp.asarray(wide_child),
        tri_data=jnp.asarray(tri_data),
        tri_rot=jnp.asarray(tri_rot.astype(np.int32)),
        vertices=jnp.asarray(vertices),
        faces=jnp.asarray(faces.astype(np.int32)),
        walk_box=jnp.asarray(np.stack([lo[walk_node], hi[walk_node]])),
        width=width,
        depth=depth,
        dense=dense,
        num_large=num_faces if dense else int(large.size),
        walk_root=walk_root,
    )

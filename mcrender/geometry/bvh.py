"""Bounding volume hierarchy: binned-SAH build on the host (numpy, vectorized).

The build splits all nodes of one tree level at once: every triangle of the level
is binned by its centroid into `num_bins` bins per axis of its node's centroid
bounds, the bins' boxes and counts are reduced per node, and a prefix/suffix sweep
gives the surface area heuristic (SAH) cost of every candidate plane,

    C(split) = C_trav + (A_L N_L + A_R N_R) / A,      C(leaf) = N,

(intersection cost 1, `C_trav` the relative cost of a box test). A node becomes a
leaf when it holds at most `max_leaf_size` triangles and the leaf is not dearer
than the best split; a node whose centroids all coincide is split at the median
of its range.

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

MAX_LEAF_SIZE = 16
"""Largest allowed `max_leaf_size`."""

DENSE_TRIANGLES = 64
"""Meshes of at most this many triangles are traversed densely by default (`build_bvh`):
testing a ray against every triangle of a small mesh, in registers, beats walking the
tree (random soups, one core: 2-5x up to 32 triangles, tested in one unrolled block;
1.2-1.5x at 48, 1.1-1.2x at 64, even at 96-128; benchmarks/RESULTS.md).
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

    Static: `width`, `depth` (levels of the wide tree, bounds the traversal stack),
    `dense`: rays are tested against every triangle instead of traversing the tree
    (`mcrender.geometry.traverse`; the default for meshes of at most
    `DENSE_TRIANGLES` triangles).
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
    width: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)
    dense: bool = eqx.field(static=True, default=False)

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
    """Half the surface area of boxes `(..., 3)`, 0 for empty boxes."""
    e = np.maximum(hi - lo, 0.0)
    return e[..., 0] * e[..., 1] + e[..., 1] * e[..., 2] + e[..., 2] * e[..., 0]


def _half_area_soa(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """`_half_area` of boxes stored coordinates first, `(3, ...)`."""
    e = np.maximum(hi - lo, 0.0)
    return e[0] * e[1] + e[1] * e[2] + e[2] * e[0]


def _segment_ids(counts: np.ndarray) -> np.ndarray:
    return np.repeat(np.arange(counts.size), counts)


def _concat_ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """`concatenate([arange(s, s + c) for s, c in zip(starts, counts)])`, vectorized."""
    seg = _segment_ids(counts)
    offsets = np.cumsum(counts) - counts
    return starts[seg] + (np.arange(counts.sum()) - offsets[seg])


def _segmented_scan(op, values: np.ndarray, seg: np.ndarray, span: int, reverse: bool):
    """Inclusive scan of `op` along the last axis within runs of equal `seg`.

    Hillis-Steele doubling: `ceil(log2 span)` vector steps for runs of at most `span`.
    """
    out = values.copy()
    shift = 1
    while shift < min(span, seg.size):
        same = seg[shift:] == seg[:-shift]
        if reverse:
            out[:, :-shift] = np.where(same, op(out[:, :-shift], out[:, shift:]), out[:, :-shift])
        else:
            out[:, shift:] = np.where(same, op(out[:, shift:], out[:, :-shift]), out[:, shift:])
        shift *= 2
    return out


def _bin_sweep(seg, bins, ilo, ihi, num_bins, offsets, level_count):
    """SAH sweep of one axis over the non-empty bins `(node, bin)` of a level.

    Groups (non-empty bins) come in `(node, bin)` order. For group `g` of node `s`
    the candidate split puts groups `<= g` left: cost `A_L N_L + A_R N_R` (`inf` for
    the node's last group). Returns the groups' node, bin, cost and `N_L`.
    """
    key = seg * num_bins + bins
    present = np.zeros(level_count.size * num_bins, bool)
    present[key] = True
    group_of_key = np.cumsum(present) - 1
    g = group_of_key[key]
    keys = np.nonzero(present)[0]
    g_seg, g_bin = np.divmod(keys, num_bins)
    size = keys.size
    g_lo = np.full((3, size), np.inf)
    g_hi = np.full((3, size), -np.inf)
    for k in range(3):
        np.minimum.at(g_lo[k], g, ilo[k])
        np.maximum.at(g_hi[k], g, ihi[k])
    n_left = np.cumsum(np.bincount(g, minlength=size)) - offsets[g_seg]
    left_area = _half_area_soa(
        _segmented_scan(np.minimum, g_lo, g_seg, num_bins, False),
        _segmented_scan(np.maximum, g_hi, g_seg, num_bins, False),
    )
    right_lo = _segmented_scan(np.minimum, g_lo, g_seg, num_bins, True)
    right_hi = _segmented_scan(np.maximum, g_hi, g_seg, num_bins, True)
    has_next = np.zeros(size, bool)
    has_next[:-1] = g_seg[1:] == g_seg[:-1]
    right_area = np.zeros(size)
    right_area[:-1] = _half_area_soa(right_lo[:, 1:], right_hi[:, 1:])
    n_right = level_count[g_seg] - n_left
    cost = np.where(has_next, left_area * n_left + right_area * n_right, np.inf)
    return g_seg, g_bin, cost, n_left


def _first_minimum(score: np.ndarray, g_seg: np.ndarray, m: int):
    """Per node: the smallest `score` of its groups and the first group attaining it."""
    first = np.searchsorted(g_seg, np.arange(m))
    best = np.minimum.reduceat(score, first)
    index = np.arange(score.size)
    at_best = np.where(score == best[g_seg], index, score.size)
    return best, np.minimum.reduceat(at_best, first)


def _build_binary(tri_lo, tri_hi, num_bins, max_leaf, traversal_cost, split="sah"):
    """Level-by-level binned-SAH build; nodes in breadth-first creation order."""
    num = tri_lo.shape[0]
    centroid = 0.5 * (tri_lo + tri_hi)
    perm = np.arange(num)
    # Per-node records, appended level by level.
    starts, counts, lefts, rights, los, his, levels = [], [], [], [], [], [], []
    level_start = np.array([0])
    level_count = np.array([num])
    next_id = 0
    level = 0
    while level_start.size:
        m = level_start.size
        next_id += m
        pos = _concat_ranges(level_start, level_count)
        seg = _segment_ids(level_count)
        offsets = np.cumsum(level_count) - level_count
        items = perm[pos]
        lo = np.minimum.reduceat(tri_lo[items], offsets, axis=0)
        hi = np.maximum.reduceat(tri_hi[items], offsets, axis=0)
        c = centroid[items]
        c_lo = np.minimum.reduceat(c, offsets, axis=0)
        c_hi = np.maximum.reduceat(c, offsets, axis=0)
        extent = c_hi - c_lo
        scale = np.where(extent > 0, num_bins / np.where(extent > 0, extent, 1.0), 0.0)
        bins = np.clip(((c - c_lo[seg]) * scale[seg]).astype(np.int64), 0, num_bins - 1)
        ilo, ihi = tri_lo[items].T, tri_hi[items].T  # (3, n)
        # Per axis: the best split among the non-empty bins of every node (an empty
        # bin's boundary costs the same as the boundary after the last non-empty bin
        # before it, which the first-minimum rule below picks anyway).
        score = np.full((3, m), np.inf)
        cost = np.full((3, m), np.inf)
        split_bin = np.zeros((3, m), np.int64)
        widest = np.argmax(extent, axis=1)
        for axis in range(3):
            g_seg, g_bin, g_cost, g_left = _bin_sweep(
                seg, bins[:, axis], ilo, ihi, num_bins, offsets, level_count
            )
            if split == "median":  # the bin boundary nearest the median on the widest axis
                g_score = np.abs(g_left - level_count[g_seg] / 2).astype(np.float64)
                g_score = np.where(np.isfinite(g_cost) & (widest[g_seg] == axis), g_score, np.inf)
            else:
                g_score = g_cost
            score[axis], pick = _first_minimum(g_score, g_seg, m)
            cost[axis] = np.where(np.isfinite(score[axis]), g_cost[pick], np.inf)
            split_bin[axis] = g_bin[pick]
        best_axis = np.argmin(score, axis=0)  # first axis on ties
        best_bin = split_bin[best_axis, np.arange(m)]
        best_cost = cost[best_axis, np.arange(m)]
        leaf_only_when_small = split == "median"
        node_area = _half_area(lo, hi)
        split_cost = traversal_cost + best_cost / np.where(node_area > 0, node_area, 1.0)
        has_split = np.isfinite(best_cost)
        if leaf_only_when_small:
            leaf = level_count <= max_leaf
        else:
            leaf = (level_count <= max_leaf) & (~has_split | (level_count <= split_cost))
        # Partition each split node's range stably: left items first.
        local = np.arange(pos.size) - offsets[seg]
        go_left = np.where(
            has_split[seg],
            bins[np.arange(pos.size), best_axis[seg]] <= best_bin[seg],
            local < level_count[seg] // 2,  # all centroids equal: median split
        )
        split_item = ~leaf[seg]
        n_left_node = np.bincount(seg, weights=go_left, minlength=m).astype(np.int64)
        rank_left = np.cumsum(go_left) - go_left
        rank_left = rank_left - rank_left[offsets][seg]
        rank_right = local - rank_left
        new_local = np.where(go_left, rank_left, n_left_node[seg] + rank_right)
        new_pos = level_start[seg] + new_local
        perm[new_pos[split_item]] = items[split_item]
        # Children of split nodes form the next level.
        split_nodes = np.nonzero(~leaf)[0]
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
        los.append(lo)
        his.append(hi)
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


def _collapse(left, right, area, width):
    """Wide nodes from the binary tree: open the largest-area interior child until full.

    Returns the binary ids of the wide nodes' children `(M, W)` (`-1` empty) and the
    binary id of every wide node, in breadth-first order.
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
      (`True`, `False`, or `None`: dense for at most `DENSE_TRIANGLES` triangles, where
      it is the faster of the two; `benchmarks/RESULTS.md`). Either gives the same hits.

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
    tri = vertices[faces]  # (F, 3, 3) float32
    tri_lo = tri.min(axis=1).astype(np.float64)
    tri_hi = tri.max(axis=1).astype(np.float64)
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
    tri_data = np.concatenate([vertices[fo].reshape(-1, 9), flags[:, None]], axis=1)
    # Wide tree.
    area = _half_area(lo, hi)
    wide_ch, wide_ids = _collapse(left, right, area, width)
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
    box_lo = np.where(valid[..., None], lo[safe], np.inf)  # (M, W, 3)
    box_hi = np.where(valid[..., None], hi[safe], -np.inf)
    wide_box = np.concatenate([box_lo, box_hi], axis=2).transpose(0, 2, 1).astype(np.float32)
    return BVH(
        node_lo=jnp.asarray(lo[inv]),
        node_hi=jnp.asarray(hi[inv]),
        node_second=jnp.asarray(node_second.astype(np.int32)),
        node_start=jnp.asarray(start[inv].astype(np.int32)),
        node_count=jnp.asarray(count[inv].astype(np.int32)),
        prim_index=jnp.asarray(perm.astype(np.int32)),
        wide_box=jnp.asarray(wide_box),
        wide_child=jnp.asarray(wide_child),
        tri_data=jnp.asarray(tri_data.astype(np.float32)),
        tri_rot=jnp.asarray(tri_rot.astype(np.int32)),
        vertices=jnp.asarray(vertices),
        faces=jnp.asarray(faces.astype(np.int32)),
        width=width,
        depth=depth,
        dense=len(faces) <= DENSE_TRIANGLES if dense is None else dense,
    )

"""Jitted BVH traversal: closest hit (`intersect`) and any hit (`occluded`).

Rays are traced by a pool of `pool` lanes (structure of arrays, one entry per
lane). Each step, every lane does one unit of work on its current item: an
interior node (slab test of its `W` child boxes, children ordered near first, the
nearest taken next, the others pushed on a small per-lane stack) or one triangle
of a leaf (the watertight test; the next triangle of the leaf follows, after the
last one the stack is popped). Under vectorization every step costs one node test
plus one triangle test for every lane, so the unit of work is kept small and equal.
A lane whose stack runs empty has finished its ray: every `refill_every` steps
finished lanes write their results and take the next rays of the batch
(persistent threads), so a slow ray never holds the whole batch, only its lane.

Performance notes (XLA CPU, measured in benchmarks/RESULTS.md): gathered node and
triangle rows are used as structure of arrays (one `(pool,)` array per field); the
slab results, the transposed triangle rows and the triangle results are each one
materialized array (`mcrender._xla.materialize`), because XLA otherwise recomputes
a value (and re-reads its strided inputs) in each of its consumers; the children
pushed on the stack are written as one window per lane.

**Dense traversal** (`bvh.dense`, the default for small meshes): every ray is tested
against every triangle, on tiles of `DENSE_TILE` rays: a mesh of at most `DENSE_UNROLL`
triangles in one unrolled block, a larger one in a loop over blocks of `DENSE_GROUP`.
Only the running closest `t` and triangle row are carried, so a tile's ray constants
and the running minimum stay in registers (carrying the barycentrics too, or looping
one triangle at a time, made every test a round trip through memory and ran 1.5-3x
slower); the barycentrics are recomputed for the winner. On the 32-triangle Cornell box
this is 5x the tree walk. Ties in `t` go to the first triangle in `tri_data` order (the
tree walk keeps the first one it finds); both are closest hits.

Under `vmap` (the integrators' per-sample kernels call `intersect` with one ray)
a `custom_vmap` rule flattens the vmapped rays into one batch for the pool
traversal; batching the loop itself ran about 13x slower (see `_with_batched_rule`).

Visibility is not differentiable (no edge sampling): inputs and outputs pass
through `lax.stop_gradient`.
"""

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender._typing import Array, Bool, Float, Int
from mcrender._xla import materialize
from mcrender.geometry.bvh import BVH
from mcrender.geometry.triangle import ShearedRay, intersect_sheared, shear_points, shear_ray

_DONE = np.int32(np.iinfo(np.int32).min)  # "no item": the lane's stack is empty
_GAMMA3 = (
    3 * float(np.finfo(np.float32).eps) * 0.5 / (1 - 3 * float(np.finfo(np.float32).eps) * 0.5)
)
_FAR_SCALE = 1.0 + 2.0 * _GAMMA3  # pbrt's conservative slab test: tfar *= 1 + 2 gamma_3
_TINY = 1e-20  # |d| below this is treated as +-1e-20 for the inverse direction


class Hit(eqx.Module):
    """Closest hits of a batch of rays.

    - `t`: ray parameter of the hit, `inf` on a miss.
    - `prim`: triangle index, `-1` on a miss.
    - `u, v`: barycentrics of vertices 1 and 2, `p = (1 - u - v) p0 + u p1 + v p2`
      (0 on a miss).
    """

    t: Float[Array, " n"]
    prim: Int[Array, " n"]
    u: Float[Array, " n"]
    v: Float[Array, " n"]


class _Rays(NamedTuple):
    """Per-lane ray constants."""

    ox: Array
    oy: Array
    oz: Array
    ix: Array  # inverse direction
    iy: Array
    iz: Array
    kx: Array  # watertight permutation and shear
    ky: Array
    kz: Array
    sx: Array
    sy: Array
    sz: Array


class _Lanes(NamedTuple):
    rid: Array  # ray id of the lane, n when idle
    ray: _Rays
    t: Array  # closest t so far (starts at t_max)
    code: Array  # row in tri_data of the closest hit, -1 none
    cur: Array  # current item: node >= 0, triangle row -(i + 1), or _DONE
    sp: Array  # stack size; stack[:, 0] holds _DONE
    stack: Array  # (pool, stack_capacity(bvh)) int32


def _ray_constants(ox, oy, oz, dx, dy, dz) -> _Rays:
    def inverse(d):
        return 1.0 / jnp.where(jnp.abs(d) < _TINY, jnp.where(d < 0, -_TINY, _TINY), d)

    sheared = shear_ray(dx, dy, dz)
    return _Rays(
        ox,
        oy,
        oz,
        inverse(dx),
        inverse(dy),
        inverse(dz),
        sheared.kx,
        sheared.ky,
        sheared.kz,
        sheared.sx,
        sheared.sy,
        sheared.sz,
    )


def _once(fn, anchor):
    """`fn()` computed once into its own buffers (`materialize` without the copy)."""
    shapes = jax.eval_shape(fn)
    token = jnp.ravel(anchor)[0] >= 0
    zeros = lambda: jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)  # noqa: E731
    return jax.lax.cond(token, fn, zeros)


def _soa(rows):
    """Gathered rows `(pool, k)` as `(k, pool)`: each field one contiguous array."""
    return rows.T


def _slab_keys(box, ray: _Rays, t_max, is_node):
    """Slab test of the `W` child boxes per lane: `(W, pool)` entry distances.

    `keys[i]` is child `i`'s entry distance `t_near` where the ray meets its box
    before `t_max` (and the lane is at a node), `inf` elsewhere. Structure of arrays:
    one `(pool,)` array per child and coordinate, which XLA's CPU backend vectorizes
    far better than `(pool, W)` rows; the result is one stacked, materialized array, so
    that the strided reads of the gathered boxes happen in one fusion.
    """
    width = box.shape[0] // 6
    positive = (ray.ix >= 0, ray.iy >= 0, ray.iz >= 0)
    origin = (ray.ox, ray.oy, ray.oz)
    inverse = (ray.ix, ray.iy, ray.iz)
    keys = []
    for i in range(width):
        near, far = [], []
        for k in range(3):
            lo, hi = box[k * width + i], box[(k + 3) * width + i]
            near_plane = jnp.where(positive[k], lo, hi)
            far_plane = jnp.where(positive[k], hi, lo)
            near.append((near_plane - origin[k]) * inverse[k])
            far.append((far_plane - origin[k]) * inverse[k])
        t_near = jnp.maximum(jnp.maximum(near[0], near[1]), jnp.maximum(near[2], 0.0))
        t_far = jnp.minimum(jnp.minimum(far[0], far[1]), far[2]) * _FAR_SCALE
        hit = is_node & (t_near <= jnp.minimum(t_far, t_max))
        keys.append(jnp.where(hit, t_near, jnp.inf))
    return materialize(jnp.stack(keys), ray.kz)


def _triangle_test(bvh: BVH, item, ray: _Rays, t_max):
    """Watertight test of one triangle per lane: `(hit, t, b1, b2, last)`.

    The gathered rows are transposed once (`materialize`), and the results leave as
    one stacked array: its fusion evaluates the test once per lane, where separate
    outputs would each be a fusion recomputing the edge functions.
    """
    row = _once(lambda: _soa(bvh.tri_data[item]), ray.kz)  # (10, pool)
    _, t, _, _ = _test_row(row, ray, t_max)
    flags = row[9]
    # One stacked result (one fusion reads the gathered rows once), then unpacked.
    t, flags = materialize(jnp.stack([t, flags]), ray.kz)
    return t < jnp.inf, t, flags >= 2.0


@jax.named_scope("step")
def _step(bvh: BVH, st: _Lanes, any_hit: bool) -> _Lanes:
    """One unit of work per lane: visit the current node or test one triangle of a leaf.

    A lane whose nearest child is a leaf tests that leaf's first triangle in the same
    step (1.1 of 14.5 steps per incoherent ray saved on the 100k sphere; +1-3 % rays/s,
    the triangle's gather now waits for the node's ranks).
    """
    pool = st.cur.shape[0]
    lanes = jnp.arange(pool)
    active = st.cur != _DONE
    is_node = st.cur >= 0
    is_leaf = active & ~is_node
    node = jnp.where(is_node, st.cur, 0)
    box = _soa(bvh.wide_box.reshape(bvh.wide_box.shape[0], -1)[node])
    child = _soa(bvh.wide_child[node])
    width = child.shape[0]
    keys = list(_slab_keys(box, st.ray, st.t, is_node))
    hits = [k < jnp.inf for k in keys]
    num_hit = sum(h.astype(jnp.int32) for h in hits)
    ranks = [
        sum(
            ((keys[j] < keys[i]) | ((keys[j] == keys[i]) & (j < i))).astype(jnp.int32)
            for j in range(width)
            if j != i
        )
        for i in range(width)
    ]
    ranks, num_hit = materialize((ranks, num_hit), st.sp)
    nearest = sum(jnp.where(hits[i] & (ranks[i] == 0), child[i], 0) for i in range(width))
    # The hit children other than the nearest go on the stack farthest first: slot `j`
    # above the top gets the child of rank `num_hit - 1 - j`. All `W - 1` slots are
    # written in one contiguous window (slots past the pushed ones are above the new
    # top and never read; a finished lane, `sp = 0`, must not overwrite the sentinel).
    slots = jnp.stack(
        [
            sum(
                jnp.where(hits[i] & (ranks[i] == num_hit - 1 - j), child[i], 0)
                for i in range(width)
            )
            for j in range(width - 1)
        ],
        axis=1,
    )
    stack = jax.vmap(jax.lax.dynamic_update_slice)(st.stack, slots, jnp.maximum(st.sp, 1)[:, None])
    # A lane that descends into a leaf tests its first triangle in the same step.
    descend = num_hit > 0
    into_leaf = is_node & descend & (nearest < 0)
    at_triangle = is_leaf | into_leaf
    triangle = jnp.where(is_leaf, st.cur, nearest)  # -(row + 1)
    item = jnp.where(at_triangle, -triangle - 1, 0)
    hit, t_tri, last = _triangle_test(bvh, item, st.ray, st.t)
    closer = at_triangle & hit
    t = jnp.where(closer, t_tri, st.t)
    code = jnp.where(closer, item, st.code)
    sp = jnp.where(descend, st.sp + num_hit - 1, st.sp)
    next_tri = at_triangle & ~last
    pop = active & ((is_node & ~descend) | (at_triangle & last))
    popped = stack[lanes, jnp.maximum(sp - 1, 0)]
    cur = jnp.where(
        next_tri, triangle - 1, jnp.where(pop, popped, jnp.where(descend, nearest, st.cur))
    )
    cur = jnp.where(active, cur, _DONE)
    sp = jnp.where(pop, sp - 1, sp)
    if any_hit:
        cur = jnp.where(closer, _DONE, cur)
    return st._replace(t=t, code=code, cur=cur, sp=sp, stack=stack)


MIN_LANES = 64
"""Fewest lanes `lanes_for` gives a batch (fewer cost more steps than they save)."""


def lanes_for(n: int) -> int:
    """Lanes for a batch of `n` rays: `max(MIN_LANES, n // 32)` (at most `pool`).

    The walk runs until its slowest ray is done, every step costing all lanes: a
    small batch in many lanes is mostly idle lanes. The path tracer's calls of 8,192
    rays (some 1,600 walking the sphere in the Cornell box) ran 2.7x the paths/s with
    256 lanes as with 2,048; a million rays, within 4 % for 256-2,048 lanes.
    """
    return max(MIN_LANES, n // 32)


def stack_capacity(bvh: BVH) -> int:
    """Entries of a lane's stack: the sentinel, `W - 1` per level, and one push window.

    A lane at a node of level `l` (root 0) holds at most `1 + (W - 1) l` entries; its
    push writes a full window of `W - 1` slots above them.
    """
    return (bvh.width - 1) * (bvh.depth + 1) + 2


DENSE_GROUP = 8
"""Triangles tested per iteration of the dense loop (unrolled in its body)."""

DENSE_TILE = 4096
"""Rays per tile of the dense loop (a tile's ray constants stay in cache)."""


def _opaque(count: int, anchor):
    """`count` as a value the compiler cannot see: a loop bound XLA will not unroll.

    XLA inlines a loop of one iteration and unrolls short ones (a loop over 2-4 blocks
    of 32 tests ran 30x slower and compiled for 13 s), so a loop whose trip count
    depends on the mesh would change its code, speed and compile time with the count.
    `anchor` is a runtime integer array whose first element is `>= 0` (a ray's axis).
    """
    return jnp.int32(count) + jnp.minimum(jnp.ravel(anchor)[0], 0).astype(jnp.int32)


@jax.named_scope("dense")
def _dense_code(rows, ray: _Rays, t_max):
    """`(code, t)`: row of each ray's closest hit in `(0, t_max)` among `rows` (`-1`, `t_max`).

    `argmin_r t_r` by the watertight test, ties to the first row: a loop over tiles of
    `DENSE_TILE` rays, in each a loop over groups of `DENSE_GROUP` rows unrolled in its
    body, then the `count mod DENSE_GROUP` remaining rows unrolled. Both loops have
    opaque trip counts, so the cost grows with the row count in steps of one row and
    the code does not change with it. A group carries only the row of the closest hit
    so far and starts from its `t`, tested again: a second output `t` would be a second
    fusion redoing the group's tests, where now one fusion keeps the running minimum
    and the tile's ray constants in registers.
    """
    n = t_max.shape[0]
    count = rows.shape[0]
    num_groups = count // DENSE_GROUP
    tile = min(DENSE_TILE, n)
    num_tiles = -(-n // tile)
    pad = num_tiles * tile - n
    # Padded rays have t_max = 0 and hit nothing.
    ray = _Rays(*(jnp.pad(a, (0, pad), mode="edge") for a in ray))
    t_max = jnp.pad(t_max, (0, pad))

    def closest(i, out):
        tile_ray = _Rays(*(jax.lax.dynamic_slice_in_dim(a, i * tile, tile) for a in ray))
        tile_t_max = jax.lax.dynamic_slice_in_dim(t_max, i * tile, tile)

        def t_of(code):
            """The `t` of each ray's hit on row `code` (`t_max` where `-1`), tested again."""
            # Gathered apart from the tests (a gather in their fusion keeps it from vectorizing).
            best = _once(lambda: _soa(rows[jnp.maximum(code, 0)]), tile_ray.kz)
            _, t_best, _, _ = _test_row(best, tile_ray, jnp.inf)
            return jnp.where(code >= 0, t_best, tile_t_max)

        def tests(code, first, block):
            """`code` after testing the rows `block` (numbered from `first`) in order."""
            t = t_of(code)
            for k in range(block.shape[0]):
                hit, t_row, _, _ = _test_row(block[k], tile_ray, t)
                t = jnp.where(hit, t_row, t)
                code = jnp.where(hit, first + k, code)
            return code

        def group(g, code):
            block = jax.lax.dynamic_slice_in_dim(rows, g * DENSE_GROUP, DENSE_GROUP)
            return tests(code, g * DENSE_GROUP, block)

        code = jnp.full(tile, -1, jnp.int32)
        if num_groups:
            code = jax.lax.fori_loop(0, _opaque(num_groups, ray.kz), group, code)
        if count > num_groups * DENSE_GROUP:
            code = tests(code, num_groups * DENSE_GROUP, rows[num_groups * DENSE_GROUP :])
        return tuple(
            jax.lax.dynamic_update_slice_in_dim(o, x, i * tile, 0)
            for o, x in zip(out, (code, t_of(code)), strict=True)
        )

    out = (jnp.full(num_tiles * tile, -1, jnp.int32), jnp.zeros(num_tiles * tile))
    code, t = jax.lax.fori_loop(0, _opaque(num_tiles, ray.kz), closest, out)
    return code[:n], t[:n]


@jax.named_scope("winner")
def _winner(rows, code, ray: _Rays):
    """`(t, b1, b2)` of each ray's hit on row `code` of `rows` (`inf, 0, 0` where `-1`).

    One more watertight test of the winning row, materialized (each consumer of the
    results would otherwise redo it).
    """
    winner = _once(lambda: _soa(rows[jnp.maximum(code, 0)]), ray.kz)
    _, t, b1, b2 = _test_row(winner, ray, jnp.full(code.shape, jnp.inf))
    hit = code >= 0
    return materialize(
        jnp.stack([jnp.where(hit, t, jnp.inf), jnp.where(hit, b1, 0.0), jnp.where(hit, b2, 0.0)]),
        ray.kz,
    )


def _meets_box(box, ray: _Rays, t_max):
    """Whether each ray's segment `(0, t_max)` meets `box` (`(2, 3)`: lo, hi).

    The slab test of the walk's nodes (conservative, monotone in the box): a ray that
    misses the box misses every node and triangle inside it.
    """
    origin = (ray.ox, ray.oy, ray.oz)
    inverse = (ray.ix, ray.iy, ray.iz)
    near, far = [], []
    for k in range(3):
        a = (box[0, k] - origin[k]) * inverse[k]
        b = (box[1, k] - origin[k]) * inverse[k]
        near.append(jnp.minimum(a, b))
        far.append(jnp.maximum(a, b))
    t_near = jnp.maximum(jnp.maximum(near[0], near[1]), jnp.maximum(near[2], 0.0))
    t_far = jnp.minimum(jnp.minimum(far[0], far[1]), far[2]) * _FAR_SCALE
    return t_near <= jnp.minimum(t_far, t_max)


def _test_row(row, ray: _Rays, t_max):
    """The watertight test of the triangle `row` of `tri_data` (10 values, broadcast)."""
    sheared = ShearedRay(ray.kx, ray.ky, ray.kz, ray.sx, ray.sy, ray.sz)
    x, y, z = zip(
        *(
            shear_points(
                sheared, row[3 * v], row[3 * v + 1], row[3 * v + 2], ray.ox, ray.oy, ray.oz
            )
            for v in range(3)
        ),
        strict=True,
    )
    flip = (row[9] == 1.0) | (row[9] == 3.0)
    return intersect_sheared(x, y, z, flip, t_max)


def _trace(bvh: BVH, origins, directions, t_max, *, any_hit: bool, pool: int, refill_every: int):
    """`(t, code, b1, b2)` of each ray's closest hit (`code`: row of `tri_data`, -1 none).

    The large triangles (all of a dense mesh) are tested densely first; the rays whose
    segment up to that hit meets the walked subtree's box then walk it. With `any_hit`,
    `code >= 0` says some hit was found and `b1, b2` are `None`.
    """
    # The rays' producers (e.g. the origin offset of a spawned ray) would otherwise be
    # recomputed once per coordinate below.
    origins, directions, t_max = materialize((origins, directions, t_max), bvh.prim_index)
    n = origins.shape[0]
    ray = materialize(
        _ray_constants(*(origins[:, k] for k in range(3)), *(directions[:, k] for k in range(3))),
        bvh.prim_index,
    )
    t, code = t_max, jnp.full(n, -1, jnp.int32)
    if bvh.num_large:
        code, t = _dense_code(bvh.tri_data[: bvh.num_large], ray, t_max)
        if bvh.dense:  # the closest hit answers the any-hit query too
            t, b1, b2 = _winner(bvh.tri_data, code, ray)
            return t, code, b1, b2
    need = _meets_box(bvh.walk_box, ray, t)
    if any_hit:
        need = need & (code < 0)
    t, code = _walk(bvh, origins, directions, t, code, need, any_hit, pool, refill_every)
    if any_hit:
        return t, code, None, None
    _, b1, b2 = _winner(bvh.tri_data, code, ray)
    return t, code, b1, b2


@jax.named_scope("walk")
def _walk(bvh: BVH, origins, directions, t, code, need, any_hit, pool, refill_every):
    """`(t, code)` after the rays marked `need` walk the tree from `bvh.walk_root`.

    The walking rays are listed first (`order`), and a pool of `pool` lanes takes them in
    that order: every `refill_every` steps finished lanes write their results and load
    the next rays. A ray's result depends on it alone, not on the other rays.
    """
    n = origins.shape[0]
    pool = max(1, min(pool, lanes_for(n), n))
    capacity = stack_capacity(bvh)
    count = jnp.sum(need, dtype=jnp.int32)
    rank = jnp.cumsum(need, dtype=jnp.int32) - 1
    order = (
        jnp.full(n, n, jnp.int32)
        .at[jnp.where(need, rank, n)]
        .set(jnp.arange(n, dtype=jnp.int32), mode="drop")
    )
    soa = (
        origins[:, 0],
        origins[:, 1],
        origins[:, 2],
        directions[:, 0],
        directions[:, 1],
        directions[:, 2],
        t,
        code,
    )

    def load(rid):
        ray_id = order[jnp.minimum(rid, n - 1)]
        safe = jnp.minimum(ray_id, n - 1)
        ox, oy, oz, dx, dy, dz, tm, c = (a[safe] for a in soa)
        return _ray_constants(ox, oy, oz, dx, dy, dz), tm, c, ray_id

    lane = jnp.arange(pool, dtype=jnp.int32)
    live = lane < count
    ray0, tm0, code0, _ = load(lane)
    lanes0 = _Lanes(
        rid=jnp.where(live, lane, n),
        ray=ray0,
        t=tm0,
        code=code0,
        cur=jnp.where(live, bvh.walk_root, _DONE),
        sp=jnp.ones(pool, jnp.int32),
        stack=jnp.zeros((pool, capacity), jnp.int32).at[:, 0].set(_DONE),
    )

    def refill(st: _Lanes, next_rid, out):
        finished = (st.cur == _DONE) & (st.rid < n)
        dst = jnp.where(finished, order[jnp.minimum(st.rid, n - 1)], n)
        out = tuple(
            o.at[dst].set(v, mode="drop") for o, v in zip(out, (st.t, st.code), strict=True)
        )
        rank = jnp.cumsum(finished) - 1
        new_rid = jnp.where(finished, next_rid + rank, st.rid).astype(jnp.int32)
        new_rid = jnp.where(finished & (new_rid >= count), n, new_rid)
        fresh = finished & (new_rid < n)
        ray, tm, c, _ = load(new_rid)
        ray = _Rays(*(jnp.where(fresh, a, b) for a, b in zip(ray, st.ray, strict=True)))
        st = _Lanes(
            rid=new_rid,
            ray=ray,
            t=jnp.where(fresh, tm, st.t),
            code=jnp.where(fresh, c, st.code),
            cur=jnp.where(fresh, bvh.walk_root, st.cur),
            sp=jnp.where(fresh, 1, st.sp),
            stack=st.stack,
        )
        next_rid = jnp.minimum(next_rid + jnp.sum(finished), count)
        return st, next_rid, out

    def cond(carry):
        st, next_rid, _ = carry
        return (next_rid < count) | jnp.any(st.rid < n)

    def body(carry):
        st, next_rid, out = carry
        st = jax.lax.fori_loop(0, refill_every, lambda _, s: _step(bvh, s, any_hit), st)
        return refill(st, next_rid, out)

    start = (lanes0, jnp.minimum(count, pool), (t, code))
    _, _, (t, code) = jax.lax.while_loop(cond, body, start)
    return t, code


def _as_rays(origins, directions):
    origins = jax.lax.stop_gradient(jnp.asarray(origins, jnp.float32))
    directions = jax.lax.stop_gradient(jnp.asarray(directions, jnp.float32))
    if origins.ndim != 2 or origins.shape[1] != 3 or directions.shape != origins.shape:
        raise ValueError(
            "`origins` and `directions` must both have shape (n, 3), got "
            f"{origins.shape} and {directions.shape}."
        )
    return origins, directions


def _with_batched_rule(traced):
    """A `custom_vmap` rule that traces a vmapped call as one larger batched call.

    `traced(bvh, *ray_args)` takes `(n, ...)` ray arrays and returns `(n,)` arrays. Under
    `vmap` with axis size `B` the ray arguments become `(B, n, ...)`; instead of
    batching the traversal loop (every lane of a `while_loop` then runs until the
    slowest ray of the whole batch is done, without refill, and every step's
    conditionals turn into selects), the rays are flattened to `(B n, ...)` and traced
    by the pool traversal, and the results reshaped to `(B, n)`. Nested `vmap`s
    apply the rule once per level. A batched BVH falls back to vmapping the loop.
    """

    def rule(axis_size, in_batched, bvh, *rays):
        if any(jax.tree.leaves(in_batched[0])):
            in_axes = (jax.tree.map(lambda b: 0 if b else None, in_batched[0]),)
            in_axes += tuple(0 if b else None for b in in_batched[1:])
            out = jax.vmap(traced.fun, in_axes=in_axes)(bvh, *rays)
            return out, jax.tree.map(lambda _: True, out)
        n = rays[0].shape[1] if in_batched[1] else rays[0].shape[0]
        flat = []
        for ray, batched in zip(rays, in_batched[1:], strict=True):
            if not batched:
                ray = jnp.broadcast_to(ray, (axis_size, *ray.shape))
            flat.append(ray.reshape(axis_size * n, *ray.shape[2:]))
        out = traced(bvh, *flat)
        out = jax.tree.map(lambda x: x.reshape(axis_size, n, *x.shape[1:]), out)
        return out, jax.tree.map(lambda _: True, out)

    traced.def_vmap(rule)
    return traced


@functools.cache
def _closest_fn(pool: int, refill_every: int):
    """`(bvh, origins, directions) -> (t, code, b1, b2)` with the batching rule."""

    @jax.custom_batching.custom_vmap
    def traced(bvh, origins, directions):
        n = origins.shape[0]
        return _trace(
            bvh,
            origins,
            directions,
            jnp.full(n, jnp.inf),
            any_hit=False,
            pool=pool,
            refill_every=refill_every,
        )

    return _with_batched_rule(traced)


@functools.cache
def _any_fn(pool: int, refill_every: int):
    """`(bvh, origins, directions, t_max) -> code` with the batching rule."""

    @jax.custom_batching.custom_vmap
    def traced(bvh, origins, directions, t_max):
        _, code, _, _ = _trace(
            bvh, origins, directions, t_max, any_hit=True, pool=pool, refill_every=refill_every
        )
        return code

    return _with_batched_rule(traced)


@eqx.filter_jit
def intersect(
    bvh: BVH,
    origins: Float[Array, "n 3"],
    directions: Float[Array, "n 3"],
    *,
    pool: int = 2048,
    refill_every: int = 4,
) -> Hit:
    """Closest hit of each ray `o + t d`, `t > 0`, with the mesh of `bvh`.

    `t* = min { t > 0 : o + t d in some triangle }` by a watertight test (a ray
    through a shared edge or vertex of a closed mesh cannot slip through);
    `d` need not be normalized (`t` is in units of `|d|`).

    **Arguments:**

    - `bvh`: from `build_bvh`.
    - `origins`, `directions`: `(n, 3)` rays.
    - `pool`: most lanes traced at once (persistent threads); a batch of `n` rays
      uses `min(pool, lanes_for(n))`.
    - `refill_every`: traversal steps between two refills of finished lanes.

    **Returns:**

    A `Hit` with `t` (`inf` on a miss), `prim` (`-1`), barycentrics `u, v` of
    vertices 1 and 2. Not differentiable (`stop_gradient`).
    """
    origins, directions = _as_rays(origins, directions)
    n = origins.shape[0]
    if n == 0:
        z = jnp.zeros(0)
        return Hit(t=z, prim=jnp.zeros(0, jnp.int32), u=z, v=z)
    t, code, b1, b2 = _closest_fn(pool, refill_every)(bvh, origins, directions)
    missed = code < 0
    prim = jnp.where(missed, -1, bvh.prim_index[jnp.maximum(code, 0)])
    rot = bvh.tri_rot[jnp.maximum(code, 0)]
    weights = jnp.stack([1.0 - b1 - b2, b1, b2], axis=1)  # of stored vertices a, b, c

    def weight_of(vertex):  # face vertex j is stored vertex (j - rot) mod 3
        return jnp.take_along_axis(weights, ((vertex - rot) % 3)[:, None], axis=1)[:, 0]

    u = jnp.where(missed, 0.0, weight_of(1))
    v = jnp.where(missed, 0.0, weight_of(2))
    hit = Hit(t=jnp.where(missed, jnp.inf, t), prim=prim, u=u, v=v)
    return jax.lax.stop_gradient(hit)


@eqx.filter_jit
def occluded(
    bvh: BVH,
    origins: Float[Array, "n 3"],
    directions: Float[Array, "n 3"],
    t_max: Float[Array, " n"],
    *,
    pool: int = 2048,
    refill_every: int = 4,
) -> Bool[Array, " n"]:
    """Whether each ray `o + t d` hits the mesh at some `t` in `(0, t_max)` (any hit).

    Traversal stops at the first hit found (shadow rays). Consistent with
    `intersect`: `occluded(t_max) == (intersect().t < t_max)` up to rays whose
    closest hit lies at `t_max` within rounding.

    **Arguments:**

    - `bvh`: from `build_bvh`.
    - `origins`, `directions`: `(n, 3)` rays.
    - `t_max`: `(n,)` or scalar exclusive bound (e.g. `1 - eps` for a segment to a
      light point with `d = p_light - o`).
    - `pool`, `refill_every`: as for `intersect`.

    **Returns:**

    `(n,)` booleans. Not differentiable (`stop_gradient`).
    """
    origins, directions = _as_rays(origins, directions)
    n = origins.shape[0]
    t_max = jax.lax.stop_gradient(jnp.broadcast_to(jnp.asarray(t_max, jnp.float32), (n,)))
    if n == 0:
        return jnp.zeros(0, bool)
    code = _any_fn(pool, refill_every)(bvh, origins, directions, t_max)
    return code >= 0

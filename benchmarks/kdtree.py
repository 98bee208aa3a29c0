"""Photon kd-tree throughput: mcrender's jitted queries vs scipy's cKDTree (one thread).

    taskset -c 0 python benchmarks/kdtree.py [--points N] [--queries N] [--k 50] [--quick]
    taskset -c 0 python benchmarks/kdtree.py --variants     # the k-best lists not kept

Point sets (1,000,000 points each by default), queries drawn from the same distribution
(photon-map lookups happen at surface points too):

- `box`: photon-like, uniform by area on the surfaces of a Cornell-box-like room (floor,
  ceiling, back and side walls of the unit cube, and two blocks);
- `cube`: uniform in the unit cube.

For each set: build times (mcrender's host build; cKDTree's default balanced build), the
k-NN query (`knn`, k = 50) against `cKDTree.query(k=50, workers=1)`, and the fixed-radius
query (`radius_search`, `max_count = 128`) against `cKDTree.query_ball_point(r,
return_length=True, workers=1)` at the median k-th neighbour distance (about k points
per ball). The competitors alternate and the best of `--repeats` runs is kept; ratios
compare numbers of the same run only. Both wall-clock rates and rates per second of
process CPU time are reported: this machine is shared, and CPU time is what each
competitor actually got. jit compile time is measured apart from the runs
(`lower().compile()` after `jax.clear_caches()`). "agree" is the fraction of queries with
the same neighbour set (cKDTree computes distances in float64 from the float32 points:
near-ties may be decided differently) or the same ball count. On the `box` set the
k-NN query is also timed the way per-sample kernels call it,
`vmap(lambda q: knn(tree, q, k))`.

`--variants` times the k-best-list variants that were measured and not kept, by
replacing private functions of `mcrender.geometry.kdtree` (same process, alternating):
a max-heap, the sorted list as one `(pool,)` array per entry, and a per-lane candidate
block of which only the accepted candidates are inserted, `INSERT_STEPS` per iteration.

Pin the process to one core (`taskset -c 0`): XLA's CPU runtime and cKDTree then both
run on one core. Prints Markdown tables (copy them into benchmarks/RESULTS.md).
"""

import argparse
import collections
import datetime
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from scipy.spatial import cKDTree

from mcrender.geometry import build_kdtree, knn, radius_search
from mcrender.geometry import kdtree as kd

MAX_COUNT = 128


def box_room(rng, n: int) -> np.ndarray:
    """`n` points uniform by area on a Cornell-box-like room: the unit cube's floor,
    ceiling, back and side walls (the front is open), and five faces of two blocks."""
    ex, ey, ez = np.eye(3)
    quads = [  # (origin, edge u, edge v)
        (np.zeros(3), ex, ez),
        (ey, ex, ez),
        (ez, ex, ey),
        (np.zeros(3), ey, ez),
        (ex, ey, ez),
    ]
    for center, size in (((0.3, 0.0, 0.3), (0.3, 0.3, 0.3)), ((0.65, 0.0, 0.6), (0.3, 0.6, 0.3))):
        lo = np.array(center) - np.array([size[0] / 2, 0.0, size[2] / 2])
        x, y, z = ex * size[0], ey * size[1], ez * size[2]
        quads += [(lo + y, x, z), (lo, x, y), (lo + z, x, y), (lo, z, y), (lo + x, z, y)]
    origin, u, v = (np.array([q[i] for q in quads]) for i in range(3))
    area = np.linalg.norm(np.cross(u, v), axis=1)
    face = rng.choice(len(quads), n, p=area / area.sum())
    a, b = rng.random((n, 1)), rng.random((n, 1))
    return (origin[face] + a * u[face] + b * v[face]).astype(np.float32)


def cube(rng, n: int) -> np.ndarray:
    return rng.random((n, 3)).astype(np.float32)


def _timed(fn):
    """`(wall seconds, process CPU seconds)` of one call."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def alternate(runs: dict, n: int, repeats: int) -> dict:
    """Best rates (wall, CPU) of each named run, the runs alternating `repeats` times."""
    best = {name: [0.0, 0.0] for name in runs}
    for _ in range(repeats):
        for name, fn in runs.items():
            wall, cpu = _timed(fn)
            best[name] = [max(best[name][0], n / wall), max(best[name][1], n / cpu)]
    return best


def compile_timed(fn, *args):
    jax.clear_caches()
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    return compiled, time.perf_counter() - start


def measure(name, points, queries, *, k, repeats, vmapped):
    rows = []
    build_s = min(_timed(lambda: build_kdtree(points))[0] for _ in range(2))
    ck_build_s = min(_timed(lambda: cKDTree(points))[0] for _ in range(2))
    tree, ck = build_kdtree(points), cKDTree(points)
    q = jnp.asarray(queries)
    n = len(queries)
    print(f"{name}: build {build_s:.2f} s (cKDTree {ck_build_s:.2f} s)", flush=True)

    cases = [("k-NN", lambda t, q: knn(t, q, k))]
    if vmapped:
        cases.append(("k-NN, vmapped 1-query calls", jax.vmap(lambda q: knn(tree, q, k), 0)))
    for label, fn in cases:
        args = (tree, q) if label == "k-NN" else (q,)
        compiled, compile_s = compile_timed(fn, *args)
        ours = compiled(*args)
        _, ref_index = ck.query(queries[:200_000], k=k, workers=1)
        agree = np.mean(
            np.all(np.sort(np.asarray(ours.index[:200_000]), 1) == np.sort(ref_index, 1), 1)
        )
        rates = alternate(
            {
                "ours": lambda: compiled(*args).index.block_until_ready(),  # noqa: B023
                "ck": lambda: ck.query(queries, k=k, workers=1),
            },
            n,
            repeats,
        )
        rows.append((name, f"{label} (k = {k})", rates, compile_s, agree, ""))
        print(rows[-1], flush=True)
        radius = float(np.median(np.sqrt(np.asarray(ours.distance2[:, -1]))))

    compiled, compile_s = compile_timed(
        lambda t, q: radius_search(t, q, radius, MAX_COUNT), tree, q
    )
    ours = compiled(tree, q)
    ref_count = ck.query_ball_point(queries, radius, return_length=True, workers=1)
    agree = np.mean(np.asarray(ours.count) == ref_count)
    rates = alternate(
        {
            "ours": lambda: compiled(tree, q).count.block_until_ready(),
            "ck": lambda: ck.query_ball_point(queries, radius, return_length=True, workers=1),
        },
        n,
        repeats,
    )
    note = (
        f"r = {radius:.4g}, mean count {ref_count.mean():.1f}, "
        f"overflow {np.mean(np.asarray(ours.overflow)):.2%}"
    )
    rows.append((name, f"radius (max_count = {MAX_COUNT})", rates, compile_s, agree, note))
    print(rows[-1], flush=True)
    return rows, (name, len(points), build_s, ck_build_s)


def xla_sort_seconds(rng, n: int = 1 << 20) -> tuple[float, float]:
    """Best of 3 times of XLA's sort of `n` float32 keys with an int32 payload: as one
    array, and as 1024 rows (one level of a median-split build done by sorting)."""
    keys = jnp.asarray(rng.random(n, dtype=np.float32))
    payload = jnp.arange(n, dtype=jnp.int32)
    times = []
    for shape in ((n,), (1024, n // 1024)):
        sort = jax.jit(lambda k, p: lax.sort((k, p), dimension=-1, num_keys=1))  # noqa: B023
        args = (keys.reshape(shape), payload.reshape(shape))
        jax.block_until_ready(sort(*args))
        times.append(min(_timed(lambda: jax.block_until_ready(sort(*args)))[0] for _ in range(3)))  # noqa: B023
    return times[0], times[1]


# ----------------------------------------------------------------------------- variants


def _lexless(d, i, ld, li):
    return (d < ld) | ((d == ld) & (i < li))


def heap_insert(heap_d2, heap_index, d2, index):
    """A max-heap of `(d2, index)` per lane, its root in row `k - 1` (the search's bound):
    replace the root if the candidate is smaller and sift down, one gather and scatter
    per level per lane."""
    k, pool = heap_d2.shape
    lanes = jnp.arange(pool)

    def row(j):
        return k - 1 - j

    accept = _lexless(d2, index, heap_d2[-1], heap_index[-1])
    pos, active = jnp.zeros(pool, jnp.int32), accept
    for _ in range(int(np.ceil(np.log2(k + 1)))):
        children = []
        for c in (2 * pos + 1, 2 * pos + 2):
            r = row(jnp.minimum(c, k - 1))
            children.append(
                (
                    jnp.where(c < k, heap_d2[r, lanes], -jnp.inf),
                    jnp.where(c < k, heap_index[r, lanes], -1),
                    c,
                )
            )
        (d_a, i_a, c_a), (d_b, i_b, c_b) = children
        second = _lexless(d_a, i_a, d_b, i_b)
        d_c, i_c = jnp.where(second, d_b, d_a), jnp.where(second, i_b, i_a)
        move = active & _lexless(d2, index, d_c, i_c)
        r = jnp.where(move, row(pos), k)
        heap_d2 = heap_d2.at[r, lanes].set(d_c, mode="drop")
        heap_index = heap_index.at[r, lanes].set(i_c, mode="drop")
        pos, active = jnp.where(move, jnp.where(second, c_b, c_a), pos), move
    r = jnp.where(accept, row(pos), k)
    return heap_d2.at[r, lanes].set(d2, mode="drop"), heap_index.at[r, lanes].set(
        index, mode="drop"
    )


def row_insert(list_d2, list_index, d2, index):
    """The kept insertion written with one `(pool,)` array per entry, stacked."""
    k = list_d2.shape[0]
    d = [list_d2[m] for m in range(k)]
    i = [list_index[m] for m in range(k)]
    less = [_lexless(d2, index, d[m], i[m]) for m in range(k)]
    new_d, new_i = [], []
    for m in range(k):
        shifted_d = d2 if m == 0 else jnp.where(less[m - 1], d[m - 1], d2)
        shifted_i = index if m == 0 else jnp.where(less[m - 1], i[m - 1], index)
        new_d.append(jnp.where(less[m], shifted_d, d[m]))
        new_i.append(jnp.where(less[m], shifted_i, i[m]))
    return jnp.stack(new_d), jnp.stack(new_i)


INSERT_STEPS = 4


def block_lanes(slots: int, pool: int):
    """`_Lanes` with a candidate block per lane: its squared distances, indices and a
    bit mask of the candidates still to insert."""
    fields = (*kd._Lanes._fields, "block_d2", "block_index", "mask")
    block = (
        jnp.zeros((slots, pool), jnp.float32),
        jnp.zeros((slots, pool), jnp.int32),
        jnp.zeros(pool, jnp.uint32),
    )
    return collections.namedtuple("BlockLanes", fields, defaults=block)


def block_leaf_step(tree, st):
    """A lane at a leaf whose block is used up loads the leaf's accepted slots as its
    block and walks on; `INSERT_STEPS` insertions per iteration move each lane's first
    still-accepted candidate into its list; a lane reaching a leaf with a block left
    waits there, and one whose walk is over stays unfinished until its block is used up."""
    bits = (2 ** jnp.arange(tree.leaf_size, dtype=jnp.uint32))[:, None]
    load = (st.cur >= tree.num_leaves) & (st.mask == 0)
    d2, index = kd._leaf_distances(tree, st, load)
    accepted = jnp.sum(jnp.where(load[None] & (d2 <= st.list_d2[-1:]), bits, 0), axis=0)
    block_d2 = jnp.where(load[None], d2, st.block_d2)
    block_index = jnp.where(load[None], index, st.block_index)
    mask = jnp.where(load, accepted.astype(jnp.uint32), st.mask)
    list_d2, list_index = st.list_d2, st.list_index
    for _ in range(INSERT_STEPS):
        still = jnp.sum(jnp.where(block_d2 <= list_d2[-1:], bits, 0), axis=0)
        mask = mask & still.astype(jnp.uint32)
        lowest = mask & (jnp.uint32(0) - mask)
        pick = bits == lowest[None]
        d = jnp.where(mask != 0, jnp.sum(jnp.where(pick, block_d2, 0.0), axis=0), jnp.inf)
        i = jnp.sum(jnp.where(pick, block_index, 0), axis=0)
        list_d2, list_index = kd._insert_sorted(list_d2, list_index, d, i)
        mask = mask ^ lowest
    cur = jnp.where(load, kd._POP, st.cur)
    cur = jnp.where((cur == kd._DONE) & (mask != 0), kd._POP, cur)
    return st._replace(
        list_d2=list_d2,
        list_index=list_index,
        cur=cur,
        block_d2=block_d2,
        block_index=block_index,
        mask=mask,
    )


def variants(points, queries, k, repeats):
    """Queries/s of the kept k-NN search and of the variants, alternating."""
    tree, q, n = build_kdtree(points), jnp.asarray(queries), len(queries)
    pool = 512
    kept = (kd._insert_sorted, kd._knn_leaf_step, kd._Lanes)
    patches = {
        "kept": kept,
        "max-heap": (heap_insert, kept[1], kept[2]),
        "one array per entry": (row_insert, kept[1], kept[2]),
        "accepted-candidate block": (kept[0], block_leaf_step, block_lanes(tree.leaf_size, pool)),
    }
    runs, compile_s, outputs = {}, {}, {}
    for name, (insert, leaf_step, lanes) in patches.items():
        kd._insert_sorted, kd._knn_leaf_step, kd._Lanes = insert, leaf_step, lanes
        kd._knn_fn.cache_clear()
        search = kd._knn_fn(k, pool)

        def run(tree, q, search=search, heap=name == "max-heap"):
            d2, index = search(tree, q)
            return lax.sort((d2, index), dimension=1, num_keys=2) if heap else (d2, index)

        compiled, compile_s[name] = compile_timed(run, tree, q)
        kd._insert_sorted, kd._knn_leaf_step, kd._Lanes = kept
        kd._knn_fn.cache_clear()
        outputs[name] = np.asarray(compiled(tree, q)[1])
        runs[name] = lambda c=compiled: c(tree, q)[1].block_until_ready()
    rates = alternate(runs, n, repeats)
    print("| variant | queries/s | per CPU s | vs kept (CPU) | compile s | same result |")
    print("|---|---|---|---|---|---|")
    for name, (wall, cpu) in rates.items():
        same = np.array_equal(outputs[name], outputs["kept"])
        print(
            f"| {name} | {wall:,.0f} | {cpu:,.0f} | {cpu / rates['kept'][1]:.2f} | "
            f"{compile_s[name]:.1f} | {same} |"
        )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--queries", type=int, default=1_000_000)
    parser.add_argument("--k", type=int, default=50)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    parser.add_argument("--variants", action="store_true", help="the k-best lists not kept")
    args = parser.parse_args()
    if args.quick:
        args.points, args.queries, args.repeats = 100_000, 20_000, 1
    rng = np.random.default_rng(0)
    machine = platform.processor() or platform.machine()
    print(
        f"# {datetime.datetime.now():%Y-%m-%d %H:%M}  {machine}, "
        f"{len(os.sched_getaffinity(0))} cores usable, jax {jax.__version__}, load average "
        f"{os.getloadavg()[0]:.1f}"
    )
    if args.variants:
        for name, gen in (("box", box_room), ("cube", cube)):
            print(f"\n{name}: {args.points:,} points, {args.queries:,} queries, k = {args.k}")
            variants(gen(rng, args.points), gen(rng, args.queries), args.k, args.repeats)
        return
    rows, builds = [], []
    for name, gen in (("box", box_room), ("cube", cube)):
        r, b = measure(
            name,
            gen(rng, args.points),
            gen(rng, args.queries),
            k=args.k,
            repeats=args.repeats,
            vmapped=name == "box",
        )
        rows += r
        builds.append(b)
    print(f"\nload average after: {os.getloadavg()[0]:.1f}\n")
    print("| points | query | mcrender q/s | cKDTree q/s | ratio (wall) | ratio (CPU) |", end="")
    print(" compile s | agree | note |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, label, rates, compile_s, agree, note in rows:
        (ow, oc), (cw, cc) = rates["ours"], rates["ck"]
        print(
            f"| {name} | {label} | {ow:,.0f} | {cw:,.0f} | **{ow / cw:.3f}** | {oc / cc:.3f} | "
            f"{compile_s:.1f} | {agree:.6f} | {note} |"
        )
    print("\n| points | n | mcrender build s | cKDTree build s |\n|---|---|---|---|")
    for name, n, ours, theirs in builds:
        print(f"| {name} | {n:,} | {ours:.2f} | {theirs:.2f} |")
    whole, rows = xla_sort_seconds(rng)
    print(
        f"\nXLA sort of 2^20 float32 keys + int32 payload: {whole:.2f} s; "
        f"as 1024 rows: {rows:.2f} s"
    )


if __name__ == "__main__":
    main()

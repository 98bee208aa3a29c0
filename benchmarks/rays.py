"""Ray-query throughput: mcrender's jitted BVH vs Embree vs trimesh's numpy ray caster.

Benchmark-only dependencies (not dependencies of the package):
`pip install embreex rtree` (embreex: Intel Embree's Python binding; rtree: needed by
trimesh.ray.ray_triangle.RayMeshIntersector).

    python benchmarks/rays.py [--rays N] [--quick] [--clock wall|cpu] [--skip-path]

For each scene (a displaced sphere of >= 100k triangles, the Cornell box walked and
tested densely, and the Cornell box with an 81,920-triangle sphere on its floor) and
each ray set (1M incoherent rays: origins uniform in the scene's bounds,
directions uniform on the sphere; 1M primary rays of a pinhole camera looking at
the object) it measures closest-hit rays/s of mcrender, Embree (`rtcIntersect1`
per ray through embreex, single-threaded) and trimesh (pure numpy; fewer rays,
scaled). Runs alternate between the tracers and the best of `--repeats` runs is
kept, so a shared, noisy machine penalizes both alike; ratios are to Embree in the
same run. The "vmapped 1-ray calls" row traces the same rays the way the
integrators' per-sample kernels do, `vmap(lambda o, d: intersect(bvh, o[None], d[None]))`.
jit compile time and BVH build time (also at 1M triangles) are reported
separately. Then the tree walk against the dense test on random soups of 16-512
triangles (`dense_crossover`, behind `DENSE_TRIANGLES`) and the path tracer's paths/s
over the same counts (`path_cliff`). Prints Markdown tables (copy them into
benchmarks/RESULTS.md). `--clock cpu` takes every rate from the process's CPU time,
which other jobs on a shared machine disturb far less than the wall clock.

For a single-core comparison (XLA splits large loops over the available cores,
Embree's `run` is single-threaded) pin the process: `taskset -c 0 python ...`.
"""

import argparse
import datetime
import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from mcrender.geometry import build_bvh, intersect, make_displaced_sphere


def _box_scene() -> tuple[np.ndarray, np.ndarray]:
    """A closed unit room with two inner boxes, if `mcrender.scenes` has no Cornell box."""
    import trimesh

    parts = [
        trimesh.creation.box(extents=(1.0, 1.0, 1.0)),
        trimesh.creation.box(extents=(0.3, 0.3, 0.3)).apply_translation((-0.2, -0.35, 0.1)),
        trimesh.creation.box(extents=(0.3, 0.6, 0.3)).apply_translation((0.2, -0.2, -0.15)),
    ]
    mesh = trimesh.util.concatenate(parts)
    return np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces, np.int32)


def cornell_mesh() -> tuple[str, np.ndarray, np.ndarray]:
    try:
        from mcrender.scenes import cornell_box

        scene = cornell_box()
        return "Cornell box", np.asarray(scene.vertices), np.asarray(scene.faces)
    except ImportError:
        v, f = _box_scene()
        return "box with two blocks", v, f


def incoherent_rays(rng, vertices, n):
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    origins = lo + (hi - lo) * rng.random((n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return origins.astype(np.float32), d.astype(np.float32)


def camera_rays(vertices, n, fov_degrees=40.0):
    """A pinhole camera on the -z side of the bounds, looking at their center along +z."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    center, size = 0.5 * (lo + hi), (hi - lo).max()
    eye = np.array([center[0], center[1], lo[2] - 1.4 * size])
    side = int(np.sqrt(n))
    tan = np.tan(np.radians(fov_degrees) / 2)
    s = (np.arange(side) + 0.5) / side * 2 - 1
    x, y = np.meshgrid(s * tan, -s * tan)
    d = np.stack([x.ravel(), y.ravel(), np.ones(side * side)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    origins = np.broadcast_to(eye, d.shape)
    return origins.astype(np.float32), d.astype(np.float32)


CLOCK = [time.perf_counter]
"""The clock of every rate: wall time, or the process's CPU time (`--clock cpu`)."""


def _best_rate(fn, n, repeats):
    best = 0.0
    for _ in range(repeats):
        start = CLOCK[0]()
        fn()
        best = max(best, n / (CLOCK[0]() - start))
    return best


def vmapped_intersect(bvh, origins, directions):
    """`intersect` as the per-sample kernels call it: one ray per call, lifted by `vmap`."""
    hit = jax.vmap(lambda o, d: intersect(bvh, o[None], d[None]))(origins, directions)
    return jax.tree.map(lambda x: x[:, 0], hit)


def measure(name, vertices, faces, ray_sets, *, repeats, trimesh_rays, vmapped=(), dense=None):
    import trimesh
    from embreex import rtcore_scene
    from embreex.mesh_construction import TriangleMesh
    from trimesh.ray.ray_triangle import RayMeshIntersector

    start = time.perf_counter()
    bvh = build_bvh(vertices, faces, dense=dense)
    build_s = time.perf_counter() - start
    name = f"{name} ({len(faces):,} tris, {'dense' if bvh.dense else 'tree'})"
    start = time.perf_counter()
    embree = rtcore_scene.EmbreeScene()
    TriangleMesh(embree, vertices[faces].astype(np.float32))
    embree.run(np.zeros((1, 3), np.float32), np.ones((1, 3), np.float32))  # commit (build)
    embree_build_s = time.perf_counter() - start
    caster = RayMeshIntersector(trimesh.Trimesh(vertices, faces, process=False))
    rows = []
    runs = [(ray_name, rays, intersect) for ray_name, rays in ray_sets.items()]
    runs += [
        (f"{ray_name}, vmapped 1-ray calls", ray_sets[ray_name], vmapped_intersect)
        for ray_name in vmapped
    ]
    for ray_name, (o, d), tracer in runs:
        n = len(o)
        oj, dj = jnp.asarray(o), jnp.asarray(d)
        jax.clear_caches()
        start = time.perf_counter()
        compiled = jax.jit(tracer).lower(bvh, oj, dj).compile()
        compile_s = time.perf_counter() - start
        ours = compiled(bvh, oj, dj)
        prim = np.asarray(ours.prim)
        ref = embree.run(o, d)
        agree = np.mean(prim == np.where(ref >= 0, ref, -1))
        rates = {"mcrender": 0.0, "embree": 0.0}
        for _ in range(repeats):  # alternate, best of each
            rates["mcrender"] = max(
                rates["mcrender"],
                _best_rate(lambda: compiled(bvh, oj, dj).t.block_until_ready(), n, 1),  # noqa: B023
            )
            rates["embree"] = max(
                rates["embree"],
                _best_rate(lambda: embree.run(o, d), n, 1),  # noqa: B023
            )
        m = min(trimesh_rays, n)
        caster.intersects_first(o[:8], d[:8])  # warm-up
        rates["trimesh"] = _best_rate(lambda: caster.intersects_first(o[:m], d[:m]), m, 1)  # noqa: B023
        rows.append(
            dict(
                scene=name,
                rays=f"{ray_name} ({n:,})",
                hit=float(np.mean(prim >= 0)),
                agree=float(agree),
                compile_s=compile_s,
                build_s=build_s,
                embree_build_s=embree_build_s,
                trimesh_rays=m,
                **rates,
            )
        )
        print(rows[-1], flush=True)
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rays", type=int, default=1_000_000)
    parser.add_argument("--quick", action="store_true", help="small sizes, for a smoke test")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="cpu: rates from the process's CPU time (steadier on a shared machine; pin it)",
    )
    parser.add_argument("--skip-path", action="store_true", help="no path tracer table")
    args = parser.parse_args()
    CLOCK[0] = time.process_time if args.clock == "cpu" else time.perf_counter
    n = 65_536 if args.quick else args.rays
    repeats = 1 if args.quick else args.repeats
    trimesh_rays = 200 if args.quick else 2_000
    big_subdivisions = 72 if args.quick else 224  # 103,680 / 1,003,520 triangles
    rng = np.random.default_rng(0)

    print(
        f"# {datetime.date.today()}  {platform.processor() or platform.machine()}, "
        f"{len(os.sched_getaffinity(0))} cores usable, jax {jax.__version__}, "
        f"backend {jax.default_backend()}"
    )
    sphere_v, sphere_f = make_displaced_sphere(72)
    cornell_name, cornell_v, cornell_f = cornell_mesh()
    room_v, room_f = cornell_with_sphere()
    rows = []
    for name, v, f, vmapped, dense in (
        ("displaced sphere", sphere_v, sphere_f, ("incoherent",), None),
        (cornell_name, cornell_v, cornell_f, (), False),  # the tree walk, for comparison
        (cornell_name, cornell_v, cornell_f, (), None),  # dense: the default at 32 triangles
        ("Cornell box + sphere", room_v, room_f, (), None),  # walls dense, sphere walked
    ):
        ray_sets = {"incoherent": incoherent_rays(rng, v, n), "camera": camera_rays(v, n)}
        rows += measure(
            name,
            v,
            f,
            ray_sets,
            repeats=repeats,
            trimesh_rays=trimesh_rays,
            vmapped=vmapped,
            dense=dense,
        )

    start = time.perf_counter()
    big_v, big_f = make_displaced_sphere(big_subdivisions)
    mesh_s = time.perf_counter() - start
    start, cpu = time.perf_counter(), time.process_time()
    build_bvh(big_v, big_f)
    big_build_s, big_build_cpu = time.perf_counter() - start, time.process_time() - cpu

    print()
    print(
        "| scene | rays | hit | agree w/ Embree | mcrender Mrays/s | Embree Mrays/s | "
        "trimesh krays/s | mcrender / Embree | mcrender / trimesh | jit compile s | "
        "BVH build s (Embree) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['scene']} | {r['rays']} | {r['hit']:.3f} | {r['agree']:.4f} | "
            f"{r['mcrender'] / 1e6:.3f} | {r['embree'] / 1e6:.3f} | "
            f"{r['trimesh'] / 1e3:.2f} (of {r['trimesh_rays']:,}) | "
            f"{r['mcrender'] / r['embree']:.3f} | {r['mcrender'] / r['trimesh']:.0f} | "
            f"{r['compile_s']:.1f} | {r['build_s']:.2f} ({r['embree_build_s']:.2f}) |"
        )
    print()
    print(
        f"BVH build of {len(big_f):,} triangles: {big_build_s:.1f} s ({big_build_cpu:.1f} s "
        f"CPU; mesh generation {mesh_s:.1f} s)."
    )
    print()
    dense_crossover(rng, n // 4, repeats)
    if not args.skip_path:
        print()
        path_cliff(rng, 64 if args.quick else 128, repeats)


SOUP_COUNTS = (16, 32, 33, 64, 65, 128, 256, 384, 385, 512)
"""Triangle counts of `dense_crossover` and `path_cliff` (either side of the old and new
switches: 32 unrolled, 64 and 384 dense)."""


def random_soup(rng, count, spread=1.0, size=0.3):
    """`count` random triangles: centers uniform in `[-spread, spread]^3`, vertices normal."""
    centers = rng.uniform(-spread, spread, (count, 1, 3))
    v = (centers + size * rng.normal(size=(count, 3, 3))).reshape(-1, 3).astype(np.float32)
    return v, np.arange(3 * count, dtype=np.int32).reshape(-1, 3)


def cornell_with_sphere() -> tuple[np.ndarray, np.ndarray]:
    """The Cornell box with benchmarks/path.py's 81,920-triangle sphere on its floor."""
    from mcrender.geometry.meshes import geodesic_sphere
    from mcrender.scenes import cornell_box

    box = cornell_box()
    v, f = geodesic_sphere(64)
    v = (0.1 * v + np.array([0.42, 0.1, 0.13])).astype(np.float32)
    vertices = np.concatenate([np.asarray(box.vertices), v])
    faces = np.concatenate([np.asarray(box.faces), f + len(box.vertices)]).astype(np.int32)
    return vertices, faces


def dense_crossover(rng, n, repeats):
    """Closest-hit Mrays/s of the dense loop vs the tree walk on random triangle soups
    (incoherent rays), the measurement behind `DENSE_TRIANGLES`."""
    print(
        "| triangles | tree Mrays/s | dense Mrays/s | dense / tree | default | "
        "compile s tree / dense |"
    )
    print("|---|---|---|---|---|---|")
    for count in SOUP_COUNTS:
        v, f = random_soup(rng, count)
        o, d = (jnp.asarray(a) for a in incoherent_rays(rng, v, n))
        rates, compile_s = {}, {}
        for dense in (False, True):
            bvh = build_bvh(v, f, dense=dense)
            start = time.perf_counter()
            compiled = jax.jit(intersect).lower(bvh, o, d).compile()
            compile_s[dense] = time.perf_counter() - start
            rates[dense] = _best_rate(
                lambda: compiled(bvh, o, d).t.block_until_ready(),  # noqa: B023
                n,
                repeats,
            )
        default = "dense" if build_bvh(v, f).dense else "tree"
        print(
            f"| {count} | {rates[False] / 1e6:.2f} | {rates[True] / 1e6:.2f} | "
            f"{rates[True] / rates[False]:.2f} | {default} | "
            f"{compile_s[False]:.1f} / {compile_s[True]:.1f} |",
            flush=True,
        )


def path_cliff(rng, size, repeats):
    """Paths/s of `PathTracer("mis", max_depth=8)` on the Cornell box (32 triangles) with
    `count - 32` small triangles floating under its ceiling, at the default traversal:
    the path tracer's view of `dense_crossover`."""
    from mcrender.bsdf import Lambert
    from mcrender.integrators.path import PathTracer
    from mcrender.render import render
    from mcrender.scene import Mesh
    from mcrender.scenes import cornell_box

    tracer = PathTracer(strategy="mis", max_depth=8, rr=None)
    print(f"| triangles | traversal | paths/s ({size}x{size}, 4 spp) | compile s |")
    print("|---|---|---|---|")
    for count in (c for c in SOUP_COUNTS if c >= 32):
        extra = []
        if count > 32:
            v, f = random_soup(rng, count - 32, spread=0.1, size=0.01)
            v = v + np.float32([0.28, 0.45, 0.28])
            extra = [Mesh(v, f, material=Lambert(0.5), name="soup")]
        scene = cornell_box((size, size), extra_meshes=extra)
        first = render(scene, tracer, spp=4, key=jax.random.key(0))
        best = 0.0
        for r in range(repeats):
            start = CLOCK[0]()
            render(scene, tracer, spp=4, key=jax.random.key(r + 1))
            best = max(best, size * size * 4 / (CLOCK[0]() - start))
        large = getattr(scene.bvh, "num_large", 0)
        kind = "dense" if scene.bvh.dense else f"{large} dense + tree" if large else "tree"
        print(
            f"| {count} | {kind} | {best:,.0f} | {first.compile_seconds:.1f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()

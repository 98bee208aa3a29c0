"""Ray-query throughput: mcrender's jitted BVH vs Embree vs trimesh's numpy ray caster.

Benchmark-only dependencies (not dependencies of the package):
`pip install embreex rtree` (embreex: Intel Embree's Python binding; rtree: needed by
trimesh.ray.ray_triangle.RayMeshIntersector).

    python benchmarks/rays.py [--rays N] [--quick]

For each scene (a displaced sphere of >= 100k triangles, and the Cornell box) and
each ray set (1M incoherent rays: origins uniform in the scene's bounds,
directions uniform on the sphere; 1M primary rays of a pinhole camera looking at
the object) it measures closest-hit rays/s of mcrender, Embree (`rtcIntersect1`
per ray through embreex, single-threaded) and trimesh (pure numpy; fewer rays,
scaled). Runs alternate between the tracers and the best of `--repeats` runs is
kept, so a shared, noisy machine penalizes both alike; ratios are to Embree in the
same run. The "vmapped 1-ray calls" row traces the same rays the way the
integrators' per-sample kernels do, `vmap(lambda o, d: intersect(bvh, o[None], d[None]))`.
jit compile time and BVH build time (also at 1M triangles) are reported
separately. Prints a Markdown table (copy it into benchmarks/RESULTS.md).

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


def _best_rate(fn, n, repeats):
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = max(best, n / (time.perf_counter() - start))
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
    args = parser.parse_args()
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
    rows = []
    for name, v, f, vmapped, dense in (
        ("displaced sphere", sphere_v, sphere_f, ("incoherent",), None),
        (cornell_name, cornell_v, cornell_f, (), False),  # the tree walk, for comparison
        (cornell_name, cornell_v, cornell_f, (), None),  # dense: the default at 32 triangles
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
    start = time.perf_counter()
    build_bvh(big_v, big_f)
    big_build_s = time.perf_counter() - start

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
        f"BVH build of {len(big_f):,} triangles: {big_build_s:.1f} s "
        f"(mesh generation {mesh_s:.1f} s)."
    )
    print()
    dense_crossover(rng, n // 4, repeats)


def dense_crossover(rng, n, repeats):
    """Closest-hit Mrays/s of the dense loop vs the tree walk on random triangle soups
    (incoherent rays), the measurement behind `DENSE_TRIANGLES`."""
    print("| triangles | tree Mrays/s | dense Mrays/s | dense / tree | dense compile s |")
    print("|---|---|---|---|---|")
    for count in (16, 32, 48, 64, 96, 128, 192, 256):
        centers = rng.uniform(-1.0, 1.0, (count, 1, 3))
        v = (centers + 0.3 * rng.normal(size=(count, 3, 3))).reshape(-1, 3).astype(np.float32)
        f = np.arange(3 * count, dtype=np.int32).reshape(-1, 3)
        o, d = (jnp.asarray(a) for a in incoherent_rays(rng, v, n))
        rates, compile_s = {}, 0.0
        for dense in (False, True):
            bvh = build_bvh(v, f, dense=dense)
            start = time.perf_counter()
            compiled = jax.jit(intersect).lower(bvh, o, d).compile()
            compile_s = time.perf_counter() - start
            rates[dense] = _best_rate(
                lambda: compiled(bvh, o, d).t.block_until_ready(),  # noqa: B023
                n,
                repeats,
            )
        print(
            f"| {count} | {rates[False] / 1e6:.2f} | {rates[True] / 1e6:.2f} | "
            f"{rates[True] / rates[False]:.2f} | {compile_s:.1f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()

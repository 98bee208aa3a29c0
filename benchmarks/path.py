r"""Path tracing throughput and equal-time error: mcrender's `PathTracer` vs Mitsuba 3.

    python benchmarks/path.py [--quick] [--out results/] [--size 256] [--spp 4]
        [--mitsuba-spp 16] [--rounds 3] [--equal-time 30] [--ref-spp 4096]
        [--scene cornell|cornell_sphere]

Needs Mitsuba 3 (a benchmark dependency, not a package one):

    .venv/bin/pip install mitsuba && apt-get install -y libllvm19
    export DRJIT_LIBLLVM_PATH=/lib/x86_64-linux-gnu/libLLVM.so.19.1

The scene is `mcrender.scenes.cornell_box` at `--size`², max depth 8 (Mitsuba's
convention in both: 8 path segments), converted for Mitsuba by `benchmarks/_mitsuba.py`
and validated against it by `benchmarks/validate_mitsuba.py`; `--scene cornell_sphere`
puts an 81,920-triangle geodesic sphere (`SPHERE_SUBDIVISIONS`) of the same white on its
floor, so that mcrender walks its BVH (the box's 32 triangles are tested densely ahead of
the walk). The renderers are

- mcrender `PathTracer(strategy="mis")` (NEE + BSDF sampling, power heuristic) and
  `PathTracer(strategy="implicit")` (BSDF sampling only), jitted by XLA on the CPU, on one
  JAX device per usable core (`mcrender.render.use_cpu_cores`, `--cpu-devices`);
- Mitsuba 3 `path` (NEE + BSDF sampling, power heuristic) in the `llvm_ad_rgb` variant
  (Dr.Jit's LLVM JIT, vectorized over all cores);

each without Russian roulette (mcrender `rr=None`, Mitsuba `rr_depth=9 > max_depth`) and
with the same roulette rule (`rr="throughput", rr_depth=3`; Mitsuba `rr_depth=3`).

**Throughput** is camera paths per second, `width * height * spp / seconds`, of renders
after a warm-up render of the same shape (mcrender: `RenderResult.seconds`, which excludes
compilation; Mitsuba: wall time with `dr.sync_thread()`). They run side by side in one
process, interleaved (`throughput`): every mcrender render is flanked by two Mitsuba
renders, and the ratio is taken per round, then the median over `--rounds` rounds: on a
shared, noisy machine the ratio is the number to read. **Compile time**: mcrender's
`RenderResult.compile_seconds` (JAX's compile events) and, as a cross-check, the first
render's wall time minus the median steady one; Mitsuba's is the first render's extra
wall time over the steady median (Dr.Jit's kernel cache in `~/.drjit` may already hold
the kernel), and its scene load is reported beside it.

**Equal-time error**: each method renders for about `--equal-time` seconds (its spp set
from its measured throughput) and its RMSE is computed over linear RGB against a
**Mitsuba** reference of `--ref-spp` spp (no roulette; independent seeds). The reference's
own noise is subtracted, `RMSE² = mean((x - ref)²) - mean(Var[ref])` (unbiased: `x` and
`ref` are independent), and reported beside it. RMSE is given over all pixels and over the
pixels that do not see the light directly (reference < 1 in every channel), since the
light's edge pixels (radiance 17 next to ~0.1) dominate the former and mcrender stratifies
its film samples while Mitsuba's `independent` sampler does not.

Writes `path.csv` (one row per method) and `path.png` (equal-time images) under `--out`.
"""

import argparse
import csv
import datetime
import pathlib
import statistics
import sys
import time

import jax
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _mitsuba  # noqa: E402

from mcrender.image import linear_to_srgb  # noqa: E402
from mcrender.integrators.path import PathTracer  # noqa: E402
from mcrender.render import render, use_cpu_cores  # noqa: E402
from mcrender.scenes import cornell_box  # noqa: E402

MAX_DEPTH = 8
"""Path segments (Mitsuba's convention, which mcrender's `PathTracer` follows)."""

RR_DEPTH = 3
"""Roulette starts on paths of this many segments, in both renderers (mcrender's default)."""

MITSUBA_CHUNK_SPP = 16
"""Mitsuba renders at most this many spp per call (bounds its wavefront's memory)."""

SPHERE_SUBDIVISIONS = 64
"""`--scene cornell_sphere`: a geodesic sphere of `20 * 64**2 = 81,920` triangles."""


def cornell_sphere(resolution: tuple[int, int]):
    """The Cornell box with a sphere of radius 0.1 m resting on its floor (front left).

    The sphere (flat-shaded triangles, the box's white Lambert) is centered at
    `(0.42, 0.1, 0.13)` m, clear of both blocks and of the walls.
    """
    from mcrender.bsdf import Lambert
    from mcrender.geometry.meshes import geodesic_sphere
    from mcrender.scene import Mesh
    from mcrender.scenes import CORNELL_REFLECTANCE

    v, f = geodesic_sphere(SPHERE_SUBDIVISIONS)
    sphere = Mesh(
        0.1 * v + np.array([0.42, 0.1, 0.13]),
        f,
        material=Lambert(np.asarray(CORNELL_REFLECTANCE["white"])),
        name="sphere",
    )
    return cornell_box(resolution, extra_meshes=[sphere])


SCENES = {"cornell": cornell_box, "cornell_sphere": cornell_sphere}


def mcrender_tracer(strategy: str, roulette: bool) -> PathTracer:
    """`PathTracer(strategy, max_depth=8)` with or without the shared roulette rule."""
    if roulette:
        return PathTracer(
            strategy=strategy, max_depth=MAX_DEPTH, rr="throughput", rr_depth=RR_DEPTH
        )
    return PathTracer(strategy=strategy, max_depth=MAX_DEPTH, rr=None)


def mitsuba_rr_depth(roulette: bool) -> int:
    """Mitsuba's `rr_depth`: 3 with roulette, `max_depth + 1` (never) without."""
    return RR_DEPTH if roulette else MAX_DEPTH + 1


def _chunk(scene, spp: int) -> int:
    """mcrender's default chunk (samples per pixel per compiled call) for `spp`."""
    width, height = scene.camera.resolution
    return max(1, min(spp, (1 << 18) // (width * height)))


def mitsuba_images(mi, mi_scene, spp: int, first_seed: int) -> tuple[np.ndarray, float, list]:
    """`spp` samples in calls of <= 16 spp (distinct seeds): `(mean, seconds, chunks)`."""
    chunks, seconds, done = [], 0.0, 0
    while done < spp:
        n = min(MITSUBA_CHUNK_SPP, spp - done)
        image, s = _mitsuba.render(mi_scene, spp=n, seed=first_seed + len(chunks), mi=mi)
        chunks.append((image, n))
        seconds += s
        done += n
    mean = sum(im * n for im, n in chunks) / spp
    return mean, seconds, chunks


def throughput(mi, scene, roulette: bool, args) -> dict[str, dict]:
    """Paths/s and compile times of mcrender (mis, implicit) and Mitsuba, interleaved.

    Warm-up first (mcrender compiles; Mitsuba loads the scene and JIT-compiles), then
    `args.rounds` rounds of `Mitsuba, mcrender mis, Mitsuba, mcrender implicit, Mitsuba`:
    each mcrender render is flanked by two Mitsuba renders, and its ratio for that round
    is Mitsuba's mean rate over the two flanking renders divided by mcrender's rate, so
    load changes on the shared machine between rounds cancel. Rates and ratios are medians
    over the rounds.
    """
    width, height = scene.camera.resolution
    pixels = width * height
    tracers = {f"mcrender {s}": mcrender_tracer(s, roulette) for s in ("mis", "implicit")}
    out = {}
    for k, (name, tracer) in enumerate(tracers.items()):
        start = time.perf_counter()
        first = render(scene, tracer, spp=args.spp, key=jax.random.key(args.seed + 100 * k))
        out[name] = dict(
            compile_s=first.compile_seconds,
            first_wall=time.perf_counter() - start,
            rates=[],
            walls=[],
            ratios=[],
            tracer=tracer,
        )
    start = time.perf_counter()
    mi_scene = _mitsuba.to_mitsuba(
        scene, max_depth=MAX_DEPTH, rr_depth=mitsuba_rr_depth(roulette), mi=mi
    )
    load_s = time.perf_counter() - start
    _, mi_first, _ = mitsuba_images(mi, mi_scene, args.mitsuba_spp, args.seed)
    mi_seed = [args.seed + 1]

    def mitsuba_rate() -> float:
        mi_seed[0] += 100
        seconds = mitsuba_images(mi, mi_scene, args.mitsuba_spp, mi_seed[0])[1]
        mi_times.append(seconds)
        return pixels * args.mitsuba_spp / seconds

    mi_times = []
    for r in range(args.rounds):
        before = mitsuba_rate()
        for k, entry in enumerate(out.values()):
            start = time.perf_counter()
            key = jax.random.key(args.seed + 100 * k + r + 1)
            result = render(scene, entry["tracer"], spp=args.spp, key=key)
            entry["walls"].append(time.perf_counter() - start)
            entry["rates"].append(pixels * args.spp / result.seconds)
            after = mitsuba_rate()
            entry["ratios"].append(0.5 * (before + after) / entry["rates"][-1])
            before = after
    mi_median = statistics.median(mi_times)
    table = {
        name: dict(
            paths_per_s=statistics.median(e["rates"]),
            mitsuba_over_this=statistics.median(e["ratios"]),
            compile_s=e["compile_s"],
            first_minus_steady_s=e["first_wall"] - statistics.median(e["walls"]),
            load_s=float("nan"),
        )
        for name, e in out.items()
    }
    table["Mitsuba path"] = dict(
        paths_per_s=pixels * args.mitsuba_spp / mi_median,
        mitsuba_over_this=1.0,
        compile_s=mi_first - mi_median,
        first_minus_steady_s=mi_first - mi_median,
        load_s=load_s,
        mi_scene=mi_scene,
    )
    return table


def reference(mi, scene, spp: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Mitsuba, no roulette, `spp` spp: `(mean, per-pixel variance of the mean, seconds)`."""
    mi_scene = _mitsuba.to_mitsuba(scene, max_depth=MAX_DEPTH, rr_depth=MAX_DEPTH + 1, mi=mi)
    mean, seconds, chunks = mitsuba_images(mi, mi_scene, spp, first_seed=1_000_000)
    images = np.stack([im for im, _ in chunks])
    weights = np.array([n for _, n in chunks], np.float64)[:, None, None, None]
    # Variance of the weighted mean of independent chunk means (each Var ~ sigma^2 / n).
    sigma2 = np.sum(weights * (images - mean) ** 2, axis=0) / (len(chunks) - 1)
    return mean, sigma2 / spp, seconds


def rmse(image, ref, ref_var, mask) -> tuple[float, float]:
    """`(RMSE with the reference's noise subtracted, raw RMSE)` over `mask`'s pixels."""
    raw = float(np.mean((image - ref)[mask] ** 2))
    return float(np.sqrt(max(raw - float(np.mean(ref_var[mask])), 0.0))), float(np.sqrt(raw))


def equal_time_mcrender(scene, integrator, rate: float, budget: float, seed: int):
    """mcrender with the spp that fits `budget` seconds at `rate` (a multiple of the chunk)."""
    width, height = scene.camera.resolution
    spp = max(1, int(budget * rate / (width * height)))
    chunk = _chunk(scene, spp)
    spp = max(chunk, spp // chunk * chunk)
    result = render(scene, integrator, spp=spp, key=jax.random.key(seed), chunk_spp=chunk)
    return result.image.astype(np.float64), spp, result.seconds


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="32 x 32, seconds of rendering")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=256, help="image width = height")
    parser.add_argument("--scene", choices=sorted(SCENES), default="cornell")
    parser.add_argument("--spp", type=int, default=4, help="mcrender spp of the timed renders")
    parser.add_argument("--mitsuba-spp", type=int, default=16, help="Mitsuba spp, timed renders")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds")
    parser.add_argument("--equal-time", type=float, default=30.0, help="seconds per method")
    parser.add_argument("--ref-spp", type=int, default=4096, help="Mitsuba reference spp")
    parser.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        help="JAX CPU devices for mcrender (default: one per usable core, as Mitsuba uses "
        "every core)",
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.size, args.spp, args.mitsuba_spp, args.rounds = 32, 4, 64, 2
        args.equal_time, args.ref_spp = 2.0, 8192
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def main(argv=None) -> list[dict]:
    """Run the benchmark; print the tables; write `path.csv` and `path.png`."""
    args = parse_args(argv)
    devices = use_cpu_cores(args.cpu_devices)  # before JAX's first operation
    mi = _mitsuba.setup()
    scene = SCENES[args.scene]((args.size, args.size))
    cpu = jax.devices()[0].device_kind
    print(
        f"{datetime.date.today()}  {args.scene} {args.size}x{args.size}, max depth {MAX_DEPTH}; "
        f"mcrender on jax {jax.__version__} {cpu} x {devices} devices; "
        f"Mitsuba {mi.__version__} {_mitsuba.VARIANT}"
    )
    ref, ref_var, ref_s = reference(mi, scene, args.ref_spp)
    no_light = np.all(ref < 1.0, axis=-1)
    everywhere = np.ones_like(no_light)
    print(
        f"reference: Mitsuba {args.ref_spp} spp, no roulette, {ref_s:.1f} s; RMS stderr "
        f"{np.sqrt(ref_var.mean()):.5f} (all) {np.sqrt(ref_var[no_light].mean()):.5f} (no light)"
    )
    rows, images = [], {}
    for roulette in (False, True):
        rr = f"rr_depth={RR_DEPTH}" if roulette else "none"
        timings = throughput(mi, scene, roulette, args)
        for name, t in timings.items():
            if name.startswith("mcrender"):
                strategy = name.split()[1]
                image, spp, seconds = equal_time_mcrender(
                    scene,
                    mcrender_tracer(strategy, roulette),
                    t["paths_per_s"],
                    args.equal_time,
                    args.seed + 7,
                )
            else:
                spp = max(1, int(args.equal_time * t["paths_per_s"] / args.size**2))
                image, seconds, _ = mitsuba_images(mi, t["mi_scene"], spp, 5_000 + 100 * roulette)
                if 4 * spp > args.ref_spp:
                    print(
                        f"warning: the reference ({args.ref_spp} spp) is not much better than "
                        f"Mitsuba's equal-time image ({spp} spp); raise --ref-spp"
                    )
            (rmse_all, raw_all), (rmse_nl, raw_nl) = (
                rmse(image, ref, ref_var, everywhere),
                rmse(image, ref, ref_var, no_light),
            )
            images[(name, rr)] = image
            rows.append(
                dict(
                    method=name,
                    roulette=rr,
                    paths_per_s=round(t["paths_per_s"], 1),
                    mitsuba_over_this=round(t["mitsuba_over_this"], 2),
                    compile_s=round(t["compile_s"], 2),
                    first_minus_steady_s=round(t["first_minus_steady_s"], 2),
                    scene_load_s=round(t["load_s"], 3),
                    equal_time_spp=spp,
                    equal_time_s=round(seconds, 2),
                    rmse=rmse_all,
                    rmse_raw=raw_all,
                    rmse_no_light=rmse_nl,
                    rmse_no_light_raw=raw_nl,
                    rmse_no_light_at_budget=rmse_nl * np.sqrt(seconds / args.equal_time),
                )
            )
    print_tables(rows, args)
    with open(args.out / "path.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    write_figure(args.out / "path.png", images, ref, args)
    print(f"wrote {args.out}/path.csv, {args.out}/path.png")
    return rows


def print_tables(rows, args) -> None:
    """The throughput/compile table and the equal-time table."""
    print(f"\nthroughput (camera paths/s; mcrender {args.spp} spp, Mitsuba {args.mitsuba_spp} spp)")
    print(
        f"{'method':18s} {'roulette':11s} {'paths/s':>12s} {'Mitsuba/this':>13s} "
        f"{'compile s':>10s} {'first-steady s':>15s}"
    )
    for r in rows:
        print(
            f"{r['method']:18s} {r['roulette']:11s} {r['paths_per_s']:12.0f} "
            f"{r['mitsuba_over_this']:13.1f} {r['compile_s']:10.2f} "
            f"{r['first_minus_steady_s']:15.2f}"
        )
    print(f"\nequal time (~{args.equal_time:g} s each) vs the Mitsuba {args.ref_spp}-spp reference")
    print(
        f"{'method':18s} {'roulette':11s} {'spp':>6s} {'s':>7s} {'RMSE':>9s} "
        f"{'RMSE no light':>14s} {'(at budget)':>12s}"
    )
    for r in rows:
        print(
            f"{r['method']:18s} {r['roulette']:11s} {r['equal_time_spp']:6d} "
            f"{r['equal_time_s']:7.1f} {r['rmse']:9.5f} {r['rmse_no_light']:14.5f} "
            f"{r['rmse_no_light_at_budget']:12.5f}"
        )


def write_figure(path, images, ref, args) -> None:
    """The equal-time images and the reference, tone mapped (sRGB)."""
    items = list(images.items()) + [((f"Mitsuba reference {args.ref_spp} spp", ""), ref)]
    fig, axes = plt.subplots(1, len(items), figsize=(2.6 * len(items), 3))
    for ax, ((name, rr), image) in zip(axes, items, strict=True):
        ax.imshow(linear_to_srgb(np.clip(image, 0.0, 1.0)))
        ax.set_title(f"{name}\nroulette: {rr}" if rr else name, fontsize=7)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"equal time, ~{args.equal_time:g} s each", fontsize=9)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.9))
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()

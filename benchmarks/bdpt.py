r"""BDPT throughput: mcrender's `BidirectionalPathTracer` vs LuxCoreRender's `BIDIRCPU`.

    python benchmarks/bdpt.py [--quick] [--out results/] [--size 64] [--depths 8,5]
        [--spp 16] [--lux-seconds 4] [--rounds 3] [--scene box|spheres] [--cpu-devices N]

Needs LuxCoreRender's Python module (`.venv/bin/pip install pyluxcore`, tested 2.11.2), a
benchmark dependency only. The scene is `mcrender.scenes.cornell_box` (or
`cornell_spheres`) at `--size`², translated for LuxCore by `benchmarks/_luxcore.py`;
`benchmarks/validate_luxcore.py` checks first that both draw the same image.

**Like for like.** mcrender `BidirectionalPathTracer(max_depth=D, rr=None)` (every
strategy of every path of `≤ D` segments); LuxCore `BIDIRCPU` with `path.maxdepth = D`,
`light.maxdepth = D − 1` (the smallest setting with every strategy of those paths;
`validate_luxcore.py`'s docstring: LuxCore's depths bound each subpath, so it also makes
some strategies of paths of up to `2D` segments, i.e. it does *more* connections per
sample than mcrender: `D (D − 1)` vertex connections, `D` light samples and `D − 1` lens
connections vs mcrender's `(D + 1)(D + 2)/2 − 1` strategies), roulette off in both,
power heuristic in both, no clamping, no denoiser, one-pixel box filter, LuxCore's
default SOBOL sampler (adaptive sampling off). Both run on every core: LuxCore 2 native
threads, mcrender one JAX CPU device per core (`use_cpu_cores`).

**Rate** = camera samples per second (each with one light subpath, in both):
mcrender `W · H · spp / RenderResult.seconds` (steady state: compilation excluded, after
a first render of the same shape, whose `compile_seconds` is reported); LuxCore
`stats.renderengine.total.samplecount / stats.renderengine.time` of a `--lux-seconds`
run (its scene preprocessing excluded). **Interleaved rounds**: LuxCore, mcrender,
LuxCore, … so every mcrender render is flanked by two LuxCore renders; the ratio of a
round is mcrender's rate over the mean of its two flanking LuxCore rates, and the result
is the median over `--rounds`.

Prints the table; writes `bdpt_luxcore.csv` (one row per depth and round) under `--out`.

The issue's other measure, equal-time RMSE per region on the caustic scene (mcrender's
path, light and bidirectional tracers, LuxCore `BIDIRCPU` and `PATHCPU`, against one
converged reference, after an agreement check), is `benchmarks/bdpt_equal_time.py`:

    python benchmarks/bdpt_equal_time.py --out results/      # about 9-10 minutes
"""

import argparse
import csv
import datetime
import os
import pathlib
import statistics
import sys
import time

import jax

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _luxcore  # noqa: E402
from validate_luxcore import build_scene, luxcore_depths  # noqa: E402

from mcrender.integrators.bdpt import BidirectionalPathTracer  # noqa: E402
from mcrender.render import render, use_cpu_cores  # noqa: E402


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="depth 8 only, two rounds")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=64, help="image width = height")
    parser.add_argument("--depths", default="8,5", help="comma-separated max depths D")
    parser.add_argument("--spp", type=int, default=16, help="mcrender spp per timed render")
    parser.add_argument("--lux-seconds", type=float, default=4.0, help="LuxCore run length")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved timing rounds")
    parser.add_argument("--scene", choices=("box", "spheres"), default="box")
    parser.add_argument("--cpu-devices", type=int, default=None, help="JAX CPU devices")
    args = parser.parse_args(argv)
    if args.quick:
        args.depths, args.rounds = "8", 2
    args.depths = [int(d) for d in args.depths.split(",") if d]
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    devices = use_cpu_cores(args.cpu_devices)  # before JAX's first operation
    lux = _luxcore.setup()
    scene = build_scene(args.scene, args.size)
    lux_scene = _luxcore.to_luxcore(scene, lux)
    pixels = args.size * args.size
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, load average {load}; "
        f"{scene.source} {args.size}x{args.size}, no roulette; mcrender jax {jax.__version__} "
        f"on {devices} CPU devices, {args.spp} spp per render; LuxCore {lux.Version()} "
        f"BIDIRCPU, 2 threads, {args.lux_seconds:g} s per render"
    )
    rows = []
    for d_index, depth in enumerate(args.depths):
        eye_depth, light_depth = luxcore_depths(depth)
        integrator = BidirectionalPathTracer(max_depth=depth, rr=None)
        start = time.perf_counter()
        first = render(scene, integrator, spp=args.spp, key=jax.random.key(args.seed))
        first_wall = time.perf_counter() - start
        print(
            f"depth {depth}: mcrender first render {first_wall:.1f} s wall, compile "
            f"{first.compile_seconds:.1f} s (RenderResult.compile_seconds)"
        )
        runs = []

        def luxcore_rate(runs=runs, eye_depth=eye_depth, light_depth=light_depth) -> float:
            result = _luxcore.render(
                lux_scene,
                "BIDIRCPU",
                seconds=args.lux_seconds,
                seed=args.seed + len(runs) + 1,
                eye_depth=eye_depth,
                light_depth=light_depth,
                rr_depth=None,
                lux=lux,
            )
            runs.append(result)
            return result.samples_per_second

        before = luxcore_rate()
        for r in range(args.rounds):
            key = jax.random.key(args.seed + 1000 * (d_index + 1) + r + 1)
            result = render(scene, integrator, spp=args.spp, key=key)
            mc_rate = pixels * args.spp / result.seconds
            after = luxcore_rate()
            lux_rate = 0.5 * (before + after)
            rows.append(
                dict(
                    depth=depth,
                    round=r + 1,
                    mcrender_samples_per_s=round(mc_rate),
                    luxcore_samples_per_s=round(lux_rate),
                    ratio=round(mc_rate / lux_rate, 4),
                    mcrender_seconds=round(result.seconds, 3),
                    luxcore_spp=round(runs[-1].spp, 1),
                    compile_s=round(first.compile_seconds, 2),
                    load_1min=round(os.getloadavg()[0], 2),
                )
            )
            before = after
    print(
        f"\n{'depth':>5s} {'round':>5s} {'mcrender samples/s':>19s} "
        f"{'LuxCore samples/s':>18s} {'ratio':>7s} {'load':>5s}"
    )
    for row in rows:
        print(
            f"{row['depth']:5d} {row['round']:5d} {row['mcrender_samples_per_s']:19,d} "
            f"{row['luxcore_samples_per_s']:18,d} {row['ratio']:7.4f} {row['load_1min']:5.2f}"
        )
    for depth in args.depths:
        mine = [r for r in rows if r["depth"] == depth]
        mc = statistics.median(r["mcrender_samples_per_s"] for r in mine)
        lx = statistics.median(r["luxcore_samples_per_s"] for r in mine)
        ratio = statistics.median(r["ratio"] for r in mine)
        print(
            f"depth {depth}: median mcrender {mc:,.0f} samples/s, LuxCore {lx:,.0f} samples/s, "
            f"ratio {ratio:.4f}x (goal >= 0.25x); compile {mine[0]['compile_s']:.1f} s"
        )
    with open(args.out / "bdpt_luxcore.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {args.out}/bdpt_luxcore.csv")
    return rows


if __name__ == "__main__":
    main()
    _luxcore.exit(0)

r"""Light tracing throughput: mcrender's `LightTracer` vs Mitsuba 3's `ptracer`, side by side.

    python benchmarks/light.py [--quick] [--size 256] [--spp 4] [--mitsuba-spp 16]
        [--rounds 5] [--scene cornell|spheres] [--cpu-devices N]

Needs Mitsuba 3 (`.venv/bin/pip install mitsuba`, `apt-get install -y libllvm19`,
`export DRJIT_LIBLLVM_PATH=/lib/x86_64-linux-gnu/libLLVM.so.19.1`).

The scene is `mcrender.scenes.cornell_box` (or `cornell_spheres`: a mirror and a glass
sphere) at `--size`², max depth 8 in both (the same convention: segments of the whole
path, the camera connection included), no Russian roulette (Mitsuba `rr_depth = 9`),
converted for Mitsuba by `benchmarks/_mitsuba.py`. Both trace `width · height · spp`
light paths per render (Mitsuba's `ptracer` one per pixel sample, as mcrender); the rate
is light paths per second of renders after a warm-up render (mcrender:
`RenderResult.seconds`, which excludes compilation; Mitsuba: wall time with
`dr.sync_thread()`), interleaved: every mcrender render is flanked by two Mitsuba renders
and the ratio is taken per round, then the median over `--rounds`. Both use every core
(mcrender one JAX device per core, `use_cpu_cores`). Compile time: mcrender's
`RenderResult.compile_seconds`; Mitsuba's is its first render's extra wall time.

Prints the table; writes `light.csv` under `--out`.
"""

import argparse
import csv
import datetime
import pathlib
import statistics
import sys
import time

import jax

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _mitsuba  # noqa: E402

from mcrender import scenes  # noqa: E402
from mcrender.integrators import LightTracer, PathTracer  # noqa: E402
from mcrender.render import render, use_cpu_cores  # noqa: E402

MAX_DEPTH = 8


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="64 x 64, two rounds")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=256, help="image width = height")
    parser.add_argument("--spp", type=int, default=4, help="mcrender spp of the timed renders")
    parser.add_argument("--mitsuba-spp", type=int, default=16, help="Mitsuba spp, timed renders")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds")
    parser.add_argument("--scene", choices=("cornell", "spheres"), default="cornell")
    parser.add_argument("--cpu-devices", type=int, default=None, help="JAX CPU devices")
    args = parser.parse_args(argv)
    if args.quick:
        args.size, args.rounds = 64, 2
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    devices = use_cpu_cores(args.cpu_devices)  # before JAX's first operation
    mi = _mitsuba.setup()
    import drjit as dr

    size = (args.size, args.size)
    scene = scenes.cornell_box(size) if args.scene == "cornell" else scenes.cornell_spheres(size)
    pixels = args.size * args.size
    print(
        f"{datetime.datetime.now():%Y-%m-%d %H:%M}  {scene.source} {args.size}x{args.size}, "
        f"max depth {MAX_DEPTH}, no roulette; mcrender jax {jax.__version__} on {devices} CPU "
        f"devices; Mitsuba {mi.__version__} {_mitsuba.VARIANT}"
    )
    ours = {
        "mcrender light": LightTracer(max_depth=MAX_DEPTH),
        "mcrender path (mis)": PathTracer(max_depth=MAX_DEPTH),
    }
    entries = {}
    for k, (name, integrator) in enumerate(ours.items()):
        start = time.perf_counter()
        first = render(scene, integrator, spp=args.spp, key=jax.random.key(args.seed + k))
        entries[name] = dict(
            integrator=integrator,
            compile_s=first.compile_seconds,
            first_wall=time.perf_counter() - start,
            rates=[],
            ratios=[],
        )
    mi_scene = _mitsuba.to_mitsuba(
        scene, max_depth=MAX_DEPTH, rr_depth=MAX_DEPTH + 1, integrator="ptracer", mi=mi
    )
    start = time.perf_counter()
    mi.render(mi_scene, spp=args.mitsuba_spp, seed=0)
    dr.sync_thread()
    mi_first = time.perf_counter() - start
    mi_times = []

    def mitsuba_rate() -> float:
        start = time.perf_counter()
        mi.render(mi_scene, spp=args.mitsuba_spp, seed=len(mi_times) + 1)
        dr.sync_thread()
        mi_times.append(time.perf_counter() - start)
        return pixels * args.mitsuba_spp / mi_times[-1]

    for r in range(args.rounds):
        before = mitsuba_rate()
        for k, entry in enumerate(entries.values()):
            key = jax.random.key(args.seed + 100 * (k + 1) + r)
            result = render(scene, entry["integrator"], spp=args.spp, key=key)
            entry["rates"].append(pixels * args.spp / result.seconds)
            after = mitsuba_rate()
            entry["ratios"].append(entry["rates"][-1] / (0.5 * (before + after)))
            before = after
    mi_steady = statistics.median(mi_times)
    rows = [
        dict(
            renderer=name,
            paths_per_s=round(statistics.median(e["rates"])),
            this_over_mitsuba_ptracer=round(statistics.median(e["ratios"]), 3),
            compile_s=round(e["compile_s"], 2),
        )
        for name, e in entries.items()
    ]
    rows.append(
        dict(
            renderer="Mitsuba ptracer",
            paths_per_s=round(pixels * args.mitsuba_spp / mi_steady),
            this_over_mitsuba_ptracer=1.0,
            compile_s=round(mi_first - mi_steady, 2),
        )
    )
    print(f"{'renderer':22s} {'paths/s':>12s} {'÷ Mitsuba ptracer':>18s} {'compile s':>10s}")
    for row in rows:
        print(
            f"{row['renderer']:22s} {row['paths_per_s']:12,d} "
            f"{row['this_over_mitsuba_ptracer']:18.3f} {row['compile_s']:10.2f}"
        )
    with open(args.out / "light.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return rows


if __name__ == "__main__":
    main()

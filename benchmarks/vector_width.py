"""XLA's CPU vector width: the same program compiled for XLA's default and for `--width`.

    .venv/bin/python benchmarks/vector_width.py [--width 512] [--rounds 9] [--compiles 3]
        [--cases pt,sphere,...]

XLA's CPU code generator prefers 256-bit vectors; `MCRENDER_CPU_VECTOR_WIDTH` makes
mcrender's top-level programs ask for another width (`mcrender._xla`). Each case lowers
one program and compiles it with XLA's default and with `xla_cpu_prefer_vector_width =
--width`, so both executables come from the same HLO: `--compiles` times each, in
alternation, each time from a fresh lowering with JAX's caches cleared (the compile
times), then the two run in alternation, `--rounds` times each. Ratios (width /
default: below 1 is faster) are taken per pair, then the median: on a shared, noisy
machine the per-pair ratio is the number to read.

Cases (`--cases`), each with its concrete render's chunk program on every CPU core
(`use_cpu_cores`):

- `pt`: `PathTracer(max_depth=8)` (MIS), `scenes.cornell_box` 256x256, 4 spp;
- `sphere`: the same on `scenes.large_mesh()` (103,684 triangles: the BVH walk), 2 spp;
- `spheres`: the same on `scenes.cornell_spheres` 128x128 (glass and mirror), 4 spp;
- `bdpt`: `BidirectionalPathTracer(max_depth=8)` on `scenes.caustic((64, 48))`, 4 spp;
- `light`: `LightTracer(max_depth=8)` on `scenes.cornell_box` 128x128, 4 spp;
- `jacobian`: `jax.jacfwd` of a 64x64, 16-spp `PathTracer(max_depth=8)` render of the
  Cornell box with respect to the white material's albedo (the forward-mode program of
  `inverse.fit`), one device.

Reported per case: the median compile time of each and the median per-pair ratio, the
median seconds per run of each and the median per-round ratio, and whether the outputs agree bit
for bit (they need not: reductions vectorize differently). Numbers:
`benchmarks/RESULTS.md`, round 10.
"""

import argparse
import importlib
import sys
import time

CASES = ("pt", "sphere", "spheres", "bdpt", "light", "jacobian")


def chunk_program(case: str):
    """`(function of dynamic args, dynamic args, samples per run)` of a render's chunk."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from mcrender import scenes
    from mcrender.integrators import BidirectionalPathTracer, LightTracer, PathTracer

    render_module = importlib.import_module("mcrender.render")
    tracer = PathTracer(strategy="mis", max_depth=8)
    scene, integrator, spp = {
        "pt": lambda: (scenes.cornell_box((256, 256)), tracer, 4),
        "sphere": lambda: (scenes.large_mesh(), tracer, 2),
        "spheres": lambda: (scenes.cornell_spheres((128, 128)), tracer, 4),
        "bdpt": lambda: (scenes.caustic((64, 48)), BidirectionalPathTracer(max_depth=8), 4),
        "light": lambda: (scenes.cornell_box((128, 128)), LightTracer(max_depth=8), 4),
    }[case]()
    slots, _, _ = render_module._slots(scene.camera.resolution, None, integrator)
    pixels = render_module._pixel_layout(slots)
    args = (
        pixels.sharding.mesh,
        scene,
        integrator,
        jax.random.key(0),
        pixels,
        jnp.uint32(0),
        spp,
        render_module.Strata.for_spp(spp),
        render_module.make_filter("box"),
        (),
    )
    dynamic, static = eqx.partition(args, eqx.is_array)

    def program(d):
        return render_module._sharded_chunk_values(*eqx.combine(d, static))

    return program, dynamic, slots.size * spp


def jacobian_program():
    """`jacfwd` of a traced Cornell-box render with respect to one albedo (3 tangents)."""
    import jax

    import mcrender
    from mcrender import parameters, scenes
    from mcrender.integrators import PathTracer

    scene = scenes.cornell_box((64, 64))
    name = "floor.albedo"

    def image(albedo):
        s = parameters.set(scene, {name: albedo})
        return mcrender.render(s, PathTracer(max_depth=8), spp=16, key=jax.random.key(0)).image

    return jax.jacfwd(image), parameters.get(scene, name), 64 * 64 * 16


def measure(case: str, width: int, rounds: int, compiles: int) -> dict:
    """Compile the case's program both ways and time the two in alternation."""
    import jax
    import numpy as np

    program, args, samples = jacobian_program() if case == "jacobian" else chunk_program(case)
    options = {"default": None, "width": {"xla_cpu_prefer_vector_width": width}}
    compiled, compile_s = {}, {label: [] for label in options}
    for _ in range(compiles):
        for label, option in options.items():
            jax.clear_caches()  # else the second lowering's compile is a cache hit
            lowered = jax.jit(program).lower(args)
            start = time.perf_counter()
            compiled[label] = lowered.compile(compiler_options=option)
            compile_s[label].append(time.perf_counter() - start)
    seconds = {label: [] for label in compiled}
    outputs = {}
    for _ in range(rounds):
        for label, executable in compiled.items():
            start = time.perf_counter()
            outputs[label] = jax.block_until_ready(executable(args))
            seconds[label].append(time.perf_counter() - start)
    ratio = np.array(seconds["width"]) / np.array(seconds["default"])
    compile_ratio = np.array(compile_s["width"]) / np.array(compile_s["default"])
    same = all(
        np.array_equal(np.asarray(a), np.asarray(b))
        for a, b in zip(
            jax.tree.leaves(outputs["default"]), jax.tree.leaves(outputs["width"]), strict=True
        )
    )
    return dict(
        case=case,
        samples=samples,
        compile_s={k: float(np.median(v)) for k, v in compile_s.items()},
        compile_ratio=float(np.median(compile_ratio)),
        seconds={k: float(np.median(v)) for k, v in seconds.items()},
        ratio=float(np.median(ratio)),
        ratio_range=(float(ratio.min()), float(ratio.max())),
        bitwise=same,
    )


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--width", type=int, choices=(128, 256, 512), default=512)
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--compiles", type=int, default=3)
    parser.add_argument("--cases", default=",".join(CASES))
    args = parser.parse_args(argv)
    cases = args.cases.split(",")
    unknown = sorted(set(cases) - set(CASES))
    if unknown:
        parser.error(f"unknown cases {unknown}; choose from {', '.join(CASES)}")

    import mcrender

    mcrender.use_cpu_cores()
    import jax

    w = args.width
    print(f"jax {jax.__version__}, {jax.device_count()} CPU devices; XLA's default vs {w} bits")
    print(
        f"| case | compile s, default / {w} | ratio | s per run, default / {w} | "
        f"ratio (range) | samples/s at {w} | bitwise |"
    )
    print("|---|---:|---:|---:|---:|---:|---|")
    rows = []
    for case in cases:
        r = measure(case, w, args.rounds, args.compiles)
        rows.append(r)
        c, s = r["compile_s"], r["seconds"]
        print(
            f"| {case} | {c['default']:.1f} / {c['width']:.1f} | {r['compile_ratio']:.2f} | "
            f"{s['default']:.3f} / {s['width']:.3f} | {r['ratio']:.3f} "
            f"({r['ratio_range'][0]:.2f}-{r['ratio_range'][1]:.2f}) | "
            f"{r['samples'] / s['width']:,.0f} | {'yes' if r['bitwise'] else 'no'} |",
            flush=True,
        )
    return rows


if __name__ == "__main__":
    sys.exit(0 if main() else 1)

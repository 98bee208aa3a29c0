"""Compile times of the estimators, and a differentiated render on 1 and 2 devices.

    .venv/bin/python benchmarks/compile_times.py            # both parts
    .venv/bin/python benchmarks/compile_times.py --grad 2   # one gradient run, 2 devices

1. `render` of the Cornell box (64x64, 4 spp) with `BidirectionalPathTracer`,
   `LightTracer` and `PathTracer` (MIS), depth 8: `RenderResult.compile_seconds`
   (JAX's own compile-time events), one fresh process.
2. `jit(grad)` of an L2 loss of a 64x64, 16-spp `PathTracer(max_depth=8)` render
   (frozen sampling) with respect to one albedo, in a fresh process per device count
   (`use_cpu_cores(n)` must come before any JAX work): the first call (compile and
   run) and the best of 3 later calls, and the gradient itself (bitwise the same on
   1 and 2 devices).

Numbers: `benchmarks/RESULTS.md`, rounds 5-7.
"""

import argparse
import subprocess
import sys
import time


def compile_times() -> None:
    import jax

    import mcrender
    from mcrender import scenes
    from mcrender.integrators import LightTracer, PathTracer
    from mcrender.integrators.bdpt import BidirectionalPathTracer

    scene = scenes.cornell_box((64, 64))
    for name, integrator in (
        ("BidirectionalPathTracer(max_depth=8)", BidirectionalPathTracer(max_depth=8)),
        ("LightTracer(max_depth=8)", LightTracer(max_depth=8)),
        ("PathTracer(max_depth=8), MIS", PathTracer(max_depth=8)),
    ):
        result = mcrender.render(scene, integrator, spp=4, key=jax.random.key(0))
        print(f"{name:40s} compile {result.compile_seconds:6.1f} s", flush=True)


def gradient_timing(devices: int) -> None:
    import mcrender

    if devices > 1:
        mcrender.use_cpu_cores(devices)
    import jax
    import jax.numpy as jnp

    from mcrender import parameters, scenes
    from mcrender.integrators import PathTracer

    scene = scenes.cornell_box((64, 64)).with_frozen_sampling()
    name = "floor.albedo"

    def loss(x, key):
        s = parameters.set(scene, {name: x})
        return jnp.mean(mcrender.render(s, PathTracer(max_depth=8), spp=16, key=key).image ** 2)

    grad = jax.jit(jax.grad(loss))
    x0 = parameters.get(scene, name)
    start = time.perf_counter()
    g = grad(x0, jax.random.key(0)).block_until_ready()
    first = time.perf_counter() - start
    runs = []
    for i in range(3):
        start = time.perf_counter()
        grad(x0, jax.random.key(1 + i)).block_until_ready()
        runs.append(time.perf_counter() - start)
    print(
        f"grad on {jax.device_count()} device(s): first call {first:.1f} s, "
        f"steady {min(runs):.2f} s (best of 3), gradient {g}",
        flush=True,
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grad", type=int, default=None, help="only the gradient, N devices")
    args = parser.parse_args(argv)
    if args.grad is not None:
        gradient_timing(args.grad)
        return
    compile_times()
    for devices in (1, 2):
        subprocess.run([sys.executable, __file__, "--grad", str(devices)], check=True)


if __name__ == "__main__":
    main()

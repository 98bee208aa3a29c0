"""Uniforms per second: mcrender's counter-based hash vs `jax.random.uniform` (threefry).

    python benchmarks/rng.py [--n 4194304] [--dims 4] [--repeats 10]

Both generators run side by side in one process, jitted, on the same output
shape; compile time is reported separately from the steady-state time (the
median of `--repeats` timed calls). The machines are shared and noisy, so the
ratio is the number to read.
"""

import argparse
import statistics
import time

import jax

from mcrender import rng


def _time(fn, key, repeats):
    start = time.perf_counter()
    fn(key).block_until_ready()
    compile_s = time.perf_counter() - start
    times = []
    for i in range(repeats):
        k = jax.random.fold_in(key, i)
        start = time.perf_counter()
        fn(k).block_until_ready()
        times.append(time.perf_counter() - start)
    return compile_s, statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1 << 22, help="samples per call")
    parser.add_argument("--dims", type=int, default=4, help="uniforms per sample")
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args(argv)
    n, d = args.n, args.dims
    generators = {
        "mcrender.rng (lowbias32 counter hash)": jax.jit(lambda k: rng.sample_uniforms(k, n, d)),
        "jax.random.uniform (threefry2x32)": jax.jit(lambda k: jax.random.uniform(k, (n, d))),
    }
    key = jax.random.key(0)
    results = {name: _time(fn, key, args.repeats) for name, fn in generators.items()}
    print(f"{jax.devices()[0].device_kind}, {n} x {d} uniforms per call")
    print(f"{'generator':42s} {'compile s':>10s} {'call ms':>9s} {'Muniforms/s':>12s}")
    for name, (compile_s, call_s) in results.items():
        print(f"{name:42s} {compile_s:10.3f} {call_s * 1e3:9.2f} {n * d / call_s / 1e6:12.1f}")
    ours, theirs = (v[1] for v in results.values())
    print(f"ratio (mcrender / threefry uniforms per second): {theirs / ours:.1f}x")


if __name__ == "__main__":
    main()

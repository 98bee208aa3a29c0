r"""Reverse-mode memory and time of differentiable rendering: `adjoint="autodiff"` vs `"replay"`.

    python benchmarks/memory.py [--quick] [--out results/] [--size 32] [--spp 4]
        [--depths 1 2 4 8 16] [--spp-sweep 1 4 16] [--sweep-depth 8] [--repeats 3]
        [--rss-points 2,4 16,4] [--seed 0]

**What is differentiated.** The Cornell box (`mcrender.scenes.cornell_box`, `--size`²)
with a Phong tall block, and the scalar loss

    ℓ(θ) = mean_p |I_p(θ) - T_p|²,    T = 0.1 (a constant grey target),

of the rendered image `I = render(scene(θ), PathTracer(strategy="mis", max_depth=D,
adjoint=...), spp=N, chunk_spp=N).image`, where `θ` are the material parameters: the
albedos of the white (`"floor"`), green (`"right_wall"`) and red (`"left_wall"`) Lambert
materials and the tall block's `Phong(kd, ks, exponent)` (materials replaced with
`eqx.tree_at`). `chunk_spp = spp`: one chunk is the whole render, so the whole image's
`pixels × spp` paths are live at once (no `lax.scan` over chunks, no checkpointing).
The gradient `∇ℓ(θ)` is `jax.jit(jax.grad(ℓ))`.

**Memory** is XLA's own account of the compiled gradient,
`jax.jit(f).lower(...).compile().memory_analysis()`: deterministic, independent of the
machine's load. The peak is

    peak = argument_size_in_bytes + output_size_in_bytes + temp_size_in_bytes
           - alias_size_in_bytes

(`temp` is the buffer XLA assigns to all intermediate values, the stored reverse-mode
residuals included; arguments are the scene arrays, the parameters and the target). The
scene is passed as an argument, not baked into the program as constants. As a cross-check
of the compiled figures, `--rss-points` runs each `(depth, spp)` listed in a fresh
subprocess per adjoint and measures the growth of the process's peak resident memory over
its first gradient evaluation after compilation (`VmHWM` reset through
`/proc/self/clear_refs`). Only the first one is clean: XLA frees an evaluation's
buffers asynchronously, and the next evaluation reuses some of them (depth 16 autodiff
at 32 x 32: 0 to 13 MiB of growth in later evaluations, 18.8 MiB in the first). The
first evaluation also allocates about 1 MiB once (runtime state), which the compiled
figures do not count.

**Time**: compilation (`lower` + `compile`) apart from the steady state (the best of
`--repeats` evaluations after a warm-up one). **Agreement**: both adjoints differentiate
the same estimator with the same random numbers, so their gradients must agree up to
float32 rounding; the largest relative difference `max |g_a - g_r| / max |g_a|` (per
parameter array, worst array) is printed for every configuration.

Writes `memory.csv` and `memory.png` (peak memory vs depth and vs spp, both adjoints)
under `--out`, and prints the table as Markdown.
"""

import argparse
import csv
import json
import os
import pathlib
import subprocess
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from mcrender.bsdf import Phong  # noqa: E402
from mcrender.integrators import PathTracer  # noqa: E402
from mcrender.render import render  # noqa: E402
from mcrender.scenes import cornell_box  # noqa: E402

ADJOINTS = ("autodiff", "replay")
MATERIALS = ("floor", "right_wall", "left_wall", "tall_block")
"""The materials whose parameters are differentiated (looked up by name)."""

TARGET = 0.1
"""The constant grey target image of the L2 loss."""

MIB = float(1 << 20)


def scene_with_phong_block(size: int):
    """The Cornell box at `size`² with a `Phong(kd=0.5, ks=0.3, exponent=20)` tall block."""
    block = Phong(jnp.full(3, 0.5), jnp.full(3, 0.3), jnp.asarray(20.0))
    return cornell_box((size, size), tall_block=block)


def material_ids(scene) -> list[int]:
    return [scene.materials.names.index(name) for name in MATERIALS]


def with_materials(scene, bsdfs):
    """`scene` with the BSDFs of `MATERIALS` replaced by `bsdfs` (same order)."""
    ids = material_ids(scene)
    return eqx.tree_at(lambda s: [s.materials.bsdfs[k] for k in ids], scene, list(bsdfs))


def gradient_problem(scene, depth: int, spp: int, adjoint: str, seed: int):
    """`(grad_fn, args)`: `grad_fn(*args)` is `∇ℓ(θ)` (module docstring), ready for `jax.jit`.

    `args = (θ, scene arrays, target)`: everything the program reads is an argument.
    """
    integrator = PathTracer(strategy="mis", max_depth=depth, adjoint=adjoint)
    key = jax.random.key(seed)
    bsdfs = tuple(scene.materials.bsdfs[k] for k in material_ids(scene))
    theta, bsdf_static = eqx.partition(bsdfs, eqx.is_inexact_array)
    scene_arrays, scene_static = eqx.partition(scene, eqx.is_array)
    width, height = scene.camera.resolution
    target = jnp.full((height, width, 3), TARGET, jnp.float32)

    def loss(theta, scene_arrays, target):
        s = eqx.combine(scene_arrays, scene_static)
        s = with_materials(s, eqx.combine(theta, bsdf_static))
        image = render(s, integrator, spp=spp, key=key, chunk_spp=spp).image
        return jnp.mean((image - target) ** 2)

    return jax.grad(loss), (theta, scene_arrays, target)


def primal_problem(scene, depth: int, spp: int, seed: int):
    """`(fn, args)`: the loss alone (no gradient), for the forward-pass time and memory."""
    integrator = PathTracer(strategy="mis", max_depth=depth)
    key = jax.random.key(seed)
    scene_arrays, scene_static = eqx.partition(scene, eqx.is_array)
    width, height = scene.camera.resolution
    target = jnp.full((height, width, 3), TARGET, jnp.float32)

    def loss(scene_arrays, target):
        s = eqx.combine(scene_arrays, scene_static)
        image = render(s, integrator, spp=spp, key=key, chunk_spp=spp).image
        return jnp.mean((image - target) ** 2)

    return loss, (scene_arrays, target)


def compile_with_memory(fn, args) -> tuple:
    """`(compiled, compile seconds, memory dict)` of `jax.jit(fn)` at `args`."""
    start = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    seconds = time.perf_counter() - start
    m = compiled.memory_analysis()
    memory = dict(
        argument=m.argument_size_in_bytes,
        output=m.output_size_in_bytes,
        temp=m.temp_size_in_bytes,
        alias=m.alias_size_in_bytes,
    )
    memory["peak"] = memory["argument"] + memory["output"] + memory["temp"] - memory["alias"]
    return compiled, seconds, memory


def steady_seconds(compiled, args, repeats: int):
    """`(best of repeats, result)` after one warm-up evaluation."""
    result = jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - start)
    return min(times), result


def relative_difference(g_a, g_b) -> float:
    """`max over parameter arrays of max |g_a - g_b| / max |g_a|`."""
    worst = 0.0
    for a, b in zip(jax.tree.leaves(g_a), jax.tree.leaves(g_b), strict=True):
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        scale = np.max(np.abs(a))
        if scale > 0:
            worst = max(worst, float(np.max(np.abs(a - b)) / scale))
        elif np.any(b != 0):
            worst = np.inf
    return worst


def measure(scene, depth: int, spp: int, args) -> list[dict]:
    """Both adjoints at `(depth, spp)`: memory, compile and steady time, gradient agreement."""
    width, height = scene.camera.resolution
    rows, gradients = [], {}
    for adjoint in ADJOINTS:
        fn, fn_args = gradient_problem(scene, depth, spp, adjoint, args.seed)
        compiled, compile_s, memory = compile_with_memory(fn, fn_args)
        seconds, gradients[adjoint] = steady_seconds(compiled, fn_args, args.repeats)
        rows.append(
            dict(
                adjoint=adjoint,
                depth=depth,
                spp=spp,
                paths=width * height * spp,
                **{f"{k}_bytes": v for k, v in memory.items()},
                compile_s=compile_s,
                gradient_s=seconds,
                load=os.getloadavg()[0],
            )
        )
        del compiled
    difference = relative_difference(gradients["autodiff"], gradients["replay"])
    for row in rows:
        row["max_rel_diff"] = difference
    a, r = rows
    print(
        f"depth {depth:2d} spp {spp:2d}: peak autodiff {a['peak_bytes'] / MIB:8.2f} MiB, "
        f"replay {r['peak_bytes'] / MIB:8.2f} MiB; grad s {a['gradient_s']:.3f} / "
        f"{r['gradient_s']:.3f} (compile {a['compile_s']:.1f} / {r['compile_s']:.1f} s); "
        f"max rel diff {difference:.2e}; load {os.getloadavg()[0]:.2f}",
        flush=True,
    )
    return rows


def _vm_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])
    raise RuntimeError(f"{field} not in /proc/self/status")


def rss_worker(adjoint: str, depth: int, spp: int, size: int, seed: int) -> None:
    """In a fresh process: compile, reset `VmHWM`, evaluate once; print the growth."""
    scene = scene_with_phong_block(size)
    fn, fn_args = gradient_problem(scene, depth, spp, adjoint, seed)
    compiled, _, memory = compile_with_memory(fn, fn_args)
    before = _vm_kib("VmRSS")
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset the peak resident set size (VmHWM) to the current one
    jax.block_until_ready(compiled(*fn_args))
    growth = (_vm_kib("VmHWM") - before) * 1024
    print(json.dumps(dict(rss_growth_bytes=growth, **memory)))


def rss_cross_check(points, size: int, seed: int) -> list[dict]:
    """`rss_worker` in a subprocess for every adjoint and `(depth, spp)` point."""
    rows = []
    for depth, spp in points:
        for adjoint in ADJOINTS:
            command = [sys.executable, __file__, "--rss-worker", adjoint, str(depth), str(spp)]
            command += ["--size", str(size), "--seed", str(seed)]
            out = subprocess.run(command, capture_output=True, text=True, check=True).stdout
            r = json.loads(out.strip().splitlines()[-1])
            rows.append(dict(adjoint=adjoint, depth=depth, spp=spp, **r))
            print(
                f"RSS depth {depth} spp {spp} {adjoint}: peak RSS growth "
                f"{r['rss_growth_bytes'] / MIB:.2f} MiB; compiled temp {r['temp'] / MIB:.2f}, "
                f"peak {r['peak'] / MIB:.2f} MiB",
                flush=True,
            )
    return rows


def markdown_table(rows) -> str:
    """One line per (depth, spp): both adjoints side by side."""
    lines = [
        "| depth | spp | paths | peak MiB autodiff | peak MiB replay | temp MiB autodiff | "
        "temp MiB replay | grad s autodiff | grad s replay | compile s autodiff | "
        "compile s replay | max rel diff |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for a, r in zip(rows[::2], rows[1::2], strict=True):
        lines.append(
            f"| {a['depth']} | {a['spp']} | {a['paths']:,} | {a['peak_bytes'] / MIB:.2f} | "
            f"{r['peak_bytes'] / MIB:.2f} | {a['temp_bytes'] / MIB:.2f} | "
            f"{r['temp_bytes'] / MIB:.2f} | {a['gradient_s']:.3f} | {r['gradient_s']:.3f} | "
            f"{a['compile_s']:.1f} | {r['compile_s']:.1f} | {a['max_rel_diff']:.1e} |"
        )
    return "\n".join(lines)


def write_figure(path, depth_rows, spp_rows, args) -> None:
    """Peak memory vs max depth and vs spp, one curve per adjoint."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, rows, x, label in (
        (axes[0], depth_rows, "depth", f"max_depth (spp {args.spp})"),
        (axes[1], spp_rows, "spp", f"spp (max_depth {args.sweep_depth})"),
    ):
        for adjoint, marker in zip(ADJOINTS, "os", strict=True):
            sel = [r for r in rows if r["adjoint"] == adjoint]
            ax.plot(
                [r[x] for r in sel],
                [r["peak_bytes"] / MIB for r in sel],
                marker=marker,
                label=f'adjoint="{adjoint}"',
            )
        ax.set_xticks(sorted({r[x] for r in rows}))
        ax.set_xlabel(label)
        ax.set_ylabel("peak MiB of jax.grad (XLA memory_analysis)")
        ax.set_ylim(bottom=0)
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle(
        f"Reverse-mode memory, Cornell box {args.size}x{args.size}, PathTracer(mis), "
        "chunk_spp = spp",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="16 x 16, depths 1 2 4, spp 1 4")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=32, help="image width = height")
    parser.add_argument("--spp", type=int, default=4, help="spp of the depth sweep")
    parser.add_argument("--depths", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    parser.add_argument("--spp-sweep", type=int, nargs="+", default=[1, 4, 16])
    parser.add_argument("--sweep-depth", type=int, default=8, help="max_depth of the spp sweep")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--rss-points", nargs="*", default=["2,4", "16,4"], help="depth,spp pairs (RSS check)"
    )
    parser.add_argument("--rss-worker", nargs=3, metavar=("ADJOINT", "DEPTH", "SPP"))
    args = parser.parse_args(argv)
    if args.quick:
        args.size, args.depths, args.spp_sweep, args.sweep_depth = 16, [1, 2, 4], [1, 4], 4
        args.repeats, args.rss_points = 1, ["4,4"]
    return args


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.rss_worker:
        adjoint, depth, spp = args.rss_worker
        rss_worker(adjoint, int(depth), int(spp), args.size, args.seed)
        return
    args.out.mkdir(parents=True, exist_ok=True)
    scene = scene_with_phong_block(args.size)
    print(
        f"Cornell box {args.size}x{args.size}, Phong tall block, PathTracer(mis), "
        f"chunk_spp = spp; jax {jax.__version__} {jax.devices()[0].device_kind}; "
        f"load {os.getloadavg()}",
        flush=True,
    )
    depth_rows = []
    for depth in args.depths:
        depth_rows += measure(scene, depth, args.spp, args)
    spp_rows = [r for r in depth_rows if r["depth"] == args.sweep_depth and r["spp"] == args.spp]
    for spp in args.spp_sweep:
        if spp == args.spp and spp_rows:
            continue
        spp_rows += measure(scene, args.sweep_depth, spp, args)
    spp_rows.sort(key=lambda r: (r["spp"], r["adjoint"]))

    fn, fn_args = primal_problem(scene, args.sweep_depth, args.spp, args.seed)
    compiled, primal_compile, primal_memory = compile_with_memory(fn, fn_args)
    primal_s, _ = steady_seconds(compiled, fn_args, args.repeats)
    print(
        f"primal loss only (depth {args.sweep_depth}, spp {args.spp}): {primal_s:.3f} s "
        f"(compile {primal_compile:.1f} s), peak {primal_memory['peak'] / MIB:.2f} MiB",
        flush=True,
    )

    points = [tuple(int(v) for v in p.split(",")) for p in args.rss_points]
    rss_rows = rss_cross_check(points, args.size, args.seed) if points else []

    rows = depth_rows + [r for r in spp_rows if r not in depth_rows]
    with open(args.out / "memory.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    write_figure(args.out / "memory.png", depth_rows, spp_rows, args)

    print(f"\nMemory vs max_depth (spp {args.spp}):\n")
    print(markdown_table(depth_rows))
    print(f"\nMemory vs spp (max_depth {args.sweep_depth}):\n")
    print(markdown_table(spp_rows))
    for adjoint in ADJOINTS:
        sel = [r for r in depth_rows if r["adjoint"] == adjoint and r["depth"] >= 2]
        if len(sel) < 2:
            continue
        d = np.array([r["depth"] for r in sel], float)
        peak = np.array([r["peak_bytes"] for r in sel], float)
        slope = np.polyfit(d, peak, 1)[0]
        print(
            f"{adjoint}: least-squares slope over depths >= 2: {slope / MIB:.3f} MiB per "
            f"unit of depth = "
            f"{slope / sel[0]['paths']:.0f} bytes per path per vertex"
        )
    if rss_rows:
        print(
            "\n| depth | spp | adjoint | compiled peak MiB | compiled temp MiB "
            "| peak RSS growth MiB |"
        )
        print("|---:|---:|---|---:|---:|---:|")
        for r in rss_rows:
            print(
                f"| {r['depth']} | {r['spp']} | {r['adjoint']} | {r['peak'] / MIB:.2f} | "
                f"{r['temp'] / MIB:.2f} | {r['rss_growth_bytes'] / MIB:.2f} |"
            )
    print(f"\nwrote {args.out}/memory.csv, {args.out}/memory.png")


if __name__ == "__main__":
    main()

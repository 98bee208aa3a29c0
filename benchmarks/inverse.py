r"""Inverse rendering, the tutorial problem: recover the Cornell box's red wall (vs Mitsuba 3).

    python benchmarks/inverse.py [--quick] [--out results/] [--size 128] [--spp 4]
        [--target-spp 1024] [--max-depth 6] [--steps 150] [--lr 0.05] [--decay 0.98]
        [--parametrization linear|log] [--clip] [--seed 0] [--mitsuba-seeds 5]
        [--no-mitsuba] [--no-mcrender]
        [--gauss-newton] [--gn-steps 8]

Needs Mitsuba 3 (a benchmark dependency, not a package one; `--no-mitsuba` runs
mcrender alone, on its own target):

    .venv/bin/pip install mitsuba && apt-get install -y libllvm19
    export DRJIT_LIBLLVM_PATH=/lib/x86_64-linux-gnu/libLLVM.so.19.1

**The problem** (Mitsuba's "Gradient-based optimization" tutorial): the Cornell box
(`mcrender.scenes.cornell_box`, `--size`², converted for Mitsuba by
`benchmarks/_mitsuba.py`), whose red wall (material `"left_wall"`, a Lambert BSDF) has
the RGB albedo `a* = (0.63, 0.065, 0.05)`. One target image `T` is rendered with `a*`
by Mitsuba at `--target-spp` (fast; both renderers fit the *same* target: their images
agree, `validate_mitsuba.py`); the wall's albedo is set to the start
`a0 = (0.2, 0.2, 0.2)` and recovered by minimizing the L2 loss

    ℓ(a) = (1/n) Σ_{p,c} (I_{p,c}(a) - T_{p,c})²

(mean over all pixels and channels).

**The optimizer** is the tutorial's: Adam (`β1 = 0.9`, `β2 = 0.999`, `ε = 1e-8`) on the
albedo itself (`--parametrization log`: on `log a`), one step per iteration from two
independent renders of `--spp` samples per pixel with fresh seeds every iteration: the
primal image `I_a` and the differentiated `I_b`, so the gradient
`(2/n) Σ (I_a - T) ∂I_b` is unbiased for `∇||E I - T||²`. In mcrender this is
`mcrender.inverse.fit(method="adam")` (its `decorrelated_l2`, key `fold_in(key, t)` at
step `t`); in Mitsuba `mi.render(scene, params, seed=s_t, spp=spp)` with its `prb`
integrator (the primal pass uses `s_t`, the adjoint pass a `seed_grad` derived from
it), `dr.backward(loss)`, `mi.ad.Adam.step()`. The tutorial clips the albedo to [0, 1]
after every step; `fit` has no clipping (its constraints are reparametrizations), so by
default neither side clips and both run the same optimizer (`--clip` clips Mitsuba's:
the tutorial's exact loop). Both use the learning rate `lr(t) = lr0 decay^t`
(0.05 · 0.98^t: with a constant 0.05 the iterates keep oscillating by more than 1 % of
the 0.05 blue albedo).

**The renderers**: mcrender `PathTracer(strategy="mis", max_depth=D, rr=None,
adjoint="replay")` (path replay backpropagation), Mitsuba `prb` (path replay
backpropagation, NEE + BSDF sampling with MIS) with `max_depth = D`, no roulette
(`rr_depth = D + 1`): the same estimator, `D` path segments.

A run is one draw of a random process (the two renderers' random numbers differ), so
Mitsuba, which is cheap, runs `--mitsuba-seeds` fits (seeds `--seed + k`) and the
median is reported beside mcrender's single fit.

**Reported**: the parameter error `e(a) = max_c |a_c - a*_c| / a*_c` after every step;
the first step with `e < 1 %`, and the first step from which `e < 1 %` holds at every
later step of the run, with the wall time to each (mcrender: without JAX's compilation,
measured by JAX's compile events and reported apart; Mitsuba: counted from its first
step, whose extra time over the steady one, Dr.Jit's kernel compilation on a cache
miss, is reported apart); the steady time per step; mcrender's peak memory of one
gradient step (XLA's `memory_analysis` of `jax.jit(value_and_grad(decorrelated_l2))`,
for both adjoints).

`--gauss-newton` adds `fit(method="fixed_key_gauss_newton")` on one fixed key (common random
numbers; forward-mode Jacobian, so `adjoint="autodiff"`: `jax.jvp` cannot go through
the replay adjoint's `custom_vjp`): few steps, but its minimizer carries that one
render's noise (and the regression-dilution bias `fit`'s docstring describes).

Writes `inverse.csv` (every step of every run) and `inverse.png` (error vs step and vs
time) under `--out`.
"""

import argparse
import csv
import datetime
import os
import pathlib
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _mitsuba  # noqa: E402

from mcrender import inverse  # noqa: E402
from mcrender.integrators import PathTracer  # noqa: E402
from mcrender.render import compile_seconds, render  # noqa: E402
from mcrender.scenes import cornell_box  # noqa: E402

WALL = "left_wall"
"""The material whose albedo is recovered (the red wall)."""

START = (0.2, 0.2, 0.2)
"""The start albedo `a0`."""

TOLERANCE = 0.01
"""Converged when the largest relative error over the channels stays below this."""

MIB = float(1 << 20)

TARGET_SEED = 1_000_000
"""The target's seed is `TARGET_SEED + --seed` (Mitsuba); disjoint from the step seeds."""

STEP_SEEDS = 10_000
"""Mitsuba's step `t` renders with `seed = --seed * STEP_SEEDS + t`."""


def parameter_error(albedo, true_albedo) -> float:
    """`e(a) = max_c |a_c - a*_c| / a*_c`."""
    a, t = np.asarray(albedo, np.float64), np.asarray(true_albedo, np.float64)
    return float(np.max(np.abs(a - t) / t))


def first_below_tolerance(errors) -> int | None:
    """The first step `k` with `errors[k] < TOLERANCE` (None if none)."""
    below = np.flatnonzero(np.asarray(errors) < TOLERANCE)
    return int(below[0]) if below.size else None


def steps_to_tolerance(errors) -> int | None:
    """The first step `k` with `errors[j] < TOLERANCE` for every `j >= k` (None if none)."""
    k = None
    for j, e in enumerate(errors):
        if e < TOLERANCE:
            k = j if k is None else k
        else:
            k = None
    return k


def learning_rate(args):
    """`lr(t) = lr0 decay^t`, the schedule of both optimizers."""
    return lambda t: args.lr * args.decay**t


# --------------------------------------------------------------------------- mcrender


def wall_id(scene) -> int:
    return scene.materials.names.index(WALL)


def with_wall_albedo(scene, albedo):
    """`scene` with the red wall's Lambert albedo replaced by `albedo`."""
    k = wall_id(scene)
    return eqx.tree_at(lambda s: s.materials.bsdfs[k].albedo, scene, albedo)


def mcrender_problem(scene, args, adjoint: str = "replay"):
    """`image_fn(albedo, key)`: the render of `args.spp` spp in one chunk (differentiable)."""
    tracer = PathTracer(strategy="mis", max_depth=args.max_depth, rr=None, adjoint=adjoint)

    def image_fn(albedo, key):
        s = with_wall_albedo(scene, albedo)
        return render(s, tracer, spp=args.spp, key=key, chunk_spp=args.spp).image

    return image_fn


def gradient_step_memory(scene, target, args) -> dict:
    """Peak bytes of one compiled `value_and_grad(decorrelated_l2)` step, per adjoint."""
    out = {}
    scene_arrays, scene_static = eqx.partition(scene, eqx.is_array)
    for adjoint in ("replay", "autodiff"):

        def step(albedo, scene_arrays, target, key, adjoint=adjoint):
            s = eqx.combine(scene_arrays, scene_static)
            fn = mcrender_problem(s, args, adjoint)
            return jax.value_and_grad(lambda a: inverse.decorrelated_l2(fn, a, target, key))(albedo)

        start = time.perf_counter()
        albedo = jnp.asarray(START, jnp.float32)
        compiled = jax.jit(step).lower(albedo, scene_arrays, target, jax.random.key(0)).compile()
        m = compiled.memory_analysis()
        peak = (
            m.argument_size_in_bytes
            + m.output_size_in_bytes
            + m.temp_size_in_bytes
            - m.alias_size_in_bytes
        )
        out[adjoint] = dict(peak=peak, temp=m.temp_size_in_bytes)
        print(
            f"mcrender gradient step, adjoint={adjoint}: peak {peak / MIB:.1f} MiB "
            f"(temp {m.temp_size_in_bytes / MIB:.1f} MiB), compiled in "
            f"{time.perf_counter() - start:.1f} s",
            flush=True,
        )
    return out


def mcrender_fit(scene, target, true_albedo, args, method: str = "adam") -> dict:
    """`inverse.fit` from `START`; per-step errors and times (compilation excluded).

    Gauss-Newton's forward-mode Jacobian (`jax.jvp`) cannot go through the replay
    adjoint's `custom_vjp`, so it renders with `adjoint="autodiff"` (forward mode keeps
    no per-vertex values either way).
    """
    adjoint = "replay" if method == "adam" else "autodiff"
    image_fn = mcrender_problem(scene, args, adjoint)
    stamps = []  # (wall time, compile seconds) when step t's callback runs

    def callback(t, params, loss):
        stamps.append((time.perf_counter(), compile_seconds()))

    start, compiled_before = time.perf_counter(), compile_seconds()
    options = dict(learning_rate=learning_rate(args)) if method == "adam" else {}
    if args.parametrization == "log":
        options["constraints"] = inverse.log_positive  # Adam on u = log a, a = exp(u)
    result = inverse.fit(
        image_fn,
        jnp.asarray(START, jnp.float32),
        target,
        key=jax.random.key(args.seed + 1),
        method=method,
        max_steps=args.steps if method == "adam" else args.gn_steps,
        callback=callback,
        **options,
    )
    albedos = np.asarray(result.history)  # the iterate each step started from, then the last
    # The iterate after step t is known when step t's callback runs (after that step).
    times = [0.0] + [w - start - (c - compiled_before) for w, c in stamps]
    compile_s = stamps[-1][1] - compiled_before if stamps else 0.0
    errors = [parameter_error(a, true_albedo) for a in albedos]
    return dict(
        renderer=f"mcrender {method}",
        albedos=albedos[: len(times)],
        errors=errors[: len(times)],
        times=times,
        compile_s=compile_s,
        step_s=float(np.median(np.diff(times))) if len(times) > 1 else float("nan"),
        message=result.message,
    )


# --------------------------------------------------------------------------- Mitsuba


def mitsuba_setup(mi, scene, args):
    """`(mi_scene, prb integrator, parameter key of the red wall's reflectance)`."""
    mi_scene = _mitsuba.to_mitsuba(
        scene, max_depth=args.max_depth, rr_depth=args.max_depth + 1, mi=mi
    )
    integrator = mi.load_dict(
        {"type": "prb", "max_depth": args.max_depth, "rr_depth": args.max_depth + 1}
    )
    key = f"{wall_id(scene)}_{WALL}.bsdf.brdf_0.reflectance.value"
    return mi_scene, integrator, key


def mitsuba_target(mi, scene, args) -> np.ndarray:
    """The target image: Mitsuba (`prb`'s primal pass) with `a*`, `--target-spp` spp."""
    mi_scene, integrator, _ = mitsuba_setup(mi, scene, args)
    seed = TARGET_SEED + args.seed
    return np.array(mi.render(mi_scene, integrator=integrator, spp=args.target_spp, seed=seed))


def mitsuba_fit(mi, scene, target, true_albedo, args) -> dict:
    """The tutorial loop: render, L2 loss, `dr.backward`, Adam step, clip, update.

    With `--parametrization log` Adam updates `u = log a` and the scene reads
    `a = exp(u)` (set before every render, so that the gradient reaches `u`).
    """
    import drjit as dr

    mi_scene, integrator, key = mitsuba_setup(mi, scene, args)
    params = mi.traverse(mi_scene)
    target = mi.TensorXf(target.astype(np.float32))
    log = args.parametrization == "log"
    opt = mi.ad.Adam(lr=args.lr)
    u0 = np.log(START) if log else np.asarray(START)
    opt["u"] = mi.Color3f(*(float(x) for x in u0))
    schedule = learning_rate(args)

    def set_albedo():
        params[key] = dr.exp(opt["u"]) if log else opt["u"]
        params.update()

    set_albedo()
    albedos, times = [np.array(START)], [0.0]
    start = time.perf_counter()
    for t in range(args.steps):
        opt.set_learning_rate(schedule(t))
        seed = args.seed * STEP_SEEDS + t
        image = mi.render(mi_scene, params, integrator=integrator, spp=args.spp, seed=seed)
        loss = dr.mean(dr.square(image - target), axis=None)
        dr.backward(loss)
        opt.step()
        if args.clip and not log:
            opt["u"] = dr.clip(opt["u"], 0.0, 1.0)
        set_albedo()
        albedos.append(np.array(params[key], np.float64).reshape(3))  # waits for the step
        times.append(time.perf_counter() - start)
    first = times[1]
    steady = float(np.median(np.diff(times[1:])))
    return dict(
        renderer="Mitsuba prb",
        albedos=np.array(albedos),
        errors=[parameter_error(a, true_albedo) for a in albedos],
        times=times,
        compile_s=first - steady,  # the first step's extra time (Dr.Jit kernel compilation)
        step_s=steady,
        message=f"{args.steps} Adam steps",
    )


# --------------------------------------------------------------------------- report


def summary(run) -> dict:
    k = steps_to_tolerance(run["errors"])
    first = first_below_tolerance(run["errors"])
    return dict(
        renderer=run["renderer"],
        first_1pct=first,
        seconds_first_1pct=run["times"][first] if first is not None else None,
        steps_to_1pct=k,
        seconds_to_1pct=run["times"][k] if k is not None else None,
        step_s=run["step_s"],
        compile_s=run["compile_s"],
        final_error=run["errors"][-1],
        final_albedo=run["albedos"][-1],
    )


def print_table(rows) -> None:
    print(
        "\n| renderer | first step < 1 % | s to it | stays < 1 % from step | s to it | "
        "s per step | compile s | final error | final albedo |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|")

    def fmt(step, seconds):
        if step is None:
            return "not reached | —"
        return f"{step} | {seconds:.1f}"

    for r in rows:
        a = ", ".join(f"{x:.4f}" for x in r["final_albedo"])
        print(
            f"| {r['renderer']} | {fmt(r['first_1pct'], r['seconds_first_1pct'])} | "
            f"{fmt(r['steps_to_1pct'], r['seconds_to_1pct'])} | {r['step_s']:.3f} | "
            f"{r['compile_s']:.1f} | {100 * r['final_error']:.2f} % | ({a}) |"
        )


def print_median(rows) -> None:
    """Mitsuba's fits over seeds: how many reached 1 %, median steps and seconds."""
    first = [r["first_1pct"] for r in rows if r["first_1pct"] is not None]
    seconds = [r["seconds_first_1pct"] for r in rows if r["first_1pct"] is not None]
    final = [r["final_error"] for r in rows]
    print(
        f"\nMitsuba over {len(rows)} seeds: {len(first)} reached < 1 % (first step: median "
        f"{np.median(first) if first else float('nan'):.0f}, range {min(first, default=0)}-"
        f"{max(first, default=0)}; median {np.median(seconds) if seconds else float('nan'):.1f} "
        f"s); median final error {100 * np.median(final):.2f} %"
    )


def write_outputs(out: pathlib.Path, runs) -> None:
    with open(out / "inverse.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["renderer", "step", "seconds", "error", "r", "g", "b"])
        for run in runs:
            for k, (t, e, a) in enumerate(
                zip(run["times"], run["errors"], run["albedos"], strict=True)
            ):
                writer.writerow([run["renderer"], k, f"{t:.4f}", f"{e:.6f}", *a])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for run in runs:
        axes[0].semilogy(run["errors"], label=run["renderer"])
        axes[1].semilogy(run["times"], run["errors"], label=run["renderer"])
    for ax, xlabel in zip(axes, ("step", "seconds (compilation excluded)"), strict=True):
        ax.axhline(TOLERANCE, color="k", lw=0.8, ls="--")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("max relative albedo error")
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.suptitle("Recovering the Cornell box's red wall albedo from (0.2, 0.2, 0.2)")
    fig.tight_layout()
    fig.savefig(out / "inverse.png", dpi=100)
    plt.close(fig)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="32 x 32, 10 steps")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=128, help="image width = height")
    parser.add_argument("--spp", type=int, default=4, help="spp of each render of a step")
    parser.add_argument("--target-spp", type=int, default=1024, help="spp of the target")
    parser.add_argument("--max-depth", type=int, default=6, help="path segments (both)")
    parser.add_argument("--steps", type=int, default=150, help="Adam steps")
    parser.add_argument("--lr", type=float, default=0.05, help="Adam's initial step size")
    parser.add_argument("--decay", type=float, default=0.98, help="lr(t) = lr decay^t")
    parser.add_argument(
        "--mitsuba-seeds", type=int, default=5, help="Mitsuba fits (seeds --seed + k)"
    )
    parser.add_argument(
        "--parametrization",
        choices=("log", "linear"),
        default="linear",
        help="Adam on a itself (default, the tutorial's) or on log a",
    )
    parser.add_argument(
        "--clip", action="store_true", help="Mitsuba clips a to [0, 1] (mcrender cannot)"
    )
    parser.add_argument("--no-mitsuba", action="store_true")
    parser.add_argument("--no-mcrender", action="store_true")
    parser.add_argument("--gauss-newton", action="store_true", help="add a fixed-key fit")
    parser.add_argument("--gn-steps", type=int, default=8)
    args = parser.parse_args(argv)
    if args.quick:
        args.size, args.steps, args.target_spp = 32, 10, 64
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    scene = cornell_box((args.size, args.size))
    true_albedo = np.asarray(scene.materials.bsdfs[wall_id(scene)].albedo, np.float64)
    print(
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; Cornell box "
        f"{args.size}x{args.size}, red wall a* = {true_albedo}, start {START}; spp {args.spp} "
        f"per render, max_depth {args.max_depth}, target {args.target_spp} spp; Adam on "
        f"{args.parametrization} a, lr {args.lr} * {args.decay}^t, {args.steps} steps; "
        f"load {os.getloadavg()}",
        flush=True,
    )
    runs = []
    start = time.perf_counter()
    if args.no_mitsuba:
        tracer = PathTracer(strategy="mis", max_depth=args.max_depth, rr=None)
        key = jax.random.key(TARGET_SEED + args.seed)
        target = render(scene, tracer, spp=args.target_spp, key=key).image
        source = "mcrender"
    else:
        mi = _mitsuba.setup()
        target = mitsuba_target(mi, scene, args)
        source = f"Mitsuba {mi.__version__} {_mitsuba.VARIANT}"
    print(f"target ({source}, {args.target_spp} spp): {time.perf_counter() - start:.1f} s")
    if not args.no_mitsuba:
        for k in range(args.mitsuba_seeds):
            run = mitsuba_fit(
                mi,
                scene,
                target,
                true_albedo,
                argparse.Namespace(**{**vars(args), "seed": args.seed + k}),
            )
            run["renderer"] += f" (seed {args.seed + k})"
            runs.append(run)
        print(f"Mitsuba prb: done; load {os.getloadavg()}", flush=True)
    if not args.no_mcrender:
        target = jnp.asarray(target, jnp.float32)
        memory = gradient_step_memory(scene, target, args)
        runs.append(mcrender_fit(scene, target, true_albedo, args))
        runs[-1]["memory"] = memory
        print(f"mcrender adam: done; load {os.getloadavg()}", flush=True)
        if args.gauss_newton:
            runs.append(mcrender_fit(scene, target, true_albedo, args, "fixed_key_gauss_newton"))
            print(f"mcrender fixed_key_gauss_newton: done; load {os.getloadavg()}", flush=True)
    rows = [summary(run) for run in runs]
    print_table(rows)
    mitsuba = [r for r in rows if r["renderer"].startswith("Mitsuba")]
    if mitsuba:
        print_median(mitsuba)
    mc = next((r for r in rows if r["renderer"] == "mcrender adam"), None)
    if mc and mitsuba:
        step_s = float(np.median([r["step_s"] for r in mitsuba]))
        print(f"\nmcrender / Mitsuba: time per step {mc['step_s'] / step_s:.1f}")
        reached = [r["seconds_first_1pct"] for r in mitsuba if r["first_1pct"] is not None]
        if mc["seconds_first_1pct"] is not None and reached:
            print(
                f"time to the first step < 1 %: mcrender / median Mitsuba = "
                f"{mc['seconds_first_1pct'] / float(np.median(reached)):.1f}"
            )
    for run in runs:
        if "memory" in run:
            m = run["memory"]
            print(
                f"mcrender peak memory of one gradient step: replay "
                f"{m['replay']['peak'] / MIB:.1f} MiB, "
                f"autodiff {m['autodiff']['peak'] / MIB:.1f} MiB"
            )
    write_outputs(args.out, runs)
    print(f"wrote {args.out}/inverse.csv, {args.out}/inverse.png; load {os.getloadavg()}")
    return rows


if __name__ == "__main__":
    main()

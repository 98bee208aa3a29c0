r"""Inverse rendering as a user meets it: Mitsuba 3's own Cornell box, its nine reflectances.

    python benchmarks/fit_mitsuba_box.py [--size 64] [--spp 16] [--max-depth 8]
        [--target-spp 4096] [--steps 12] [--rtol 0.0033] [--adam-steps 300]
        [--lr 0.05] [--decay 0.98] [--cache DIR] [--no-mitsuba-fit] [--out results/]

Needs Mitsuba 3 (`benchmarks/_mitsuba.py` says how to install it).

**The problem** (issue 16): Mitsuba's `mi.cornell_box()` at `--size`², rebuilt in mcrender
from Mitsuba's own triangles (`_mitsuba.cornell_box`: one-sided Lambert materials, the
light sharing the white walls' BSDF object, so its reflectance is tied to theirs). Its
nine reflectances, white, red and green RGB (`parameters.names`: `"white.albedo"`,
`"red.albedo"`, `"green.albedo"`), are fitted to Mitsuba's image (`path`, `--max-depth`
segments, no roulette, `--target-spp`), from 0.5 gray.

**mcrender**: `inverse.fit`'s default, the decorrelated Gauss-Newton method: per step two
independent `--spp` renders at `--size`², each with its forward-mode Jacobian
(`PathTracer(max_depth=8)`, MIS), inverse-variance pixel weights
(`pixel_weight="inverse_variance"`), fresh keys every step; `--rtol` asks for a standard
error of at most `rtol |x|` per parameter (0.33 %: three standard errors within 1 %), so
after the Gauss-Newton phase the fit averages further steps in until it is reached.

**Mitsuba**, side by side in the same process: the tutorial's fit ("Gradient-based
optimization"): one wall, `red.reflectance.value`, from 0.5 gray, `prb` (path replay,
MIS, the same depth, no roulette), `mi.render(scene, params, spp=--spp, seed=t)` (its
primal and adjoint passes use independent seeds), `dr.mean(dr.square(image - target))`,
`dr.backward`, `mi.ad.Adam(lr)`, clipped to [0, 1] after every step, `--adam-steps`
steps; the learning rate `lr · decay^t` (the tutorial's constant 0.05 leaves the dark
channels wandering by several percent; `benchmarks/inverse.py`).

**Reported**, per fit: the parameter error `e = max |x / x* - 1|` over every fitted
channel (Mitsuba: the red wall's three; mcrender: all nine), the first iterate with
`e < 1 %` and the first from which `e < 1 %` holds for every later iterate (a *stable*
1 %), with the wall time at which each iterate was available (compilation included:
mcrender's tracing and XLA compile, Mitsuba's first-step kernel compilation; both
counted from the start of the fit), the fit's total time, steps, and compile seconds.
`--cache DIR` turns on JAX's persistent compilation cache
(`mcrender.use_compilation_cache`): run twice for the cold and the warm numbers. Dr.Jit
keeps its compiled kernels in `$HOME/.drjit` across runs, so Mitsuba is warm unless it
too starts empty: for both cold, `HOME=$(mktemp -d)` and a new `--cache` directory.

Writes `fit_mitsuba_box.csv` (every iterate of every fit) and `fit_mitsuba_box.png`
(error vs step and vs seconds) under `--out`.
"""

import argparse
import csv
import datetime
import os
import pathlib
import sys
import time

import jax
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _mitsuba  # noqa: E402

import mcrender  # noqa: E402
from mcrender import inverse, parameters  # noqa: E402
from mcrender.integrators import PathTracer  # noqa: E402

MATERIALS = ("white", "red", "green")
"""Mitsuba's BSDF ids, the materials fitted (`"<id>.albedo"`)."""

START = 0.5
"""The start: every reflectance 0.5."""

TOLERANCE = 0.01
"""Within 1 %: `max |x / x* - 1| < 0.01`."""


def relative_error(values: dict, truth: dict) -> float:
    """`max |x / x* - 1|` over every channel of the fitted materials."""
    return max(float(np.max(np.abs(np.asarray(values[k]) / truth[k] - 1.0))) for k in values)


def first_below(errors) -> int | None:
    below = np.flatnonzero(np.asarray(errors) < TOLERANCE)
    return int(below[0]) if below.size else None


def stable_below(errors) -> int | None:
    """The first iterate from which every later one is below `TOLERANCE`."""
    k = None
    for j, e in enumerate(errors):
        k = (j if k is None else k) if e < TOLERANCE else None
    return k


# --------------------------------------------------------------------------- mcrender


def mcrender_fit(scene, target, truth, args) -> dict:
    """`inverse.fit` (decorrelated Gauss-Newton) of the nine reflectances from 0.5 gray."""
    tracer = PathTracer(strategy="mis", max_depth=args.max_depth)
    names = [f"{m}.albedo" for m in MATERIALS]

    def image_fn(p, key):
        return mcrender.render(parameters.set(scene, p), tracer, spp=args.spp, key=key)

    stamps = []  # when the iterate each callback reports became available

    def callback(step, params, loss):
        stamps.append(time.perf_counter())
        print(
            f"  mcrender step {step}: {stamps[-1] - start:5.1f} s, loss {loss:.3e}, error "
            f"{100 * relative_error(rename(params), truth):.2f} %",
            flush=True,
        )

    def rename(p):
        return {n.split(".")[0]: p[n] for n in names}

    start = time.perf_counter()
    result = inverse.fit(
        image_fn,
        {n: np.full(3, START, np.float32) for n in names},
        target,
        key=jax.random.key(args.seed),
        constraints=inverse.unit_interval,
        pixel_weight="inverse_variance",
        max_steps=args.steps,
        rtol=args.rtol,
        callback=callback,
    )
    history = [{n: result.history[n][k] for n in names} for k in range(result.num_steps + 1)]
    errors = [relative_error(rename(p), truth) for p in history]
    # Iterate k + 1 was known when step k's linearization was solved, just after callback k.
    times = [0.0] + [s - start for s in stamps]
    times = times[: len(errors)]
    return dict(
        fit="mcrender gauss_newton (9 reflectances)",
        errors=errors,
        times=times,
        values=[np.concatenate([np.asarray(p[n]) for n in names]) for p in history],
        seconds=result.seconds,
        compile_s=result.compile_seconds,
        steps=result.num_steps,
        message=result.message,
        stderr={n: np.asarray(result.stderr[n]) for n in names} if result.stderr else None,
        final={n: np.asarray(result.params[n]) for n in names},
    )


# --------------------------------------------------------------------------- Mitsuba


def mitsuba_fit(mi, mi_scene, target, truth, args) -> dict:
    """The tutorial's loop on the red wall: render, L2 loss, `dr.backward`, Adam, clip."""
    import drjit as dr

    integrator = mi.load_dict(
        {"type": "prb", "max_depth": args.max_depth, "rr_depth": args.max_depth + 1}
    )
    params = mi.traverse(mi_scene)
    key = "red.reflectance.value"
    target = mi.TensorXf(np.asarray(target, np.float32))
    opt = mi.ad.Adam(lr=args.lr)
    opt[key] = mi.Color3f(START, START, START)
    params.update(opt)
    values, times = [np.full(3, START)], [0.0]
    start = time.perf_counter()
    for t in range(args.adam_steps):
        opt.set_learning_rate(args.lr * args.decay**t)
        image = mi.render(mi_scene, params, integrator=integrator, spp=args.spp, seed=t)
        loss = dr.mean(dr.square(image - target), axis=None)
        dr.backward(loss)
        opt.step()
        opt[key] = dr.clip(opt[key], 0.0, 1.0)
        params.update(opt)
        values.append(np.array(params[key], np.float64).reshape(3))  # waits for the step
        times.append(time.perf_counter() - start)
    errors = [relative_error({"red": v}, truth) for v in values]
    steady = float(np.median(np.diff(times[1:])))
    return dict(
        fit=f"Mitsuba prb + Adam (red wall), lr {args.lr} x {args.decay}^t",
        errors=errors,
        times=times,
        values=values,
        seconds=times[-1],
        compile_s=times[1] - steady,  # the first step's extra time: Dr.Jit's kernels
        steps=args.adam_steps,
        message=f"{args.adam_steps} Adam steps",
    )


# --------------------------------------------------------------------------- report


def summary_row(run) -> dict:
    first, stable = first_below(run["errors"]), stable_below(run["errors"])
    return dict(
        fit=run["fit"],
        first=first,
        first_s=None if first is None else run["times"][first],
        stable=stable,
        stable_s=None if stable is None else run["times"][stable],
        steps=run["steps"],
        seconds=run["seconds"],
        compile_s=run["compile_s"],
        final_error=run["errors"][-1],
    )


def print_table(rows) -> None:
    def at(step, seconds):
        return "not reached | —" if step is None else f"{step} | {seconds:.1f}"

    print(
        "\n| fit | first iterate < 1 % | s | stable < 1 % from | s | steps | total s | "
        "compile s | final error |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['fit']} | {at(r['first'], r['first_s'])} | {at(r['stable'], r['stable_s'])} "
            f"| {r['steps']} | {r['seconds']:.1f} | {r['compile_s']:.1f} | "
            f"{100 * r['final_error']:.2f} % |"
        )


def write_outputs(out: pathlib.Path, runs) -> None:
    with open(out / "fit_mitsuba_box.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["fit", "iterate", "seconds", "error", "values"])
        for run in runs:
            for k, (t, e, v) in enumerate(
                zip(run["times"], run["errors"], run["values"], strict=True)
            ):
                writer.writerow([run["fit"], k, f"{t:.3f}", f"{e:.6f}", " ".join(map(str, v))])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for run in runs:
        axes[0].semilogy(run["errors"], ".-", label=run["fit"])
        axes[1].semilogy(run["times"], run["errors"], ".-", label=run["fit"])
    for ax, xlabel in zip(axes, ("iterate", "seconds (compilation included)"), strict=True):
        ax.axhline(TOLERANCE, color="k", lw=0.8, ls="--")
        ax.set(xlabel=xlabel, ylabel="max relative reflectance error")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Mitsuba 3's Cornell box: reflectances fitted to Mitsuba's image from 0.5 gray")
    fig.tight_layout()
    fig.savefig(out / "fit_mitsuba_box.png", dpi=100)
    plt.close(fig)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--size", type=int, default=64, help="image width = height")
    parser.add_argument("--spp", type=int, default=16, help="spp of each render of a step")
    parser.add_argument("--target-spp", type=int, default=4096)
    parser.add_argument("--max-depth", type=int, default=8, help="path segments (all renders)")
    parser.add_argument("--steps", type=int, default=12, help="mcrender's most steps")
    parser.add_argument("--rtol", type=float, default=1 / 300, help="mcrender's standard error")
    parser.add_argument("--adam-steps", type=int, default=300, help="Mitsuba's Adam steps")
    parser.add_argument("--lr", type=float, default=0.05, help="Mitsuba's Adam step size")
    parser.add_argument("--decay", type=float, default=0.98, help="lr(t) = lr decay^t")
    parser.add_argument("--cache", default=None, help="JAX's persistent compilation cache")
    parser.add_argument("--no-mitsuba-fit", action="store_true", help="mcrender's fit only")
    parser.add_argument(
        "--cpu-devices",
        type=int,
        default=1,
        help="JAX CPU devices for mcrender (default 1: its forward-mode program already keeps "
        "both cores busy, and 2 devices fitted no faster; `benchmarks/RESULTS.md`)",
    )
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    devices = mcrender.use_cpu_cores(args.cpu_devices)  # before JAX's first operation
    if args.cache:
        mcrender.use_compilation_cache(args.cache)
    mi = _mitsuba.setup()
    scene, mi_scene, truth = _mitsuba.cornell_box(
        (args.size, args.size), max_depth=args.max_depth, mi=mi
    )
    print(
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC; Mitsuba {mi.__version__} "
        f"{_mitsuba.VARIANT}; {args.size}x{args.size}, {args.spp} spp per render, depth "
        f"{args.max_depth}; mcrender on {devices} CPU device(s); parameters "
        f"{parameters.names(scene)}; load {os.getloadavg()}",
        flush=True,
    )
    start = time.perf_counter()
    target = np.array(mi.render(mi_scene, spp=args.target_spp, seed=1_000_000 + args.seed))
    print(f"target: Mitsuba, {args.target_spp} spp, {time.perf_counter() - start:.1f} s")
    runs = []
    if not args.no_mitsuba_fit:
        runs.append(mitsuba_fit(mi, mi_scene, target, truth, args))
        print(f"Mitsuba fit done; load {os.getloadavg()}", flush=True)
    runs.append(mcrender_fit(scene, target, truth, args))
    print(f"mcrender fit: {runs[-1]['message']}; load {os.getloadavg()}", flush=True)
    rows = [summary_row(run) for run in runs]
    print_table(rows)
    mc = runs[-1]
    for name, value in mc["final"].items():
        m = name.split(".")[0]
        print(
            f"  {name:13s} {np.round(value, 4)} vs {np.round(truth[m], 4)}: relative error "
            f"{np.round(value / truth[m] - 1, 4)}, standard error "
            f"{np.round(mc['stderr'][name] / truth[m], 4)}"
        )
    write_outputs(args.out, runs)
    print(f"wrote {args.out}/fit_mitsuba_box.csv, .png; load {os.getloadavg()}")
    return rows


if __name__ == "__main__":
    main()

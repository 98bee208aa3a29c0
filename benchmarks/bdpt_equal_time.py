r"""Equal-time RMSE per region on the caustic scene: mcrender's path, light and bidirectional
tracers and SPPM vs LuxCoreRender's `BIDIRCPU` (and `PATHCPU`), against one reference.

    python benchmarks/bdpt_equal_time.py [--quick] [--out results/] [--seed 0]
        [--width 64] [--height 48] [--subdivisions 8] [--depth 8] [--lux-depth 32]
        [--seconds 20] [--reference-seconds 300] [--check-seconds 80] [--renders 8]
        [--no-pathcpu] [--cpu-devices N]

The full run, `python benchmarks/bdpt_equal_time.py --out results/`, takes about 9-10
minutes on 2 cores: its time budgets add up to 8 min (reference 300 s, LuxCore check
80 s, 5 x 20 s), plus four compiles (~40 s quiet, ~90 s on 2 loaded cores), the
truncation check's renders (~10 s), each timed mcrender run's last chunk (about half a
second) and LuxCore's preprocessing; it
prints its progress with the elapsed time. `--quick` (16x12, 2 s per method, ~2.5 min,
mostly compiling) only checks that the script runs end to end: its numbers mean nothing.
Needs LuxCoreRender's Python module (`.venv/bin/pip install pyluxcore`, tested 2.11.2),
a benchmark dependency only; the scene is translated by `benchmarks/_luxcore.py` (its
docstring gives the mapping and the pyluxcore pitfalls this script avoids: jax first,
nothing drawn with matplotlib in this process (pyplot is imported, by
`experiments/light_tracing.py`, but draws nothing), leave with `_luxcore.exit`).

**The scene**: `scenes.caustic((W, H), subdivisions=S)`, a glass sphere on a white floor
before a white wall under a small light, open to a black void. **Regions** (by the first
hit of each pixel center's camera ray, `experiments/light_tracing.py`'s `first_hit_delta`
and `caustic_region`): the caustic (floor pixels brighter than twice the floor's median
in the reference), the diffuse rest (floor and wall), the glass sphere seen directly. The
scene is grey (white surfaces, a white light, clear glass), so R, G and B agree.

**Methods**, each on every core: mcrender `PathTracer`, `LightTracer` and
`BidirectionalPathTracer` (power heuristic) at `max_depth = --depth`, and stochastic
progressive photon mapping (`StochasticPPM`, 20,000 light paths a pass, `α = 2/3`, the
same depth: biased and consistent), one JAX CPU device per core (`use_cpu_cores`);
LuxCore `BIDIRCPU` and `PATHCPU` with as many native threads as mcrender has devices
(2 here), no clamping, no denoiser, one-pixel box filter (`_luxcore`'s `NONE`), SOBOL
sampler, adaptive sampling off.

**Depth and roulette: the like-for-like choice.** Roulette is **off in all five**
(mcrender `rr=None`, LuxCore `path.russianroulette.depth` beyond reach). mcrender's
`max_depth = D` bounds the segments of the whole path, LuxCore's `path.maxdepth` /
`light.maxdepth` each subpath (`validate_luxcore.py`), so no finite setting makes the
two truncations equal. Instead both are made negligible: LuxCore runs at `path.maxdepth =
light.maxdepth = --lux-depth` (32: its subpaths end long before, in this open scene, so
the bound costs it nothing and its image is the unbounded one to within float noise),
and mcrender at `D = 8` (default), whose truncation is *measured* rather than assumed:
the script renders `PathTracer` at `D` and at `2D` with the same key (the same random
numbers per bounce, so the same paths up to `D` segments), and the difference of the two
images is the energy of the paths of `D + 1 … 2D` segments, printed per region and set
against LuxCore `BIDIRCPU`'s equal-time RMSE, which it must stay well below (it is a
bias against LuxCore: the reference is mcrender's depth-`D` image). In the dry run
(16x12) it was 0.16 ± 0.02% of the diffuse rest (floor-wall interreflection), 0.05% of
the caustic, 3 ± 2% of the glass seen directly (paths through the glass spend two
segments per crossing). (mcrender pays for `D`: both of its subpaths are scans of
fixed length and its `(D + 1)(D + 2)/2 − 1` strategies each cost a connection for every
sample, so a larger `D` than the image needs would only slow it down.)

**Reference**: `--renders` (`K`) independent mcrender BDPT renders of
`--reference-seconds / K` each, averaged; its per-pixel variance is the spread of the `K`
images over `K` (`ddof = 1`), and its RMS noise per region is printed. **Agreement check
first**: `K` independent LuxCore `BIDIRCPU` renders of `--check-seconds / K` each against
the `K` reference renders, region by region (and on an 8 x 8 grid of pixel blocks) with
`validate_luxcore.compare` (`z = Δ / sqrt(se1² + se2²)`, the standard errors from the
spread of the `K` region means, since light-subpath splats correlate pixels), so a
reader sees whether the reference and LuxCore estimate the same image. (With `K = 8` a
z-score has a Student-t tail of 7 degrees of freedom, so one grid block of 64 beyond 4
is not alarming; a named region beyond 4 is. The diffuse rest may show mcrender's
truncation, above.)

**Equal time**: each method renders for `--seconds` (`T`). mcrender: progressive chunks
(`render_progressive`, every snapshot unbiased) until its render time
(`RenderResult.seconds`: compilation excluded; every integrator is compiled by a warm-up
render first, its compile time reported) reaches `T`, so it overshoots by at most one
chunk; LuxCore: `T` of wall time after `Start()`, its own render time
(`stats.renderengine.time`, scene preprocessing excluded) reported. Per region,

    RMSE = sqrt( mean_{pixels, RGB} (x − ref)² − mean_{pixels, RGB} Var[ref] )

(the reference's own noise subtracted in quadrature, as `experiments/bdpt.py` does), in
linear RGB. The light tracer cannot reach the camera through the glass (it draws the
sphere seen directly black), so its RMSE there is its bias. Each RMSE is one render's, so
it is itself uncertain (not measured here; most on the small caustic region). The CSV's
`rmse_at_T` rescales it by `sqrt(seconds / T)` for the small differences in run time
(valid where the error is noise, not where it is bias).

Prints the agreement check and the markdown table (method, region, spp, seconds, RMSE,
RMSE ÷ LuxCore `BIDIRCPU`'s); writes under `--out`: `bdpt_equal_time.csv` (one row per
method and region), `bdpt_equal_time_agreement.csv` (one row per region and channel),
`bdpt_equal_time_truncation.csv` and `bdpt_equal_time.npz` (the reference, its variance,
every method's image, the masks).
"""

import argparse
import datetime
import os
import pathlib
import sys
import time

import jax
import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(1, str(HERE.parent / "experiments"))
import _luxcore  # noqa: E402
from _common import write_csv  # noqa: E402
from light_tracing import caustic_region, first_hit_delta  # noqa: E402
from validate_luxcore import compare  # noqa: E402
from validate_mitsuba import grid_masks, print_table  # noqa: E402

from mcrender import scenes  # noqa: E402
from mcrender.integrators import (  # noqa: E402
    LightTracer,
    PathTracer,
    StochasticPPM,
    render_progressive_photons,
)
from mcrender.integrators.bdpt import BidirectionalPathTracer  # noqa: E402
from mcrender.render import render, render_progressive, use_cpu_cores  # noqa: E402

BASELINE = "LuxCore BIDIRCPU"
"""The method every RMSE is divided by."""

CHUNK_SAMPLES = {"mcrender BDPT": 1 << 14, "mcrender path": 1 << 16, "mcrender light": 1 << 15}
"""Camera samples (light tracer: light paths) per compiled chunk: about half a second
each on 2 loaded cores, so a timed run overshoots `T` by little and the per-chunk host
work (accumulating values and splats) stays small."""

SPPM_PHOTONS = 20_000
"""Light paths per SPPM pass (`experiments/photon_mapping.py`'s full setting)."""

OPEN_ENDED_SPP = 1 << 20
"""The spp a timed mcrender run is started with and never reaches (a square: the
jitter strata are 1024², and every progressive snapshot is unbiased, `Strata`)."""


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="16x12, 2 s each: a dry run")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0, help="mcrender key and LuxCore seed base")
    parser.add_argument("--width", type=int, default=64)
    parser.add_argument("--height", type=int, default=48)
    parser.add_argument("--subdivisions", type=int, default=8, help="the glass sphere's")
    parser.add_argument("--depth", type=int, default=8, help="mcrender max_depth D")
    parser.add_argument("--lux-depth", type=int, default=32, help="LuxCore's subpath depths")
    parser.add_argument("--seconds", type=float, default=20.0, help="T per method")
    parser.add_argument("--reference-seconds", type=float, default=300.0, help="in all")
    parser.add_argument("--check-seconds", type=float, default=80.0, help="LuxCore, in all")
    parser.add_argument("--renders", type=int, default=8, help="K renders (reference, check)")
    parser.add_argument("--no-pathcpu", action="store_true", help="leave out LuxCore PATHCPU")
    parser.add_argument("--cpu-devices", type=int, default=None, help="JAX CPU devices")
    args = parser.parse_args(argv)
    if args.quick:
        args.width, args.height, args.subdivisions = 16, 12, 4
        args.seconds, args.reference_seconds, args.check_seconds, args.renders = 2.0, 8.0, 4.0, 4
    if args.renders < 2:
        parser.error("--renders must be at least 2 (the errors are the renders' spread)")
    args.out.mkdir(parents=True, exist_ok=True)
    return args


class Clock:
    """Progress lines with the time since the start and the load average."""

    def __init__(self):
        self.start = time.perf_counter()

    def __call__(self, message: str) -> None:
        load = os.getloadavg()[0]
        print(
            f"[{time.perf_counter() - self.start:6.1f} s, load {load:4.2f}] {message}", flush=True
        )


def chunk_spp(name: str, pixels: int) -> int:
    """Samples per pixel of one compiled chunk of method `name` (`CHUNK_SAMPLES`)."""
    return max(1, CHUNK_SAMPLES[name] // pixels)


def timed_render(scene, integrator, seconds: float, key, chunk: int):
    """mcrender's image after `seconds` of render time (chunks of `chunk` spp; the last
    chunk overshoots): a progressive snapshot, unbiased at any spp (`Strata`)."""
    for result in render_progressive(
        scene, integrator, spp=OPEN_ENDED_SPP, key=key, chunk_spp=chunk
    ):
        if result.seconds >= seconds:
            break
    return result


class _TimeUp(Exception):
    """Raised by `sppm_timed`'s callback to end the passes once the time is up."""


def sppm_timed(scene, sppm: StochasticPPM, seconds: float, key):
    """SPPM's image after the first pass that ends past `seconds` of render time (the
    passes' own time, compilation excluded): the callback's snapshot of an open-ended run."""
    last = {}

    def stop_when_time_is_up(result):
        last["result"] = result
        if result.seconds >= seconds:
            raise _TimeUp

    try:
        render_progressive_photons(
            scene, sppm, passes=OPEN_ENDED_SPP, key=key, callback=stop_when_time_is_up
        )
    except _TimeUp:
        pass
    return last["result"]


def luxcore_timed(lux_scene, engine: str, seconds: float, seed: int, args, lux):
    """LuxCore's image after `seconds` of wall time (`_luxcore.render`), roulette off."""
    return _luxcore.render(
        lux_scene,
        engine,
        seconds=seconds,
        seed=seed,
        eye_depth=args.lux_depth,
        light_depth=args.lux_depth,
        rr_depth=None,
        threads=args.threads,
        lux=lux,
    )


def regions(scene, reference: np.ndarray) -> dict[str, np.ndarray]:
    """The caustic, the diffuse rest and the glass seen directly (module docstring)."""
    glass = first_hit_delta(scene)
    caustic = caustic_region(scene, reference) & ~glass
    masks = {"caustic": caustic, "diffuse rest": ~(caustic | glass), "glass (direct)": glass}
    return {name: mask for name, mask in masks.items() if mask.any()}


def region_rmse(image, reference, reference_var, mask) -> dict:
    """RMSE over the region's pixels and channels, the reference's noise subtracted."""
    raw = float(np.mean((image - reference)[mask] ** 2))
    noise = float(np.mean(reference_var[mask]))
    return dict(
        rmse=float(np.sqrt(max(raw - noise, 0.0))),
        rmse_raw=float(np.sqrt(raw)),
        reference_noise=float(np.sqrt(noise)),
    )


def truncation(scene, masks, depth: int, spp: int, key, chunk: int, reference, clock):
    """The energy of paths of `depth + 1 … 2 depth` segments, per region: `PathTracer` at
    `2 depth` minus at `depth`, with the same key (the same paths up to `depth`)."""
    short = render(scene, PathTracer(max_depth=depth, rr=None), spp=spp, key=key, chunk_spp=chunk)
    long = render(
        scene, PathTracer(max_depth=2 * depth, rr=None), spp=spp, key=key, chunk_spp=chunk
    )
    clock(
        f"truncation check: PathTracer max_depth {depth} and {2 * depth}, same key, {spp} spp "
        f"(+{long.compile_seconds:.1f} s compile of depth {2 * depth})"
    )
    diff = long.image.astype(np.float64) - short.image.astype(np.float64)
    rows = []
    for name, mask in masks.items():
        d = diff[mask].mean(axis=-1)
        mean, se = float(d.mean()), float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else 0.0
        ref = float(reference[mask].mean())
        rows.append(
            dict(
                region=name,
                pixels=int(mask.sum()),
                spp=spp,
                tail_mean=mean,
                tail_mean_se=se,
                tail_relative=mean / ref if ref > 0 else float("nan"),
                tail_rms=float(np.sqrt(np.mean(diff[mask] ** 2))),
                reference_mean=ref,
            )
        )
        print(
            f"    {name:14s} paths of {depth + 1}-{2 * depth} segments: region mean "
            f"{mean:.3g} ± {se:.2g} ({100 * rows[-1]['tail_relative']:+.3f}% of the image), "
            f"per-pixel RMS {rows[-1]['tail_rms']:.3g} (an upper bound: it holds the noise "
            "of those paths too)",
            flush=True,
        )
    return rows


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    devices = use_cpu_cores(args.cpu_devices)  # before JAX's first operation
    args.threads = devices
    lux = _luxcore.setup()
    clock = Clock()
    width, height, depth, k = args.width, args.height, args.depth, args.renders
    pixels = width * height
    scene = scenes.caustic((width, height), subdivisions=args.subdivisions)
    lux_scene = _luxcore.to_luxcore(scene, lux)
    engines = ["BIDIRCPU"] + ([] if args.no_pathcpu else ["PATHCPU"])
    budget = args.reference_seconds + args.check_seconds + args.seconds * (4 + len(engines))
    print(
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, load average "
        f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; {scene.source} {width}x{height}, "
        f"{scene.num_triangles} triangles; mcrender jax {jax.__version__} on {devices} CPU "
        f"devices, max_depth {depth}, no roulette; LuxCore {lux.Version()} "
        f"{'/'.join(engines)}, {args.threads} threads, path.maxdepth = light.maxdepth = "
        f"{args.lux_depth}, no roulette; T = {args.seconds:g} s per method; budgets "
        f"{budget:.0f} s in all, plus compiles",
        flush=True,
    )
    key = jax.random.key(args.seed)
    methods = {
        "mcrender BDPT": BidirectionalPathTracer(max_depth=depth, rr=None, heuristic="power"),
        "mcrender path": PathTracer(max_depth=depth, rr=None),
        "mcrender light": LightTracer(max_depth=depth, rr=None),
    }
    chunks = {name: chunk_spp(name, pixels) for name in methods}
    compile_s = {}
    sppm = StochasticPPM(photons_per_pass=SPPM_PHOTONS, max_depth=depth, rr=None)
    warm = render_progressive_photons(scene, sppm, passes=2, key=jax.random.fold_in(key, 9))
    compile_s["mcrender SPPM"] = warm.compile_seconds
    clock(f"mcrender SPPM: compiled ({warm.compile_seconds:.1f} s), {SPPM_PHOTONS} paths a pass")
    for m, (name, integrator) in enumerate(methods.items()):
        warm = render(
            scene, integrator, spp=chunks[name], key=jax.random.fold_in(key, 1 + m),
            chunk_spp=chunks[name],
        )  # fmt: skip
        compile_s[name] = warm.compile_seconds
        clock(
            f"{name}: compiled ({warm.compile_seconds:.1f} s), chunk {chunks[name]} spp, "
            f"{pixels * chunks[name] / max(warm.seconds, 1e-9):,.0f} samples/s in the warm-up"
        )

    # The reference: K independent BDPT renders.
    bdpt, per = methods["mcrender BDPT"], args.reference_seconds / k
    ref_renders = []
    for r in range(k):
        ref_renders.append(
            timed_render(
                scene, bdpt, per, jax.random.fold_in(key, 100 + r), chunks["mcrender BDPT"]
            )
        )
        clock(f"reference render {r + 1}/{k}: {ref_renders[-1].spp} spp")
    ref_images = np.stack([x.image.astype(np.float64) for x in ref_renders])
    reference = ref_images.mean(axis=0)
    reference_var = ref_images.var(axis=0, ddof=1) / k
    ref_spp = sum(x.spp for x in ref_renders)
    ref_seconds = sum(x.seconds for x in ref_renders)
    masks = regions(scene, reference)
    clock(
        f"reference: mcrender BDPT, {k} renders, {ref_spp} spp, {ref_seconds:.1f} s; regions "
        + ", ".join(f"{name} {int(mask.sum())} px" for name, mask in masks.items())
    )

    trunc_chunk = chunks["mcrender path"]
    trunc_rows = truncation(
        scene, masks, depth, 8 * trunc_chunk, jax.random.fold_in(key, 7), trunc_chunk,
        reference, clock,
    )  # fmt: skip

    # Agreement: K LuxCore BIDIRCPU renders vs the K reference renders.
    lx_renders = []
    for r in range(k):
        seed = 1000 * (args.seed + 1) + r
        lx_renders.append(
            luxcore_timed(lux_scene, "BIDIRCPU", args.check_seconds / k, seed, args, lux)
        )
        clock(f"LuxCore BIDIRCPU check render {r + 1}/{k}: {lx_renders[-1].spp:.1f} spp")
    lx_images = np.stack([x.image for x in lx_renders])
    label = (
        f"caustic: reference (BDPT max_depth={depth}, {ref_spp} spp) vs BIDIRCPU "
        f"path.maxdepth=light.maxdepth={args.lux_depth} ({sum(x.spp for x in lx_renders):.0f} spp)"
    )
    agreement = compare(label, {**masks, **grid_masks(width, height)}, ref_images, lx_images)
    print_table(agreement, label, peer="luxcore")
    for name in masks:
        mine = [r for r in agreement if r["region"] == name]
        rel = [(r["luxcore"] - r["mcrender"]) / r["mcrender"] for r in mine if r["mcrender"] > 0]
        se = [
            np.hypot(r["luxcore_se"], r["mcrender_se"]) / r["mcrender"]
            for r in mine
            if r["mcrender"] > 0
        ]
        print(
            f"    {name:14s} LuxCore − reference: {100 * np.mean(rel):+.2f}% ± "
            f"{100 * np.mean(se):.2f}% (mean over RGB), max |z| "
            f"{max(abs(r['z']) for r in mine):.2f}",
            flush=True,
        )

    # Equal time, interleaving LuxCore's and mcrender's runs.
    order = ["LuxCore BIDIRCPU", "mcrender BDPT", "mcrender path"]
    order += ["LuxCore PATHCPU"] if "PATHCPU" in engines else []
    order += ["mcrender light", "mcrender SPPM"]
    images, rows = {}, []
    for m, name in enumerate(order):
        if name.startswith("LuxCore"):
            engine = name.split()[1]
            result = luxcore_timed(
                lux_scene, engine, args.seconds, 1000 * (args.seed + 1) + 500 + m, args, lux
            )
            image, spp, seconds, compiled = result.image, result.spp, result.seconds, 0.0
        elif name == "mcrender SPPM":
            result = sppm_timed(scene, sppm, args.seconds, jax.random.fold_in(key, 10 + m))
            image, spp, seconds = result.image.astype(np.float64), float(result.spp), result.seconds
            compiled = compile_s[name]
        else:
            result = timed_render(
                scene, methods[name], args.seconds, jax.random.fold_in(key, 10 + m), chunks[name]
            )
            image, spp, seconds = result.image.astype(np.float64), float(result.spp), result.seconds
            compiled = compile_s[name]
        images[name] = image
        clock(f"equal time: {name}, {spp:.1f} spp in {seconds:.2f} s")
        for region, mask in masks.items():
            err = region_rmse(image, reference, reference_var, mask)
            rows.append(
                dict(
                    method=name,
                    region=region,
                    pixels=int(mask.sum()),
                    spp=round(spp, 1),
                    seconds=round(seconds, 2),
                    samples_per_s=round(pixels * spp / max(seconds, 1e-9)),
                    compile_s=round(compiled, 1),
                    rmse=err["rmse"],
                    rmse_raw=err["rmse_raw"],
                    reference_noise=err["reference_noise"],
                    rmse_relative=err["rmse"] / max(float(reference[mask].mean()), 1e-30),
                    rmse_at_T=err["rmse"] * np.sqrt(seconds / args.seconds),
                )
            )
    base = {r["region"]: r["rmse"] for r in rows if r["method"] == BASELINE}
    for r in rows:
        b = base[r["region"]]
        r["rmse_over_bidircpu"] = r["rmse"] / b if b > 0 else float("nan")

    print(
        f"\nEqual time, T = {args.seconds:g} s per method, {scene.source} {width}x{height}; "
        f"reference mcrender BDPT {ref_spp} spp ({ref_seconds:.0f} s); RMSE in linear RGB, "
        "the reference's noise subtracted in quadrature (raw: before the subtraction; "
        "'< ref. noise': the raw RMSE does not exceed the reference's own noise)\n"
    )
    print("| method | region | spp | seconds | RMSE | raw RMSE | RMSE ÷ BIDIRCPU's |")
    print("|---|---|---|---|---|---|---|")
    for region in masks:
        for r in (r for r in rows if r["region"] == region):
            rmse = f"{r['rmse']:.4g}" if r["rmse"] > 0 else "< ref. noise"
            ratio = r["rmse_over_bidircpu"]
            ratio = f"{ratio:.2f}" if np.isfinite(ratio) else "–"
            print(
                f"| {r['method']} | {region} ({r['pixels']} px) | {r['spp']:g} | "
                f"{r['seconds']:.1f} | {rmse} | {r['rmse_raw']:.4g} | {ratio} |"
            )
    noise = {r["region"]: r["reference_noise"] for r in rows if r["method"] == BASELINE}
    print(
        "\nreference noise (RMS per pixel and channel): "
        + ", ".join(f"{region} {value:.3g}" for region, value in noise.items())
    )
    print(
        f"mcrender's truncation at max_depth {depth} (the paths of {depth + 1}-{2 * depth} "
        f"segments, region mean) against {BASELINE}'s RMSE: "
        + ", ".join(
            f"{t['region']} {t['tail_mean']:.2g} = {100 * t['tail_mean'] / base[t['region']]:.0f}%"
            if base[t["region"]] > 0
            else f"{t['region']} {t['tail_mean']:.2g}"
            for t in trunc_rows
        )
        + " (a bias against LuxCore, whose image is the unbounded one; its share of an "
        "MSE is the square of this)"
    )
    print(
        "compile (not in the seconds): " + ", ".join(f"{n} {s:.1f} s" for n, s in compile_s.items())
    )

    write_csv(args.out / "bdpt_equal_time.csv", rows)
    write_csv(args.out / "bdpt_equal_time_agreement.csv", agreement)
    write_csv(args.out / "bdpt_equal_time_truncation.csv", trunc_rows)
    np.savez_compressed(
        args.out / "bdpt_equal_time.npz",
        reference=reference,
        reference_var=reference_var,
        **{f"image_{n.replace(' ', '_')}": v for n, v in images.items()},
        **{f"mask_{n.split()[0]}": v for n, v in masks.items()},
    )
    clock(f"wrote {args.out}/bdpt_equal_time.csv, _agreement.csv, _truncation.csv, .npz")
    return rows


if __name__ == "__main__":
    main()
    _luxcore.exit(0)

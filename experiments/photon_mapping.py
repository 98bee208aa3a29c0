r"""Photon mapping: noise against blur, final gather against the map seen directly, SPPM's rate.

Four studies of the biased, consistent estimators of `mcrender.integrators.photon_mapping`
and `mcrender.integrators.sppm`:

1. **Noise against blur** (the lecture's trade-off). A diffuse plane (albedo `ρ`) under a
   point light of intensity `I` at height `h`: its reflected radiance is
   `L(s) = ρ I h / (π (s² + h²)^{3/2})` at distance `s` from the light's foot, and the
   direct photons (`trace_photons(max_depth=2)`) sample exactly that flux density. At
   points along a line the `k`-NN estimate (`density.knn_estimate`, `k - 1` interior
   neighbours) is computed from `maps` independent photon maps of `N` light paths, for
   every `k` of one `knn` query: its **bias** (mean over the maps minus `L`; the density's
   curvature over the disc, `∝ r_k² ∝ k / N`) and its **standard deviation** across maps
   (`∝ 1 / √(k - 2)` whatever `N`). Small `k` is noisy, large `k` blurs the peak; the
   RMSE's best `k` grows with `N`. (The squared bias is estimated without the noise of
   the mean over maps: `mean² - std²/maps`, clipped at 0.)
2. **Final gather against the global map seen directly** on `scenes.caustic` (full runs
   only: two more compiled camera passes): the same maps rendered by `PhotonMapper`
   (NEE + caustic map + final gather) and with `final_gather=False` (the global map
   looked up at the visible point), beside the reference: the direct lookup is blotchy
   (a pixel's noise is one lookup's, correlated over `r_k`), the final gather smooth.
3. **SPPM's consistency** on `scenes.caustic`: `render_progressive_photons`'s RMSE after
   every pass against a light-traced reference (`LightTracer`, which finds the caustic
   easily) on the pixels that see the floor or the wall first, the caustic included
   (the light tracer cannot see the glass itself: those pixels are left out), and the
   fitted rate `RMSE ∝ n^slope` from pass 2 on. Theory for `α = 2/3`: `-1/3` once the
   radius bias dominates (`R_n² ∝ n^{-1/3}`); faster while the noise of the first passes
   dominates, as in short runs. The reference's own noise is reported and subtracted in
   quadrature.
4. **Error against time** on the same scene, pixels and reference: SPPM after every pass
   beside `PathTracer` and `BidirectionalPathTracer` after every chunk of a progressive
   render (`mcrender.render_progressive`), all three at `max_depth = DEPTH` (the path
   tracer's convention: the same truncated image), each point at the render's seconds
   without compilation. Path tracing finds the caustic only when a BSDF sample from the
   floor passes through the glass onto the small light; BDPT's light subpaths find it,
   and so do SPPM's photons, at a bias. (`--quick` leaves BDPT out: its compile would
   add 18 s to the test's 38 s; the path tracer adds 7 s.)

Every count is fixed (no wall-clock budgets), so a run is a deterministic function of
`--seed`; the seconds are the machine's. A medium run (32x24, a 720-triangle sphere,
4,096 light-traced spp, 128 SPPM passes of 20,000 paths, path tracing to 2,048 spp in
chunks of 64, BDPT to 512 spp in chunks of 16, 16 plane maps up to 32,768 paths; 154 s
on two shared CPU cores) measured here: SPPM's RMSE 0.23 after one pass, 0.014 after 17
and 0.012 after 128, fitted slope -0.19 (theory -1/3; the curve is not monotone, it
rises from 0.012 at pass 16 to 0.020 at pass 32 and falls back); at about 2 s SPPM
0.012 (16 passes), path tracing 0.037 (1,024 spp) and BDPT about 0.009 (0.010 at 128
spp, 1.5 s; 0.007 at 256 spp, 2.8 s); in 5.4 s BDPT reaches 0.0064 (0.0053 less the
reference's noise, whose RMSE is 0.0036) where SPPM is at 0.017 (pass 51), and SPPM
stays between 0.012 and 0.026 up to its last pass (12.5 s). The plane's standard
deviations lie within 20 % of `1/√(k-2)` for `k ≥ 8`, and at 2,048 paths the RMSE is
smallest near `k = 64` (bias at the peak -11 %, growing to -35 % at `k = 256`).

    python experiments/photon_mapping.py [--quick] [--out results]

writes `photon_mapping_tradeoff.csv` (per `N` and `k`: relative bias, standard deviation
and its theory `1/√(k-2)`, RMSE, the bias at the peak, mean `r_k`),
`photon_mapping_images.csv` (RMSE of each image against the reference),
`photon_mapping_sppm.csv` (per pass: RMSE, noise-corrected RMSE, seconds, the fitted
slope), `photon_mapping_error_vs_time.csv` (per method and pass or chunk: spp (SPPM:
passes), seconds, RMSE, RMSE less the reference's noise) and `photon_mapping.png`.
"""

import dataclasses
import sys
import time

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from _common import parse_args, write_csv  # noqa: E402

import mcrender  # noqa: E402
from mcrender import scenes  # noqa: E402
from mcrender.bsdf import Lambert  # noqa: E402
from mcrender.camera import Camera  # noqa: E402
from mcrender.emitters import PointLights  # noqa: E402
from mcrender.geometry import knn  # noqa: E402
from mcrender.image import tonemap  # noqa: E402
from mcrender.integrators import (  # noqa: E402
    BidirectionalPathTracer,
    LightTracer,
    PathTracer,
    PhotonMapper,
    StochasticPPM,
    render_progressive_photons,
    trace_photons,
)
from mcrender.integrators.density import knn_estimate  # noqa: E402
from mcrender.scene import Scene  # noqa: E402

DEPTH = 6
RHO, INTENSITY, HEIGHT = 0.8, 1.0, 1.0
BATCH = 2048  # light paths per compiled batch of the plane study: every N shares it
QUICK = dict(
    plane_paths=(2048, 8192),
    ks=(4, 8, 16, 32, 64),
    maps=8,
    caustic=(16, 12),
    subdivisions=1,  # an icosahedron: a coarse glass ball, enough to show the trend
    images=False,  # the final-gather images compile two more camera passes: full runs only
    reference_spp=2048,
    passes=16,
    photons_per_pass=5_000,
    path_spp=(64, 4),  # (spp, chunk_spp): a point after every chunk
    # BDPT's compile would add 18 s to the test's 38 s (measured; path tracing adds 7 s):
    # full runs only.
    bdpt_spp=None,
)
FULL = dict(  # not timed here (the medium run in the docstring took 3 minutes)
    plane_paths=(2048, 8192, 32768, 131072),
    ks=(4, 8, 16, 32, 64, 128, 256, 512),
    maps=32,
    caustic=(48, 36),
    subdivisions=6,
    images=True,
    photons=100_000,
    k=50,
    gather_rays=16,
    spp=16,
    reference_spp=8192,
    passes=256,
    photons_per_pass=20_000,
    path_spp=(4096, 64),
    bdpt_spp=(1024, 16),
)


# ----------------------------------------------------------------------------------
# 1. Noise against blur on a plane under a point light
# ----------------------------------------------------------------------------------


def plane_scene() -> Scene:
    """A `Lambert(ρ)` square `[-4, 4]²` at `z = 0` under a point light at `(0, 0, h)`."""
    half = 4.0
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    camera = Camera.look_at((0.0, -3.0, 2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0), resolution=(8, 8))
    return Scene.from_arrays(
        v, np.array([[0, 1, 2], [0, 2, 3]]), 0, [Lambert(RHO)],
        emitters=[PointLights(np.array([0.0, 0.0, HEIGHT]), INTENSITY)], camera=camera,
    )  # fmt: skip


def plane_radiance(s: np.ndarray) -> np.ndarray:
    """The exact `L(s) = ρ I h / (π (s² + h²)^{3/2})` (direct light only)."""
    return RHO * INTENSITY * HEIGHT / (np.pi * (s**2 + HEIGHT**2) ** 1.5)


_neighbours = jax.jit(lambda tree, queries, k_max: knn(tree, queries, k_max), static_argnums=2)


def knn_estimates(pmap, queries, ks) -> tuple[np.ndarray, np.ndarray]:
    """`(len(ks), Q)` the interior `k`-NN estimates of `L` at `queries` for every `k`,
    and the radii `r_k`.

    One `knn` query of `max(ks)` neighbours (nearest first) serves every `k`: the
    estimate for `k` uses the first `k`. On a Lambertian plane the mark of photon `p` is
    `f Φ_p = (ρ/π) Φ_p`.
    """
    k_max = max(ks)
    neighbours = _neighbours(pmap.tree, queries, k_max)
    index = np.asarray(neighbours.index)
    power = np.asarray(pmap.power)[np.maximum(index, 0), 0] * (index >= 0)
    marks = RHO / np.pi * power
    d2 = np.asarray(neighbours.distance2)
    estimates = np.stack([np.asarray(knn_estimate(marks[:, :k], d2[:, :k])) for k in ks])
    return estimates, np.sqrt(d2[:, np.asarray(ks) - 1]).T


def noise_against_blur(sizes, key) -> list[dict]:
    scene = plane_scene()
    s = np.linspace(0.0, 1.5, 16)
    queries = jnp.asarray(np.stack([s, np.zeros_like(s), np.zeros_like(s)], -1), jnp.float32)
    exact = plane_radiance(s)
    capacity = 1 << int(np.ceil(np.log2(max(sizes["plane_paths"]) + 1)))
    rows = []
    for n_paths in sizes["plane_paths"]:
        estimates, radii = [], []
        for m in range(sizes["maps"]):
            pmap = trace_photons(
                scene, jax.random.fold_in(key, 1000 * n_paths + m), n_paths, max_depth=2,
                batch_paths=BATCH, capacity=capacity,
            )  # fmt: skip
            estimate, radius = knn_estimates(pmap, queries, sizes["ks"])
            estimates.append(estimate)
            radii.append(radius)
        estimates = np.stack(estimates)  # (maps, ks, Q)
        radii = np.stack(radii)
        mean = estimates.mean(axis=0)
        maps = len(estimates)
        for i, k in enumerate(sizes["ks"]):
            bias = mean[i] - exact
            std = estimates[:, i].std(axis=0, ddof=1)
            # The mean of `maps` estimates deviates by the bias plus noise of variance
            # std² / maps: that part is taken out of the squared bias (unbiasedly).
            bias2 = np.mean((bias**2 - std**2 / maps) / exact**2)
            rows.append(
                {
                    "paths": n_paths,
                    "k": k,
                    "relative_bias_rms": float(np.sqrt(max(bias2, 0.0))),
                    "relative_std": float(np.mean(std / exact)),
                    "theory_std": float(1.0 / np.sqrt(k - 2.0)),
                    "relative_rmse": float(np.sqrt(max(bias2, 0.0) + np.mean(std**2 / exact**2))),
                    "bias_at_peak": float(bias[0] / exact[0]),
                    "mean_radius": float(radii[:, i].mean()),
                }
            )
    return rows


# ----------------------------------------------------------------------------------
# 2. and 3. The caustic scene
# ----------------------------------------------------------------------------------


def image_rmse(image, reference, mask) -> float:
    """The RMSE over the pixels of `mask` (all channels)."""
    return float(np.sqrt(np.mean((image.astype(np.float64) - reference)[mask] ** 2)))


def error_row(method: str, result, reference, reference_noise2: float, mask) -> dict:
    """A render's error against the reference on `mask`: the RMSE, and the RMSE less the
    reference's own noise in quadrature (`√max(MSE - mean Var[ref], 0)`), at its spp (SPPM:
    passes) and seconds (without compilation)."""
    mse = float(np.mean((result.image.astype(np.float64) - reference)[mask] ** 2))
    return {
        "method": method,
        "spp": result.spp,
        "seconds": round(result.seconds, 4),
        "rmse": float(np.sqrt(mse)),
        "rmse_less_reference_noise": float(np.sqrt(max(mse - reference_noise2, 0.0))),
    }


def error_vs_time(scene, integrator, method, spp, chunk_spp, key, reference, noise2, mask):
    """`error_row` after every chunk of a progressive render (`render_progressive`)."""
    return [
        error_row(method, result, reference, noise2, mask)
        for result in mcrender.render_progressive(
            scene, integrator, spp=spp, key=key, chunk_spp=chunk_spp
        )
    ]


GLASS_CENTER, GLASS_RADIUS = np.array([0.0, 0.25, 0.0]), 0.25  # scenes.caustic's sphere


def misses_the_glass(scene, samples: int = 4) -> np.ndarray:
    """`(H, W)` True where no film position of a `samples²` grid in the pixel meets the
    glass sphere's circumscribed sphere: the pixels that see a non-delta surface first,
    which a light tracer estimates without bias (a ray-sphere test in numpy: no compile)."""
    width, height = scene.camera.resolution
    xs, ys = np.meshgrid(np.arange(width), np.arange(height))
    clear = np.ones((height, width), bool)
    for dx in (np.arange(samples) + 0.5) / samples:
        for dy in (np.arange(samples) + 0.5) / samples:
            xy = np.stack([xs + dx, ys + dy], -1).reshape(-1, 2).astype(np.float32)
            origin, direction, _ = jax.vmap(scene.camera.generate_ray)(xy)
            o = np.asarray(origin, np.float64) - GLASS_CENTER
            d = np.asarray(direction, np.float64)
            b = np.sum(o * d, axis=1)
            c = np.sum(o * o, axis=1) - (GLASS_RADIUS * 1.01) ** 2
            hits = (b * b - c * np.sum(d * d, axis=1) >= 0) & (b < 0)
            clear &= ~hits.reshape(height, width)
    return clear


def caustic_study(sizes, key):
    """The caustic scene against a light-traced reference, on the pixels that see a
    non-delta surface first: the floor and the wall, the caustic included (light
    tracing's best case; it cannot see the glass itself, so those pixels are left out)."""
    scene = scenes.caustic(sizes["caustic"], subdivisions=sizes["subdivisions"])
    reference = mcrender.render(
        scene, LightTracer(max_depth=DEPTH), spp=sizes["reference_spp"],
        key=jax.random.fold_in(key, 1), chunk_spp=sizes["reference_spp"] // 8,
    )  # fmt: skip
    ref = reference.image.astype(np.float64)
    mask = misses_the_glass(scene)
    ref_noise2 = float(np.mean(reference.stderr.astype(np.float64)[mask] ** 2))

    images = {"light-traced reference": reference}
    image_rows = [
        {
            "image": "light-traced reference",
            "spp": reference.spp,
            "rmse": float(np.sqrt(ref_noise2)),
            "seconds": round(reference.seconds, 3),
        }
    ]
    if sizes["images"]:
        # 2. Final gather against the global map seen directly, on the same maps.
        mapper = PhotonMapper(
            photons=sizes["photons"], caustic_photons=sizes["photons"], k=sizes["k"],
            gather_rays=sizes["gather_rays"], max_depth=DEPTH,
        ).prepare(scene, jax.random.fold_in(key, 2))  # fmt: skip
        for name, integrator in (
            ("final gather", mapper),
            ("global map seen directly", dataclasses.replace(mapper, final_gather=False)),
        ):
            result = mcrender.render(
                scene, integrator, spp=sizes["spp"], key=jax.random.fold_in(key, 3)
            )
            images[name] = result
            image_rows.append(
                {
                    "image": name,
                    "spp": result.spp,
                    "rmse": image_rmse(result.image, ref, mask),
                    "seconds": round(result.seconds, 3),
                }
            )

    # 3. SPPM's error after every pass, and 4. path tracing's and BDPT's after every chunk.
    timed = []

    def record(result):
        timed.append(error_row("SPPM", result, ref, ref_noise2, mask))

    sppm = StochasticPPM(
        photons_per_pass=sizes["photons_per_pass"], max_lookup=1024, max_depth=DEPTH
    )
    final = render_progressive_photons(
        scene, sppm, passes=sizes["passes"], key=jax.random.fold_in(key, 4), callback=record
    )
    sppm_rows = [
        {"pass": r["spp"], **{k: r[k] for k in ("rmse", "rmse_less_reference_noise", "seconds")}}
        for r in timed
    ]
    for m, (method, integrator, counts) in enumerate(
        (
            ("path tracing", PathTracer(max_depth=DEPTH), sizes["path_spp"]),
            ("BDPT", BidirectionalPathTracer(max_depth=DEPTH), sizes["bdpt_spp"]),
        )
    ):
        if counts is None:
            continue
        spp, chunk = counts
        timed += error_vs_time(
            scene, integrator, method, spp, chunk, jax.random.fold_in(key, 5 + m), ref,
            ref_noise2, mask,
        )  # fmt: skip
    images["SPPM"] = final
    image_rows.append(
        {
            "image": "SPPM",
            "spp": final.spp,
            "rmse": image_rmse(final.image, ref, mask),
            "seconds": round(final.seconds, 3),
        }
    )
    return images, image_rows, sppm_rows, timed, mask


def fitted_rate(sppm_rows) -> float:
    """The slope of `log RMSE` (less the reference's noise) against `log passes`, passes
    2 and on (the first pass's radius is the pilot's)."""
    n = np.array([r["pass"] for r in sppm_rows], float)
    e = np.array([r["rmse_less_reference_noise"] for r in sppm_rows])
    keep = (n >= 2) & (e > 0)
    return float(np.polyfit(np.log(n[keep]), np.log(e[keep]), 1)[0])


def main(argv=None) -> dict:
    args = parse_args(__doc__.splitlines()[0], argv)
    sizes = QUICK if args.quick else FULL
    key = jax.random.key(args.seed)
    start = time.perf_counter()
    tradeoff = noise_against_blur(sizes, jax.random.fold_in(key, 0))
    plane_seconds = time.perf_counter() - start
    images, image_rows, sppm_rows, timed, mask = caustic_study(sizes, jax.random.fold_in(key, 1))
    rate = fitted_rate(sppm_rows)
    for row in sppm_rows:
        row["fitted_slope"] = round(rate, 4)
    write_csv(args.out / "photon_mapping_tradeoff.csv", tradeoff)
    write_csv(args.out / "photon_mapping_images.csv", image_rows)
    write_csv(args.out / "photon_mapping_sppm.csv", sppm_rows)
    write_csv(args.out / "photon_mapping_error_vs_time.csv", timed)
    plot(tradeoff, images, sppm_rows, rate, timed, mask, args.out / "photon_mapping.png")
    seconds = time.perf_counter() - start
    return {
        "tradeoff": tradeoff,
        "images": image_rows,
        "sppm": sppm_rows,
        "error_vs_time": timed,
        "rate": rate,
        "seconds": seconds,
        "plane_seconds": plane_seconds,
    }


def plot(tradeoff, images, sppm_rows, rate, timed, mask, path) -> None:
    fig = plt.figure(figsize=(20, 8))
    grid = fig.add_gridspec(2, 5)
    ax = fig.add_subplot(grid[0, 0])
    for n_paths in sorted({r["paths"] for r in tradeoff}):
        rows = [r for r in tradeoff if r["paths"] == n_paths]
        k = [r["k"] for r in rows]
        (line,) = ax.loglog(k, [r["relative_rmse"] for r in rows], "o-", label=f"N = {n_paths:,}")
        bias = [r["relative_bias_rms"] or np.nan for r in rows]  # 0: below the noise
        ax.loglog(k, bias, "--", color=line.get_color())
        ax.loglog(k, [r["relative_std"] for r in rows], ":", color=line.get_color())
    ax.set_xlabel("k (neighbours)")
    ax.set_ylabel("relative error")
    ax.set_title("plane under a point light:\nRMSE (solid), |bias| (dashed), std (dotted)")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[1, 0])
    n = np.array([r["pass"] for r in sppm_rows], float)
    e = np.array([r["rmse_less_reference_noise"] for r in sppm_rows])
    ax.loglog(n, [r["rmse"] for r in sppm_rows], "o-", ms=3, label="SPPM RMSE")
    ax.loglog(n, e, ".-", ms=3, label="less the reference's noise")
    half = (n >= 2) & (e > 0)
    if np.any(e[half] > 0):
        fit = np.exp(np.polyfit(np.log(n[half]), np.log(np.maximum(e[half], 1e-30)), 1)[1])
        ax.loglog(n[half], fit * n[half] ** rate, "k--", label=f"fit: n^{rate:.2f}")
    ax.set_xlabel("passes")
    ax.set_ylabel("RMSE vs light-traced reference")
    ax.set_title("SPPM on the caustic scene")
    ax.legend(fontsize=8)
    ax = fig.add_subplot(grid[:, 1])
    for method in dict.fromkeys(r["method"] for r in timed):
        rows = [r for r in timed if r["method"] == method and r["seconds"] > 0]
        (line,) = ax.loglog(
            [r["seconds"] for r in rows], [r["rmse"] for r in rows], "o-", ms=3, label=method
        )
        less = [r["rmse_less_reference_noise"] or np.nan for r in rows]  # 0: below the noise
        ax.loglog([r["seconds"] for r in rows], less, ":", color=line.get_color())
    ax.set_xlabel("seconds (without compilation)")
    ax.set_ylabel("RMSE vs light-traced reference")
    ax.set_title("error vs time on the caustic scene\n(dotted: less the reference's noise)")
    ax.legend(fontsize=8)
    ref = images["light-traced reference"].image
    panels = [(name, tonemap(r.image)) for name, r in images.items()]
    for name in ("final gather", "global map seen directly"):
        if name in images:
            error = np.where(mask, np.abs(images[name].image - ref).mean(axis=-1), np.nan)
            panels.append((f"|{name} - reference|", error))
    errors = [p for n, p in panels if p.ndim == 2]
    vmax = max([float(np.nanpercentile(p, 99)) for p in errors] + [1e-6])
    places = [(0, 2), (0, 3), (0, 4), (1, 2), (1, 3), (1, 4)]
    for (name, picture), (row, col) in zip(panels, places, strict=False):
        ax = fig.add_subplot(grid[row, col])
        if picture.ndim == 2:
            ax.imshow(picture, cmap="magma", vmin=0.0, vmax=vmax)
        else:
            ax.imshow(picture)
        spp = images[name].spp if name in images else None
        unit = "passes" if name == "SPPM" else "spp"
        ax.set_title(name if spp is None else f"{name}, {spp} {unit}")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        "Photon mapping: noise vs blur, SPPM's convergence and its error vs time beside path "
        "tracing and BDPT, final gather vs direct lookup"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    out = main()
    for name in ("tradeoff", "images", "sppm", "error_vs_time"):
        for row in out[name]:
            print(row)
    print(
        f"fitted SPPM rate: {out['rate']:.3f}; {out['seconds']:.1f} s "
        f"(plane study {out['plane_seconds']:.1f} s)"
    )

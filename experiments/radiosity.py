r"""Radiosity in the Cornell box: images, relighting, iterative solvers, and the N² cost.

The Cornell box (`mcrender.scenes.cornell_box()`, every material Lambert) is cut into
`N` patches; Monte Carlo form factors `F_ij` (visibility through the BVH) give the
system `L = L_e + diag(ρ) F L`, solved per RGB channel.

- **Form factors** by both estimators. The images use the hemisphere estimate (each row
  is a fraction of rays, so it sums to at most 1). The point-pair estimate has infinite
  variance for patches sharing an edge (the `1/r²` kernel): some of its rows sum well
  above 1, the spectral radius of `diag(ρ) F` can exceed 1, and Jacobi then diverges
  (the dashed curve of the convergence plot).
- **Images**: flat (one radiance per patch) and interpolated (per-corner averages blended
  with the barycentrics), through `mcrender.render` and `RadiosityIntegrator`. The flat
  image shows the meshing artifacts of uniform subdivision: a floor patch reaching under
  a block (whose inside it sees) is dark where it sticks out ("shadow leak").
- **Relighting**: the direct solve keeps its LU factors, so a new `L_e` (a cooler light,
  or the light off and the back wall glowing) costs two triangular solves, `O(N²)`,
  against `O(N³)` for the factorization. Both are timed.
- **Iterative methods**: Jacobi, Gauss–Seidel and progressive-refinement shooting; the
  relative residual `‖L_e - (I - diag(ρ)F) L‖ / ‖L_e‖` against the work, in units of one
  `N²` matrix–vector product (a Jacobi or Gauss–Seidel sweep = 1, `N` shots = 1).
- **Scaling**: form-factor time and memory against `N` on log-log axes. There are
  `N(N-1)/2` patch pairs, so the pair estimator costs `∝ N²` rays and `F` takes exactly
  `4 N²` bytes (float32), the lecture's point; the hemisphere estimator casts `N · rays`
  rays, the LU factorization costs `∝ N³`.

    python experiments/radiosity.py [--quick] [--out results]

writes `radiosity.csv` (per method and iteration: work, residual; the direct solve and
the relight with their times), `radiosity_scaling.csv` (per N: pairs, rays, seconds,
bytes of F, peak memory growth) and `radiosity_images.png`, `radiosity_convergence.png`,
`radiosity_scaling.png`.
"""

import math
import resource
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from _common import parse_args, write_csv  # noqa: E402

from mcrender import image, scenes  # noqa: E402
from mcrender.integrators import radiosity as rad  # noqa: E402
from mcrender.render import render  # noqa: E402

# `max_area` targets and the patch counts they give in the Cornell box (1-to-4 splits make
# the counts jump; these are the distinct ones between 32 and ~3000).
MAX_AREA = {32: None, 62: 0.136, 182: 0.0375, 242: 0.0134, 722: 0.0091, 968: 0.0033, 2888: 0.0022}


def settings(quick: bool) -> dict:
    """Sizes of the run: `--quick` finishes in seconds (plus compilation)."""
    if quick:
        return dict(
            image_patches=242,
            image_rays=256,
            samples_per_pair=4,
            resolution=24,
            spp=1,
            sweeps=25,
            scaling=(32, 62, 182, 242),
            scaling_samples=4,
            rays_per_patch=128,  # 32 patches x 128 rays = one 4096-ray chunk: one compile
            chunk_rays=4096,
        )
    return dict(
        image_patches=968,
        image_rays=4096,
        samples_per_pair=16,
        resolution=200,
        spp=4,
        sweeps=40,
        scaling=(62, 182, 242, 722, 968, 2888),
        scaling_samples=4,
        rays_per_patch=256,
        chunk_rays=1 << 15,
    )


def timed(fn, *args, **kwargs):
    """`(result, seconds)` of a call, waiting for JAX's asynchronous work."""
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args, **kwargs))
    return out, time.perf_counter() - start


def timed_best(fn, *args, repeats: int = 3, **kwargs):
    """`(result, seconds)`: the fastest of `repeats` calls after one untimed (compiling) call."""
    out = jax.block_until_ready(fn(*args, **kwargs))
    best = math.inf
    for _ in range(repeats):
        out, seconds = timed(fn, *args, **kwargs)
        best = min(best, seconds)
    return out, best


def _status_kib(field: str) -> int | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def reset_peak_memory() -> int:
    """Reset the process's peak resident set (Linux `clear_refs`); returns the RSS in bytes."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass
    rss = _status_kib("VmRSS")
    return 1024 * rss if rss is not None else 0


def peak_memory() -> int:
    """The peak resident set since the last reset, in bytes (`VmHWM`, or `ru_maxrss`)."""
    hwm = _status_kib("VmHWM")
    if hwm is None:
        hwm = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return 1024 * hwm


def relit_emissions(patches: rad.Patches) -> dict[str, jnp.ndarray]:
    """New `L_e`: the light in a cool color, and the light off with the back wall glowing."""
    emission = np.asarray(patches.emission)
    light = np.any(emission > 0, axis=1)
    centroids = np.asarray(patches.corners).mean(axis=1)
    back_wall = centroids[:, 2] > 0.555  # the back wall is the plane z = 559.2 mm
    cool = np.where(light[:, None], np.asarray(scenes.CORNELL_LIGHT_RADIANCE)[::-1], 0.0)
    glow = np.where(back_wall[:, None], np.full(3, 0.5), 0.0)
    return {"cool light": jnp.asarray(cool), "light off, back wall emits 0.5": jnp.asarray(glow)}


def images(scene, patches, solution, cfg, key) -> dict[str, np.ndarray]:
    """Flat, interpolated and two relit renders (one compiled render serves them all)."""
    res = cfg["resolution"]
    scene = eqx.tree_at(lambda s: s.camera, scene, scene.camera.with_resolution(res, res))
    out = {}
    cases = [("flat", solution, False), ("interpolated", solution, True)]
    for name, emission in relit_emissions(patches).items():
        cases.append((f"relit: {name}", solution.relight(emission), True))
    for name, sol, smooth in cases:
        integrator = rad.RadiosityIntegrator(patches, sol, interpolate=smooth)
        out[name] = render(scene, integrator, spp=cfg["spp"], key=key).image
    return out


def convergence(F, F_pairs, patches, cfg) -> tuple[list[dict], dict]:
    """Residual histories of the iterative methods, per unit of work (N² mult-adds).

    On the hemisphere `F` all three converge; Jacobi on the point-pair `F` (some rows
    above 1, so the spectral radius of `diag(ρ) F` may exceed 1) is shown for contrast.
    """
    n = patches.num_patches
    runs = {
        "jacobi": (F, "hemisphere", cfg["sweeps"], 1),
        "gauss_seidel": (F, "hemisphere", cfg["sweeps"], 1),
        "shooting": (F, "hemisphere", cfg["sweeps"] * n // 2, n),
        "jacobi (F from point pairs)": (F_pairs, "pairs", cfg["sweeps"], 1),
    }
    rows, curves = [], {}
    for name, (matrix, estimator, iterations, per_work) in runs.items():
        method = name.split()[0]
        kwargs = dict(method=method, iterations=iterations, areas=patches.areas)
        sol, seconds = timed_best(rad.solve, matrix, patches.albedo, patches.emission, **kwargs)
        history = np.asarray(sol.history, np.float64)
        relative = history / history[0]
        work = np.arange(history.size) / per_work
        curves[name] = (work, relative)
        stride = max(1, history.size // 400)  # the CSV keeps at most ~400 rows per method
        for k in range(0, history.size, stride):
            rows.append(
                dict(
                    method=method,
                    form_factors=estimator,
                    patches=n,
                    iteration=k,
                    work=work[k],
                    residual=history[k],
                    relative_residual=relative[k],
                    seconds=seconds,
                )
            )
    return rows, curves


def scaling(scene, cfg, key) -> list[dict]:
    """Form-factor and solve time and memory against the patch count."""
    rows = []
    samples = cfg["scaling_samples"]
    chunk = cfg["chunk_rays"]  # rays per jitted call (quick: small, so that the small runs
    # are not all one padded chunk)
    # Compile the chunk functions before timing: pairs use one padded chunk shape (warmed on
    # the smallest mesh); the hemisphere estimator a power of two up to `chunk` (warmed on
    # the smallest and the largest).
    for target in (cfg["scaling"][0], cfg["scaling"][-1]):
        warm = rad.mesh_scene(scene, max_area=MAX_AREA[target])
        if target == cfg["scaling"][0]:
            rad.form_factors(warm, key=key, samples_per_pair=samples, chunk_rays=chunk)
        rad.form_factors(
            warm,
            key=key,
            method="hemisphere",
            rays_per_patch=cfg["rays_per_patch"],
            chunk_rays=chunk,
        )
    for target in cfg["scaling"]:
        patches = rad.mesh_scene(scene, max_area=MAX_AREA[target])
        n = patches.num_patches
        base = reset_peak_memory()
        F, t_pairs = timed(
            rad.form_factors,
            patches,
            key=key,
            method="pairs",
            samples_per_pair=samples,
            chunk_rays=chunk,
        )
        peak_ff = peak_memory() - base
        _, t_hemi = timed(
            rad.form_factors,
            patches,
            key=key,
            method="hemisphere",
            rays_per_patch=cfg["rays_per_patch"],
            chunk_rays=chunk,
        )
        rad.solve(F, patches.albedo, patches.emission)  # compile for this N
        base = reset_peak_memory()
        solution, t_solve = timed(rad.solve, F, patches.albedo, patches.emission)
        peak_solve = peak_memory() - base
        _, t_relight = timed_best(solution.relight, 2.0 * patches.emission)
        pairs = n * (n - 1) // 2
        rows.append(
            dict(
                patches=n,
                pairs=pairs,
                rays_pairs=pairs * samples,
                rays_hemisphere=n * cfg["rays_per_patch"],
                ff_pairs_seconds=t_pairs,
                ff_hemisphere_seconds=t_hemi,
                solve_seconds=t_solve,
                relight_seconds=t_relight,
                F_bytes=int(np.asarray(F).nbytes),
                lu_bytes=int(np.asarray(solution.lu).nbytes),
                peak_rss_ff_bytes=max(peak_ff, 0),
                peak_rss_solve_bytes=max(peak_solve, 0),
            )
        )
        r = rows[-1]
        print(
            f"N={n:5d}  pairs {r['ff_pairs_seconds']:8.3f} s  hemisphere "
            f"{r['ff_hemisphere_seconds']:7.3f} s  LU solve {r['solve_seconds']:7.3f} s  "
            f"relight {r['relight_seconds']:.4f} s  F {r['F_bytes'] / 2**20:7.2f} MiB  "
            f"peak +{r['peak_rss_ff_bytes'] / 2**20:.1f} MiB (F), "
            f"+{r['peak_rss_solve_bytes'] / 2**20:.1f} MiB (solve)"
        )
    return rows


def main(argv=None):
    args = parse_args(__doc__.splitlines()[0], argv)
    cfg = settings(args.quick)
    key = jax.random.key(args.seed)
    scene = scenes.cornell_box()
    kinds = {type(b).__name__ for b in scene.materials.bsdfs}
    print(f"Cornell box materials: {scene.materials.names} -> {sorted(kinds)}")
    patches = rad.mesh_scene(scene, max_area=MAX_AREA[cfg["image_patches"]])  # Lambert only
    n = patches.num_patches
    chunk = cfg["chunk_rays"]

    # Form factors both ways: the hemisphere estimate (rows <= 1 by construction) solves the
    # images; the point-pair estimate shows its heavy tail at shared edges.
    F, t_hemi = timed(
        rad.form_factors,
        patches,
        key=key,
        method="hemisphere",
        rays_per_patch=cfg["image_rays"],
        chunk_rays=chunk,
    )
    F_pairs, t_pairs = timed(
        rad.form_factors,
        patches,
        key=key,
        samples_per_pair=cfg["samples_per_pair"],
        chunk_rays=chunk,
    )
    row_max = {"hemisphere": float(F.sum(1).max()), "pairs": float(F_pairs.sum(1).max())}
    print(
        f"N={n} patches: form factors by hemisphere rays {t_hemi:.2f} s, by point pairs "
        f"{t_pairs:.2f} s (both incl. compile); largest row sum {row_max['hemisphere']:.3f} "
        f"(hemisphere) vs {row_max['pairs']:.3f} (pairs: > 1 from the 1/r² tail at shared edges)"
    )
    solution, t_solve = timed_best(rad.solve, F, patches.albedo, patches.emission)
    new = relit_emissions(patches)["cool light"]
    relit, t_relight = timed_best(solution.relight, new)
    fresh = rad.solve(F, patches.albedo, new)
    relight_error = float(jnp.max(jnp.abs(relit.radiance - fresh.radiance)))
    print(
        f"LU solve {1e3 * t_solve:.2f} ms, relight {1e3 * t_relight:.3f} ms "
        f"({t_solve / t_relight:.0f}x faster; max |relit - fresh solve| = {relight_error:.2e})"
    )
    rows = []
    for method, sol, emission, seconds in (
        ("direct", solution, patches.emission, t_solve),
        ("relight", relit, new, t_relight),
    ):
        res = float(rad.residual_norm(F, patches.albedo, emission, sol.radiance))
        rows.append(
            dict(
                method=method,
                form_factors="hemisphere",
                patches=n,
                iteration=0,
                work=np.nan,
                residual=res,
                relative_residual=res / float(jnp.linalg.norm(emission)),
                seconds=seconds,
            )
        )
    conv_rows, curves = convergence(F, F_pairs, patches, cfg)
    write_csv(args.out / "radiosity.csv", rows + conv_rows)

    pictures = images(scene, patches, solution, cfg, key)
    plot_images(pictures, n, t_solve, t_relight, args.out / "radiosity_images.png")
    plot_convergence(curves, n, row_max, args.out / "radiosity_convergence.png")

    scale_rows = scaling(scene, cfg, key)
    write_csv(args.out / "radiosity_scaling.csv", scale_rows)
    plot_scaling(scale_rows, args.out / "radiosity_scaling.png")
    return dict(
        patches=n,
        row_sum_max=row_max,
        solve_seconds=t_solve,
        relight_seconds=t_relight,
        relight_error=relight_error,
        images=pictures,
        curves=curves,
        scaling=scale_rows,
    )


def plot_images(pictures, n, t_solve, t_relight, path):
    fig, axes = plt.subplots(2, 2, figsize=(8.4, 9.4))
    for ax, (name, img) in zip(axes.flat, pictures.items(), strict=True):
        ax.imshow(image.tonemap(img), interpolation="nearest")
        ax.set_title(name, fontsize=10)
        ax.set_axis_off()
    fig.suptitle(
        f"Cornell box by radiosity, N = {n} patches\n"
        f"LU solve {1e3 * t_solve:.1f} ms; each relight (new $L_e$, same factors) "
        f"{1e3 * t_relight:.2f} ms",
        fontsize=11,
    )
    fig.tight_layout(h_pad=1.5)
    fig.savefig(path, dpi=110)
    plt.close(fig)


LABELS = {
    "jacobi": "Jacobi (gathering; 1 sweep = 1 N² product)",
    "gauss_seidel": "Gauss–Seidel (in-place sweeps)",
    "shooting": "progressive refinement (N shots = 1; residual = unshot ‖ΔL‖)",
    "jacobi (F from point pairs)": "Jacobi on the point-pair F",
}


def plot_convergence(curves, n, row_max, path):
    fig, ax = plt.subplots(figsize=(7.6, 4.6))
    for name, (work, relative) in curves.items():
        pairs = "pairs" in name
        label = LABELS[name] + (f" (largest row sum {row_max['pairs']:.2f})" if pairs else "")
        ax.semilogy(
            work,
            np.clip(relative, 1e-9, 1e6),
            lw=1.2 if pairs else 1.8,
            ls="--" if pairs else "-",
            color="gray" if pairs else None,
            label=label,
        )
    ax.set(
        xlabel="work (units of one N×N matrix–vector product)",
        ylabel="‖L_e − (I − ρF) L‖ / ‖L_e‖",
        title=f"Iterative radiosity solvers, Cornell box, N = {n}, from L = 0\n"
        f"F by hemisphere rays (largest row sum {row_max['hemisphere']:.2f})",
        ylim=(1e-9, 1e3),
    )
    ax.axhline(np.finfo(np.float32).eps, color="k", lw=0.8, ls=":", label="float32 ε")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_scaling(rows, path):
    n = np.array([r["patches"] for r in rows], float)
    col = lambda k: np.array([r[k] for r in rows], float)  # noqa: E731
    fig, (ax_t, ax_m) = plt.subplots(1, 2, figsize=(11.5, 4.5))
    ax_t.loglog(n, col("ff_pairs_seconds"), "o-", label="form factors, point pairs (N² pairs)")
    ax_t.loglog(n, col("ff_hemisphere_seconds"), "s-", label="form factors, hemisphere (N rays)")
    ax_t.loglog(n, col("solve_seconds"), "^-", label="LU factor + solve")
    ax_t.loglog(n, col("relight_seconds"), "v-", label="relight (triangular solves)")
    t_ref = col("ff_pairs_seconds")[-1]
    ax_t.loglog(n, t_ref * (n / n[-1]) ** 2, "k--", lw=0.9, label="∝ N²")
    s_ref = col("solve_seconds")[-1]
    ax_t.loglog(n, s_ref * (n / n[-1]) ** 3, "k:", lw=0.9, label="∝ N³")
    ax_t.set(xlabel="patches N", ylabel="seconds (after compilation)", title="time vs N")
    ax_m.loglog(n, col("F_bytes"), "o-", label="F (float32): 4 N² bytes exactly")
    ax_m.loglog(n, col("lu_bytes"), "s-", label="LU factors, 3 channels")
    peak = col("peak_rss_ff_bytes") + col("peak_rss_solve_bytes")
    big = peak > 2**20  # RSS moves in pages and allocator arenas: meaningful above ~1 MiB
    ax_m.loglog(
        n[big], peak[big], "^-", label="peak RSS growth, form factors + solve (> 1 MiB shown)"
    )
    ax_m.loglog(n, 4 * n**2 * (peak[-1] / (4 * n[-1] ** 2)), "k--", lw=0.9, label="∝ N²")
    ax_m.set(xlabel="patches N", ylabel="bytes", title="memory vs N")
    for ax in (ax_t, ax_m):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Radiosity of the Cornell box: the N² cost", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()

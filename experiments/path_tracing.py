r"""Path tracing the Cornell box: implicit vs explicit vs MIS, and max depth vs roulette.

The Cornell box's light is small (0.014 m² of a 0.3 m² ceiling), so a path that
only follows BSDF samples (**implicit**) rarely finds it: most camera samples return
0 and a few return `β L_e` with `L_e = (17, 12, 4)`. Next-event estimation
(**explicit**) samples a point on the light at every diffuse vertex; **MIS** weights
both by the power heuristic. All three estimate the same integral (here with
`max_depth=None` and Russian roulette: the whole series, unbiased up to the 64-segment
bound), so the difference is variance only.

A fixed **max depth** `D` instead truncates the series: cheaper per sample but
biased (the missing `Σ_{k>D}` bounces darken the image), so its error stops
decreasing at the bias. Russian roulette is unbiased; with the fixed-length
(differentiable) loop of `PathTracer` every path runs all 64 iterations, terminated
or not (a terminated one traces cheap parked rays), so roulette saves little time
here: compare the curves at equal time.

    python experiments/path_tracing.py [--quick] [--out results]

writes

- `path_tracing_images.png`: every configuration at the same samples per pixel, and the
  reference (MIS, many samples);
- `path_tracing.png`: the RMSE against the reference vs samples per pixel and vs render
  time (log-log), with the `1/√N` slope and the reference's own noise floor;
- `path_tracing.csv`: one row per (configuration, spp): `config, strategy, max_depth,
  rr, spp, seconds, rmse, rmse_all, compile_seconds, paths_per_second`.

`rmse` is taken over the pixels that do not see the light directly (their error, the
film jitter across the light's edge, is the same for every estimator); `rmse_all`
over every pixel. The reference is independent (another key), so
`E[rmse²] = MSE + Var(reference)`: the floor is drawn.
"""

import sys

import jax
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import NullFormatter, NullLocator

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from _common import parse_args, write_csv  # noqa: E402

from mcrender import scenes  # noqa: E402
from mcrender.image import tonemap  # noqa: E402
from mcrender.integrators.path import PathTracer  # noqa: E402
from mcrender.render import render  # noqa: E402

CHUNK_SPP = 4
"""Samples per pixel per compiled chunk (tests/test_path.py renders with the same)."""

QUICK = dict(resolution=(16, 16), spp=32, reference_renders=4)
FULL = dict(resolution=(32, 32), spp=128, reference_renders=16)
"""Every render has `spp` samples (not a perfect square: `render` stratifies square
counts, and a snapshot of an incomplete stratification would be biased); the
reference averages `reference_renders` independent renders of `spp` samples, so that
every render reuses one compiled function (`render` compiles per `spp` and chunk)."""

STRATEGY_CONFIGS = {
    "implicit": PathTracer(strategy="implicit", max_depth=None, rr="throughput"),
    "explicit": PathTracer(strategy="explicit", max_depth=None, rr="throughput"),
    "mis": PathTracer(strategy="mis", max_depth=None, rr="throughput"),
}
"""The three strategies, unbiased (Russian roulette, no depth limit but the bound)."""

REFERENCE = STRATEGY_CONFIGS["mis"]


def depth_configs(quick: bool) -> dict[str, PathTracer]:
    """MIS with a fixed max depth (biased), no roulette."""
    depths = (4,) if quick else (3, 5, 8)
    return {f"mis, D={d}": PathTracer(strategy="mis", max_depth=d, rr=None) for d in depths}


def progressive(scene, integrator, key, spp: int, record) -> tuple[list[dict], object]:
    """Render `spp` samples in chunks; snapshot the image at every spp in `record`."""
    snapshots = []

    def callback(result):
        if result.spp in record:
            snapshots.append(dict(spp=result.spp, seconds=result.seconds, image=result.image))

    final = render(scene, integrator, spp=spp, key=key, chunk_spp=CHUNK_SPP, callback=callback)
    return snapshots, final


def reference_image(scene, key, spp: int, renders: int) -> tuple[np.ndarray, np.ndarray]:
    """The mean of `renders` independent MIS renders, and the variance of that mean."""
    results = [
        render(
            scene, REFERENCE, spp=spp, key=jax.random.fold_in(key, 1000 + j), chunk_spp=CHUNK_SPP
        )
        for j in range(renders)
    ]
    image = np.mean([r.image.astype(np.float64) for r in results], axis=0)
    variance = np.mean([r.variance / r.spp for r in results], axis=0) / renders
    return image, variance


def main(argv=None):
    args = parse_args(__doc__.splitlines()[0], argv)
    settings = QUICK if args.quick else FULL
    spp = settings["spp"]
    scene = scenes.cornell_box(resolution=settings["resolution"])
    key = jax.random.key(args.seed)
    mask = scenes.cornell_light_free_pixels(scene.camera)
    record = [s for s in (2**k for k in range(2, 20)) if s <= spp]

    ref_image, ref_variance = reference_image(scene, key, spp, settings["reference_renders"])
    ref_spp = spp * settings["reference_renders"]
    floor = float(np.sqrt(np.mean(ref_variance[mask])))

    configs = dict(STRATEGY_CONFIGS, **depth_configs(args.quick))
    rows, curves, finals = [], {}, {}
    for i, (name, integrator) in enumerate(configs.items()):
        snapshots, final = progressive(scene, integrator, jax.random.fold_in(key, i), spp, record)
        finals[name] = final.image
        curve = []
        for snap in snapshots:
            err2 = (snap["image"].astype(np.float64) - ref_image) ** 2
            rmse, rmse_all = float(np.sqrt(err2[mask].mean())), float(np.sqrt(err2.mean()))
            curve.append((snap["spp"], snap["seconds"], rmse))
            rows.append(
                dict(
                    config=name,
                    strategy=integrator.strategy,
                    max_depth=integrator.max_depth if integrator.max_depth else "none",
                    rr=integrator.rr or "none",
                    spp=snap["spp"],
                    seconds=snap["seconds"],
                    rmse=rmse,
                    rmse_all=rmse_all,
                    compile_seconds=final.compile_seconds,
                    paths_per_second=final.spp * mask.size / max(final.seconds, 1e-9),
                )
            )
        curves[name] = np.asarray(curve)
        print(
            f"{name:14s} {final.spp} spp: rmse {curve[-1][2]:.4f}  "
            f"{final.spp * mask.size / final.seconds:9.0f} paths/s  "
            f"compile {final.compile_seconds:.1f} s"
        )
    write_csv(args.out / "path_tracing.csv", rows)
    plot_images(finals, ref_image, mask, spp, ref_spp, args.out / "path_tracing_images.png")
    plot_convergence(curves, floor, args.out / "path_tracing.png")
    return rows


def plot_images(finals, ref_image, mask, spp, ref_spp, path):
    names = list(finals)
    columns = max(len(STRATEGY_CONFIGS) + 1, len(names) - len(STRATEGY_CONFIGS) + 1)
    fig, axes = plt.subplots(2, columns, figsize=(2.9 * columns, 7.0))
    for ax in axes.ravel():
        ax.axis("off")
    titles = {
        "implicit": "implicit (BSDF sampling only)",
        "explicit": "explicit (next-event estimation)",
        "mis": "MIS (power heuristic)",
    }
    for j, name in enumerate(STRATEGY_CONFIGS):
        axes[0, j].imshow(tonemap(finals[name]), interpolation="nearest")
        axes[0, j].set_title(f"{titles[name]}\n{spp} spp, unbiased (RR)", fontsize=9)
    axes[0, len(STRATEGY_CONFIGS)].imshow(tonemap(ref_image), interpolation="nearest")
    axes[0, len(STRATEGY_CONFIGS)].set_title(f"reference: MIS, RR\n{ref_spp} spp", fontsize=9)
    depth_names = [n for n in names if n not in STRATEGY_CONFIGS]
    for j, name in enumerate(depth_names):
        image = finals[name]
        axes[1, j].imshow(tonemap(image), interpolation="nearest")
        missing = 1.0 - image.mean() / ref_image.mean()
        axes[1, j].set_title(
            f"{name}, no RR ({spp} spp)\nbiased: {100 * missing:.1f}% of the light missing",
            fontsize=9,
        )
    shallow = finals[depth_names[0]].astype(np.float64)
    missing = np.where(mask, (ref_image - shallow).mean(axis=-1), np.nan)
    ax = axes[1, len(depth_names)]
    shown = ax.imshow(missing, cmap="magma", interpolation="nearest", vmin=0.0)
    ax.set_title(
        f"reference − ({depth_names[0]}): the light\nof the dropped bounces (light masked)",
        fontsize=9,
    )
    fig.colorbar(shown, ax=ax, fraction=0.046, pad=0.04)
    fig.suptitle("Cornell box path traced at equal samples per pixel", fontsize=11)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    fig.text(
        0.5,
        0.015,
        "explicit ≈ MIS here: the light is so small that the power heuristic gives light "
        "sampling almost all the weight. Fixed depth: cheaper per sample, but biased.",
        ha="center",
        fontsize=9,
    )
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_convergence(curves, floor, path):
    fig, (ax_n, ax_t) = plt.subplots(1, 2, figsize=(11.5, 4.4))
    for name, c in curves.items():
        style = "o-" if name in STRATEGY_CONFIGS else "s--"
        ax_n.loglog(c[:, 0], c[:, 2], style, ms=4, label=name)
        ax_t.loglog(c[:, 1], c[:, 2], style, ms=4, label=name)
    first = curves["implicit"]
    ax_n.loglog(
        first[:, 0], first[0, 2] * np.sqrt(first[0, 0] / first[:, 0]), "k:", lw=1, label="∝ 1/√N"
    )
    for ax in (ax_n, ax_t):
        ax.axhline(floor, color="gray", lw=0.8, ls="-.", label="reference noise floor")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_ylabel("RMSE vs reference (pixels not seeing the light)")
        ax.legend(fontsize=8)
    ax_n.set(xlabel="samples per pixel", title="error at equal samples")
    ax_n.set_xticks(first[:, 0], [str(int(n)) for n in first[:, 0]])
    ax_n.xaxis.set_minor_locator(NullLocator())
    ax_t.set(xlabel="render time (s, compilation excluded)", title="error at equal time")
    ax_t.xaxis.set_minor_formatter(NullFormatter())
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()

r"""Bidirectional path tracing: Veach's strategy pyramid, and equal-time error per region.

A path of `k` segments can be made by `k + 1` strategies `(s, t)` (`s` vertices from a
light subpath, `t` from a camera subpath); BDPT makes it by all of them and weights each
by multiple importance sampling (`mcrender.integrators.bdpt`).

1. **The pyramid** (Veach's thesis, figure 10.3): the MIS-weighted image of every
   strategy of the box with a mirror and a glass sphere (`scenes.cornell_spheres`), row `k`
   holding the strategies of `k` segments, `s = 0 … k` from left to right. Their sum is the
   BDPT image. Each strategy takes the light it samples best: `s = 0` (the camera
   subpath hits the light) the light seen directly and through the spheres; `s = 1`
   (next-event estimation) direct light on diffuse surfaces; `t = 1` (light paths splatted
   on the film) the caustic below the glass sphere.
2. **Equal time**: the path tracer, the light tracer and BDPT, each for about the same
   time (20 s, spp from a measured throughput; `--quick`: equal spp, `QUICK_SPP`), at
   the same depth,
   against a long BDPT reference rendered with another key (its own noise subtracted,
   `RMSE² = mean((x - ref)²) - mean(Var[ref])`), per region of the image: the caustic on
   the floor, the diffuse rest, the glass sphere seen directly. Where an estimator cannot
   sample (the light tracer through glass) its error is its bias.

    python experiments/bdpt.py [--quick] [--out results]

writes `bdpt_pyramid.png`, `bdpt.png` (the equal-time images and errors) and `bdpt.csv`
(method, region, spp, seconds, RMSE).
"""

import sys

import jax
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from _common import equal_time, parse_args, write_csv  # noqa: E402

from mcrender import scenes  # noqa: E402
from mcrender.image import tonemap  # noqa: E402
from mcrender.integrators import LightTracer, PathTracer  # noqa: E402
from mcrender.integrators.bdpt import BidirectionalPathTracer, strategy_images  # noqa: E402
from mcrender.render import render  # noqa: E402

QUICK = dict(size=24, depth=4, pyramid_spp=16, seconds=1.0, reference_spp=128, subdivisions=3)
FULL = dict(size=64, depth=5, pyramid_spp=256, seconds=20.0, reference_spp=2048, subdivisions=5)
QUICK_SPP = {"path tracing": 16, "light tracing": 16, "BDPT": 16}
"""`--quick` takes equal spp, not equal time, so that the tests' numbers do not depend on
the machine's load (the CSV keeps each method's seconds)."""


def regions(scene, reference: np.ndarray) -> dict[str, np.ndarray]:
    """Masks of the caustic (floor pixels brighter than twice the floor's median), the
    diffuse rest and the glass sphere seen directly, from the pixel centers' first hits."""
    width, height = scene.camera.resolution
    xs, ys = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    xy = np.stack([xs, ys], -1).reshape(-1, 2).astype(np.float32)
    origin, direction, _ = jax.vmap(scene.camera.generate_ray)(xy)
    si = scene.intersect(origin, direction)
    material = np.asarray(si.material_id).reshape(height, width)
    names = scene.materials.names
    glass = material == names.index("glass_sphere")
    mirror = material == names.index("mirror_sphere")
    normal_y = np.asarray(si.geometric_normal)[:, 1].reshape(height, width)
    floor = (material == names.index("floor")) & (normal_y > 0.99)
    luminance = reference.mean(axis=-1)
    caustic = floor & (luminance > 2.0 * np.median(luminance[floor]))
    return {
        "caustic on the floor": caustic,
        "diffuse rest": ~(caustic | glass | mirror),
        "glass sphere seen directly": glass,
    }


def main(argv=None) -> list[dict]:
    args = parse_args(__doc__.splitlines()[0], argv)
    p = QUICK if args.quick else FULL
    key = jax.random.key(args.seed)
    scene = scenes.cornell_spheres((p["size"], p["size"]), subdivisions=p["subdivisions"])
    bdpt = BidirectionalPathTracer(max_depth=p["depth"])

    pyramid = strategy_images(
        scene, bdpt, spp=p["pyramid_spp"], key=jax.random.fold_in(key, 1), chunk_spp=4
    )
    plot_pyramid(pyramid, p["depth"], args.out / "bdpt_pyramid.png")

    reference = render(
        scene, bdpt, spp=p["reference_spp"], key=jax.random.fold_in(key, 2), chunk_spp=4
    )
    masks = regions(scene, reference.image)
    methods = {
        "path tracing": PathTracer(max_depth=p["depth"]),
        "light tracing": LightTracer(max_depth=p["depth"]),
        "BDPT": bdpt,
    }
    rows, results = [], {}
    ref = reference.image.astype(np.float64)
    ref_var = reference.variance.astype(np.float64) / reference.spp
    for m, (name, integrator) in enumerate(methods.items()):
        result, seconds = equal_time(
            scene,
            integrator,
            jax.random.fold_in(key, 10 + m),
            p["seconds"],
            spp=QUICK_SPP[name] if args.quick else None,
        )
        results[name] = result
        for region, mask in masks.items():
            if not mask.any():
                continue
            raw = float(np.mean((result.image - ref)[mask] ** 2))
            rmse = float(np.sqrt(max(raw - float(np.mean(ref_var[mask])), 0.0)))
            rows.append(
                dict(
                    method=name,
                    region=region,
                    pixels=int(mask.sum()),
                    spp=result.spp,
                    seconds=round(seconds, 2),
                    rmse=rmse,
                    rmse_raw=float(np.sqrt(raw)),
                )
            )
    write_csv(args.out / "bdpt.csv", rows)
    plot_equal_time(results, ref, masks, rows, args.out / "bdpt.png")
    return rows


def plot_pyramid(pyramid, depth: int, path) -> None:
    """Row `k` (segments): the weighted images of `(s, k + 1 - s)`, `s = 0 … k`."""
    images = pyramid.weighted.mean(axis=0)  # (N, H, W, 3)
    scale = np.percentile(images.sum(axis=0), 99)
    fig, axes = plt.subplots(depth, depth + 1, figsize=(2.0 * (depth + 1), 2.0 * depth))
    for ax in axes.ravel():
        ax.axis("off")
    for n, (s, t) in enumerate(pyramid.pairs):
        k = s + t - 1
        ax = axes[k - 1, s]
        ax.imshow(tonemap(images[n] / max(scale, 1e-6) * 4.0))
        ax.set_title(f"s={s}, t={t}", fontsize=8)
    fig.suptitle("BDPT strategies, MIS-weighted (row: path length k; column: light vertices s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_equal_time(results, ref, masks, rows, path) -> None:
    fig, axes = plt.subplots(2, len(results) + 1, figsize=(3.3 * (len(results) + 1), 6.4))
    axes[0, 0].imshow(tonemap(ref))
    axes[0, 0].set_title("reference (BDPT, long)")
    outline = np.zeros(ref.shape[:2])
    for i, mask in enumerate(masks.values()):
        outline[mask] = i + 1
    axes[1, 0].imshow(outline, cmap="Set2")
    axes[1, 0].set_title(" / ".join(masks), fontsize=7)
    errors = {name: np.abs(r.image - ref).mean(axis=-1) for name, r in results.items()}
    vmax = np.percentile(np.concatenate([e.ravel() for e in errors.values()]), 99)
    for j, (name, result) in enumerate(results.items(), start=1):
        axes[0, j].imshow(tonemap(result.image))
        axes[0, j].set_title(f"{name}, {result.spp} spp")
        axes[1, j].imshow(errors[name], cmap="magma", vmin=0, vmax=vmax)
        lines = [f"{r['region'].split()[0]}: {r['rmse']:.3g}" for r in rows if r["method"] == name]
        axes[1, j].set_title("|error|; RMSE " + ", ".join(lines), fontsize=7)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("Equal time: path tracing, light tracing and BDPT against a converged image")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    for r in main():
        print(r)

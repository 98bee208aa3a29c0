r"""Path tracing vs light tracing at equal time: where each estimator wins.

Both estimate the same image (`PathTracer` and `LightTracer` at the same `max_depth`)
but sample it from opposite ends. The path tracer follows camera rays and connects to
the lights; the light tracer follows light paths and connects to the camera. Their
errors differ by scene region:

- **Diffuse walls lit directly** (the Cornell box): both are good; the path tracer
  concentrates its samples per pixel, the light tracer spreads them over the image.
- **A caustic on a diffuse floor** (light → glass → floor → camera): the light tracer
  gets there by following the light through the glass; a path tracer must find the small
  light *through* the glass by BSDF sampling from the floor, rarely.
- **Glass seen directly** (camera → glass → ...): the light tracer cannot connect to the
  camera through a delta surface at all (its image there is black: a zero-measure set
  for it); the path tracer sees it directly.

Error at equal time: each method renders for about 20 s (its spp from a measured
throughput; `--quick` takes 32 spp each, for reproducible tests), and the per-pixel
error is its standard error, estimated from its own samples (both estimators are
unbiased wherever they can sample; a light tracer's per-pixel variance comes from
independent batches of light paths, `mcrender.film`).
Where the light tracer cannot sample (pixels that see a delta surface first) its error
is its bias: those pixels are marked and reported apart.

    python experiments/light_tracing.py [--quick] [--out results]

writes `light_tracing.png` (per scene: both images, both error maps, and the log ratio
of the errors) and `light_tracing.csv` (per scene and region: spp, seconds and mean
standard error of each method, and their ratio).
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

DEPTH = 8
QUICK = dict(
    cornell=(24, 24), caustic=(32, 24), seconds=1.0, probe_spp=4, spp=dict(path=32, light=32)
)
FULL = dict(cornell=(128, 128), caustic=(160, 120), seconds=20.0, probe_spp=8, spp={})
"""`--quick` takes fixed spp (equal samples: a light path costs about a camera path), so
that the tests' numbers do not depend on the machine's load; a full run, equal time."""


def first_hit_delta(scene) -> np.ndarray:
    """`(H, W)` True where the pixel center's camera ray first meets a delta surface."""
    width, height = scene.camera.resolution
    xs, ys = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    xy = np.stack([xs, ys], -1).reshape(-1, 2).astype(np.float32)
    origin, direction, _ = jax.vmap(scene.camera.generate_ray)(xy)
    si = scene.intersect(origin, direction)
    delta = np.array([type(b).is_delta for b in scene.materials.bsdfs])
    material = np.maximum(np.asarray(si.material_id), 0)
    return (np.asarray(si.hit) & delta[material]).reshape(height, width)


def caustic_region(scene, reference: np.ndarray) -> np.ndarray:
    """Floor pixels brighter than twice the floor's median: where the caustic lies."""
    width, height = scene.camera.resolution
    xs, ys = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    xy = np.stack([xs, ys], -1).reshape(-1, 2).astype(np.float32)
    origin, direction, _ = jax.vmap(scene.camera.generate_ray)(xy)
    si = scene.intersect(origin, direction)
    normal_y = np.abs(np.asarray(si.geometric_normal)[:, 1]).reshape(height, width)
    floor = (normal_y > 0.99) & np.asarray(si.hit).reshape(height, width)
    luminance = reference.mean(axis=-1)
    return floor & (luminance > 2.0 * np.median(luminance[floor]))


def main(argv=None) -> list[dict]:
    args = parse_args(__doc__.splitlines()[0], argv)
    sizes = QUICK if args.quick else FULL
    key = jax.random.key(args.seed)
    cases = {"caustic": scenes.caustic(sizes["caustic"], subdivisions=4 if args.quick else 8)}
    if not args.quick:  # the tests check the caustic scene's point (one compile per scene)
        cases = {"cornell box": scenes.cornell_box(sizes["cornell"]), **cases}
    rows, panels = [], []
    for c, (name, scene) in enumerate(cases.items()):
        results = {}
        for m, (method, integrator) in enumerate(
            (("path", PathTracer(max_depth=DEPTH)), ("light", LightTracer(max_depth=DEPTH)))
        ):
            results[method] = equal_time(
                scene, integrator, jax.random.fold_in(key, 10 * c + m), sizes["seconds"],
                sizes["probe_spp"], sizes["spp"].get(method),
            )  # fmt: skip
        path, light = results["path"][0], results["light"][0]
        unsampled = first_hit_delta(scene)
        regions = {"all sampled by both": ~unsampled}
        if name == "caustic":
            caustic = caustic_region(scene, path.image) & ~unsampled
            regions = {
                "caustic on the floor": caustic,
                "diffuse elsewhere": ~unsampled & ~caustic,
                "glass seen directly": unsampled,
            }
        for region, mask in regions.items():
            if not mask.any():
                continue
            row = {"scene": name, "region": region, "pixels": int(mask.sum())}
            for method, (result, seconds) in results.items():
                row[f"{method}_spp"] = result.spp
                row[f"{method}_seconds"] = round(seconds, 3)
                error = result.stderr.mean(axis=-1)[mask].mean()
                if method == "light" and region == "glass seen directly":
                    # The light tracer's error there is its bias: the image it misses.
                    error = np.abs(path.image - light.image).mean(axis=-1)[mask].mean()
                row[f"{method}_error"] = float(error)
            row["path_over_light"] = row["path_error"] / max(row["light_error"], 1e-30)
            rows.append(row)
        panels.append((name, path, light, unsampled))
    write_csv(args.out / "light_tracing.csv", rows)
    plot(panels, args.out / "light_tracing.png")
    return rows


def plot(panels, path) -> None:
    fig, axes = plt.subplots(len(panels), 5, figsize=(16, 3.3 * len(panels)), squeeze=False)
    for row, (name, pt, lt, unsampled) in zip(axes, panels, strict=True):
        e_pt, e_lt = pt.stderr.mean(axis=-1), lt.stderr.mean(axis=-1)
        vmax = np.percentile(np.concatenate([e_pt.ravel(), e_lt.ravel()]), 99)
        row[0].imshow(tonemap(pt.image))
        row[0].set_title(f"{name}: path tracing, {pt.spp} spp")
        row[1].imshow(tonemap(lt.image))
        row[1].set_title(f"light tracing, {lt.spp} spp")
        row[2].imshow(e_pt, cmap="magma", vmin=0, vmax=vmax)
        row[2].set_title("path tracing: std. error")
        im = row[3].imshow(e_lt, cmap="magma", vmin=0, vmax=vmax)
        row[3].set_title("light tracing: std. error")
        fig.colorbar(im, ax=row[3], fraction=0.046)
        ratio = np.log10(np.maximum(e_pt, 1e-6) / np.maximum(e_lt, 1e-6))
        ratio = np.where(unsampled, np.nan, ratio)
        im = row[4].imshow(ratio, cmap="coolwarm", vmin=-1.5, vmax=1.5)
        row[4].set_title("log10(error PT / error LT)\nred: light tracing wins (grey: LT blind)")
        row[4].set_facecolor("0.6")
        fig.colorbar(im, ax=row[4], fraction=0.046)
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle("Equal-time error of path tracing and light tracing (same depth, both unbiased)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    for r in main():
        print(r)

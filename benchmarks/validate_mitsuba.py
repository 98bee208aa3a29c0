r"""Validate mcrender's path tracer against Mitsuba 3 on the Cornell box, region by region.

    python benchmarks/validate_mitsuba.py [--quick] [--out results/] [--seed 0]
        [--size 64] [--spp 256] [--mitsuba-spp 4096] [--mitsuba-seeds 32] [--xml] [--light]

Needs Mitsuba 3 (a benchmark dependency, not a package one):

    .venv/bin/pip install mitsuba && apt-get install -y libllvm19
    export DRJIT_LIBLLVM_PATH=/lib/x86_64-linux-gnu/libLLVM.so.19.1

Both renderers draw `mcrender.scenes.cornell_box` (the same 32 triangles, camera,
Lambert reflectances and one-sided area light; `benchmarks/_mitsuba.py` converts it)
with their unidirectional path tracers, and the images are compared in **linear** RGB:

1. *depth sweep* at max depth 1, 2, 3 (no roulette): pins down the depth convention
   (an off-by-one shows as a whole bounce of light missing, a very large z);
2. max depth 8, **no roulette** (mcrender `rr_depth=None`; Mitsuba `rr_depth > max_depth`);
3. max depth 8 **with Russian roulette** in both (each its own rule; both unbiased, so
   the expectations agree although the variances differ).

With `--light`, mcrender's `LightTracer` is compared with Mitsuba's light tracer `ptracer`
on the Cornell box at depths 1, 2, 3 and 8 (no roulette; the same convention: segments of
the whole path, the camera connection included). A light tracer's pixels are correlated
(one light path splats onto several), so both sides are `K = --mitsuba-seeds` independent
renders and a region's standard error is the spread of its `K` region means over `√K`.

With `--xml`, the comparisons are instead of two Mitsuba scene files written by hand,
`tests/data/mitsuba/cornell_box.xml` and `glass_mirror_box.xml` (a glass and a mirror
sphere in the same box), which **Mitsuba loads itself** (`mi.load_file`) and mcrender
reads with `mcrender.scene.load(..., with_settings=True)`: each renders with the file's
path tracer (`max_depth` 8, `rr_depth` 5: roulette in both) and box filter at
`--size`, `$res` set to it. Named regions are then the materials of the primary hits
(white, red, green, light, glass_sphere, mirror_sphere). Mitsuba intersects its
spheres analytically; mcrender reads them as icospheres of 5,120 triangles of the
sphere's area (`mcrender.io.tessellation`), so the comparison also tests that
approximation. Output: `validate_mitsuba_xml.{csv,png}`.

For every *region* (an 8 x 8 grid of pixel blocks, and named regions: each wall, the
ceiling, the floor, each block and the light, from the primary hit at each pixel center)
and channel, the region means `m1` (mcrender) and `m2` (Mitsuba) have standard errors:

- mcrender: `se1² = Σ_p variance_p / spp / n²` over the region's `n` pixels
  (`RenderResult.variance` is the per-pixel sample variance; film samples are stratified,
  which makes it an over-estimate, i.e. conservative);
- Mitsuba: `K` independent renders (seeds `0..K-1`), per-pixel sample variance across
  them, `se2² = Σ_p var_p / K / n²` (Mitsuba's `independent` sampler: pixels independent);

and `z = (m1 - m2) / sqrt(se1² + se2²)`. The comparison **passes** when `|z| < 4` in every
region and channel. Under the null (both unbiased for the same image) each |z| exceeds 4
with probability 6.3e-5, so the 1080 z-scores of a full run (5 comparisons x 72 regions x
3 channels) give a false-alarm rate of at most 6.6 % (less in fact: the channels of a
region and the overlapping named and grid regions are correlated).

Writes `validate_mitsuba.csv` (one row per comparison, region and channel) and
`validate_mitsuba.png` (both images, their difference and the z-map) under `--out`.
"""

import argparse
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _mitsuba  # noqa: E402

from mcrender.image import linear_to_srgb  # noqa: E402
from mcrender.render import render  # noqa: E402
from mcrender.scene import load  # noqa: E402
from mcrender.scenes import CORNELL_BOX_DATA_MM, cornell_box  # noqa: E402

XML_SCENES = ("cornell_box.xml", "glass_mirror_box.xml")
"""The hand-written Mitsuba files of `--xml`, in tests/data/mitsuba/."""

XML_DIR = pathlib.Path(__file__).resolve().parent.parent / "tests" / "data" / "mitsuba"

Z_THRESHOLD = 4.0
"""Pass when every region's |z| is below this (two-sided false alarm 6.3e-5 per z-score)."""

GRID = 8
"""The image is split into GRID x GRID blocks of pixels."""

CORNELL_PARTS = (
    "floor",
    "ceiling",
    "back_wall",
    "right_wall",
    "left_wall",
    "short_block",
    "tall_block",
    "light",
)
"""The meshes of `cornell_box`, in the order it builds them (2 triangles per quad)."""


def path_tracer(max_depth: int, roulette: bool):
    """mcrender's `PathTracer` with `max_depth` and Russian roulette on or off.

    **Returns:** `(integrator, mitsuba_max_depth, mitsuba_rr_depth)`, Mitsuba's settings
    for the same estimand (see `main`'s docstring and `_mitsuba.py` for the conventions).
    """
    from mcrender.integrators.path import PathTracer

    if roulette:
        # The same rule in both: after the BSDF sample at the vertex ending segment
        # k >= rr_depth, survive with q = min(max_c beta, 0.95), beta /= q.
        integrator = PathTracer(strategy="mis", max_depth=max_depth, rr="throughput", rr_depth=3)
        return integrator, max_depth, 3
    integrator = PathTracer(strategy="mis", max_depth=max_depth, rr=None)
    return integrator, max_depth, max_depth + 1  # Mitsuba: rr_depth > max_depth = no roulette


def _sample_variance(images: np.ndarray) -> np.ndarray:
    """Per-pixel sample variance across the first axis (independent renders)."""
    return images.var(axis=0, ddof=1)


def region_masks(scene) -> dict[str, np.ndarray]:
    """`{name: (H, W) bool}`: the GRID x GRID blocks and the named Cornell box parts.

    A pixel belongs to a named part when the camera ray through its center hits one of
    the part's triangles (mcrender's intersector; both renderers integrate each pixel
    over its whole footprint, so a pixel on an edge is the same mixture in both).
    """
    width, height = scene.camera.resolution
    masks = grid_masks(width, height)
    counts = [2 * len(CORNELL_BOX_DATA_MM[p]) for p in CORNELL_PARTS]
    if sum(counts) != scene.num_triangles:
        raise ValueError("cornell_box's triangle layout changed; update CORNELL_PARTS.")
    part_of = np.repeat(np.arange(len(CORNELL_PARTS)), counts)
    jj, ii = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    xy = jnp.asarray(np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], axis=-1), jnp.float32)
    origins, directions, _ = jax.vmap(scene.camera.generate_ray)(xy)
    tri = np.asarray(scene.intersect(origins, directions).triangle_id).reshape(height, width)
    for k, name in enumerate(CORNELL_PARTS):
        m = (tri >= 0) & (part_of[np.maximum(tri, 0)] == k)
        if m.any():
            masks[name] = m
    return masks


def grid_masks(width: int, height: int) -> dict[str, np.ndarray]:
    """`{grid_gy_gx: (H, W) bool}`: the GRID x GRID blocks of pixels."""
    masks = {}
    bh, bw = height // GRID, width // GRID
    for gy in range(GRID):
        for gx in range(GRID):
            m = np.zeros((height, width), bool)
            m[gy * bh : (gy + 1) * bh, gx * bw : (gx + 1) * bw] = True
            masks[f"grid_{gy}_{gx}"] = m
    return masks


def material_masks(scene) -> dict[str, np.ndarray]:
    """The grid blocks and, per material, the pixels whose center's camera ray hits it."""
    width, height = scene.camera.resolution
    masks = grid_masks(width, height)
    jj, ii = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    xy = jnp.asarray(np.stack([ii.ravel() + 0.5, jj.ravel() + 0.5], axis=-1), jnp.float32)
    origins, directions, _ = jax.vmap(scene.camera.generate_ray)(xy)
    material = np.asarray(scene.intersect(origins, directions).material_id).reshape(height, width)
    for k, name in enumerate(scene.materials.names):
        if np.any(material == k):
            masks[name] = material == k
    return masks


def render_mitsuba_file(mi, path, size: int, spp: int, seeds: int, first_seed: int):
    """Mitsuba renders the XML file itself (`$res` = `size`): `(mean, variance of mean, s)`."""
    mi_scene = mi.load_file(str(path), res=size)
    per = max(1, spp // seeds)
    start = time.perf_counter()
    images = np.stack(
        [_mitsuba.render(mi_scene, spp=per, seed=first_seed + s, mi=mi)[0] for s in range(seeds)]
    )
    seconds = time.perf_counter() - start
    return images.mean(axis=0), _sample_variance(images) / seeds, seconds


def xml_comparisons(args, mi) -> tuple[list, list, list]:
    """`--xml`: each file of `XML_SCENES` rendered by Mitsuba (`mi.load_file`) and mcrender."""
    rows, panels, labels = [], [], []
    for index, name in enumerate(XML_SCENES):
        path = XML_DIR / name
        scene, settings = load(path, parameters={"res": args.size}, with_settings=True)
        integrator = settings.path_tracer()
        result = render(
            scene,
            integrator,
            spp=args.spp,
            key=jax.random.key(args.seed + index),
            pixel_filter=settings.pixel_filter,
        )
        mc_img = result.image.astype(np.float64)
        mc_var = result.variance.astype(np.float64) / args.spp
        mi_img, mi_var, mi_seconds = render_mitsuba_file(
            mi, path, args.size, args.mitsuba_spp, args.mitsuba_seeds, 1000 * (args.seed + index)
        )
        label = f"{name} (depth {settings.max_depth}, rr_depth {settings.rr_depth})"
        print(
            f"{label}: {scene.num_triangles} triangles in mcrender; mcrender {args.spp} spp "
            f"{result.seconds:.1f} s (+{result.compile_seconds:.1f} s compile); Mitsuba "
            f"{args.mitsuba_seeds} x {max(1, args.mitsuba_spp // args.mitsuba_seeds)} spp "
            f"{mi_seconds:.1f} s"
        )
        rows += compare(label, material_masks(scene), (mc_img, mc_var), (mi_img, mi_var))
        panels.append((label, mc_img, mi_img, pixel_z(mc_img, mc_var, mi_img, mi_var)))
        labels.append(label)
    return rows, panels, labels


def compare_renders(label, masks, mc_images: np.ndarray, mi_images: np.ndarray) -> list[dict]:
    """`compare` for renders whose pixels are correlated: region errors from `K` renders.

    `mc_images`, `mi_images`: `(K, H, W, 3)` independent renders of each renderer. A
    region's mean is the mean of its `K` region means, its standard error their spread.
    """
    rows = []
    for name, mask in masks.items():
        stats = []
        for images in (mc_images, mi_images):
            region = images[:, mask].mean(axis=1)  # (K, 3)
            stats.append((region.mean(axis=0), region.std(axis=0, ddof=1) / np.sqrt(len(region))))
        (m1, se1), (m2, se2) = stats
        rows += _region_rows(label, name, mask, (m1, se1), (m2, se2))
    return rows


def _region_rows(label, name, mask, ours, theirs) -> list[dict]:
    """One row per channel: both means and standard errors, `z` and whether `|z| < 4`."""
    (m1, se1), (m2, se2) = ours, theirs
    se = np.sqrt(se1**2 + se2**2)
    z = np.where(se > 0, (m1 - m2) / np.where(se > 0, se, 1.0), np.where(m1 == m2, 0, np.inf))
    return [
        dict(
            comparison=label,
            region=name,
            pixels=int(mask.sum()),
            channel=channel,
            mcrender=float(m1[c]),
            mcrender_se=float(se1[c]),
            mitsuba=float(m2[c]),
            mitsuba_se=float(se2[c]),
            z=float(z[c]),
            passed=bool(abs(z[c]) < Z_THRESHOLD),
        )
        for c, channel in enumerate("RGB")
    ]


def light_comparisons(args, mi, scene, masks) -> tuple[list, list, list]:
    """`--light`: `LightTracer` vs Mitsuba's `ptracer`, depths 1, 2, 3, 8, no roulette."""
    from mcrender.integrators import LightTracer

    rows, panels, labels = [], [], []
    k = args.mitsuba_seeds
    for index, depth in enumerate((1, 2, 3, 8)):
        label = f"light tracer, depth {depth}"
        per = max(1, args.spp // k)
        mc = np.stack(
            [
                render(
                    scene,
                    LightTracer(max_depth=depth),
                    spp=per,
                    key=jax.random.fold_in(jax.random.key(args.seed + index), r),
                ).image.astype(np.float64)
                for r in range(k)
            ]
        )
        mi_scene = _mitsuba.to_mitsuba(
            scene, max_depth=depth, rr_depth=depth + 1, integrator="ptracer", mi=mi
        )
        mi_per = max(1, args.mitsuba_spp // k)
        mi_images = np.stack(
            [
                _mitsuba.render(mi_scene, spp=mi_per, seed=1000 * (index + 1) + r, mi=mi)[0]
                for r in range(k)
            ]
        )
        print(f"{label}: mcrender {k} x {per} spp; Mitsuba ptracer {k} x {mi_per} spp")
        rows += compare_renders(label, masks, mc, mi_images)
        m1, v1 = mc.mean(axis=0), mc.var(axis=0, ddof=1) / k
        m2, v2 = mi_images.mean(axis=0), mi_images.var(axis=0, ddof=1) / k
        panels.append((label, m1, m2, pixel_z(m1, v1, m2, v2)))
        labels.append(label)
    return rows, panels, labels


def region_stats(mean, var_of_mean, mask) -> tuple[np.ndarray, np.ndarray]:
    """Region mean and its standard error per channel: `(Σ m_p / n, sqrt(Σ v_p) / n)`."""
    n = mask.sum()
    return mean[mask].sum(axis=0) / n, np.sqrt(var_of_mean[mask].sum(axis=0)) / n


def render_mcrender(scene, integrator, spp: int, seed: int):
    """mcrender: `(image, variance of each pixel's mean, result)`."""
    result = render(scene, integrator, spp=spp, key=jax.random.key(seed))
    return result.image.astype(np.float64), result.variance.astype(np.float64) / spp, result


def render_mitsuba(mi, scene, max_depth, rr_depth, spp: int, seeds: int, first_seed: int = 0):
    """Mitsuba: `K = seeds` renders of `spp / K` samples; `(mean, variance of mean, s)`.

    The renders use the seeds `first_seed + [0, K)`.
    """
    mi_scene = _mitsuba.to_mitsuba(scene, max_depth=max_depth, rr_depth=rr_depth, mi=mi)
    per = max(1, spp // seeds)
    start = time.perf_counter()
    images = np.stack(
        [_mitsuba.render(mi_scene, spp=per, seed=first_seed + s, mi=mi)[0] for s in range(seeds)]
    )
    seconds = time.perf_counter() - start
    return images.mean(axis=0), _sample_variance(images) / seeds, seconds


def compare(label, masks, mc, mi_) -> list[dict]:
    """One row per region and channel: means, standard errors, z, pass."""
    rows = []
    for name, mask in masks.items():
        m1, se1 = region_stats(mc[0], mc[1], mask)
        m2, se2 = region_stats(mi_[0], mi_[1], mask)
        rows += _region_rows(label, name, mask, (m1, se1), (m2, se2))
    return rows


def pixel_z(m1, v1, m2, v2) -> np.ndarray:
    """Per-pixel z of the channels' sum `(Σ_c m1 - Σ_c m2) / sqrt(Σ_c v1 + Σ_c v2)`.

    (Channels are correlated, so the variance of the sum is approximated by the sum of
    the variances: only for the picture, not for the test.)
    """
    v = v1.sum(axis=-1) + v2.sum(axis=-1)
    d = m1.sum(axis=-1) - m2.sum(axis=-1)
    return np.where(v > 0, d / np.sqrt(np.where(v > 0, v, 1.0)), 0.0)


def z_map(rows, label, shape) -> np.ndarray:
    """The GRID x GRID map of max |z| over channels of one comparison."""
    out = np.zeros((GRID, GRID))
    for r in rows:
        if r["comparison"] == label and r["region"].startswith("grid_"):
            _, gy, gx = r["region"].split("_")
            out[int(gy), int(gx)] = max(out[int(gy), int(gx)], abs(r["z"]))
    return np.kron(out, np.ones((shape[0] // GRID, shape[1] // GRID)))


def print_table(rows, label, peer: str = "mitsuba") -> None:
    """The named regions of one comparison, and a summary of its grid.

    `peer`: the other renderer's column in `rows` (`validate_luxcore` names it "luxcore").
    """
    print(f"\n== {label} ==")
    print(
        f"{'region':14s} {'px':>5s} {'ch':2s} {'mcrender':>10s} {'±se':>8s} "
        f"{peer:>10s} {'±se':>8s} {'z':>7s}"
    )
    for r in rows:
        if r["comparison"] == label and not r["region"].startswith("grid_"):
            print(
                f"{r['region']:14s} {r['pixels']:5d} {r['channel']:2s} {r['mcrender']:10.5f} "
                f"{r['mcrender_se']:8.5f} {r[peer]:10.5f} {r[peer + '_se']:8.5f} "
                f"{r['z']:7.2f}"
            )
    grid = [r for r in rows if r["comparison"] == label and r["region"].startswith("grid_")]
    zs = np.array([r["z"] for r in grid])
    worst = max(grid, key=lambda r: abs(r["z"]))
    print(
        f"grid {GRID}x{GRID} x RGB: {len(zs)} z-scores, mean z {zs.mean():+.2f}, "
        f"rms z {np.sqrt(np.mean(zs**2)):.2f}, max |z| {abs(worst['z']):.2f} "
        f"({worst['region']} {worst['channel']})"
    )
    ok = all(r["passed"] for r in rows if r["comparison"] == label)
    print(f"{label}: {'PASS' if ok else 'FAIL'} (|z| < {Z_THRESHOLD} in every region)")


def _srgb(x):
    return linear_to_srgb(np.clip(x, 0.0, 1.0))


def write_figure(path, panels, rows) -> None:
    """Per comparison: mcrender, Mitsuba (sRGB), the per-pixel z and the region z-map."""
    fig, axes = plt.subplots(len(panels), 4, figsize=(12, 3 * len(panels)), squeeze=False)
    for ax_row, (label, a, b, zpix) in zip(axes, panels, strict=True):
        ax_row[0].imshow(_srgb(a))
        ax_row[0].set_title(f"mcrender\n{label}", fontsize=8)
        ax_row[1].imshow(_srgb(b))
        ax_row[1].set_title("Mitsuba 3", fontsize=8)
        zp = ax_row[2].imshow(zpix, vmin=-Z_THRESHOLD, vmax=Z_THRESHOLD, cmap="RdBu_r")
        ax_row[2].set_title("per-pixel z of R+G+B (picture only)", fontsize=8)
        fig.colorbar(zp, ax=ax_row[2], fraction=0.046)
        im = ax_row[3].imshow(z_map(rows, label, a.shape), vmin=0, vmax=Z_THRESHOLD, cmap="magma")
        ax_row[3].set_title("max |z| per region (RGB)", fontsize=8)
        fig.colorbar(im, ax=ax_row[3], fraction=0.046)
        for ax in ax_row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _write_csv(path, rows) -> None:
    import csv

    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="32 x 32, few samples")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0, help="mcrender's jax.random key")
    parser.add_argument("--size", type=int, default=64, help="image width = height")
    parser.add_argument("--spp", type=int, default=256, help="mcrender samples per pixel")
    parser.add_argument("--mitsuba-spp", type=int, default=4096, help="Mitsuba spp in all")
    parser.add_argument("--mitsuba-seeds", type=int, default=32, help="independent renders")
    parser.add_argument("--sweep-spp", type=int, default=128, help="spp of the depth sweep")
    parser.add_argument(
        "--xml",
        action="store_true",
        help="compare the hand-written Mitsuba files of tests/data/mitsuba instead",
    )
    parser.add_argument(
        "--light",
        action="store_true",
        help="compare mcrender's LightTracer with Mitsuba's ptracer instead",
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.size, args.spp, args.mitsuba_spp, args.mitsuba_seeds = 32, 64, 256, 16
        args.sweep_spp = 16
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def main(argv=None) -> bool:
    """Run the comparisons; print tables; write CSV + PNG. **Returns:** whether all passed."""
    args = parse_args(argv)
    mi = _mitsuba.setup()
    if args.xml:
        print(
            f"Mitsuba files {', '.join(XML_SCENES)} at {args.size}x{args.size}, "
            f"{jax.devices()[0].device_kind}, Mitsuba {mi.__version__} {_mitsuba.VARIANT}"
        )
        rows, panels, labels = xml_comparisons(args, mi)
        return _report(args, rows, panels, labels, "validate_mitsuba_xml")
    scene = cornell_box((args.size, args.size))
    masks = region_masks(scene)
    if args.light:
        print(
            f"Cornell box {args.size}x{args.size}, light tracing, "
            f"{jax.devices()[0].device_kind}, Mitsuba {mi.__version__} {_mitsuba.VARIANT}"
        )
        rows, panels, labels = light_comparisons(args, mi, scene, masks)
        return _report(args, rows, panels, labels, "validate_mitsuba_light")
    configs = [(f"depth {d}, no roulette", d, False, args.sweep_spp) for d in (1, 2, 3)]
    configs += [
        ("depth 8, no roulette", 8, False, args.spp),
        ("depth 8, roulette", 8, True, args.spp),
    ]
    rows, panels = [], []
    print(
        f"Cornell box {args.size}x{args.size}, {jax.devices()[0].device_kind}, "
        f"Mitsuba {mi.__version__} {_mitsuba.VARIANT}"
    )
    for index, (label, depth, roulette, spp) in enumerate(configs):
        # Independent random numbers for every comparison (keys and seeds not shared).
        integrator, mi_depth, mi_rr = path_tracer(depth, roulette)
        mc_img, mc_var, result = render_mcrender(scene, integrator, spp, args.seed + index)
        mi_spp = args.mitsuba_spp * spp // args.spp
        mi_img, mi_var, mi_seconds = render_mitsuba(
            mi, scene, mi_depth, mi_rr, mi_spp, args.mitsuba_seeds, 1000 * (args.seed + index)
        )
        print(
            f"{label}: mcrender {spp} spp {result.seconds:.1f} s (+{result.compile_seconds:.1f} s "
            f"compile); Mitsuba max_depth={mi_depth} rr_depth={mi_rr}, {args.mitsuba_seeds} x "
            f"{max(1, mi_spp // args.mitsuba_seeds)} spp {mi_seconds:.1f} s"
        )
        rows += compare(label, masks, (mc_img, mc_var), (mi_img, mi_var))
        panels.append((label, mc_img, mi_img, pixel_z(mc_img, mc_var, mi_img, mi_var)))
    return _report(args, rows, panels, [label for label, *_ in configs], "validate_mitsuba")


def _report(args, rows, panels, labels, stem: str) -> bool:
    """Print each comparison's table, write `stem.csv` and `stem.png`; whether all passed."""
    for label in labels:
        print_table(rows, label)
    _write_csv(args.out / f"{stem}.csv", rows)
    write_figure(args.out / f"{stem}.png", panels, rows)
    passed = all(r["passed"] for r in rows)
    print(f"\noverall: {'PASS' if passed else 'FAIL'}; wrote {args.out}/{stem}.csv, .png")
    return passed


if __name__ == "__main__":
    sys.exit(0 if main() else 1)

r"""Validate BDPT against LuxCoreRender: `BIDIRCPU`'s images vs mcrender's, region by region.

    python benchmarks/validate_luxcore.py [--quick] [--out results/] [--seed 0]
        [--size 64] [--depths 8] [--renders 16] [--spp 256] [--lux-spp 256]
        [--scenes box,spheres]

Needs LuxCoreRender's Python module (`.venv/bin/pip install pyluxcore`, tested 2.11.2), a
benchmark dependency only. The scenes are built by mcrender (`scenes.cornell_box`;
`scenes.cornell_spheres`: the box with a mirror and a glass sphere) and translated for
LuxCore by `benchmarks/_luxcore.py` (its docstring gives every mapping). mcrender runs
`BidirectionalPathTracer(max_depth=D, rr=None, heuristic="power")`, LuxCore `BIDIRCPU`
(power heuristic too), roulette off in both, 2 native threads, no clamping (`BIDIRCPU`
has none), no denoiser, box filter of one pixel. This checks that the two renderers draw
*the same image* before `benchmarks/bdpt.py` times them against each other. Images are
compared in **linear** RGB.

**Depth: the conventions cannot be matched exactly at a finite depth.** mcrender's
`max_depth = D` keeps every strategy `(s, t)` of every path of at most `D` segments and
nothing else (the truncated series `Σ_{k≤D} T^{k-1} L_e`). LuxCore's `path.maxdepth = E`
and `light.maxdepth = L` bound *each subpath* (LuxCore 2.11, `bidircputhread.cpp`): it
traces eye vertices `z_1 … z_E` and light vertices `y_1 … y_L` (the light point `y_0`
is not stored), and at every eye vertex `z_i` adds the emitter hit (`s = 0`, a path of
`i` segments), next-event estimation (`i + 1` segments) and a connection to every light
vertex `y_j` (`i + j + 1` segments); every `y_j` is also connected to the lens (`j + 1`
segments). No condition on the total length, and its MIS weights (Georgiev's recursive
`dVCM`/`dVC`) assume every strategy of the path exists. So a path of `k` segments is made
by all its strategies iff `k ≤ min(E, L + 1)`, and paths of `min(E, L + 1) < k ≤ E + L + 1`
segments are added with only some of their strategies, whose weights sum to less than 1.
(The strategy `(1, 1)`, the light point seen by the camera, is not used by LuxCore: it
gives the camera's direct hit on an emitter the weight 1; mcrender splats `(1, 1)`.
Both are unbiased for those paths.)

The smallest LuxCore setting with every strategy of every path of `≤ D` segments is
**`E = D`, `L = D − 1`**, used here and in `benchmarks/bdpt.py`: its image is mcrender's
depth-`D` image *plus* a part (non-negative, at most all) of the transport of
`D + 1 … 2D` segments, so it lies between mcrender's depth-`D` and depth-`2D` images.
At `D = 8` on the Cornell box that part is below about 1% of the image (mcrender's
depth-16 image is 0.7–1.1% brighter than its depth-8 one on the walls), which these
tests only just resolve (`benchmarks/RESULTS.md`); `--depths 8,16` adds a row where it
is smaller still.

**Errors from each renderer's own variance.** Both renderers splat light-subpath
connections onto the film, so pixels are correlated and the per-pixel variance does not
give a region's error: each side renders `--renders` (`K`) independent images (mcrender:
`jax.random.fold_in(key, r)`; LuxCore: distinct `renderengine.seed`, SOBOL sampler,
adaptive sampling off), each of `spp / K` samples per pixel. For every region (an 8 x 8
grid of pixel blocks and, by the material the camera ray through each pixel center hits
first, the Cornell box's named parts or the spheres scene's materials) and channel, the
region mean is the mean of the `K` region means and its standard error their spread
(`validate_mitsuba.compare_renders`), and `z = (m1 - m2) / sqrt(se1² + se2²)`. A
comparison **passes** when `|z| < 4` in every region and channel.

Writes `validate_luxcore.csv` (one row per comparison, region and channel) and
`validate_luxcore.png` (both images, the per-pixel z, the region z-map) under `--out`.
"""

import argparse
import csv
import datetime
import os
import pathlib
import subprocess
import sys

import jax
import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
import _luxcore  # noqa: E402
from validate_mitsuba import (  # noqa: E402
    Z_THRESHOLD,
    compare_renders,
    material_masks,
    pixel_z,
    print_table,
    region_masks,
    z_map,
)

from mcrender import scenes  # noqa: E402
from mcrender.image import linear_to_srgb  # noqa: E402
from mcrender.integrators.bdpt import BidirectionalPathTracer  # noqa: E402
from mcrender.render import render, use_cpu_cores  # noqa: E402

SCENES = ("box", "spheres")
"""`--scenes` names: `cornell_box`, `cornell_spheres`."""


def luxcore_depths(max_depth: int) -> tuple[int, int]:
    """`(path.maxdepth, light.maxdepth)`: LuxCore's smallest subpath depths with every
    strategy of every path of `max_depth` segments (module docstring): `(D, D - 1)`
    (LuxCore takes at least 1 for each)."""
    return max_depth, max(max_depth - 1, 1)


def build_scene(name: str, size: int):
    """The mcrender scene `name` at `size`² pixels."""
    if name == "box":
        return scenes.cornell_box((size, size))
    if name == "spheres":
        return scenes.cornell_spheres((size, size))
    raise ValueError(f"Unknown scene {name!r}; choose from {SCENES}.")


def render_mcrender(scene, integrator, spp: int, renders: int, key) -> tuple[np.ndarray, dict]:
    """`renders` independent mcrender images `(K, H, W, 3)` and their timings."""
    images, seconds, compile_s = [], 0.0, 0.0
    for r in range(renders):
        result = render(scene, integrator, spp=spp, key=jax.random.fold_in(key, r))
        images.append(result.image.astype(np.float64))
        seconds += result.seconds
        compile_s += result.compile_seconds
    return np.stack(images), dict(seconds=seconds, compile_seconds=compile_s)


def render_luxcore(lux_scene, spp: int, renders: int, first_seed: int, depths):
    """`renders` independent LuxCore `BIDIRCPU` images `(K, H, W, 3)` and their timings."""
    images, seconds, spps = [], 0.0, []
    eye_depth, light_depth = depths
    for r in range(renders):
        result = _luxcore.render(
            lux_scene,
            "BIDIRCPU",
            spp=spp,
            seed=first_seed + r,
            eye_depth=eye_depth,
            light_depth=light_depth,
            rr_depth=None,
        )
        images.append(result.image)
        seconds += result.wall
        spps.append(result.spp)
    return np.stack(images), dict(seconds=seconds, spp=float(np.mean(spps)))


def compare(label: str, masks, mc_images, lx_images) -> list[dict]:
    """One row per region and channel (`compare_renders`), LuxCore's columns so named."""
    rows = compare_renders(label, masks, mc_images, lx_images)
    for row in rows:
        row["luxcore"] = row.pop("mitsuba")
        row["luxcore_se"] = row.pop("mitsuba_se")
        row["passed"] = row.pop("passed")
    return rows


def summary(rows, label: str) -> dict:
    """Max |z| (where), rms z, whole-image R relative difference, pass, for one label."""
    mine = [r for r in rows if r["comparison"] == label]
    worst = max(mine, key=lambda r: abs(r["z"]))
    zs = np.array([r["z"] for r in mine])
    return dict(
        count=len(mine),
        max_abs_z=abs(worst["z"]),
        worst=f"{worst['region']} {worst['channel']}",
        rms_z=float(np.sqrt(np.mean(zs**2))),
        passed=all(r["passed"] for r in mine),
    )


def write_figure(path, panels, rows) -> None:
    """Per comparison: both images, the per-pixel z and the region z-map, drawn by a child.

    The child process (`draw_figure`) never loads pyluxcore, whose malloc proxy aborts
    matplotlib's text rendering (`_luxcore`'s docstring).
    """
    data = path.with_suffix(".npz")
    arrays = {}
    for i, (label, a, b, zpix) in enumerate(panels):
        arrays[f"label_{i}"] = np.array(label)
        arrays[f"mcrender_{i}"], arrays[f"luxcore_{i}"] = a, b
        arrays[f"zpix_{i}"], arrays[f"zmap_{i}"] = zpix, z_map(rows, label, a.shape)
    np.savez_compressed(data, count=len(panels), **arrays)
    subprocess.run([sys.executable, __file__, "--draw", str(data), str(path)], check=True)


def draw_figure(data: pathlib.Path, path: pathlib.Path) -> None:
    """`write_figure`'s child: the figure from the `.npz` it wrote."""
    import matplotlib.pyplot as plt

    f = np.load(data)
    count = int(f["count"])
    fig, axes = plt.subplots(count, 4, figsize=(12, 3 * count), squeeze=False)
    for i, ax_row in enumerate(axes):
        a, b = f[f"mcrender_{i}"], f[f"luxcore_{i}"]
        ax_row[0].imshow(linear_to_srgb(np.clip(a, 0.0, 1.0)))
        label = str(f[f"label_{i}"]).replace(" vs ", "\nvs ")
        ax_row[0].set_title(f"mcrender {label}", fontsize=6)
        ax_row[1].imshow(linear_to_srgb(np.clip(b, 0.0, 1.0)))
        ax_row[1].set_title("LuxCore BIDIRCPU", fontsize=7)
        zp = ax_row[2].imshow(f[f"zpix_{i}"], vmin=-Z_THRESHOLD, vmax=Z_THRESHOLD, cmap="RdBu_r")
        ax_row[2].set_title("per-pixel z of R+G+B (picture only)", fontsize=7)
        fig.colorbar(zp, ax=ax_row[2], fraction=0.046)
        zm = ax_row[3].imshow(f[f"zmap_{i}"], vmin=0, vmax=Z_THRESHOLD, cmap="magma")
        ax_row[3].set_title("max |z| per grid block (RGB)", fontsize=7)
        fig.colorbar(zm, ax=ax_row[3], fraction=0.046)
        for ax in ax_row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def parse_args(argv):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="32 x 32, fewer samples")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0, help="mcrender key and LuxCore seed base")
    parser.add_argument("--size", type=int, default=64, help="image width = height")
    parser.add_argument("--depths", default="8", help="comma-separated max depths D")
    parser.add_argument("--renders", type=int, default=16, help="independent renders per side")
    parser.add_argument("--spp", type=int, default=256, help="mcrender spp in all (K renders)")
    parser.add_argument("--lux-spp", type=int, default=256, help="LuxCore spp in all")
    parser.add_argument("--scenes", default=",".join(SCENES), help="comma-separated subset")
    parser.add_argument(
        "--cpu-devices", type=int, default=None, help="JAX CPU devices (default: every core)"
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.size, args.spp, args.lux_spp = 32, 128, 128
    args.depths = [int(d) for d in args.depths.split(",") if d]
    args.scenes = [s for s in args.scenes.split(",") if s]
    for s in args.scenes:
        if s not in SCENES:
            parser.error(f"unknown scene {s!r}; choose from {', '.join(SCENES)}")
    if args.renders < 2:
        parser.error("--renders must be at least 2 (the region errors are their spread)")
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def main(argv=None) -> bool:
    """Run every comparison; print tables; write CSV + PNG. **Returns:** all passed."""
    args = parse_args(argv)
    devices = use_cpu_cores(args.cpu_devices)
    lux = _luxcore.setup()
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(
        f"{datetime.datetime.now(datetime.UTC):%Y-%m-%d %H:%M} UTC, load average {load}; "
        f"mcrender jax {jax.__version__} on {devices} CPU devices; LuxCore {lux.Version()} "
        f"(2 threads); {args.size}x{args.size}, {args.renders} renders per side"
    )
    k = args.renders
    per, lux_per = max(1, args.spp // k), max(1, args.lux_spp // k)
    rows, panels, labels = [], [], []
    for index, name in enumerate(args.scenes):
        scene = build_scene(name, args.size)
        lux_scene = _luxcore.to_luxcore(scene, lux)
        masks = region_masks(scene) if name == "box" else material_masks(scene)
        for d_index, depth in enumerate(args.depths):
            depths = luxcore_depths(depth)
            label = (
                f"{name}: BDPT max_depth={depth} vs BIDIRCPU path.maxdepth={depths[0]}, "
                f"light.maxdepth={depths[1]}"
            )
            integrator = BidirectionalPathTracer(max_depth=depth, rr=None, heuristic="power")
            key = jax.random.key(args.seed + 100 * index + d_index)
            mc, mc_t = render_mcrender(scene, integrator, per, k, key)
            first_seed = 1000 * (args.seed + 1) + 100 * index + 10 * d_index
            lx, lx_t = render_luxcore(lux_scene, lux_per, k, first_seed, depths)
            print(
                f"{label}: mcrender {k} x {per} spp {mc_t['seconds']:.1f} s "
                f"(+{mc_t['compile_seconds']:.1f} s compile); LuxCore {k} x "
                f"{lx_t['spp']:.1f} spp {lx_t['seconds']:.1f} s"
            )
            rows += compare(label, masks, mc, lx)
            m1, v1 = mc.mean(axis=0), mc.var(axis=0, ddof=1) / k
            m2, v2 = lx.mean(axis=0), lx.var(axis=0, ddof=1) / k
            panels.append((label, m1, m2, pixel_z(m1, v1, m2, v2)))
            labels.append(label)
    for label in labels:
        print_table(rows, label, peer="luxcore")
    with open(args.out / "validate_luxcore.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    write_figure(args.out / "validate_luxcore.png", panels, rows)
    print("\nsummary")
    for label in labels:
        s = summary(rows, label)
        verdict = "PASS" if s["passed"] else "FAIL"
        print(
            f"  {label}: max |z| {s['max_abs_z']:.2f} ({s['worst']}), rms z "
            f"{s['rms_z']:.2f}, {verdict}"
        )
    passed = all(r["passed"] for r in rows)
    print(f"wrote {args.out}/validate_luxcore.csv, .png")
    return passed


if __name__ == "__main__":
    if sys.argv[1:2] == ["--draw"]:
        draw_figure(pathlib.Path(sys.argv[2]), pathlib.Path(sys.argv[3]))
    else:
        _luxcore.exit(0 if main() else 1)

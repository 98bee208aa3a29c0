r"""Veach's classic: light sampling vs BSDF sampling vs MIS for direct illumination.

Four plates, from diffuse to nearly mirror-like (modified Phong, exponents 20, 200 and
2000; the "diffuse" plate is the same model with `ks = 0`, i.e. Lambertian), reflect two
square lights of **equal power** `Φ = π A L_e`: a small bright one (side 0.08,
`L_e = 500`) and a large dim one (side 0.8, `L_e = 5`). Each plate is tilted so that the
lights' reflections face the camera. The direct light reflected at a plate point,

    L_r(x, w_o) = ∫ L_e(y) f(w_i, w_o) cos θ_i dw_i,

is estimated in the two parametrizations of the reflection equation:

- **area** (`light`): a light chosen by power, a point uniform on it, `p_A = P(l) / A`
  converted to solid angle by `d² / cos θ'`: good when the light is small compared with
  the BRDF lobe (diffuse plate, small light), bad when the lobe is narrow and the light
  large (most light samples land where `f ≈ 0`);
- **solid angle** (`bsdf`: the BRDF's own sampling; `cosine`: cosine-weighted whatever
  the BRDF): good for narrow lobes, hopeless for small lights on rough plates;
- **MIS** (`mis`, power heuristic): one sample of each, weighted; never far from the
  better of the two, everywhere in the image.

    python experiments/direct_sampling.py [--quick] [--out results]

writes

- `direct_sampling_images.png`: the image of every strategy at the same samples per
  pixel, with the eight chosen points marked;
- `direct_sampling.png`: the variance of the N-sample estimate vs N at four of the chosen
  points (the highlight of each light on each plate), the per-sample variance of every
  strategy at all eight, and the efficiency `1 / (variance × time per sample)`;
- `direct_sampling.csv`: one row per (point, strategy, N) with the mean, the variance of
  the N-sample mean over independent trials, the per-sample variance (from all the
  trials' samples), the time per sample and the efficiency.

What it shows (per-sample variance, `--quick`, 2^16 samples per point): on the sharp
plate under the large light BSDF sampling beats light sampling about 600x; on the
diffuse plate light sampling beats BSDF sampling by over 10^4x (BSDF sampling rarely
finds a light, and the small one almost never, so its sample variance there is itself
noisy); MIS (power heuristic) stays within about 2x of the better of the two at every
point while each single technique is more than 100x worse than MIS somewhere. Cosine
sampling equals BSDF sampling on the diffuse plate and is worst everywhere else.

Times are those of the image renders (`RenderResult.seconds`: jitted chunks, blocked
on, compilation excluded) per camera sample; a MIS sample costs one light and one
BSDF sample, so efficiency, not variance alone, is the fair comparison.
"""

import sys

import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from _common import parse_args, write_csv  # noqa: E402

from mcrender.bsdf import ModifiedPhong  # noqa: E402
from mcrender.camera import Camera  # noqa: E402
from mcrender.image import tonemap  # noqa: E402
from mcrender.integrators.direct import (  # noqa: E402
    STRATEGIES,
    DirectLighting,
    estimate_point_strategies,
)
from mcrender.render import render  # noqa: E402
from mcrender.scene import Mesh, Scene  # noqa: E402

EYE = np.array([0.0, 2.6, 7.0])
LOOK_AT = np.array([0.0, 1.2, 0.0])
LIGHT_ROW = np.array([0.0, 3.6, -3.0])  # the plates reflect this point towards the eye
LIGHTS = {  # name: (center, side, radiance); equal power pi * side^2 * L_e
    "small": (np.array([-1.1, 3.6, -3.0]), 0.08, 500.0),
    "large": (np.array([1.1, 3.6, -3.0]), 0.8, 5.0),
}
PLATES = {  # name: (center, material)
    "diffuse": (np.array([0.0, 0.0, 2.2]), ModifiedPhong(kd=0.5, ks=0.0, exponent=1.0)),
    "glossy": (np.array([0.0, 0.3, 1.1]), ModifiedPhong(kd=0.1, ks=0.6, exponent=20.0)),
    "shiny": (np.array([0.0, 0.6, 0.0]), ModifiedPhong(kd=0.05, ks=0.7, exponent=200.0)),
    "sharp": (np.array([0.0, 0.9, -1.1]), ModifiedPhong(kd=0.02, ks=0.75, exponent=2000.0)),
}
PLATE_WIDTH, PLATE_DEPTH = 3.6, 0.8  # spaced so that no plate shadows another
EXPOSURE = 4.0
COLORS = {"light": "C0", "bsdf": "C1", "cosine": "C2", "mis": "C3"}
LABELS = {
    "light": "light (area)",
    "bsdf": "BSDF (solid angle)",
    "cosine": "cosine (solid angle)",
    "mis": "MIS (power)",
}


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def _rectangle(center, normal, u_axis, half_u, half_v):
    """Two triangles of the rectangle `center ± half_u u ± half_v v`, facing `normal`."""
    normal = _unit(normal)
    u = _unit(u_axis - np.dot(u_axis, normal) * normal)
    v = np.cross(normal, u)
    corners = [
        center + a * half_u * u + b * half_v * v for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))
    ]
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    if np.dot(np.cross(corners[1] - corners[0], corners[2] - corners[0]), normal) < 0:
        faces = faces[:, ::-1]
    return np.asarray(corners), faces


def plate_normal(center) -> np.ndarray:
    """The half vector between the eye and the light row: the plate mirrors one into the other."""
    return _unit(_unit(EYE - center) + _unit(LIGHT_ROW - center))


def build_scene(resolution) -> Scene:
    meshes = []
    for name, (center, material) in PLATES.items():
        v, f = _rectangle(
            center, plate_normal(center), np.array([1.0, 0, 0]), PLATE_WIDTH / 2, PLATE_DEPTH / 2
        )
        meshes.append(Mesh(v, f, material=material, name=name))
    aim = np.mean([c for c, _ in PLATES.values()], axis=0)
    for name, (center, side, radiance) in LIGHTS.items():
        v, f = _rectangle(center, aim - center, np.array([1.0, 0, 0]), side / 2, side / 2)
        meshes.append(
            Mesh(v, f, material=ModifiedPhong(0.0, 0.0, 1.0), emission=radiance, name=name)
        )
    camera = Camera.look_at(eye=EYE, target=LOOK_AT, fov=44.0, resolution=resolution)
    return Scene.from_meshes(meshes, camera=camera, name="veach_plates")


def highlight(plate: str, light: str) -> np.ndarray:
    """The point of `plate` that mirrors the center of `light` into the eye.

    Reflect the eye about the plate's plane; the segment from the mirrored eye to the
    light crosses the plane at the highlight.
    """
    center, _ = PLATES[plate]
    n = plate_normal(center)
    eye_m = EYE - 2.0 * np.dot(EYE - center, n) * n
    target = LIGHTS[light][0]
    t = np.dot(center - eye_m, n) / np.dot(target - eye_m, n)
    return eye_m + t * (target - eye_m)


def point_variances(scene, key, trials: int, n_max: int):
    """Per point and strategy: the N-sample estimate's variance over trials, for N = 1..n_max."""
    counts = [2**k for k in range(int(np.log2(n_max)) + 1)]
    out = {}
    for i, plate in enumerate(PLATES):
        for j, light in enumerate(LIGHTS):
            x = highlight(plate, light)
            samples = estimate_point_strategies(
                scene,
                x,
                plate_normal(PLATES[plate][0]),
                _unit(EYE - x),
                PLATES[plate][1],
                key=jax.random.fold_in(key, 2 * i + j),
                num_samples=trials * n_max,
            )
            point = {}
            for strategy, values in samples.items():
                y = np.asarray(values, np.float64)[:, 1].reshape(trials, n_max)  # green
                point[strategy] = dict(
                    N=np.asarray(counts),
                    mean=np.array([y[:, :n].mean() for n in counts]),
                    variance=np.array([y[:, :n].mean(axis=1).var(ddof=1) for n in counts]),
                    per_sample=float(y.var(ddof=1)),
                )
            out[f"{plate}/{light}"] = point
    return out


def render_all(scene, key, spp: int, repeats: int):
    """The image of every strategy at `spp`, and its time per camera sample (best of `repeats`).

    Renders after the first reuse the compiled chunk, so their time is pure sampling.
    """
    width, height = scene.camera.resolution
    results = {}
    for strategy in STRATEGIES:
        runs = [
            render(scene, DirectLighting(strategy=strategy), spp=spp, key=key)
            for _ in range(repeats)
        ]
        results[strategy] = dict(
            image=runs[0].image,
            seconds_per_sample=min(r.seconds for r in runs) / (spp * width * height),
            compile_seconds=runs[0].compile_seconds,
        )
    return results


def main(argv=None):
    args = parse_args(__doc__.splitlines()[0], argv)
    if args.quick:
        resolution, spp, trials, n_max = (120, 80), 4, 256, 256
    else:
        resolution, spp, trials, n_max = (480, 320), 16, 512, 2048
    scene = build_scene(resolution)
    key = jax.random.key(args.seed)
    images = render_all(scene, jax.random.fold_in(key, 0), spp, repeats=2 if args.quick else 3)
    points = point_variances(scene, jax.random.fold_in(key, 1), trials, n_max)

    rows = []
    for name, point in points.items():
        for strategy in STRATEGIES:
            c, t = point[strategy], images[strategy]["seconds_per_sample"]
            for n, mean, var in zip(c["N"], c["mean"], c["variance"], strict=True):
                rows.append(
                    dict(
                        point=name,
                        strategy=strategy,
                        N=int(n),
                        mean=mean,
                        variance=var,
                        per_sample_variance=c["per_sample"],
                        seconds_per_sample=t,
                        efficiency=_efficiency(c["per_sample"], t),
                    )
                )
    write_csv(args.out / "direct_sampling.csv", rows)
    plot_images(scene, images, spp, args.out / "direct_sampling_images.png")
    plot_variance(points, images, args.out / "direct_sampling.png")

    print(f"per-sample variance (green) at the highlights, {trials * n_max} samples each:")
    print(f"{'point':16s}" + "".join(f"{s:>12s}" for s in STRATEGIES))
    for name, point in points.items():
        print(f"{name:16s}" + "".join(f"{point[s]['per_sample']:12.3e}" for s in STRATEGIES))
    times = [images[s]["seconds_per_sample"] for s in STRATEGIES]
    print(f"{'s / sample':16s}" + "".join(f"{t:12.3e}" for t in times))
    variance = {name: {s: point[s]["per_sample"] for s in point} for name, point in points.items()}
    return {"variance": variance, "images": images, "points": points}


def _efficiency(variance: float, seconds: float) -> float:
    """`1 / (variance × seconds per sample)`; NaN where either is 0 (nothing measured)."""
    return 1.0 / (variance * seconds) if variance > 0 and seconds > 0 else float("nan")


def _point_names():
    return [f"{plate}/{light}" for plate in PLATES for light in LIGHTS]


def plot_images(scene, images, spp, path):
    """The image of every strategy at equal samples per pixel, chosen points marked."""
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.6), constrained_layout=True)
    marks = []
    for name in _point_names():
        p = jnp.asarray(highlight(*name.split("/")), jnp.float32)
        marks.append((name, np.asarray(scene.camera.project(p)[0])))
    for ax, (strategy, im) in zip(axes.ravel(), images.items(), strict=True):
        ax.imshow(tonemap(im["image"], EXPOSURE), interpolation="nearest")
        ax.set_title(f"{LABELS[strategy]}: {spp} samples per pixel", fontsize=11)
        for _, (x, y) in marks:
            ax.plot(x, y, "o", mfc="none", mec="cyan", ms=7, mew=0.8, alpha=0.7)
        ax.set_xticks([])
        ax.set_yticks([])
    for name, (x, y) in marks:
        axes[0, 0].annotate(
            name,
            (x, y),
            color="cyan",
            fontsize=7,
            xytext=(0, 7),
            textcoords="offset points",
            ha="center",
            bbox=dict(facecolor="black", alpha=0.6, pad=0.5, lw=0),
        )
    fig.suptitle(
        "Direct lighting of Veach's plates (diffuse in front, sharp at the back) by a small "
        "bright and a large dim light of equal power.\nLight sampling fails on the sharp "
        "plates under the large light; BSDF and cosine sampling fail on the rough plates\n"
        "under the small light; MIS works everywhere. Circles: the points of "
        "direct_sampling.png.",
        fontsize=10,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_variance(points, images, path):
    featured = ["diffuse/small", "shiny/large", "sharp/small", "sharp/large"]
    fig = plt.figure(figsize=(15, 8.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 4)
    for k, name in enumerate(featured):
        ax = fig.add_subplot(grid[0, k])
        for strategy in STRATEGIES:
            c = points[name][strategy]
            shown = np.where(c["variance"] > 0, c["variance"], np.nan)  # log axes: no zeros
            ax.loglog(c["N"], shown, "o", ms=4, color=COLORS[strategy], label=LABELS[strategy])
            ax.loglog(c["N"], c["per_sample"] / c["N"], "-", lw=1, color=COLORS[strategy])
        ax.set(title=f"{name}: Var[estimate] vs N", xlabel="N (samples per estimate)")
        ax.grid(True, which="both", alpha=0.3)
        if k == 0:
            ax.set_ylabel("variance of the N-sample mean")
            ax.text(
                0.97,
                0.62,
                "here light = MIS and BSDF = cosine\n\ndots: variance over trials\n(too low "
                "where rare large\nsamples are not yet drawn)\nlines: σ²/N from all samples",
                transform=ax.transAxes,
                ha="right",
                va="top",
                fontsize=7,
                bbox=dict(facecolor="white", alpha=0.8, lw=0.5),
            )
    names = list(points)
    x = np.arange(len(names))
    width = 0.2
    ax_var = fig.add_subplot(grid[1, :2])
    ax_eff = fig.add_subplot(grid[1, 2:])
    for j, strategy in enumerate(STRATEGIES):
        var = np.array([points[p][strategy]["per_sample"] for p in names])
        t = images[strategy]["seconds_per_sample"]
        eff = [_efficiency(v, t) for v in var]
        offset = x + (j - 1.5) * width
        ax_var.bar(offset, var, width, color=COLORS[strategy], label=LABELS[strategy])
        ax_eff.bar(offset, eff, width, color=COLORS[strategy], label=LABELS[strategy])
    for ax, title in (
        (
            ax_var,
            "variance σ² of one sample at each point (lower is better; on the diffuse plate "
            "BSDF sampling is cosine sampling)",
        ),
        (
            ax_eff,
            "efficiency 1 / (variance × seconds per camera sample of the images) "
            "(higher is better)",
        ),
    ):
        ax.set_yscale("log")
        ax.set_xticks(x, names, rotation=25, fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(True, axis="y", which="both", alpha=0.3)
        ax.set_xlabel("plate / light: the highlight of that light on that plate")
    ax_var.legend(fontsize=8, title="colors of every panel", title_fontsize=8)
    fig.suptitle(
        "Light vs BSDF vs cosine vs MIS sampling at the highlights of Veach's plates "
        "(one sample = one light sample, one BSDF sample, or one of each for MIS)",
        fontsize=11,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()

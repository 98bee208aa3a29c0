r"""Ambient occlusion three ways: uniform sphere, uniform hemisphere, cosine-weighted.

The three estimators of L_ao(x) = (1/π) ∫ max(n·ω, 0) V(x, ω) dω (mcrender.integrators.ao)
sample ω from p = 1/(4π), 1/(2π) and cos θ/π and average f/p = 4 cos⁺ V, 2 cos V and V.
All are unbiased; their variances differ:

    Var_sphere = 2 B - A²,   Var_hemisphere = B - A²,   Var_cosine = A (1 - A),
    with A = L_ao and B = (2/π) ∫ cos² θ V dω (the hemisphere's second moment).

So the sphere always loses to the hemisphere (it wastes half its rays below the
horizon), and the cosine beats the hemisphere when B > A: always where the blocked
directions lie near the horizon (cos θ < 1/2), not necessarily when the zenith is
blocked. Where nothing occludes (V = 1) the cosine estimator has zero variance.

Points on mcrender.scenes.ao_scene() (the ground y = 0, normal +y):

- open:   the top of the pillar (1.5, 2, -0.4): nothing is above y = 2, V = 1
          over the whole hemisphere; A = 1, variances 5/3, 1/3, 0.
- ground: (-2.8, 0, 2.4): every object seen from here lies below 30 deg of
          elevation (cos θ < 1/2), so B - A > 1/3 (see tests/test_ao.py).
- slot:   (0.85, 0, -0.5), between the cube and the pillar: A ≈ 0.63.

    python experiments/ao_estimators.py [--quick] [--out results]

writes results/ao_estimators.csv (point, estimator, N, mean, variance: the mean of
all samples and the variance of the N-sample estimate, measured over the disjoint
blocks of N of M independent samples), results/ao_estimators.png (variance vs N,
log-log, with the 1/N line) and results/ao_images.png (AO images at equal N).

The images are made with the library's batched point query: one camera ray through
each pixel center, its first hit, and `estimate_point` at the hits with the normal
flipped towards the viewer (miss: 0), the estimator `AmbientOcclusion` computes per
camera sample. (`render(scene, AmbientOcclusion(e, N), spp=1)` gives the same
estimator with pixel antialiasing; its vmapped ray traversal takes about 30 s to
compile for this scene, the batched one a few seconds.)
"""

import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from _common import parse_args, write_csv  # noqa: E402

from mcrender.frame import dot  # noqa: E402
from mcrender.integrators.ao import ESTIMATORS, estimate_point  # noqa: E402
from mcrender.scenes import ao_scene  # noqa: E402

UP = (0.0, 1.0, 0.0)
POINTS = {
    "open": (1.5, 2.0, -0.4),
    "ground": (-2.8, 0.0, 2.4),
    "slot": (0.85, 0.0, -0.5),
}
"""Query points on ao_scene(), all with normal +y (module docstring)."""

QUICK_SAMPLES = 4096
"""Samples per (point, estimator) with --quick (tests/test_ao.py uses the same count)."""

ZERO_FLOOR = 1e-6
"""Where an exactly-zero variance is drawn on the log axis."""

OPEN_VARIANCE = {"sphere": "5/3", "hemisphere": "1/3", "cosine": "0"}
"""The closed-form per-sample variances where V = 1 (mcrender.integrators.ao)."""

COLORS = {"sphere": "tab:red", "hemisphere": "tab:orange", "cosine": "tab:blue"}


def block_variances(samples: np.ndarray, counts) -> tuple[np.ndarray, np.ndarray]:
    """Variance of the N-sample mean over the `M / N` disjoint blocks of N samples.

    The blocks are independent trials (the samples are i.i.d.), so
    `Var[Î_N] = σ²/N` is estimated from every sample at every N.

    **Returns:** `(N, variance)` as float64 arrays.
    """
    out = []
    for n in counts:
        blocks = samples[: (samples.size // n) * n].reshape(-1, n).mean(axis=1)
        out.append(blocks.var(ddof=1))
    return np.asarray(counts, np.float64), np.asarray(out)


def point_study(key, num_samples: int, counts):
    """CSV rows and curves `{point: {estimator: (N, variance, mean)}}` at the POINTS."""
    scene = ao_scene()
    rows, curves = [], {}
    for p, (name, x) in enumerate(POINTS.items()):
        curves[name] = {}
        for e, estimator in enumerate(ESTIMATORS):
            samples = estimate_point(
                scene,
                jnp.asarray(x),
                jnp.asarray(UP),
                key=jax.random.fold_in(key, 3 * p + e),
                num_samples=num_samples,
                estimator=estimator,
            )
            samples = np.asarray(samples, np.float64)
            n, var = block_variances(samples, counts)
            curves[name][estimator] = (n, var, samples.mean())
            for k in range(n.size):
                rows.append(
                    dict(
                        point=name,
                        estimator=estimator,
                        N=int(n[k]),
                        mean=samples.mean(),
                        variance=var[k],
                    )
                )
    return rows, curves


@eqx.filter_jit
def _first_hits(scene):
    """The first hit of the ray through every pixel center and the normal facing the eye."""
    width, height = scene.camera.resolution
    j, i = jnp.meshgrid(jnp.arange(height), jnp.arange(width), indexing="ij")
    xy = jnp.stack([i, j], axis=-1).reshape(-1, 2).astype(jnp.float32) + 0.5
    origins, directions, _ = jax.vmap(scene.camera.generate_ray)(xy)
    si = scene.intersect(origins, directions)
    facing = (dot(si.wo, si.geometric_normal) >= 0)[:, None]
    return si.hit, si.position, jnp.where(facing, si.shading_normal, -si.shading_normal)


def ao_images(key, resolution, num_samples: int, reference_runs: int):
    """`{estimator: image}` at `num_samples` AO rays per pixel, and a cosine reference.

    The reference averages `reference_runs` independent cosine images (the same
    compiled function), i.e. `reference_runs * num_samples` rays per pixel.
    """
    scene = ao_scene(resolution)
    width, height = resolution
    hit, x, n = _first_hits(scene)
    hit = np.asarray(hit)

    def image(estimator, k):
        values = estimate_point(scene, x, n, key=k, num_samples=num_samples, estimator=estimator)
        ao = np.where(hit, np.asarray(values, np.float64).mean(axis=-1), 0.0)
        return ao.reshape(height, width)

    images = {e: image(e, jax.random.fold_in(key, i)) for i, e in enumerate(ESTIMATORS)}
    runs = [image("cosine", jax.random.fold_in(key, 100 + r)) for r in range(reference_runs)]
    return images, np.mean(runs, axis=0)


def plot_variance(curves, path):
    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 4.6), sharey=True)
    for ax, (point, by_estimator) in zip(axes, curves.items(), strict=True):
        for estimator, (n, var, _) in by_estimator.items():
            zero = var <= 0
            label = f"{estimator}: σ² ≈ {var[0]:.3g}"
            if point == "open":
                label += f" (exact {OPEN_VARIANCE[estimator]})"
            shown = np.where(zero, ZERO_FLOOR, var)
            ax.loglog(n, shown, "o-", ms=3, color=COLORS[estimator], label=label)
            if np.all(zero):
                ax.annotate(
                    "Var = 0 exactly (drawn at the floor 1e-6):\nevery sample is V = 1",
                    (n[-1], ZERO_FLOOR),
                    xytext=(0, 8),
                    textcoords="offset points",
                    ha="right",
                    color=COLORS[estimator],
                    fontsize=8,
                )
        n = by_estimator["sphere"][0]
        top = 3 * max(v[1][0] for v in by_estimator.values())
        ax.loglog(n, top * n[0] / n, "k--", lw=0.8, label="slope -1 (∝ 1/N)")
        mean = by_estimator["cosine"][2]
        ax.set_title(f"{point} point {POINTS[point]}: L_ao ≈ {mean:.3f}", fontsize=10)
        ax.set_xlabel("N (AO rays per estimate)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[0].set_ylabel("Var[N-ray estimate of L_ao] = σ² / N")
    axes[0].set_ylim(ZERO_FLOOR / 3, 3e3)
    fig.suptitle(
        "Ambient occlusion: variance vs N for the sphere, hemisphere and cosine pdfs "
        "(normal +y on ao_scene())"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_images(images, reference, num_samples: int, reference_rays: int, path):
    panels = list(images.items()) + [("reference (cosine)", reference)]
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 4.0))
    for ax, (name, img) in zip(axes, panels, strict=True):
        ax.imshow(np.clip(img, 0.0, 1.0), cmap="gray", vmin=0.0, vmax=1.0)
        if name in images:
            rmse = np.sqrt(np.mean((img - reference) ** 2))
            ax.set_title(f"{name}, N = {num_samples}: RMSE {rmse:.3f}", fontsize=10)
        else:
            ax.set_title(f"{name}, N = {reference_rays}", fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(
        "AO images at equal N rays per pixel (RMSE against the reference; display "
        "clipped to [0, 1], estimates are not)",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0, 1, 0.94))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    args = parse_args(__doc__.splitlines()[0], argv)
    if args.quick:
        num_samples, max_n, resolution, image_n, runs = QUICK_SAMPLES, 64, (32, 32), 8, 4
    else:
        num_samples, max_n, resolution, image_n, runs = 1 << 20, 1024, (128, 128), 16, 16
    counts = [2**k for k in range(int(np.log2(max_n)) + 1)]
    key = jax.random.key(args.seed)
    rows, curves = point_study(jax.random.fold_in(key, 0), num_samples, counts)
    write_csv(args.out / "ao_estimators.csv", rows)
    plot_variance(curves, args.out / "ao_estimators.png")
    images, reference = ao_images(jax.random.fold_in(key, 1), resolution, image_n, runs)
    plot_images(images, reference, image_n, image_n * runs, args.out / "ao_images.png")
    for point, by_estimator in curves.items():
        for estimator, (_, var, mean) in by_estimator.items():
            print(f"{point:7s} {estimator:11s} mean={mean:.5f}  per-sample variance={var[0]:.4g}")
    return curves


if __name__ == "__main__":
    main()

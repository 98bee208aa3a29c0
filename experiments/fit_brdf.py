r"""Fitting materials: a Cornell box from its image alone, and analytic BRDFs to a measured one.

**(1) Image space.** A target Cornell box is rendered with the published wall albedos
(white Lambert blocks) and a Phong sphere on the floor (`kd`, `ks`, exponent 20), lit
by the ceiling light and by a strong "flash" point light above the camera. A sphere
shows the whole lobe over a continuum of normals: the flash's highlight on its front
draws `cos^r α` out to the diffuse-only limb, so `kd`, `ks` and the exponent leave
distinct marks (the flat faces of Phong blocks showed too little of the lobe to tell
them apart). The flash, about 20 times the ceiling light's power, makes the image
mostly point-lit, whose next-event estimate is exact: the noise that remains comes
from the ceiling light and the bounces, and the dark channels of the colored walls
(0.05-0.14) are measured well enough. The fit starts from gray walls and a wrong
sphere and recovers 16 numbers (white, red, green albedos, `kd`, `ks` RGB, exponent)
from the image: the target uses another key and more samples per pixel than the fit.

- *`inverse.fit`'s default, decorrelated Gauss-Newton*: every step renders twice with
  fresh keys, each render's forward-mode Jacobian against the other's residual, with
  inverse-variance pixel weights from each render's own samples (the pixels that see
  the area light, whose anti-aliasing noise dwarfs everything, count little). Its
  expected step vanishes where the expected render matches the target: **no bias**;
  what remains is the noise of the last step, the **noise floor** (`FitResult.stderr`,
  from the step's per-pixel terms; the target's own noise adds a factor
  `sqrt(1 + 2 FIT_SPP / TARGET_SPP)`). It stops when a step is within its noise.
- *The contrast, Levenberg-Marquardt on a fixed key* (common random numbers,
  `Scene.with_frozen_sampling()` so the objective is smooth, light pixels masked):
  the minimizer of `||I(θ, ξ0) - T||²`, which is **biased**: the squared noise of the
  fixed render grows with the albedos (`I = ρ X`), and the minimizer is pulled down by
  about `1 / (1 + CV²)` (regression dilution; `CV` the pixels' relative standard
  error), of either sign once parameters are coupled.

**(2) BRDF space.** Phong and Blinn-Phong fitted (`mcrender.inverse.fit_brdf`,
Levenberg-Marquardt on `f cos θ_i` over a stratified grid of direction pairs) to a
tabulated BRDF in MERL's layout: a MERL file if `--merl PATH` is given, otherwise a
synthetic "measured" glossy paint that neither model contains: Lambert plus a GGX
(Trowbridge-Reitz) microfacet lobe with Smith shadowing and Schlick's Fresnel,
tabulated with `tabulate_merl` into a `Measured`. Both plain (`compression=None`) and
cube-root-compressed fits; polar plots of `f cos θ_i` in the plane of incidence
for a few `θ_o` show where the models fall short (the Fresnel rise and the long tail).

What it shows (full run: 64x64, `PathTracer(max_depth=3)`, fit 24 spp, target 256 spp;
about 5 minutes on 2 CPU cores): Levenberg-Marquardt stops at its 40 steps on a
fixed-key optimum 0.1-22 % off (the red wall's blue +22 %, its red -7 %, white -0.7 to
-2.2 %: the dilution bias, of either sign once parameters are coupled). Decorrelated
BFGS (78 steps, converged) brings every parameter under 2 %: white 0.4-0.6 %, red
0.2-1.4 %, green 0.0-0.2 %, the sphere's `kd` 0.8-1.3 %, `ks` 0.7-0.9 %, exponent
0.8 %, each within 2.4 σ of the predicted noise floor (walls 0.2-1.2 %, sphere
0.6-1.0 %; the largest z, 2.2-2.4, are white's, whose floor of 0.2-0.3 % is the
smallest). In BRDF space neither model has the GGX paint's
Fresnel rise at grazing angles: relative RMS errors of `f cos θ_i` 0.47 (Blinn-Phong)
to 0.72 (Phong); the cube root trades the grazing lobe for the normal-incidence peak.

    python experiments/fit_brdf.py [--quick] [--out results] [--merl PATH]

writes `fit_brdf_image.png` (loss and relative parameter error per step, both fits;
start, fitted and target images), `fit_brdf_image.csv` (one row per iteration),
`fit_brdf_summary.csv` (per parameter: truth, start, both stages, noise floor),
`fit_brdf_lobes.png` and `fit_brdf_lobes.csv` (the BRDF-space fits).
"""

import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.ticker import MaxNLocator

sys.path.insert(0, str(__import__("pathlib").Path(__file__).parent))
from _common import parse_args, write_csv  # noqa: E402

import mcrender  # noqa: E402
from mcrender import scenes  # noqa: E402
from mcrender.bsdf import (  # noqa: E402
    MERL_RESOLUTION,
    BlinnPhong,
    Lambert,
    Measured,
    Phong,
    read_merl,
    tabulate_merl,
)
from mcrender.emitters import PointLights  # noqa: E402
from mcrender.image import tonemap  # noqa: E402
from mcrender.integrators import DirectLighting, PathTracer  # noqa: E402
from mcrender.inverse import (  # noqa: E402
    brdf_directions,
    fit,
    fit_brdf,
    log_positive,
    unit_interval,
)

# --------------------------------------------------------------------------- (1) image space

TRUTH = {
    "white": np.array([0.725, 0.71, 0.68]),
    "red": np.array([0.63, 0.065, 0.05]),
    "green": np.array([0.14, 0.45, 0.091]),
    "kd": np.array([0.3, 0.25, 0.2]),
    "ks": np.array([0.4, 0.4, 0.4]),
    "exponent": np.array(20.0),
}
START = {
    "white": np.full(3, 0.5),
    "red": np.full(3, 0.5),
    "green": np.full(3, 0.5),
    "kd": np.full(3, 0.5),
    "ks": np.full(3, 0.2),
    "exponent": np.array(10.0),
}
CONSTRAINTS = {k: (log_positive if k == "exponent" else unit_interval) for k in TRUTH}
# A Phong sphere on the floor, in front of the tall block and right of the short one:
# its normals sweep the whole lobe, from the highlights (of the ceiling light near the
# top, of the flash in front) out to the diffuse-only limb, so `kd`, `ks` and the
# exponent leave distinct marks on the image. Both blocks are white Lambert.
SPHERE_CENTER, SPHERE_RADIUS, SPHERE_SUBDIVISIONS = (0.42, 0.13, 0.1), 0.13, 8
# A flash above the camera, about 20 times the ceiling light's power: the image is then
# lit mostly by a point light, whose next-event estimate is exact (the noise left comes
# from the ceiling light and the bounces), and its highlight on the sphere's front
# draws the lobe `cos^r α` over the sphere's normals.
FLASH_POSITION, FLASH_INTENSITY = (0.278, 0.45, -0.6), 5.0
MATERIALS = {"white": "floor", "red": "left_wall", "green": "right_wall", "sphere": "sphere"}


def as_jax(params: dict) -> dict:
    return {k: jnp.asarray(v, jnp.float32) for k, v in params.items()}


def phong_sphere(material) -> mcrender.Mesh:
    """The smooth-shaded geodesic sphere (vertex normals: the unit sphere's positions)."""
    v, f = mcrender.geometry.meshes.geodesic_sphere(SPHERE_SUBDIVISIONS)
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    center = np.asarray(SPHERE_CENTER)
    return mcrender.Mesh(v * SPHERE_RADIUS + center, f, material=material, normals=v, name="sphere")


def build_box(resolution) -> mcrender.Scene:
    """The Cornell box with the Phong sphere (the truth) and the flash point light."""
    truth = TRUTH
    sphere = phong_sphere(Phong(truth["kd"], truth["ks"], truth["exponent"]))
    flash = PointLights(FLASH_POSITION, FLASH_INTENSITY)
    return scenes.cornell_box(resolution, extra_meshes=[sphere], emitters=[flash])


def with_params(box: mcrender.Scene, p: dict) -> mcrender.Scene:
    """`box` with the walls' albedos and the sphere's Phong parameters replaced (traceable)."""
    ids = [box.materials.names.index(MATERIALS[k]) for k in ("white", "red", "green", "sphere")]
    new = (
        Lambert(p["white"]),
        Lambert(p["red"]),
        Lambert(p["green"]),
        Phong(p["kd"], p["ks"], p["exponent"]),
    )
    return eqx.tree_at(lambda s: tuple(s.materials.bsdfs[i] for i in ids), box, new)


def relative_errors(p: dict) -> dict:
    """Per parameter group, the largest relative error over its channels."""
    return {k: float(np.max(np.abs(np.asarray(p[k]) / TRUTH[k] - 1.0))) for k in TRUTH}


def flatten(p: dict) -> np.ndarray:
    return np.concatenate([np.ravel(np.asarray(p[k], np.float64)) for k in TRUTH])


def component_names() -> list[str]:
    return [
        f"{k}_{c}" if np.ndim(TRUTH[k]) else k for k in TRUTH for c in "rgb"[: np.size(TRUTH[k])]
    ]


def fit_image(args):
    quick = args.quick
    resolution = (16, 16) if quick else (64, 64)
    fit_spp, target_spp = (4, 64) if quick else (24, 256)
    integrator = DirectLighting(strategy="light") if quick else PathTracer(max_depth=3)
    lm_steps, gn_steps = (8, 8) if quick else (40, 20)
    key = jax.random.key(args.seed)
    k_target, k_lm, k_gn, k_images = (jax.random.fold_in(key, i) for i in range(4))

    box = build_box(resolution)
    mask = scenes.cornell_light_free_pixels(box.camera)[..., None].astype(np.float32)
    mask = np.broadcast_to(mask, (*mask.shape[:2], 3))
    t0 = time.perf_counter()
    target = mcrender.render(box, integrator, spp=target_spp, key=k_target)
    print(f"target: {target_spp} spp in {time.perf_counter() - t0:.1f} s")

    def progress(stage):
        def callback(step, p, loss):
            errors = " ".join(f"{k} {e:6.1%}" for k, e in relative_errors(p).items())
            print(f"  {stage} {step:3d}  loss {loss:.4e}  {errors}", flush=True)

        return callback

    # The default: decorrelated Gauss-Newton, fresh keys every step, inverse-variance
    # weights from each render's own samples (pixels that see a light count little).
    def render_fn(p, k):
        return mcrender.render(with_params(box, p), integrator, spp=fit_spp, key=k)

    gn = fit(
        render_fn,
        START,
        target.image,
        key=k_gn,
        constraints=CONSTRAINTS,
        pixel_weight="inverse_variance",
        max_steps=gn_steps,
        callback=progress("GN"),
    )
    print(f"decorrelated Gauss-Newton: {gn.num_steps} steps, {gn.seconds:.1f} s, {gn.message}")

    # The contrast: Levenberg-Marquardt on one fixed key (sampling frozen at the start,
    # so that the fixed-key objective is smooth), light pixels masked: the fixed-key bias.
    base = with_params(box, as_jax(START)).with_frozen_sampling()

    def image_fn(p, k):
        return mcrender.render(with_params(base, p), integrator, spp=fit_spp, key=k).image

    lm = fit(
        image_fn,
        START,
        target.image,
        key=k_lm,
        method="fixed_key_levenberg_marquardt",
        constraints=CONSTRAINTS,
        pixel_weight=mask,
        max_steps=lm_steps,
    )
    print(f"fixed-key LM: {lm.num_steps} steps, {lm.seconds:.1f} s, {lm.message}")

    # The noise floor: the standard error of Gauss-Newton's last step, from its per-pixel
    # terms, and the target's share (`target_spp` samples against a step's 2 x `fit_spp`).
    sigma = flatten(gn.stderr) * np.sqrt(1.0 + 2.0 * fit_spp / target_spp)
    images = {
        "start": mcrender.render(
            with_params(box, as_jax(START)), integrator, spp=target_spp, key=k_images
        ).image,
        "fitted": mcrender.render(
            with_params(box, as_jax(gn.params)), integrator, spp=target_spp, key=k_images
        ).image,
        "target": target.image,
    }
    return dict(
        lm=lm,
        gn=gn,
        sigma=sigma,
        images=images,
        spp=(fit_spp, target_spp),
        resolution=resolution,
        integrator=integrator,
    )


STAGES = (("fixed_key_levenberg_marquardt", "lm"), ("gauss_newton", "gn"))


def image_rows(result) -> list[dict]:
    rows = []
    names = component_names()
    for stage, name in STAGES:
        r = result[name]
        for step in range(r.num_steps + 1):
            p = {k: r.history[k][step] for k in TRUTH}
            row = dict(stage=stage, step=step, loss=r.loss[step])
            row.update(dict(zip(names, flatten(p), strict=True)))
            row.update({f"relerr_{k}": e for k, e in relative_errors(p).items()})
            rows.append(row)
    return rows


def summary_rows(result) -> list[dict]:
    truth, start = flatten(TRUTH), flatten(START)
    lm, gn = flatten(result["lm"].params), flatten(result["gn"].params)
    sigma = result["sigma"]
    rows = []
    for i, name in enumerate(component_names()):
        rows.append(
            dict(
                parameter=name,
                truth=truth[i],
                start=start[i],
                fixed_key_levenberg_marquardt=lm[i],
                gauss_newton=gn[i],
                relerr_lm=lm[i] / truth[i] - 1.0,
                relerr_final=gn[i] / truth[i] - 1.0,
                noise_floor_sd=sigma[i],
                relative_noise_floor=sigma[i] / truth[i],
                z=(gn[i] - truth[i]) / sigma[i] if sigma[i] > 0 else float("nan"),
            )
        )
    return rows


def _describe(integrator) -> str:
    depth = getattr(integrator, "max_depth", None)
    return type(integrator).__name__ + ("" if depth is None else f"(max_depth={depth})")


def plot_image_fit(result, path):
    """Loss and per-group parameter error per step, both fits side by side; the images."""
    fits = [(result["gn"], "decorrelated Gauss-Newton (default)"), (result["lm"], "fixed-key LM")]
    fig = plt.figure(figsize=(15, 8.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 3)
    ax_loss = fig.add_subplot(grid[0, 0])
    ax_err = [fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[0, 2])]
    ax_loss.plot(result["gn"].loss, "C3.-", label="GN: $(I_a-T)\\cdot(I_b-T)/n$, fresh keys")
    ax_loss.plot(result["lm"].loss, "C0.-", label="LM: $\\|I(θ,ξ_0)-T\\|^2/n$ (masked)")
    # The decorrelated loss estimates ||E I - T||² / n without bias: it can dip below 0.
    ax_loss.set_yscale("symlog", linthresh=1e-6)
    ax_loss.set(xlabel="step", ylabel="loss (symlog)", title="loss")
    ax_loss.legend(fontsize=8)
    ax_loss.grid(True, which="both", alpha=0.3)
    relative_floor = np.abs(result["sigma"]) / np.abs(flatten(TRUTH))
    for ax, (r, title) in zip(ax_err, fits, strict=True):
        start = 0
        for j, k in enumerate(TRUTH):
            values = np.asarray(r.history[k]).reshape(r.num_steps + 1, -1)
            errors = np.max(np.abs(values / np.ravel(TRUTH[k]) - 1.0), axis=1)
            ax.semilogy(errors, ".-", color=f"C{j}", label=k)
            size = np.size(TRUTH[k])
            floor = np.max(relative_floor[start : start + size])  # the group's worst channel
            start += size
            ax.axhline(floor, color=f"C{j}", lw=0.8, ls=":")
        ax.axhline(0.01, color="k", lw=0.8, ls="--", label="1 %")
        ax.plot([], [], color="gray", lw=0.8, ls=":", label="GN's noise floor (1σ)")
        ax.set(xlabel="step", ylabel="max relative error over RGB", title=title)
        ax.legend(fontsize=7, ncol=2)
        ax.grid(True, which="both", alpha=0.3)
    fit_spp, target_spp = result["spp"]
    for j, name in enumerate(("start", "fitted", "target")):
        ax = fig.add_subplot(grid[1, j])
        ax.imshow(tonemap(result["images"][name], exposure=0.5), interpolation="nearest")
        ax.set_title(f"{name} ({target_spp} spp)")
        ax.axis("off")
    fig.suptitle(
        f"Cornell box materials from one image ({result['resolution'][0]}x"
        f"{result['resolution'][1]}, {_describe(result['integrator'])}): fit renders "
        f"{fit_spp} spp, target {target_spp} spp with another key"
    )
    fig.savefig(path, dpi=90)
    plt.close(fig)


# --------------------------------------------------------------------------- (2) BRDF space

PAINT = dict(kd=np.array([0.05, 0.15, 0.35]), alpha=0.2, f0=0.05)
"""The synthetic measured material: blue paint, GGX roughness 0.2, Schlick F0 = 0.05."""


def ggx_paint(wi, wo):
    """Lambert `kd / π` + `F(θ_d) D(h) G(wi, wo) / (4 cos θ_i cos θ_o)`: GGX, Smith, Schlick.

    `D(h) = α² / (π cos⁴θ_h (α² + tan²θ_h)²)`, the separable Smith
    `G = G1(wi) G1(wo)` with `G1(w) = 2 / (1 + sqrt(1 + α² tan²θ))`, and
    `F = F0 + (1 - F0)(1 - wi·h)⁵` (Walter et al. 2007; Schlick 1994).
    """
    a2 = PAINT["alpha"] ** 2
    cos_i, cos_o = jnp.maximum(wi[2], 1e-6), jnp.maximum(wo[2], 1e-6)
    h = wi + wo
    h = h / jnp.linalg.norm(h)
    cos_h2 = jnp.maximum(h[2], 1e-6) ** 2
    d = a2 / (jnp.pi * (cos_h2 * (a2 - 1.0) + 1.0) ** 2)

    def g1(c):
        return 2.0 / (1.0 + jnp.sqrt(1.0 + a2 * (1.0 - c * c) / (c * c)))

    fresnel = PAINT["f0"] + (1.0 - PAINT["f0"]) * (1.0 - jnp.clip(wi @ h, 0.0, 1.0)) ** 5
    specular = fresnel * d * g1(cos_i) * g1(cos_o) / (4.0 * cos_i * cos_o)
    return jnp.asarray(PAINT["kd"], jnp.float32) / jnp.pi + specular


def measured_material(args):
    """`(Measured, description)`: the MERL file if given, else the tabulated GGX paint."""
    if args.merl is not None:
        return Measured(read_merl(args.merl), sampling_resolution=(2, 4, 4)), str(args.merl)
    resolution = (45, 45, 90) if args.quick else MERL_RESOLUTION
    table = tabulate_merl(ggx_paint, resolution)
    return Measured(table, sampling_resolution=(2, 4, 4)), f"GGX paint, table {resolution}"


def relative_rms(model, measured, n_theta, n_phi) -> float:
    """`sqrt(Σ q |Δ(f cos)|² / Σ q |f cos|²)` over the fit's direction pairs."""
    wi, wo, q = brdf_directions(n_theta, n_phi)
    fm = jax.vmap(model.eval)(wi, wo) * wi[:, 2:3]
    fd = jax.vmap(measured.eval)(wi, wo) * wi[:, 2:3]
    return float(jnp.sqrt(jnp.sum(q[:, None] * (fm - fd) ** 2) / jnp.sum(q[:, None] * fd**2)))


def fit_lobes(args):
    measured, description = measured_material(args)
    n_theta, n_phi = (8, 16) if args.quick else (16, 32)
    fits = {}
    for cls in (Phong, BlinnPhong):
        for compression in (None, "cbrt"):
            r = fit_brdf(cls, measured, compression=compression, n_theta=n_theta, n_phi=n_phi)
            fits[cls.__name__, compression] = r
            p = r.params
            print(
                f"{cls.__name__:10s} {str(compression):5s} kd {np.round(np.asarray(p.kd), 3)} "
                f"ks {np.round(np.asarray(p.ks), 3)} exponent {float(p.exponent):7.2f}  "
                f"rel. RMS error {relative_rms(p, measured, n_theta, n_phi):.3f}  "
                f"{r.num_steps} steps {r.seconds:.1f} s"
            )
    return dict(measured=measured, description=description, fits=fits, grid=(n_theta, n_phi))


def lobe_rows(result) -> list[dict]:
    rows = []
    for (name, compression), r in result["fits"].items():
        p = r.params
        rows.append(
            dict(
                model=name,
                compression=str(compression),
                kd_r=float(p.kd[0]),
                kd_g=float(p.kd[1]),
                kd_b=float(p.kd[2]),
                ks_r=float(p.ks[0]),
                ks_g=float(p.ks[1]),
                ks_b=float(p.ks[2]),
                exponent=float(p.exponent),
                loss=r.loss[-1],
                relative_rms_error=relative_rms(p, result["measured"], *result["grid"]),
                steps=r.num_steps,
                seconds=r.seconds,
            )
        )
    return rows


def plane_of_incidence(bsdf, theta_o, channel):
    """`f(wi, wo) cos θ_i` for `wi` over the plane of incidence of `wo` at `θ_o`.

    `wi = (-sin t, 0, cos t)`, `t ∈ (-90°, 90°)`: the mirror direction of `wo` is at
    `t = θ_o`, the viewer at `t = -θ_o`.
    """
    t = np.linspace(-0.5 * np.pi + 1e-3, 0.5 * np.pi - 1e-3, 361)
    wi = jnp.asarray(np.stack([-np.sin(t), np.zeros_like(t), np.cos(t)], -1), jnp.float32)
    wo = jnp.broadcast_to(
        jnp.asarray([np.sin(theta_o), 0.0, np.cos(theta_o)], jnp.float32), wi.shape
    )
    values = jax.vmap(bsdf.eval)(wi, wo)[:, channel] * wi[:, 2]
    return t, np.asarray(values)


def plot_lobes(result, path):
    thetas = (0.0, 30.0, 60.0, 75.0)
    fig, axes = plt.subplots(
        2,
        len(thetas),
        figsize=(16, 7.5),
        subplot_kw=dict(projection="polar"),
        constrained_layout=True,
    )
    styles = {
        ("Phong", "None"): ("C0", "-"),
        ("Phong", "cbrt"): ("C0", "--"),
        ("BlinnPhong", "None"): ("C3", "-"),
        ("BlinnPhong", "cbrt"): ("C3", "--"),
    }
    for row, channel in enumerate((2, 0)):
        for ax, theta_o in zip(axes[row], thetas, strict=True):
            t, data = plane_of_incidence(result["measured"], np.radians(theta_o), channel)
            ax.plot(t, data, "k", lw=2.2, label="measured")
            for (name, compression), r in result["fits"].items():
                color, ls = styles[name, str(compression)]
                _, v = plane_of_incidence(r.params, np.radians(theta_o), channel)
                ax.plot(
                    t, v, color=color, ls=ls, lw=1.2, label=f"{name}, compression={compression}"
                )
            ax.plot([-np.radians(theta_o)] * 2, [0, data.max()], color="gray", lw=0.8)
            ax.set_theta_zero_location("N")
            ax.set_theta_direction(-1)
            ax.set_thetamin(-90)
            ax.set_thetamax(90)
            ax.yaxis.set_major_locator(MaxNLocator(3))
            ax.tick_params(labelsize=7)
            ax.set_title(f"θ_o = {theta_o:.0f}°, {'RGB'[channel]} channel", fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=9)
    fig.suptitle(
        f"f cos θ_i in the plane of incidence, {result['description']}: θ_i on the angle axis, "
        "positive on the mirror side (gray line: the viewer at -θ_o)"
    )
    fig.get_layout_engine().set(rect=(0, 0.06, 1, 0.94))
    fig.savefig(path, dpi=90)
    plt.close(fig)


# --------------------------------------------------------------------------- main


def main(argv=None):
    import argparse

    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("--merl", default=None, help="a MERL .binary file to fit (part 2)")
    known, rest = extra.parse_known_args(argv)
    args = parse_args(__doc__.splitlines()[0], rest)
    args.merl = known.merl

    lobes = fit_lobes(args)
    write_csv(args.out / "fit_brdf_lobes.csv", lobe_rows(lobes))
    plot_lobes(lobes, args.out / "fit_brdf_lobes.png")

    image = fit_image(args)
    write_csv(args.out / "fit_brdf_image.csv", image_rows(image))
    summary = summary_rows(image)
    write_csv(args.out / "fit_brdf_summary.csv", summary)
    plot_image_fit(image, args.out / "fit_brdf_image.png")
    print(
        f"{'parameter':10s} {'truth':>8s} {'LM':>8s} {'GN':>8s} {'err LM':>8s} "
        f"{'err GN':>8s} {'floor':>8s} {'z':>6s}"
    )
    for r in summary:
        print(
            f"{r['parameter']:10s} {r['truth']:8.4f} {r['fixed_key_levenberg_marquardt']:8.4f} "
            f"{r['gauss_newton']:8.4f} {r['relerr_lm']:8.1%} {r['relerr_final']:8.1%} "
            f"{r['relative_noise_floor']:8.1%} {r['z']:6.2f}"
        )
    return {"image": image, "lobes": lobes, "summary": summary}


if __name__ == "__main__":
    main()

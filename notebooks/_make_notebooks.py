"""Writes the notebooks from their cells (run: python notebooks/_make_notebooks.py).

Keeping notebooks as generated files keeps their source reviewable as Python;
the test suite executes the .ipynb files at small sizes (MCRENDER_QUICK=1).
"""

import pathlib

import nbformat as nbf

HERE = pathlib.Path(__file__).parent


def notebook(cells):
    nb = nbf.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [
        nbf.v4.new_markdown_cell(src[3:].strip()) if src.startswith("md:") else nbf.v4.new_code_cell(src.strip())
        for src in cells
    ]
    return nb


ESTIMATORS = [
    """md:
# Estimators of ambient occlusion and direct light

Why does one estimator beat another? Change the parameters in the next cell and
re-run. Everything here calls the library (`mcrender.integrators.ao`,
`mcrender.integrators.direct`, `mcrender.render`); nothing is defined locally.
""",
    """
import os
QUICK = os.environ.get("MCRENDER_QUICK") == "1"   # the test suite runs this notebook small
RESOLUTION = (32, 24) if QUICK else (160, 120)
SPP = 4 if QUICK else 16
MAX_SAMPLES = 2**8 if QUICK else 2**14              # point-query samples for variance vs N
SEED = 0
""",
    """
import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import mcrender
from mcrender import scenes
from mcrender.bsdf import Lambert, ModifiedPhong
from mcrender.integrators import ao, direct

key = jax.random.key(SEED)
scene = scenes.ao_scene()
scene = eqx.tree_at(lambda s: s.camera, scene, scene.camera.with_resolution(*RESOLUTION))
""",
    """md:
## Ambient occlusion at one point

$L_{ao}(x) = \\frac{1}{\\pi}\\int \\max(n\\cdot\\omega, 0)\\, V(x,\\omega)\\, d\\omega$,
estimated with directions from the uniform sphere (pdf $1/4\\pi$), the uniform
hemisphere ($1/2\\pi$) and the cosine lobe ($\\cos\\theta/\\pi$). Below: a point on
the ground beside the cube (partly occluded), and a point far away (open sky).
""",
    """
points = {"beside the cube": (jnp.array([0.62, 0.0, 0.0]), jnp.array([0.0, 1.0, 0.0])),
          "open ground": (jnp.array([4.0, 0.0, 4.0]), jnp.array([0.0, 1.0, 0.0]))}
samples = {}
for where, (x, n) in points.items():
    for est in ("sphere", "hemisphere", "cosine"):
        y = np.asarray(ao.estimate_point(scene, x, n, key=key, num_samples=MAX_SAMPLES, estimator=est))
        samples[where, est] = y
        print(f"{where:16s} {est:10s} mean {y.mean():.4f} ± {y.std(ddof=1) / np.sqrt(y.size):.4f}"
              f"   per-sample variance {y.var(ddof=1):.4f}")
""",
    """
fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
for ax, where in zip(axes, points):
    for est in ("sphere", "hemisphere", "cosine"):
        y = samples[where, est]
        n = 2 ** np.arange(1, int(np.log2(y.size)) + 1)
        # The variance of the N-sample mean, Var[Y]/N, from blocks of N samples.
        var = [y[: (y.size // k) * k].reshape(-1, k).mean(axis=1).var(ddof=1) if y.size // k > 1
               else y.var(ddof=1) / k for k in n]
        ax.loglog(n, np.maximum(var, 1e-12), "o-", ms=3, label=est)
    ax.loglog(n, samples[where, "sphere"].var(ddof=1) / n, "k--", lw=0.8, label="1/N")
    ax.set(title=where, xlabel="N")
    ax.grid(True, which="both", alpha=0.3)
axes[0].set_ylabel("variance of the estimate (floored at 1e-12)")
axes[0].legend()
plt.tight_layout()
""",
    """md:
## Ambient occlusion images at equal sample count
""",
    """
fig, axes = plt.subplots(1, 3, figsize=(12, 3.4))
for ax, est in zip(axes, ("sphere", "hemisphere", "cosine")):
    result = mcrender.render(scene, ao.AmbientOcclusion(estimator=est), spp=SPP, key=key)
    ax.imshow(np.clip(result.image, 0, 1))
    ax.set_title(f"{est}: mean pixel stderr {result.stderr.mean():.3f}")
    ax.axis("off")
""",
    """md:
## Direct light: light sampling, BSDF sampling and MIS

At a point on the floor of the Cornell box, the reflected direct light for a
diffuse and a glossy (modified Phong, exponent 2000) surface, seen from the direction
whose mirror image points at the light. Light sampling wins on the diffuse surface,
BSDF sampling on the sharp lobe (most light samples fall outside it), and MIS is never
far from the better of the two. (With the viewer elsewhere the lobe misses the light,
and only light sampling finds the little the diffuse part reflects.)
""",
    """
box = scenes.cornell_box()
x = jnp.array([0.28, 0.0, 0.2])
n = jnp.array([0.0, 1.0, 0.0])
w_o = jnp.array([0.0, 0.99, -0.14])
w_o = w_o / jnp.linalg.norm(w_o)   # its mirror direction points at the light's center
materials = {"diffuse": Lambert(0.7), "glossy": ModifiedPhong(kd=0.05, ks=0.9, exponent=2000.0)}
N = MAX_SAMPLES
for name, material in materials.items():
    # All three strategies from the same light and BSDF samples (one compiled program).
    strategies = ("light", "bsdf", "mis")
    rows = direct.estimate_point_strategies(box, x, n, w_o, material, key=key, num_samples=N,
                                            strategies=strategies)
    for strategy in strategies:
        y = np.asarray(rows[strategy])[:, 1]
        print(f"{name:8s} {strategy:6s} mean {y.mean():.4f} ± {y.std(ddof=1) / np.sqrt(N):.4f}"
              f"  per-sample variance {y.var(ddof=1):.4g}")
""",
    """
box_small = eqx.tree_at(lambda s: s.camera, box, box.camera.with_resolution(*RESOLUTION))
fig, axes = plt.subplots(1, 3, figsize=(12, 4))
for ax, strategy in zip(axes, ("light", "bsdf", "mis")):
    result = mcrender.render(box_small, direct.DirectLighting(strategy=strategy), spp=SPP, key=key)
    ax.imshow(mcrender.image.tonemap(result.image))
    ax.set_title(f"direct, {strategy} sampling, {SPP} spp")
    ax.axis("off")
""",
]

PATH_TRACING = [
    """md:
# Path tracing the Cornell box

Render, change a material, and watch the estimate converge. Parameters first.
""",
    """
import os
QUICK = os.environ.get("MCRENDER_QUICK") == "1"   # the test suite runs this notebook small
RESOLUTION = (32, 32) if QUICK else (128, 128)
SPP = 8 if QUICK else 64
MAX_DEPTH = 8
SEED = 0
""",
    """
import equinox as eqx
import jax
import matplotlib.pyplot as plt
import numpy as np

import mcrender
from mcrender import scenes
from mcrender.bsdf import Lambert
from mcrender.integrators.path import PathTracer

key = jax.random.key(SEED)
box = scenes.cornell_box()
box = eqx.tree_at(lambda s: s.camera, box, box.camera.with_resolution(*RESOLUTION))
integrator = PathTracer(strategy="mis", max_depth=MAX_DEPTH)
result = mcrender.render(box, integrator, spp=SPP, key=key)
print(f"{SPP} spp in {result.seconds:.1f} s (+ {result.compile_seconds:.1f} s compile)")
plt.imshow(mcrender.image.tonemap(result.image)); plt.axis("off");
""",
    """md:
## Change a material

Materials are differentiable arrays in the scene's material table; swap one
with `eqx.tree_at`. Here the white material, which the floor, ceiling, back wall and
both blocks share (the material `"floor"`, named after the first surface using it),
becomes blue. The scene shape is the same, so the compiled renderer is reused (no new
compile).
""",
    """
names = box.materials.names
print(names)
white = names.index("floor")   # floor, ceiling, back wall, blocks
blue = eqx.tree_at(lambda s: s.materials.bsdfs[white], box, Lambert(np.array([0.2, 0.3, 0.8])))
again = mcrender.render(blue, integrator, spp=SPP, key=key)
print(f"compile time this time: {again.compile_seconds:.2f} s")
fig, axes = plt.subplots(1, 2, figsize=(8, 4))
for ax, img, title in zip(axes, (result.image, again.image), ("published", "white -> blue")):
    ax.imshow(mcrender.image.tonemap(img)); ax.set_title(title); ax.axis("off")
""",
    """md:
## Watch it converge

`render(..., callback=...)` hands over the image after every chunk; its
per-pixel variance gives error bars without a reference.
""",
    """
history = []
mcrender.render(box, integrator, spp=SPP, key=jax.random.key(SEED + 1), chunk_spp=max(1, SPP // 8),
                callback=lambda r: history.append((r.spp, float(np.mean(r.stderr)))))
spp, err = np.array(history).T
plt.loglog(spp, err, "o-", label="mean pixel standard error")
plt.loglog(spp, err[0] * np.sqrt(spp[0] / spp), "k--", lw=0.8, label="1/√N")
plt.xlabel("samples per pixel"); plt.legend(); plt.grid(True, which="both", alpha=0.3);
""",
]


INVERSE_RENDERING = [
    """md:
# Inverse rendering: gradients of a render, and fitting materials

`mcrender.render` is differentiable when called under a trace (`jax.grad`, `jax.jvp`,
`jax.jit`): material parameters and emission get gradients, visibility does not
(no edge sampling). `mcrender.inverse` adds losses, constraints and `fit`.
Parameters first.
""",
    """
import os
QUICK = os.environ.get("MCRENDER_QUICK") == "1"   # the test suite runs this notebook small
RESOLUTION = (16, 16) if QUICK else (64, 64)
SPP = 4 if QUICK else 16
TARGET_RENDERS = 4 if QUICK else 16   # the target averages this many renders of SPP samples
SEED = 0
""",
    """
import equinox as eqx
import jax
import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import mcrender
from mcrender import inverse, scenes
from mcrender.bsdf import BlinnPhong, Lambert, Measured, ModifiedPhong, Phong, tabulate_merl
from mcrender.integrators import DirectLighting, PathTracer

key = jax.random.key(SEED)
# Sampling frozen at the published materials: with a fixed key, the image is then a
# smooth function of the materials, whose derivative is exactly what autodiff returns.
box = scenes.cornell_box(RESOLUTION).with_frozen_sampling()
red = box.materials.names.index("left_wall")
integrator = DirectLighting(strategy="light") if QUICK else PathTracer(max_depth=3)
true_red = np.asarray(box.materials.bsdfs[red].albedo)

def render_with_red(albedo, key):
    # The image with the red wall's albedo replaced (traceable in `albedo`).
    scene = eqx.tree_at(lambda s: s.materials.bsdfs[red], box, Lambert(albedo))
    return mcrender.render(scene, integrator, spp=SPP, key=key).image
""",
    """md:
## The derivative of an image with respect to an albedo

`jax.jacfwd` gives `∂I/∂ρ` for the three channels of the red wall's albedo: one
forward-mode tangent each. With a path tracer the derivative is nonzero wherever red
light arrives: the wall, and the color bleeding onto the floor, ceiling and blocks.
""",
    """
a0 = jnp.asarray(true_red, jnp.float32)
render_image = jax.jit(render_with_red)
image = render_image(a0, key)
J = jax.jit(jax.jacfwd(render_with_red))(a0, key)  # (H, W, 3, 3): ∂I[h, w, c] / ∂ρ[c']
fig, axes = plt.subplots(1, 2, figsize=(8, 4))
axes[0].imshow(mcrender.image.tonemap(image)); axes[0].set_title("image")
axes[1].imshow(np.asarray(J[..., 0, 0]), cmap="magma"); axes[1].set_title("∂I_red / ∂ρ_red")
for ax in axes: ax.axis("off")
""",
    """md:
## A finite-difference check

With a fixed key, BSDF sampling that moves with the parameters would make the
image only piecewise smooth; `Scene.with_frozen_sampling()` (above) fixes the sampled
directions, so that the fixed-key image is a smooth function whose derivative is
exactly what autodiff returns. A central difference of the mean image then agrees
with `jax.grad` to float32 rounding.
""",
    """
mean_image = lambda a: jnp.mean(render_image(a, key))   # the jitted render from above
h = 1e-2
grad = jax.jit(jax.grad(lambda a: jnp.mean(render_with_red(a, key))))(a0)
fd = [(mean_image(a0.at[c].add(h)) - mean_image(a0.at[c].add(-h))) / (2 * h) for c in range(3)]
print("autodiff          ", np.asarray(grad))
print("central difference", np.asarray(fd))
""",
    """md:
## Parameters by name

`mcrender.parameters` reads and sets every differentiable parameter of a scene by name,
materials and emitters alike; `set` is traceable, so it goes inside the function you
differentiate. Materials made from one BSDF object share one parameter.
""",
    """
from mcrender import parameters
print(parameters.names(box))
print(parameters.get(box, "left_wall.albedo"), parameters.get(box, "light.emission"))
""",
    """md:
## Fitting the walls from an image

The target averages renders with other keys (`TARGET_RENDERS × SPP` samples). `fit`'s
default is a **decorrelated Gauss-Newton** method: every step renders twice with fresh
keys, and each render's forward-mode Jacobian meets the *other* render's residual, so
the expected step vanishes where the expected image matches the target (no regression
dilution); `pixel_weight="inverse_variance"` weights every pixel by the inverse of its
variance, from each render's own samples. It stops when a step is within its noise and
reports that noise (`stderr`). For contrast, the same Gauss-Newton method on **one fixed
key** (`"fixed_key_gauss_newton"`: Jacobian and residual from the same render) fits that
render's noise too: its albedos are pulled towards 0 by about `1 / (1 + CV²)`, `CV` the
pixels' relative noise (regression dilution).
""",
    """
walls = ("floor.albedo", "left_wall.albedo", "right_wall.albedo")
truth = {n: np.asarray(parameters.get(box, n)) for n in walls}
target = np.mean([render_image(a0, k) for k in jax.random.split(jax.random.key(SEED + 1), TARGET_RENDERS)],
                 axis=0)
start = {n: np.full(3, 0.5) for n in walls}

def render_walls(p, key):
    return mcrender.render(parameters.set(box, p), integrator, spp=SPP, key=key)

gn = inverse.fit(render_walls, start, target, key=jax.random.key(SEED + 2),
                 constraints=inverse.unit_interval, pixel_weight="inverse_variance")
fixed = inverse.fit(lambda p, key: render_walls(p, key).image, start, target,
                    key=jax.random.key(SEED + 3), method="fixed_key_gauss_newton",
                    constraints=inverse.unit_interval, max_steps=10)
print(f"Gauss-Newton: {gn.num_steps} steps, {gn.seconds:.1f} s ({gn.compile_seconds:.1f} s compiling), {gn.message}")
for n in walls:
    print(f"  {n:18s} {np.round(np.asarray(gn.params[n]), 4)}  truth {np.round(truth[n], 4)}  "
          f"error {np.round(np.asarray(gn.params[n]) / truth[n] - 1, 3)}  "
          f"stderr {np.round(np.asarray(gn.stderr[n]) / truth[n], 3)}  "
          f"fixed key {np.round(np.asarray(fixed.params[n]) / truth[n] - 1, 3)}")

def errors(r):   # the largest relative error over the walls' channels, per step
    return [max(np.max(np.abs(r.history[n][k] / truth[n] - 1)) for n in walls) for k in range(r.num_steps + 1)]

plt.semilogy(errors(gn), "o-", label="decorrelated Gauss-Newton (default)")
plt.semilogy(errors(fixed), "s-", label="Gauss-Newton, one fixed key")
plt.axhline(0.01, color="k", lw=0.8, ls="--")
plt.xlabel("step"); plt.ylabel("max relative albedo error"); plt.legend(); plt.grid(True, which="both", alpha=0.3);
""",
    """md:
## Fitting an analytic BRDF to tabulated data

`fit_brdf` fits in BRDF space: Levenberg-Marquardt on `f cos θ_i` over a stratified
grid of direction pairs. The "measured" data here is a modified Phong (Lafortune &
Willems) tabulated in MERL's half/difference layout; Phong lacks its `1 / cos θ_i`
normalization difference, Blinn-Phong its lobe shape. Below, `f cos θ_i` in the plane
of incidence for two viewing angles (positive `θ_i` on the mirror side).
""",
    """
resolution = (45, 45, 90) if QUICK else (90, 90, 180)
data = ModifiedPhong(kd=np.array([0.1, 0.2, 0.4]), ks=0.5, exponent=25.0)
measured = Measured(tabulate_merl(data, resolution), sampling_resolution=(2, 4, 4))
fits = {cls.__name__: inverse.fit_brdf(cls, measured) for cls in (Phong, BlinnPhong)}
for name, r in fits.items():
    p = r.params
    print(f"{name:10s} kd {np.round(np.asarray(p.kd), 3)} ks {np.round(np.asarray(p.ks), 3)} "
          f"exponent {float(p.exponent):.1f}  ({r.num_steps} steps, {r.seconds:.1f} s)")

t = np.linspace(-np.pi / 2 + 1e-3, np.pi / 2 - 1e-3, 301)
wi = jnp.asarray(np.stack([-np.sin(t), 0 * t, np.cos(t)], -1), jnp.float32)
fig, axes = plt.subplots(1, 2, figsize=(10, 4), subplot_kw=dict(projection="polar"))
for ax, theta_o in zip(axes, (30.0, 60.0)):
    wo = jnp.broadcast_to(jnp.asarray([np.sin(np.radians(theta_o)), 0, np.cos(np.radians(theta_o))],
                                      jnp.float32), wi.shape)
    for name, bsdf, style in (("measured", measured, "k-"), ("Phong", fits["Phong"].params, "C0--"),
                              ("Blinn-Phong", fits["BlinnPhong"].params, "C3--")):
        ax.plot(t, np.asarray(jax.vmap(bsdf.eval)(wi, wo)[:, 2] * wi[:, 2]), style, label=name)
    ax.set_theta_zero_location("N"); ax.set_theta_direction(-1)
    ax.set_thetamin(-90); ax.set_thetamax(90); ax.set_title(f"θ_o = {theta_o:.0f}° (blue)")
axes[0].legend(loc="lower left", fontsize=8);
""",
]


def main():
    nbf.write(notebook(ESTIMATORS), HERE / "estimators.ipynb")
    nbf.write(notebook(PATH_TRACING), HERE / "path_tracing.ipynb")
    nbf.write(notebook(INVERSE_RENDERING), HERE / "inverse_rendering.ipynb")


if __name__ == "__main__":
    main()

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
diffuse and a glossy (modified Phong) surface. Light sampling wins on the
diffuse surface, BSDF sampling on the sharp lobe, and MIS is never far from the
better of the two.
""",
    """
box = scenes.cornell_box()
x = jnp.array([0.28, 0.0, 0.2])
n = jnp.array([0.0, 1.0, 0.0])
w_o = jnp.array([0.0, 0.6, -0.8])
materials = {"diffuse": Lambert(0.7), "glossy": ModifiedPhong(kd=0.05, ks=0.9, exponent=200.0)}
N = MAX_SAMPLES
for name, material in materials.items():
    for strategy in ("light", "bsdf", "mis"):
        y = np.asarray(direct.estimate_point(box, x, n, w_o, material, key=key, num_samples=N,
                                             strategy=strategy))[:, 1]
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
with `eqx.tree_at`. Here the back wall becomes blue. The scene shape is the
same, so the compiled renderer is reused (no new compile).
""",
    """
names = box.materials.names
print(names)
wall = names.index("white") if "white" in names else 0
blue = eqx.tree_at(lambda s: s.materials.bsdfs[wall], box, Lambert(np.array([0.2, 0.3, 0.8])))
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


def main():
    nbf.write(notebook(ESTIMATORS), HERE / "estimators.ipynb")
    nbf.write(notebook(PATH_TRACING), HERE / "path_tracing.ipynb")


if __name__ == "__main__":
    main()

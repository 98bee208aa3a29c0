"""mcrender: a differentiable Monte Carlo estimator lab in pure JAX.

The public API, re-exported explicitly. Modules by layer:

- leaves: `rng` (the one key design), `warp` (warps and pdfs), `frame`, `bsdf`;
- tools: `mc` (estimators and their error), `stats` (chi-square and mean tests);
- scene queries: `geometry` (BVH, photon kd-tree), `scene`, `emitters`, `camera`, `scenes`;
  `io` (scene files: meshes, Mitsuba 3 XML);
- estimators: `integrators`, and `render` to average them into images; `image` output;
- fitting: `inverse` (losses, optimistix fits of materials to images and to BRDF data).
"""

from mcrender import (
    bsdf,
    camera,
    emitters,
    frame,
    geometry,
    image,
    integrators,
    inverse,
    io,
    mc,
    rng,
    scenes,
    stats,
    warp,
)
from mcrender import scene as scene
from mcrender.camera import Camera
from mcrender.io import RenderSettings
from mcrender.render import RenderResult, render, render_progressive, use_cpu_cores
from mcrender.scene import Mesh, Scene, SceneError, load

__version__ = "0.1.0"

__all__ = [
    "Camera",
    "Mesh",
    "RenderResult",
    "RenderSettings",
    "Scene",
    "SceneError",
    "bsdf",
    "camera",
    "emitters",
    "frame",
    "geometry",
    "image",
    "integrators",
    "inverse",
    "io",
    "load",
    "mc",
    "render",
    "render_progressive",
    "rng",
    "scene",
    "scenes",
    "stats",
    "use_cpu_cores",
    "warp",
]

r"""Build the same scene in LuxCoreRender from an mcrender `Scene`, render it, read it back.

Shared by the LuxCore benchmarks (`validate_luxcore.py`, `bdpt.py`, and any other that
compares an mcrender estimator with LuxCore's on the same scene). LuxCore is a
*benchmark* dependency only (not a package or test dependency):

    .venv/bin/pip install pyluxcore        # LuxCoreRender 2.11 (tested: pyluxcore 2.11.2)

Use: `lux = setup()` (after `mcrender.use_cpu_cores()`, before or after other JAX work),
`scene_l = to_luxcore(scene)`, then `render(scene_l, "BIDIRCPU", spp=64, seed=1)` or
`render(scene_l, "PATHCPU", seconds=30.0)`: a `LuxCoreResult` with the linear RGB image
in mcrender's raster order and the sample counts and times of the run.

**Two pitfalls of the pyluxcore wheel** (`setup()` handles both). It loads TBB's malloc
proxy, after which `import jax` aborts the process (`free(): invalid pointer`): jax is
imported first. A Python log handler (`pyluxcore.Init(handler)`) that is still set when
the interpreter shuts down aborts it (`PyThreadState_Get ... GIL is released`): the
handler is reset at exit. LuxCore's log lines are kept (`log_lines()`), not printed.
A third, with matplotlib in the same process: once pyluxcore is loaded, matplotlib's
text rendering (FreeType glyphs, e.g. a colorbar's tick labels), Pillow's PNG writer and
the interpreter's teardown of these objects abort it the same way (`free(): invalid
pointer`): draw figures in a child process that never loads pyluxcore
(`validate_luxcore.py` does), and leave with `exit(code)` (`os._exit` after flushing:
no teardown).

## The mapping (every field of the scene is mapped exactly or refused)

Checked region by region by `benchmarks/validate_luxcore.py` (`benchmarks/RESULTS.md`).

- **Geometry.** Every material id becomes one LuxCore mesh (`Scene.DefineMesh`, the
  triangles' vertices unshared, no vertex normals, no uvs) and one object of that mesh
  and material. Without normals LuxCore shades with the geometric normal, as mcrender does
  for a flat mesh. The winding is kept: both take `(p1 - p0) x (p2 - p0)` as the front.
  Shading normals (`Scene.vertex_normals`) and moving meshes are refused.
- **Materials.**
  - `Lambert(ρ)` → `matte`, `kd = ρ`. Both are two-sided: LuxCore's matte reflects on
    the side of the fixed direction, mcrender flips the frame to the side of `w_o`. A
    material that mcrender makes one-sided (`two_sided=False`) is refused.
  - `Mirror(R)` → `mirror`, `kr = R` (no Fresnel term in either).
  - `Dielectric(η)` → `glass`, `kr = kt = 1`, `interiorior = η`, `exteriorior = 1`:
    Fresnel reflection and refraction, no dispersion (`cauchyb` 0), no thin film; the
    inside is the side the normal points away from, in both; both scale radiance by
    `1/η²` on refraction, importance not.
  - Anything else → `TypeError`.
- **Emitters.**
  - An area light (an emissive material, radiance `L_e`) → the material's `emission =
    L_e` with `emission.gain = 1 1 1`, `emission.power = 0`, `emission.efficiency = 0`,
    `emission.normalizebycolor = 0`, `emission.theta = 90`: LuxCore then emits `gain ×
    emission` as radiance (with a power it would normalize the color and divide by the
    area), cosine-distributed, from the front side only, as mcrender's one-sided area
    light. The emissive mesh also gets its BSDF (mcrender's lights are Lambert(0):
    black).
  - A point light of intensity `I` (W/sr) → `point`, `color = 4π I`, `gain = 1 1 1`,
    `power = 0`, `efficiency = 0`: LuxCore's point light has intensity
    `gain × color / (4π)` when it has no power.
  - `ConstantSky` → refused.
- **Camera.** A pinhole (`aperture_radius = 0`; a thin lens is refused): `perspective`,
  `lookat.orig = eye`, `lookat.target = eye + forward`, `up = up`. LuxCore's camera frame
  is `x = forward × up`, `y = x × forward` (luxrays `LookAt`), i.e. mcrender's `right` and
  orthogonalized `up`, with screen `x` increasing with raster `x`: no mirroring.
  LuxCore's `fieldofview` spans the *screen window*'s unit extent; the window is set
  explicitly to `[-a, a] × [-1, 1]` (`a = W / H`), so the field of view is mcrender's
  vertical one for every aspect ratio (LuxCore's default window puts it on the shorter
  axis). **One-pixel shift:** LuxCore's `PerspectiveCamera::InitRay` maps film row `y` to
  raster `H - y - 1` (and `GetSamplePosition` back), so film `[0, H)` spans the window's
  `[y0 + δ, y1 + δ]`, `δ = (y1 - y0) / H` one pixel: the window is given as
  `[-1 - 2/H, 1 - 2/H]` in `y`, which puts film `[0, H)` exactly on `[-1, 1]`. Film row 0
  is then the image's *bottom* row: the image read back is flipped to mcrender's raster
  order (row 0 at the top). LuxCore starts camera rays on the near plane (`cliphither`
  1e-3, its default), which no scene here comes within.
- **Film.** `film.width/height` = the camera's resolution, pixel filter `NONE` (every
  sample, and every light-tracing splat, counts in the pixel it falls in,
  `floor(film x, y)`: mcrender's `box` filter), output `RGB`: the linear radiance
  before LuxCore's image pipeline (no tone mapping, no gamma, no denoiser; for the
  light-tracing engines the sum of the per-pixel- and per-screen-normalized radiance).
  **Not `BOX` of width 0.5**, although that is one pixel for `PATHCPU` (which samples
  its filter): `BIDIRCPU` splats its eye samples too, through `FilmSampleSplatter`'s
  filter tables, and with `BOX` 0.5 these spread about a quarter of each pixel's value
  onto its neighbours (measured: the light seen directly loses 28% of its value to the
  rows above and below, and `validate_luxcore.py` fails by 40 standard errors there);
  with `NONE` `BIDIRCPU`'s image of the light equals `PATHCPU`'s and mcrender's.
- **Render.** `native.threads.count` threads (default 2, this machine's cores), no
  clamping (`path.clamping.variance.maxvalue = 0`; `BIDIRCPU` has none), the sampler
  `SOBOL` (LuxCore's default) or `RANDOM`, adaptive sampling off
  (`sampler.*.adaptive.strength = 0`), `renderengine.seed = seed + 1` (LuxCore wants a
  positive seed), halted at `batch.haltspp` or after `seconds` of wall time (polled, then
  `Stop()`).
- **Depth** (`eye_depth`, `light_depth`, `rr_depth`; each engine reads its own keys):
  - `PATHCPU`, `LIGHTCPU`: `path.pathdepth.total/diffuse/glossy/specular = eye_depth`.
    For `PATHCPU` at `D >= 2` that is mcrender's convention, `D` path segments (LuxCore
    counts vertices from 0, sees emitters at vertices `< D` and samples lights at vertices
    `< D - 1`; `D = 1` is special-cased by LuxCore to add direct lighting).
  - `BIDIRCPU`: `path.maxdepth = eye_depth` (camera subpath vertices after the lens) and
    `light.maxdepth = light_depth` (light subpath vertices after the light). These limit
    *each subpath*, not the whole path, and LuxCore's recursive MIS weights assume every
    strategy exists, so a finite depth is not a truncated series: compare at large depths
    (32 each) against an unbounded reference, or at equal subpath lengths for speed only.
    For mcrender's `max_depth = D`, `E = D`, `L = D - 1` is the smallest setting that makes
    every path of `<= D` segments by all its strategies (`validate_luxcore.py`).
  - Russian roulette: `path.russianroulette.depth = rr_depth` (`None`: off, the depth set
    far beyond any path; `cap` stays LuxCore's 0.5). LuxCore's rule: survive with
    `min(max(throughput), cap)`-like probability after `rr_depth` diffuse/glossy bounces
    (BIDIRCPU: subpath vertices); unbiased either way.

**Timing.** `LuxCoreResult.seconds` is LuxCore's own render time
(`stats.renderengine.time`, from the start of rendering to the last update: scene and
Embree preprocessing excluded), `wall` the wall time of `Start()` to `Stop()`; the rate
of camera samples is `samples / seconds` (`BIDIRCPU`: each camera sample comes with one
light path; `LIGHTCPU`: `samples` counts light paths).

**`LIGHTCPU` estimates a different image**: it never connects a light's own vertex to
the camera (nor traces camera rays), so emitters seen directly, or through mirrors and
glass, are missing from its image; compare it only where the emitters are not seen.
"""

import atexit
import contextlib
import dataclasses
import io
import math
import os
import sys
import time
from collections import deque

import numpy as np

ENGINES = ("PATHCPU", "BIDIRCPU", "LIGHTCPU")
"""The LuxCore CPU engines this module drives."""

SAMPLERS = ("SOBOL", "RANDOM")
"""LuxCore samplers used here (both serve all three engines)."""

NO_ROULETTE_DEPTH = 1 << 20
"""`path.russianroulette.depth` that no path reaches: roulette off."""

__all__ = [
    "ENGINES",
    "NO_ROULETTE_DEPTH",
    "SAMPLERS",
    "LuxCoreResult",
    "LuxCoreScene",
    "config_properties",
    "exit",
    "log_lines",
    "render",
    "scene_properties",
    "setup",
    "to_luxcore",
]

_LOG: deque = deque(maxlen=2000)
_MODULE = []


def setup():
    """Import pyluxcore (jax first) and route its log to `log_lines()`.

    **Returns:** the `pyluxcore` module. Raises `ImportError` with the install command.
    """
    if _MODULE:
        return _MODULE[0]
    import jax  # noqa: F401  (before pyluxcore: its TBB malloc proxy breaks a later import)

    try:
        with contextlib.redirect_stdout(io.StringIO()):  # its library check prints
            import pyluxcore
    except ImportError as err:
        raise ImportError(
            "This benchmark needs LuxCoreRender's Python module: `.venv/bin/pip install "
            "pyluxcore` (tested: 2.11.2)."
        ) from err
    pyluxcore.Init(_LOG.append)
    atexit.register(pyluxcore.SetLogHandler, None)
    _MODULE.append(pyluxcore)
    return pyluxcore


def log_lines(n: int = 50) -> list[str]:
    """The last `n` lines LuxCore logged (its configuration, warnings, timings)."""
    return [line.rstrip() for line in list(_LOG)[-n:]]


def exit(code: int = 0):  # noqa: A001  (the process's exit, as sys.exit)
    """Flush the output and leave without the interpreter's teardown (module docstring)."""
    sys.stdout.flush()
    sys.stderr.flush()
    if _MODULE:
        _MODULE[0].SetLogHandler(None)
    os._exit(code)


def _values(v):
    """A property value as LuxCore takes it: Python floats, ints, bools, strings, lists."""
    if isinstance(v, (str, bool)):
        return v
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_values(x) for x in np.asarray(v).reshape(-1).tolist()]
    if isinstance(v, (int, np.integer)):
        return int(v)
    return float(v)


def _rgb(x) -> list[float]:
    """An RGB triple from a scalar or a 3-vector."""
    a = np.asarray(x, np.float64).reshape(-1)
    if a.size == 1:
        a = np.repeat(a, 3)
    if a.size != 3:
        raise ValueError(f"Expected a scalar or an RGB triple, got {x!r}.")
    return [float(c) for c in a]


def _material_properties(name: str, bsdf) -> dict:
    """LuxCore's material properties for one mcrender BSDF (module docstring)."""
    from mcrender.bsdf import Dielectric, Lambert, Mirror

    key = f"scene.materials.{name}"
    if isinstance(bsdf, Lambert):
        return {f"{key}.type": "matte", f"{key}.kd": _rgb(bsdf.albedo)}
    if isinstance(bsdf, Mirror):
        return {f"{key}.type": "mirror", f"{key}.kr": _rgb(bsdf.reflectance)}
    if isinstance(bsdf, Dielectric):
        return {
            f"{key}.type": "glass",
            f"{key}.kr": [1.0, 1.0, 1.0],
            f"{key}.kt": [1.0, 1.0, 1.0],
            f"{key}.interiorior": float(np.asarray(bsdf.eta)),
            f"{key}.exteriorior": 1.0,
        }
    raise TypeError(
        f"benchmarks/_luxcore.py maps Lambert, Mirror and Dielectric BSDFs exactly; material "
        f"{name!r} is a {type(bsdf).__name__}."
    )


def _emission_properties(name: str, radiance) -> dict:
    """An area light's emission on material `name`: LuxCore emits exactly `radiance`."""
    key = f"scene.materials.{name}.emission"
    return {
        key: _rgb(radiance),
        f"{key}.gain": [1.0, 1.0, 1.0],
        f"{key}.power": 0.0,
        f"{key}.efficiency": 0.0,
        f"{key}.normalizebycolor": False,
        f"{key}.theta": 90.0,
    }


def screen_window(resolution: tuple[int, int]) -> list[float]:
    """`scene.camera.screenwindow` for a vertical field of view, shifted by one pixel.

    `[-a, a, -1 - 2/H, 1 - 2/H]` with `a = W / H` (module docstring: LuxCore's film row `y`
    is raster `H - y - 1`, so the unshifted window would move the image by one pixel).
    """
    width, height = resolution
    a = width / height
    return [-a, a, -1.0 - 2.0 / height, 1.0 - 2.0 / height]


def _camera_properties(camera) -> dict:
    """LuxCore's `perspective` camera for an mcrender pinhole `Camera`."""
    if float(camera.aperture_radius) != 0.0:
        raise TypeError(
            "benchmarks/_luxcore.py maps pinhole cameras only (aperture_radius = 0); this "
            f"camera has aperture_radius = {float(camera.aperture_radius)}."
        )
    if float(camera.t_open) != float(camera.t_close):
        raise TypeError("benchmarks/_luxcore.py does not map a shutter interval (motion blur).")
    eye = np.asarray(camera.eye, np.float64)
    forward = np.asarray(camera.forward, np.float64)
    up = np.asarray(camera.up, np.float64)
    fov = math.degrees(2.0 * math.atan(float(camera.tan_half_fov)))
    return {
        "scene.camera.type": "perspective",
        "scene.camera.lookat.orig": eye.tolist(),
        "scene.camera.lookat.target": (eye + forward).tolist(),
        "scene.camera.up": up.tolist(),
        "scene.camera.fieldofview": fov,
        "scene.camera.screenwindow": screen_window(camera.resolution),
        "scene.camera.lensradius": 0.0,
    }


def scene_properties(scene) -> tuple[dict, list[tuple[str, np.ndarray, np.ndarray]]]:
    """The LuxCore description of an mcrender `scene`, without pyluxcore.

    **Returns:** `(properties, meshes)`: the scene properties (`{key: value}`) and, per
    material with triangles, `(mesh name, (3F, 3) float32 vertices, (F, 3) int32
    faces)`. Raises `TypeError` for what cannot be mapped exactly (module docstring).
    """
    if scene.camera is None:
        raise TypeError("benchmarks/_luxcore.py needs a scene with a camera.")
    if scene.emitters.sky is not None:
        raise TypeError("benchmarks/_luxcore.py does not map a ConstantSky.")
    if scene.vertex_normals is not None:
        raise TypeError(
            "benchmarks/_luxcore.py maps flat-shaded meshes only (the scene has vertex normals)."
        )
    if len(scene.moving):
        raise TypeError("benchmarks/_luxcore.py does not map moving meshes.")
    props = _camera_properties(scene.camera)
    v = np.asarray(scene.vertices, np.float64)
    f = np.asarray(scene.faces, np.int64)
    ids = np.asarray(scene.material_ids)
    emission = np.asarray(scene.emission, np.float64)
    sides = scene.materials.two_sided
    meshes = []
    for k, bsdf in enumerate(scene.materials.bsdfs):
        tris = f[ids == k]
        if tris.size == 0:
            continue
        name = f"m{k}"
        if not sides[k] and type(bsdf).__name__ != "Dielectric":
            raise TypeError(
                f"benchmarks/_luxcore.py: material {scene.materials.names[k]!r} is one-sided; "
                "LuxCore's matte and mirror are two-sided."
            )
        props.update(_material_properties(name, bsdf))
        if np.any(emission[k] > 0):
            props.update(_emission_properties(name, emission[k]))
        verts = v[tris.reshape(-1)].astype(np.float32)
        faces = np.arange(verts.shape[0], dtype=np.int32).reshape(-1, 3)
        meshes.append((f"{name}_mesh", verts, faces))
        props[f"scene.objects.{name}.shape"] = f"{name}_mesh"
        props[f"scene.objects.{name}.material"] = name
    point = scene.emitters.point
    if point is not None:
        positions = np.asarray(point.positions, np.float64)
        intensities = np.asarray(point.intensities, np.float64)
        for j in range(positions.shape[0]):
            key = f"scene.lights.point{j}"
            props.update(
                {
                    f"{key}.type": "point",
                    f"{key}.position": positions[j].tolist(),
                    f"{key}.color": (4.0 * math.pi * intensities[j]).tolist(),
                    f"{key}.gain": [1.0, 1.0, 1.0],
                    f"{key}.power": 0.0,
                    f"{key}.efficiency": 0.0,
                }
            )
    return props, meshes


@dataclasses.dataclass(frozen=True)
class LuxCoreScene:
    """A translated scene: the `pyluxcore.Scene` and the film resolution `(W, H)`."""

    scene: object
    resolution: tuple[int, int]
    source: str


def to_luxcore(scene, lux=None) -> LuxCoreScene:
    """The mcrender `scene` as a LuxCore scene (module docstring for the mapping)."""
    lux = setup() if lux is None else lux
    props, meshes = scene_properties(scene)
    lux_scene = lux.Scene()
    for name, verts, faces in meshes:
        points = [tuple(p) for p in verts.astype(np.float64).tolist()]
        triangles = [tuple(t) for t in faces.tolist()]
        lux_scene.DefineMesh(name, points, triangles, None, None, None, None)
    properties = lux.Properties()
    for key, value in props.items():
        properties.Set(lux.Property(key, _values(value)))
    lux_scene.Parse(properties)
    return LuxCoreScene(lux_scene, tuple(scene.camera.resolution), scene.source)


def config_properties(
    engine: str,
    resolution: tuple[int, int],
    *,
    spp: int | None = None,
    seed: int = 0,
    eye_depth: int = 32,
    light_depth: int = 32,
    rr_depth: int | None = None,
    threads: int = 2,
    sampler: str = "SOBOL",
) -> dict:
    """The render configuration (module docstring): engine, depths, film, sampler, halt.

    `spp=None` sets no sample halt (`render` stops a timed run itself).
    """
    if engine not in ENGINES:
        raise ValueError(f"`engine` must be one of {ENGINES}, got {engine!r}.")
    if sampler not in SAMPLERS:
        raise ValueError(f"`sampler` must be one of {SAMPLERS}, got {sampler!r}.")
    for name, value in (("eye_depth", eye_depth), ("light_depth", light_depth)):
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"`{name}` must be a positive int, got {value!r}.")
    if rr_depth is not None and (not isinstance(rr_depth, int) or rr_depth < 1):
        raise ValueError(
            f"`rr_depth` must be None (no roulette) or a positive int, got {rr_depth!r}."
        )
    width, height = resolution
    cfg = {
        "renderengine.type": engine,
        "renderengine.seed": int(seed) + 1,
        "native.threads.count": int(threads),
        "sampler.type": sampler,
        f"sampler.{sampler.lower()}.adaptive.strength": 0.0,
        "film.width": int(width),
        "film.height": int(height),
        "film.filter.type": "NONE",
        "film.outputs.0.type": "RGB",
        "film.outputs.0.filename": "luxcore_rgb.exr",
        "path.russianroulette.depth": NO_ROULETTE_DEPTH if rr_depth is None else int(rr_depth),
        "path.clamping.variance.maxvalue": 0.0,
        "batch.haltthreshold": 0.0,
        "batch.halttime": 0.0,
        "batch.haltspp": 0 if spp is None else int(spp),
    }
    if engine == "BIDIRCPU":
        cfg["path.maxdepth"] = int(eye_depth)
        cfg["light.maxdepth"] = int(light_depth)
    else:
        for kind in ("total", "diffuse", "glossy", "specular"):
            cfg[f"path.pathdepth.{kind}"] = int(eye_depth)
        cfg["path.hybridbackforward.enable"] = False
    return cfg


@dataclasses.dataclass(frozen=True)
class LuxCoreResult:
    """One LuxCore render.

    **Fields:** `image` `(H, W, 3)` float64 linear RGB in mcrender's raster order (row 0
    at the top); `samples` LuxCore's sample count (`stats.renderengine.total.samplecount`:
    camera samples for `PATHCPU` and `BIDIRCPU`, each of the latter with one light path;
    light paths for `LIGHTCPU`); `spp` = `samples` per pixel; `seconds` LuxCore's render
    time (`stats.renderengine.time`); `wall` `Start()` to `Stop()`; `config` the
    configuration used.
    """

    image: np.ndarray
    samples: float
    spp: float
    seconds: float
    wall: float
    config: dict

    @property
    def samples_per_second(self) -> float:
        """Camera samples (LIGHTCPU: light paths) per second of LuxCore's render time."""
        return self.samples / max(self.seconds, 1e-9)


def render(
    lux_scene: LuxCoreScene,
    engine: str,
    *,
    spp: int | None = None,
    seconds: float | None = None,
    seed: int = 0,
    eye_depth: int = 32,
    light_depth: int = 32,
    rr_depth: int | None = None,
    threads: int = 2,
    sampler: str = "SOBOL",
    poll: float = 0.05,
    lux=None,
) -> LuxCoreResult:
    """Render `lux_scene` with `engine` for `spp` samples per pixel or `seconds`.

    Exactly one of `spp` (LuxCore's `batch.haltspp`; LuxCore checks it as it goes, so the
    run may end a little beyond: `LuxCoreResult.spp` is what was rendered) and `seconds`
    (wall time after `Start()`, checked every `poll` seconds, then `Stop()`) is given.
    The other arguments are `config_properties`'.
    """
    lux = setup() if lux is None else lux
    if (spp is None) == (seconds is None):
        raise ValueError("Give exactly one of `spp` and `seconds`.")
    if spp is not None and (not isinstance(spp, int) or spp < 1):
        raise ValueError(f"`spp` must be a positive int, got {spp!r}.")
    if seconds is not None and not seconds > 0:
        raise ValueError(f"`seconds` must be positive, got {seconds!r}.")
    cfg = config_properties(
        engine,
        lux_scene.resolution,
        spp=spp,
        seed=seed,
        eye_depth=eye_depth,
        light_depth=light_depth,
        rr_depth=rr_depth,
        threads=threads,
        sampler=sampler,
    )
    properties = lux.Properties()
    for key, value in cfg.items():
        properties.Set(lux.Property(key, _values(value)))
    config = lux.RenderConfig(properties, lux_scene.scene)
    session = lux.RenderSession(config)
    start = time.perf_counter()
    session.Start()
    try:
        while True:
            time.sleep(poll)
            session.UpdateStats()
            if session.HasDone():
                break
            if seconds is not None and time.perf_counter() - start >= seconds:
                break
    finally:
        session.Stop()
    wall = time.perf_counter() - start
    session.UpdateStats()
    stats = session.GetStats()
    width, height = lux_scene.resolution
    buffer = np.zeros(width * height * 3, np.float32)
    session.GetFilm().GetOutputFloat(lux.FilmOutputType.RGB, buffer)
    image = buffer.reshape(height, width, 3)[::-1].astype(np.float64)

    def stat(name: str) -> float:
        return float(stats.Get(name).GetFloat()) if stats.IsDefined(name) else float("nan")

    samples = stat("stats.renderengine.total.samplecount")
    return LuxCoreResult(
        image=image,
        samples=samples,
        spp=samples / (width * height),
        seconds=stat("stats.renderengine.time"),
        wall=wall,
        config=cfg,
    )

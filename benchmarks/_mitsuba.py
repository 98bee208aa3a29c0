"""Build the same scene in Mitsuba 3 from an mcrender `Scene` (shared by the Mitsuba benchmarks).

Mitsuba is a *benchmark* dependency only (not a package or test dependency). Install:

    .venv/bin/pip install mitsuba                 # Mitsuba 3 (tested: 3.9.1, drjit 1.5.0)
    apt-get install -y libllvm19                   # the LLVM JIT the llvm_* variants load
    export DRJIT_LIBLLVM_PATH=/lib/x86_64-linux-gnu/libLLVM.so.19.1

(`setup()` sets `DRJIT_LIBLLVM_PATH` to that file itself when it is unset and the file
exists.) The variant is `llvm_ad_rgb`: linear RGB rendering on the CPU, vectorized and
JIT-compiled by Dr.Jit/LLVM, the closest match to mcrender's linear-RGB, XLA-compiled CPU
renderer.

**How the conversion matches mcrender's conventions** (checked by
`benchmarks/validate_mitsuba.py`):

- *Geometry*: every material id becomes one `mi.Mesh` of its triangles (unshared
  vertices, no vertex normals, so Mitsuba shades with the face normal, as mcrender does
  for a flat mesh). The face winding is kept: both renderers define the front side as
  `(p1 - p0) x (p2 - p0)`.
- *Materials*: `Lambert(rho)` becomes `diffuse` with `reflectance` `rho`. Mitsuba's BSDFs
  are one-sided (black from behind); mcrender's opaque BSDFs are two-sided (the frame is
  flipped to the side of `wo`), so every BSDF is wrapped in Mitsuba's `twosided`.
- *Emitters*: an emissive material gets an `area` emitter of the same radiance. Both are
  one-sided, emitting on the front side only; Mitsuba's area emitter does not get the
  `twosided` wrapper (only its BSDF does).
- *Camera*: mcrender's `right = forward x up`; Mitsuba's `look_at` builds the local frame
  `(cross(up, dir), up', dir)` and its perspective sensor maps film `+x` to local `-x`,
  so film `+x` is `dir x up` in both: the same handedness, no mirror needed.
  The field of view is vertical in mcrender, so `fov_axis = 'y'`. Film pixel `(i, j)`
  covers `[i, i + 1) x [j, j + 1)` (y down) in both; the `box` reconstruction filter
  makes every sample land in its own pixel, as mcrender's box pixel filter does.
- *Output*: `hdrfilm` with `pixel_format = 'rgb'`; `mi.render` returns linear RGB, the
  quantity mcrender's `RenderResult.image` holds (no sRGB curve on either side).
- *Depth*: Mitsuba's `path` `max_depth` counts path segments (1: only emitters seen
  directly, 2: plus direct lighting); `rr_depth` is the number of bounces after which
  Russian roulette starts (`rr_depth > max_depth` disables it). The caller maps
  mcrender's convention onto these (see `validate_mitsuba.py`).
"""

import os
import time

import numpy as np

LLVM_PATH = "/lib/x86_64-linux-gnu/libLLVM.so.19.1"
VARIANT = "llvm_ad_rgb"

__all__ = ["LLVM_PATH", "VARIANT", "render", "setup", "to_mitsuba"]


def setup(variant: str = VARIANT):
    """Import Mitsuba with `variant` set, pointing Dr.Jit at Debian's libLLVM 19 if needed.

    **Returns:** the `mitsuba` module. Raises `ImportError` with the install commands.
    """
    if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(LLVM_PATH):
        os.environ["DRJIT_LIBLLVM_PATH"] = LLVM_PATH
    try:
        import mitsuba as mi
    except ImportError as err:
        raise ImportError(
            "This benchmark needs Mitsuba 3: `.venv/bin/pip install mitsuba`, "
            "`apt-get install -y libllvm19`, "
            f"`export DRJIT_LIBLLVM_PATH={LLVM_PATH}`."
        ) from err
    mi.set_variant(variant)
    return mi


def _bsdf_dict(bsdf) -> dict:
    """The Mitsuba BSDF dict of an mcrender BSDF: Lambert and Mirror (two-sided), Dielectric.

    `Mirror(R)` is a smooth `conductor` of `specular_reflectance` R with no Fresnel term
    (`material="none"`: reflectance 1, scaled); `Dielectric(eta)` a smooth `dielectric` with
    `int_ior = eta`, `ext_ior = 1`, its inside where the normals point away from, as ours.
    """
    from mcrender.bsdf import Dielectric, Lambert, Mirror

    def rgb(x):
        return {"type": "rgb", "value": [float(c) for c in np.asarray(x, np.float64).reshape(3)]}

    if isinstance(bsdf, Lambert):
        diffuse = {"type": "diffuse", "reflectance": rgb(bsdf.albedo)}
        return {"type": "twosided", "material": diffuse}
    if isinstance(bsdf, Mirror):
        mirror = {
            "type": "conductor",
            "material": "none",
            "specular_reflectance": rgb(bsdf.reflectance),
        }
        return {"type": "twosided", "material": mirror}
    if isinstance(bsdf, Dielectric):
        return {"type": "dielectric", "int_ior": float(bsdf.eta), "ext_ior": 1.0}
    raise TypeError(
        f"benchmarks/_mitsuba.py converts Lambert, Mirror and Dielectric BSDFs, got "
        f"{type(bsdf).__name__}."
    )


def _mesh(mi, name: str, vertices: np.ndarray, faces: np.ndarray, props):
    """An `mi.Mesh` from `(V, 3)` float vertices and `(F, 3)` faces, with `props` attached."""
    mesh = mi.Mesh(name, vertices.shape[0], faces.shape[0], props=props)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(vertices.astype(np.float32).ravel())
    params["faces"] = mi.UInt32(faces.astype(np.uint32).ravel())
    params.update()
    return mesh


def _material_meshes(mi, scene) -> dict:
    """One Mitsuba mesh per material id, with its two-sided BSDF and (if any) area emitter."""
    v = np.asarray(scene.vertices, np.float64)
    f = np.asarray(scene.faces, np.int64)
    ids = np.asarray(scene.material_ids)
    emission = np.asarray(scene.emission, np.float64)
    shapes = {}
    for k, bsdf in enumerate(scene.materials.bsdfs):
        tris = f[ids == k]
        if tris.size == 0:
            continue
        props = mi.Properties()
        props["bsdf"] = mi.load_dict(_bsdf_dict(bsdf))
        if np.any(emission[k] > 0):
            rgb = [float(x) for x in emission[k]]
            props["emitter"] = mi.load_dict(
                {"type": "area", "radiance": {"type": "rgb", "value": rgb}}
            )
        verts = v[tris.reshape(-1)]  # unshared vertices: flat shading per face
        faces = np.arange(verts.shape[0]).reshape(-1, 3)
        name = f"{k}_{scene.materials.names[k]}"
        shapes[name] = _mesh(mi, name, verts, faces, props)
    return shapes


def _sensor_dict(mi, camera, spp: int) -> dict:
    """A `perspective` sensor matching an mcrender pinhole `Camera` (vertical fov)."""
    if float(camera.aperture_radius) != 0.0:
        raise TypeError("benchmarks/_mitsuba.py converts pinhole cameras only.")
    eye = np.asarray(camera.eye, np.float64)
    forward = np.asarray(camera.forward, np.float64)
    up = np.asarray(camera.up, np.float64)
    width, height = camera.resolution
    fov = float(np.degrees(2.0 * np.arctan(float(camera.tan_half_fov))))
    return {
        "type": "perspective",
        "fov": fov,
        "fov_axis": "y",
        "to_world": mi.ScalarTransform4f().look_at(
            origin=eye.tolist(), target=(eye + forward).tolist(), up=up.tolist()
        ),
        "film": {
            "type": "hdrfilm",
            "width": width,
            "height": height,
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
        },
        "sampler": {"type": "independent", "sample_count": spp},
    }


def to_mitsuba(
    scene, *, max_depth: int, rr_depth: int, spp: int = 16, integrator: str = "path", mi=None
):
    """The mcrender `scene` as a Mitsuba scene with a `path` (or `ptracer`) integrator.

    **Arguments:**

    - `scene`: an mcrender `Scene` of Lambert, Mirror and Dielectric materials, area
      lights and a pinhole camera.
    - `max_depth`: Mitsuba's `max_depth` (path segments; 1 = emitters seen directly).
    - `rr_depth`: Mitsuba's `rr_depth` (bounces before Russian roulette starts).
    - `spp`: the sensor's default sample count (`render` passes its own).
    - `integrator`: `"path"` or `"ptracer"` (Mitsuba's light tracer).
    - `mi`: the Mitsuba module (default: `setup()`).

    **Returns:** the loaded `mi.Scene`.
    """
    mi = setup() if mi is None else mi
    if scene.emitters.point is not None or scene.emitters.sky is not None:
        raise TypeError("benchmarks/_mitsuba.py converts area lights only.")
    desc = {
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": max_depth, "rr_depth": rr_depth},
        "sensor": _sensor_dict(mi, scene.camera, spp),
    }
    desc.update(_material_meshes(mi, scene))
    return mi.load_dict(desc)


def render(mi_scene, *, spp: int, seed: int = 0, mi=None) -> tuple[np.ndarray, float]:
    """Render with Mitsuba: `(linear RGB (H, W, 3) float64, wall seconds)`.

    The time includes Dr.Jit's kernel compilation on a cache miss (the first render of a
    scene shape); `dr.sync_thread()` makes the measurement wait for the result.
    """
    mi = setup() if mi is None else mi
    import drjit as dr

    start = time.perf_counter()
    image = mi.render(mi_scene, spp=spp, seed=seed)
    out = np.array(image, dtype=np.float64)
    dr.sync_thread()
    return out, time.perf_counter() - start


def cornell_box(resolution: tuple[int, int] = (64, 64), *, max_depth: int = 8, mi=None):
    """Mitsuba 3's own Cornell box (`mi.cornell_box()`), and the same scene rebuilt in mcrender.

    The Mitsuba scene is `mi.cornell_box()` at `resolution` with a `box` reconstruction
    filter (mcrender's box pixel filter) and a `path` integrator of `max_depth` segments
    without roulette. The mcrender scene is rebuilt from Mitsuba's own triangles
    (`vertex_positions_buffer`, `faces_buffer` of every shape, world space): one `Mesh`
    per Mitsuba shape, one shared `Lambert` object per Mitsuba BSDF (`"white"`, `"red"`,
    `"green"`), the light's area emitter as the emission of its mesh, and Mitsuba's camera
    (eye `(0, 0, 3.9)`, vertical field of view 39.3077°). Mitsuba's `diffuse` BSDF is
    one-sided, so every material is made one-sided (`MaterialTable.two_sided`). The light
    shares the white BSDF object, so its reflectance is tied to the walls'.

    **Returns:** `(scene, mi_scene, reflectances)`: the mcrender `Scene`, the loaded
    Mitsuba scene, and Mitsuba's reflectances `{"white": rgb, "red": rgb, "green": rgb}`.
    """
    import dataclasses

    from mcrender import Camera, Mesh, Scene
    from mcrender.bsdf import Lambert

    mi = setup() if mi is None else mi
    desc = mi.cornell_box()
    width, height = resolution
    desc["sensor"]["film"].update(width=width, height=height, rfilter={"type": "box"})
    desc["integrator"] = {"type": "path", "max_depth": max_depth, "rr_depth": max_depth + 1}
    mi_scene = mi.load_dict(desc)
    bsdfs, reflectances, meshes = {}, {}, []
    # Mitsuba's shape order (and a merged mesh's triangle order) varies from load to load;
    # sorted, the rebuilt scene is the same every run (and its compiled programs too).
    shapes = sorted(mi_scene.shapes(), key=lambda s: (s.emitter() is not None, s.bsdf().id()))
    for shape in shapes:
        bsdf_id = shape.bsdf().id()
        rho = np.array(mi.traverse(shape.bsdf())["reflectance.value"], np.float64).reshape(3)
        if bsdf_id not in bsdfs:
            bsdfs[bsdf_id] = Lambert(rho)
            reflectances[bsdf_id] = rho
        emitter = shape.emitter()
        emission = None
        if emitter is not None:
            emission = np.array(mi.traverse(emitter)["radiance.value"], np.float64).reshape(3)
        vertices = np.array(shape.vertex_positions_buffer(), np.float64).reshape(-1, 3)
        faces = np.array(shape.faces_buffer(), np.int64).reshape(-1, 3)
        triangles = vertices[faces]  # unshared vertices, triangles in lexicographic order
        triangles = triangles[np.lexsort(triangles.reshape(-1, 9).T[::-1])]
        vertices, faces = triangles.reshape(-1, 3), np.arange(3 * len(triangles)).reshape(-1, 3)
        name = shape.id() if emitter is not None else bsdf_id  # "light", or the BSDF's id
        meshes.append(Mesh(vertices, faces, bsdfs[bsdf_id], emission=emission, name=name))
    sensor = desc["sensor"]
    camera = Camera.look_at(
        (0.0, 0.0, 3.9), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), fov=sensor["fov"], resolution=resolution
    )
    scene = Scene.from_meshes(meshes, camera=camera, name="Mitsuba 3's cornell_box()")
    one_sided = dataclasses.replace(scene.materials, two_sided=(False,) * scene.num_materials)
    return dataclasses.replace(scene, materials=one_sided), mi_scene, reflectances

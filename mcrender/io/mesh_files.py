"""Triangle-mesh files through trimesh: OBJ (+MTL), PLY, STL and GLB.

`read_mesh_file` walks the file's scene graph (applying each node's transform),
turns each file material into a `Lambert` and assembles the scene's fields;
`mcrender.scene.load` calls it.
"""

import os
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from mcrender.assembly import (
    SceneError,
    _assemble,
    _rgb_tuple,
    _smooth_normals,
    assemble,
)
from mcrender.bsdf import AbstractBSDF, Lambert
from mcrender.camera import Camera
from mcrender.emitters import ConstantSky, PointLights

__all__ = ["SUPPORTED_FORMATS", "read_mesh_file"]

SUPPORTED_FORMATS = (".obj", ".ply", ".stl", ".glb")
"""File formats `read_mesh_file` reads (through trimesh)."""


def read_mesh_file(
    path: str | os.PathLike,
    *,
    camera: Camera | None = None,
    emitters: Sequence[PointLights | ConstantSky] = (),
    default_material: AbstractBSDF | None = None,
    shading_normals: str = "file",
    light_selection: str = "power",
    two_sided: bool | None = None,
) -> dict:
    """Load a triangle scene from an OBJ (+MTL), PLY, STL or GLB file through trimesh.

    Every geometry of the file (with its scene-graph transform applied) is
    concatenated; each file material becomes a `Lambert` material:

    - OBJ/MTL: `Kd` is the albedo, `Ke` (where present) the emitted radiance.
    - GLB: `baseColorFactor` (RGB) is the albedo, `emissiveFactor` the radiance
      (trimesh stores the base color as 8-bit, so it is quantized to 1/255).
    - PLY, STL and geometry without a material: `default_material` (`Lambert(0.5)`).

    **Arguments:**

    - `path`: the file.
    - `camera`: a `Camera` (files carry none that is read).
    - `emitters`: extra `PointLights` / `ConstantSky`.
    - `default_material`: the BSDF of geometry without a material.
    - `shading_normals`: `"file"` (the file's vertex normals where it has them, else
      flat), `"flat"` or `"smooth"` (area-weighted vertex normals).
    - `light_selection`: `"power"` or `"uniform"`.
    - `two_sided`: `None` (the default: every file material is a two-sided `Lambert`),
      or `False` to make the materials one-sided (black seen from behind the winding's
      front), `True` likewise two-sided (a dielectric `default_material` keeps its
      orientation).

    **Returns:**

    The fields of a validated `Scene` (`assemble`). Raises `SceneError` for a missing,
    unreadable or malformed file, an unsupported format, or invalid contents; warns when
    it drops degenerate triangles.
    """
    import trimesh

    path = os.fspath(path)
    source = f"scene file {path!r}"
    if shading_normals not in ("file", "flat", "smooth"):
        raise ValueError(
            f"`shading_normals` must be 'file', 'flat' or 'smooth', got {shading_normals!r}."
        )
    if not os.path.exists(path):
        raise SceneError(f"Could not read the {source}: no such file.")
    if os.path.isdir(path):
        raise SceneError(f"Could not read the {source}: it is a directory.")
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in SUPPORTED_FORMATS:
        raise SceneError(
            f"The {source} has the unsupported format {suffix or '(no extension)'!r}; "
            f"supported formats are {', '.join(SUPPORTED_FORMATS)} (and Mitsuba scenes, "
            ".xml, through mcrender.scene.load)."
        )
    if not os.access(path, os.R_OK):
        raise SceneError(f"Could not read the {source}: permission denied.")
    try:
        loaded = trimesh.load(path, force="scene", process=False)
        meshes = _scene_instances(loaded, shading_normals)
    except IndexError as err:
        raise SceneError(
            f"The {source} has faces that reference missing vertices ({err})."
        ) from None
    except Exception as err:  # trimesh raises many types for malformed files
        raise SceneError(
            f"Could not read the {source}: it is not a valid {suffix[1:].upper()} file "
            f"({type(err).__name__}: {err})."
        ) from None
    if not meshes:
        raise SceneError(f"The {source} is empty: it has no triangles.")

    default = default_material if default_material is not None else Lambert(0.5)
    parts, bsdfs, names, emission, by_key = [], [], [], [], {}
    for m, v, f, normals in meshes:
        name, albedo, radiance = _file_material(m)
        key = (name, albedo, radiance)
        if key not in by_key:
            by_key[key] = len(bsdfs)
            if albedo is None:
                bsdfs.append(default)
            else:
                _check_albedo(albedo, name, source)
                bsdfs.append(Lambert(jnp.asarray(albedo, jnp.float32)))
            names.append(name)
            emission.append(radiance)
        parts.append((v, f, normals, by_key[key], np.zeros(3)))
    vertices, faces, ids, normals, _ = _assemble(parts)
    return assemble(
        vertices=vertices,
        faces=faces,
        material_ids=ids,
        bsdfs=bsdfs,
        names=names,
        emission=np.asarray(emission, np.float64),
        normals=normals,
        velocities=None,
        extra_emitters=emitters,
        camera=camera,
        light_selection=light_selection,
        source=source,
        two_sided=two_sided,
    )


def _scene_instances(loaded, shading_normals: str) -> list:
    """`(geometry, vertices, faces, normals or None)` of every triangle-mesh instance.

    Walks the scene graph and applies each node's transform (vertices by the affine map,
    normals by the inverse transpose, and the winding reversed under a reflection). Our
    own walk, because trimesh's `dump` drops vertex normals read from the file.
    """
    import trimesh

    out = []
    for node in loaded.graph.nodes_geometry:
        transform, geometry_name = loaded.graph[node]
        mesh = loaded.geometry[geometry_name]
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue
        linear, shift = np.asarray(transform, np.float64)[:3, :3], transform[:3, 3]
        local_v = np.asarray(mesh.vertices, np.float64)
        f = np.asarray(mesh.faces, np.int64)
        normals = _file_normals(mesh, local_v, f, shading_normals)
        if normals is not None:
            normals = normals @ np.linalg.inv(linear)  # rows: n^T M^-1 = (M^-T n)^T
        if np.linalg.det(linear) < 0:
            f = f[:, ::-1]
        out.append((mesh, local_v @ linear.T + shift, f, normals))
    return out


def _check_albedo(albedo, name, source) -> None:
    """A file material's albedo must lie in [0, 1] (checked before building the BSDF)."""
    a = np.asarray(albedo)
    if not (np.all(np.isfinite(a)) and np.all(a >= 0) and np.all(a <= 1)):
        raise SceneError(
            f"The {source} gives material {name!r} the albedo {a.tolist()} outside [0, 1]; "
            "a reflectance must lie in [0, 1] to conserve energy."
        )


def _file_material(mesh) -> tuple[str, tuple | None, tuple]:
    """`(name, albedo or None, emitted radiance)` of a trimesh geometry's material."""
    from trimesh.visual.material import PBRMaterial, SimpleMaterial

    material = getattr(mesh.visual, "material", None)
    if isinstance(material, SimpleMaterial):
        extra = getattr(material, "kwargs", {}) or {}
        kd = extra.get("kd")
        if kd is None:
            kd = np.asarray(material.diffuse, np.float64)[:3] / 255.0
        ke = extra.get("ke", (0.0, 0.0, 0.0))
        return (
            str(material.name),
            _rgb_tuple(np.asarray(kd, np.float64)),
            _rgb_tuple(np.asarray([float(x) for x in np.atleast_1d(ke)])),
        )
    if isinstance(material, PBRMaterial):
        base = material.baseColorFactor
        albedo = None
        if base is not None:
            base = np.asarray(base)
            scale = 255.0 if base.dtype.kind in "ui" else 1.0  # trimesh keeps uint8 RGBA
            albedo = _rgb_tuple(base[:3].astype(np.float64) / scale)
        emissive = material.emissiveFactor
        radiance = (0.0, 0.0, 0.0) if emissive is None else _rgb_tuple(np.asarray(emissive)[:3])
        return str(material.name), albedo, radiance
    return "default", None, (0.0, 0.0, 0.0)


def _file_normals(mesh, v, f, mode) -> np.ndarray | None:
    """Vertex normals per `mode`: the file's (if present), smooth, or `None` (flat)."""
    if mode == "flat":
        return None
    if mode == "file":
        cache = getattr(mesh, "_cache", None)
        has = cache is not None and "vertex_normals" in cache
        return np.asarray(mesh.vertex_normals, np.float64) if has else None
    if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
        return None  # left for `assemble` to report the bad faces
    return _smooth_normals(v, f)

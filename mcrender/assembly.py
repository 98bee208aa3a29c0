"""Host-side scene assembly: meshes in, validated flat arrays, BVHs and lights out.

Every scene constructor (`Scene.from_arrays`, `Scene.from_meshes`, the file loaders)
ends in `assemble`, which checks everything on the host and raises `SceneError` with
a sentence naming the problem and the source: shapes and NaNs of vertices and faces,
face indices, material ids, reflectances outside [0, 1], negative or non-finite
emission and lights. It then drops degenerate (zero-area) triangles with a warning,
orders static triangles before moving meshes, builds the BVHs (one static, one per
moving mesh) and the emitters (area lights from emissive materials, point lights,
the sky) with their light-selection distribution.

**Motion.** A mesh may move with a constant velocity `v` (rigid translation): at time
`tau` (drawn in the camera's shutter interval) its vertices are `p + tau v`. Moving
meshes get their own BVH, traversed with the ray translated by `-tau v`, so no BVH is
rebuilt or refit; static geometry shares one BVH. Triangles are ordered static
first, then each moving mesh as a contiguous block. Moving meshes cannot emit.
"""

import dataclasses
import warnings
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender import geometry
from mcrender._typing import Vec3
from mcrender.bsdf import AbstractBSDF, Dielectric
from mcrender.emitters import AreaLights, ConstantSky, Emitters, PointLights
from mcrender.materials import MaterialTable

__all__ = ["Mesh", "MovingMesh", "SceneError", "assemble"]


class SceneError(ValueError):
    """An invalid scene; the message names the problem and the file (or constructor)."""


@dataclasses.dataclass
class Mesh:
    """A triangle mesh with one material, to combine with others in `Scene.from_meshes`.

    **Fields:**

    - `vertices`: `(V, 3)` positions (at time 0 when the mesh moves).
    - `faces`: `(F, 3)` vertex indices, counterclockwise seen from the front.
    - `material`: its BSDF (default: `Lambert(0.5)`).
    - `emission`: RGB radiance emitted from the front side, or `None`.
    - `velocity`: constant velocity `v` (position at time `tau` is `p + tau v`), or `None`.
    - `normals`: `(V, 3)` shading normals, or `None` for flat shading.
    - `name`: used for the material's name and in error messages.
    - `two_sided`: whether the material scatters on both sides (`True`), only on the
      front side, the side of `(p1 - p0) x (p2 - p0)` (`False`: black from behind, as
      Mitsuba's BSDFs are unless wrapped in `twosided`), or `None`: the default,
      two-sided for opaque BSDFs, one-sided for dielectrics (which cannot be
      two-sided: their inside is the back side).
    """

    vertices: Any
    faces: Any
    material: AbstractBSDF | None = None
    emission: Any = None
    velocity: Any = None
    normals: Any = None
    name: str = "mesh"
    two_sided: bool | None = None


class MovingMesh(eqx.Module):
    """A block of triangles translating with a constant velocity, with its own BVH."""

    bvh: Any
    velocity: Vec3
    first: int = eqx.field(static=True)
    count: int = eqx.field(static=True)


def _host_vertices(vertices, source: str) -> np.ndarray:
    """`(V, 3)` float64 vertices, or `SceneError` for a bad shape or NaN/Inf values."""
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise SceneError(f"{source}: the vertices are not a numeric array ({err}).") from None
    if v.ndim != 2 or v.shape[1] != 3:
        raise SceneError(f"{source}: the vertices must have shape (V, 3), got {v.shape}.")
    bad = ~np.all(np.isfinite(v), axis=1)
    if np.any(bad):
        first = int(np.flatnonzero(bad)[0])
        raise SceneError(
            f"{source}: {int(bad.sum())} vertices have NaN or infinite coordinates "
            f"(the first is vertex {first}: {v[first].tolist()})."
        )
    return v


def _host_faces(faces, source: str) -> np.ndarray:
    """`(F, 3)` int64 faces, or `SceneError` for a bad shape or dtype."""
    f = np.asarray(faces)
    if f.size == 0:
        f = f.reshape(0, 3)
    if f.ndim != 2 or f.shape[1] != 3:
        raise SceneError(f"{source}: the faces must have shape (F, 3), got {f.shape}.")
    if not np.issubdtype(f.dtype, np.integer):
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise SceneError(f"{source}: the faces must hold integer vertex indices.")
    return f.astype(np.int64)


def _rgb_tuple(x) -> tuple[float, float, float]:
    """An RGB triple of floats (a scalar means gray)."""
    a = np.broadcast_to(np.asarray(x, np.float64), (3,))
    return tuple(float(c) for c in a)


def _smooth_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals `n_i = sum over faces at i of (e1 x e2)` (unnormalized)."""
    c = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], c)
    return n


def _split_flat(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A flat-shaded mesh as unshared vertices whose normals are their face's normal.

    Needed when flat meshes are combined with smooth ones: vertex normals are then
    stored for every vertex, and a flat face must not share them.
    """
    corners = v[f].reshape(-1, 3)
    c = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return corners, np.arange(corners.shape[0]).reshape(-1, 3), np.repeat(c, 3, axis=0)


def _assemble(parts) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Concatenate `(vertices, local faces, normals or None, material id, velocity)` parts.

    **Returns:** `(vertices, faces, material_ids, normals or None, per-face velocities)`.
    """
    any_normals = any(p[2] is not None for p in parts)
    vs, fs, ids, ns, vels = [], [], [], [], []
    offset = 0
    for v, f, n, material_id, velocity in parts:
        if any_normals and n is None:
            if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
                n = np.zeros_like(v)  # left for `assemble` to report the bad faces
            else:
                v, f, n = _split_flat(v, f)
        vs.append(v)
        fs.append(f + offset)
        ids.append(np.full(f.shape[0], material_id))
        ns.append(n)
        vels.append(np.broadcast_to(velocity, (f.shape[0], 3)))
        offset += v.shape[0]
    normals = np.concatenate(ns) if any_normals else None
    return (
        np.concatenate(vs),
        np.concatenate(fs),
        np.concatenate(ids),
        normals,
        np.concatenate(vels),
    )


_DOMAIN_RULES = {
    "reflectance": (
        lambda x: (x >= 0) & (x <= 1),
        "outside [0, 1]; a reflectance must lie in [0, 1] to conserve energy",
    ),
    "exponent": (lambda x: x >= 0, "below 0; a lobe exponent must be >= 0"),
    "scale": (lambda x: x > 0, "not positive; a scale must be > 0"),
    "ior": (lambda x: x > 0, "not positive; an index of refraction must be > 0"),
}
"""Per parameter domain (`AbstractBSDF.parameter_domains`): the valid values, and why."""


def _check_parameters(bsdf: AbstractBSDF, where: str) -> None:
    """Every parameter of `bsdf` is finite and in its domain, or `SceneError` naming it."""
    for field, domain in type(bsdf).parameter_domains.items():
        value = getattr(bsdf, field)
        if isinstance(value, jax.core.Tracer):
            continue
        value = np.asarray(value)
        valid, reason = _DOMAIN_RULES[domain]
        if not np.all(np.isfinite(value)):
            raise SceneError(f"{where} has a non-finite {field} {value.tolist()}.")
        if not np.all(valid(value)):
            raise SceneError(f"{where} has {field} {value.tolist()} {reason}.")


def _check_materials(bsdfs, names, emission, source) -> np.ndarray:
    """Validate the BSDFs' reflectances and the emission table; return `(K, 3)` emission."""
    if len(bsdfs) == 0:
        raise SceneError(f"{source}: no materials were given.")
    for k, bsdf in enumerate(bsdfs):
        if not isinstance(bsdf, AbstractBSDF):
            raise SceneError(
                f"{source}: material {k} ({names[k]!r}) is a {type(bsdf).__name__}, "
                "not a BSDF (an mcrender.bsdf model)."
            )
        _check_parameters(bsdf, f"{source}: material {k} ({names[k]!r})")
    if emission is None:
        return np.zeros((len(bsdfs), 3))
    table = np.asarray(emission, np.float64)
    if table.shape != (len(bsdfs), 3):
        raise SceneError(
            f"{source}: the emission table must have shape ({len(bsdfs)}, 3) "
            f"(one RGB radiance per material), got {table.shape}."
        )
    for k in range(len(bsdfs)):
        if not np.all(np.isfinite(table[k])):
            raise SceneError(
                f"{source}: material {k} ({names[k]!r}) has a non-finite emitted radiance "
                f"{table[k].tolist()}."
            )
        if np.any(table[k] < 0):
            raise SceneError(
                f"{source}: material {k} ({names[k]!r}) has a negative emitted radiance "
                f"{table[k].tolist()}; radiance must be >= 0."
            )
    return table


def _two_sided_flags(bsdfs, two_sided, names, source) -> tuple[bool, ...]:
    """Each material's sidedness: `two_sided[k]`, or the default where it is `None`.

    The default is two-sided for opaque BSDFs and one-sided for dielectrics; a
    two-sided dielectric is refused (its back side is its inside).
    """
    if two_sided is None:
        two_sided = [None] * len(bsdfs)
    elif isinstance(two_sided, bool):
        two_sided = [two_sided if not isinstance(b, Dielectric) else None for b in bsdfs]
    else:
        two_sided = list(two_sided)
        if len(two_sided) != len(bsdfs):
            raise SceneError(
                f"{source}: `two_sided` must be one flag (or None) per material: got "
                f"{len(two_sided)} for {len(bsdfs)} materials."
            )
    flags = []
    for k, (bsdf, flag) in enumerate(zip(bsdfs, two_sided, strict=True)):
        dielectric = isinstance(bsdf, Dielectric)
        if flag is None:
            flags.append(not dielectric)
        elif not isinstance(flag, bool | np.bool_):
            raise SceneError(
                f"{source}: material {k} ({names[k]!r}) has `two_sided` {flag!r}; it must be "
                "True, False or None (the default)."
            )
        elif flag and dielectric:
            raise SceneError(
                f"{source}: material {k} ({names[k]!r}) is a Dielectric and cannot be "
                "two-sided: its back side is its inside (pass two_sided=False or None)."
            )
        else:
            flags.append(bool(flag))
    return tuple(flags)


def _collect_emitters(extra, source) -> tuple[PointLights | None, ConstantSky | None]:
    """Split `emitters=` into concatenated point lights and at most one sky, validated."""
    points, skies = [], []
    for e in extra:
        if isinstance(e, PointLights):
            points.append(e)
        elif isinstance(e, ConstantSky):
            skies.append(e)
        else:
            raise SceneError(
                f"{source}: `emitters` may hold PointLights and ConstantSky, got a "
                f"{type(e).__name__} (area lights come from emissive materials)."
            )
    if len(skies) > 1:
        raise SceneError(f"{source}: at most one ConstantSky is allowed, got {len(skies)}.")
    point = None
    if points:
        positions = np.concatenate([np.asarray(p.positions) for p in points])
        intensities = np.concatenate([np.asarray(p.intensities) for p in points])
        if not np.all(np.isfinite(positions)):
            raise SceneError(f"{source}: a point light has a NaN or infinite position.")
        if not np.all(np.isfinite(intensities)) or np.any(intensities < 0):
            raise SceneError(
                f"{source}: a point light has a negative or non-finite intensity "
                f"({intensities.tolist()}); intensity must be finite and >= 0."
            )
        point = PointLights(positions, intensities)
    sky = skies[0] if skies else None
    if sky is not None:
        radiance = np.asarray(sky.radiance)
        if not np.all(np.isfinite(radiance)) or np.any(radiance < 0):
            raise SceneError(
                f"{source}: the sky has a negative or non-finite radiance {radiance.tolist()}; "
                "radiance must be finite and >= 0."
            )
    return point, sky


def assemble(
    *,
    vertices,
    faces: np.ndarray,
    material_ids: np.ndarray,
    bsdfs: list,
    names,
    emission,
    normals,
    velocities,
    extra_emitters,
    camera,
    light_selection: str,
    source: str,
    two_sided=None,
) -> dict:
    """Validate on the host, drop degenerate triangles, order, and build BVHs + lights.

    `two_sided` is `None` (every material's default), one bool for every opaque
    material, or one `True`/`False`/`None` per material (`Mesh.two_sided` says what
    they mean).

    **Returns:** the fields of a `Scene`, as keyword arguments for its constructor.
    """
    v = _host_vertices(vertices, source)
    f = _host_faces(faces, source)
    if f.shape[0] == 0:
        raise SceneError(f"{source}: the scene is empty (it has no triangles).")
    if np.any(f < 0) or np.any(f >= v.shape[0]):
        bad = np.flatnonzero(np.any((f < 0) | (f >= v.shape[0]), axis=1))
        first = int(bad[0])
        raise SceneError(
            f"{source}: {bad.size} faces reference missing vertices (the first is face "
            f"{first} with indices {f[first].tolist()}, but there are only {v.shape[0]} "
            "vertices)."
        )
    names = list(names) if names is not None else [f"material_{k}" for k in range(len(bsdfs))]
    if len(names) != len(bsdfs):
        raise SceneError(f"{source}: {len(names)} material names for {len(bsdfs)} materials.")
    ids = np.asarray(material_ids)
    if ids.shape != (f.shape[0],) or not np.issubdtype(ids.dtype, np.integer):
        raise SceneError(
            f"{source}: the material ids must be {f.shape[0]} integers (one per face), "
            f"got shape {ids.shape} and dtype {ids.dtype}."
        )
    bad = np.flatnonzero((ids < 0) | (ids >= len(bsdfs)))
    if bad.size:
        first = int(bad[0])
        raise SceneError(
            f"{source}: triangle {first} has material id {int(ids[first])}, which has no "
            f"material ({len(bsdfs)} materials are given, ids 0 to {len(bsdfs) - 1})."
        )
    table = _check_materials(bsdfs, names, emission, source)
    sidedness = _two_sided_flags(bsdfs, two_sided, names, source)
    point, sky = _collect_emitters(extra_emitters, source)
    if normals is not None:
        normals = np.asarray(normals, np.float64)
        if normals.shape != v.shape or not np.all(np.isfinite(normals)):
            raise SceneError(
                f"{source}: the vertex normals must be finite with shape {v.shape}, got "
                f"shape {normals.shape}."
            )
    vel = np.zeros((f.shape[0], 3)) if velocities is None else np.asarray(velocities, np.float64)

    # Degenerate triangles: zero area relative to the scene's size (float64).
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    double_area = np.linalg.norm(cross, axis=1)
    diagonal = float(np.linalg.norm(np.ptp(v[f].reshape(-1, 3), axis=0)))
    degenerate = double_area <= 1e-14 * max(diagonal, 1e-30) ** 2
    if np.any(degenerate):
        count = int(degenerate.sum())
        warnings.warn(
            f"{source}: dropped {count} degenerate (zero-area) triangle"
            f"{'s' if count != 1 else ''} of {f.shape[0]}.",
            stacklevel=3,
        )
        keep = ~degenerate
        f, ids, cross, double_area, vel = (
            f[keep],
            ids[keep],
            cross[keep],
            double_area[keep],
            vel[keep],
        )
        if f.shape[0] == 0:
            raise SceneError(f"{source}: the scene is empty (every triangle is degenerate).")

    # Static triangles first, then each moving mesh (distinct velocity) as one block.
    moving_mask = np.any(vel != 0, axis=1)
    unique_vel = np.unique(vel[moving_mask], axis=0) if np.any(moving_mask) else np.zeros((0, 3))
    block = np.zeros(f.shape[0], np.int64)
    for b, u in enumerate(unique_vel):
        block[np.all(vel == u, axis=1)] = b + 1
    order = np.argsort(block, kind="stable")
    f, ids, cross, double_area, block = (
        f[order],
        ids[order],
        cross[order],
        double_area[order],
        block[order],
    )
    emissive_material = np.any(table > 0, axis=1)
    if np.any(emissive_material[ids] & (block > 0)):
        raise SceneError(
            f"{source}: a moving mesh emits light; moving area lights are not supported "
            "(give the emitting mesh no velocity)."
        )

    v32 = v.astype(np.float32)
    num_static = int(np.sum(block == 0))
    bvh = geometry.build_bvh(v32, f[:num_static].astype(np.int32)) if num_static else None
    moving = []
    for b, u in enumerate(unique_vel):
        sel = np.flatnonzero(block == b + 1)
        sub_f = f[sel]
        used, local = np.unique(sub_f, return_inverse=True)
        sub_bvh = geometry.build_bvh(v32[used], local.reshape(-1, 3).astype(np.int32))
        moving.append(
            MovingMesh(
                bvh=sub_bvh,
                velocity=jnp.asarray(u, jnp.float32),
                first=int(sel[0]),
                count=int(sel.size),
            )
        )

    geometric_normals = cross / double_area[:, None]
    areas = 0.5 * double_area
    area_lights = _area_lights(v, f, ids, geometric_normals, areas, table)
    lo, hi = v.min(axis=0), v.max(axis=0)
    emitters = Emitters.build(
        point=point,
        area=area_lights,
        sky=sky,
        num_triangles=f.shape[0],
        scene_radius=0.5 * float(np.linalg.norm(hi - lo)),
        scene_center=0.5 * (lo + hi),
        strategy=light_selection,
    )
    vertex_normals = None
    if normals is not None:
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        vertex_normals = jnp.asarray(
            np.where(length > 0, normals / np.where(length > 0, length, 1.0), 0.0), jnp.float32
        )
    materials = MaterialTable(bsdfs, names, two_sided=sidedness)
    return dict(
        vertices=jnp.asarray(v32),
        faces=jnp.asarray(f, jnp.int32),
        vertex_normals=vertex_normals,
        geometric_normals=jnp.asarray(geometric_normals, jnp.float32),
        areas=jnp.asarray(areas, jnp.float32),
        material_ids=jnp.asarray(ids, jnp.int32),
        materials=materials,
        emitters=emitters,
        camera=camera,
        bvh=bvh,
        moving=tuple(moving),
        source=source,
    )


def _area_lights(v, f, ids, normals, areas, table) -> AreaLights | None:
    """The emissive triangles, grouped by emissive material (groups in material order)."""
    emissive_material = np.flatnonzero(np.any(table > 0, axis=1))
    if emissive_material.size == 0:
        return None
    group_of_material = np.full(table.shape[0], -1)
    group_of_material[emissive_material] = np.arange(emissive_material.size)
    tri = np.flatnonzero(group_of_material[ids] >= 0)
    if tri.size == 0:
        return None
    return AreaLights(
        triangles=jnp.asarray(v[f[tri]], jnp.float32),
        normals=jnp.asarray(normals[tri], jnp.float32),
        areas=jnp.asarray(areas[tri], jnp.float32),
        triangle_ids=jnp.asarray(tri, jnp.int32),
        group=jnp.asarray(group_of_material[ids[tri]], jnp.int32),
        radiance=jnp.asarray(table[emissive_material], jnp.float32),
        group_material=tuple(int(k) for k in emissive_material),
    )

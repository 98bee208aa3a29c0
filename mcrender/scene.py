"""The Scene pytree: triangles, materials, emitters, a camera and the BVH.

A `Scene` is an `equinox.Module` of flat arrays, validated on the host when it is
built (`Scene.from_arrays`, `Scene.from_meshes`, `load`), then passed to jitted
estimators as an ordinary argument. Its queries are the ones integrators need:

- `intersect(origins, directions, times)` -> `SurfaceInteraction` (closest hit) and
  `occluded(origins, directions, t_max, times)` (any hit), through the BVH;
- `bsdf_eval`, `bsdf_sample`, `bsdf_pdf`, `bsdf_is_delta` at a hit, in world space;
- `sample_li`, `pdf_li`, `visible` for next-event estimation and MIS.

**Triangles.** Vertex positions `(V, 3)`, faces `(F, 3)`, per-triangle geometric
normals `n_g = normalize((p1 - p0) x (p2 - p0))` (the winding defines the front side,
which is the emitting side of area lights) and areas, optional per-vertex shading
normals interpolated with the barycentrics (flipped into the hemisphere of `n_g`),
and a material id per triangle (int32).

**Materials.** A material is a BSDF plus an emitted radiance (`L_e = 0` for
non-emitters). `MaterialTable` keeps the BSDFs as a tuple of equinox Modules, one
per material id, so each parameter is its own differentiable leaf; per-hit dispatch
on the traced material id groups BSDFs of identical structure (same class, static
fields and parameter shapes), stacks their parameters and gathers the row of the
hit, then `lax.switch`es over the *groups* only. A Cornell box (four Lamberts) thus
evaluates one Lambert per ray, not four; under `vmap` a `switch` evaluates every
branch, so the cost grows with the number of distinct BSDF types, not materials.

**Motion.** A mesh may move with a constant velocity `v` (rigid translation): at time
`tau` (drawn in the camera's shutter interval) its vertices are `p + tau v`. Moving
meshes get their own BVH, traversed with the ray translated by `-tau v`, so no BVH is
rebuilt or refit; static geometry shares one BVH. Triangles are ordered static
first, then each moving mesh as a contiguous block. Moving meshes cannot emit.

**Two-sided shading.** Opaque BSDFs are two-sided: the local frame's normal is the
shading normal flipped to the side of `wo`. Dielectrics keep the true orientation
(the inside of a closed mesh is where its normals point away from).
"""

import dataclasses
import os
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender import geometry
from mcrender._typing import RGB, Array, Bool, Float, Int, Scalar, Vec3
from mcrender._xla import materialize
from mcrender.bsdf import AbstractBSDF, Dielectric, Lambert, detached_sample
from mcrender.camera import Camera
from mcrender.emitters import AreaLights, ConstantSky, Emitters, LightSample, PointLights
from mcrender.frame import dot, safe_normalize, to_local, to_world

__all__ = [
    "SUPPORTED_FORMATS",
    "MaterialTable",
    "Mesh",
    "Scene",
    "SceneError",
    "SurfaceInteraction",
    "load",
]

SUPPORTED_FORMATS = (".obj", ".ply", ".stl", ".glb")
"""File formats `load` reads (through trimesh)."""

_REFLECTANCE_FIELDS = ("albedo", "reflectance", "kd", "ks")
"""BSDF fields that are reflectances, validated to lie in [0, 1]."""


_SHADOW_EPSILON = 1e-4
"""Shadow segments stop at `1 - 1e-4` of their length (pbrt's `ShadowEpsilon`)."""


class SceneError(ValueError):
    """An invalid scene; the message names the problem and the file (or constructor)."""


# ----------------------------------------------------------------------------------
# Hits
# ----------------------------------------------------------------------------------


class SurfaceInteraction(eqx.Module):
    """The closest hit of a ray (or a batch of them, with leading axes).

    **Fields:**

    - `hit`: whether the ray hit anything.
    - `t`: the ray parameter of the hit (`inf` on a miss).
    - `position`: the hit point (on a miss: the ray origin).
    - `geometric_normal`: the triangle's unit normal from its winding (front side).
    - `shading_normal`: the interpolated vertex normal, in the hemisphere of
      `geometric_normal` (equal to it for flat-shaded meshes).
    - `wo`: the unit direction back towards the ray origin, `-direction`.
    - `uv`: barycentrics `(b1, b2)` of vertices 1 and 2 of the triangle.
    - `triangle_id`: the hit triangle (`-1` on a miss).
    - `material_id`: its material (`-1` on a miss).
    - `emission`: `L_e(position, wo)`, the radiance the surface emits back along the
      ray (0 for non-emitters, on the back of a one-sided emitter, and on a miss).
    - `time`: the ray's time.
    - `offset_scale`: the largest absolute vertex coordinate of the hit triangle, the
      magnitude that bounds the float error of the hit point (for `spawn_ray`).
    """

    hit: Bool[Array, "*batch"]
    t: Float[Array, "*batch"]
    position: Float[Array, "*batch 3"]
    geometric_normal: Float[Array, "*batch 3"]
    shading_normal: Float[Array, "*batch 3"]
    wo: Float[Array, "*batch 3"]
    uv: Float[Array, "*batch 2"]
    triangle_id: Int[Array, "*batch"]
    material_id: Int[Array, "*batch"]
    emission: Float[Array, "*batch 3"]
    time: Float[Array, "*batch"]
    offset_scale: Float[Array, "*batch"]

    def spawn_ray(self, direction: Float[Array, "*batch 3"]) -> Float[Array, "*batch 3"]:
        """A ray origin for leaving the surface along `direction`, offset past the error.

        `geometry.offset_ray_origin(position, geometric_normal, direction, offset_scale)`:
        the origin moves along `+-n_g` (the side of `direction`) by a bound on the float
        error of the hit point, so the new ray does not re-hit the same triangle.
        """
        return geometry.offset_ray_origin(
            self.position, self.geometric_normal, direction, self.offset_scale
        )


# ----------------------------------------------------------------------------------
# Materials
# ----------------------------------------------------------------------------------


class MaterialTable(eqx.Module):
    r"""The BSDF of every material id, with per-sample dispatch on a traced id.

    `bsdfs[k]` is the BSDF of material `k` (each a differentiable pytree; replace one
    with `eqx.tree_at(lambda s: s.materials.bsdfs[k], scene, new)`). The methods take
    a traced int32 `material_id` (clipped to `[0, K)`) and work in the local shading
    frame (normal `+z`, both directions pointing away), for one sample.

    **Differentiable sampling.** `sample` draws directions, and `pdf` evaluates
    densities, with the parameters detached; the weight is recomputed from `eval`
    (`mcrender.bsdf.detached_sample`): an unbiased gradient, and the path's geometry
    (hence its visibility) does not move with the parameters. Differentiating through
    the sampler instead is biased (1.46x on a glossy plate, `tests/test_direct.py`).

    `sampling` (default: `bsdfs` itself) are the BSDFs that draw the directions and give
    the pdfs. `Scene.with_frozen_sampling()` fixes them at the current parameters, so a
    finite difference in `bsdfs` with the same key changes only the evaluated `f`: the
    function whose derivative the gradient is (gradient checks use it).

    **Fields:**

    - `bsdfs`: tuple of `AbstractBSDF`.
    - `sampling`: tuple of `AbstractBSDF` (same structures) or `None`.
    - `names`: tuple of material names (static).
    - `two_sided`: per material, whether shading flips the frame to the side of `wo`
      (static; `False` for dielectrics).
    """

    bsdfs: tuple[AbstractBSDF, ...]
    sampling: tuple[AbstractBSDF, ...] | None
    names: tuple[str, ...] = eqx.field(static=True)
    two_sided: tuple[bool, ...] = eqx.field(static=True)

    def __init__(
        self,
        bsdfs: Sequence[AbstractBSDF],
        names: Sequence[str] | None = None,
        two_sided: Sequence[bool] | None = None,
        sampling: Sequence[AbstractBSDF] | None = None,
    ):
        """**Arguments:** `bsdfs`; optional `names`, `two_sided` flags and `sampling` BSDFs."""
        bsdfs = tuple(bsdfs)
        self.bsdfs = bsdfs
        self.sampling = None if sampling is None else tuple(sampling)
        if self.sampling is not None and [type(b) for b in self.sampling] != [
            type(b) for b in bsdfs
        ]:
            raise ValueError("`sampling` must hold one BSDF of the same type per material.")
        self.names = (
            tuple(names) if names is not None else tuple(f"material_{k}" for k in range(len(bsdfs)))
        )
        self.two_sided = (
            tuple(bool(x) for x in two_sided)
            if two_sided is not None
            else tuple(not isinstance(b, Dielectric) for b in bsdfs)
        )

    def __len__(self) -> int:
        return len(self.bsdfs)

    def frozen(self) -> "MaterialTable":
        """The table with `sampling` fixed at the current BSDFs (detached)."""
        return dataclasses.replace(self, sampling=jax.lax.stop_gradient(self.bsdfs))

    def _samplers(self) -> tuple[AbstractBSDF, ...]:
        """The detached BSDFs that sample directions and give pdfs."""
        return jax.lax.stop_gradient(self.bsdfs if self.sampling is None else self.sampling)

    def dispatch(self, material_id: Int[Array, ""], fn: Callable[[AbstractBSDF], Any]) -> Any:
        """`fn(bsdf of material_id)` for a traced id: grouped gather, then `lax.switch`.

        Materials whose BSDFs share a pytree structure and parameter shapes form a group;
        a group's parameters are stacked (differentiably) and the hit's row gathered, so
        `fn` runs once per group. `fn` must return the same structure for every group.

        **Arguments:**

        - `material_id`: int scalar (one sample).
        - `fn`: a function of one BSDF, e.g. `lambda b: b.eval(wi, wo)`.

        **Returns:**

        `fn`'s output for the material's BSDF.
        """
        return _dispatch(self.bsdfs, material_id, fn)

    def dispatch_sampling(self, material_id: Int[Array, ""], fn: Callable) -> Any:
        """`fn` of the material's detached *sampling* BSDF (`dispatch` otherwise)."""
        return _dispatch(self._samplers(), material_id, fn)

    def eval(self, material_id: Int[Array, ""], wi: Vec3, wo: Vec3) -> RGB:
        """`f(wi, wo)` of the material's BSDF, without the cosine (local frame)."""
        return self.dispatch(material_id, lambda b: b.eval(wi, wo))

    def pdf(self, material_id: Int[Array, ""], wi: Vec3, wo: Vec3) -> Scalar:
        """The solid-angle density of the material's `sample` producing `wi` (detached)."""
        return self.dispatch_sampling(material_id, lambda b: b.pdf(wi, wo))

    def sample(
        self, material_id: Int[Array, ""], u: Float[Array, "3"], wo: Vec3
    ) -> tuple[Vec3, RGB, Scalar]:
        """`(wi, weight = f cos / pdf, pdf)` (local frame), differentiable as described above."""
        pairs = tuple(zip(self.bsdfs, self._samplers(), strict=True))
        return _dispatch(pairs, material_id, lambda pair: detached_sample(*pair, u, wo))

    def is_delta(self, material_id: Int[Array, ""]) -> Bool[Array, ""]:
        """Whether the material's BSDF is a Dirac delta (mirror, smooth glass)."""
        flags = jnp.asarray([type(b).is_delta for b in self.bsdfs])
        return flags[jnp.clip(material_id, 0, len(self.bsdfs) - 1)]

    def is_two_sided(self, material_id: Int[Array, ""]) -> Bool[Array, ""]:
        """Whether shading flips the frame to the side of `wo` for this material."""
        flags = jnp.asarray(self.two_sided)
        return flags[jnp.clip(material_id, 0, len(self.bsdfs) - 1)]


def _dispatch(items: Sequence[Any], material_id: Int[Array, ""], fn: Callable) -> Any:
    """`fn(items[material_id])` for a traced id (`MaterialTable.dispatch`)."""
    mid = jnp.clip(jnp.asarray(material_id, jnp.int32), 0, len(items) - 1)
    groups = _structure_groups(items)
    group_of = np.zeros(len(items), np.int32)
    row_of = np.zeros(len(items), np.int32)
    for g, members in enumerate(groups):
        group_of[members] = g
        row_of[members] = np.arange(len(members))
    row = jnp.asarray(row_of)[mid]
    branches = [_group_branch(fn, items, members, row) for members in groups]
    if len(branches) == 1:
        return branches[0]()
    return jax.lax.switch(jnp.asarray(group_of)[mid], branches)


def _structure_key(bsdf: Any) -> tuple:
    """What must agree for BSDFs to be stacked: treedef, array shapes/dtypes, other leaves."""
    leaves, treedef = jax.tree.flatten(bsdf)
    signature = []
    for leaf in leaves:
        if eqx.is_array(leaf):
            signature.append(("array", tuple(leaf.shape), jnp.result_type(leaf).name))
        else:
            try:
                hash(leaf)
                signature.append(("value", leaf))
            except TypeError:
                signature.append(("object", id(leaf)))
    return (treedef, tuple(signature))


def _structure_groups(bsdfs: Sequence[Any]) -> list[list[int]]:
    """Material ids grouped by `_structure_key`, in order of first appearance."""
    groups: dict[tuple, list[int]] = {}
    for k, bsdf in enumerate(bsdfs):
        groups.setdefault(_structure_key(bsdf), []).append(k)
    return list(groups.values())


def _group_branch(fn, bsdfs, members, row) -> Callable[[], Any]:
    """A zero-argument branch: `fn` of the member BSDF at `row` (stacked if several)."""
    if len(members) == 1:
        bsdf = bsdfs[members[0]]
        return lambda: fn(bsdf)

    def branch():
        stacked = jax.tree.map(
            lambda *xs: jnp.stack(xs) if eqx.is_array(xs[0]) else xs[0],
            *[bsdfs[k] for k in members],
        )
        picked = jax.tree.map(lambda x: x[row] if eqx.is_array(x) else x, stacked)
        return fn(picked)

    return branch


# ----------------------------------------------------------------------------------
# Meshes (host-side descriptions to combine)
# ----------------------------------------------------------------------------------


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
    """

    vertices: Any
    faces: Any
    material: AbstractBSDF | None = None
    emission: Any = None
    velocity: Any = None
    normals: Any = None
    name: str = "mesh"


class _MovingMesh(eqx.Module):
    """A block of triangles translating with a constant velocity, with its own BVH."""

    bvh: Any
    velocity: Vec3
    first: int = eqx.field(static=True)
    count: int = eqx.field(static=True)


# ----------------------------------------------------------------------------------
# The scene
# ----------------------------------------------------------------------------------


class Scene(eqx.Module):
    """Triangles, materials, emitters, a camera and a BVH, as one pytree.

    Build with `Scene.from_arrays`, `Scene.from_meshes` or `mcrender.scene.load`; the
    constructors validate everything on the host and raise `SceneError`.

    **Fields:**

    - `vertices`: `(V, 3)` positions (moving meshes: at time 0).
    - `faces`: `(F, 3)` int32 vertex indices.
    - `vertex_normals`: `(V, 3)` unit shading normals, or `None` (flat shading).
    - `geometric_normals`: `(F, 3)` unit normals from the winding.
    - `areas`: `(F,)` triangle areas.
    - `material_ids`: `(F,)` int32 material of each triangle.
    - `materials`: the `MaterialTable`.
    - `emitters`: the `Emitters` (area lights reference the emissive triangles).
    - `camera`: a `Camera` or `None`.
    - `bvh`: the BVH of the static triangles (`None` if every mesh moves).
    - `moving`: the moving meshes, each with its BVH and velocity.
    - `source`: the file or constructor the scene came from (static, for messages).
    """

    vertices: Float[Array, "v 3"]
    faces: Int[Array, "f 3"]
    vertex_normals: Float[Array, "v 3"] | None
    geometric_normals: Float[Array, "f 3"]
    areas: Float[Array, " f"]
    material_ids: Int[Array, " f"]
    materials: MaterialTable
    emitters: Emitters
    camera: Camera | None
    bvh: Any
    moving: tuple[_MovingMesh, ...]
    source: str = eqx.field(static=True)

    # ----- construction --------------------------------------------------------------

    @classmethod
    def from_arrays(
        cls,
        vertices,
        faces,
        material_ids,
        materials: Sequence[AbstractBSDF],
        *,
        emission=None,
        emitters: Sequence[PointLights | ConstantSky] = (),
        camera: Camera | None = None,
        vertex_normals=None,
        material_names: Sequence[str] | None = None,
        light_selection: str = "power",
        name: str = "Scene.from_arrays",
    ) -> "Scene":
        """A static scene from flat arrays built in code.

        **Arguments:**

        - `vertices`: `(V, 3)` positions; `faces`: `(F, 3)` vertex indices.
        - `material_ids`: `(F,)` ints in `[0, K)`, or one int for every triangle.
        - `materials`: the `K` BSDFs.
        - `emission`: `(K, 3)` emitted radiance per material (or `None`: no area lights).
        - `emitters`: extra lights: any number of `PointLights`, at most one `ConstantSky`.
        - `camera`: a `Camera` (optional; rendering needs one).
        - `vertex_normals`: `(V, 3)` shading normals, or `None` for flat shading.
        - `material_names`: names for messages and inspection.
        - `light_selection`: `"power"` or `"uniform"` (see `Emitters.build`).
        - `name`: the source named in error messages.

        **Returns:**

        A validated `Scene`. Degenerate (zero-area) triangles are dropped with a warning.
        """
        faces_np = _host_faces(faces, name)
        ids = np.asarray(material_ids)
        if ids.ndim == 0:
            ids = np.full(faces_np.shape[0], int(ids))
        return _build(
            vertices=vertices,
            faces=faces_np,
            material_ids=ids,
            bsdfs=list(materials),
            names=material_names,
            emission=emission,
            normals=vertex_normals,
            velocities=None,
            extra_emitters=emitters,
            camera=camera,
            light_selection=light_selection,
            source=name,
        )

    @classmethod
    def from_meshes(
        cls,
        meshes: Sequence[Mesh],
        *,
        emitters: Sequence[PointLights | ConstantSky] = (),
        camera: Camera | None = None,
        light_selection: str = "power",
        name: str = "Scene.from_meshes",
    ) -> "Scene":
        """A scene combining several meshes, each with a material, emission and motion.

        Each mesh becomes one material (its BSDF with its emission); meshes sharing the
        same BSDF object and emission share a material id.

        **Arguments:**

        - `meshes`: the `Mesh`es.
        - `emitters`, `camera`, `light_selection`, `name`: as in `from_arrays`.

        **Returns:**

        A validated `Scene`.
        """
        if len(meshes) == 0:
            raise SceneError(f"{name}: the scene is empty (no meshes were given).")
        parts, bsdfs, names, emission, keys = [], [], [], [], {}
        for m in meshes:
            where = f"{name} (mesh {m.name!r})"
            v = _host_vertices(m.vertices, where)
            f = _host_faces(m.faces, where)
            material = m.material if m.material is not None else Lambert(0.5)
            radiance = (0.0, 0.0, 0.0) if m.emission is None else _rgb_tuple(m.emission)
            key = (id(material), radiance)
            if key not in keys:
                keys[key] = len(bsdfs)
                bsdfs.append(material)
                names.append(m.name)
                emission.append(radiance)
            velocity = np.zeros(3) if m.velocity is None else np.asarray(m.velocity, np.float64)
            if velocity.shape != (3,) or not np.all(np.isfinite(velocity)):
                raise SceneError(
                    f"{where}: the velocity must be a finite 3-vector, got {m.velocity!r}."
                )
            normals = None if m.normals is None else np.asarray(m.normals, np.float64)
            if normals is not None and normals.shape != v.shape:
                raise SceneError(
                    f"{where}: the normals must have the vertices' shape {v.shape}, got "
                    f"{normals.shape}."
                )
            parts.append((v, f, normals, keys[key], velocity))
        vertices, faces, ids, normals, velocities = _assemble(parts)
        return _build(
            vertices=vertices,
            faces=faces,
            material_ids=ids,
            bsdfs=bsdfs,
            names=names,
            emission=np.asarray(emission),
            normals=normals,
            velocities=velocities,
            extra_emitters=emitters,
            camera=camera,
            light_selection=light_selection,
            source=name,
        )

    # ----- properties ----------------------------------------------------------------

    @property
    def num_triangles(self) -> int:
        """`F`, the number of triangles."""
        return self.faces.shape[0]

    @property
    def num_materials(self) -> int:
        """`K`, the number of materials."""
        return len(self.materials)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The axis-aligned bounding box `(lo, hi)` of the vertices at time 0 (host)."""
        v = np.asarray(self.vertices)
        return v.min(axis=0), v.max(axis=0)

    @property
    def emission(self) -> Float[Array, "k 3"]:
        """The emitted radiance of each material (`(K, 3)`, 0 for non-emitters)."""
        table = jnp.zeros((self.num_materials, 3), jnp.float32)
        if self.emitters.area is None:
            return table
        return table.at[jnp.asarray(self._emissive_materials())].set(self.emitters.area.radiance)

    def _emissive_materials(self) -> list[int]:
        """Material id of each area-light group (groups are emissive materials, in order)."""
        return [] if self.emitters.area is None else list(self.emitters.area.group_material)

    def with_emission(self, material_id: int, radiance) -> "Scene":
        """The scene with material `material_id`'s emitted radiance replaced (jittable).

        The light-selection probabilities are rebuilt from the new powers
        (`stop_gradient`-ed), so gradients with respect to `radiance` flow only through
        the emitted radiance.
        """
        groups = self._emissive_materials()
        if material_id not in groups:
            raise SceneError(
                f"{self.source}: material {material_id} does not emit; only materials "
                f"{groups} are area lights."
            )
        g = groups.index(material_id)
        radiance = jnp.broadcast_to(jnp.asarray(radiance, jnp.float32), (3,))
        area = eqx.tree_at(
            lambda a: a.radiance,
            self.emitters.area,
            self.emitters.area.radiance.at[g].set(radiance),
        )
        emitters = dataclasses.replace(self.emitters, area=area).rebuild_selection()
        return dataclasses.replace(self, emitters=emitters)

    def with_frozen_sampling(self) -> "Scene":
        """The scene with its BSDF sampling fixed at the current parameters (`MaterialTable`).

        Changing a material of the returned scene then changes only the evaluated BSDF
        values, not the sampled directions or pdfs: with a fixed key, the render is a
        smooth function of the material parameters whose derivative is exactly the
        gradient `jax.grad` returns (visibility does not move). Central differences of
        it check gradients to float rounding. (Light selection is fixed already: its
        probabilities are arrays of the scene, rebuilt only by `with_emission`.)
        """
        return dataclasses.replace(self, materials=self.materials.frozen())

    def validate_for_rendering(self) -> "Scene":
        """Raise `SceneError` unless the scene can be rendered: it has a light and a camera.

        Call at render start (on the host). Returns the scene, for chaining.
        """
        if not self.emitters.has_lights:
            raise SceneError(
                f"{self.source}: the scene has no light: it has no emissive triangle, no "
                "point light and no sky of nonzero radiance, so every image would be black. "
                "Add emission to a material (OBJ: `Ke` in the MTL), a `PointLights` or a "
                "`ConstantSky` through `emitters=`."
            )
        if self.camera is None:
            raise SceneError(
                f"{self.source}: the scene has no camera; pass `camera=Camera.look_at(...)`."
            )
        return self

    # ----- ray queries ----------------------------------------------------------------

    def _ray_batch(self, origins, directions, times):
        """Flatten `(..., 3)` rays to `(n, 3)` and broadcast the times to `(n,)`."""
        origins = jnp.asarray(origins, jnp.float32)
        directions = jnp.asarray(directions, jnp.float32)
        batch = origins.shape[:-1]
        o = origins.reshape(-1, 3)
        d = jnp.broadcast_to(directions, origins.shape).reshape(-1, 3)
        if times is None:
            tau = jnp.zeros(o.shape[0], jnp.float32)
        else:
            tau = jnp.broadcast_to(jnp.asarray(times, jnp.float32), batch).reshape(-1)
        return batch, o, d, tau

    def _closest(self, o, d, tau):
        """Closest hit over the static BVH and every moving BVH: `(t, prim, u, v)`."""
        n = o.shape[0]
        t = jnp.full(n, jnp.inf, jnp.float32)
        prim = jnp.full(n, -1, jnp.int32)
        u = jnp.zeros(n, jnp.float32)
        v = jnp.zeros(n, jnp.float32)
        if self.bvh is not None:
            h = geometry.intersect(self.bvh, o, d)
            t, prim, u, v = h.t, h.prim.astype(jnp.int32), h.u, h.v
        for mm in self.moving:
            h = geometry.intersect(mm.bvh, o - tau[:, None] * mm.velocity[None, :], d)
            closer = (h.prim >= 0) & (h.t < t)
            t = jnp.where(closer, h.t, t)
            prim = jnp.where(closer, h.prim.astype(jnp.int32) + mm.first, prim)
            u = jnp.where(closer, h.u, u)
            v = jnp.where(closer, h.v, v)
        return t, prim, u, v

    def _triangle_velocity(self) -> Float[Array, "f 3"]:
        """`(F, 3)` velocity of every triangle (0 for static ones)."""
        parts = [jnp.zeros((self.num_triangles - sum(m.count for m in self.moving), 3))]
        parts += [jnp.broadcast_to(m.velocity, (m.count, 3)) for m in self.moving]
        return jnp.concatenate(parts)

    def intersect(
        self,
        origins: Float[Array, "*batch 3"],
        directions: Float[Array, "*batch 3"],
        times: Float[Array, "*batch"] | None = None,
    ) -> SurfaceInteraction:
        """The closest hit of each ray `o + t d`, `t > 0`, at time `tau` (jittable).

        The hit point is interpolated from the barycentrics,
        `p = (1 - b1 - b2) p0 + b1 p1 + b2 p2 + tau v` (`v` the velocity of a moving
        mesh), which is more accurate than `o + t d`.

        **Arguments:**

        - `origins`, `directions`: `(..., 3)` (directions unit length); any leading shape,
          including a single ray.
        - `times`: `(...)` ray times, or `None` (time 0).

        **Returns:**

        A `SurfaceInteraction` with the same leading shape.
        """
        batch, o, d, tau = self._ray_batch(origins, directions, times)
        t, prim, b1, b2 = self._closest(o, d, tau)
        hit = prim >= 0
        tri = jnp.maximum(prim, 0)
        face = self.faces[tri]
        b0 = 1.0 - b1 - b2
        p = (
            b0[:, None] * self.vertices[face[:, 0]]
            + b1[:, None] * self.vertices[face[:, 1]]
            + b2[:, None] * self.vertices[face[:, 2]]
        )
        corners = jnp.stack([self.vertices[face[:, k]] for k in range(3)], axis=1)
        if self.moving:
            shift = tau[:, None] * self._triangle_velocity()[tri]
            p = p + shift
            corners = corners + shift[:, None, :]
        offset_scale = jnp.max(jnp.abs(corners), axis=(1, 2))
        n_g = self.geometric_normals[tri]
        if self.vertex_normals is None:
            n_s = n_g
        else:
            n_s = safe_normalize(
                b0[:, None] * self.vertex_normals[face[:, 0]]
                + b1[:, None] * self.vertex_normals[face[:, 1]]
                + b2[:, None] * self.vertex_normals[face[:, 2]]
            )
            n_s = jnp.where((dot(n_s, n_g) < 0)[:, None], -n_s, n_s)
            n_s = jnp.where((dot(n_s, n_s) > 0)[:, None], n_s, n_g)
        wo = -d
        emission = jax.vmap(self.emitters.le)(jnp.where(hit, prim, -1), wo)
        z3 = jnp.zeros_like(o).at[:, 2].set(1.0)
        si = SurfaceInteraction(
            hit=hit,
            t=jnp.where(hit, t, jnp.inf),
            position=jnp.where(hit[:, None], p, o),
            geometric_normal=jnp.where(hit[:, None], n_g, z3),
            shading_normal=jnp.where(hit[:, None], n_s, z3),
            wo=wo,
            uv=jnp.stack([b1, b2], axis=-1),
            triangle_id=jnp.where(hit, prim, -1),
            material_id=jnp.where(hit, self.material_ids[tri], -1),
            emission=jnp.where(hit[:, None], emission, 0.0),
            time=tau,
            offset_scale=jnp.where(hit, offset_scale, 0.0),
        )
        # Materialized once: XLA's CPU backend would recompute the gathers and the
        # interpolation in every consumer of the hit (`mcrender._xla`).
        return materialize(jax.tree.map(lambda x: x.reshape(batch + x.shape[1:]), si), self.faces)

    def occluded(
        self,
        origins: Float[Array, "*batch 3"],
        directions: Float[Array, "*batch 3"],
        t_max: Float[Array, "*batch"],
        times: Float[Array, "*batch"] | None = None,
    ) -> Bool[Array, "*batch"]:
        """Whether anything lies on `o + t d` for `0 < t < t_max` (any hit; jittable).

        **Arguments:**

        - `origins`, `directions`: `(..., 3)`; `t_max`: `(...)` (may be `inf`).
        - `times`: `(...)` ray times, or `None`.

        **Returns:**

        A boolean array of the leading shape.
        """
        batch, o, d, tau = self._ray_batch(origins, directions, times)
        t_max = jnp.broadcast_to(jnp.asarray(t_max, jnp.float32), batch).reshape(-1)
        blocked = jnp.zeros(o.shape[0], bool)
        if self.bvh is not None:
            blocked = geometry.occluded(self.bvh, o, d, t_max)
        for mm in self.moving:
            moved = o - tau[:, None] * mm.velocity[None, :]
            blocked = blocked | geometry.occluded(mm.bvh, moved, d, t_max)
        return blocked.reshape(batch)

    @staticmethod
    def shadow_ray(
        si: SurfaceInteraction, light: LightSample
    ) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch 3"], Float[Array, "*batch"]]:
        """The shadow segment `(origin, direction, t_max)` from a hit to a light sample.

        pbrt's `SpawnRayTo`: both ends are offset off their surfaces (the hit with
        `si.spawn_ray`, the light point along its normal towards the hit), and the
        segment `o + t (target - o)`, `0 < t < 1 - 1e-4`, is the one to test. Offsetting
        only the origin would shift the ray parallel to itself and let it hit the light's
        own plane before the segment's end. For the sky the ray is `o + t w`, `t < inf`.
        The light is visible iff nothing lies on the segment (any hit, or a closest hit
        at `t >= t_max`).
        """
        origin = si.spawn_ray(light.direction)
        target = geometry.offset_ray_origin(light.point, light.normal, -light.direction)
        to_sky = jnp.isinf(light.distance)
        direction = jnp.where(to_sky[..., None], light.direction, target - origin)
        t_max = jnp.where(to_sky, jnp.inf, 1.0 - _SHADOW_EPSILON)
        return origin, direction, t_max

    def visible(self, si: SurfaceInteraction, light: LightSample) -> Bool[Array, "*batch"]:
        """Whether the light sample is unoccluded from the hit (`shadow_ray`, any hit)."""
        origin, direction, t_max = self.shadow_ray(si, light)
        return ~self.occluded(origin, direction, t_max, si.time)

    # ----- materials at a hit (one sample; vmap over a batch) -------------------------

    def shading_frame_normal(self, si: SurfaceInteraction) -> Vec3:
        """The `+z` axis of the BSDF's local frame at a hit (one sample).

        The shading normal, flipped to the side of `wo` (relative to the geometric
        normal) for two-sided materials.
        """
        flip = self.materials.is_two_sided(si.material_id) & (dot(si.wo, si.geometric_normal) < 0)
        return jnp.where(flip, -si.shading_normal, si.shading_normal)

    def bsdf_eval(self, si: SurfaceInteraction, wi: Vec3) -> RGB:
        """`f(wi, si.wo)` at the hit for a world direction `wi`, without the cosine."""
        n = self.shading_frame_normal(si)
        return self.materials.eval(si.material_id, to_local(wi, n), to_local(si.wo, n))

    def bsdf_pdf(self, si: SurfaceInteraction, wi: Vec3) -> Scalar:
        """The solid-angle density of `bsdf_sample` producing the world direction `wi`."""
        n = self.shading_frame_normal(si)
        return self.materials.pdf(si.material_id, to_local(wi, n), to_local(si.wo, n))

    def bsdf_sample(self, si: SurfaceInteraction, u: Float[Array, "3"]) -> tuple[Vec3, RGB, Scalar]:
        """Sample a world direction `wi` at the hit: `(wi, f |cos theta_i| / pdf, pdf)`.

        The cosine is taken against the shading normal (the local frame's `+z`).
        """
        n = self.shading_frame_normal(si)
        wi_local, weight, pdf = self.materials.sample(si.material_id, u, to_local(si.wo, n))
        return materialize((to_world(wi_local, n), weight, pdf), self.faces)

    def bsdf_is_delta(self, si: SurfaceInteraction) -> Bool[Array, ""]:
        """Whether the hit's BSDF is a Dirac delta."""
        return self.materials.is_delta(si.material_id)

    # ----- lights ---------------------------------------------------------------------

    def sample_li(self, u: Float[Array, "3"], ref_point: Vec3) -> LightSample:
        """`emitters.sample_li(u, ref_point)` (one sample; see `Emitters.sample_li`)."""
        return materialize(self.emitters.sample_li(u, ref_point), self.faces)

    def pdf_li(self, ref_point: Vec3, si: SurfaceInteraction) -> Scalar:
        """The light-sampling solid-angle density of reaching `si` from `ref_point`.

        For MIS of a BSDF-sampled ray from `ref_point` whose closest hit is `si`
        (an escaped ray has `si.triangle_id = -1`: the sky's density).
        """
        return self.emitters.pdf_li(ref_point, si.position, si.triangle_id)

    def sky_le(self, direction: Vec3) -> RGB:
        """Radiance arriving along a ray that escapes the scene (0 without a sky)."""
        return self.emitters.sky_le(direction)


# ----------------------------------------------------------------------------------
# Host-side validation and assembly
# ----------------------------------------------------------------------------------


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
                n = np.zeros_like(v)  # left for _build to report the bad faces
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
        for field in _REFLECTANCE_FIELDS:
            value = getattr(bsdf, field, None)
            if value is None or isinstance(value, jax.core.Tracer):
                continue
            value = np.asarray(value)
            if not (np.all(np.isfinite(value)) and np.all(value >= 0) and np.all(value <= 1)):
                raise SceneError(
                    f"{source}: material {k} ({names[k]!r}) has {field} {value.tolist()} "
                    "outside [0, 1]; a reflectance must lie in [0, 1] to conserve energy."
                )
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


def _build(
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
) -> Scene:
    """Validate on the host, drop degenerate triangles, order, and build BVHs + lights."""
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
            _MovingMesh(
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
        strategy=light_selection,
    )
    vertex_normals = None
    if normals is not None:
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        vertex_normals = jnp.asarray(
            np.where(length > 0, normals / np.where(length > 0, length, 1.0), 0.0), jnp.float32
        )
    materials = MaterialTable(bsdfs, names)
    return Scene(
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


# ----------------------------------------------------------------------------------
# Loading files
# ----------------------------------------------------------------------------------


def load(
    path: str | os.PathLike,
    *,
    camera: Camera | None = None,
    emitters: Sequence[PointLights | ConstantSky] = (),
    default_material: AbstractBSDF | None = None,
    shading_normals: str = "file",
    light_selection: str = "power",
) -> Scene:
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

    **Returns:**

    A validated `Scene`. Raises `SceneError` for a missing, unreadable or malformed
    file, an unsupported format, or invalid contents; warns when it drops degenerate
    triangles.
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
            f"supported formats are {', '.join(SUPPORTED_FORMATS)}."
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
    return _build(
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
        return None  # left for _build to report the bad faces
    return _smooth_normals(v, f)

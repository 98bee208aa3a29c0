"""The Scene pytree: triangles, materials, emitters, a camera and the BVH.

A `Scene` is an `equinox.Module` of flat arrays, validated on the host when it is
built (`Scene.from_arrays`, `Scene.from_meshes`, `load`; `mcrender.assembly` does the
checking), then passed to jitted estimators as an ordinary argument. Its queries are
the ones integrators need:

- `intersect(origins, directions, times)` -> `SurfaceInteraction` (closest hit) and
  `occluded(origins, directions, t_max, times)` (any hit), through the BVH;
- `bsdf_eval`, `bsdf_sample`, `bsdf_pdf`, `bsdf_is_delta` at a hit, in world space
  (the per-material dispatch is `mcrender.materials`);
- `sample_li`, `pdf_li`, `visible` for next-event estimation and MIS.

**Triangles.** Vertex positions `(V, 3)`, faces `(F, 3)`, per-triangle geometric
normals `n_g = normalize((p1 - p0) x (p2 - p0))` (the winding defines the front side,
which is the emitting side of area lights) and areas, optional per-vertex shading
normals interpolated with the barycentrics (flipped into the hemisphere of `n_g`),
and a material id per triangle (int32). Moving meshes: `mcrender.assembly`.

**Two-sided shading.** By default opaque BSDFs are two-sided: the local frame's normal
is the shading normal flipped to the side of `wo`. Dielectrics keep the true
orientation (the inside of a closed mesh is where its normals point away from). Every
constructor takes `two_sided` to make opaque materials one-sided (as Mitsuba's are
unless wrapped in `twosided`): the frame is then never flipped, and seen from behind
the BSDF has `wo` below its surface, so it reflects nothing (black).
"""

import dataclasses
import os
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender import geometry
from mcrender._typing import RGB, Array, Bool, Float, Int, Scalar, Vec3
from mcrender._xla import materialize
from mcrender.assembly import (
    Mesh,
    MovingMesh,
    SceneError,
    _assemble,
    _collect_emitters,
    _host_faces,
    _host_vertices,
    _rgb_tuple,
    assemble,
)
from mcrender.bsdf import IMPORTANCE, RADIANCE, AbstractBSDF, BSDFSample, Lambert
from mcrender.camera import Camera
from mcrender.emitters import ConstantSky, Emitters, LightSample, PointLights
from mcrender.frame import dot, safe_divide, safe_normalize, to_local, to_world
from mcrender.interaction import SurfaceInteraction
from mcrender.io import (
    MITSUBA_FORMATS,
    SUPPORTED_FORMATS,
    RenderSettings,
    read_mesh_file,
    read_mitsuba_xml,
)
from mcrender.materials import MaterialTable

__all__ = [
    "MITSUBA_FORMATS",
    "SUPPORTED_FORMATS",
    "MaterialTable",
    "RenderSettings",
    "Mesh",
    "Scene",
    "SceneError",
    "SurfaceInteraction",
    "load",
]

_SHADOW_EPSILON = 1e-4
"""Shadow segments stop at `1 - 1e-4` of their length (pbrt's `ShadowEpsilon`)."""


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
    moving: tuple[MovingMesh, ...]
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
        two_sided: bool | Sequence[bool | None] | None = None,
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
        - `two_sided`: per material `True` (scatters on both sides), `False` (only on
          the front, the side of `(p1 - p0) x (p2 - p0)`: black from behind) or `None`
          (the default: two-sided for opaque BSDFs, one-sided for dielectrics); or one
          bool for every opaque material. A dielectric cannot be two-sided.
        - `light_selection`: `"power"` or `"uniform"` (see `Emitters.build`).
        - `name`: the source named in error messages.

        **Returns:**

        A validated `Scene`. Degenerate (zero-area) triangles are dropped with a warning.
        """
        faces_np = _host_faces(faces, name)
        ids = np.asarray(material_ids)
        if ids.ndim == 0:
            ids = np.full(faces_np.shape[0], int(ids))
        return cls(
            **assemble(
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
                two_sided=two_sided,
            )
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

        Each mesh becomes one material (its BSDF with its emission and sidedness,
        `Mesh.two_sided`); meshes sharing the same BSDF object, emission and sidedness
        share a material id.

        **Arguments:**

        - `meshes`: the `Mesh`es.
        - `emitters`, `camera`, `light_selection`, `name`: as in `from_arrays`.

        **Returns:**

        A validated `Scene`.
        """
        if len(meshes) == 0:
            raise SceneError(f"{name}: the scene is empty (no meshes were given).")
        parts, bsdfs, names, emission, sides, keys = [], [], [], [], [], {}
        for m in meshes:
            where = f"{name} (mesh {m.name!r})"
            v = _host_vertices(m.vertices, where)
            f = _host_faces(m.faces, where)
            material = m.material if m.material is not None else Lambert(0.5)
            radiance = (0.0, 0.0, 0.0) if m.emission is None else _rgb_tuple(m.emission)
            key = (id(material), radiance, m.two_sided)
            if key not in keys:
                keys[key] = len(bsdfs)
                bsdfs.append(material)
                names.append(m.name)
                emission.append(radiance)
                sides.append(m.two_sided)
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
        return cls(
            **assemble(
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
                two_sided=sides,
            )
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
        the emitted radiance. `mcrender.parameters.set(scene, {"<material>.emission": ...})`
        is the general way to set parameters (it keeps a frozen scene's selection).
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

    def with_emitters(self, emitters: Sequence[PointLights | ConstantSky]) -> "Scene":
        """The scene with more lights: point lights added, a sky added (host, not jittable).

        For lighting a loaded scene after its camera is known (`mcrender render`'s
        `--headlight` and `--sky`). The light-selection distribution is rebuilt with the
        scene's strategy.

        **Arguments:**

        - `emitters`: `PointLights` (any number) and at most one `ConstantSky`; the
          scene must not have a sky already if one is given.

        **Returns:** the new `Scene`; `SceneError` for invalid lights or a second sky.
        """
        extra = list(emitters)
        if self.emitters.point is not None:
            extra.insert(0, self.emitters.point)
        if self.emitters.sky is not None:
            extra.insert(0, self.emitters.sky)
        point, sky = _collect_emitters(extra, self.source)
        emitters = Emitters.build(
            point=point,
            area=self.emitters.area,
            sky=sky,
            num_triangles=self.num_triangles,
            scene_radius=float(self.emitters.scene_radius),
            strategy=self.emitters.strategy,
        )
        return dataclasses.replace(self, emitters=emitters)

    def with_frozen_sampling(self) -> "Scene":
        """The scene with its BSDF sampling fixed at the current parameters (`MaterialTable`).

        Changing a material of the returned scene then changes only the evaluated BSDF
        values, not the sampled directions or pdfs: with a fixed key, the render is a
        smooth function of the material parameters whose derivative is exactly the
        gradient `jax.grad` returns (visibility does not move). Central differences of
        it check gradients to float rounding. (Light selection is fixed too: its
        probabilities are arrays of the scene, rebuilt by `with_emission`, and by
        `mcrender.parameters.set` only on a scene whose sampling is not frozen.)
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
        *,
        query: str = "any",
    ) -> Bool[Array, "*batch"]:
        """Whether anything lies on `o + t d` for `0 < t < t_max` (jittable).

        **Arguments:**

        - `origins`, `directions`: `(..., 3)`; `t_max`: `(...)` (may be `inf`).
        - `times`: `(...)` ray times, or `None`.
        - `query`: `"any"` (an any-hit traversal, which stops at the first hit found) or
          `"closest"` (the closest hit, blocked iff `t < t_max`): the same answer, since
          both use the same watertight test. The estimators' shadow rays take
          `"closest"`: XLA compiles a closest-hit traversal faster than an any-hit one
          (the path tracer on a 372-triangle box of spheres: 2-4 s less;
          `benchmarks/RESULTS.md`, round 6), at about the same run time.

        **Returns:**

        A boolean array of the leading shape.
        """
        if query == "closest":
            return self.intersect(origins, directions, times).t < t_max
        if query != "any":
            raise ValueError(f"`query` must be 'any' or 'closest', got {query!r}.")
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

    def shading_frame_normal(self, si: SurfaceInteraction, wo: Vec3 | None = None) -> Vec3:
        """The `+z` axis of the BSDF's local frame at a hit (one sample).

        The shading normal, flipped to the side of `wo` (default `si.wo`; relative to the
        geometric normal) for two-sided materials.
        """
        wo = si.wo if wo is None else wo
        flip = self.materials.is_two_sided(si.material_id) & (dot(wo, si.geometric_normal) < 0)
        return jnp.where(flip, -si.shading_normal, si.shading_normal)

    def bsdf_eval(
        self, si: SurfaceInteraction, wi: Vec3, wo: Vec3 | None = None, mode=RADIANCE
    ) -> RGB:
        """`f(wi, wo)` at the hit for world directions, without the cosine (`wo`: `si.wo`).

        In `mode` (`mcrender.bsdf`): for importance transport the adjoint BSDF. Without the
        shading-normal correction: connections use `scattering`.
        """
        wo = si.wo if wo is None else wo
        n = self.shading_frame_normal(si, wo)
        return self.materials.eval(si.material_id, to_local(wi, n), to_local(wo, n), mode)

    def bsdf_pdf(self, si: SurfaceInteraction, wi: Vec3, wo: Vec3 | None = None) -> Scalar:
        """The solid-angle density of `bsdf_sample` producing `wi` given `wo` (`si.wo`).

        The reverse density, of sampling `wo` given `wi` (bidirectional MIS), is
        `bsdf_pdf(si, wo, wi)`.
        """
        wo = si.wo if wo is None else wo
        n = self.shading_frame_normal(si, wo)
        return self.materials.pdf(si.material_id, to_local(wi, n), to_local(wo, n))

    def bsdf_sample(
        self, si: SurfaceInteraction, u: Float[Array, "3"], wo: Vec3 | None = None, mode=RADIANCE
    ) -> BSDFSample:
        """Sample a world direction `wi` at the hit given `wo` (default `si.wo`).

        A `BSDFSample` with `weight = f |cos theta_i| / pdf`, the cosine against the
        shading normal (the local frame's `+z`), `f` in `mode`; for importance transport
        on a smooth-shaded mesh the weight includes the shading-normal correction
        (`shading_correction`).
        """
        wo = si.wo if wo is None else wo
        n = self.shading_frame_normal(si, wo)
        sample = self.materials.sample(si.material_id, u, to_local(wo, n), mode)
        wi = to_world(sample.wi, n)
        weight = sample.weight
        if mode == IMPORTANCE and self.vertex_normals is not None:
            weight = weight * self.shading_correction(si, wi, wo)
        return materialize(sample._replace(wi=wi, weight=weight), self.faces)

    def scattering(
        self, si: SurfaceInteraction, wi: Vec3, wo: Vec3 | None = None, mode=RADIANCE
    ) -> RGB:
        """`f(wi, wo) |n_s . wi|`: what a path connected through the hit in direction `wi`
        is multiplied by (`wo`: `si.wo`), with the shading-normal correction for
        importance transport on smooth-shaded meshes (`shading_correction`)."""
        wo = si.wo if wo is None else wo
        f = self.bsdf_eval(si, wi, wo, mode) * jnp.abs(dot(si.shading_normal, wi))
        if mode == IMPORTANCE and self.vertex_normals is not None:
            f = f * self.shading_correction(si, wi, wo)
        return f

    @staticmethod
    def shading_correction(si: SurfaceInteraction, wi: Vec3, wo: Vec3) -> Scalar:
        """Veach's correction of the adjoint BSDF for shading normals (thesis, §5.3).

        A camera path through a smooth-shaded hit weights `f |n_s . ω_light|`, while the
        geometry converts solid angle to area with the *geometric* normal; the light path
        through the same vertex (arriving along `wo`, leaving along `wi`) matches it when
        its weight `f* |n_s . wi|` is multiplied by

            |wo . n_s| |wi . n_g| / (|wo . n_g| |wi . n_s|)

        (0 where the denominator vanishes). It is 1 for flat shading.
        """
        numerator = jnp.abs(dot(wo, si.shading_normal)) * jnp.abs(dot(wi, si.geometric_normal))
        denominator = jnp.abs(dot(wo, si.geometric_normal)) * jnp.abs(dot(wi, si.shading_normal))
        return safe_divide(numerator, denominator)

    def bsdf_is_delta(self, si: SurfaceInteraction) -> Bool[Array, ""]:
        """Whether the hit's BSDF is a Dirac delta."""
        return self.materials.is_delta(si.material_id)

    # ----- switching rays off ---------------------------------------------------------

    def masked_ray(
        self, active: Bool[Array, "*batch"], origin: Float[Array, "*batch 3"], direction
    ) -> tuple[Float[Array, "*batch 3"], Float[Array, "*batch 3"]]:
        """`(origin, direction)` where `active`, else a ray that cannot hit the scene.

        The one way to switch a ray off: a ray from one unit past the bounding box's
        largest corner in every coordinate, going away along `(1, 1, 1) / √3`, lies
        outside the box everywhere, so the traversal (closest or any hit) ends at the
        root, the cheapest query there is. Estimators mask the result as they would have.
        """
        corner = jnp.max(jax.lax.stop_gradient(self.vertices), axis=0) + 1.0
        away = jnp.full(3, 1.0 / jnp.sqrt(3.0), jnp.float32)
        on = jnp.asarray(active)[..., None]
        return jnp.where(on, origin, corner), jnp.where(on, direction, away)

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


_MESH_ONLY = ("default_material", "shading_normals")
_XML_ONLY = (
    "parameters",
    "resolution",
    "sphere_subdivisions",
    "disk_segments",
    "approximate_conductors",
)


def load(
    path: str | os.PathLike,
    *,
    camera: Camera | None = None,
    emitters: Sequence[PointLights | ConstantSky] = (),
    two_sided: bool | None = None,
    light_selection: str = "power",
    default_material: AbstractBSDF | None = None,
    shading_normals: str | None = None,
    parameters: dict | None = None,
    resolution: tuple[int, int] | None = None,
    sphere_subdivisions: int | None = None,
    disk_segments: int | None = None,
    approximate_conductors: bool | None = None,
    with_settings: bool = False,
) -> "Scene | tuple[Scene, RenderSettings]":
    """Load a scene file, by its suffix: a Mitsuba scene (`.xml`) or a triangle mesh.

    Mesh files (OBJ with MTL, PLY, STL, GLB) are read through trimesh
    (`mcrender.io.read_mesh_file`: what is read from each format); Mitsuba 3 scene
    files through `mcrender.io.read_mitsuba_xml` (the supported subset, and what each
    element becomes, is in `mcrender.io.mitsuba_xml`).

    **Arguments** (all formats):

    - `path`: the file.
    - `camera`: a `Camera` (mesh files carry none; for a Mitsuba file it replaces the
      file's sensor).
    - `emitters`: extra `PointLights` / `ConstantSky`.
    - `two_sided`: `None` (each format's default: mesh files two-sided opaque
      materials; Mitsuba files one-sided unless the BSDF is wrapped in `twosided`),
      `True` or `False` for every opaque material (dielectrics keep their orientation).
    - `light_selection`: `"power"` or `"uniform"`.
    - `with_settings`: also return the file's `RenderSettings` (spp, depth, resolution,
      pixel filter; all `None` for mesh files).

    **Mesh files only:** `default_material` (the BSDF of geometry without a material,
    default `Lambert(0.5)`), `shading_normals` (`"file"`, the default, `"flat"` or
    `"smooth"`).

    **Mitsuba files only:** `parameters` (values for `$name`, Mitsuba's `-D`),
    `resolution` (replaces the film's `(width, height)`), `sphere_subdivisions`
    (default 4), `disk_segments` (default 128), `approximate_conductors` (default
    False). Passing an option of the other format is a `ValueError`.

    **Returns:** a validated `Scene`, or `(scene, settings)` with `with_settings=True`;
    `SceneError` for a missing, unreadable or malformed file, an unsupported format or
    element, or invalid contents.
    """
    common = dict(
        camera=camera,
        emitters=emitters,
        two_sided=two_sided,
        light_selection=light_selection,
    )
    options = dict(
        default_material=default_material,
        shading_normals=shading_normals,
        parameters=parameters,
        resolution=resolution,
        sphere_subdivisions=sphere_subdivisions,
        disk_segments=disk_segments,
        approximate_conductors=approximate_conductors,
    )
    given = {name: value for name, value in options.items() if value is not None}
    suffix = os.path.splitext(os.fspath(path))[1].lower()
    if suffix in MITSUBA_FORMATS:
        _check_options(given, _MESH_ONLY, "Mitsuba scene files", path)
        fields, settings = read_mitsuba_xml(path, **common, **given)
    else:
        _check_options(given, _XML_ONLY, "mesh files", path)
        fields, settings = read_mesh_file(path, **common, **given), RenderSettings()
    scene = Scene(**fields)
    return (scene, settings) if with_settings else scene


def _check_options(given: dict, forbidden: Sequence[str], kind: str, path) -> None:
    """A `ValueError` for an option of the other format."""
    wrong = [name for name in forbidden if name in given]
    if wrong:
        other = "mesh files (OBJ, PLY, STL, GLB)" if wrong[0] in _MESH_ONLY else "Mitsuba files"
        raise ValueError(
            f"load({os.fspath(path)!r}): `{wrong[0]}` does not apply to {kind}; it is an "
            f"option for {other}."
        )

"""Emitters: point lights, area lights (emissive triangles) and a constant sky.

Radiometry, in linear RGB:

- A **point light** at `x_l` with intensity `I` (W/sr) gives, at a point `x`, the
  incident radiance of a delta in the direction `(x_l - x) / d`, carrying `I / d^2`
  (`d = |x_l - x|`). It is a delta light: only light sampling can reach it.
- An **area light** is an emissive triangle of the scene with constant radiance
  `L_e`, emitted **one-sided** on the side its geometric normal points to
  (`n = normalize((p1 - p0) x (p2 - p0))`, counterclockwise winding seen from the
  lit side); seen from behind it is black (but still opaque). Its power is
  `pi A L_e`.
- The **constant sky** sends radiance `L_sky` from every direction that escapes the
  scene. Its power (pbrt's convention) is `pi * pi r^2 L_sky`, `r` the radius of the
  scene's bounding sphere.

`Emitters` bundles them and samples one light for next-event estimation (pbrt's
`SampleLi`): a discrete choice over all lights, by power or uniformly
(`PiecewiseConstant1D`), then a point on it. Global light indices are points first
(`[0, P)`), then emissive triangles (`[P, P + E)`), then the sky (`P + E`).

Every sampling function is written for one sample (`jax.vmap` it) and takes
uniforms, never keys. Radiances and intensities are array fields, hence
differentiable; the light-selection distribution is built on the host from their
values at construction and is a constant of the estimator (gradients do not flow
through the choice, which keeps the gradient unbiased).

!!! warning
    After changing radiances with `eqx.tree_at`, the selection probabilities still
    follow the old powers. That is unbiased as long as no light that now emits had zero
    power before; `Emitters.rebuild_selection()` refreshes them. Set radiances with
    `mcrender.parameters.set`, which rebuilds them (except on a scene with frozen
    sampling, where keeping them keeps fixed-key renders smooth; `mcrender.parameters`).
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender import warp
from mcrender._typing import RGB, Array, Bool, Float, Int, Scalar, Vec3
from mcrender.frame import coordinate_system, dot, safe_divide, to_world

__all__ = [
    "AreaLights",
    "ConstantSky",
    "EmittedRay",
    "Emitters",
    "LightSample",
    "PointLights",
    "luminance",
]

_LUMINANCE_WEIGHTS = (0.2126, 0.7152, 0.0722)  # Rec. 709 / sRGB primaries, D65.


def luminance(rgb: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Relative luminance of linear Rec. 709 RGB: `Y = 0.2126 R + 0.7152 G + 0.0722 B`."""
    w = _LUMINANCE_WEIGHTS
    return w[0] * rgb[..., 0] + w[1] * rgb[..., 1] + w[2] * rgb[..., 2]


class LightSample(eqx.Module):
    """The result of `Emitters.sample_li` for one reference point.

    **Fields:**

    - `direction`: unit direction from the reference point towards the light point.
    - `distance`: distance to the light point (`inf` for the sky); a shadow ray tests
      `(0, distance)` shortened by an epsilon.
    - `radiance`: the incident radiance `L_e` arriving along `direction` (0 when the
      reference point is behind a one-sided area light); for a point light `I / d^2`.
    - `pdf`: the density of `direction` w.r.t. **solid angle**, including the light
      selection probability; for a point light (a delta) the discrete selection
      probability. 0 marks a failed sample (the estimator weight is then 0).
    - `pdf_area`: the density of the light point w.r.t. **area** on the light,
      `pmf / A`, for area lights; 0 for point lights and the sky.
    - `point`: the light point (for the sky: `ref_point + direction`, a placeholder).
    - `normal`: the light's geometric normal at `point` (`-direction` for point lights
      and the sky).
    - `light`: the global light index.
    - `is_delta`: whether the light is a delta (point lights), so that MIS against
      BSDF sampling does not apply.
    """

    direction: Vec3
    distance: Scalar
    radiance: RGB
    pdf: Scalar
    pdf_area: Scalar
    point: Vec3
    normal: Vec3
    light: Int[Array, ""]
    is_delta: Bool[Array, ""]


class PointLights(eqx.Module):
    """Isotropic point lights: positions `(P, 3)` and RGB intensities `(P, 3)` in W/sr."""

    positions: Float[Array, "p 3"]
    intensities: Float[Array, "p 3"]

    def __init__(self, positions, intensities):
        """**Arguments:**

        - `positions`: `(P, 3)`, or `(3,)` for one light.
        - `intensities`: `(P, 3)` RGB per light, `(3,)` one RGB for all, or a scalar (gray).
        """
        positions = jnp.atleast_2d(jnp.asarray(positions, jnp.float32))
        intensities = jnp.asarray(intensities, jnp.float32)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise ValueError(f"Point light positions must be (P, 3), got {positions.shape}.")
        if intensities.shape not in ((), (3,), positions.shape):
            raise ValueError(
                f"Point light intensities must be a scalar, (3,) or {positions.shape} (one RGB "
                f"per light), got {intensities.shape}."
            )
        self.positions = positions
        self.intensities = jnp.broadcast_to(
            intensities if intensities.ndim else jnp.full((3,), intensities), positions.shape
        )

    @property
    def count(self) -> int:
        """The number of point lights `P`."""
        return self.positions.shape[0]

    def power(self) -> Float[Array, "p 3"]:
        """Emitted power of each light, `Phi = 4 pi I` (W, per RGB channel)."""
        return 4.0 * jnp.pi * self.intensities


class AreaLights(eqx.Module):
    """The emissive triangles of a scene, grouped by emitter (one radiance per group).

    **Fields:**

    - `triangles`: `(E, 3, 3)` vertex positions of each emissive triangle.
    - `normals`: `(E, 3)` unit geometric normals (the emitting side).
    - `areas`: `(E,)` triangle areas.
    - `triangle_ids`: `(E,)` the triangle's index in the scene.
    - `group`: `(E,)` the emitter group (row of `radiance`) of each triangle.
    - `radiance`: `(K, 3)` the emitted radiance `L_e` of each group (differentiable).
    - `group_material`: the material id of each group (static). In a `Scene` the groups
      are the emissive materials, in material-id order.
    """

    triangles: Float[Array, "e 3 3"]
    normals: Float[Array, "e 3"]
    areas: Float[Array, " e"]
    triangle_ids: Int[Array, " e"]
    group: Int[Array, " e"]
    radiance: Float[Array, "k 3"]
    group_material: tuple[int, ...] = eqx.field(static=True, default=())

    @property
    def count(self) -> int:
        """The number of emissive triangles `E`."""
        return self.triangles.shape[0]

    def triangle_radiance(self) -> Float[Array, "e 3"]:
        """`L_e` of each emissive triangle, gathered from its group."""
        return self.radiance[self.group]

    def power(self) -> Float[Array, "e 3"]:
        """Emitted power of each triangle, `Phi = pi A L_e` (one-sided Lambertian emitter)."""
        return jnp.pi * self.areas[:, None] * self.triangle_radiance()

    def sample_position(self, j: Int[Array, ""], u: Float[Array, "2"]) -> tuple[Vec3, Vec3]:
        """A point uniform on emissive triangle `j`, area density `1 / A_j`.

        `p = b0 p0 + b1 p1 + (1 - b0 - b1) p2`, `(b0, b1) = square_to_uniform_triangle(u)`.

        **Returns:** `(point, normal)`.
        """
        b = warp.square_to_uniform_triangle(u)
        tri = self.triangles[j]
        point = b[0] * tri[0] + b[1] * tri[1] + (1.0 - b[0] - b[1]) * tri[2]
        return point, self.normals[j]


class ConstantSky(eqx.Module):
    """Constant radiance `L_sky` (RGB) from every direction that escapes the scene."""

    radiance: RGB

    def __init__(self, radiance):
        """**Arguments:** `radiance`: RGB, or a scalar for gray."""
        radiance = jnp.asarray(radiance, jnp.float32)
        self.radiance = jnp.broadcast_to(radiance, (3,)) if radiance.ndim == 0 else radiance


class Emitters(eqx.Module):
    """All the lights of a scene and the distribution that picks one for `sample_li`.

    Build with `Emitters.build`; a `Scene` does so. Absent kinds are `None`.

    **Fields:**

    - `point`, `area`, `sky`: the lights (`PointLights`, `AreaLights`, `ConstantSky`).
    - `triangle_to_light`: `(F,)` index into `area` of each scene triangle, `-1` for a
      non-emissive triangle.
    - `selection`: a `PiecewiseConstant1D` over the global light indices.
    - `scene_radius`: radius `R` of the scene's bounding sphere (for the sky's power and
      its emitted rays).
    - `scene_center`: the bounding sphere's center (where the sky's emitted rays aim).
    - `strategy`: `"power"` or `"uniform"` light selection (static).
    """

    point: PointLights | None
    area: AreaLights | None
    sky: ConstantSky | None
    triangle_to_light: Int[Array, " f"]
    selection: warp.PiecewiseConstant1D | None
    # An array, not a static field: scenes that differ only in size share compiled code.
    scene_radius: Float[Array, ""]
    scene_center: Float[Array, "3"]
    strategy: str = eqx.field(static=True)

    @classmethod
    def build(
        cls,
        *,
        point: PointLights | None,
        area: AreaLights | None,
        sky: ConstantSky | None,
        num_triangles: int,
        scene_radius: float,
        scene_center=(0.0, 0.0, 0.0),
        strategy: str = "power",
    ) -> "Emitters":
        """Assemble the lights and build the selection distribution on the host.

        Selection by power picks light `l` with probability proportional to the
        luminance of its power (`4 pi I`, `pi A L_e`, `pi^2 r^2 L_sky`); `"uniform"`
        gives each light `1 / N`.

        **Arguments:**

        - `point`, `area`, `sky`: the lights, each optional (`None`).
        - `num_triangles`: the scene's triangle count `F` (for `triangle_to_light`).
        - `scene_radius`, `scene_center`: the scene's bounding sphere.
        - `strategy`: `"power"` or `"uniform"`.

        **Returns:**

        An `Emitters`.
        """
        if strategy not in ("power", "uniform"):
            raise ValueError(
                f"The light selection `strategy` must be 'power' or 'uniform', got {strategy!r}."
            )
        point = point if point is not None and point.count > 0 else None
        area = area if area is not None and area.count > 0 else None
        triangle_to_light = np.full(num_triangles, -1, dtype=np.int32)
        if area is not None:
            triangle_to_light[np.asarray(area.triangle_ids)] = np.arange(area.count)
        emitters = cls(
            point=point,
            area=area,
            sky=sky,
            triangle_to_light=jnp.asarray(triangle_to_light),
            selection=None,
            scene_radius=jnp.asarray(scene_radius, jnp.float32),
            scene_center=jnp.asarray(scene_center, jnp.float32),
            strategy=strategy,
        )
        return emitters.rebuild_selection()

    # ----- bookkeeping -------------------------------------------------------------

    @property
    def num_point(self) -> int:
        """`P`, the number of point lights."""
        return 0 if self.point is None else self.point.count

    @property
    def num_area(self) -> int:
        """`E`, the number of emissive triangles."""
        return 0 if self.area is None else self.area.count

    @property
    def num_lights(self) -> int:
        """`N = P + E + (1 if there is a sky)`, the number of selectable lights."""
        return self.num_point + self.num_area + (self.sky is not None)

    def light_powers(self) -> Float[Array, "n 3"]:
        """The power of every light, in global light order (W per RGB channel)."""
        parts = []
        if self.point is not None:
            parts.append(self.point.power())
        if self.area is not None:
            parts.append(self.area.power())
        if self.sky is not None:
            parts.append((jnp.pi**2 * self.scene_radius**2 * self.sky.radiance)[None])
        return jnp.concatenate(parts) if parts else jnp.zeros((0, 3), jnp.float32)

    def total_power(self) -> RGB:
        """The total emitted power `sum_l Phi_l` (RGB), the sky's by pbrt's convention."""
        return jnp.sum(self.light_powers(), axis=0)

    @property
    def has_lights(self) -> bool:
        """Whether any light emits (host check; with traced values: whether any exists)."""
        if self.num_lights == 0:
            return False
        powers = self.light_powers()
        if isinstance(powers, jax.core.Tracer):
            return True
        return bool(np.any(np.asarray(powers) > 0))

    def rebuild_selection(self) -> "Emitters":
        """The same lights with the selection distribution rebuilt from the current powers.

        The weights are `stop_gradient`-ed: the choice is a constant of the estimator.
        Lights of zero power are never selected; if all have zero power the choice is
        uniform.
        """
        if self.num_lights == 0:
            return dataclasses.replace(self, selection=None)
        return dataclasses.replace(self, selection=_selection_distribution(self))

    def selection_pmf(self, light: Int[Array, ""]) -> Scalar:
        """The discrete probability that `sample_li` picks global light `light`."""
        return self.selection.pmf(light)

    # ----- emission ----------------------------------------------------------------

    def le(self, triangle_id: Int[Array, ""], wo: Vec3) -> RGB:
        """Emitted radiance `L_e(x, wo)` of scene triangle `triangle_id` towards `wo`.

        One-sided: `L_e` of the triangle's group if it is emissive and
        `wo . n_geom > 0`, else 0. `triangle_id = -1` (a miss) gives 0.
        """
        if self.area is None:
            return jnp.zeros(3, jnp.float32)
        light = self.triangle_to_light[jnp.maximum(triangle_id, 0)]
        j = jnp.maximum(light, 0)
        front = dot(self.area.normals[j], wo) > 0
        radiance = self.area.radiance[self.area.group[j]]
        return jnp.where((triangle_id >= 0) & (light >= 0) & front, radiance, 0.0)

    def sky_le(self, direction: Vec3) -> RGB:
        """Radiance `L_sky` arriving along an escaping ray (0 without a sky)."""
        del direction
        if self.sky is None:
            return jnp.zeros(3, jnp.float32)
        return self.sky.radiance

    # ----- next-event estimation ---------------------------------------------------

    def sample_li(self, u: Float[Array, "3"], ref_point: Vec3) -> LightSample:
        """Sample incident light at `ref_point`: pick a light, then a point on it.

        `u[0]` picks light `l` with probability `pmf(l)`, `u[1:3]` the point:

        - point light: `w = (x_l - x) / d`, radiance `I / d^2`, `pdf = pmf(l)` (delta);
        - area light (triangle `j`): `y` uniform on the triangle (area pdf `1 / A_j`),
          converted to solid angle `pdf = pmf(l) d^2 / (A_j |cos theta_y|)` with
          `cos theta_y = n_y . (-w)`; radiance `L_e` if `cos theta_y > 0` (front side)
          else 0; a sample in the light's plane (`cos theta_y = 0`) fails (pdf 0);
        - sky: `w = square_to_uniform_sphere(u[1:3])`, `pdf = pmf(l) / (4 pi)`.

        The estimator `f cos L / pdf` of the direct light is unbiased.

        **Arguments:**

        - `u`: three uniforms in [0, 1).
        - `ref_point`: the shading point `x`.

        **Returns:**

        A `LightSample`; without lights: radiance 0, pdf 0.
        """
        if self.num_lights == 0:
            return _failed_sample(ref_point)
        light, pmf, _ = self.selection.sample_discrete(u[0])
        light = light.astype(jnp.int32)
        candidates = []
        p, e = self.num_point, self.num_area
        if self.point is not None:
            candidates.append((light < p, self._sample_point(light, pmf, ref_point)))
        if self.area is not None:
            is_area = (light >= p) & (light < p + e)
            candidates.append((is_area, self._sample_area(light, pmf, u[1:3], ref_point)))
        if self.sky is not None:
            candidates.append((light == p + e, self._sample_sky(light, pmf, u[1:3], ref_point)))
        sample = candidates[-1][1]
        for chosen, candidate in reversed(candidates[:-1]):
            sample = jax.tree.map(lambda a, b, c=chosen: jnp.where(c, a, b), candidate, sample)
        return sample

    def _sample_point(self, light, pmf, ref_point) -> LightSample:
        """`sample_li` for the point light with global index `light`."""
        i = jnp.clip(light, 0, self.num_point - 1)
        to_light = self.point.positions[i] - ref_point
        d2 = dot(to_light, to_light)
        ok = d2 > 0
        safe_d2 = jnp.where(ok, d2, 1.0)
        distance = jnp.sqrt(safe_d2)
        direction = to_light / distance
        return LightSample(
            direction=direction,
            distance=distance,
            radiance=jnp.where(ok, self.point.intensities[i] / safe_d2, 0.0),
            pdf=jnp.where(ok, pmf, 0.0),
            pdf_area=jnp.zeros((), jnp.float32),
            point=self.point.positions[i],
            normal=-direction,
            light=light,
            is_delta=jnp.array(True),
        )

    def _sample_area(self, light, pmf, u2, ref_point) -> LightSample:
        """`sample_li` for the emissive triangle with global index `light`."""
        j = jnp.clip(light - self.num_point, 0, self.num_area - 1)
        point, normal = self.area.sample_position(j, u2)
        to_light = point - ref_point
        d2 = dot(to_light, to_light)
        safe_d2 = jnp.where(d2 > 0, d2, 1.0)
        distance = jnp.sqrt(safe_d2)
        direction = to_light / distance
        cos_light = -dot(normal, direction)
        ok = (d2 > 0) & (cos_light != 0)
        area = self.area.areas[j]
        pdf = pmf * safe_d2 / (area * jnp.where(ok, jnp.abs(cos_light), 1.0))
        radiance = self.area.radiance[self.area.group[j]]
        return LightSample(
            direction=direction,
            distance=distance,
            radiance=jnp.where(ok & (cos_light > 0), radiance, 0.0),
            pdf=jnp.where(ok, pdf, 0.0),
            pdf_area=pmf / area,
            point=point,
            normal=normal,
            light=light,
            is_delta=jnp.array(False),
        )

    def _sample_sky(self, light, pmf, u2, ref_point) -> LightSample:
        """`sample_li` for the constant sky (uniform directions on the sphere)."""
        direction = warp.square_to_uniform_sphere(u2)
        return LightSample(
            direction=direction,
            distance=jnp.array(jnp.inf, jnp.float32),
            radiance=self.sky.radiance,
            pdf=pmf * warp.square_to_uniform_sphere_pdf(direction),
            pdf_area=jnp.zeros((), jnp.float32),
            point=ref_point + direction,
            normal=-direction,
            light=light,
            is_delta=jnp.array(False),
        )

    def pdf_li(self, ref_point: Vec3, point: Vec3, triangle_id: Int[Array, ""]) -> Scalar:
        """The solid-angle density with which `sample_li(., ref_point)` reaches a direction.

        For a ray from `ref_point` that hits scene triangle `triangle_id` at `point`:
        `pmf(l) d^2 / (A |cos theta_y|)` if the triangle is emissive (light `l`), else 0.
        For a ray that escapes (`triangle_id = -1`): `pmf(sky) / (4 pi)` if there is a
        sky, else 0. This is the light-sampling pdf MIS needs for a BSDF-sampled
        direction; it equals the `pdf` that `sample_li` returns for the same point.

        **Arguments:**

        - `ref_point`: the shading point the ray left from.
        - `point`: the hit point (ignored for a miss).
        - `triangle_id`: the hit triangle, `-1` for a miss.

        **Returns:**

        The density in 1/sr (0 for points that light sampling cannot produce).
        """
        if self.num_lights == 0:
            return jnp.zeros((), jnp.float32)
        pdf = jnp.zeros((), jnp.float32)
        if self.area is not None:
            light = self.triangle_to_light[jnp.maximum(triangle_id, 0)]
            j = jnp.maximum(light, 0)
            to_light = point - ref_point
            d2 = dot(to_light, to_light)
            cos_light = jnp.abs(dot(self.area.normals[j], to_light)) / jnp.sqrt(
                jnp.where(d2 > 0, d2, 1.0)
            )
            ok = (triangle_id >= 0) & (light >= 0) & (d2 > 0) & (cos_light > 0)
            pmf = self.selection_pmf(self.num_point + j)
            area_pdf = pmf * d2 / (self.area.areas[j] * jnp.where(ok, cos_light, 1.0))
            pdf = jnp.where(ok, area_pdf, 0.0)
        if self.sky is not None:
            sky_pdf = self.selection_pmf(jnp.asarray(self.num_point + self.num_area)) / (
                4.0 * jnp.pi
            )
            pdf = jnp.where(triangle_id < 0, sky_pdf, pdf)
        return pdf

    # ----- emission from the lights (light paths) -----------------------------------

    def sample_le(self, u: Float[Array, "5"]) -> "EmittedRay":
        r"""Sample a ray leaving a light: pick a light, a point on it and a direction.

        `u[0]` picks light `l` with probability `pmf(l)` (`selection`), `u[1:3]` the
        point and `u[3:5]` the direction:

        - area light (triangle `j`): `y` uniform on the triangle, `pdf_pos = pmf / A_j`;
          `ω` cosine-distributed about the emitting normal, `pdf_dir = cos θ / π`;
          `radiance = L_e`;
        - point light: `y = x_l` (a positional delta: `pdf_pos = pmf`), `ω` uniform on
          the sphere, `pdf_dir = 1 / (4 π)`; `radiance` is the intensity `I`;
        - sky: `ω` uniform on the sphere (`pdf_dir = 1 / (4 π)`) and `y` uniform on the
          disk of radius `R` perpendicular to `ω` through `c - R ω` (`c`, `R` the
          bounding sphere), `pdf_pos = pmf / (π R²)`: every line of direction `ω`
          through the scene crosses that disk once; `radiance = L_sky`.

        The emitted power is estimated without bias by `radiance |cos θ| / (pdf_pos
        pdf_dir)` (`cos θ = 1` for point lights and the sky): `E = Σ_l Φ_l` with
        `Φ = π A L_e` per area light and `4 π I` per point light; for the sky, the flux
        through any disk of radius `R` about `c` from one side, `π L · π R²`, is what the
        rays crossing it carry.

        **Arguments:**

        - `u`: five uniforms in [0, 1).

        **Returns:**

        An `EmittedRay` (pdfs 0 without lights).
        """
        if self.num_lights == 0:
            raise ValueError(
                "The scene has no light to start a light path from: add emission to a "
                "material, a PointLights or a ConstantSky."
            )
        light, pmf, _ = self.selection.sample_discrete(u[0])
        light = light.astype(jnp.int32)
        p, e = self.num_point, self.num_area
        candidates = []
        if self.point is not None:
            candidates.append((light < p, self._emit_point(light, pmf, u[3:5])))
        if self.area is not None:
            is_area = (light >= p) & (light < p + e)
            candidates.append((is_area, self._emit_area(light, pmf, u[1:3], u[3:5])))
        if self.sky is not None:
            candidates.append((light == p + e, self._emit_sky(light, pmf, u[1:3], u[3:5])))
        ray = candidates[-1][1]
        for chosen, candidate in reversed(candidates[:-1]):
            ray = jax.tree.map(lambda a, b, c=chosen: jnp.where(c, a, b), candidate, ray)
        return ray

    def _emit_point(self, light, pmf, u_dir) -> "EmittedRay":
        i = jnp.clip(light, 0, self.num_point - 1)
        direction = warp.square_to_uniform_sphere(u_dir)
        return EmittedRay(
            origin=self.point.positions[i],
            direction=direction,
            radiance=self.point.intensities[i],
            pdf_pos=pmf,
            pdf_dir=warp.square_to_uniform_sphere_pdf(direction),
            normal=direction,
            light=light,
            pmf=pmf,
            is_point=jnp.array(True),
            is_sky=jnp.array(False),
        )

    def _emit_area(self, light, pmf, u_pos, u_dir) -> "EmittedRay":
        j = jnp.clip(light - self.num_point, 0, self.num_area - 1)
        point, normal = self.area.sample_position(j, u_pos)
        local = warp.square_to_cosine_hemisphere(u_dir)
        return EmittedRay(
            origin=point,
            direction=to_world(local, normal),
            radiance=self.area.radiance[self.area.group[j]],
            pdf_pos=pmf / self.area.areas[j],
            pdf_dir=warp.square_to_cosine_hemisphere_pdf(local),
            normal=normal,
            light=light,
            pmf=pmf,
            is_point=jnp.array(False),
            is_sky=jnp.array(False),
        )

    def _emit_sky(self, light, pmf, u_pos, u_dir) -> "EmittedRay":
        direction = warp.square_to_uniform_sphere(u_dir)
        disk = warp.square_to_uniform_disk_concentric(u_pos)
        s, t = coordinate_system(direction)
        r = self.scene_radius
        origin = self.scene_center + r * (disk[0] * s + disk[1] * t - direction)
        return EmittedRay(
            origin=origin,
            direction=direction,
            radiance=self.sky.radiance,
            pdf_pos=pmf / (jnp.pi * r * r),
            pdf_dir=warp.square_to_uniform_sphere_pdf(direction),
            normal=direction,
            light=light,
            pmf=pmf,
            is_point=jnp.array(False),
            is_sky=jnp.array(True),
        )

    def pdf_le(self, light: Int[Array, ""], normal: Vec3, direction: Vec3) -> tuple[Scalar, Scalar]:
        """`(pdf_pos, pdf_dir)` with which `sample_le` emits along `direction` from light `light`.

        For an area light, `pdf_pos = pmf / A` and `pdf_dir = max(0, n . ω) / π` (`normal`
        its emitting normal); for a point light `(pmf, 1 / (4 π))`; for the sky
        `(pmf / (π R²), 1 / (4 π))`. `light` is the global index (`LightSample.light`).
        """
        if self.num_lights == 0:
            zero = jnp.zeros((), jnp.float32)
            return zero, zero
        pmf = self.selection_pmf(light)
        p, e = self.num_point, self.num_area
        sphere = jnp.asarray(1.0 / (4.0 * jnp.pi), jnp.float32)
        pdf_pos, pdf_dir = pmf, sphere
        if self.area is not None:
            is_area = (light >= p) & (light < p + e)
            area = self.area.areas[jnp.clip(light - p, 0, e - 1)]
            cos = dot(normal, direction)
            pdf_pos = jnp.where(is_area, pmf / area, pdf_pos)
            pdf_dir = jnp.where(is_area, jnp.maximum(cos, 0.0) / jnp.pi, pdf_dir)
        if self.sky is not None:
            r = self.scene_radius
            pdf_pos = jnp.where(light == p + e, pmf / (jnp.pi * r * r), pdf_pos)
        return pdf_pos, pdf_dir


class EmittedRay(eqx.Module):
    """A ray leaving a light (`Emitters.sample_le`), with its densities.

    **Fields:**

    - `origin`, `direction`: the ray (unit direction).
    - `radiance`: `L_e(origin, direction)` (area lights, sky); the intensity `I` of a
      point light.
    - `pdf_pos`: the density of `origin`, light selection included: per unit area (area
      lights; the sky's disk), or the discrete `pmf` of a point light's delta position.
    - `pdf_dir`: the solid-angle density of `direction`.
    - `normal`: the emitting normal (area lights); `direction` for points and the sky.
    - `light`: the global light index; `pmf`: the probability of having picked it.
    - `is_point`, `is_sky`: the kind of light (a delta position; a light at infinity).
    """

    origin: Vec3
    direction: Vec3
    radiance: RGB
    pdf_pos: Scalar
    pdf_dir: Scalar
    normal: Vec3
    light: Int[Array, ""]
    pmf: Scalar
    is_point: Bool[Array, ""]
    is_sky: Bool[Array, ""]

    def throughput(self) -> RGB:
        """`radiance |cos θ| / (pdf_pos pdf_dir)`: the weight of the light path's first segment."""
        cos = jnp.where(self.is_point | self.is_sky, 1.0, jnp.abs(dot(self.normal, self.direction)))
        return self.radiance * safe_divide(cos, self.pdf_pos * self.pdf_dir)


@eqx.filter_jit
def _selection_distribution(emitters: Emitters) -> warp.PiecewiseConstant1D:
    """The light-selection distribution: weights `Y(Phi_l)` (or 1), `stop_gradient`-ed.

    Jitted so that building a scene compiles one small program instead of dispatching
    many eager operations.
    """
    if emitters.strategy == "uniform":
        weights = jnp.ones(emitters.num_lights, jnp.float32)
    else:
        weights = jnp.maximum(luminance(jax.lax.stop_gradient(emitters.light_powers())), 0.0)
    return warp.PiecewiseConstant1D(weights)


def _failed_sample(ref_point: Vec3) -> LightSample:
    """A light sample with zero radiance and zero pdf (a scene without lights)."""
    zero = jnp.zeros((), jnp.float32)
    z3 = jnp.zeros(3, jnp.float32)
    return LightSample(
        direction=jnp.array([0.0, 0.0, 1.0], jnp.float32),
        distance=zero,
        radiance=z3,
        pdf=zero,
        pdf_area=zero,
        point=ref_point,
        normal=z3,
        light=jnp.array(-1, jnp.int32),
        is_delta=jnp.array(False),
    )

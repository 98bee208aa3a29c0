r"""Light tracing: paths from the lights, connected to the camera and splatted on the film.

**The estimator.** A light path starts with an emitted ray (`Emitters.sample_le`: a
light point `y_0` with area density `p_A(y_0)`, selection included, and a direction
with solid-angle density `p_ω`) and is continued by sampling the *adjoint* BSDF at
each vertex (importance transport, `mcrender.bsdf`), with throughput

    β_1 = L_e(y_0) |cos θ_0| / (p_A(y_0) p_ω),    β_{k+1} = β_k f*(y_k) |cos θ_k| / p(ω_k),

`β_k` the flux-like weight of the segment arriving at `y_k`. At every vertex the path is
connected to a lens point `x_l` (`Camera.sample_wi`: solid-angle density `p_c` at `y_k`)
and the connection is splatted at its raster position `p`:

    C_k = β_k f*(y_k, ω_{k-1} → ω_c) |cos θ_c| V(y_k, x_l) W_e / p_c,

with `W_e / p_c = 1 / (A cos^3 θ_l d^2)` (`mcrender.camera`), which the film turns into
pixel values (`mcrender.film`: pixel `q` gets `num_pixels h_q(p) C_k`, one light path
per pixel slot and sample index). At the light point itself (`k = 0`) the connection is
`L_e(y_0 → x_l) |cos θ_0| V W_e / (p_A(y_0) p_c)`: emitters seen directly. A sky is seen
directly through the direction of its emitted ray: `ω_c = -ω`, `C_0 = L_sky W_e cos θ_l
V / (pmf p_ω)` (no lens connection exists for a light at infinity).

**Depth convention (the path tracer's).** `max_depth = D` is the largest number of
segments of the whole path, the camera connection included: vertex `y_k` is connected
iff `k + 1 ≤ D` (`D = 1`: emitters seen directly; `D = 2`: direct lighting), so the
light tracer and `PathTracer(max_depth=D)` estimate the same image, the truncated
series `Σ_{k=1}^{D} T^{k-1} L_e`. Russian roulette (`rr`) as in the path tracer, with
`"throughput"` relative to `β_1` (a light path's `β` carries the light's power).

**What it cannot sample.** A connection needs a non-delta vertex: light reflected or
refracted by a delta surface (mirror, smooth glass) *on its way to the camera* is never
found (a pinhole seeing a caustic only through a mirror, or the inside of a glass
sphere, is zero-measure for a light tracer), and a pinhole or a point light cannot be
hit by a path at all. Conversely, a caustic on a diffuse floor (light → glass → floor →
camera) is easy for it, and nearly impossible for a path tracer with a small light. The
estimator is **unbiased** for every other path of at most `D` segments.

Random numbers: `sampler.uniforms("emit", 5, 0)` for the emitted ray, and per vertex
`k` (`bounce = k`) `"lens"` (2), `"bsdf"` (3) and `"roulette"` (1).
"""

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp

from mcrender import geometry
from mcrender._typing import RGB, Array, Bool, Scalar, Vec3
from mcrender.bsdf import IMPORTANCE
from mcrender.frame import dot, safe_divide, to_local
from mcrender.integrators.base import AbstractIntegrator, Estimate, Splats
from mcrender.integrators.path import check_walk_settings
from mcrender.integrators.roulette import MAX_SURVIVAL, max_component, russian_roulette
from mcrender.integrators.wavefront import Walk, run_bounded, run_wavefront

__all__ = ["LightTracer"]

_SHADOW_EPSILON = 1e-4
"""Connections stop at `1 - 1e-4` of their length, short of the lens point."""


class _LightPath(NamedTuple):
    """The state of one light path before step `i` (the walk's carry).

    `origin`, `direction`: the next ray (for `i = 0` the emitted ray, whose origin `y_0`
    is the vertex of that step); `beta`: the throughput of that ray; `beta_1`: of the
    first segment (relative roulette); `active`: the path goes on; the emitted ray's
    light: `light_radiance`, `light_normal`, `pdf_pos`, `pdf_dir`, `pmf`, `is_point`,
    `is_sky`; `time`: the path's time (the camera's shutter).
    """

    origin: Vec3
    direction: Vec3
    beta: RGB
    beta_1: RGB
    active: Bool[Array, ""]
    light_radiance: RGB
    light_normal: Vec3
    pdf_pos: Scalar
    pdf_dir: Scalar
    pmf: Scalar
    is_point: Bool[Array, ""]
    is_sky: Bool[Array, ""]
    time: Scalar


class LightTracer(AbstractIntegrator):
    r"""Light tracing (module docstring): one light path per sample, splatted.

    **Fields** (static):

    - `max_depth`: the largest number of path segments `D`, the camera connection
      included (the path tracer's convention), or `None` (roulette required; the loop's
      `depth_bound` truncates). Default 8.
    - `rr`: Russian roulette, `None` (default), `"throughput"` (relative to the first
      segment's) or `"albedo"`; `rr_depth`: from which vertex on (default 3).
    - `depth_bound`: the loop length when `max_depth=None` (default 64).
    - `lanes`: light paths in flight in a concrete render's wavefront (default 8192).

    Each sample makes one splat per vertex (`num_splats = ` the loop length) and no
    camera-sample value.
    """

    max_depth: int | None = eqx.field(static=True, default=8)
    rr: str | None = eqx.field(static=True, default=None)
    rr_depth: int = eqx.field(static=True, default=3)
    depth_bound: int = eqx.field(static=True, default=64)
    lanes: int = eqx.field(static=True, default=8192)

    def __check_init__(self):
        check_walk_settings(self)

    @property
    def num_segments(self) -> int:
        """The loop length: `max_depth`, or `depth_bound` without a depth limit."""
        return self.depth_bound if self.max_depth is None else self.max_depth

    @property
    def num_splats(self) -> int:
        return self.num_segments

    @property
    def has_values(self) -> bool:
        return False

    def estimate(self, scene, sample) -> Estimate:
        """One light path's splats (bounded loop: differentiable)."""
        walk = self._walk(scene, lambda j: sample)
        _, splats = run_bounded(walk, jnp.int32(0))
        return Estimate(jnp.zeros(3, jnp.float32), splats)

    def sample_values(self, scene, camera_sample, num_samples: int) -> Estimate:
        """Every sample's splats, light paths regenerated in a wavefront (forward only)."""
        values, splats = run_wavefront(self._walk(scene, camera_sample), num_samples, self.lanes)
        return Estimate(values, splats)

    # ----- the walk -----------------------------------------------------------------

    def _walk(self, scene, camera_sample) -> Walk:
        """The light path of sample `j` as a `Walk` (`camera_sample(j)` gives its numbers)."""

        def start(j):
            sample = camera_sample(j)
            return emitted_path(scene, sample.sampler, sample.time)

        def step(j, i, path):
            sample = camera_sample(j)
            return self._step(scene, sample.sampler, sample.margin, i, path)

        return Walk(
            start=start,
            step=step,
            value=lambda path: jnp.zeros(3, jnp.float32),
            active=lambda path: path.active,
            idle=idle_path(scene),
            num_steps=self.num_segments,
            anchor=scene.faces,
        )

    def _step(self, scene, sampler, margin, i, path: _LightPath):
        """Vertex `y_i`: connect it to the camera (the splat), then sample the next ray."""
        at_light = i == 0
        # y_0 is the emitted ray's origin; y_i (i >= 1) the hit of the ray traced now.
        origin, direction = scene.masked_ray(path.active & ~at_light, path.origin, path.direction)
        si = scene.intersect(origin, direction, path.time)
        on_surface = path.active & ~at_light & si.hit
        splat = self._connect(scene, sampler, margin, i, path, si, at_light, on_surface)
        scattered = self._scatter(scene, sampler, i, path, si, on_surface)
        # The emitted ray goes on from y_0 unchanged (if a second segment is allowed).
        keep = at_light & path.active & (self.num_segments >= 2)
        return path._replace(
            origin=jnp.where(keep, path.origin, scattered.origin),
            direction=jnp.where(keep, path.direction, scattered.direction),
            beta=jnp.where(keep, path.beta, scattered.beta),
            active=keep | scattered.active,
        ), splat

    def _scatter(self, scene, sampler, k, path: _LightPath, si, on_surface) -> _LightPath:
        """The light path after vertex `y_k` (the hit `si`): the adjoint BSDF sampled for
        the next ray, extended iff a path through `y_{k+1}` can still reach the camera
        (`k + 2 <= num_segments`), roulette from `rr_depth` on. Photon tracing
        (`mcrender.integrators.photons`) continues its paths with this too.

        Random numbers `"bsdf"` (3) and `"roulette"` (1) at bounce `k`. Returns the path
        with its next ray (switched off if it ends), throughput (0 if it ends) and
        `active`.
        """
        bsdf = scene.bsdf_sample(si, sampler.uniforms("bsdf", 3, k), mode=IMPORTANCE)
        beta = path.beta * bsdf.weight
        extend = on_surface & (k + 2 <= self.num_segments)
        extend = extend & (bsdf.pdf > 0) & (max_component(beta) > 0)
        if self.rr is not None:
            q = self._survival(scene, si, beta, path.beta_1)
            u = sampler.uniforms("roulette", 1, k)[0]
            decide = k + 1 >= self.rr_depth  # the path through y_k has k + 1 segments
            extend, beta = russian_roulette(extend, beta, q, u, decide, scene.faces)
        origin, direction = scene.masked_ray(extend, si.spawn_ray(bsdf.wi), bsdf.wi)
        return path._replace(
            origin=origin, direction=direction, beta=jnp.where(extend, beta, 0.0), active=extend
        )

    def _connect(self, scene, sampler, margin, i, path, si, at_light, on_surface) -> Splats:
        r"""The splat `(p, C_i)` of vertex `y_i`'s connection to the camera (0 if none)."""
        camera = scene.camera
        u_lens = sampler.uniforms("lens", 2, i)
        # A point vertex: the light point y_0 (area or point light) or a surface hit.
        point = jnp.where(at_light, path.origin, si.position)
        cam = camera.sample_wi(point, u_lens, margin)
        w_cam = cam.direction
        cos_light = jnp.abs(dot(path.light_normal, w_cam))
        front = dot(path.light_normal, w_cam) > 0
        light_term = jnp.where(
            path.is_point,
            path.light_radiance,
            jnp.where(front, path.light_radiance * cos_light, 0.0),
        )
        light_term = light_term * safe_divide(1.0, path.pdf_pos)
        surface_term = path.beta * scene.scattering(si, w_cam, mode=IMPORTANCE)
        point_value = jnp.where(at_light, light_term, surface_term) * safe_divide(
            cam.importance, cam.pdf
        )
        scale = jnp.where(at_light, jnp.max(jnp.abs(point)), si.offset_scale)
        normal = jnp.where(
            at_light, jnp.where(path.is_point, w_cam, path.light_normal), si.geometric_normal
        )
        start = geometry.offset_ray_origin(point, normal, w_cam, scale)

        # A sky seen directly: the camera ray along -ω of the emitted direction ω.
        sky = at_light & path.is_sky
        view = -path.direction
        lens_point = cam.point
        raster_sky, in_front = camera.raster_of_ray(lens_point, view)
        cos_view = dot(view, camera.forward)
        sky_ok = in_front & camera.on_film(raster_sky, margin)
        sky_value = (
            path.light_radiance
            * (camera.we(view) * camera.lens_area() * cos_view)
            * safe_divide(1.0, path.pmf * path.pdf_dir)
        )
        sky_value = jnp.where(sky_ok, sky_value, 0.0)

        value = jnp.where(sky, sky_value, point_value)
        raster = jnp.where(sky, raster_sky, cam.raster)
        live = path.active & (at_light | on_surface)
        useful = live & (max_component(value) > 0)
        shadow_origin = jnp.where(sky, lens_point, start)
        shadow_direction = jnp.where(sky, view, cam.point - start)
        t_max = jnp.where(sky, jnp.inf, 1.0 - _SHADOW_EPSILON)
        shadow_origin, shadow_direction = scene.masked_ray(useful, shadow_origin, shadow_direction)
        blocked = scene.occluded(shadow_origin, shadow_direction, t_max, path.time, query="closest")
        visible = ~blocked
        return Splats(position=raster, value=jnp.where(useful & visible, value, 0.0))

    def _survival(self, scene, si, beta: RGB, beta_1: RGB) -> Scalar:
        """The roulette survival probability at `y_i` (module docstring)."""
        if self.rr == "throughput":
            value = max_component(beta) * safe_divide(1.0, max_component(beta_1))
        else:
            n = scene.shading_frame_normal(si)
            albedo = scene.materials.dispatch_sampling(
                si.material_id, lambda b: b.directional_albedo(to_local(si.wo, n))
            )
            value = max_component(albedo)
        return jnp.minimum(value, MAX_SURVIVAL)


def emitted_path(scene, sampler, time) -> _LightPath:
    """A light path about to trace its emitted ray (`Emitters.sample_le`, uniforms `"emit"`).

    The ray starts off the light's surface, as a spawned ray (else it may find its own
    triangle); `beta = beta_1` is the emitted ray's throughput `L_e |cos θ_0| / (p_A p_ω)`.
    Shared by light tracing and photon tracing.
    """
    ray = scene.emitters.sample_le(sampler.uniforms("emit", 5, 0))
    beta_1 = ray.throughput()
    scale = jnp.max(jnp.abs(ray.origin))
    origin = geometry.offset_ray_origin(ray.origin, ray.normal, ray.direction, scale)
    return _LightPath(
        origin=origin,
        direction=ray.direction,
        beta=beta_1,
        beta_1=beta_1,
        active=jnp.array(True),
        light_radiance=ray.radiance,
        light_normal=ray.normal,
        pdf_pos=ray.pdf_pos,
        pdf_dir=ray.pdf_dir,
        pmf=ray.pmf,
        is_point=ray.is_point,
        is_sky=ray.is_sky,
        time=jnp.asarray(time, jnp.float32),
    )


def idle_path(scene) -> _LightPath:
    """An ended light path whose ray is switched off (`Walk.idle`)."""
    zero, z3 = jnp.zeros((), jnp.float32), jnp.zeros(3, jnp.float32)
    origin, direction = scene.masked_ray(False, z3, z3)
    off = jnp.array(False)
    return _LightPath(
        origin=origin,
        direction=direction,
        beta=z3,
        beta_1=z3,
        active=off,
        light_radiance=z3,
        light_normal=z3,
        pdf_pos=zero,
        pdf_dir=zero,
        pmf=zero,
        is_point=off,
        is_sky=off,
        time=zero,
    )

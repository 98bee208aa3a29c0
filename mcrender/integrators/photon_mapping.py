r"""Photon mapping (Jensen): direct light by NEE, caustic and global maps, final gather.

**The radiance estimate.** Light reflected at a surface point `x` towards `ω_o` is

    L_r(x, ω_o) = ∫ f(x, ω_i, ω_o) L_i(x, ω_i) |n_s · ω_i| dω_i
                ≈ Σ_p f(x, ω_p, ω_o) (|n_s · ω_p| / |n_g · ω_p|) Φ_p K(|y_p - x|; r),

a density estimate (`mcrender.integrators.density`) over the photons `p` near `x`
(`mcrender.integrators.photons`: power `Φ_p`, incident direction `ω_p`): photons
measure flux per unit *geometric* area, hence the shading-normal factor (1 for flat
shading). Here `r = r_k`, the distance to the `k`-th nearest photon (`knn` on the map's
kd-tree), and the sum runs over the `k - 1` interior neighbours (`correction=
"interior"`, unbiased for a locally uniform photon density; `"none"` is the classic
estimate, high by `k / (k - 1)`). A photon counts only if its surface faces the same way
as `x`'s (oriented geometric normals within `acos(NORMAL_COSINE)`; the others are
neighbours of zero weight) and its depth fits the path's (below).

**The camera path** (`PhotonMapper.radiance`) is traced through delta surfaces
(mirror, glass: `trace_to_surface`), counting the emission it sees, to the first
non-delta point `x` (the *visible point*, after `c` segments, with the delta chain's
throughput `β`). There, as Jensen's two-pass method splits the light arriving at `x` by
the vertex it last left:

- **direct** (from a light): next-event estimation, one light sample (`sample_li`);
- **caustics** (`L S+ x`: through delta surfaces only): the *caustic map* at `x`;
- **indirect** (from another non-delta point `x'`): a *final gather*, `G` rays drawn
  from the BSDF at `x` (weight `f |cos| / p`), each traced through delta surfaces to
  its first non-delta hit `x'`, where the *global map* estimates `L_r(x', -ω)`; the
  emission and the sky a gather ray finds are not counted (NEE and the caustic map have
  them).

    L̂ = L_e-chain + β [ NEE(x) + L̂_caustic(x, ω_o) + (1/G) Σ_j w_j L̂_global(x'_j, -ω_j) ].

Every path is counted once: the three cases partition the paths by the vertex before
`x`. With `final_gather=False` the global map is looked up at `x` itself (its photons
include the direct and caustic light): `L̂ = L_e-chain + β L̂_global(x, ω_o)`, the
global map *seen directly*, fast and blotchy, the lecture's picture of density
estimation.

**Depth** (the path tracer's convention, `max_depth = D` segments in all): emission
after `c ≤ D` segments, NEE if `c + 1 ≤ D`, a caustic photon of depth `k` if
`c + k ≤ D`, a global photon through a gather ray of `g` segments if `c + g + k ≤ D`.
So the photon mapper and `PathTracer(max_depth=D)` estimate the same truncated series,
`Σ_{k=1}^{D} T^{k-1} L_e`.

**Bias and variance.** Photon mapping is **biased but consistent**. Given the maps, the
estimate blurs the incident flux density over the disc of radius `r_k`: its expected
value is the density averaged over the disc, `λ + (r²/8) Δλ + O(r⁴)` on a flat surface
(`Δ` the surface Laplacian; the `k`-NN radius is random, with the same order), plus a
boundary bias of order `r` within `r` of an edge or a corner (the disc runs off the
surface, photons of the other face are rejected by the normal test) and light leaking
through thin walls where photons of the other side pass the normal test. As the photon
count `N` grows with `k` fixed, `r_k² ∝ k / N` and the bias vanishes: `O(k/N)` in the
interior, `O(√(k/N))` at edges. The noise of one lookup has relative variance about
`1 / (k - 2)` whatever `N` (`density`), so `k` trades noise for blur; the final gather
averages `G` lookups at scattered points, which is why its image is smooth while the
global map seen directly is blotchy. `render`'s per-pixel variance is that of the camera
sampling *given* the maps: the maps' own noise is shared by every pixel and sample and
is not in it (nor is the bias). Progressive photon mapping
(`mcrender.integrators.sppm`) makes the error go to zero in one run.

**How the maps fit `render`.** `prepare(scene, key)` traces the maps before any camera
sample, in their own jitted programs (`trace_photons`: fixed photon budgets of `photons`
and `caustic_photons` light paths, their counts kept for normalization, fixed-capacity
arrays with a validity mask), builds their kd-trees on the host, and returns the
integrator with the maps as fields; `render(scene, prepared, ...)` then runs ordinary
camera samples that query them. The maps depend on the key and the settings only (not on
`chunk_spp`, the spp or the devices), and every camera sample is a function of its own
random numbers and the maps, so the image is bitwise the same for the same key
whatever the chunking. The photon streams are derived from the key
(`rng.stream(key, "photon map: ...")`), so passing the render's key to both is safe.
Photons are traced at time 0 (moving meshes: the maps do not blur with the shutter).

Random numbers of a camera sample: `"bsdf"` at bounce `b` for its delta chain's vertex
`b + 1`, `"light"` (3) for NEE at bounce `c - 1`, and for gather ray `j` a sampler of its
own (`gather_sampler`): `"gather"` (3) for its direction, `"bsdf"` for its delta chain.
"""

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from mcrender import rng
from mcrender._typing import RGB, Array, Bool, Int, Scalar, Vec3
from mcrender._xla import materialize, ordered_sum
from mcrender.bsdf import RADIANCE
from mcrender.frame import dot, safe_divide
from mcrender.geometry import knn
from mcrender.integrators.base import AbstractIntegrator, Sampler
from mcrender.integrators.density import CORRECTIONS, KERNELS, knn_estimate
from mcrender.integrators.path import RR_MODES
from mcrender.integrators.photons import PhotonMap, trace_photons
from mcrender.integrators.roulette import max_component
from mcrender.interaction import SurfaceInteraction

__all__ = [
    "NORMAL_COSINE",
    "PhotonMapper",
    "VisiblePoint",
    "direct_lighting",
    "gather_sampler",
    "photon_mask",
    "reflected_weights",
    "trace_to_surface",
]

NORMAL_COSINE = 0.9
"""A photon counts at `x` only if its oriented normal is within `acos(0.9) = 25.8°` of
`x`'s: photons of another face (a corner, the other side of a thin wall) are rejected."""


class VisiblePoint(NamedTuple):
    """Where a ray, followed through delta surfaces, meets a non-delta surface.

    - `si`: the hit (`found`) or the last hit.
    - `beta`: the delta chain's throughput (`Π weight`, 1 for a direct hit).
    - `segments`: segments traced up to `si`, the first one included.
    - `found`: a non-delta surface was reached within the segment limit.
    - `emitted`: emission (and sky) seen along the way, times the throughput (0 unless
      `count_emission`).
    """

    si: SurfaceInteraction
    beta: RGB
    segments: Int[Array, ""]
    found: Bool[Array, ""]
    emitted: RGB


class _Chain(NamedTuple):
    origin: Vec3
    direction: Vec3
    beta: RGB
    segments: Int[Array, ""]
    active: Bool[Array, ""]
    found: Bool[Array, ""]
    emitted: RGB
    si: SurfaceInteraction


def trace_to_surface(
    scene, sampler: Sampler, origin: Vec3, direction: Vec3, time: Scalar, max_segments, *,
    count_emission: bool, enabled=True,
) -> VisiblePoint:  # fmt: skip
    """Follow a ray through delta surfaces to its first non-delta hit (one sample).

    A `while` loop (never unrolled: its trip count is data) of at most `max_segments`
    segments; at each delta vertex `b + 1` the BSDF is sampled (radiance transport) with
    `sampler.uniforms("bsdf", 3, b)`.

    **Arguments:**

    - `scene`; `sampler`: the random numbers of the chain.
    - `origin`, `direction`, `time`: the first ray.
    - `max_segments`: the most segments (an int or a traced int32); `≤ 0` traces none.
    - `count_emission`: add `β L_e` of every hit (and `β L_sky` of an escape).
    - `enabled`: `False` switches the sample off (nothing traced).

    **Returns:** a `VisiblePoint`.
    """
    max_segments = jnp.asarray(max_segments, jnp.int32)
    z3 = jnp.zeros(3, jnp.float32)
    start = _Chain(
        origin=jnp.asarray(origin, jnp.float32),
        direction=jnp.asarray(direction, jnp.float32),
        beta=jnp.ones(3, jnp.float32),
        segments=jnp.zeros((), jnp.int32),
        active=jnp.asarray(enabled) & (max_segments > 0),
        found=jnp.array(False),
        emitted=z3,
        si=_no_hit(origin, direction, time),
    )

    def body(chain: _Chain) -> _Chain:
        o, d = scene.masked_ray(chain.active, chain.origin, chain.direction)
        si = scene.intersect(o, d, time)
        segments = chain.segments + chain.active.astype(jnp.int32)
        emitted = chain.emitted
        if count_emission:
            seen = jnp.where(si.hit, si.emission, scene.sky_le(d))
            emitted = emitted + jnp.where(chain.active, chain.beta * seen, 0.0)
        hit = chain.active & si.hit
        delta = scene.bsdf_is_delta(si)
        found = hit & ~delta
        bsdf = scene.bsdf_sample(si, sampler.uniforms("bsdf", 3, segments - 1), mode=RADIANCE)
        beta = chain.beta * bsdf.weight
        go = hit & delta & (segments < max_segments) & (bsdf.pdf > 0)
        go = go & (max_component(beta) > 0)
        new_si = jax.tree.map(lambda a, b: jnp.where(chain.active, a, b), si, chain.si)
        return _Chain(
            origin=si.spawn_ray(bsdf.wi),
            direction=bsdf.wi,
            beta=jnp.where(go, beta, chain.beta),
            segments=segments,
            active=go,
            found=chain.found | found,
            emitted=emitted,
            si=new_si,
        )

    chain = jax.lax.while_loop(lambda c: c.active, body, start)
    return VisiblePoint(chain.si, chain.beta, chain.segments, chain.found, chain.emitted)


def _no_hit(origin: Vec3, direction: Vec3, time: Scalar) -> SurfaceInteraction:
    """The record of a ray that has not hit anything yet (a loop's initial state)."""
    z3 = jnp.zeros(3, jnp.float32)
    z = jnp.zeros((), jnp.float32)
    minus_one = jnp.array(-1, jnp.int32)
    return SurfaceInteraction(
        hit=jnp.array(False),
        t=jnp.full((), jnp.inf, jnp.float32),
        position=jnp.asarray(origin, jnp.float32),
        geometric_normal=z3.at[2].set(1.0),
        shading_normal=z3.at[2].set(1.0),
        wo=-jnp.asarray(direction, jnp.float32),
        uv=jnp.zeros(2, jnp.float32),
        triangle_id=minus_one,
        material_id=minus_one,
        emission=z3,
        time=jnp.asarray(time, jnp.float32),
        offset_scale=z,
    )


def direct_lighting(scene, sampler: Sampler, si: SurfaceInteraction, bounce, enabled) -> RGB:
    """Next-event estimation at `si`: `f |cos θ| L_e V / p_l` for one light sample.

    The light sampled by `scene.sample_li` (`"light"`, 3 uniforms at `bounce`; density
    `p_l` in solid angle, selection included), unbiased for the light arriving at `si`
    directly (no MIS: in photon mapping emission hit by BSDF sampling is never counted
    at a non-delta vertex). 0 where not `enabled`.
    """
    light = scene.sample_li(sampler.uniforms("light", 3, bounce), si.position)
    wi = light.direction
    n = scene.shading_frame_normal(si)
    f = scene.bsdf_eval(si, wi)
    contribution = f * (jnp.abs(dot(n, wi)) * safe_divide(1.0, light.pdf)) * light.radiance
    useful = enabled & (light.pdf > 0) & (max_component(contribution) > 0)
    origin, direction, t_max = scene.shadow_ray(si, light)
    origin, direction = scene.masked_ray(useful, origin, direction)
    visible = ~scene.occluded(origin, direction, t_max, si.time, query="closest")
    return jnp.where(useful & visible, contribution, 0.0)


def gather_sampler(sampler: Sampler, ray: int | Int[Array, ""], num_rays: int) -> Sampler:
    """The random numbers of final-gather ray `ray` of a camera sample (its own stream).

    Counter words `(pixel, sample · num_rays + ray)` on the key's `"final gather"` stream:
    distinct for every sample and ray (up to `2^32 / num_rays` samples per pixel).
    """
    index = sampler.sample * jnp.uint32(num_rays) + jnp.asarray(ray, jnp.uint32)
    return Sampler(
        key=rng.stream(sampler.key, "final gather"),
        pixel=sampler.pixel,
        sample=index,
        anchor=sampler.anchor,
    )


def photon_mask(pmap: PhotonMap, index, si: SurfaceInteraction, wo: Vec3):
    """The neighbours `index` (`(m,)`, `-1` for none) that lie on the surface of `si`.

    A photon is on `x`'s surface (seen from `wo`) if it exists and its oriented normal
    is within `acos(NORMAL_COSINE)` of the hit's (module docstring). Returns that mask
    `(m,)` and the photons' gathered `direction`, `power` `(m, 3)` and `depth` `(m,)`.
    """
    row = jnp.maximum(index, 0)
    direction, power, normal, depth = materialize(
        (pmap.direction[row], pmap.power[row], pmap.normal[row], pmap.depth[row]), row
    )
    n_g = si.geometric_normal
    n_q = jnp.where(dot(n_g, wo) < 0, -n_g, n_g)
    facing = dot(normal, jnp.broadcast_to(n_q, normal.shape)) >= NORMAL_COSINE
    return (index >= 0) & facing, direction, power, depth


def reflected_weights(scene, si: SurfaceInteraction, wo: Vec3, direction, power, ok) -> Array:
    """`(3, m)` the marks `f(x, ω_p, ω_o) (|n_s·ω_p| / |n_g·ω_p|) Φ_p`, 0 where not `ok`."""

    def mark(wi, phi):
        f = scene.bsdf_eval(si, wi, wo)
        shading = safe_divide(
            jnp.abs(dot(si.shading_normal, wi)), jnp.abs(dot(si.geometric_normal, wi))
        )
        return f * phi * shading

    weights = jax.vmap(mark)(direction, power)  # (m, 3)
    return jnp.where(ok[:, None], weights, 0.0).T


class PhotonMapper(AbstractIntegrator):
    r"""Photon mapping with final gather (module docstring): prepare, then render.

        mapper = PhotonMapper(photons=200_000, k=50, gather_rays=16).prepare(scene, key)
        image = mcrender.render(scene, mapper, spp=16, key=key).image

    **Fields** (static settings; the maps are filled in by `prepare`):

    - `photons`: light paths `N` traced for the global map (default 100,000; each stores
      a photon at every non-delta vertex).
    - `caustic_photons`: light paths traced for the caustic map (default 100,000; only
      their `L S+ D` vertices are kept; 0: no caustic map). Not traced without a delta
      material, nor with `final_gather=False`.
    - `k`: neighbours of a global-map lookup (default 50); `caustic_k`: of a caustic
      lookup (default: `k`). At least 2 (3 for `correction="none"` to be meaningful), at
      most the photons stored (checked by `prepare`).
    - `gather_rays`: final-gather rays `G` per camera sample (default 16).
    - `final_gather`: `True` (default) for NEE + caustic map + final gather; `False` to
      look the global map up at the visible point itself.
    - `kernel`: `"uniform"` (default), `"cone"` or `"epanechnikov"` (`density.KERNELS`);
      `correction`: `"interior"` (default), `"rescale"` or `"none"` (`knn_estimate`).
    - `max_depth`: segments of the whole path, camera end included (default 8; at least
      2), or `None` (roulette required; `depth_bound` truncates the photon paths).
    - `rr`, `rr_depth`, `depth_bound`: Russian roulette of the photon paths, as
      `LightTracer`'s (`rr="albedo"` is Jensen's roulette by reflectance).
    - `capacity`: rows of each photon map's arrays (default: the next power of two above
      the stored count); a fixed value gives every map the same shapes, so maps from
      other keys reuse the compiled camera pass. (The settings are static fields: a
      mapper with another `photons` compiles its own, unless its maps are placed in
      this one with `dataclasses.replace(mapper, global_map=...)`.)
    - `global_map`, `caustic_map`: the `PhotonMap`s (`None` until `prepare`).

    The aux dict holds `depth` (the camera path's segments to the visible point `c`),
    `found` (a visible point was reached) and `radius` (`r_k` of the lookup at the
    visible point: the global map's without final gather, the caustic map's with it, 0
    without a caustic map).
    """

    photons: int = eqx.field(static=True, default=100_000)
    caustic_photons: int = eqx.field(static=True, default=100_000)
    k: int = eqx.field(static=True, default=50)
    caustic_k: int | None = eqx.field(static=True, default=None)
    gather_rays: int = eqx.field(static=True, default=16)
    final_gather: bool = eqx.field(static=True, default=True)
    kernel: str = eqx.field(static=True, default="uniform")
    correction: str = eqx.field(static=True, default="interior")
    max_depth: int | None = eqx.field(static=True, default=8)
    rr: str | None = eqx.field(static=True, default=None)
    rr_depth: int = eqx.field(static=True, default=3)
    depth_bound: int = eqx.field(static=True, default=64)
    capacity: int | None = eqx.field(static=True, default=None)
    global_map: PhotonMap | None = None
    caustic_map: PhotonMap | None = None

    def __check_init__(self):
        for name in ("photons", "k", "gather_rays", "rr_depth", "depth_bound"):
            _check_int(name, getattr(self, name), 1)
        _check_int("caustic_photons", self.caustic_photons, 0)
        for name in ("caustic_k", "capacity"):
            if getattr(self, name) is not None:
                _check_int(name, getattr(self, name), 1)
        least = 1 if self.correction == "none" else 2
        for name in ("k", "caustic_k"):
            value = getattr(self, name)
            if value is not None and value < least:
                raise ValueError(
                    f"`{name}` = {value} is too small for correction={self.correction!r}: the "
                    f"interior estimate needs k >= 2 (E[1/r_1^2] is infinite)."
                )
        if self.kernel not in KERNELS:
            raise ValueError(f"`kernel` must be one of {KERNELS}, got {self.kernel!r}.")
        if self.correction not in CORRECTIONS:
            raise ValueError(f"`correction` must be one of {CORRECTIONS}, got {self.correction!r}.")
        if self.correction == "rescale" and self.kernel != "uniform":
            raise ValueError('`correction="rescale"` needs kernel="uniform"; use "interior".')
        if self.rr not in RR_MODES:
            raise ValueError(
                f"`rr` (Russian roulette) must be None, 'throughput' or 'albedo', got {self.rr!r}."
            )
        if not isinstance(self.final_gather, bool):
            raise ValueError(f"`final_gather` must be a bool, got {self.final_gather!r}.")
        _check_depth(self.max_depth, self.rr)

    @property
    def num_segments(self) -> int:
        """The largest number of segments: `max_depth`, or `depth_bound` without a limit."""
        return self.depth_bound if self.max_depth is None else self.max_depth

    def _lookup(self, scene, pmap: PhotonMap, k: int, si, wo, max_photon_depth):
        """`(L̂_r(x, ω_o), r_k)` from the `k` nearest photons of `pmap` (module docstring)."""
        neighbours = knn(pmap.tree, si.position, k)
        on_surface, direction, power, depth = photon_mask(pmap, neighbours.index, si, wo)
        ok = on_surface & (depth <= max_photon_depth)
        weights = reflected_weights(scene, si, wo, direction, power, ok)
        d2 = jnp.broadcast_to(neighbours.distance2, weights.shape)
        value = knn_estimate(weights, d2, kernel=self.kernel, correction=self.correction)
        return value, neighbours.radius

    @property
    def lookup_k(self) -> int:
        """Neighbours of a caustic-map lookup: `caustic_k`, or `k`."""
        return self.k if self.caustic_k is None else self.caustic_k

    # ----- the photon pass ------------------------------------------------------------

    def prepare(self, scene, key, *, memory_limit: int | None = None) -> "PhotonMapper":
        """Trace the photon maps for `scene` and return the integrator holding them.

        **Arguments:**

        - `scene`: the `Scene` to be rendered (the maps belong to it).
        - `key`: a `jax.random` key; the photon streams are derived from it, so the
          render's own key may be passed.
        - `memory_limit`: bytes the maps may take (default: half the available memory).

        **Returns:**

        A `PhotonMapper` with `global_map` (and `caustic_map`) set. `ValueError` if no
        photon can land (no non-delta surface), if none was stored, if `k` (or
        `caustic_k`) exceeds the photons stored, or if the budget does not fit in memory.
        """
        trace = dict(
            max_depth=self.max_depth,
            rr=self.rr,
            rr_depth=self.rr_depth,
            depth_bound=self.depth_bound,
            capacity=self.capacity,
            memory_limit=memory_limit,
        )
        global_map = trace_photons(
            scene, rng.stream(key, "photon map: global"), self.photons, kind="global", **trace
        )
        _check_lookup("k", self.k, global_map, "global", "photons", self.photons)
        caustic_map = None
        has_delta = any(type(b).is_delta for b in scene.materials.bsdfs)
        if self.final_gather and self.caustic_photons > 0 and has_delta:
            caustic_map = trace_photons(
                scene,
                rng.stream(key, "photon map: caustic"),
                self.caustic_photons,
                kind="caustic",
                **trace,
            )
            if caustic_map.num_stored == 0:
                caustic_map = None  # no light path reaches a delta surface: no caustics
            else:
                _check_lookup(
                    "caustic_k", self.lookup_k, caustic_map, "caustic", "caustic_photons",
                    self.caustic_photons,
                )  # fmt: skip
        return dataclasses.replace(self, global_map=global_map, caustic_map=caustic_map)

    # ----- the camera pass ------------------------------------------------------------

    def radiance(
        self, scene, origin: Vec3, direction: Vec3, time: Scalar, sampler: Sampler
    ) -> tuple[RGB, dict]:
        """One sample `L̂` of the radiance arriving along the camera ray (module docstring).

        **Returns:** `(rgb, {"depth": int32, "found": bool, "radius": float32})`.
        """
        if self.global_map is None:
            raise ValueError(
                "This PhotonMapper has no photon maps: call `mapper = mapper.prepare(scene, "
                "key)` first, and render with the integrator it returns."
            )
        D = self.num_segments
        vp = trace_to_surface(scene, sampler, origin, direction, time, D, count_emission=True)
        si, c = vp.si, vp.segments
        wo = si.wo
        if not self.final_gather:
            value, radius = self._lookup(scene, self.global_map, self.k, si, wo, D - c)
            reflected = jnp.where(vp.found, value, 0.0)
        else:
            nee = direct_lighting(scene, sampler, si, c - 1, vp.found & (c + 1 <= D))
            radius = jnp.zeros((), jnp.float32)
            caustic = jnp.zeros(3, jnp.float32)
            if self.caustic_map is not None:
                caustic, radius = self._lookup(
                    scene, self.caustic_map, self.lookup_k, si, wo, D - c
                )
            indirect = self._final_gather(scene, sampler, si, c, vp.found)
            reflected = nee + jnp.where(vp.found, caustic, 0.0) + indirect
        value = vp.emitted + vp.beta * reflected
        return value, {"depth": c, "found": vp.found, "radius": radius}

    def _final_gather(self, scene, sampler, si, c, found) -> RGB:
        """`(1/G) Σ_j w_j L̂_global(x'_j, -ω_j)` over `G` BSDF-sampled gather rays."""
        D = self.num_segments
        G = self.gather_rays

        def gather(j):
            own = gather_sampler(sampler, j, G)
            bsdf = scene.bsdf_sample(si, own.uniforms("gather", 3, 0), mode=RADIANCE)
            ok = found & (c + 2 <= D) & (bsdf.pdf > 0) & (max_component(bsdf.weight) > 0)
            hit = trace_to_surface(
                scene, own, si.spawn_ray(bsdf.wi), bsdf.wi, si.time, D - c - 1,
                count_emission=False, enabled=ok,
            )  # fmt: skip
            far = hit.si
            value, _ = self._lookup(
                scene, self.global_map, self.k, far, far.wo, D - c - hit.segments
            )
            return jnp.where(ok & hit.found, bsdf.weight * hit.beta * value, 0.0)

        values = jax.vmap(gather)(jnp.arange(G, dtype=jnp.int32))
        return ordered_sum(values, axis=0) / G


def _check_int(name: str, value, least: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < least:
        raise ValueError(f"`{name}` must be an int >= {least}, got {value!r}.")


def _check_depth(max_depth, rr) -> None:
    """`max_depth` is an int >= 2, or None with roulette."""
    if max_depth is None:
        if rr is None:
            raise ValueError(
                "`max_depth=None` (no depth limit) needs Russian roulette to end photon "
                "paths without bias: pass `rr='throughput'` or `rr='albedo'`."
            )
        return
    if not isinstance(max_depth, int) or isinstance(max_depth, bool) or max_depth < 2:
        raise ValueError(
            f"`max_depth` (the largest number of path segments) must be an int >= 2 for "
            f"photon mapping (1 would show the emitters only) or None, got {max_depth!r}."
        )


def _check_lookup(name, k, pmap: PhotonMap, which, budget, paths) -> None:
    """`k` at most the photons stored in the map (a clear error, never a NaN image)."""
    stored = pmap.num_stored
    if stored == 0:
        raise ValueError(
            f"No photon was stored in the {which} map from {paths:,} light paths: no light "
            "reaches a non-delta surface (check the lights' orientation)."
        )
    if k > stored:
        raise ValueError(
            f"`{name}` = {k} exceeds the {stored:,} photons stored in the {which} map (from "
            f"{paths:,} light paths): raise `{budget}` or lower `{name}`."
        )

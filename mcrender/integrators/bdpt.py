r"""Bidirectional path tracing: every connection of a camera and a light subpath, weighted by MIS.

**Subpaths.** A camera subpath `z_0 z_1 … z_D` starts at the lens (`z_0`; `z_1` is the
camera ray's hit) and continues by sampling the BSDFs (radiance transport); a light
subpath `y_0 y_1 … y_{D-1}` starts on a light (`Emitters.sample_le`) and continues by
sampling the adjoint BSDFs (importance transport). Each vertex keeps its throughput
`β` (`β(z_0) = 1`; `β(y_0) = L_e / p_A(y_0)`, the light's selection included), the area
density `p→` with which its own subpath generated it, the area density `p←` with which
the *other* direction would have (the reverse BSDF pdf of its successor, converted with
`dω = |cos θ| dA / d²`), and whether it was sampled from a delta lobe.

**Strategies.** A path of `k` segments `x_0 … x_k` (light to camera) is made by `k + 2`
strategies `(s, t)`, `s + t = k + 1`: `s` vertices from the light subpath and `t` from the
camera subpath, joined by one connection:

- `s = 0`: the camera subpath hits an emitter: `β(z_{t-1}) L_e(z_{t-1} → z_{t-2})`;
- `s = 1`: a fresh light sample at `z_{t-1}` (next-event estimation, `Scene.sample_li`):
  `β(z_{t-1}) f(z_{t-1}) |cos| L_e V / p_ω`;
- `t = 1`: `y_{s-1}` connected to a lens point (`Camera.sample_wi`) and splatted:
  `β(y_{s-1}) f*(y_{s-1}) |cos| V W_e / p_c` (`s = 1`: the light point itself, as light
  tracing does);
- `s, t ≥ 2`: `β(y_{s-1}) f*(y_{s-1}) G(y_{s-1}, z_{t-1}) V f(z_{t-1}) β(z_{t-1})` with
  `G = |cos θ_y| |cos θ_z| / d²` (shading cosines, `Scene.scattering`).

The strategy `t = 0` (a light subpath hitting the lens) is not used: a pinhole cannot be
hit, and a thin lens only by chance.

**Multiple importance sampling.** Strategy `(s, t)` has the density `p_s(x̄)` of making
`x̄` (the product of the `p→` of its vertices along both subpaths), and the weight

    w_{s,t}(x̄) = p_s^β / Σ_i p_i^β

(`β = 1` balance, `β = 2` power heuristic: Veach's thesis, §10.2) sums to 1 over the
strategies that can make `x̄`. It is computed by Veach's ratio recursion: walking from the
connection towards the camera, `p_{i}/p_s` is the running product of `p←(x_j) / p→(x_j)`
over the vertices passed, with the `p←` of the two connection vertices and their
neighbours replaced by the densities that the connection itself implies (pbrt-v3's
`MISWeight`, written afresh). A strategy whose path would need a delta vertex at one end
of its connection (a specular vertex, a point light's position, which only the light can
sample) contributes no term. A ratio whose `p→` is 0 counts as 1 (`remap0`).

**Depth convention (the path tracer's).** `max_depth = D` is the largest number of path
segments: strategies with `s + t − 1 ≤ D`, so the depth-limited BDPT estimates the same
image as `PathTracer(max_depth=D)`, the truncated series `Σ_{k=1}^{D} T^{k-1} L_e`.
Russian roulette (`rr`) may end subpaths early (unbiased; the MIS weights ignore it).

**What it does not take.** A constant sky (`ConstantSky`) is refused: its paths would
need the infinite-light densities of every strategy (use `PathTracer`). `max_depth=None`
is refused too: the strategies grow as `D²`.

**Vectorization.** Both subpaths are `lax.scan`s of fixed length; the `(s, t)` strategies
are one `lax.fori_loop` over a table of pairs (not unrolled: the compiled program does
not grow with `D²`), each iteration one connection and one shadow ray for every sample,
and the MIS sums are loops over the subpath vertices in a fixed order. A concrete render
maps over groups of `lanes` samples (`lax.map`), which bounds the memory of the vertex
arrays (about `80 (2D + 1)` bytes per sample) and keeps every group the same program, so
the image is bitwise independent of the chunking.

Random numbers: camera subpath `"bsdf"`/`"roulette"` at bounce `i`; light subpath
`"emit"` (5), `"light_bsdf"`, `"light_roulette"` at bounce `i`; connections `"nee"`
(3, bounce `t`) and `"lens"` (2, bounce `s`).
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender import geometry
from mcrender._typing import RGB, Array, Bool, Float, Int, Scalar, Vec3
from mcrender._xla import jit, varying
from mcrender.bsdf import IMPORTANCE, RADIANCE
from mcrender.frame import dot, safe_divide
from mcrender.integrators.base import AbstractIntegrator, Estimate, Splats
from mcrender.integrators.roulette import MAX_SURVIVAL, max_component, russian_roulette
from mcrender.interaction import SurfaceInteraction

__all__ = ["HEURISTICS", "BidirectionalPathTracer", "StrategyImages", "strategy_images"]

HEURISTICS = ("balance", "power")
"""MIS heuristics: `p_s / Σ p_i` or `p_s² / Σ p_i²`."""

_SHADOW_EPSILON = 1e-4
"""Connections stop at `1 - 1e-4` of their length."""

_CAMERA, _LIGHT, _SURFACE = 0, 1, 2
"""Vertex kinds."""


class _Subpath(NamedTuple):
    """A subpath as stacked vertex arrays (leading axis: the vertex index).

    `si`: each vertex as a hit record (the endpoints too: the lens point or the light
    point, with the lens's or the light's normal); `beta`: its throughput; `pdf_fwd`,
    `pdf_rev`: the area densities `p→`, `p←` (module docstring); `delta`: sampled from a
    delta lobe; `valid`: the vertex exists; `kind`: camera, light or surface.
    """

    si: SurfaceInteraction
    beta: Float[Array, "n 3"]
    pdf_fwd: Float[Array, " n"]
    pdf_rev: Float[Array, " n"]
    delta: Bool[Array, " n"]
    valid: Bool[Array, " n"]
    kind: Int[Array, " n"]


class _LightOrigin(NamedTuple):
    """What the light subpath's `y_0` carries besides its vertex: the light that emitted."""

    light: Int[Array, ""]
    radiance: RGB
    is_point: Bool[Array, ""]


def _endpoint(position, normal, wo, time, offset_scale) -> SurfaceInteraction:
    """A hit record for a subpath endpoint (lens or light point) with the given normal."""
    zero3 = jnp.zeros(3, jnp.float32)
    return SurfaceInteraction(
        hit=jnp.array(True),
        t=jnp.zeros((), jnp.float32),
        position=position,
        geometric_normal=normal,
        shading_normal=normal,
        wo=wo,
        uv=jnp.zeros(2, jnp.float32),
        triangle_id=jnp.array(-1, jnp.int32),
        material_id=jnp.array(-1, jnp.int32),
        emission=zero3,
        time=jnp.asarray(time, jnp.float32),
        offset_scale=jnp.asarray(offset_scale, jnp.float32),
    )


def _area_density(pdf_solid: Scalar, origin: Vec3, target: SurfaceInteraction, on_surface):
    """`p_ω |cos θ| / d²`: a solid-angle density at `origin` as an area density at `target`.

    The cosine is the target's geometric normal's (1 where `on_surface` is false: a
    point light or the lens).
    """
    w = target.position - origin
    d2 = dot(w, w)
    cos = jnp.abs(dot(target.geometric_normal, w)) * safe_divide(1.0, jnp.sqrt(d2))
    return pdf_solid * jnp.where(on_surface, cos, 1.0) * safe_divide(1.0, d2)


class BidirectionalPathTracer(AbstractIntegrator):
    r"""Bidirectional path tracing with MIS over every `(s, t)` (module docstring).

    **Fields** (static):

    - `max_depth`: the largest number of path segments `D` (the path tracer's
      convention). Default 8; a positive int (the strategies grow as `D²`).
    - `rr`: `None` (default) or `"throughput"`: Russian roulette on both subpaths from
      `rr_depth` vertices on, survival `min(max_c β / β_1, 0.95)`.
    - `rr_depth`: default 3.
    - `heuristic`: `"power"` (default) or `"balance"`.
    - `lanes`: samples per group in a concrete render (`lax.map` over groups; default 4096).
    - `only`: one strategy `(s, t)` instead of all of them (Veach's pyramid, tests).
    - `weighted`: `False` leaves out the MIS weights (each strategy alone is then an
      unbiased estimate of the paths it can make; their sum is not).

    Each sample gives a camera-sample value (the strategies with `t ≥ 2`) and `D` splats
    (the strategies `t = 1`, `s = 1, …, D`).
    """

    max_depth: int = eqx.field(static=True, default=8)
    rr: str | None = eqx.field(static=True, default=None)
    rr_depth: int = eqx.field(static=True, default=3)
    heuristic: str = eqx.field(static=True, default="power")
    lanes: int = eqx.field(static=True, default=4096)
    only: tuple[int, int] | None = eqx.field(static=True, default=None)
    weighted: bool = eqx.field(static=True, default=True)

    def __check_init__(self):
        if (
            not isinstance(self.max_depth, int)
            or isinstance(self.max_depth, bool)
            or self.max_depth < 1
        ):
            raise ValueError(
                "`max_depth` (the largest number of path segments) must be a positive int for "
                f"bidirectional path tracing (its strategies grow as max_depth²), got "
                f"{self.max_depth!r}."
            )
        if self.rr not in (None, "throughput"):
            raise ValueError(f"`rr` must be None or 'throughput', got {self.rr!r}.")
        if self.heuristic not in HEURISTICS:
            raise ValueError(f"`heuristic` must be 'balance' or 'power', got {self.heuristic!r}.")
        if self.only is not None:
            s, t = self.only
            if t < 1 or s < 0 or s + t - 1 > self.max_depth or (s, t) == (0, 1):
                raise ValueError(
                    f"`only` must be a strategy (s, t) with t >= 1, s >= 0, s + t - 1 <= "
                    f"max_depth = {self.max_depth}, and not (0, 1); got {self.only!r}."
                )
        for name in ("rr_depth", "lanes"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"`{name}` must be a positive int, got {value!r}.")

    @property
    def num_splats(self) -> int:
        return self.max_depth

    def strategies(self) -> np.ndarray:
        """The `(s, t)` pairs used, a `(N, 2)` int table: `t ≥ 1`, `s + t − 1 ≤ D`, not `(0, 1)`."""
        if self.only is not None:
            return np.asarray([self.only], np.int32)
        d = self.max_depth
        pairs = [(s, t) for t in range(1, d + 2) for s in range(0, d + 2 - t) if (s, t) != (0, 1)]
        return np.asarray(pairs, np.int32)

    def _check_scene(self, scene) -> None:
        if scene.emitters.sky is not None:
            raise ValueError(
                "BidirectionalPathTracer does not take a ConstantSky (its paths would need "
                "the infinite light's densities in every strategy): render the scene with "
                "PathTracer, or light it with area or point lights."
            )

    # ----- the estimator --------------------------------------------------------------

    def estimate(self, scene, sample) -> Estimate:
        """One camera subpath and one light subpath, connected in every strategy."""
        self._check_scene(scene)
        value, splats = self._connect_all(scene, sample)
        return Estimate(value, splats)

    def sample_values(self, scene, camera_sample, num_samples: int) -> Estimate:
        """Every sample's estimate, in groups of `lanes` (`lax.map`: bounded memory)."""
        self._check_scene(scene)
        group = min(self.lanes, num_samples)
        groups = -(-num_samples // group)
        j = jnp.minimum(jnp.arange(groups * group, dtype=jnp.int32), num_samples - 1)

        def one_group(js):
            return jax.vmap(lambda i: self.estimate(scene, camera_sample(i)))(js)

        out = jax.lax.map(one_group, j.reshape(groups, group))
        return jax.tree.map(lambda x: x.reshape(groups * group, *x.shape[2:])[:num_samples], out)

    # ----- subpaths -------------------------------------------------------------------

    def _camera_subpath(self, scene, sample) -> _Subpath:
        """`z_0 … z_D`: the lens point, then the camera ray's hits and BSDF samples.

        `β(z_1) = 1`: the camera ray is drawn from the pixel filter and the lens (weight 1,
        `mcrender.film`); for the MIS weights its direction has the film-uniform density of
        `Camera.pdf_we` (any consistent choice keeps the weights summing to 1).
        """
        camera = scene.camera
        _, pdf_dir = camera.pdf_we(sample.direction)
        z0 = _endpoint(sample.origin, camera.forward, -sample.direction, sample.time, 0.0)
        return self._walk(
            scene,
            z0,
            jnp.array(False),
            (sample.origin, sample.direction, pdf_dir),
            jnp.ones(3, jnp.float32),
            RADIANCE,
            ("bsdf", "roulette"),
            self.max_depth,
            _CAMERA,
            sample.sampler,
        )

    def _light_subpath(self, scene, sample) -> tuple[_Subpath, _LightOrigin]:
        """`y_0 … y_{D-1}`: a point on a light, then the emitted ray's hits and BSDF samples.

        `β(y_0) = L_e / p_A(y_0)` (for a point light `I / pmf`), `p→(y_0) = p_A(y_0)`;
        `β(y_1) = L_e |cos θ_0| / (p_A p_ω)` (`EmittedRay.throughput`).
        """
        ray = scene.emitters.sample_le(sample.sampler.uniforms("emit", 5, 0))
        scale = jnp.max(jnp.abs(ray.origin))
        # Off the light's surface, as a spawned ray (else it may find its own triangle).
        start = geometry.offset_ray_origin(ray.origin, ray.normal, ray.direction, scale)
        y0 = _endpoint(ray.origin, ray.normal, ray.normal, sample.time, scale)
        subpath = self._walk(
            scene,
            y0,
            ~ray.is_point,
            (start, ray.direction, ray.pdf_dir),
            ray.throughput(),
            IMPORTANCE,
            ("light_bsdf", "light_roulette"),
            self.max_depth - 1,
            _LIGHT,
            sample.sampler,
        )
        beta_0 = ray.radiance * safe_divide(1.0, ray.pdf_pos)
        subpath = subpath._replace(
            beta=subpath.beta.at[0].set(beta_0), pdf_fwd=subpath.pdf_fwd.at[0].set(ray.pdf_pos)
        )
        return subpath, _LightOrigin(ray.light, ray.radiance, ray.is_point)

    def _walk(
        self,
        scene,
        start: SurfaceInteraction,
        start_on_surface: Bool[Array, ""],
        ray: tuple[Vec3, Vec3, Scalar],
        beta: RGB,
        mode,
        streams: tuple[str, str],
        steps: int,
        kind: int,
        sampler,
    ) -> _Subpath:
        r"""A subpath of `steps + 1` vertices: `start`, then `steps` hits of a random walk.

        Step `i` traces the ray (`ray = (origin, direction, p_ω)` first), records the hit
        `x_{i+1}` with `p→ = p_ω |cos θ| / d²` (`_area_density`), samples the BSDF there (in
        `mode`, uniforms from `streams[0]`, roulette from `streams[1]`) and gives its
        predecessor `x_i` its `p←`: the density of sampling the reverse direction at
        `x_{i+1}`, converted to area at `x_i`. A delta sample has `p→ = p← = 0`.
        """
        beta_1 = beta
        time = start.time

        def step(carry, i):
            origin, direction, pdf_dir, beta, prev, prev_on_surface, active = carry
            ray_o, ray_d = scene.masked_ray(active, origin, direction)
            si = scene.intersect(ray_o, ray_d, time)
            live = active & si.hit
            pdf_fwd = _area_density(pdf_dir, prev.position, si, True)
            sampled = scene.bsdf_sample(si, sampler.uniforms(streams[0], 3, i), mode=mode)
            delta = sampled.is_delta
            pdf_back = jnp.where(delta, 0.0, scene.bsdf_pdf(si, si.wo, sampled.wi))
            prev_rev = _area_density(pdf_back, si.position, prev, prev_on_surface)
            new_beta = beta * sampled.weight
            extend = live & (i + 1 < steps) & (sampled.pdf > 0) & (max_component(new_beta) > 0)
            if self.rr is not None:
                q = max_component(new_beta) * safe_divide(1.0, max_component(beta_1))
                u = sampler.uniforms(streams[1], 1, i)[0]
                decide = i + 2 >= self.rr_depth  # the path through x_{i+2} has i + 2 vertices
                q = jnp.minimum(q, MAX_SURVIVAL)
                extend, new_beta = russian_roulette(extend, new_beta, q, u, decide, scene.faces)
            next_o, next_d = scene.masked_ray(extend, si.spawn_ray(sampled.wi), sampled.wi)
            next_pdf = jnp.where(delta, 0.0, sampled.pdf)
            carry = (next_o, next_d, next_pdf, new_beta, si, jnp.array(True), extend)
            return carry, ((si, beta, pdf_fwd, delta, live), jnp.where(live, prev_rev, 0.0))

        origin, direction, pdf_dir = ray
        carry = (origin, direction, pdf_dir, beta, start, start_on_surface, jnp.array(True))
        carry = varying(carry, origin)
        _, ((si, betas, pdf_fwd, delta, valid), prev_rev) = jax.lax.scan(
            step, carry, jnp.arange(steps, dtype=jnp.int32)
        )

        def prepend(first, rest):
            return jnp.concatenate([jnp.asarray(first)[None], rest])

        return _Subpath(
            si=jax.tree.map(prepend, start, si),
            beta=prepend(jnp.ones(3, jnp.float32), betas),
            pdf_fwd=prepend(jnp.ones((), jnp.float32), pdf_fwd),
            pdf_rev=jnp.concatenate([prev_rev, jnp.zeros(1, jnp.float32)]),
            delta=prepend(False, delta),
            valid=prepend(True, valid),
            kind=jnp.full(steps + 1, _SURFACE, jnp.int32).at[0].set(kind),
        )

    # ----- connections --------------------------------------------------------------

    def _connect_all(self, scene, sample) -> tuple[RGB, Splats]:
        """The weighted strategies `t ≥ 2` summed, and the `D` splats of `t = 1`."""
        value, weight, raster = self.strategy_contributions(scene, sample)
        if self.weighted:
            value = value * weight[:, None]
        table = self.strategies()
        camera = np.flatnonzero(table[:, 1] >= 2)
        splats = np.flatnonzero(table[:, 1] == 1)  # in order s = 1, …, D
        total = jnp.zeros(3, jnp.float32)
        for n in camera:  # a sum in a fixed order (N adds), the same for any batch shape
            total = total + value[n]
        if splats.size < self.max_depth:  # a single strategy (`only`)
            position = (
                jnp.zeros((self.max_depth, 2), jnp.float32).at[: splats.size].set(raster[splats])
            )
            contribution = (
                jnp.zeros((self.max_depth, 3), jnp.float32).at[: splats.size].set(value[splats])
            )
            return total, Splats(position, contribution)
        return total, Splats(raster[splats], value[splats])

    def strategy_contributions(
        self, scene, sample
    ) -> tuple[Float[Array, "n 3"], Float[Array, " n"], Float[Array, "n 2"]]:
        """Every strategy's unweighted contribution `C_{s,t}`, MIS weight and raster position.

        One sample's camera and light subpaths, connected in every `(s, t)` of
        `strategies()` (in that order). The raster position is where strategy `(s, 1)`
        splats. Veach's pyramid and the per-strategy tests are made of these. The
        strategies run as four loops, one per kind of connection (`_CASES`): each loop's
        body computes its own kind only, and no loop is unrolled. The loops only make the
        shadow rays; one batched `scene.occluded` call then tests all of them, so the
        program holds one traversal instead of one per kind (a smaller, faster compile).
        """
        self._check_scene(scene)
        cam = self._camera_subpath(scene, sample)
        lit, origin = self._light_subpath(scene, sample)
        table = self.strategies()
        n = table.shape[0]
        zeros = lambda *shape: jnp.zeros((n, *shape), jnp.float32)  # noqa: E731
        # Per strategy: value, MIS weight, raster position, shadow ray (origin, direction,
        # t_max; a ray that cannot hit where there is nothing to test).
        out = (zeros(3), zeros(), zeros(2), zeros(3), zeros(3), zeros())
        for case in _CASES:
            rows = np.flatnonzero([_case_of(int(s), int(t)) is case for s, t in table])
            if rows.size == 0:
                continue

            def body(j, out, case=case, rows=jnp.asarray(rows, jnp.int32)):
                k = rows[j]
                s, t = jnp.asarray(table)[k, 0], jnp.asarray(table)[k, 1]
                conn, (ray_o, ray_d, t_max) = self._strategy(
                    case, scene, sample, cam, lit, origin, s, t
                )
                weight = self._mis_weight(cam, lit, origin, s, t, conn)
                new = (conn.value, weight, conn.raster, ray_o, ray_d, t_max)
                return tuple(a.at[k].set(b) for a, b in zip(out, new, strict=True))

            out = jax.lax.fori_loop(0, rows.size, body, varying(out, cam.pdf_fwd))
        values, weights, rasters, ray_o, ray_d, t_max = out
        times = jnp.broadcast_to(jnp.asarray(sample.time, jnp.float32), (n,))
        visible = ~scene.occluded(ray_o, ray_d, t_max, times, query="closest")
        return jnp.where(visible[:, None], values, 0.0), weights, rasters

    def _strategy(self, case, scene, sample, cam: _Subpath, lit: _Subpath, origin, s, t):
        """Strategy `(s, t)`'s `_Connection` (of kind `case`) and its shadow ray.

        The value is zero where the strategy does not exist or contributes nothing, and
        the shadow ray then cannot hit (`Scene.masked_ray`); the caller traces it.
        """
        z, z_prev = _vertex(cam, t - 1), _vertex(cam, t - 2)
        y, y_prev = _vertex(lit, s - 1), _vertex(lit, s - 2)
        if case is _hit_emitter:
            conn = _hit_emitter(scene, z, z_prev)
        elif case is _next_event:
            conn = _next_event(scene, sample, z, z_prev, t)
        elif case is _to_camera:
            conn = _to_camera(scene, sample, y, y_prev, origin, s)
        else:
            conn = _join(scene, y, y_prev, z, z_prev)
        exists = (cam.valid[jnp.maximum(t - 1, 0)] | (t == 0)) & (
            lit.valid[jnp.maximum(s - 1, 0)] | (s == 0)
        )
        useful = exists & (max_component(conn.value) > 0)
        conn = conn._replace(value=jnp.where(useful, conn.value, 0.0))
        if case is _hit_emitter:  # nothing to test: the camera subpath found the emitter
            useful = jnp.array(False)
        ray_o, ray_d = scene.masked_ray(useful, *conn.segment[:2])
        return conn, (ray_o, ray_d, jnp.asarray(conn.segment[2], jnp.float32))

    def _mis_weight(self, cam: _Subpath, lit: _Subpath, origin, s, t, conn) -> Scalar:
        r"""`w_{s,t} = 1 / (1 + Σ_{i ≠ s} (p_i / p_s)^β)` by the ratio recursion."""
        power = 1.0 if self.heuristic == "balance" else 2.0
        cam_rev = _set(_set(cam.pdf_rev, t - 1, conn.z_rev), t - 2, conn.z_prev_rev)
        cam_delta = _set(cam.delta, t - 1, False)
        lit_rev = _set(_set(lit.pdf_rev, s - 1, conn.y_rev), s - 2, conn.y_prev_rev)
        fresh_light = (s == 1) & (t >= 2)  # next-event estimation samples its own y_0
        lit_fwd = jnp.where(fresh_light, lit.pdf_fwd.at[0].set(conn.y_fwd), lit.pdf_fwd)
        lit_delta = _set(lit.delta, s - 1, False)
        delta_light = jnp.where(fresh_light, conn.y_delta_light, origin.is_point)

        def ratio(rev, fwd):
            return _remap0(rev) / _remap0(fwd)

        def camera_side(k, acc):  # vertices z_i, i = t - 1, …, 1
            r, total = acc
            i = cam.pdf_rev.shape[0] - 1 - k
            on = (i <= t - 1) & (i >= 1)
            r = jnp.where(on, r * ratio(cam_rev[i], cam.pdf_fwd[i]), r)
            counted = on & ~cam_delta[i] & ~cam_delta[jnp.maximum(i - 1, 0)]
            return r, total + jnp.where(counted, r**power, 0.0)

        def light_side(k, acc):  # vertices y_i, i = s - 1, …, 0
            r, total = acc
            i = lit.pdf_rev.shape[0] - 1 - k
            on = i <= s - 1
            r = jnp.where(on, r * ratio(lit_rev[i], lit_fwd[i]), r)
            before = jnp.where(i > 0, lit_delta[jnp.maximum(i - 1, 0)], delta_light)
            counted = on & ~lit_delta[i] & ~before
            return r, total + jnp.where(counted, r**power, 0.0)

        one, zero = jnp.ones((), jnp.float32), jnp.zeros((), jnp.float32)
        _, total = jax.lax.fori_loop(0, cam.pdf_rev.shape[0], camera_side, (one, zero))
        _, total = jax.lax.fori_loop(0, lit.pdf_rev.shape[0], light_side, (one, total))
        return 1.0 / (1.0 + total)


# ----------------------------------------------------------------------------------
# The four kinds of connection
# ----------------------------------------------------------------------------------


class _Connection(NamedTuple):
    """One strategy's unweighted contribution and what its MIS weight needs.

    `value`: the contribution before visibility; `raster`: where it splats (`t = 1`);
    `segment`: the shadow ray `(origin, direction, t_max)` (none for `s = 0`); the
    densities the connection implies for the MIS weight: `z_rev`, `z_prev_rev` (`p←` of
    `z_{t-1}`, `z_{t-2}`), `y_rev`, `y_prev_rev` (of `y_{s-1}`, `y_{s-2}`), and for `s = 1`
    the sampled light point's `p→` (`y_fwd`) and whether it is a point light.
    """

    value: RGB
    raster: Float[Array, "2"]
    segment: tuple[Vec3, Vec3, Scalar]
    z_rev: Scalar
    z_prev_rev: Scalar
    y_rev: Scalar
    y_prev_rev: Scalar
    y_fwd: Scalar
    y_delta_light: Bool[Array, ""]


class _At(NamedTuple):
    """A subpath vertex, gathered: its hit record, throughput, and flags."""

    si: SurfaceInteraction
    beta: RGB
    on_surface: Bool[Array, ""]
    usable: Bool[Array, ""]


def _vertex(path: _Subpath, index) -> _At:
    """Vertex `index` of a subpath (clipped to 0: callers mask what does not exist)."""
    i = jnp.maximum(index, 0)
    si = jax.tree.map(lambda a: a[i], path.si)
    usable = path.valid[i] & ~path.delta[i] & (index >= 0)
    on_surface = (path.kind[i] == _SURFACE) | (path.kind[i] == _LIGHT)
    return _At(si, path.beta[i], on_surface, usable)


def _connection(value, **kw) -> _Connection:
    zero = jnp.zeros((), jnp.float32)
    defaults = dict(
        raster=jnp.zeros(2, jnp.float32),
        segment=(jnp.zeros(3, jnp.float32), jnp.ones(3, jnp.float32), zero),
        z_rev=zero,
        z_prev_rev=zero,
        y_rev=zero,
        y_prev_rev=zero,
        y_fwd=zero,
        y_delta_light=jnp.array(False),
    )
    return _Connection(value=value, **{**defaults, **kw})


def _hit_emitter(scene, z: _At, z_prev: _At) -> _Connection:
    """`s = 0`: `β(z) L_e(z → z_{t-2})`; the light would have started `z` with `p_A` and
    emitted towards `z_{t-2}` with `p_ω` (`Emitters.pdf_le`)."""
    emitters = scene.emitters
    light = emitters.triangle_to_light[jnp.maximum(z.si.triangle_id, 0)] + emitters.num_point
    pdf_pos, pdf_dir = emitters.pdf_le(light, z.si.geometric_normal, z.si.wo)
    emits = (z.si.triangle_id >= 0) & (max_component(z.si.emission) > 0)
    return _connection(
        jnp.where(emits & z.usable, z.beta * z.si.emission, 0.0),
        z_rev=pdf_pos,
        z_prev_rev=_area_density(pdf_dir, z.si.position, z_prev.si, z_prev.on_surface),
    )


def _next_event(scene, sample, z: _At, z_prev: _At, t) -> _Connection:
    """`s = 1`: a light sample at `z`: `β(z) f(z) |cos| L_e / p_ω`, with the shadow ray."""
    light = scene.sample_li(sample.sampler.uniforms("nee", 3, t), z.si.position)
    w = light.direction
    value = z.beta * scene.scattering(z.si, w, mode=RADIANCE) * light.radiance
    value = value * safe_divide(1.0, light.pdf)
    pdf_pos, pdf_dir = scene.emitters.pdf_le(light.light, light.normal, -w)
    point = _endpoint(light.point, light.normal, light.normal, z.si.time, 0.0)
    bsdf_to_light = scene.bsdf_pdf(z.si, w)
    bsdf_back = scene.bsdf_pdf(z.si, z.si.wo, w)
    return _connection(
        jnp.where(z.usable & (light.pdf > 0), value, 0.0),
        segment=scene.shadow_ray(z.si, light),
        z_rev=_area_density(pdf_dir, light.point, z.si, True),
        z_prev_rev=_area_density(bsdf_back, z.si.position, z_prev.si, z_prev.on_surface),
        y_rev=_area_density(bsdf_to_light, z.si.position, point, ~light.is_delta),
        y_fwd=pdf_pos,
        y_delta_light=light.is_delta,
    )


def _to_camera(scene, sample, y: _At, y_prev: _At, origin: _LightOrigin, s) -> _Connection:
    """`t = 1`: `y` joined to a lens point and splatted: `β(y) f*(y) |cos| W_e / p_c`."""
    camera = scene.camera
    conn = camera.sample_wi(y.si.position, sample.sampler.uniforms("lens", 2, s), sample.margin)
    w = conn.direction
    at_light = s == 1
    cos = dot(y.si.geometric_normal, w)
    emitted = jnp.where(origin.is_point, 1.0, jnp.maximum(cos, 0.0))  # y_0's own factor
    f = jnp.where(at_light, emitted, scene.scattering(y.si, w, mode=IMPORTANCE))
    value = y.beta * f * safe_divide(conn.importance, conn.pdf)
    # The shadow segment from y (off its surface; a point light has none) to the lens.
    normal = jnp.where(at_light & origin.is_point, w, y.si.geometric_normal)
    scale = jnp.maximum(y.si.offset_scale, jnp.max(jnp.abs(y.si.position)))
    start = geometry.offset_ray_origin(y.si.position, normal, w, scale)
    _, pdf_dir = camera.pdf_we(-w)
    back = scene.bsdf_pdf(y.si, y.si.wo, w)
    return _connection(
        jnp.where(y.usable | at_light, value, 0.0),
        raster=conn.raster,
        segment=(start, conn.point - start, jnp.asarray(1.0 - _SHADOW_EPSILON, jnp.float32)),
        y_rev=_area_density(pdf_dir, conn.point, y.si, y.on_surface & ~origin.is_point),
        y_prev_rev=_area_density(back, y.si.position, y_prev.si, y_prev.on_surface),
    )


def _join(scene, y: _At, y_prev: _At, z: _At, z_prev: _At) -> _Connection:
    """`s, t ≥ 2`: `β(y) f*(y) |cos_y| |cos_z| f(z) β(z) / d²` along the segment `y z`."""
    yz = z.si.position - y.si.position
    d2 = dot(yz, yz)
    w = yz * safe_divide(1.0, jnp.sqrt(d2))
    f_y = scene.scattering(y.si, w, mode=IMPORTANCE)
    f_z = scene.scattering(z.si, -w, mode=RADIANCE)
    value = y.beta * f_y * f_z * z.beta * safe_divide(1.0, d2)
    start, end = y.si.spawn_ray(w), z.si.spawn_ray(-w)
    pdf_y_to_z = scene.bsdf_pdf(y.si, w)
    pdf_z_to_y = scene.bsdf_pdf(z.si, -w)
    return _connection(
        jnp.where(y.usable & z.usable, value, 0.0),
        segment=(start, end - start, jnp.asarray(1.0 - _SHADOW_EPSILON, jnp.float32)),
        z_rev=_area_density(pdf_y_to_z, y.si.position, z.si, True),
        z_prev_rev=_area_density(
            scene.bsdf_pdf(z.si, z.si.wo, -w), z.si.position, z_prev.si, z_prev.on_surface
        ),
        y_rev=_area_density(pdf_z_to_y, z.si.position, y.si, True),
        y_prev_rev=_area_density(
            scene.bsdf_pdf(y.si, y.si.wo, w), y.si.position, y_prev.si, y_prev.on_surface
        ),
    )


def _case_of(s: int, t: int):
    """The kind of connection of strategy `(s, t)` (`(1, 1)` is a camera connection)."""
    if t == 1:
        return _to_camera
    if s == 0:
        return _hit_emitter
    if s == 1:
        return _next_event
    return _join


_CASES = (_hit_emitter, _next_event, _to_camera, _join)
"""The four kinds of connection, each run as its own loop over its strategies."""


def _set(array, index, value):
    """`array` with `array[index] = value` if `0 ≤ index`, unchanged otherwise."""
    return jnp.where(index >= 0, array.at[jnp.maximum(index, 0)].set(value), array)


def _remap0(pdf: Scalar) -> Scalar:
    """`pdf`, or 1 where it is 0: a ratio with a zero density counts as 1 (pbrt's remap0)."""
    return jnp.where(pdf != 0, pdf, 1.0)


# ----------------------------------------------------------------------------------
# Per-strategy images: Veach's pyramid
# ----------------------------------------------------------------------------------


class StrategyImages(NamedTuple):
    """The image of every strategy `(s, t)` alone, chunk by chunk.

    `pairs`: `(N, 2)` the strategies; `weighted`, `unweighted`: `(K, N, H, W, 3)` each
    chunk's mean image of the MIS-weighted and of the unweighted contributions (a chunk's
    images are independent of the other chunks': their spread gives error bars, pixels
    correlated by splats included). The weighted images summed over `N` are the BDPT
    image; an unweighted image is an unbiased estimate of the paths its strategy makes.
    """

    pairs: np.ndarray
    weighted: np.ndarray
    unweighted: np.ndarray


def strategy_images(
    scene, integrator: BidirectionalPathTracer, *, spp: int, key, chunk_spp: int = 4
) -> StrategyImages:
    """Render every strategy's own image (box filter), in `spp / chunk_spp` chunks.

    Strategies with `t ≥ 2` add to their camera sample's pixel; `t = 1` strategies splat
    (`mcrender.film.splat_image`, one batch of `H W` light subpaths per sample index).
    """
    from mcrender.film import BoxFilter, Strata, camera_sample, splat_image

    if spp % chunk_spp:
        raise ValueError(f"`spp` ({spp}) must be a multiple of `chunk_spp` ({chunk_spp}).")
    width, height = scene.camera.resolution
    num_pixels = width * height
    strata = Strata.for_spp(spp)
    pairs = integrator.strategies()

    @jit
    def chunk(scene, first):
        def one(j):
            pixel = (j // chunk_spp).astype(jnp.uint32)
            index = first + (j % chunk_spp).astype(jnp.uint32)
            sample = camera_sample(scene, key, pixel, index, strata, "box")
            return integrator.strategy_contributions(scene, sample)

        return jax.vmap(one)(jnp.arange(num_pixels * chunk_spp, dtype=jnp.int32))

    weighted, unweighted = [], []
    for first in range(0, spp, chunk_spp):
        value, weight, raster = (np.asarray(x) for x in chunk(scene, jnp.uint32(first)))
        value = value.reshape(num_pixels, chunk_spp, len(pairs), 3).astype(np.float64)
        raster = raster.reshape(num_pixels, chunk_spp, len(pairs), 2)
        weight = weight.reshape(num_pixels, chunk_spp, len(pairs), 1)
        images = []
        for contribution in (value * weight, value):
            out = np.zeros((len(pairs), num_pixels, 3))
            for n, (_, t) in enumerate(pairs):
                if t >= 2:
                    out[n] = contribution[:, :, n].mean(axis=1)
                    continue
                for c in range(chunk_spp):
                    out[n] += splat_image(
                        BoxFilter(), raster[:, c, n], contribution[:, c, n], (width, height)
                    )[0]
                out[n] /= chunk_spp
            images.append(out.reshape(len(pairs), height, width, 3))
        weighted.append(images[0])
        unweighted.append(images[1])
    return StrategyImages(pairs, np.stack(weighted), np.stack(unweighted))

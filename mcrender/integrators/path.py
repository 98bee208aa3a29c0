r"""Unidirectional path tracing: implicit, explicit (next-event estimation) and MIS.

**The rendering equation.** The radiance leaving a surface point `x` towards `ω_o` is

    L(x, ω_o) = L_e(x, ω_o) + ∫_{S²} f(x, ω_i, ω_o) L(r(x, ω_i), -ω_i) |cos θ_i| dω_i,

`r(x, ω)` the closest surface point along the ray (a ray that escapes sees
`L_sky`). Written `L = L_e + T L`, its solution is the Neumann series
`L = Σ_{k≥1} T^{k-1} L_e`, where the term `T^{k-1} L_e` collects the paths of
exactly `k` *segments* `x_0 → x_1 → … → x_k` from the camera `x_0` to an emitter
point `x_k`.

**The estimator.** One camera sample follows one random path. The direction `ω_j`
leaving vertex `x_j` is drawn from the BSDF with density `p_b(ω_j)` (solid angle),
and the throughput of the first `k` segments is

    β_1 = 1,    β_{j+1} = β_j f(x_j, ω_j, ω_o) |cos θ_j| / p_b(ω_j).

The path tracer returns

    L̂ = Σ_k β_k w_b(x_k) L_e(x_k → x_{k-1})                     (emitters hit by the path)
      + Σ_j β_j w_l(y_j) f(x_j) |cos θ| L_e(y_j) V(x_j, y_j) / p_l(y_j)     (NEE at x_j)

where `y_j` is a light point drawn by `scene.sample_li` at `x_j` (solid-angle density
`p_l`, the light-selection probability included) and `V = scene.visible(...)` its
visibility. A path of `k + 1` segments ending on an emitter can be found two ways
(BSDF sampling reaching `x_{k+1}`, or NEE at `x_k`); it is counted once in
expectation when `w_b + w_l = 1` on it (`w = 0` where a technique cannot sample):

- `strategy="implicit"`: `w_b = 1`, no NEE (`w_l = 0`).
- `strategy="explicit"`: `w_l = 1`; `w_b = 0`, except `w_b = 1` for the camera ray's
  hit and after a delta bounce, where NEE cannot sample.
- `strategy="mis"` (pbrt-v4's `PathIntegrator`): the power heuristic
  `w_l = p_l² / (p_l² + p_b²)` for NEE (1 for a delta light) and
  `w_b = p_b² / (p_b² + p_l²)` for an emitter hit by BSDF sampling, with
  `p_l = scene.pdf_li(x_{k-1}, x_k)` the density with which NEE at the previous
  vertex reaches it (for an escaped ray: the sky's); `w_b = 1` for the camera ray's
  hit and after a delta bounce.

**Delta BSDFs** (mirror, smooth glass) have no density: no NEE is done at a delta
vertex and the next hit's emission is counted with `w_b = 1`, so caustic paths (a
light seen in a mirror or through glass) are found by BSDF sampling. Every strategy
is **unbiased** for the depth-limited series below; they differ in variance.

**Depth convention (Mitsuba's).** `max_depth = D` is the largest number of path
segments: `D = 1` shows the directly visible emitters only, `D = 2` adds direct
lighting, and the estimate's expectation is the truncated series
`Σ_{k=1}^{D} T^{k-1} L_e` (NEE at `x_j` makes paths of `j + 1` segments, so it runs
at `j ≤ D - 1`). In a closed furnace of albedo `ρ` and emission `L_e` that is
`L_e Σ_{k=0}^{D-1} ρ^k`. Truncation is **biased**: it drops the tail
`Σ_{k>D} T^{k-1} L_e`, at most `ρ_max^D max(L_e) / (1 - ρ_max)` with `ρ_max < 1` the
largest albedo.

**Russian roulette** (`rr`) makes long paths affordable without that bias: a path
of `k ≥ rr_depth` segments continues with probability `q` and its throughput is
divided by `q` (`E[β'] = q β/q + (1 - q) 0 = β`: unbiased), with

- `rr="throughput"`: `q = min(max_c(β_{k+1} η), 0.95)`, `η` the product of the
  `η_rel²` of the refractions so far: it undoes glass's radiance scaling `1/η_rel²`,
  so that paths inside glass are not killed more often (pbrt's `etaScale`);
- `rr="albedo"`: `q = min(max_c ρ(x_k, ω_o), 0.95)`, the BSDF's `directional_albedo`.

`q` is a constant of the estimator for gradients (detached; a `q` moving with the
parameters would bias them). With the BSDF sampling frozen (`Scene.with_frozen_sampling`)
`rr="albedo"` takes `ρ` from the frozen sampling BSDF, so its decisions are frozen too.

`max_depth=None` (roulette required) estimates the whole series, up to the loop's
bound `depth_bound = B` (default 64): the bounded loop truncates at `B` segments, a
bias of the tail above, `≤ ρ_max^B max(L_e) / (1 - ρ_max)` (`0.8^64 ≈ 6e-7`
relative; the furnace tests check the truncated sum exactly).

**Vectorization.** The kernel traces *one* camera sample as a random walk (`_walk`):
one step traces a segment and processes the vertex it ends at (`_step`), ended paths
(and unused shadow rays) tracing rays that are switched off (`Scene.masked_ray`).
`mcrender.integrators.wavefront` schedules it: a bounded `lax.scan` per sample for
`radiance` (reverse-mode differentiable; what differentiated renders run), and for a
concrete render (`sample_values`) a wavefront of `lanes` paths in a `while` loop,
where a lane whose path has ended writes its value and starts the next camera sample
(path regeneration), so no iteration is spent on ended paths (on the Cornell box at
depth 8 a path ends after 3.9 segments on average; the bounded loop runs 8 for every
path). Both run the same `_step`, so every sample's value is the same function of its
random numbers. Random numbers come from `sampler.uniforms(purpose, n, bounce)`,
purposes `"light"` (3 uniforms), `"bsdf"` (3) and `"roulette"` (1), `bounce = k - 1`
at vertex `x_k`.
"""

import functools
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
from jax.interpreters import ad
from jax.interpreters import partial_eval as pe

from mcrender._typing import RGB, Array, Bool, Int, Scalar, Vec3
from mcrender.frame import dot, safe_divide, to_local
from mcrender.integrators.base import AbstractIntegrator, Estimate, Sampler
from mcrender.integrators.mis import power_heuristic
from mcrender.integrators.roulette import MAX_SURVIVAL, max_component, russian_roulette
from mcrender.integrators.wavefront import Walk, run_bounded, run_wavefront
from mcrender.parameters import differentiable_parameters

__all__ = ["ADJOINTS", "RR_MODES", "STRATEGIES", "PathTracer"]

STRATEGIES = ("implicit", "explicit", "mis")
"""How emission is found: BSDF sampling only, next-event estimation, or both with MIS."""

RR_MODES = (None, "throughput", "albedo")
"""Russian roulette: off, survival from the path throughput, or from the BSDF's albedo."""

ADJOINTS = ("autodiff", "replay")
"""Reverse mode: JAX's own (stores every vertex), or replaying each path (O(1) in depth)."""

_REPLAY_FORWARD_MODE = (
    "PathTracer(adjoint='replay') is reverse mode only (jax.grad, jax.vjp): its path-replay "
    "adjoint is a jax.custom_vjp, which forward mode (jax.jvp, jax.jacfwd, jax.hessian, "
    "mcrender.inverse.fit's Gauss-Newton Jacobians) cannot go through. Use "
    "PathTracer(adjoint='autodiff') there: forward mode keeps no per-vertex values, so the "
    "replay's memory saving does not apply to it."
)
"""The error for forward mode through the replay adjoint (JAX's own does not say what to do)."""


class _Path(NamedTuple):
    """The state of one path between two vertices (the `fori_loop` carry).

    `origin`, `direction`: the ray to trace next; `beta`: its throughput `β`;
    `radiance`: the estimate so far; `active`: the path continues; `after_delta`:
    the ray left the camera or a delta vertex (its emitter hit has `w_b = 1`);
    `pdf_bsdf`: the density `p_b` of the ray's direction; `prev_point`: where it left
    from (for `pdf_li`); `eta_scale`: the product of `η_rel²` of the refractions;
    `depth`: surface vertices found; `escaped`: the path left the scene; `time`: the
    camera sample's time.
    """

    origin: Vec3
    direction: Vec3
    beta: RGB
    radiance: RGB
    active: Bool[Array, ""]
    after_delta: Bool[Array, ""]
    pdf_bsdf: Scalar
    prev_point: Vec3
    eta_scale: Scalar
    depth: Int[Array, ""]
    escaped: Bool[Array, ""]
    time: Scalar


class PathTracer(AbstractIntegrator):
    r"""The path tracer of the module docstring: one path per camera sample.

    **Fields** (all static):

    - `strategy`: `"mis"` (default; NEE and BSDF sampling, power heuristic),
      `"explicit"` (NEE, emitters hit by BSDF sampling ignored except at the camera
      ray's hit and after delta bounces) or `"implicit"` (BSDF sampling only).
    - `max_depth`: the largest number of path segments `D` (Mitsuba's convention:
      1 = emitters seen directly, 2 = direct lighting), or `None` for no limit but the
      loop's `depth_bound` (requires Russian roulette). Default 8. A finite depth
      biases the estimate low by the dropped tail of the series.
    - `rr`: Russian roulette, `None` (default), `"throughput"` or `"albedo"`.
    - `rr_depth`: roulette decides on extending paths of `k ≥ rr_depth` segments
      (default 3).
    - `depth_bound`: the loop length when `max_depth=None` (default 64).
    - `adjoint`: how reverse mode differentiates the path loop: `"autodiff"` (default;
      JAX keeps every vertex's intermediate values, memory linear in the depth) or
      `"replay"` (path replay backpropagation: the backward pass re-traces each path
      from its random numbers and differentiates one vertex at a time, memory
      independent of the depth, about one extra forward pass of time). Both give the
      same gradient up to float rounding. Forward mode (`jax.jvp`, `jax.jacfwd`) cannot
      go through the replay adjoint's `custom_vjp`: a `TypeError` says to use
      `adjoint="autodiff"` there (forward mode keeps no per-vertex values anyway). (Only
      `jax.jvp` of an already jitted render meets JAX's own message: the jit traces the
      render without seeing the tangents.)

    - `lanes`: paths in flight in a concrete render's wavefront (`sample_values`;
      default 8192: on the Cornell box at 256 x 256, 4 spp, 1.00/0.94/0.86 M paths/s
      with 8k/16k/32k lanes on two CPU devices, 576k/572k/540k with 4k/8k/16k on one).

    !!! note "Why no roulette by default"
        Roulette adds variance to save time; at `max_depth=8` on the Cornell box it
        saves little (a path ends after 3.9 segments on average without it, 2.4 with
        `rr_depth=3`), and the benchmark against Mitsuba measures both. Its main use here
        is `max_depth=None`, the unbiased estimate of the whole series. (Differentiated
        renders run every path for all `num_segments` iterations, ended or not, so
        there `max_depth=None` costs `depth_bound` iterations per path.)

    The aux dict holds `depth` (the number of surface vertices the path found) and
    `escaped` (whether its last ray left the scene).
    """

    strategy: str = eqx.field(static=True, default="mis")
    max_depth: int | None = eqx.field(static=True, default=8)
    rr: str | None = eqx.field(static=True, default=None)
    rr_depth: int = eqx.field(static=True, default=3)
    depth_bound: int = eqx.field(static=True, default=64)
    adjoint: str = eqx.field(static=True, default="autodiff")
    lanes: int = eqx.field(static=True, default=8192)

    def __check_init__(self):
        if self.adjoint not in ADJOINTS:
            raise ValueError(f"`adjoint` must be 'autodiff' or 'replay', got {self.adjoint!r}.")
        if self.strategy not in STRATEGIES:
            raise ValueError(
                f"`strategy` must be one of {', '.join(repr(s) for s in STRATEGIES)}, got "
                f"{self.strategy!r}."
            )
        check_walk_settings(self)

    @property
    def num_segments(self) -> int:
        """The loop length: `max_depth`, or `depth_bound` without a depth limit."""
        return self.depth_bound if self.max_depth is None else self.max_depth

    def check_traced(self, scene) -> None:
        """Forward mode through the replay adjoint: a `TypeError` that names the way out."""
        if self.adjoint == "replay" and _in_forward_mode(differentiable_parameters(scene)[0]):
            raise TypeError(_REPLAY_FORWARD_MODE)

    def radiance(
        self, scene, origin: Vec3, direction: Vec3, time: Scalar, sampler: Sampler
    ) -> tuple[RGB, dict]:
        """One sample `L̂` of the radiance arriving along the camera ray (module docstring).

        **Arguments:**

        - `scene`: a `Scene`.
        - `origin`, `direction`: the camera ray (unit direction).
        - `time`: the ray's time.
        - `sampler`: the camera sample's random numbers.

        **Returns:**

        `(rgb, {"depth": int32, "escaped": bool})`.
        """
        if self.adjoint == "replay":
            self.check_traced(scene)
            parameters, rest = differentiable_parameters(scene)
            return _replay_radiance(self, parameters, rest, origin, direction, time, sampler)
        path = self._trace(scene, origin, direction, time, sampler)
        return path.radiance, {"depth": path.depth, "escaped": path.escaped}

    def sample_values(self, scene, camera_sample, num_samples: int) -> Estimate:
        """The values of camera samples `0, …, num_samples - 1`, finished paths regenerated.

        The same per-sample estimate as `radiance` (the same `_step`), scheduled as a
        wavefront of `lanes` paths in flight (`run_wavefront`): a lane whose path has
        ended writes its value and starts the next camera sample. Forward only, which is
        what `mcrender.render` uses it for (differentiated renders vmap `radiance`).
        """

        def start(j):
            sample = camera_sample(j)
            return _camera_path(sample.origin, sample.direction, sample.time)

        def step(j, i, path):
            # The sampler is rebuilt from `j` (the camera ray's work is dead code): carried
            # per lane, its key would be batched and every stream derived per lane (-11%).
            return self._step(scene, camera_sample(j).sampler, i, path), None

        walk = self._walk(scene, start, step)
        values, _ = run_wavefront(walk, num_samples, self.lanes)
        return Estimate(values, None)

    def _walk(self, scene, start, step) -> Walk:
        """The path as a `Walk` of `num_segments` steps (`mcrender.integrators.wavefront`)."""
        origin, direction = scene.masked_ray(False, jnp.zeros(3), jnp.zeros(3))
        idle = _camera_path(origin, direction, jnp.zeros(()))._replace(active=jnp.array(False))
        return Walk(
            start=start,
            step=step,
            value=lambda path: path.radiance,
            active=lambda path: path.active,
            idle=idle,
            num_steps=self.num_segments,
            anchor=scene.faces,
        )

    def _trace(self, scene, origin: Vec3, direction: Vec3, time: Scalar, sampler) -> _Path:
        """The path's final state after the bounded loop over `num_segments` segments."""
        start = _camera_path(origin, direction, time)

        def step(j, i, path):
            return self._step(scene, sampler, i, path), None

        # The value is read from the final state, not from the walk's `value`.
        walk = self._walk(scene, lambda j: start, step)._replace(value=lambda path: path)
        path, _ = run_bounded(walk, jnp.int32(0))
        return path

    def _step(self, scene, sampler, i, path: _Path) -> _Path:
        """Trace segment `i + 1` and process the vertex it ends at."""
        si = scene.intersect(path.origin, path.direction, path.time)
        return self._vertex(scene, sampler, i, path, si)

    def _replay_gradient(self, parameters, rest, origin, direction, time, sampler, L, dL):
        r"""`dL · ∂L̂/∂θ` by replaying the path (path replay backpropagation), O(1) memory.

        With the path's geometry fixed (detached sampling), `L̂ = Σ_i β_i ⊙ c_i(θ)` and
        `β_{i+1} = β_i ⊙ w_i(θ)`, per RGB channel: `c_i` what vertex `i` adds (emission
        and NEE, over `β_i`), `w_i` its sampling weight (over the roulette's `q`). Then

            ∂L̂ = Σ_i [ β_i ⊙ ∂c_i + ∂w_i ⊙ R_i / w_i ],   R_i = Σ_{k>i} β_k ⊙ c_k = L̂ - L̂_{≤i},

        because `∂β_k = β_k Σ_{j<k} ∂w_j / w_j`. `R_i`, the radiance still to come, is
        the forward pass's `L̂` minus what the replay has accumulated so far (Vicini,
        Speierer and Jakob 2021, eq. 10). So one forward replay, differentiating each
        step on its own, gives the gradient: step `i`'s vector-Jacobian product with
        cotangents `dL` on the new radiance `L̂_{≤i}` and `dL ⊙ R_i / β_{i+1}` on the new
        throughput `β_{i+1} = β_i w_i` (both zero where the path has ended).
        """

        def replay(i, carry):
            path, gradient = carry

            def step(theta):
                new = self._step(eqx.combine(theta, rest), sampler, i, path)
                return (new.radiance, new.beta), new

            (radiance, beta), pullback, new = jax.vjp(step, parameters, has_aux=True)
            (g,) = pullback((dL, safe_divide(dL * (L - radiance), beta)))
            return new, jax.tree.map(jnp.add, gradient, g)

        zero = jax.tree.map(jnp.zeros_like, parameters)
        start = _camera_path(origin, direction, time)
        _, gradient = jax.lax.fori_loop(0, self.num_segments, replay, (start, zero))
        return gradient

    # ----- one vertex of the path ----------------------------------------------------

    def _vertex(self, scene, sampler, i, path: _Path, si) -> _Path:
        """At the hit `x_k` of segment `k = i + 1`: emission, NEE, and the next ray."""
        hit = si.hit
        emitted = jnp.where(hit, si.emission, scene.sky_le(path.direction))
        w_b = self._emission_weight(scene, path, si)
        radiance = path.radiance + jnp.where(path.active, w_b, 0.0) * path.beta * emitted
        escaped = path.escaped | (path.active & ~hit)
        active = path.active & hit
        depth = path.depth + active.astype(jnp.int32)

        delta = scene.bsdf_is_delta(si)
        extend = active & (i + 1 < self.num_segments)  # a segment k + 1 is allowed
        if self.strategy != "implicit":
            nee = self._next_event(scene, sampler, i, si, extend & ~delta)
            radiance = radiance + path.beta * nee

        bsdf = scene.bsdf_sample(si, sampler.uniforms("bsdf", 3, i))
        wi, pdf = bsdf.wi, bsdf.pdf
        beta = path.beta * bsdf.weight
        extend = extend & (pdf > 0) & (max_component(beta) > 0)
        eta_scale = path.eta_scale
        if self.rr is not None:
            if self.rr == "throughput":
                eta_scale = eta_scale * bsdf.eta * bsdf.eta
            q = self._survival(scene, si, beta * eta_scale)
            u = sampler.uniforms("roulette", 1, i)[0]
            extend, beta = russian_roulette(extend, beta, q, u, i + 1 >= self.rr_depth, scene.faces)

        origin, direction = scene.masked_ray(extend, si.spawn_ray(wi), wi)
        return path._replace(
            origin=origin,
            direction=direction,
            beta=jnp.where(extend, beta, 0.0),
            radiance=radiance,
            active=extend,
            after_delta=delta,
            pdf_bsdf=pdf,
            prev_point=si.position,
            eta_scale=eta_scale,
            depth=depth,
            escaped=escaped,
        )

    def _emission_weight(self, scene, path: _Path, si) -> Scalar:
        """`w_b` of the emission the ray finds (1 after the camera or a delta bounce)."""
        one = jnp.ones((), jnp.float32)
        if self.strategy == "implicit":
            return one
        if self.strategy == "explicit":
            return jnp.where(path.after_delta, one, 0.0)
        pdf_light = scene.pdf_li(path.prev_point, si)
        w = power_heuristic(1, path.pdf_bsdf, 1, pdf_light)
        return jnp.where(path.after_delta, one, w)

    def _next_event(self, scene, sampler, i, si, enabled) -> RGB:
        """NEE at `x_k`: `w_l f |cos θ| L_e V / p_l` for one light sample (0 if disabled)."""
        light = scene.sample_li(sampler.uniforms("light", 3, i), si.position)
        wi = light.direction
        n = scene.shading_frame_normal(si)
        f = scene.bsdf_eval(si, wi)
        cos = jnp.abs(dot(n, wi))
        if self.strategy == "mis":
            w_l = power_heuristic(1, light.pdf, 1, scene.bsdf_pdf(si, wi))
            w_l = jnp.where(light.is_delta, 1.0, w_l)
        else:
            w_l = jnp.ones((), jnp.float32)
        contribution = f * (cos * w_l * safe_divide(1.0, light.pdf)) * light.radiance
        useful = enabled & (light.pdf > 0) & (max_component(contribution) > 0)
        origin, direction, t_max = scene.shadow_ray(si, light)
        # Unused shadow rays (terminated paths, delta vertices, failed light samples).
        origin, direction = scene.masked_ray(useful, origin, direction)
        visible = ~scene.occluded(origin, direction, t_max, si.time, query="closest")
        return jnp.where(useful & visible, contribution, 0.0)

    def _survival(self, scene, si, rr_beta: RGB) -> Scalar:
        """The roulette survival probability `q` at `x_k` (module docstring)."""
        if self.rr == "throughput":
            value = max_component(rr_beta)
        else:
            n = scene.shading_frame_normal(si)
            wo = to_local(si.wo, n)
            albedo = scene.materials.dispatch_sampling(
                si.material_id, lambda b: b.directional_albedo(wo)
            )
            value = max_component(albedo)
        return jnp.minimum(value, MAX_SURVIVAL)


# ----------------------------------------------------------------------------------
# Helpers
# ----------------------------------------------------------------------------------


def check_walk_settings(integrator) -> None:
    """Validate a random walk's `max_depth`, `rr`, `rr_depth`, `depth_bound` and `lanes`.

    Shared by the path and light tracers; raises `ValueError` naming the field.
    """
    if integrator.rr not in RR_MODES:
        raise ValueError(
            f"`rr` (Russian roulette) must be None, 'throughput' or 'albedo', got "
            f"{integrator.rr!r}."
        )
    for name in ("rr_depth", "depth_bound", "lanes"):
        value = getattr(integrator, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"`{name}` must be a positive int, got {value!r}.")
    depth = integrator.max_depth
    if depth is None:
        if integrator.rr is None:
            raise ValueError(
                "`max_depth=None` (no depth limit) needs Russian roulette to end paths "
                "without bias: pass `rr='throughput'` or `rr='albedo'`, or a finite "
                "`max_depth`."
            )
    elif not isinstance(depth, int) or isinstance(depth, bool) or depth < 1:
        raise ValueError(
            f"`max_depth` (the largest number of path segments) must be a positive int "
            f"or None, got {depth!r}."
        )


def _camera_path(origin: Vec3, direction: Vec3, time: Scalar) -> _Path:
    """The state of a path about to trace its camera ray."""
    origin = jnp.asarray(origin, jnp.float32)
    zero = jnp.zeros((), jnp.float32)
    return _Path(
        origin=origin,
        direction=jnp.asarray(direction, jnp.float32),
        beta=jnp.ones(3, jnp.float32),
        radiance=jnp.zeros(3, jnp.float32),
        active=jnp.array(True),
        after_delta=jnp.array(True),
        pdf_bsdf=zero,
        prev_point=origin,
        eta_scale=jnp.ones((), jnp.float32),
        depth=jnp.zeros((), jnp.int32),
        escaped=jnp.array(False),
        time=jnp.asarray(time, jnp.float32),
    )


def _in_forward_mode(tree) -> bool:
    """Whether a leaf of `tree` carries a `jax.jvp` tangent (at trace time; through vmaps).

    Reverse mode is not forward mode: JAX's linearization (`jax.grad`, `jax.vjp`) traces
    `LinearizeTracer`s, or in older versions `JVPTracer`s whose tangents are partial-eval
    `JaxprTracer`s; neither counts.
    """
    for x in jax.tree.leaves(tree):
        while isinstance(x, jax.core.Tracer):
            if isinstance(x, ad.JVPTracer) and not isinstance(x.tangent, ad.Zero | pe.JaxprTracer):
                return True
            # Inwards: a vmapped value's unbatched tracer, a linearized value's primal.
            x = getattr(x, "val", getattr(x, "primal", None))
    return False


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _replay_radiance(tracer, parameters, rest, origin, direction, time, sampler):
    """`PathTracer.radiance` with the path-replay adjoint (`_replay_gradient`)."""
    path = tracer._trace(eqx.combine(parameters, rest), origin, direction, time, sampler)
    return path.radiance, {"depth": path.depth, "escaped": path.escaped}


def _replay_forward(tracer, parameters, rest, origin, direction, time, sampler):
    out = _replay_radiance(tracer, parameters, rest, origin, direction, time, sampler)
    return out, (parameters, rest, origin, direction, time, sampler, out[0])


def _replay_backward(tracer, residuals, cotangents):
    parameters, rest, origin, direction, time, sampler, L = residuals
    gradient = tracer._replay_gradient(
        parameters, rest, origin, direction, time, sampler, L, cotangents[0]
    )
    return gradient, None, None, None, None, None


_replay_radiance.defvjp(_replay_forward, _replay_backward)

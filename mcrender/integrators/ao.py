r"""Ambient occlusion: the cosine-weighted visibility of a constant unit sky, three ways.

At a surface point `x` with unit normal `n` the ambient occlusion is

    L_ao(x) = (1/π) ∫_{S²} max(n·ω, 0) V(x, ω) dω,

the radiance reflected by a white Lambertian surface (albedo 1) at `x` under a
constant sky of radiance 1 with every other surface black; `V(x, ω) = 1` if the
ray `x + t ω`, `t > 0`, escapes and 0 if it hits the scene. An unoccluded point
has `L_ao = (1/π) ∫_{H²} cos θ dω = 1`. Three unbiased estimators of the same
integral differ only in the density `p(ω)` (solid-angle measure) the direction
is drawn from, and the sample value `Y = f(ω) / p(ω)` with
`f(ω) = max(n·ω, 0) V(x, ω) / π`:

| estimator      | `p(ω)` (per steradian)  | `Y = f/p`             | `Var[Y]`, open plane |
|----------------|-------------------------|-----------------------|----------------------|
| `"sphere"`     | `1/(4π)` on `S²`        | `4 max(n·ω, 0) V`     | `5/3`                |
| `"hemisphere"` | `1/(2π)` on `n·ω > 0`   | `2 (n·ω) V`           | `1/3`                |
| `"cosine"`     | `(n·ω)/π` on `n·ω > 0`  | `V`                   | `0`                  |

Each is unbiased because `p > 0` wherever `f ≠ 0` (the upper hemisphere):
`E[Y] = ∫ (f/p) p dω = L_ao`. With `A = L_ao` and `B = (2/π) ∫ (n·ω)² V dω`,

    Var_sphere = 2B - A²,   Var_hemisphere = B - A²,   Var_cosine = A (1 - A).

The sphere always loses to the hemisphere (half its rays go below the horizon and
score 0, the others score double). Cosine-weighted sampling is the importance
sampling of the cosine factor: its sample is the visibility itself, so its variance
vanishes where nothing occludes, while the uniform densities keep the variance of
the cosine (`5/3` and `1/3` above). It beats the hemisphere when `B > A`, i.e.
`∫ (2 cos²θ - cos θ) V dω > 0`: always when only directions near the horizon
(`cos θ < 1/2`) are blocked, not necessarily when the zenith is.

**Maximum distance.** With `max_distance = D < ∞` a hit farther than `D` counts
as unoccluded: `V_D(x, ω) = 1` unless the first hit lies at a distance `< D`.
This changes the integral being estimated (`L_ao,D ≥ L_ao`, equal for `D = ∞`),
the usual way to keep the AO of a room's interior from being uniformly 0; the
three estimators remain unbiased for `L_ao,D`.

Every direction is drawn in the local frame of `n` (`+z = n`), so `n·ω` in the
sample values is the local `z` exactly; the shadow ray starts at `x` offset off
its surface (`geometry.offset_ray_origin`) and tests `0 < t < D` with
`scene.occluded`.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender import geometry, rng, warp
from mcrender._typing import RGB, Array, Bool, Float, PRNGKey, Scalar, Vec2, Vec3
from mcrender.frame import dot, to_world
from mcrender.integrators.base import AbstractIntegrator, Sampler

__all__ = ["ESTIMATORS", "AmbientOcclusion", "ao_sample", "estimate_point"]

ESTIMATORS = ("sphere", "hemisphere", "cosine")
"""The direction densities: uniform sphere, uniform hemisphere, cosine-weighted hemisphere."""


def _check_estimator(estimator) -> None:
    """A clear `ValueError` naming the choices for an unknown estimator (trace time)."""
    if estimator not in ESTIMATORS:
        raise ValueError(
            f"`estimator` must be one of {', '.join(repr(e) for e in ESTIMATORS)} (the "
            f"density of the AO directions), got {estimator!r}."
        )


def _sphere(u2: Vec2) -> tuple[Vec3, Scalar]:
    """`ω ~ 1/(4π)` on the sphere; `f/p` without `V` is `4 max(ω_z, 0)`."""
    w = warp.square_to_uniform_sphere(u2)
    return w, 4.0 * jnp.maximum(w[2], 0.0)


def _hemisphere(u2: Vec2) -> tuple[Vec3, Scalar]:
    """`ω ~ 1/(2π)` on the hemisphere `ω_z > 0`; `f/p` without `V` is `2 ω_z`."""
    w = warp.square_to_uniform_hemisphere(u2)
    return w, 2.0 * w[2]


def _cosine(u2: Vec2) -> tuple[Vec3, Scalar]:
    """`ω ~ ω_z/π` on the hemisphere; `f/p` without `V` is 1 (cosine and pdf cancel)."""
    w = warp.square_to_cosine_hemisphere(u2)
    return w, jnp.ones((), w.dtype)


_WARPS = (_sphere, _hemisphere, _cosine)  # in the order of ESTIMATORS


def _local_direction_and_weight(u2: Vec2, estimator) -> tuple[Vec3, Scalar]:
    """`(ω in the frame of n, Y / V)` for a static name or a traced index into ESTIMATORS.

    A traced index selects with `lax.switch`; unbatched under `vmap`, it stays a
    conditional, so only the chosen warp runs.
    """
    if isinstance(estimator, str):
        return _WARPS[ESTIMATORS.index(estimator)](u2)
    return jax.lax.switch(estimator, _WARPS, u2)


def _shadow_ray(scene, x, n, u2, estimator, geometric_normal, offset_scale, active=True):
    """The AO ray of one sample: `(origin, ω, weight = Y / V)`.

    Below the horizon the weight is 0 and the ray is switched off (`Scene.masked_ray`),
    as it is where `active` is false.
    """
    w_local, weight = _local_direction_and_weight(u2, estimator)
    w = to_world(w_local, n)
    n_geom = n if geometric_normal is None else geometric_normal
    origin = geometry.offset_ray_origin(x, n_geom, w, offset_scale)
    upper = w_local[2] > 0
    origin, w = scene.masked_ray(upper & active, origin, w)
    return origin, w, jnp.where(upper, weight, 0.0)


def ao_sample(
    scene,
    x: Vec3,
    n: Vec3,
    u2: Vec2,
    estimator: str,
    max_distance: Float[Array, ""] | float = math.inf,
    *,
    geometric_normal: Vec3 | None = None,
    offset_scale: Float[Array, ""] | float = 0.0,
    time: Float[Array, ""] | None = None,
    active: Bool[Array, ""] | bool = True,
) -> Scalar:
    r"""One sample `Y = f(ω) / p(ω)` of the ambient occlusion at `x` (one sample; vmap it).

    Estimates `L_ao(x) = (1/π) ∫ max(n·ω, 0) V_D(x, ω) dω` (solid angle) without
    bias, with `ω` drawn from the `estimator`'s density (module docstring):
    `4 max(n·ω, 0) V` (sphere, `p = 1/(4π)`), `2 (n·ω) V` (hemisphere,
    `p = 1/(2π)`) or `V` (cosine, `p = n·ω/π`). `V_D = 1` unless the shadow ray
    hits the scene at a distance `< max_distance`. Directions with `n·ω ≤ 0`
    (only the sphere draws them) have value 0 and trace no occlusion test (the ray is
    switched off, `Scene.masked_ray`; so is every ray where `active` is false).

    **Arguments:**

    - `scene`: a `Scene`.
    - `x`: the surface point; `n`: its unit (shading) normal, the cosine's axis.
    - `u2`: two uniforms in [0, 1).
    - `estimator`: `"sphere"`, `"hemisphere"` or `"cosine"` (static).
    - `max_distance`: `D`, the occlusion radius (`inf`: the plain AO).
    - `geometric_normal`: the normal of the surface `x` lies on, along which the shadow
      ray's origin is offset (default `n`).
    - `offset_scale`: magnitude bounding the float error of `x`, e.g. the largest
      vertex coordinate of its triangle (`SurfaceInteraction.offset_scale`).
    - `time`: the shadow ray's time (moving geometry), default 0.
    - `active`: `False` switches the sample off (its value is then meaningless).

    **Returns:**

    The scalar sample value `Y >= 0`.
    """
    _check_estimator(estimator)
    origin, w, weight = _shadow_ray(
        scene, x, n, u2, estimator, geometric_normal, offset_scale, active
    )
    return jnp.where(scene.occluded(origin, w, max_distance, time), 0.0, weight)


def estimate_point(
    scene,
    x: Float[Array, "*batch 3"],
    n: Float[Array, "*batch 3"],
    *,
    key: PRNGKey,
    num_samples: int,
    estimator: str,
    max_distance: Float[Array, ""] | float = math.inf,
) -> Float[Array, "*batch num_samples"]:
    r"""`num_samples` independent samples of the ambient occlusion at a point (jitted).

    The point query for variance-vs-N studies: sample `i` at point `p` is
    `ao_sample(scene, x_p, n_p, u_{p,i}, estimator, max_distance)` with
    `u_{p,i} = rng.uniform(stream(key, "ao"), (p, i), 2)`, so the first `k` samples of a
    call with `num_samples = N >= k` are the samples of a call with `num_samples = k`.
    Their mean estimates `L_ao(x) = (1/π) ∫ max(n·ω, 0) V_D(x, ω) dω` without bias;
    their sample variance estimates the variance of one sample. Points (leading axes
    of `x`, `n`, flattened in C order to the index `p`) get independent samples.

    The per-sample AO rays are made by a vmapped kernel and traced in one batched
    `scene.occluded` call: the same values as `vmap(ao_sample)`, but a batched traversal
    compiles about 3x and runs about 7x faster than a vmapped single-ray one. The rays'
    origins are offset off the surface by a bound relative to the scene's largest
    vertex coordinate (conservative: the triangle `x` lies on is not known here).

    !!! note
        One compilation per scene shape, batch shape and `num_samples` serves all three
        estimators and every `x`, `n`, `key` and `max_distance` (the estimator reaches
        the compiled function as an index). Jittable with `num_samples` and `estimator`
        static.

    **Arguments:**

    - `scene`: a `Scene`.
    - `x`: `(..., 3)` points on surfaces; `n`: `(..., 3)` their unit normals (the side
      to test).
    - `key`: a `jax.random` key.
    - `num_samples`: how many samples per point (a Python int).
    - `estimator`: `"sphere"`, `"hemisphere"` or `"cosine"`.
    - `max_distance`: `D`, hits farther than `D` do not occlude (default `inf`).

    **Returns:**

    The `(..., num_samples)` float32 sample values (their mean is the estimate).
    """
    _check_estimator(estimator)
    if not isinstance(num_samples, int) or isinstance(num_samples, bool) or num_samples < 1:
        raise ValueError(f"`num_samples` must be a positive Python int, got {num_samples!r}.")
    x = jnp.asarray(x, jnp.float32)
    n = jnp.asarray(n, jnp.float32)
    if x.shape[-1:] != (3,) or n.shape != x.shape:
        raise ValueError(
            f"`x` and `n` must have the same shape (..., 3), got {x.shape} and {n.shape}."
        )
    index = jnp.int32(ESTIMATORS.index(estimator))
    values = _estimate_points(
        scene,
        x.reshape(-1, 3),
        n.reshape(-1, 3),
        key,
        num_samples,
        index,
        jnp.asarray(max_distance, jnp.float32),
    )
    return values.reshape(x.shape[:-1] + (num_samples,))


@eqx.filter_jit
def _estimate_points(scene, x, n, key, num_samples: int, index, max_distance):
    """`(P, num_samples)` AO samples at `P` points; the estimator is a traced index."""
    num_points = x.shape[0]
    point = jnp.arange(num_points, dtype=jnp.uint32)[:, None]
    sample = jnp.arange(num_samples, dtype=jnp.uint32)[None, :]
    u = rng.uniform(rng.stream(key, "ao"), (point, sample), 2).reshape(-1, 2)
    xs = jnp.repeat(x, num_samples, axis=0)
    ns = jnp.repeat(n, num_samples, axis=0)
    scale = jnp.max(jnp.abs(scene.vertices))
    origins, directions, weight = jax.vmap(
        lambda x1, n1, u2: _shadow_ray(scene, x1, n1, u2, index, None, scale)
    )(xs, ns, u)
    blocked = scene.occluded(origins, directions, max_distance)
    return jnp.where(blocked, 0.0, weight).reshape(num_points, num_samples)


class AmbientOcclusion(AbstractIntegrator):
    r"""The ambient-occlusion image: at each camera ray's first hit, `L_ao` as gray RGB.

    One camera sample returns the average of `num_samples` AO samples at the hit,

        L ≈ (1/M) Σ_j Y_j,   Y_j = ao_sample(x, n, u_j),

    an unbiased estimate of `L_ao,D(x) = (1/π) ∫ max(n·ω, 0) V_D(x, ω) dω`, with `n`
    the shading normal flipped to the side of the viewer (the side of `-direction`
    relative to the geometric normal: every surface is two-sided here). Shadow rays
    start where `si.spawn_ray(ω)` puts them (offset along the geometric normal, to the
    side of `ω`), at the camera ray's time.

    A camera ray that misses the scene returns **0** (pbrt's `AOIntegrator` convention:
    ambient occlusion is a property of surfaces, and the sky itself is not drawn).

    **Fields:**

    - `estimator`: `"sphere"`, `"hemisphere"` or `"cosine"` (static).
    - `num_samples`: AO rays per camera sample (static).
    - `max_distance`: `D`, the occlusion radius (`inf`: the plain AO), a float32 scalar.

    The aux dict holds `hit` (whether the camera ray hit) and `normal` (the `n` used).
    """

    estimator: str = eqx.field(static=True)
    num_samples: int = eqx.field(static=True)
    max_distance: Float[Array, ""]

    def __init__(
        self, estimator: str = "cosine", num_samples: int = 1, max_distance: float = math.inf
    ):
        """**Arguments:** `estimator` (default `"cosine"`), `num_samples` (AO rays per
        camera sample, default 1), `max_distance` (default `inf`)."""
        _check_estimator(estimator)
        if not isinstance(num_samples, int) or isinstance(num_samples, bool) or num_samples < 1:
            raise ValueError(
                f"`num_samples` (AO rays per camera sample) must be a positive int, got "
                f"{num_samples!r}."
            )
        if not isinstance(max_distance, jax.core.Tracer):
            d = np.asarray(max_distance, np.float64)
            if d.shape != () or np.isnan(d) or d <= 0:
                raise ValueError(
                    f"`max_distance` must be a positive scalar (or inf), got {max_distance!r}."
                )
        self.estimator = estimator
        self.num_samples = num_samples
        self.max_distance = jnp.asarray(max_distance, jnp.float32)

    def radiance(
        self, scene, origin: Vec3, direction: Vec3, time: Scalar, sampler: Sampler
    ) -> tuple[RGB, dict]:
        """One sample of the AO seen along the camera ray: `(gray RGB, {"hit", "normal"})`.

        Uses `sampler.uniforms("ao", 2 num_samples)`: row `j` drives AO ray `j`.
        """
        si = scene.intersect(origin, direction, time)
        toward_viewer = dot(si.wo, si.geometric_normal) >= 0
        n = jnp.where(toward_viewer, si.shading_normal, -si.shading_normal)
        u = sampler.uniforms("ao", 2 * self.num_samples).reshape(self.num_samples, 2)

        def one(u2):  # on a miss the AO rays are switched off (and masked out below)
            return ao_sample(
                scene,
                si.position,
                n,
                u2,
                self.estimator,
                self.max_distance,
                geometric_normal=si.geometric_normal,
                offset_scale=si.offset_scale,
                time=si.time,
                active=si.hit,
            )

        values = jax.vmap(one)(u)
        # A sequential sum (not jnp.mean): its order cannot depend on the batch shape.
        total = jax.lax.fori_loop(
            0, self.num_samples, lambda j, acc: acc + values[j], jnp.zeros((), values.dtype)
        )
        ao = jnp.where(si.hit, total / self.num_samples, 0.0)
        return jnp.broadcast_to(ao, (3,)), {"hit": si.hit, "normal": n}

"""Square -> domain warps, each with its pdf beside it.

A warp maps uniforms `u` in [0, 1)^2 to a point of another domain; its pdf is the
density of the warped point in that domain's natural measure (solid angle for
directions, area for the disk and the triangle's barycentric plane). Warps are
pure functions of their uniforms (no keys), so they work with any sampler
(pseudo-random, stratified, QMC) and are cheap to test and invert.

Every function has per-sample semantics but is written on the trailing axis
(`u[..., 0]`, `jnp.stack(..., axis=-1)`), so any leading batch axes broadcast;
parameters such as a Phong exponent may be scalars or arrays of the batch shape.
Directions are in the local frame around +z; use `frame.to_world(w, axis)` to
turn a lobe around an arbitrary axis (the pdf is unchanged, the map is a rotation).

The 1D and 2D piecewise-constant distributions (`PiecewiseConstant1D`,
`PiecewiseConstant2D`) sample tabulated nonnegative functions, such as light powers
or an environment map's luminance.
"""

import math

import equinox as eqx
import jax.numpy as jnp

from mcrender._typing import Array, Float, Int
from mcrender.frame import safe_sqrt

__all__ = [
    "PiecewiseConstant1D",
    "PiecewiseConstant2D",
    "blinn_phong_half_to_square",
    "cosine_hemisphere_to_square",
    "phong_lobe_to_square",
    "square_to_blinn_phong_half",
    "square_to_blinn_phong_half_pdf",
    "square_to_cosine_hemisphere",
    "square_to_cosine_hemisphere_pdf",
    "square_to_phong_lobe",
    "square_to_phong_lobe_pdf",
    "square_to_uniform_cone",
    "square_to_uniform_cone_pdf",
    "square_to_uniform_disk_concentric",
    "square_to_uniform_disk_concentric_pdf",
    "square_to_uniform_hemisphere",
    "square_to_uniform_hemisphere_pdf",
    "square_to_uniform_sphere",
    "square_to_uniform_sphere_pdf",
    "square_to_uniform_triangle",
    "square_to_uniform_triangle_pdf",
    "uniform_cone_to_square",
    "uniform_disk_concentric_to_square",
    "uniform_hemisphere_to_square",
    "uniform_sphere_to_square",
    "uniform_triangle_to_square",
]

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_QUARTER_PI = 0.25 * math.pi
_HALF_PI = 0.5 * math.pi


# --------------------------------------------------------------------------- helpers


def _safe_pow(x: Float[Array, "..."], p: Float[Array, "..."]) -> Float[Array, "..."]:
    """`x^p` for `x > 0` and 0 for `x <= 0`, with finite gradients in both `x` and `p`."""
    positive = x > 0
    return jnp.where(positive, jnp.exp(p * jnp.log(jnp.where(positive, x, 1.0))), 0.0)


def _azimuth_to_unit(x: Float[Array, "..."], y: Float[Array, "..."]) -> Float[Array, "..."]:
    """`phi / (2 pi)` in [0, 1) for the azimuth `phi = atan2(y, x)` of a direction."""
    phi = jnp.arctan2(y, x)
    t = jnp.where(phi < 0, phi + _TWO_PI, phi) / _TWO_PI
    return jnp.where(t >= 1.0, 0.0, t)


def _direction(
    cos_theta: Float[Array, "..."], sin_theta: Float[Array, "..."], u_phi: Float[Array, "..."]
) -> Float[Array, "... 3"]:
    """The unit vector with the given polar cosine/sine and azimuth `phi = 2 pi u_phi`."""
    phi = _TWO_PI * u_phi
    return jnp.stack([sin_theta * jnp.cos(phi), sin_theta * jnp.sin(phi), cos_theta], axis=-1)


def _sin_from_one_minus_cos(one_minus_cos: Float[Array, "..."]) -> Float[Array, "..."]:
    """`sin theta = sqrt((1 - cos)(1 + cos))`, accurate near the pole where cos -> 1."""
    return safe_sqrt(one_minus_cos * (2.0 - one_minus_cos))


# --------------------------------------------------------------------------- sphere


def square_to_uniform_sphere(u: Float[Array, "... 2"]) -> Float[Array, "... 3"]:
    """Uniformly distributed direction on the unit sphere.

    `theta = acos(1 - 2 u_0)`, `phi = 2 pi u_1`, computed as `cos theta = 1 - 2 u_0`
    and `sin theta = 2 sqrt(u_0 (1 - u_0))` (exact near the poles). The pdf is
    `1 / (4 pi)` with respect to solid angle.

    **Arguments:**

    - `u`: uniforms in [0, 1)^2.

    **Returns:**

    A unit vector.
    """
    u0 = u[..., 0]
    sin_theta = 2.0 * safe_sqrt(u0 * (1.0 - u0))
    return _direction(1.0 - 2.0 * u0, sin_theta, u[..., 1])


def square_to_uniform_sphere_pdf(w: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Solid-angle pdf of `square_to_uniform_sphere`: `1 / (4 pi)` for every direction.

    **Arguments:**

    - `w`: a unit vector.

    **Returns:**

    The density `1 / (4 pi)` per steradian.
    """
    return jnp.full(w.shape[:-1], 1.0 / (4.0 * _PI), dtype=w.dtype)


def uniform_sphere_to_square(w: Float[Array, "... 3"]) -> Float[Array, "... 2"]:
    """Inverse of `square_to_uniform_sphere`: `u = ((1 - cos theta) / 2, phi / (2 pi))`.

    **Arguments:**

    - `w`: a unit vector.

    **Returns:**

    The uniforms in [0, 1]^2 that `square_to_uniform_sphere` maps to `w`.
    """
    return jnp.stack([0.5 * (1.0 - w[..., 2]), _azimuth_to_unit(w[..., 0], w[..., 1])], axis=-1)


# --------------------------------------------------------------------------- hemisphere


def square_to_uniform_hemisphere(u: Float[Array, "... 2"]) -> Float[Array, "... 3"]:
    """Uniformly distributed direction on the hemisphere around +z.

    `cos theta = u_0`, `phi = 2 pi u_1`; the pdf is `1 / (2 pi)` with respect to
    solid angle on `z >= 0`.

    **Arguments:**

    - `u`: uniforms in [0, 1)^2.

    **Returns:**

    A unit vector with `z >= 0`.
    """
    cos_theta = u[..., 0]
    return _direction(cos_theta, _sin_from_one_minus_cos(1.0 - cos_theta), u[..., 1])


def square_to_uniform_hemisphere_pdf(w: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Solid-angle pdf of `square_to_uniform_hemisphere`: `1 / (2 pi)` if `z >= 0`, else 0.

    **Arguments:**

    - `w`: a unit vector.

    **Returns:**

    The density per steradian.
    """
    return jnp.where(w[..., 2] >= 0, 1.0 / _TWO_PI, 0.0).astype(w.dtype)


def uniform_hemisphere_to_square(w: Float[Array, "... 3"]) -> Float[Array, "... 2"]:
    """Inverse of `square_to_uniform_hemisphere`: `u = (cos theta, phi / (2 pi))`.

    **Arguments:**

    - `w`: a unit vector with `z >= 0`.

    **Returns:**

    The uniforms that `square_to_uniform_hemisphere` maps to `w`.
    """
    return jnp.stack([w[..., 2], _azimuth_to_unit(w[..., 0], w[..., 1])], axis=-1)


# --------------------------------------------------------------------------- disk


def square_to_uniform_disk_concentric(u: Float[Array, "... 2"]) -> Float[Array, "... 2"]:
    """Uniformly distributed point on the unit disk, Shirley and Chiu's concentric map.

    With `(a, b) = 2 u - 1`: if `|a| > |b|` then `r = a`, `phi = (pi / 4) (b / a)`,
    else `r = b`, `phi = pi / 2 - (pi / 4) (a / b)`; the point is
    `(r cos phi, r sin phi)`. The map is area-preserving up to the constant `pi / 4`,
    continuous, and keeps strata compact. The pdf is `1 / pi` with respect to area.

    **Arguments:**

    - `u`: uniforms in [0, 1)^2.

    **Returns:**

    A point `(x, y)` with `x^2 + y^2 <= 1`.
    """
    a = 2.0 * u[..., 0] - 1.0
    b = 2.0 * u[..., 1] - 1.0
    first = jnp.abs(a) > jnp.abs(b)
    radius = jnp.where(first, a, b)
    other = jnp.where(first, b, a)
    ratio = other / jnp.where(radius == 0, 1.0, radius)
    phi = jnp.where(first, _QUARTER_PI * ratio, _HALF_PI - _QUARTER_PI * ratio)
    return jnp.stack([radius * jnp.cos(phi), radius * jnp.sin(phi)], axis=-1)


def square_to_uniform_disk_concentric_pdf(p: Float[Array, "... 2"]) -> Float[Array, "..."]:
    """Area pdf of `square_to_uniform_disk_concentric`: `1 / pi` inside the unit disk, else 0.

    **Arguments:**

    - `p`: a point of the plane.

    **Returns:**

    The density per unit area.
    """
    inside = p[..., 0] * p[..., 0] + p[..., 1] * p[..., 1] <= 1.0
    return jnp.where(inside, 1.0 / _PI, 0.0).astype(p.dtype)


def uniform_disk_concentric_to_square(p: Float[Array, "... 2"]) -> Float[Array, "... 2"]:
    """Inverse of `square_to_uniform_disk_concentric`.

    With `rho = |p|`: if `|x| >= |y|` then `a = sign(x) rho`,
    `b = a (4 / pi) atan(y / x)`, else `b = sign(y) rho`, `a = b (4 / pi) atan(x / y)`;
    `u = ((a + 1) / 2, (b + 1) / 2)`.

    **Arguments:**

    - `p`: a point of the unit disk.

    **Returns:**

    The uniforms that the concentric map sends to `p`.
    """
    x, y = p[..., 0], p[..., 1]
    rho = safe_sqrt(x * x + y * y)
    first = jnp.abs(x) >= jnp.abs(y)
    major = jnp.where(first, x, y)
    minor = jnp.where(first, y, x)
    radius = jnp.sign(major) * rho
    other = radius * (4.0 / _PI) * jnp.arctan(minor / jnp.where(major == 0, 1.0, major))
    a = jnp.where(first, radius, other)
    b = jnp.where(first, other, radius)
    return jnp.stack([0.5 * (a + 1.0), 0.5 * (b + 1.0)], axis=-1)


# --------------------------------------------------------------------------- cosine


def square_to_cosine_hemisphere(u: Float[Array, "... 2"]) -> Float[Array, "... 3"]:
    """Cosine-weighted direction on the hemisphere around +z (Malley's method).

    A concentric-disk point `(x, y)` lifted to the hemisphere,
    `z = sqrt(1 - x^2 - y^2)`; the pdf is `cos theta / pi` with respect to solid
    angle. The map is continuous (the concentric disk keeps it smooth).

    **Arguments:**

    - `u`: uniforms in [0, 1)^2.

    **Returns:**

    A unit vector with `z >= 0`.
    """
    p = square_to_uniform_disk_concentric(u)
    x, y = p[..., 0], p[..., 1]
    z = safe_sqrt(1.0 - x * x - y * y)
    return jnp.stack([x, y, z], axis=-1)


def square_to_cosine_hemisphere_pdf(w: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Solid-angle pdf of `square_to_cosine_hemisphere`: `max(cos theta, 0) / pi`.

    **Arguments:**

    - `w`: a unit vector.

    **Returns:**

    The density per steradian.
    """
    return jnp.maximum(w[..., 2], 0.0) / _PI


def cosine_hemisphere_to_square(w: Float[Array, "... 3"]) -> Float[Array, "... 2"]:
    """Inverse of `square_to_cosine_hemisphere`: project to the disk, invert the concentric map.

    **Arguments:**

    - `w`: a unit vector with `z >= 0`.

    **Returns:**

    The uniforms that `square_to_cosine_hemisphere` maps to `w`.
    """
    return uniform_disk_concentric_to_square(w[..., 0:2])


# --------------------------------------------------------------------------- Phong


def square_to_phong_lobe(
    u: Float[Array, "... 2"], exponent: Float[Array, "..."] | float
) -> Float[Array, "... 3"]:
    """Direction around +z distributed as the normalized Phong lobe `cos^r theta`.

    `cos theta = u_0^(1 / (r + 1))`, `phi = 2 pi u_1`; the pdf is
    `(r + 1) / (2 pi) cos^r theta` with respect to solid angle on `z >= 0`. It is
    computed through `log(u_0) / (r + 1)` and `expm1`, so `sin theta` stays accurate
    for large exponents and the gradient in `r` is finite (also at `u_0 = 0`).
    Around an arbitrary axis: `frame.to_world(square_to_phong_lobe(u, r), axis)`.

    **Arguments:**

    - `u`: uniforms in [0, 1)^2.
    - `exponent`: the Phong exponent `r >= 0` (a scalar or an array of the batch shape).

    **Returns:**

    A unit vector with `z >= 0`.
    """
    u0 = jnp.maximum(u[..., 0], jnp.finfo(u.dtype).tiny)
    log_cos = jnp.log(u0) / (exponent + 1.0)
    cos_theta = jnp.exp(log_cos)
    return _direction(cos_theta, _sin_from_one_minus_cos(-jnp.expm1(log_cos)), u[..., 1])


def square_to_phong_lobe_pdf(
    w: Float[Array, "... 3"], exponent: Float[Array, "..."] | float
) -> Float[Array, "..."]:
    """Solid-angle pdf of `square_to_phong_lobe`: `(r + 1) / (2 pi) cos^r theta` on `z > 0`.

    **Arguments:**

    - `w`: a unit vector.
    - `exponent`: the Phong exponent `r >= 0`.

    **Returns:**

    The density per steradian (0 below the horizon).
    """
    return (exponent + 1.0) / _TWO_PI * _safe_pow(w[..., 2], exponent)


def phong_lobe_to_square(
    w: Float[Array, "... 3"], exponent: Float[Array, "..."] | float
) -> Float[Array, "... 2"]:
    """Inverse of `square_to_phong_lobe`: `u = (cos^(r + 1) theta, phi / (2 pi))`.

    **Arguments:**

    - `w`: a unit vector with `z >= 0`.
    - `exponent`: the Phong exponent `r >= 0`.

    **Returns:**

    The uniforms that `square_to_phong_lobe` maps to `w`.
    """
    u0 = _safe_pow(w[..., 2], exponent + 1.0)
    return jnp.stack([u0, _azimuth_to_unit(w[..., 0], w[..., 1])], axis=-1)


# --------------------------------------------------------------------------- Blinn-Phong


def square_to_blinn_phong_half(
    u: Float[Array, "... 2"], exponent: Float[Array, "..."] | float
) -> Float[Array, "... 3"]:
    """Half vector around +z for Blinn-Phong, distributed as `D(h) cos theta_h`.

    The normalized microfacet distribution is `D(h) = (r + 2) / (2 pi) cos^r theta_h`,
    normalized so that `integral D(h) cos theta_h d omega_h = 1`; sampling
    `cos theta_h = u_0^(1 / (r + 2))`, `phi = 2 pi u_1` draws `h` with the pdf
    `D(h) cos theta_h = (r + 2) / (2 pi) cos^(r + 1) theta_h` (solid angle of `h`):
    the Phong lobe of exponent `r + 1`. A BSDF turns it into the pdf of the
    reflected direction `wi = reflect(wo, h)` by dividing by `4 |wo . h|`.

    **Arguments:**

    - `u`: uniforms in [0, 1)^2.
    - `exponent`: the Blinn-Phong exponent `r >= 0`.

    **Returns:**

    A unit half vector with `z >= 0`.
    """
    return square_to_phong_lobe(u, exponent + 1.0)


def square_to_blinn_phong_half_pdf(
    h: Float[Array, "... 3"], exponent: Float[Array, "..."] | float
) -> Float[Array, "..."]:
    """Solid-angle pdf of `square_to_blinn_phong_half`: `(r + 2) / (2 pi) cos^(r + 1) theta_h`.

    This is `D(h) cos theta_h` with `D(h) = (r + 2) / (2 pi) cos^r theta_h`.

    **Arguments:**

    - `h`: a unit half vector.
    - `exponent`: the Blinn-Phong exponent `r >= 0`.

    **Returns:**

    The density of `h` per steradian (0 below the horizon).
    """
    return square_to_phong_lobe_pdf(h, exponent + 1.0)


def blinn_phong_half_to_square(
    h: Float[Array, "... 3"], exponent: Float[Array, "..."] | float
) -> Float[Array, "... 2"]:
    """Inverse of `square_to_blinn_phong_half`: `u = (cos^(r + 2) theta_h, phi / (2 pi))`.

    **Arguments:**

    - `h`: a unit half vector with `z >= 0`.
    - `exponent`: the Blinn-Phong exponent `r >= 0`.

    **Returns:**

    The uniforms that `square_to_blinn_phong_half` maps to `h`.
    """
    return phong_lobe_to_square(h, exponent + 1.0)


# --------------------------------------------------------------------------- cone


def square_to_uniform_cone(
    u: Float[Array, "... 2"], cos_theta_max: Float[Array, "..."] | float
) -> Float[Array, "... 3"]:
    """Uniformly distributed direction in the cone `theta <= theta_max` around +z.

    `cos theta = 1 - u_0 (1 - cos theta_max)`, `phi = 2 pi u_1`; the pdf is
    `1 / (2 pi (1 - cos theta_max))` with respect to solid angle inside the cone.
    Seen from a point at distance `d` from the center of a spherical light of
    radius `R < d`, the light fills the cone with `cos theta_max = sqrt(1 - (R / d)^2)`.

    **Arguments:**

    - `u`: uniforms in [0, 1)^2.
    - `cos_theta_max`: the cosine of the cone's half angle, in [-1, 1) (a scalar or an
      array of the batch shape).

    **Returns:**

    A unit vector with `z >= cos_theta_max`.
    """
    one_minus_cos = u[..., 0] * (1.0 - cos_theta_max)
    cos_theta = jnp.maximum(1.0 - one_minus_cos, cos_theta_max)
    return _direction(cos_theta, _sin_from_one_minus_cos(one_minus_cos), u[..., 1])


def square_to_uniform_cone_pdf(
    w: Float[Array, "... 3"], cos_theta_max: Float[Array, "..."] | float
) -> Float[Array, "..."]:
    """Solid-angle pdf of `square_to_uniform_cone`: `1 / (2 pi (1 - cos theta_max))` inside.

    **Arguments:**

    - `w`: a unit vector.
    - `cos_theta_max`: the cosine of the cone's half angle, in [-1, 1).

    **Returns:**

    The density per steradian (0 outside the cone).
    """
    density = 1.0 / (_TWO_PI * (1.0 - cos_theta_max))
    return jnp.where(w[..., 2] >= cos_theta_max, density, 0.0)


def uniform_cone_to_square(
    w: Float[Array, "... 3"], cos_theta_max: Float[Array, "..."] | float
) -> Float[Array, "... 2"]:
    """Inverse of `square_to_uniform_cone`.

    `u = ((1 - cos theta) / (1 - cos theta_max), phi / (2 pi))`.

    **Arguments:**

    - `w`: a unit vector inside the cone.
    - `cos_theta_max`: the cosine of the cone's half angle, in [-1, 1).

    **Returns:**

    The uniforms that `square_to_uniform_cone` maps to `w`.
    """
    u0 = (1.0 - w[..., 2]) / (1.0 - cos_theta_max)
    return jnp.stack([u0, _azimuth_to_unit(w[..., 0], w[..., 1])], axis=-1)


# --------------------------------------------------------------------------- triangle


def square_to_uniform_triangle(u: Float[Array, "... 2"]) -> Float[Array, "... 2"]:
    """Uniformly distributed barycentrics `(b0, b1)` of a triangle (Heitz 2019).

    The low-distortion map of Heitz, "A Low-Distortion Map Between Triangle and
    Square" (2019), as in pbrt-v4: if `u_0 < u_1` then `b0 = u_0 / 2`,
    `b1 = u_1 - b0`, else `b1 = u_1 / 2`, `b0 = u_0 - b1`. Piecewise linear (no
    square root), so it is differentiable everywhere and cheap to invert. The third
    barycentric is `b2 = 1 - b0 - b1`; the point is `b0 p0 + b1 p1 + b2 p2`. The pdf
    is 2 with respect to area in the `(b0, b1)` plane, i.e. `1 / A` on a triangle of
    area `A`.

    **Arguments:**

    - `u`: uniforms in [0, 1)^2.

    **Returns:**

    Barycentrics `(b0, b1)` with `b0, b1 >= 0` and `b0 + b1 <= 1`.
    """
    u0, u1 = u[..., 0], u[..., 1]
    lower = u0 < u1
    b0 = jnp.where(lower, 0.5 * u0, u0 - 0.5 * u1)
    b1 = jnp.where(lower, u1 - 0.5 * u0, 0.5 * u1)
    return jnp.stack([b0, b1], axis=-1)


def square_to_uniform_triangle_pdf(b: Float[Array, "... 2"]) -> Float[Array, "..."]:
    """Pdf of `square_to_uniform_triangle` in the barycentric plane: 2 inside, else 0.

    The parametric triangle `b0, b1 >= 0, b0 + b1 <= 1` has area 1/2; on a world
    triangle of area `A` the same samples have the area pdf `1 / A`.

    **Arguments:**

    - `b`: barycentrics `(b0, b1)`.

    **Returns:**

    The density per unit area of the `(b0, b1)` plane.
    """
    b0, b1 = b[..., 0], b[..., 1]
    inside = (b0 >= 0) & (b1 >= 0) & (b0 + b1 <= 1.0)
    return jnp.where(inside, 2.0, 0.0).astype(b.dtype)


def uniform_triangle_to_square(b: Float[Array, "... 2"]) -> Float[Array, "... 2"]:
    """Inverse of `square_to_uniform_triangle`.

    `u = (b0 + b1, 2 b1)` if `b0 > b1`, else `u = (2 b0, b0 + b1)`.

    **Arguments:**

    - `b`: barycentrics `(b0, b1)` of a point of the triangle.

    **Returns:**

    The uniforms that `square_to_uniform_triangle` maps to `b`.
    """
    b0, b1 = b[..., 0], b[..., 1]
    upper = b0 > b1
    total = b0 + b1
    return jnp.stack(
        [jnp.where(upper, total, 2.0 * b0), jnp.where(upper, 2.0 * b1, total)], axis=-1
    )


# --------------------------------------------------------------------------- piecewise constant


def _check_table(values: Float[Array, "..."], name: str) -> Float[Array, "..."]:
    """`values` as a float array, with a runtime error if any entry is negative or non-finite."""
    values = jnp.asarray(values)
    if not jnp.issubdtype(values.dtype, jnp.floating):
        values = values.astype(jnp.result_type(float))
    bad = ~(jnp.isfinite(values) & (values >= 0))
    return eqx.error_if(values, bad, f"{name} needs finite, nonnegative tabulated values.")


def _uniform_fallback(func: Float[Array, "... n"]) -> Float[Array, "... n"]:
    """`func`, or all ones where a whole row (the trailing axis) sums to zero."""
    empty = jnp.sum(func, axis=-1, keepdims=True) <= 0
    return jnp.where(empty, 1.0, func)


def _cdf(func: Float[Array, "... n"]) -> Float[Array, "... n+1"]:
    """Normalized cumulative sums `[0, F_1, ..., F_n = 1]` of a table with positive row sums."""
    partial = jnp.cumsum(func, axis=-1)
    cdf = jnp.minimum(partial / partial[..., -1:], 1.0)
    zeros = jnp.zeros_like(cdf[..., :1])
    ones = jnp.ones_like(cdf[..., :1])
    return jnp.concatenate([zeros, cdf[..., :-1], ones], axis=-1)


def _find_interval(cdf_at, size: int, u: Float[Array, "..."]) -> Int[Array, "..."]:
    """The largest `i` in [0, size) with `cdf_at(i) <= u`, by a fixed-length bisection.

    `cdf_at(i)` gathers the (nondecreasing) cdf at integer indices `i` of `u`'s shape;
    `cdf_at(0) = 0`. Empty segments (`cdf_at(i) == cdf_at(i + 1)`) are never chosen
    for `u` in [0, 1), as the search returns the last index whose cdf is `<= u`. The
    `ceil(log2(size))` steps are unrolled: few, and free of per-call retracing in eager
    mode.
    """
    lo = jnp.zeros(jnp.shape(u), dtype=jnp.int32)
    hi = jnp.full(jnp.shape(u), size, dtype=jnp.int32)
    for _ in range(math.ceil(math.log2(size)) if size > 1 else 0):
        mid = (lo + hi) // 2
        below = cdf_at(mid) <= u
        lo, hi = jnp.where(below, mid, lo), jnp.where(below, hi, mid)
    return lo


def _remap(u: Float[Array, "..."], start: Float[Array, "..."], end: Float[Array, "..."]):
    """`(u - start) / (end - start)` clamped to [0, 1): the uniform within the chosen segment."""
    width = end - start
    du = (u - start) / jnp.where(width > 0, width, 1.0)
    return jnp.clip(du, 0.0, 1.0 - jnp.finfo(du.dtype).epsneg)


def _below_one(x: Float[Array, "..."]) -> Float[Array, "..."]:
    """`x` clamped to [0, 1)."""
    return jnp.clip(x, 0.0, 1.0 - jnp.finfo(x.dtype).epsneg)


class PiecewiseConstant1D(eqx.Module):
    """A piecewise-constant density on [0, 1) built from `n` tabulated values.

    For values `f_i >= 0` on the segments `[i / n, (i + 1) / n)`, the density with
    respect to length on [0, 1) is `p(x) = f_i / I` with `I = (1 / n) sum_i f_i`
    (`integral`), and the discrete distribution over segments has the pmf
    `P(i) = f_i / sum_j f_j` (used, e.g., to pick a light by power). Sampling inverts
    the cdf by bisection.

    !!! note "All-zero tables"

        If every value is zero the distribution falls back to uniform (`p = 1`,
        `P(i) = 1 / n`) so that nothing divides by zero; `integral` stays 0, so an
        estimator `f / p` still weighs such samples by zero.

    **Fields:**

    - `func`: the tabulated values, shape `(n,)`.
    - `cdf`: the normalized cdf at the segment boundaries, shape `(n + 1,)`.
    - `integral`: `I = mean(func)`, the integral of the tabulated function over [0, 1).
    """

    func: Float[Array, " n"]
    cdf: Float[Array, " n+1"]
    integral: Float[Array, ""]

    def __init__(self, func: Float[Array, " n"]):
        """Build the distribution from tabulated nonnegative values (a 1D array, `n >= 1`).

        A negative or non-finite value raises a runtime error (`eqx.error_if`).
        """
        func = _check_table(func, "PiecewiseConstant1D")
        if func.ndim != 1 or func.shape[0] < 1:
            raise ValueError(
                f"PiecewiseConstant1D needs a nonempty 1D array of values; got shape {func.shape}."
            )
        self.func = func
        self.cdf = _cdf(_uniform_fallback(func))
        self.integral = jnp.mean(func)

    @classmethod
    def build(cls, values: Float[Array, " n"]) -> "PiecewiseConstant1D":
        """Build the distribution from tabulated nonnegative values; same as the constructor."""
        return cls(values)

    @property
    def size(self) -> int:
        """The number of segments `n`."""
        return self.func.shape[-1]

    def _density(self, index: Int[Array, "..."]) -> Float[Array, "..."]:
        """`f_i / I` with the uniform fallback for an all-zero table."""
        func = _uniform_fallback(self.func)
        return func[index] / jnp.mean(func)

    def sample(
        self, u: Float[Array, "..."]
    ) -> tuple[Float[Array, "..."], Float[Array, "..."], Int[Array, "..."]]:
        """Sample `x` in [0, 1) with density `p(x) = f_i / I`, by inverting the cdf.

        **Arguments:**

        - `u`: a uniform in [0, 1) (any shape).

        **Returns:**

        `(x, pdf, index)`: the sample, its density with respect to length on [0, 1),
        and the segment `i = floor(n x)` it lies in.
        """
        index = _find_interval(lambda i: self.cdf[i], self.size, u)
        du = _remap(u, self.cdf[index], self.cdf[index + 1])
        x = _below_one((index.astype(du.dtype) + du) / self.size)
        return x, self._density(index), index

    def pdf(self, x: Float[Array, "..."]) -> Float[Array, "..."]:
        """The density `p(x) = f_i / I` with `i = floor(n x)`, and 0 outside [0, 1].

        **Arguments:**

        - `x`: a point (any shape).

        **Returns:**

        The density with respect to length on [0, 1).
        """
        index = jnp.clip(jnp.floor(x * self.size).astype(jnp.int32), 0, self.size - 1)
        inside = (x >= 0) & (x <= 1)
        return jnp.where(inside, self._density(index), 0.0)

    def pmf(self, index: Int[Array, "..."]) -> Float[Array, "..."]:
        """The discrete probability `P(i) = f_i / sum_j f_j` of segment `index`.

        **Arguments:**

        - `index`: a segment index in [0, n) (any shape).

        **Returns:**

        The probability that `sample_discrete` returns `index`.
        """
        func = _uniform_fallback(self.func)
        return func[index] / jnp.sum(func)

    def sample_discrete(
        self, u: Float[Array, "..."]
    ) -> tuple[Int[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
        """Pick a segment with probability `P(i) = f_i / sum_j f_j`, and remap the uniform.

        The remapped uniform `(u - F_i) / (F_{i+1} - F_i)` is again uniform on [0, 1)
        and independent of the choice, so one uniform can pick a light and then sample
        a point on it.

        **Arguments:**

        - `u`: a uniform in [0, 1) (any shape).

        **Returns:**

        `(index, pmf, u_remapped)`.
        """
        index = _find_interval(lambda i: self.cdf[i], self.size, u)
        u_remapped = _remap(u, self.cdf[index], self.cdf[index + 1])
        return index, self.pmf(index), u_remapped


class PiecewiseConstant2D(eqx.Module):
    """A piecewise-constant density on [0, 1)^2 built from an `(nv, nu)` table.

    The value `f[j, i]` holds on the cell `x in [i / nu, (i + 1) / nu)`,
    `y in [j / nv, (j + 1) / nv)`; the density with respect to area on the unit square
    is `p(x, y) = f[j, i] / I` with `I = mean(f)` (`integral`). Sampling picks the row
    `y` from the marginal (the row means) with `u_1`, then `x` from that row's
    conditional with `u_0`, so `p = p_marginal(y) p_conditional(x | y)`.

    !!! note "Zero rows and all-zero tables"

        A zero row is never picked (its marginal probability is 0). An all-zero table
        falls back to the uniform density `p = 1`; `integral` stays 0.

    **Fields:**

    - `func`: the tabulated values, shape `(nv, nu)`.
    - `conditional_cdf`: each row's normalized cdf, shape `(nv, nu + 1)` (uniform for a
      zero row).
    - `marginal`: the `PiecewiseConstant1D` of the row means, over `y`.
    - `integral`: `I = mean(func)`.
    """

    func: Float[Array, "nv nu"]
    conditional_cdf: Float[Array, "nv nu+1"]
    marginal: PiecewiseConstant1D
    integral: Float[Array, ""]

    def __init__(self, func: Float[Array, "nv nu"]):
        """Build the distribution from a 2D table of nonnegative values (rows along `y`).

        A negative or non-finite value raises a runtime error (`eqx.error_if`).
        """
        func = _check_table(func, "PiecewiseConstant2D")
        if func.ndim != 2 or min(func.shape) < 1:
            raise ValueError(
                "PiecewiseConstant2D needs a nonempty 2D array of shape (nv, nu); "
                f"got {func.shape}."
            )
        self.func = func
        self.conditional_cdf = _cdf(_uniform_fallback(func))
        self.marginal = PiecewiseConstant1D(jnp.mean(func, axis=-1))
        self.integral = jnp.mean(func)

    @classmethod
    def build(cls, values: Float[Array, "nv nu"]) -> "PiecewiseConstant2D":
        """Build the distribution from a 2D table of nonnegative values; same as the constructor."""
        return cls(values)

    def _density(self, row: Int[Array, "..."], column: Int[Array, "..."]) -> Float[Array, "..."]:
        """`f[j, i] / I`, with the uniform fallback for an all-zero table."""
        empty = jnp.sum(self.func) <= 0
        func = jnp.where(empty, 1.0, self.func)
        return func[row, column] / jnp.mean(func)

    def sample(self, u: Float[Array, "... 2"]) -> tuple[Float[Array, "... 2"], Float[Array, "..."]]:
        """Sample a point of [0, 1)^2 with density `p(x, y) = f[j, i] / I`.

        **Arguments:**

        - `u`: uniforms in [0, 1)^2; `u[..., 1]` picks the row, `u[..., 0]` the column.

        **Returns:**

        `(p, pdf)`: the point `(x, y)` and its density with respect to area.
        """
        y, _, row = self.marginal.sample(u[..., 1])
        nu = self.func.shape[1]
        u0 = u[..., 0]
        column = _find_interval(lambda i: self.conditional_cdf[row, i], nu, u0)
        du = _remap(u0, self.conditional_cdf[row, column], self.conditional_cdf[row, column + 1])
        x = _below_one((column.astype(du.dtype) + du) / nu)
        return jnp.stack([x, y], axis=-1), self._density(row, column)

    def pdf(self, p: Float[Array, "... 2"]) -> Float[Array, "..."]:
        """The density `p(x, y) = f[j, i] / I` of the cell holding `p`, and 0 off the square.

        **Arguments:**

        - `p`: a point `(x, y)`.

        **Returns:**

        The density with respect to area on [0, 1)^2.
        """
        nv, nu = self.func.shape
        x, y = p[..., 0], p[..., 1]
        column = jnp.clip(jnp.floor(x * nu).astype(jnp.int32), 0, nu - 1)
        row = jnp.clip(jnp.floor(y * nv).astype(jnp.int32), 0, nv - 1)
        inside = (x >= 0) & (x <= 1) & (y >= 0) & (y <= 1)
        return jnp.where(inside, self._density(row, column), 0.0)

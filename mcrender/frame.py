"""Vectors, orthonormal frames and spherical coordinates.

Every function acts on the trailing axis of length 3 and broadcasts over any
leading axes, so it serves one direction or a batch alike.

The local shading frame has the normal along +z; ``cos_theta(w) = w_z``.
"""

import jax.numpy as jnp

from mcrender._typing import Array, Float


def dot(a: Float[Array, "... 3"], b: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """The inner product over the trailing axis, `a_x b_x + a_y b_y + a_z b_z`.

    Written out rather than as `sum(a * b, -1)`: a reduction may be vectorized
    in a different order for different batch shapes, which changes the last bit
    and would break the bitwise batch invariance of renders.
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def cross(a: Float[Array, "... 3"], b: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """The cross product over the trailing axis."""
    return jnp.cross(a, b)


def safe_sqrt(x: Float[Array, "..."]) -> Float[Array, "..."]:
    """`sqrt(max(x, 0))` with a finite gradient at and below zero (double-`where`)."""
    positive = x > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def safe_divide(x: Float[Array, "..."], y: Float[Array, "..."]) -> Float[Array, "..."]:
    """`x / y` where `y > 0`, else 0, with finite gradients (double-`where`)."""
    positive = y > 0
    return jnp.where(positive, x / jnp.where(positive, y, 1.0), 0.0)


def length(v: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Euclidean length, with a finite gradient at the zero vector."""
    return safe_sqrt(dot(v, v))


def safe_normalize(v: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """`v / |v|`, and the zero vector (with a zero gradient) for `v = 0`."""
    n2 = dot(v, v)[..., None]
    nonzero = n2 > 0
    return jnp.where(
        nonzero, v * jnp.where(nonzero, 1.0 / jnp.sqrt(jnp.where(nonzero, n2, 1.0)), 0.0), 0.0
    )


def reflect(w: Float[Array, "... 3"], n: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """Mirror `w` about the unit vector `n`: `2 (w.n) n - w` (both point away)."""
    return 2.0 * dot(w, n)[..., None] * n - w


def coordinate_system(
    n: Float[Array, "... 3"],
) -> tuple[Float[Array, "... 3"], Float[Array, "... 3"]]:
    """Two tangents `s, t` with `(s, t, n)` a right-handed orthonormal frame.

    The branchless construction of Duff et al. (2017), "Building an
    Orthonormal Basis, Revisited": continuous everywhere except across the
    plane n_z = 0's sign flip, and exact near n = -z (no division by 1 + n_z
    when n_z < 0).
    """
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = jnp.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    s = jnp.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=-1)
    t = jnp.stack([b, sign + y * y * a, -y], axis=-1)
    return s, t


def to_world(w_local: Float[Array, "... 3"], n: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """Express a direction given in the frame around `n` (n = +z) in world coordinates."""
    s, t = coordinate_system(n)
    return w_local[..., 0:1] * s + w_local[..., 1:2] * t + w_local[..., 2:3] * n


def to_local(w_world: Float[Array, "... 3"], n: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """Express a world direction in the frame around `n` (the inverse of `to_world`)."""
    s, t = coordinate_system(n)
    return jnp.stack([dot(w_world, s), dot(w_world, t), dot(w_world, n)], axis=-1)


def cos_theta(w: Float[Array, "... 3"]) -> Float[Array, "..."]:
    """Cosine of the polar angle in the local frame: `w_z`."""
    return w[..., 2]


def spherical_direction(
    theta: Float[Array, "..."], phi: Float[Array, "..."]
) -> Float[Array, "... 3"]:
    """The unit vector with polar angle `theta` from +z and azimuth `phi` from +x."""
    sin_theta = jnp.sin(theta)
    return jnp.stack([sin_theta * jnp.cos(phi), sin_theta * jnp.sin(phi), jnp.cos(theta)], axis=-1)


def spherical_angles(w: Float[Array, "... 3"]) -> tuple[Float[Array, "..."], Float[Array, "..."]]:
    """`(theta, phi)` of a unit vector, `theta` in [0, pi], `phi` in [0, 2 pi)."""
    theta = jnp.arccos(jnp.clip(w[..., 2], -1.0, 1.0))
    phi = jnp.arctan2(w[..., 1], w[..., 0])
    return theta, jnp.where(phi < 0, phi + 2 * jnp.pi, phi)

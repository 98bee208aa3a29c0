"""Robust spawn points: offset a ray origin off its surface against self-intersection."""

import jax.numpy as jnp
import numpy as np

from mcrender._typing import Array, Float
from mcrender.frame import dot

OFFSET_SCALE = 64 * float(np.finfo(np.float32).eps) / 2
"""`c` of `offset_ray_origin`: 64 units of float32 roundoff (`c = 2^-18 ≈ 3.8e-6`)."""


def offset_ray_origin(
    p: Float[Array, "*batch 3"],
    n_geom: Float[Array, "*batch 3"],
    w: Float[Array, "*batch 3"],
    scale: Float[Array, "*batch"] | float = 0.0,
) -> Float[Array, "*batch 3"]:
    """Move a surface point off its surface, to the side of `w`, along the geometric normal.

    Inspired by pbrt's `OffsetRayOrigin`: with a conservative bound on the
    absolute error of the computed point, `δ = c · max(|p_x| + |p_y| + |p_z|, scale)`,

        p' = p + sign(w · n) δ n / |n|_inf,      then each component rounded one
        float away from the surface,

    so the triangle `p` lies on cannot be hit again by a ray leaving `p'` along `w`.
    pbrt bounds the error of a barycentric interpolation by `γ_7 Σ |b_i p_i|`
    (`γ_7 ≈ 7 u`, `u = 2^-24`); the traversal's float32 watertight test adds an error
    of a few `u` times the sheared vertex magnitudes, which are below `|p'| + `
    triangle size. `c = OFFSET_SCALE = 64 u` covers both with margin, for points
    computed by interpolation or as `o + t d`. Offsetting along `n / |n|_inf` makes
    the component of largest normal direction move by exactly `δ`.

    !!! warning
        For a point near the origin on a triangle much larger than `|p|`, pass the
        triangle's largest absolute vertex coordinate as `scale` (the error of the
        test is relative to the vertices, not to `p`).

    **Arguments:**

    - `p`: surface points.
    - `n_geom`: geometric normals (any length, any orientation).
    - `w`: directions of the rays to spawn (outgoing, away from the surface).
    - `scale`: optional lower bound on the magnitude used for `δ`.

    **Returns:**

    The offset origins `p'`.
    """
    n_inf = jnp.max(jnp.abs(n_geom), axis=-1, keepdims=True)
    n_dir = n_geom / jnp.where(n_inf > 0, n_inf, 1.0)
    a = jnp.abs(p)
    magnitude = jnp.maximum(a[..., 0] + a[..., 1] + a[..., 2], scale)  # |p|_1, written out
    delta = OFFSET_SCALE * magnitude
    side = jnp.where(dot(w, n_geom) < 0, -1.0, 1.0)
    offset = (side * delta)[..., None] * n_dir
    moved = p + offset
    away = jnp.where(offset > 0, jnp.inf, jnp.where(offset < 0, -jnp.inf, moved))
    return jnp.nextafter(moved, away.astype(moved.dtype))

"""Watertight ray–triangle intersection (Woop, Benthin and Wald 2013), float32.

The ray is mapped to a frame in which it starts at the origin and runs along +z:
the axes are permuted so that `z` is the direction's largest component (`x, y`
swapped when that component is negative, which keeps the winding), and the
triangle is sheared,

    x' = (p - o)_kx - S_x (p - o)_kz,   y' = (p - o)_ky - S_y (p - o)_kz,
    z' = S_z (p - o)_kz,   S_x = d_kx / d_kz,  S_y = d_ky / d_kz,  S_z = 1 / d_kz.

The 2D edge functions `U = x'_c y'_b - y'_c x'_b` (and cyclic `V`, `W`) are the
unnormalized barycentrics of `a, b, c`; the ray hits when they share a sign, at
`t = (U z'_a + V z'_b + W z'_c) / (U + V + W)`.

Watertightness: a vertex's sheared coordinates depend only on the vertex and the
ray, so two triangles sharing an edge compute the same two points, and if the edge
function is evaluated in the same vertex order for both (here: lower vertex id
first, negated where needed) their values are exact negatives. Floating-point
contraction into fused multiply-adds (which XLA's CPU backend does) breaks
`fl(a b - c d) = -fl(c d - a b)` for a swapped order, hence the canonical order. A
value of exactly 0 counts as inside for both triangles (the tests use `>= 0` and
`<= 0`), so a ray through a shared edge or vertex hits at least one of them and
never slips through. The float64 fallback of the paper (re-evaluating zero edge
values in double precision) is not available in-kernel; without it a ray exactly on
an edge may report either neighbor, both at the same `t`.
"""

from typing import NamedTuple

import jax.numpy as jnp

from mcrender._typing import Array, Bool, Float, Int


class ShearedRay(NamedTuple):
    """Per-ray constants of the watertight test: axis permutation and shear."""

    kx: Int[Array, "..."]
    ky: Int[Array, "..."]
    kz: Int[Array, "..."]
    sx: Float[Array, "..."]
    sy: Float[Array, "..."]
    sz: Float[Array, "..."]


def shear_ray(dx, dy, dz) -> ShearedRay:
    """Permutation `kz = argmax |d_k|` (`kx, ky` cyclic, swapped if `d_kz < 0`) and shear."""
    ax, ay, az = jnp.abs(dx), jnp.abs(dy), jnp.abs(dz)
    kz = jnp.where((ax >= ay) & (ax >= az), 0, jnp.where(ay >= az, 1, 2))
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    d_kz = _pick(kz, dx, dy, dz)
    kx, ky = jnp.where(d_kz < 0, ky, kx), jnp.where(d_kz < 0, kx, ky)
    return ShearedRay(
        kx,
        ky,
        kz,
        _pick(kx, dx, dy, dz) / d_kz,
        _pick(ky, dx, dy, dz) / d_kz,
        1.0 / d_kz,
    )


def _pick(k: Int[Array, "..."], x, y, z):
    """Component `k` of `(x, y, z)`, elementwise."""
    return jnp.where(k == 0, x, jnp.where(k == 1, y, z))


def shear_points(ray: ShearedRay, px, py, pz, ox, oy, oz):
    """Sheared coordinates `(x', y', z')` of points `p` relative to origins `o`.

    The ray constants and `o` must have the rank of `p` (broadcastable axes of 1).
    """
    rx, ry, rz = px - ox, py - oy, pz - oz
    r_kz = _pick(ray.kz, rx, ry, rz)
    x = _pick(ray.kx, rx, ry, rz) - ray.sx * r_kz
    y = _pick(ray.ky, rx, ry, rz) - ray.sy * r_kz
    return x, y, ray.sz * r_kz


def _edge(px, py, qx, qy):
    """`g(P, Q) = x_Q y_P - y_Q x_P`: the one expression every edge function goes through."""
    return qx * py - qy * px


def edge_weights(x, y, flip: Bool[Array, "..."]):
    """Unnormalized barycentrics `(U, V, W)` of vertices `a, b, c` in canonical order.

    `x, y` are triples `(a, b, c)` of sheared coordinates, `a` the vertex of smallest
    id; `flip` says the id of `b` exceeds that of `c`. Each edge function
    `g(P, Q) = x_Q y_P - y_Q x_P` is evaluated lower id first, through one
    expression (so a fused multiply-add contracts the same product for both
    triangles of an edge): `W = g(a, b)`, `V = -g(a, c)`, `U = g(b, c)` or `-g(c, b)`
    when flipped.
    """
    xa, xb, xc = x
    ya, yb, yc = y
    w = _edge(xa, ya, xb, yb)
    v = -_edge(xa, ya, xc, yc)
    u_canon = _edge(
        jnp.where(flip, xc, xb),
        jnp.where(flip, yc, yb),
        jnp.where(flip, xb, xc),
        jnp.where(flip, yb, yc),
    )
    return jnp.where(flip, -u_canon, u_canon), v, w


def intersect_sheared(
    x, y, z, flip, t_max: Float[Array, "..."]
) -> tuple[Bool[Array, "..."], Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """Watertight hit test of sheared triangles; `t` in the open interval `(0, t_max)`.

    **Arguments:**

    - `x, y, z`: triples `(a, b, c)` of sheared vertex coordinates.
    - `flip`: canonical edge order flag (see `edge_weights`).
    - `t_max`: exclusive upper bound on the ray parameter.

    **Returns:**

    `(hit, t, b1, b2)`: `t` the ray parameter (`inf` where no hit) and `b1, b2` the
    barycentric weights of vertices `b` and `c`.
    """
    u, v, w = edge_weights(x, y, flip)
    inside = ((u >= 0) & (v >= 0) & (w >= 0)) | ((u <= 0) & (v <= 0) & (w <= 0))
    det = u + v + w
    t_scaled = u * z[0] + v * z[1] + w * z[2]
    inv_det = 1.0 / jnp.where(det == 0, 1.0, det)
    t = t_scaled * inv_det
    hit = inside & (det != 0) & (t > 0) & (t < t_max)
    return hit, jnp.where(hit, t, jnp.inf), v * inv_det, w * inv_det


def intersect_triangle(
    origin: Float[Array, "*batch 3"],
    direction: Float[Array, "*batch 3"],
    p0: Float[Array, "*batch 3"],
    p1: Float[Array, "*batch 3"],
    p2: Float[Array, "*batch 3"],
    t_max=jnp.inf,
):
    """Watertight intersection of rays with triangles (broadcasts over leading axes).

    Vertex order is taken as given (no canonical edge order across a mesh; the BVH
    traversal uses the canonical form). Hit point `p = (1 - u - v) p0 + u p1 + v p2`.

    **Arguments:**

    - `origin`, `direction`: the ray `o + t d`.
    - `p0, p1, p2`: triangle vertices.
    - `t_max`: exclusive upper bound on `t`.

    **Returns:**

    `(hit, t, u, v)`; `t = inf` where there is no hit.
    """
    origin, direction, p0, p1, p2 = jnp.broadcast_arrays(origin, direction, p0, p1, p2)
    ray = shear_ray(direction[..., 0], direction[..., 1], direction[..., 2])
    o = origin
    sheared = [
        shear_points(ray, p[..., 0], p[..., 1], p[..., 2], o[..., 0], o[..., 1], o[..., 2])
        for p in (p0, p1, p2)
    ]
    x, y, z = zip(*sheared, strict=True)
    flip = jnp.zeros(x[0].shape, dtype=bool)
    return intersect_sheared(x, y, z, flip, t_max)

r"""Radiosity: diffuse global illumination as a linear system over patches.

For a scene whose surfaces are all Lambertian (albedo `ρ`) and whose emitters are
diffuse (radiance `L_e`), the radiance leaving a point does not depend on the
direction. Cut the surfaces into small patches `i` of area `A_i` on which `L` is taken
constant; the rendering equation becomes the radiosity system

    L_i = L_e,i + ρ_i Σ_j F_ij L_j,        i.e.   L = (I - diag(ρ) F)^{-1} L_e,

per RGB channel, with the **form factor** from patch `i` to patch `j`, the fraction of
the power leaving `i` (diffusely) that arrives at `j`,

    F_ij = (1 / A_i) ∫_{A_i} ∫_{A_j} cos θ_i cos θ_j V(x, y) / (π r²) dA_y dA_x .

We work with **radiance** `L` throughout; the radiosity of the lecture is `B = π L`
(the system is the same, scaled by `π`). Form factors obey reciprocity,
`A_i F_ij = A_j F_ji`, and in a closed enclosure every row sums to one.

The pipeline, one function each:

1. `mesh_scene(scene, max_edge=...)` / `mesh_patches(vertices, faces, ...)`: every
   triangle is split `k` times 1-to-4 at its edge midpoints (the smallest `k` that
   brings its longest edge below `max_edge` and its area below `max_area`), keeping
   per patch the albedo, the emission and the source triangle. Only `Lambert`
   materials are accepted.
2. `form_factors(patches, key=..., method="pairs" | "hemisphere")`: Monte Carlo
   estimates of `F`, with visibility traced through the BVH of the source triangles.
3. `solve(F, ρ, L_e, method="direct" | "jacobi" | "gauss_seidel" | "shooting")`: a
   `RadiositySolution`; the direct solve keeps its LU factors, so `relight(L_e')`
   costs two triangular solves, not a refactorization.
4. `RadiosityIntegrator(patches, solution, interpolate=...)`: displays the patch
   radiances through the camera with `mcrender.render`.

**Finding the patch of a hit.** The `k`-fold midpoint subdivision of a triangle is its
regular grid of `n = 2^k` segments per edge. With the barycentrics `(b1, b2)` of a hit
(of vertices 1 and 2), `x = n b1`, `y = n b2`, the cell is `(i, j) = (⌊x⌋, ⌊y⌋)` and the
fractional parts decide between its "up" triangle (`fx + fy < 1`, corners
`(i, j), (i+1, j), (i, j+1)`) and its "down" triangle (corners `(i+1, j+1), (i, j+1),
(i+1, j)`). Patches of a triangle are stored in that canonical order (all up
triangles row by row, then all down triangles), so `Patches.locate` finds the patch
and the barycentrics inside it by arithmetic: no search, no second BVH, and rays are
traced against the few source triangles rather than the many patches.
"""

import dataclasses
import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from mcrender import geometry, rng, warp
from mcrender._typing import RGB, Array, Bool, Float, Int, PRNGKey, Scalar, Vec3
from mcrender._xla import filter_jit
from mcrender.bsdf import Lambert
from mcrender.frame import dot, to_world
from mcrender.integrators.base import AbstractIntegrator, Sampler

__all__ = [
    "FORM_FACTOR_METHODS",
    "SOLVE_METHODS",
    "Patches",
    "RadiosityIntegrator",
    "RadiositySolution",
    "form_factors",
    "mesh_patches",
    "mesh_scene",
    "residual_norm",
    "solve",
]

FORM_FACTOR_METHODS = ("pairs", "hemisphere")
SOLVE_METHODS = ("direct", "jacobi", "gauss_seidel", "shooting")

_SHADOW_EPSILON = 1e-4
"""Visibility segments stop at `1 - 1e-4` of their length (as `Scene.visible`)."""

_MAX_LEVEL = 10
"""At most 10 rounds of 1-to-4 splits (about a million patches) per triangle."""


# ----------------------------------------------------------------------------------
# Patches
# ----------------------------------------------------------------------------------


class Patches(eqx.Module):
    """Triangular patches subdividing the triangles of a scene, with their materials.

    Build with `mesh_scene` or `mesh_patches`. The patches of source triangle `t` are
    `triangle_first[t] + [0, 4^triangle_level[t])`, in the canonical order of the
    module docstring.

    **Fields:**

    - `corners`: `(N, 3, 3)` the corner positions of each patch (same winding as its
      source triangle).
    - `normals`: `(N, 3)` unit normals (the front side; patches are one-sided).
    - `areas`: `(N,)` patch areas.
    - `albedo`: `(N, 3)` Lambertian reflectance `ρ`.
    - `emission`: `(N, 3)` emitted radiance `L_e` (front side).
    - `triangle`: `(N,)` the source triangle of each patch.
    - `offset_scale`: `(N,)` the largest absolute vertex coordinate of the source
      triangle (the magnitude bounding the float error of ray tests against it).
    - `smooth_patch`, `smooth_weight`: `(N, 3, K)` for interpolated display: the radiance
      at corner `c` of patch `p` is `Σ_k smooth_weight[p, c, k] L[smooth_patch[p, c, k]]`,
      the area-weighted mean over the patches that share the corner's position and
      whose normals lie within the crease angle of `p`'s (weights sum to one).
    - `triangle_first`, `triangle_level`: `(F,)` int32 per source triangle.
    - `triangle_normals`: `(F, 3)` source triangle normals.
    - `bvh`: the BVH of the source triangles (visibility and hemisphere rays).
    """

    corners: Float[Array, "n 3 3"]
    normals: Float[Array, "n 3"]
    areas: Float[Array, " n"]
    albedo: Float[Array, "n 3"]
    emission: Float[Array, "n 3"]
    triangle: Int[Array, " n"]
    offset_scale: Float[Array, " n"]
    smooth_patch: Int[Array, "n 3 k"]
    smooth_weight: Float[Array, "n 3 k"]
    triangle_first: Int[Array, " f"]
    triangle_level: Int[Array, " f"]
    triangle_normals: Float[Array, "f 3"]
    bvh: geometry.BVH

    @property
    def num_patches(self) -> int:
        """`N`, the number of patches."""
        return self.corners.shape[0]

    @property
    def num_triangles(self) -> int:
        """`F`, the number of source triangles."""
        return self.triangle_first.shape[0]

    def locate(
        self, triangle_id: Int[Array, "*b"], uv: Float[Array, "*b 2"]
    ) -> tuple[Int[Array, "*b"], Float[Array, "*b 3"]]:
        """The patch holding a point of a source triangle, and its barycentrics there.

        With `n = 2^level`, `x = n b1`, `y = n b2`: cell `(⌊x⌋, ⌊y⌋)`, up triangle if
        `frac(x) + frac(y) < 1` (barycentrics `(1 - fx - fy, fx, fy)`), else down
        triangle (`(fx + fy - 1, 1 - fx, 1 - fy)`), indexed as in the module docstring.

        **Arguments:**

        - `triangle_id`: source triangles (clipped to `[0, F)`).
        - `uv`: barycentrics `(b1, b2)` of vertices 1 and 2 of the triangle.

        **Returns:**

        `(patch, weights)`: the patch index and the barycentrics of its 3 corners.
        """
        return _locate(self.triangle_first, self.triangle_level, triangle_id, uv)

    def corner_radiance(self, radiance: Float[Array, "n 3"]) -> Float[Array, "n 3 3"]:
        """Per-corner radiance for interpolated display (see `smooth_patch`)."""
        return jnp.sum(self.smooth_weight[..., None] * radiance[self.smooth_patch], axis=-2)


def _locate(first, level_of, triangle_id, uv):
    """`Patches.locate` on the per-triangle arrays alone (what jitted kernels carry)."""
    tri = jnp.clip(triangle_id, 0, first.shape[0] - 1)
    level = level_of[tri]
    n = jnp.left_shift(1, level)
    nf = n.astype(jnp.float32)
    x, y = uv[..., 0] * nf, uv[..., 1] * nf
    j = jnp.clip(jnp.floor(y).astype(jnp.int32), 0, n - 1)
    i = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, n - 1 - j)
    fx = x - i.astype(jnp.float32)
    fy = y - j.astype(jnp.float32)
    up = (fx + fy < 1.0) | (i + j == n - 1)
    row_up = j * n - (j * (j - 1)) // 2
    row_down = n * (n + 1) // 2 + j * (n - 1) - (j * (j - 1)) // 2
    local = jnp.where(up, row_up, row_down) + i
    w_up = jnp.stack([1.0 - fx - fy, fx, fy], axis=-1)
    w_down = jnp.stack([fx + fy - 1.0, 1.0 - fx, 1.0 - fy], axis=-1)
    weights = jnp.clip(jnp.where(up[..., None], w_up, w_down), 0.0, 1.0)
    return first[tri] + local, weights


@functools.cache
def _template(level: int) -> np.ndarray:
    """`(4^k, 3, 2)` corner barycentrics `(b1, b2)` of the `k`-fold midpoint split.

    `k` rounds of 1-to-4 midpoint splits give the regular grid of `n = 2^k` segments
    per edge; its cells are listed in the canonical order of `Patches.locate`.
    """
    n = 1 << level
    j_up = np.repeat(np.arange(n), n - np.arange(n))
    i_up = np.concatenate([np.arange(n - j) for j in range(n)])
    up = np.stack(
        [
            np.stack([i_up, j_up], -1),
            np.stack([i_up + 1, j_up], -1),
            np.stack([i_up, j_up + 1], -1),
        ],
        axis=1,
    )
    j_dn = np.repeat(np.arange(n - 1), n - 1 - np.arange(n - 1))
    i_dn = np.concatenate([np.arange(n - 1 - j) for j in range(n - 1)] + [np.zeros(0, int)])
    down = np.stack(
        [
            np.stack([i_dn + 1, j_dn + 1], -1),
            np.stack([i_dn, j_dn + 1], -1),
            np.stack([i_dn + 1, j_dn], -1),
        ],
        axis=1,
    )
    return np.concatenate([up, down]).astype(np.float64) / n


def _levels(v: np.ndarray, f: np.ndarray, max_edge, max_area) -> np.ndarray:
    """The number of 1-to-4 splits per triangle: edges `≤ max_edge`, area `≤ max_area`."""
    p = v[f]
    edges = np.linalg.norm(p[:, [1, 2, 0]] - p, axis=-1).max(axis=1)
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=-1)
    level = np.zeros(f.shape[0], np.int64)
    if max_edge is not None:
        if not max_edge > 0:
            raise ValueError(f"`max_edge` must be positive, got {max_edge!r}.")
        level = np.maximum(level, np.ceil(np.log2(np.maximum(edges / max_edge, 1.0)) - 1e-9))
    if max_area is not None:
        if not max_area > 0:
            raise ValueError(f"`max_area` must be positive, got {max_area!r}.")
        level = np.maximum(level, np.ceil(0.5 * np.log2(np.maximum(area / max_area, 1.0)) - 1e-9))
    level = level.astype(np.int64)
    if np.any(level > _MAX_LEVEL):
        raise ValueError(
            f"`max_edge`/`max_area` would split a triangle {int(level.max())} times "
            f"(4^{int(level.max())} patches); at most {_MAX_LEVEL} splits are allowed."
        )
    return level


def _smoothing(corners, normals, areas, crease_angle) -> tuple[np.ndarray, np.ndarray]:
    """`(smooth_patch, smooth_weight)`: corners welded by position, split at creases."""
    n = corners.shape[0]
    flat = corners.reshape(-1, 3)
    diagonal = float(np.linalg.norm(np.ptp(flat, axis=0))) or 1.0
    keys = np.round(flat / (1e-7 * diagonal)).astype(np.int64)
    _, group = np.unique(keys, axis=0, return_inverse=True)
    group = group.reshape(-1)
    order = np.argsort(group, kind="stable")
    counts = np.bincount(group)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.arange(order.size) - start[group[order]]
    table = np.full((counts.size, counts.max()), -1, np.int64)
    table[group[order], rank] = order
    members = table[group]  # (3n, K) corner ids sharing the position, -1 padded
    patch = np.where(members >= 0, members // 3, 0)
    own = np.repeat(np.arange(n), 3)
    cos = np.einsum("cd,ckd->ck", normals[own], normals[patch])
    weight = np.where((members >= 0) & (cos >= math.cos(math.radians(crease_angle))), 1.0, 0.0)
    weight = weight * areas[patch]
    weight = weight / weight.sum(axis=1, keepdims=True)
    k = members.shape[1]
    return patch.reshape(n, 3, k).astype(np.int32), weight.reshape(n, 3, k).astype(np.float32)


def mesh_patches(
    vertices,
    faces,
    albedo,
    emission=0.0,
    *,
    max_edge: float | None = None,
    max_area: float | None = None,
    crease_angle: float = 30.0,
    bvh: geometry.BVH | None = None,
    triangle_normals=None,
) -> Patches:
    """Split triangles into patches by repeated 1-to-4 midpoint subdivision (host, numpy).

    Triangle `t` is split `k_t` times, the smallest `k` with `longest edge / 2^k ≤
    max_edge` and `area / 4^k ≤ max_area` (either bound may be `None`), giving `4^k`
    congruent patches of area `A_t / 4^k`.

    **Arguments:**

    - `vertices`: `(V, 3)`; `faces`: `(F, 3)` (counterclockwise seen from the front).
    - `albedo`: `ρ` per triangle `(F, 3)`, or one value (`(3,)` or scalar) for all.
    - `emission`: `L_e` per triangle `(F, 3)`, or one value.
    - `max_edge`, `max_area`: the subdivision targets (both `None`: one patch per
      triangle).
    - `crease_angle`: in degrees; for interpolated display, corners are averaged over
      the patches at the same position whose normals differ by less than this.
    - `bvh`: the BVH of exactly these triangles (built when `None`).
    - `triangle_normals`: `(F, 3)` unit normals (computed from the winding when `None`).

    **Returns:**

    The `Patches`.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ValueError(
            f"`vertices` must have shape (V, 3) and `faces` (F, 3) with F >= 1, got "
            f"{v.shape} and {f.shape}."
        )
    num_tri = f.shape[0]
    rho = np.broadcast_to(np.asarray(albedo, np.float64), (num_tri, 3))
    le = np.broadcast_to(np.asarray(emission, np.float64), (num_tri, 3))
    p = v[f]
    cross = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    tri_area = 0.5 * np.linalg.norm(cross, axis=-1)
    if np.any(tri_area <= 0):
        raise ValueError(f"triangle {int(np.flatnonzero(tri_area <= 0)[0])} has zero area.")
    if triangle_normals is None:
        triangle_normals = cross / (2.0 * tri_area[:, None])
    tri_n = np.asarray(triangle_normals, np.float64)
    level = _levels(v, f, max_edge, max_area)
    count = 4**level
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    num = int(count.sum())
    corners = np.zeros((num, 3, 3))
    for k in np.unique(level):
        tris = np.flatnonzero(level == k)
        b = _template(int(k))  # (M, 3, 2)
        b0 = 1.0 - b[..., 0] - b[..., 1]
        pos = (
            b0[None, :, :, None] * p[tris, None, None, 0]
            + b[None, :, :, 0, None] * p[tris, None, None, 1]
            + b[None, :, :, 1, None] * p[tris, None, None, 2]
        )
        corners[first[tris][:, None] + np.arange(b.shape[0])[None, :]] = pos
    triangle = np.repeat(np.arange(num_tri), count)
    normals = tri_n[triangle]
    areas = tri_area[triangle] / count[triangle]
    smooth_patch, smooth_weight = _smoothing(corners, normals, areas, crease_angle)
    if bvh is None:
        bvh = geometry.build_bvh(v.astype(np.float32), f.astype(np.int32))
    scale = np.abs(p).max(axis=(1, 2))
    return Patches(
        corners=jnp.asarray(corners, jnp.float32),
        normals=jnp.asarray(normals, jnp.float32),
        areas=jnp.asarray(areas, jnp.float32),
        albedo=jnp.asarray(rho[triangle], jnp.float32),
        emission=jnp.asarray(le[triangle], jnp.float32),
        triangle=jnp.asarray(triangle, jnp.int32),
        offset_scale=jnp.asarray(scale[triangle], jnp.float32),
        smooth_patch=jnp.asarray(smooth_patch),
        smooth_weight=jnp.asarray(smooth_weight),
        triangle_first=jnp.asarray(first, jnp.int32),
        triangle_level=jnp.asarray(level, jnp.int32),
        triangle_normals=jnp.asarray(tri_n, jnp.float32),
        bvh=bvh,
    )


def mesh_scene(
    scene,
    *,
    max_edge: float | None = None,
    max_area: float | None = None,
    crease_angle: float = 30.0,
) -> Patches:
    """The patches of an all-diffuse scene (`mesh_patches` on its triangles).

    Each patch takes the albedo of its triangle's `Lambert` material and the material's
    emitted radiance; visibility uses the scene's own BVH.

    **Arguments:**

    - `scene`: a static `mcrender.scene.Scene` whose materials are all `Lambert`, lit
      only by emissive triangles (diffuse area lights).
    - `max_edge`, `max_area`, `crease_angle`: as in `mesh_patches`.

    **Returns:**

    The `Patches`. Raises `ValueError` for a non-Lambertian material (naming it), a
    moving mesh, or point lights or a sky (radiosity has no patch for them).
    """
    for k, bsdf in enumerate(scene.materials.bsdfs):
        if not isinstance(bsdf, Lambert):
            raise ValueError(
                f"{scene.source}: radiosity needs diffuse surfaces, but material {k} "
                f"({scene.materials.names[k]!r}) is a {type(bsdf).__name__}; only Lambert "
                "materials are supported."
            )
    if scene.moving or scene.bvh is None:
        raise ValueError(f"{scene.source}: radiosity needs a static scene (no moving meshes).")
    if scene.emitters.point is not None or scene.emitters.sky is not None:
        raise ValueError(
            f"{scene.source}: radiosity supports only diffuse area lights (emissive "
            "triangles); the scene has point lights or a sky."
        )
    albedo = np.stack([np.asarray(b.albedo, np.float64) for b in scene.materials.bsdfs])
    ids = np.asarray(scene.material_ids)
    return mesh_patches(
        np.asarray(scene.vertices),
        np.asarray(scene.faces),
        albedo[ids],
        np.asarray(scene.emission, np.float64)[ids],
        max_edge=max_edge,
        max_area=max_area,
        crease_angle=crease_angle,
        bvh=scene.bvh,
        triangle_normals=np.asarray(scene.geometric_normals, np.float64),
    )


# ----------------------------------------------------------------------------------
# Form factors
# ----------------------------------------------------------------------------------


def _point_on(corners: Float[Array, "*b 3 3"], u2: Float[Array, "*b 2"]) -> Float[Array, "*b 3"]:
    """A point uniform on each triangle (`warp.square_to_uniform_triangle`, pdf `1/A`)."""
    b = warp.square_to_uniform_triangle(u2)
    b0, b1 = b[..., 0:1], b[..., 1:2]
    return b0 * corners[..., 0, :] + b1 * corners[..., 1, :] + (1.0 - b0 - b1) * corners[..., 2, :]


@filter_jit
def _pairs_chunk(bvh, key, pair_id, ci, ni, si, cj, nj, sj, num_samples: int):
    """Per pair, the mean and mean square of `g = cos θ_i cos θ_j V / (π r²)` over samples.

    `pair_id` (C,) are the counters; the other arrays are the pairs' patch data.
    """
    s = jnp.arange(num_samples, dtype=jnp.uint32)
    u = rng.uniform(key, (pair_id[:, None], s[None, :]), 4)  # (C, S, 4)
    x = _point_on(ci[:, None], u[..., 0:2])
    y = _point_on(cj[:, None], u[..., 2:4])
    d = y - x
    r2 = dot(d, d)
    ok = r2 > 1e-30
    inv_r2 = 1.0 / jnp.where(ok, r2, 1.0)
    cos_i = dot(ni[:, None], d) * jnp.sqrt(inv_r2)  # cos θ_i
    cos_j = -dot(nj[:, None], d) * jnp.sqrt(inv_r2)
    front = ok & (cos_i > 0) & (cos_j > 0)
    origin = geometry.offset_ray_origin(x, ni[:, None], d, si[:, None])
    target = geometry.offset_ray_origin(y, nj[:, None], -d, sj[:, None])
    t_max = jnp.where(front, 1.0 - _SHADOW_EPSILON, 0.0)
    blocked = geometry.occluded(
        bvh, origin.reshape(-1, 3), (target - origin).reshape(-1, 3), t_max.reshape(-1)
    ).reshape(front.shape)
    g = jnp.where(front & ~blocked, cos_i * cos_j * inv_r2 / jnp.pi, 0.0)
    return jnp.mean(g, axis=1), jnp.mean(g * g, axis=1)


@filter_jit
def _hemisphere_chunk(patches_lookup, key, ray_id, ci, ni, si):
    """The patch whose front a cosine-distributed ray from a uniform point on `ci` hits first.

    Returns `(C,)` int32 patch ids, `-1` for a miss or a hit on a back side.
    """
    bvh, first, level, tri_normals = patches_lookup
    u = rng.uniform(key, ray_id, 4)
    x = _point_on(ci, u[..., 0:2])
    w = to_world(warp.square_to_cosine_hemisphere(u[..., 2:4]), ni)
    origin = geometry.offset_ray_origin(x, ni, w, si)
    hit = geometry.intersect(bvh, origin, w)
    tri = jnp.maximum(hit.prim, 0).astype(jnp.int32)
    front = (hit.prim >= 0) & (dot(w, tri_normals[tri]) < 0)
    patch, _ = _locate(first, level, tri, jnp.stack([hit.u, hit.v], axis=-1))
    return jnp.where(front, patch, -1)


def _pair_rows(k: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """`(i, j)`, `i < j`, of unordered pair number `k` (row-major upper triangle)."""
    b = 2 * n - 1
    i = np.floor((b - np.sqrt(np.maximum(b * b - 8.0 * k, 0.0))) / 2).astype(np.int64)
    start = lambda r: r * (2 * n - r - 1) // 2  # noqa: E731
    i = np.where(start(i) > k, i - 1, i)
    i = np.where(start(i + 1) <= k, i + 1, i)
    return i, k - start(i) + i + 1


def _pairs(patches: Patches, key, samples_per_pair: int, chunk_rays: int, with_stderr: bool):
    """Symmetrized pair estimator: each unordered pair once, `F_ji = A_i F_ij / A_j`."""
    n = patches.num_patches
    c, nrm, a, s = (
        np.asarray(patches.corners),
        np.asarray(patches.normals),
        np.asarray(patches.areas, np.float64),
        np.asarray(patches.offset_scale),
    )
    num_pairs = n * (n - 1) // 2
    chunk = max(1, chunk_rays // samples_per_pair)
    key = rng.stream(key, "form_factor_pairs")
    F = np.zeros((n, n), np.float32)
    var = np.zeros((n, n), np.float32) if with_stderr else None
    for k0 in range(0, num_pairs, chunk):
        k = np.arange(k0, k0 + chunk)
        valid = k < num_pairs
        i, j = _pair_rows(np.minimum(k, num_pairs - 1), n)
        i, j = np.where(valid, i, 0), np.where(valid, j, 0)  # padding: the pair (0, 0) traces
        # nothing (a patch sees none of itself: cos θ = 0), so a short last chunk is cheap.
        m1, m2 = _pairs_chunk(
            patches.bvh,
            key,
            jnp.asarray(k, jnp.uint32),
            c[i],
            nrm[i],
            s[i],
            c[j],
            nrm[j],
            s[j],
            samples_per_pair,
        )
        m1, m2 = np.asarray(m1, np.float64), np.asarray(m2, np.float64)
        v = np.maximum(m2 - m1 * m1, 0.0) / max(samples_per_pair - 1, 1)  # Var of the mean
        i, j, m1, v = i[valid], j[valid], m1[valid], v[valid]
        F[i, j], F[j, i] = a[j] * m1, a[i] * m1
        if with_stderr:
            var[i, j], var[j, i] = a[j] ** 2 * v, a[i] ** 2 * v
    return F, (np.sqrt(var) if with_stderr else None)


def _hemisphere(patches: Patches, key, rays_per_patch: int, chunk_rays: int, with_stderr: bool):
    """Cosine-distributed rays from uniform points on each patch, counted per patch hit."""
    n = patches.num_patches
    c, nrm, s = (
        np.asarray(patches.corners),
        np.asarray(patches.normals),
        np.asarray(patches.offset_scale),
    )
    lookup = (patches.bvh, patches.triangle_first, patches.triangle_level, patches.triangle_normals)
    key = rng.stream(key, "form_factor_hemisphere")
    total = n * rays_per_patch
    # A fixed chunk (padded) compiles once; a small job gets the next power of two instead.
    chunk = min(chunk_rays, 1 << max(total - 1, 1).bit_length())
    counts = np.zeros((n, n), np.int32)
    for q0 in range(0, total, chunk):
        q = np.minimum(np.arange(q0, q0 + chunk), total - 1)
        valid = np.arange(q0, q0 + chunk) < total
        i = q // rays_per_patch
        j = np.asarray(
            _hemisphere_chunk(lookup, key, jnp.asarray(q, jnp.uint32), c[i], nrm[i], s[i])
        )
        keep = valid & (j >= 0)
        lo, hi = int(i[0]), int(i[-1]) + 1
        flat = (i[keep] - lo) * n + j[keep]
        counts[lo:hi] += np.bincount(flat, minlength=(hi - lo) * n).reshape(hi - lo, n)
    F = (counts / np.float32(rays_per_patch)).astype(np.float32)
    return F, (np.sqrt(F * (1.0 - F) / rays_per_patch) if with_stderr else None)


def form_factors(
    scene_or_patches,
    *,
    key: PRNGKey,
    samples_per_pair: int = 16,
    rays_per_patch: int = 1024,
    method: str = "pairs",
    chunk_rays: int = 1 << 16,
    return_stderr: bool = False,
):
    r"""Monte Carlo form factors `F_ij` between all patches, visibility by ray casting.

    `F_ij = (1/A_i) ∫_{A_i} ∫_{A_j} cos θ_i cos θ_j V / (π r²) dA_j dA_i`, patches one-sided
    (only their front, the side of the normal, emits and receives). Two unbiased estimators:

    - `"pairs"`: for each pair, `samples_per_pair` point pairs `x ∈ A_i`, `y ∈ A_j`,
      each uniform (area pdf `1/A`): `F_ij ≈ A_j · mean[cos θ_i cos θ_j V(x, y) / (π r²)]`,
      `V` from `geometry.occluded` on the segment between the offset end points. The
      kernel is symmetric, so each unordered pair is estimated once and
      `F_ji = A_i F_ij / A_j`: **reciprocity holds exactly**, at half the rays.
      `N(N-1)/2` pairs, chunked (`chunk_rays` rays per jitted call; one compile per
      BVH and chunk shape, whatever `N`).
    - `"hemisphere"`: for each patch, `rays_per_patch` rays from uniform points on `A_i`
      in cosine-distributed directions (pdf `cos θ / π`, solid angle); `F_ij ≈` the
      fraction whose closest hit is the front of patch `j` (a Bernoulli mean, unbiased
      for `F_ij`). `O(N · rays)`; in a closed enclosure each row sums to exactly 1.

    !!! warning
        The pair estimator has **infinite variance** for patches that share an edge at
        a dihedral angle below 180° (the kernel grows like `1/r²` at the edge: the
        second moment diverges although the mean is finite). Its mean still converges,
        but slowly (like `n^{-1/3}`), typically from below, and its sample standard
        error is unreliable there; a rare sample near the edge can push a row sum far
        above 1 (4.2 in the 968-patch Cornell box at 16 samples per pair), so that the
        spectral radius of `diag(ρ) F` exceeds 1 and the iterative solvers diverge.
        The hemisphere estimator is bounded (`0 ≤ F ≤ 1`, rows `≤ 1`): prefer it for
        scenes with corners.

    !!! note
        In float32 about one hemisphere ray in a million is lost: a point sampled on a
        patch edge shared with a perpendicular wall can escape through that wall's
        plane, and a ray through an edge shared by two triangles may report the
        neighbor's back face (a tie). Rows of a closed enclosure then sum to
        `1 - lost / rays_per_patch`.

    **Arguments:**

    - `scene_or_patches`: `Patches`, or a `Scene` (meshed with `mesh_scene(scene)`, one
      patch per triangle).
    - `key`: a `jax.random` key; the estimate depends only on it (not on chunking).
    - `samples_per_pair`: point pairs per patch pair (`"pairs"`).
    - `rays_per_patch`: rays per patch (`"hemisphere"`).
    - `method`: `"pairs"` or `"hemisphere"`.
    - `chunk_rays`: rays traced per jitted call (bounds the working memory).
    - `return_stderr`: also return the standard error of each entry.

    **Returns:**

    `F`, a `(N, N)` float32 array (`F[i, j]` from `i` to `j`), or `(F, stderr)`. The
    hemisphere standard error is the plug-in binomial `sqrt(F (1 - F) / rays)`.
    """
    patches = scene_or_patches
    if not isinstance(patches, Patches):
        patches = mesh_scene(scene_or_patches)
    if method not in FORM_FACTOR_METHODS:
        raise ValueError(f"`method` must be one of {FORM_FACTOR_METHODS}, got {method!r}.")
    if method == "pairs":
        if not isinstance(samples_per_pair, int) or samples_per_pair < 1:
            raise ValueError(f"`samples_per_pair` must be a positive int, got {samples_per_pair}.")
        if patches.num_patches < 2:
            F = np.zeros((patches.num_patches,) * 2, np.float32)
            se = F if return_stderr else None
        else:
            F, se = _pairs(patches, key, samples_per_pair, chunk_rays, return_stderr)
    else:
        if not isinstance(rays_per_patch, int) or rays_per_patch < 1:
            raise ValueError(f"`rays_per_patch` must be a positive int, got {rays_per_patch}.")
        F, se = _hemisphere(patches, key, rays_per_patch, chunk_rays, return_stderr)
    return (jnp.asarray(F), jnp.asarray(se)) if return_stderr else jnp.asarray(F)


# ----------------------------------------------------------------------------------
# Solving L = L_e + diag(ρ) F L
# ----------------------------------------------------------------------------------


def residual_norm(F, albedo, emission, radiance) -> Scalar:
    """`‖L_e - (I - diag(ρ) F) L‖₂`, the Frobenius norm over patches and channels."""
    r = emission - radiance + albedo * (F @ radiance)
    return jnp.sqrt(jnp.sum(r * r))


class RadiositySolution(eqx.Module):
    """The patch radiances `L = (I - diag(ρ) F)^{-1} L_e`, and how they were found.

    **Fields:**

    - `radiance`: `(N, 3)` the solution `L`.
    - `emission`: `(N, 3)` the `L_e` it solves for.
    - `albedo`: `(N, 3)` `ρ`; `form_factors`: `(N, N)` `F`.
    - `lu`, `pivots`: the per-channel LU factors of `I - diag(ρ_c) F` (`(3, N, N)`,
      `(3, N)`), kept by the direct method (`None` otherwise).
    - `history`: `(iterations + 1,)` residual norms `‖L_e - (I - diag(ρ) F) L^(k)‖₂` of the
      iterates, `L^(0) = 0` (iterative methods; `None` for the direct one).
    - `method`, `iterations`, `tol`: the settings (static).
    """

    radiance: Float[Array, "n 3"]
    emission: Float[Array, "n 3"]
    albedo: Float[Array, "n 3"]
    form_factors: Float[Array, "n n"]
    lu: Float[Array, "3 n n"] | None
    pivots: Int[Array, "3 n"] | None
    history: Float[Array, " k"] | None
    areas: Float[Array, " n"] | None
    method: str = eqx.field(static=True)
    iterations: int = eqx.field(static=True)
    tol: float = eqx.field(static=True)

    def relight(self, emission: Float[Array, "n 3"]) -> "RadiositySolution":
        """The solution for new emitted radiances `L_e'`, reusing the work done.

        Direct: `L' = U^{-1} L^{-1} P L_e'` per channel from the kept LU factors (two
        triangular solves, `O(N²)`, no refactorization). Iterative: the same iteration
        is rerun on the new right-hand side.

        **Arguments:**

        - `emission`: `(N, 3)` the new `L_e` (e.g. a different light color, or a wall
          made emissive).

        **Returns:**

        A `RadiositySolution` for `L_e'`.
        """
        emission = jnp.asarray(emission, jnp.float32)
        if emission.shape != self.emission.shape:
            raise ValueError(
                f"`emission` must have the shape {self.emission.shape} of the patches' "
                f"emission (one RGB radiance per patch), got {emission.shape}."
            )
        if self.method == "direct":
            return dataclasses.replace(
                self, radiance=_lu_solve(self.lu, self.pivots, emission), emission=emission
            )
        return solve(
            self.form_factors,
            self.albedo,
            emission,
            method=self.method,
            iterations=self.iterations,
            tol=self.tol,
            areas=self.areas,
        )

    @property
    def iterations_to_tol(self) -> int | None:
        """The first iteration whose relative residual is below `tol` (`None`: not reached)."""
        if self.history is None:
            return None
        h = np.asarray(self.history, np.float32)
        below = np.flatnonzero(h <= np.float32(self.tol) * h[0])  # as in the iteration
        return int(below[0]) if below.size else None


@jax.jit
def _lu_factor(F, albedo):
    """Per channel `lu_factor(I - diag(ρ_c) F)` (a loop of 3: faster than a batched LU)."""
    eye = jnp.eye(F.shape[0], dtype=F.dtype)
    factors = [jsl.lu_factor(eye - albedo[:, c, None] * F) for c in range(3)]
    return jnp.stack([f[0] for f in factors]), jnp.stack([f[1] for f in factors])


@jax.jit
def _lu_solve(lu, pivots, emission):
    """Per channel `L_c = lu_solve(LU_c, L_e,c)`: two triangular solves each."""
    return jnp.stack([jsl.lu_solve((lu[c], pivots[c]), emission[:, c]) for c in range(3)], axis=1)


def _iterate(step, state, radiance_of, residual_of, emission, iterations, tol):
    """Run `iterations` steps of `step`, freezing once the relative residual is `≤ tol`."""
    scale = jnp.sqrt(jnp.sum(emission * emission))

    def body(state, _):
        res = residual_of(state)
        done = res <= tol * scale
        new = step(state)
        state = jax.tree.map(lambda a, b: jnp.where(done, a, b), state, new)
        return state, res

    state, history = jax.lax.scan(body, state, None, length=iterations)
    return radiance_of(state), jnp.concatenate([history, residual_of(state)[None]])


@functools.partial(jax.jit, static_argnames="iterations")
def _jacobi(F, albedo, emission, iterations: int, tol):
    """Jacobi: `L^(k+1) = L_e + diag(ρ) F L^(k)`."""
    step = lambda L: emission + albedo * (F @ L)  # noqa: E731
    residual = lambda L: residual_norm(F, albedo, emission, L)  # noqa: E731
    return _iterate(
        step, jnp.zeros_like(emission), lambda L: L, residual, emission, iterations, tol
    )


@functools.partial(jax.jit, static_argnames="iterations")
def _gauss_seidel(F, albedo, emission, iterations: int, tol):
    """Gauss–Seidel: `(I - D - T_lower) L^(k+1) = L_e + T_upper L^(k)` per channel."""
    eye = jnp.eye(F.shape[0], dtype=F.dtype)
    T = [albedo[:, c, None] * F for c in range(3)]
    lower = [jnp.tril(eye - t) for t in T]
    upper = [jnp.triu(t, 1) for t in T]

    def step(L):
        return jnp.stack(
            [
                jsl.solve_triangular(lower[c], emission[:, c] + upper[c] @ L[:, c], lower=True)
                for c in range(3)
            ],
            axis=1,
        )

    residual = lambda L: residual_norm(F, albedo, emission, L)  # noqa: E731
    return _iterate(
        step, jnp.zeros_like(emission), lambda L: L, residual, emission, iterations, tol
    )


@functools.partial(jax.jit, static_argnames="iterations")
def _shooting(F, albedo, emission, areas, iterations: int, tol):
    """Progressive refinement (Southwell): shoot the patch of largest unshot power.

    State `(L, ΔL)` with the invariant `ΔL = L_e - (I - diag(ρ) F) L` (the unshot
    radiance is the residual), from `L = 0`, `ΔL = L_e`. A shot from `i` adds
    `ΔL_i` to `L_i` and `ρ_j F_ji ΔL_i` to every `ΔL_j`, then `ΔL_i ← ρ_i F_ii ΔL_i`.
    A shot costs `O(N)`; the residual norm recorded is `‖ΔL‖₂`, kept by the invariant.
    """

    def step(state):
        L, dL = state
        i = jnp.argmax(areas * jnp.sum(jnp.abs(dL), axis=1))
        shot = dL[i]
        gathered = albedo * F[:, i][:, None] * shot[None, :]
        L = L.at[i].add(shot)
        dL = (dL + gathered).at[i].add(-shot)
        return L, dL

    unshot = lambda state: jnp.sqrt(jnp.sum(state[1] * state[1]))  # noqa: E731
    state = (jnp.zeros_like(emission), emission)
    return _iterate(step, state, lambda s: s[0], unshot, emission, iterations, tol)


def solve(
    F: Float[Array, "n n"],
    albedo: Float[Array, "n 3"],
    emission: Float[Array, "n 3"],
    *,
    method: str = "direct",
    iterations: int = 100,
    tol: float = 0.0,
    areas: Float[Array, " n"] | None = None,
) -> RadiositySolution:
    r"""Solve the radiosity system `L = L_e + diag(ρ) F L` per RGB channel.

    `L` is radiance (radiosity `B = π L`). With `0 ≤ ρ < 1` and rows of `F` summing
    to at most 1, `‖diag(ρ) F‖_∞ < 1`: the system is well conditioned and every
    iteration below converges.

    - `"direct"`: LU factorization of `I - diag(ρ_c) F` per channel
      (`jax.scipy.linalg.lu_factor`), kept in the solution for `relight`.
    - `"jacobi"`: `L^(k+1) = L_e + diag(ρ) F L^(k)` (the Neumann series: iterate `k`
      has the light of `k - 1` bounces); one `O(N²)` matrix product per iteration.
    - `"gauss_seidel"`: sweeps in patch order using the updated values at once, one
      `O(N²)` triangular solve per iteration.
    - `"shooting"`: progressive refinement; an iteration is one *shot* (`O(N)`) from the
      patch of largest unshot power `A_i Σ_c ΔL_i,c` (`A_i = 1` without `areas`).

    Iterations start at `L^(0) = 0`; the residual history is recorded, and iterates stop
    changing once `‖residual‖ ≤ tol ‖L_e‖` (`tol = 0`: run them all). Differentiable in
    `ρ`, `F` and `L_e` (bounded `scan`, no while loop).

    **Arguments:**

    - `F`: `(N, N)` form factors; `albedo`: `(N, 3)` `ρ`; `emission`: `(N, 3)` `L_e`.
    - `method`: one of `SOLVE_METHODS`.
    - `iterations`: iterations (shots for `"shooting"`).
    - `tol`: relative residual at which iterates freeze.
    - `areas`: `(N,)` patch areas (the shooting order).

    **Returns:**

    A `RadiositySolution`.
    """
    if method not in SOLVE_METHODS:
        raise ValueError(f"`method` must be one of {SOLVE_METHODS}, got {method!r}.")
    F = jnp.asarray(F, jnp.float32)
    n = F.shape[0]
    albedo = jnp.broadcast_to(jnp.asarray(albedo, jnp.float32), (n, 3))
    emission = jnp.broadcast_to(jnp.asarray(emission, jnp.float32), (n, 3))
    if F.shape != (n, n):
        raise ValueError(f"`F` must be a square (N, N) matrix, got shape {F.shape}.")
    if method != "direct" and (not isinstance(iterations, int) or iterations < 1):
        raise ValueError(f"`iterations` must be a positive int, got {iterations!r}.")
    area = None if areas is None else jnp.asarray(areas, jnp.float32)
    lu = pivots = history = None
    if method == "direct":
        lu, pivots = _lu_factor(F, albedo)
        radiance = _lu_solve(lu, pivots, emission)
    elif method == "jacobi":
        radiance, history = _jacobi(F, albedo, emission, iterations, tol)
    elif method == "gauss_seidel":
        radiance, history = _gauss_seidel(F, albedo, emission, iterations, tol)
    else:
        shoot_area = jnp.ones(n, jnp.float32) if area is None else area
        radiance, history = _shooting(F, albedo, emission, shoot_area, iterations, tol)
    return RadiositySolution(
        radiance=radiance,
        emission=emission,
        albedo=albedo,
        form_factors=F,
        lu=lu,
        pivots=pivots,
        history=history,
        areas=area,
        method=method,
        iterations=int(iterations),
        tol=float(tol),
    )


# ----------------------------------------------------------------------------------
# Display
# ----------------------------------------------------------------------------------


class RadiosityIntegrator(AbstractIntegrator):
    """Shows a radiosity solution through the camera: the radiance of the patch hit.

    A camera ray's closest hit `(triangle, b1, b2)` in the scene is mapped to its patch
    by `Patches.locate` (arithmetic on the barycentrics, module docstring). Flat: the
    patch's `L`. Interpolated: the patch's corner radiances (area-weighted means of the
    patches sharing each corner, split at creases) blended with the barycentrics
    inside the patch (Gouraud shading of the radiosity mesh). The back of a patch, and
    a miss, return 0 (patches are one-sided). The value is deterministic given the
    hit; the pixel average is over the film position only (antialiasing).

    `interpolate` is a traced boolean rather than a static field: both displays cost
    the same few gathers, and one compiled render then serves both (compiling a
    render is seconds, evaluating the flag is nothing).

    **Arguments:**

    - `patches`: the `Patches` of the scene that will be rendered.
    - `solution`: a `RadiositySolution` or an `(N, 3)` radiance array.
    - `interpolate`: flat (`False`) or interpolated (`True`) display.
    """

    patch_radiance: Float[Array, "n 3"]
    corner_radiance: Float[Array, "n 3 3"]
    triangle_first: Int[Array, " f"]
    triangle_level: Int[Array, " f"]
    interpolate: Bool[Array, ""]

    def __init__(self, patches: Patches, solution, *, interpolate: bool = False):
        radiance = solution.radiance if isinstance(solution, RadiositySolution) else solution
        radiance = jnp.asarray(radiance, jnp.float32)
        if radiance.shape != (patches.num_patches, 3):
            raise ValueError(
                f"the radiance must have shape ({patches.num_patches}, 3), one RGB value per "
                f"patch, got {radiance.shape}."
            )
        self.patch_radiance = radiance
        self.corner_radiance = patches.corner_radiance(radiance)
        self.triangle_first = patches.triangle_first
        self.triangle_level = patches.triangle_level
        self.interpolate = jnp.asarray(interpolate, bool)

    def radiance(
        self, scene, origin: Vec3, direction: Vec3, time: Scalar, sampler: Sampler
    ) -> tuple[RGB, dict]:
        """`L` of the patch at the closest hit (0 on a miss or a patch's back side)."""
        if scene.num_triangles != self.triangle_first.shape[0]:
            raise ValueError(
                f"the scene has {scene.num_triangles} triangles but the radiosity patches "
                f"were made from {self.triangle_first.shape[0]}; mesh this scene."
            )
        si = scene.intersect(origin, direction, time)
        patch, w = _locate(self.triangle_first, self.triangle_level, si.triangle_id, si.uv)
        corners = self.corner_radiance[patch]
        smooth = w[0] * corners[0] + w[1] * corners[1] + w[2] * corners[2]
        value = jnp.where(self.interpolate, smooth, self.patch_radiance[patch])
        front = si.hit & (dot(si.wo, si.geometric_normal) > 0)
        return jnp.where(front, value, 0.0), {"hit": si.hit, "patch": jnp.where(si.hit, patch, -1)}

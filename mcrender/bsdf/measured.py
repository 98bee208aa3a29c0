"""Measured isotropic BRDFs tabulated in Rusinkiewicz's half/difference angles; MERL I/O.

**The table.** An isotropic BRDF is a function of three angles of the half vector
`h = normalize(wi + wo)` and of the "difference" vector `d` (`wi` seen in a frame
where `h` is the pole): `theta_h`, `theta_d` and `phi_d` (Rusinkiewicz 1998). The
table `f[i, j, k, c]` (RGB last) holds `f_r` at the nodes

    theta_h = (i / n_h)^2 pi / 2,   theta_d = (j / n_d) pi / 2,   phi_d = (k / n_phi) pi

so the continuous table coordinates of a pair of directions are

    x_h = n_h sqrt(theta_h / (pi/2)),  x_d = n_d theta_d / (pi/2),  x_phi = n_phi (phi_d mod pi)/pi

and `eval` interpolates trilinearly in `(x_h, x_d, x_phi)`: clamped at the last node in
`x_h` and `x_d`, periodic (period pi) in `phi_d`. The non-linear `theta_h` axis
spends the resolution on the specular peak, as the MERL database does (Matusik et
al. 2003, "A Data-Driven Reflectance Model": 90 x 90 x 180 nodes). Entries below
zero or non-finite mean "not measured" and are clamped to 0.

**Why half/difference angles** rather than a `f[theta_i][theta_o][phi_d]` table:
one layout serves the MERL data and tabulated models alike, the `sqrt` axis resolves
the specular peak (which an `(theta_i, theta_o)` grid smears across cells at every
`theta_o`), and reciprocity holds exactly (below) where a `(theta_i, theta_o)` table
is reciprocal only if it happens to be symmetric.

- **Reciprocity: exact by construction.** Swapping `wi` and `wo` keeps `h`,
  `theta_h` and `theta_d` and shifts `phi_d` by pi, which the table identifies
  (`is_reciprocal = True`). A non-reciprocal BRDF cannot be represented.
- **Energy:** whatever the table holds; `directional_albedo` returns the tabulated
  estimate `int f cos dw_i` (the midpoint rule on the equal-area sampling grid,
  interpolated linearly in `theta_o`).
- **Sampling.** For `n_o` nodes `theta_o,j = (j + 1/2) pi / (2 n_o)` (with
  `phi_o = 0`), a piecewise-constant 2D distribution over `(x, y)` in [0, 1)^2 whose
  cells have masses proportional to `mean_rgb(f) cos theta_i` at the cell centers,
  plus a 2 % defensive uniform component (so the pdf is positive wherever `f` may
  be). `(x, y)` maps to the hemisphere by the *equal-area* map `q(x, y)`: Shirley and
  Chiu's concentric square-to-disk map, then the Lambert lift
  `(d sqrt(2 - |d|^2), 1 - |d|^2)`, so `dw = 2 pi dx dy` and every cell covers the
  same solid angle (no pole singularity, unlike a `(theta, phi)` grid). `u[0]` picks
  one of the two nodes around `theta_o` with the linear interpolation weights
  `w_j(theta_o)`, `u[1:3]` warps, and the result is rotated by `phi_o`. The pdf of
  `wi`, with respect to **solid angle**, is the mixture of the two nodes' densities,
  each divided by the Jacobian `2 pi`:

      pdf(wi) = sum_j w_j(theta_o) p_j(q^-1(R(-phi_o) wi)) / (2 pi).

  All nodes' distributions live in *one* `warp.PiecewiseConstant2D` with
  `n_o n_y` rows, each node's block normalized to the same mass, so that the
  marginal cdf of block `j` spans exactly `[j / n_o, (j + 1) / n_o)`: drawing the row
  uniform as `(j + u) / n_o` samples node `j`'s distribution in O(log) time without
  gathering a table per sample.

**MERL binary format** (`read_merl`, `write_merl`): three little-endian int32
`(n_h, n_d, n_phi) = (90, 90, 180)`, then `3 n_h n_d n_phi` little-endian float64:
the red, green and blue blocks, each in C order `[theta_h][theta_d][phi_d]`, scaled
by `(1 / 1500, 1.15 / 1500, 1.66 / 1500)`; negative entries are unmeasured.
"""

import functools
import os
from collections.abc import Callable
from typing import ClassVar, final

import jax
import jax.numpy as jnp
import numpy as np

from mcrender import warp
from mcrender._typing import RGB, Array, Float, Scalar, Vec3
from mcrender.bsdf.base import RADIANCE, AbstractBSDF, BSDFSample, TransportMode, _sampled, _upper
from mcrender.frame import dot, safe_normalize, safe_sqrt, spherical_direction
from mcrender.warp import PiecewiseConstant2D

__all__ = [
    "MERL_RESOLUTION",
    "MERL_SCALE",
    "Measured",
    "half_diff_angles",
    "half_diff_to_directions",
    "read_merl",
    "tabulate_merl",
    "write_merl",
]

MERL_RESOLUTION = (90, 90, 180)
"""`(n_theta_h, n_theta_d, n_phi_d)` of the MERL database."""

MERL_SCALE = (1.0 / 1500.0, 1.15 / 1500.0, 1.66 / 1500.0)
"""The per-channel factors from the stored numbers to `f_r` (red, green, blue)."""

_HALF_PI = 0.5 * np.pi
_DEFENSIVE = 0.02  # Fraction of uniform-solid-angle sampling mixed into each node.


# --------------------------------------------------------------------------- angles


def half_diff_angles(
    wi: Float[Array, "... 3"], wo: Float[Array, "... 3"]
) -> tuple[Float[Array, "..."], Float[Array, "..."], Float[Array, "..."], Float[Array, "..."]]:
    """Rusinkiewicz's half/difference angles `(theta_h, phi_h, theta_d, phi_d)`.

    `h = normalize(wi + wo)` has polar angles `(theta_h, phi_h)`; `d` is `wi` rotated
    by `-phi_h` about the normal and then by `-theta_h` about the binormal (0, 1, 0),
    with polar angles `(theta_d, phi_d)` (the MERL reference code's convention).
    Polar angles are computed as `atan2(sin, cos)`, which keeps `theta_h` accurate
    near 0 in float32, where the MERL table is densest.

    **Arguments:**

    - `wi`, `wo`: unit directions in the local frame (normal +z).

    **Returns:**

    `(theta_h, phi_h, theta_d, phi_d)` in radians; `phi` in (-pi, pi].
    """
    h = safe_normalize(wi + wo)
    hx, hy, hz = h[..., 0], h[..., 1], h[..., 2]
    sin_h = safe_sqrt(hx * hx + hy * hy)
    theta_h = jnp.arctan2(sin_h, hz)
    phi_h = jnp.arctan2(hy, hx)
    has_azimuth = sin_h > 0
    cos_phi = jnp.where(has_azimuth, hx / jnp.where(has_azimuth, sin_h, 1.0), 1.0)
    sin_phi = jnp.where(has_azimuth, hy / jnp.where(has_azimuth, sin_h, 1.0), 0.0)
    x = wi[..., 0] * cos_phi + wi[..., 1] * sin_phi
    y = wi[..., 1] * cos_phi - wi[..., 0] * sin_phi
    z = wi[..., 2]
    dx = x * hz - z * sin_h
    dz = z * hz + x * sin_h
    theta_d = jnp.arctan2(safe_sqrt(dx * dx + y * y), dz)
    phi_d = jnp.arctan2(y, dx)
    return theta_h, phi_h, theta_d, phi_d


def half_diff_to_directions(
    theta_h: Float[Array, "..."],
    theta_d: Float[Array, "..."],
    phi_d: Float[Array, "..."],
    phi_h: Float[Array, "..."] | float = 0.0,
) -> tuple[Float[Array, "... 3"], Float[Array, "... 3"]]:
    """The directions `(wi, wo)` with the given half/difference angles (inverse of the above).

    `wi` is `d = spherical_direction(theta_d, phi_d)` rotated by `theta_h` about the
    binormal and by `phi_h` about the normal; `wo = 2 (wi . h) h - wi`.

    **Arguments:**

    - `theta_h`, `theta_d`, `phi_d`: the angles (radians, broadcastable).
    - `phi_h`: the azimuth of `h` (irrelevant for isotropic BRDFs); default 0.

    **Returns:**

    `(wi, wo)`, unit vectors (possibly below the surface).
    """
    d = spherical_direction(theta_d, phi_d)
    cos_h, sin_h = jnp.cos(theta_h), jnp.sin(theta_h)
    x = d[..., 0] * cos_h + d[..., 2] * sin_h
    z = d[..., 2] * cos_h - d[..., 0] * sin_h
    cos_p, sin_p = jnp.cos(phi_h), jnp.sin(phi_h)
    wi = jnp.stack([x * cos_p - d[..., 1] * sin_p, x * sin_p + d[..., 1] * cos_p, z], axis=-1)
    h = jnp.stack(
        [
            sin_h * cos_p * jnp.ones_like(z),
            sin_h * sin_p * jnp.ones_like(z),
            cos_h * jnp.ones_like(z),
        ],
        axis=-1,
    )
    wo = 2.0 * dot(wi, h)[..., None] * h - wi
    return wi, wo


def _node_angles(
    resolution: tuple[int, int, int],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Node angles: `theta_h = (i/n_h)^2 pi/2`, `theta_d = (j/n_d) pi/2`, `phi_d = (k/n_phi) pi`."""
    n_h, n_d, n_phi = resolution
    theta_h = (np.arange(n_h) / n_h) ** 2 * _HALF_PI
    theta_d = np.arange(n_d) / n_d * _HALF_PI
    phi_d = np.arange(n_phi) / n_phi * np.pi
    return np.meshgrid(theta_h, theta_d, phi_d, indexing="ij")


# --------------------------------------------------------------------------- interpolation


def _axis(x: Scalar, n: int) -> tuple[Array, Scalar]:
    """Clamped linear interpolation on nodes `0..n-1`: `([i0, i0 + 1], weight of i0 + 1)`."""
    x = jnp.clip(x, 0.0, n - 1.0)
    i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, max(n - 2, 0))
    return jnp.stack([i0, jnp.minimum(i0 + 1, n - 1)]), x - i0


def _periodic_axis(x: Scalar, n: int) -> tuple[Array, Scalar]:
    """Periodic linear interpolation on nodes `0..n-1` (node `n` is node 0)."""
    floor = jnp.floor(x)
    i0 = jnp.mod(floor.astype(jnp.int32), n)
    return jnp.stack([i0, jnp.mod(i0 + 1, n)]), x - floor


def _lookup(table: Float[Array, "nh nd nphi 3"], wi: Vec3, wo: Vec3) -> RGB:
    """Trilinear interpolation of the table at the half/difference angles of `(wi, wo)`."""
    n_h, n_d, n_phi = table.shape[:3]
    theta_h, _, theta_d, phi_d = half_diff_angles(wi, wo)
    ih, wh = _axis(n_h * safe_sqrt(theta_h / _HALF_PI), n_h)
    id_, wd = _axis(n_d * theta_d / _HALF_PI, n_d)
    ip, wp = _periodic_axis(n_phi * jnp.mod(phi_d, jnp.pi) / jnp.pi, n_phi)
    corners = table[ih[:, None, None], id_[None, :, None], ip[None, None, :]]  # (2, 2, 2, 3)
    weights = (
        jnp.stack([1.0 - wh, wh])[:, None, None]
        * jnp.stack([1.0 - wd, wd])[None, :, None]
        * jnp.stack([1.0 - wp, wp])[None, None, :]
    )
    return jnp.sum(corners * weights[..., None], axis=(0, 1, 2))


# --------------------------------------------------------------------------- sampling tables


def _square_to_hemisphere(p: Float[Array, "... 2"]) -> Float[Array, "... 3"]:
    """The equal-area map `q`: concentric disk, then `(d sqrt(2 - |d|^2), 1 - |d|^2)`.

    Uniform points of the square become uniform directions (`dw = 2 pi dx dy`).
    """
    d = warp.square_to_uniform_disk_concentric(p)
    r2 = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])[..., None]
    return jnp.concatenate([d * safe_sqrt(2.0 - r2), 1.0 - r2], axis=-1)


def _hemisphere_to_square(w: Float[Array, "... 3"]) -> Float[Array, "... 2"]:
    """The inverse of `_square_to_hemisphere`: `d = w_xy / sqrt(1 + w_z)`, then the square."""
    scale = 1.0 / jnp.sqrt(1.0 + jnp.clip(w[..., 2:3], 0.0, 1.0))
    return warp.uniform_disk_concentric_to_square(w[..., 0:2] * scale)


def _azimuth(w: Vec3) -> tuple[Scalar, Scalar]:
    """`(cos phi, sin phi)` of a direction's azimuth, `(1, 0)` on the pole."""
    r = safe_sqrt(w[0] * w[0] + w[1] * w[1])
    ok = r > 0
    r = jnp.where(ok, r, 1.0)
    return jnp.where(ok, w[0] / r, 1.0), jnp.where(ok, w[1] / r, 0.0)


def _rotate_z(w: Vec3, cos_phi: Scalar, sin_phi: Scalar) -> Vec3:
    """Rotate `w` about the normal by the angle with the given cosine and sine."""
    return jnp.stack(
        [w[0] * cos_phi - w[1] * sin_phi, w[0] * sin_phi + w[1] * cos_phi, w[2]], axis=-1
    )


def _theta_o_nodes(wo: Vec3, n_o: int) -> tuple[Array, Scalar]:
    """The two nodes `theta_o,j = (j + 1/2) pi / (2 n_o)` around `theta_o`; the upper's weight."""
    theta_o = jnp.arctan2(safe_sqrt(wo[0] * wo[0] + wo[1] * wo[1]), wo[2])
    return _axis(theta_o / _HALF_PI * n_o - 0.5, n_o)


@functools.partial(jax.jit, static_argnums=1)
def _build_sampling(
    table: Float[Array, "nh nd nphi 3"], resolution: tuple[int, int, int]
) -> tuple[PiecewiseConstant2D, Float[Array, "n_o 3"]]:
    """The stacked per-`theta_o` distributions (see the module docstring) and node albedos."""
    n_o, n_y, n_x = resolution
    theta_o = (jnp.arange(n_o) + 0.5) / n_o * _HALF_PI
    wo = jnp.stack([jnp.sin(theta_o), jnp.zeros_like(theta_o), jnp.cos(theta_o)], axis=-1)
    y, x = jnp.meshgrid((jnp.arange(n_y) + 0.5) / n_y, (jnp.arange(n_x) + 0.5) / n_x, indexing="ij")
    wi = _square_to_hemisphere(jnp.stack([x, y], axis=-1))  # (n_y, n_x, 3), cell centers
    f = jax.vmap(lambda o: jax.vmap(jax.vmap(lambda w: _lookup(table, w, o)))(wi))(wo)
    f_cos = f * jnp.maximum(wi[..., 2], 0.0)[None, :, :, None]  # (n_o, n_y, n_x, 3)
    albedo = jnp.sum(f_cos, axis=(1, 2)) * (2.0 * jnp.pi / (n_x * n_y))  # midpoint rule
    lum = jnp.mean(f_cos, axis=-1)  # (n_o, n_y, n_x)
    mean = jnp.mean(lum, axis=(1, 2), keepdims=True)
    lum = jnp.where(mean > 0, (lum + _DEFENSIVE * mean) / jnp.where(mean > 0, mean, 1.0), 1.0)
    return PiecewiseConstant2D(lum.reshape(n_o * n_y, n_x)), albedo


# --------------------------------------------------------------------------- the BSDF


@final
class Measured(AbstractBSDF):
    """A tabulated isotropic BRDF in half/difference angles (MERL's layout), importance sampled.

    `f(wi, wo)` is the trilinear interpolation of `table` at
    `(n_h sqrt(theta_h / (pi/2)), n_d theta_d / (pi/2), n_phi (phi_d mod pi) / pi)`,
    0 unless both directions are above the surface; see the module docstring for the
    sampling distribution and its solid-angle pdf.

    **Arguments:**

    - `table`: `f_r` at the nodes, shape `(n_h, n_d, n_phi, 3)`; negative or
      non-finite entries (unmeasured) become 0. `read_merl` and `tabulate_merl`
      produce such tables.
    - `sampling_resolution`: `(n_o, n_y, n_x)`, the number of `theta_o` nodes and the
      equal-area grid of each node's sampling distribution (keyword-only; default
      `(16, 64, 64)`; `n_o >= 2`).
    - `scale`: a factor on every value (keyword-only; default 1): the differentiable
      knob of a measured material (`f = scale * table(...)`). The sampling distribution
      does not depend on it (it is the normalized table).
    """

    table: Float[Array, "nh nd nphi 3"]
    sampler: PiecewiseConstant2D
    albedo_nodes: Float[Array, "n_o 3"]
    scale: Float[Array, ""]

    is_delta: ClassVar[bool] = False
    is_reciprocal: ClassVar[bool] = True
    two_sided: ClassVar[bool] = True
    parameter_domains: ClassVar[dict[str, str]] = {"scale": "scale"}

    def __init__(
        self, table, *, sampling_resolution: tuple[int, int, int] = (16, 64, 64), scale=1.0
    ):
        table = jnp.asarray(table, dtype=float)
        if table.ndim != 4 or table.shape[-1] != 3 or min(table.shape[:3]) < 2:
            raise ValueError(
                "`table` must have shape (n_theta_h, n_theta_d, n_phi_d, 3) with at least "
                f"2 nodes per angle; got {table.shape}."
            )
        n_o, n_y, n_x = (int(n) for n in sampling_resolution)
        if n_o < 2 or n_y < 1 or n_x < 1:
            raise ValueError(
                "`sampling_resolution` must be (n_o >= 2, n_y >= 1, n_x >= 1); got "
                f"{sampling_resolution}."
            )
        self.table = jnp.where(table >= 0, table, 0.0)  # NaN >= 0 is False: unmeasured -> 0.
        self.sampler, self.albedo_nodes = _build_sampling(self.table, (n_o, n_y, n_x))
        self.scale = jnp.asarray(scale, jnp.float32)
        if not isinstance(self.scale, jax.core.Tracer) and not (
            self.scale.shape == () and np.isfinite(self.scale) and self.scale >= 0
        ):
            raise ValueError(f"`scale` must be a finite scalar >= 0, got {scale!r}.")

    @classmethod
    def from_merl(cls, path: str | os.PathLike, **kwargs) -> "Measured":
        """Read a MERL binary file (`read_merl`) into a `Measured` BSDF.

        **Arguments:**

        - `path`: the `.binary` file.
        - `**kwargs`: passed to the constructor (`sampling_resolution`).

        **Returns:**

        The `Measured` BSDF.
        """
        return cls(read_merl(path), **kwargs)

    @property
    def _num_nodes(self) -> int:
        """`n_o`, the number of `theta_o` nodes of the sampling distribution."""
        return self.albedo_nodes.shape[0]

    def eval(self, wi: Vec3, wo: Vec3) -> RGB:
        """Trilinear interpolation of the table at `(theta_h, theta_d, phi_d)`; 0 off support."""
        return jnp.where(_upper(wi, wo), self.scale * _lookup(self.table, wi, wo), 0.0)

    def _node_pdf(self, node: Array, p: Float[Array, "2"]) -> Scalar:
        """Density on the square of node `node`'s distribution (its block of the stack)."""
        return self.sampler.pdf(jnp.stack([p[0], (node + p[1]) / self._num_nodes]))

    def pdf(self, wi: Vec3, wo: Vec3) -> Scalar:
        """`sum_j w_j(theta_o) p_j(q^-1(R(-phi_o) wi)) / (2 pi)` (solid angle); 0 off support."""
        cos_o, sin_o = _azimuth(wo)
        p = _hemisphere_to_square(_rotate_z(wi, cos_o, -sin_o))
        nodes, upper = _theta_o_nodes(wo, self._num_nodes)
        density = (1.0 - upper) * self._node_pdf(nodes[0], p) + upper * self._node_pdf(nodes[1], p)
        return jnp.where(_upper(wi, wo), density / (2.0 * jnp.pi), 0.0)

    def sample(self, u: Float[Array, "3"], wo: Vec3, mode: TransportMode = RADIANCE) -> BSDFSample:
        """`u[0]` picks a `theta_o` node, `u[1:3]` samples its table; weight `f cos / pdf`."""
        n_o = self._num_nodes
        nodes, upper = _theta_o_nodes(wo, n_o)
        node = jnp.where(u[0] < upper, nodes[1], nodes[0])
        p, _ = self.sampler.sample(jnp.stack([u[1], (node + u[2]) / n_o]))
        y = jnp.clip(p[1] * n_o - node, 0.0, 1.0)  # back to the node's own square
        cos_o, sin_o = _azimuth(wo)
        wi = _rotate_z(_square_to_hemisphere(jnp.stack([p[0], y])), cos_o, sin_o)
        return _sampled(self, wi, wo, self.pdf(wi, wo), mode)

    def directional_albedo(self, wo: Vec3) -> RGB:
        """Tabulated estimate of `int f cos dw_i`, linear in `theta_o` between the nodes."""
        nodes, upper = _theta_o_nodes(wo, self._num_nodes)
        albedo = (1.0 - upper) * self.albedo_nodes[nodes[0]] + upper * self.albedo_nodes[nodes[1]]
        return jnp.where(wo[2] > 0, self.scale * albedo, 0.0)


# --------------------------------------------------------------------------- MERL files


@jax.jit
def _eval_pairs(bsdf: AbstractBSDF, wi: Float[Array, "n 3"], wo: Float[Array, "n 3"]):
    """`bsdf.eval` over a batch of pairs (jitted once per BSDF class and batch shape)."""
    return jax.vmap(bsdf.eval)(wi, wo)


def tabulate_merl(
    f: AbstractBSDF | Callable[[Vec3, Vec3], RGB],
    resolution: tuple[int, int, int] = MERL_RESOLUTION,
) -> np.ndarray:
    """Tabulate a BRDF at the half/difference nodes of the MERL layout.

    `table[i, j, k] = f(wi, wo)` for the directions with `theta_h = (i/n_h)^2 pi/2`,
    `theta_d = (j/n_d) pi/2`, `phi_d = (k/n_phi) pi` (and `phi_h = 0`); nodes where a
    direction lies below the surface are marked unmeasured (-1), as in MERL files.

    **Arguments:**

    - `f`: a BSDF (its `eval` is used) or a per-sample function `f(wi, wo) -> RGB`.
    - `resolution`: `(n_h, n_d, n_phi)`; default MERL's `(90, 90, 180)`.

    **Returns:**

    A float64 numpy array of shape `resolution + (3,)`.
    """
    wi, wo = half_diff_to_directions(*(jnp.asarray(a) for a in _node_angles(resolution)))
    wi, wo = wi.reshape(-1, 3), wo.reshape(-1, 3)
    if isinstance(f, AbstractBSDF):
        values = _eval_pairs(f, wi, wo)
    else:
        values = jax.jit(jax.vmap(f))(wi, wo)
    values = np.asarray(values, dtype=np.float64).reshape(*resolution, 3)
    below = (np.asarray(wi[:, 2]) <= 0) | (np.asarray(wo[:, 2]) <= 0)
    return np.where(below.reshape(resolution)[..., None], -1.0, values)


def write_merl(path: str | os.PathLike, table: Float[np.ndarray, "nh nd nphi 3"]) -> None:
    """Write a half/difference table as a MERL binary file.

    Header: `(n_h, n_d, n_phi)` as little-endian int32; then the red, green and blue
    blocks (C order `[theta_h][theta_d][phi_d]`) as little-endian float64, each
    divided by its `MERL_SCALE` factor. Negative or non-finite entries are written
    as -1 (unmeasured).

    **Arguments:**

    - `path`: the file to write.
    - `table`: `f_r` at the nodes, shape `(n_h, n_d, n_phi, 3)`.
    """
    table = np.asarray(table, dtype=np.float64)
    if table.ndim != 4 or table.shape[-1] != 3:
        raise ValueError(f"`table` must have shape (n_h, n_d, n_phi, 3); got {table.shape}.")
    raw = np.moveaxis(table, -1, 0) / np.asarray(MERL_SCALE)[:, None, None, None]
    raw = np.where(np.isfinite(raw) & (raw >= 0), raw, -1.0)
    with open(path, "wb") as file:
        file.write(np.asarray(table.shape[:3], dtype="<i4").tobytes())
        file.write(raw.astype("<f8").tobytes())


def read_merl(path: str | os.PathLike) -> np.ndarray:
    """Read a MERL binary BRDF file into a half/difference table.

    The inverse of `write_merl`: the three int32 dimensions, then the scaled float64
    RGB blocks; unmeasured (negative) entries become 0. MERL's own files are
    90 x 90 x 180; other resolutions follow the same node mapping.

    **Arguments:**

    - `path`: the `.binary` file.

    **Returns:**

    `f_r` at the nodes, a float64 numpy array of shape `(n_h, n_d, n_phi, 3)`.

    **Raises:**

    `ValueError` naming the file if the header is not three positive dimensions or
    the file size does not match them (truncated or corrupt file).
    """
    with open(path, "rb") as file:
        data = file.read()
    if len(data) < 12:
        raise ValueError(
            f"{os.fspath(path)!r} is not a MERL BRDF file: {len(data)} bytes, "
            "fewer than the 12-byte header."
        )
    dims = tuple(int(n) for n in np.frombuffer(data[:12], dtype="<i4"))
    if min(dims) <= 0:
        raise ValueError(
            f"{os.fspath(path)!r} is not a MERL BRDF file: its header gives dimensions {dims}."
        )
    expected = 12 + 3 * 8 * dims[0] * dims[1] * dims[2]
    if len(data) != expected:
        raise ValueError(
            f"{os.fspath(path)!r} is truncated or corrupt: the header {dims} needs "
            f"{expected} bytes, the file has {len(data)}."
        )
    raw = np.frombuffer(data, dtype="<f8", offset=12).reshape(3, *dims)
    values = raw * np.asarray(MERL_SCALE)[:, None, None, None]
    values = np.where(raw >= 0, values, 0.0)
    return np.ascontiguousarray(np.moveaxis(values, 0, -1))

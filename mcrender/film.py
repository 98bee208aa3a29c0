r"""The film: pixel filters, camera samples, and the accumulation of samples and splats.

**The measurement.** Pixel `q` (center `c_q`) of the image measures

    I_q = ∫ h_q(p) L(ray(p)) dp,      h_q(p) = h(p - c_q) / ∫ h,

the radiance `L` arriving through raster position `p` weighted by the normalized
pixel filter `h` (box, tent or truncated Gaussian, `AbstractFilter`). Two kinds of
estimate reach the film:

- **Camera-sample values.** Sample `s` of pixel `q` draws `p ~ h_q` (filter importance
  sampling: the weight `h_q / pdf` is 1), jittered on a √N × √N grid when N is a
  square (`Strata`), plus a lens point and a time (`camera_sample`); the integrator
  returns one sample of `L` along the ray, and `I_q ≈ (1/N) Σ_s L_s` (unbiased).
- **Splats.** An estimator that reaches the camera from the scene (light tracing,
  BDPT's `t = 1`) produces contributions `C` at arbitrary raster positions `p`, each an
  estimate of the *whole image* through the camera's importance `W_e` (normalized over
  the film, `mcrender.camera`): pixel `q` receives `num_pixels · h_q(p) C`. One light
  path is traced per pixel slot and sample index, so each sample index `s` is a batch
  of `num_pixels` independent light paths and its splat image

      S_{s,q} = (num_pixels / num_pixels) Σ_{paths j of batch s} Σ_k h_q(p_{jk}) C_{jk}

  is an unbiased estimate of `I_q` on its own (`splat_image`).

**Samples and their variance.** The film's per-sample value of pixel `q` is the
camera-sample value plus the splat image of the same sample index, `v_{s,q} = L_{s,q} +
S_{s,q}` (BDPT has both): the `N` values of a pixel are independent (each batch has its
own light paths), so their mean is the estimate and their sample variance, divided by
`N`, its variance, for every kind of estimator alike (the *batch-means* method for
splats: a pixel's splats within one batch are correlated, across batches they are
not). `_Accumulator` adds them in sample order in float64 on the host, and each
batch's splats are summed in a fixed order (pixel slot, then vertex; `np.bincount`), so
the image is bitwise independent of the chunking and of the number of devices.

Splats outside the filter's reach of every pixel, or with a non-finite position or
value, are dropped and counted (`RenderResult.dropped_splats`), as non-finite camera
samples are (`nonfinite`).
"""

import abc
import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtri

from mcrender._typing import Array, Float, Scalar, UInt32, Vec2
from mcrender._xla import materialize
from mcrender.integrators.base import CameraSample, Sampler

__all__ = [
    "FILTERS",
    "AbstractFilter",
    "BoxFilter",
    "GaussianFilter",
    "Strata",
    "TentFilter",
    "AOVS",
    "camera_sample",
    "check_aovs",
    "first_hit_aovs",
    "film_position",
    "make_filter",
    "splat_image",
    "splat_image_traced",
    "tent",
]


# ----------------------------------------------------------------------------------
# Pixel filters
# ----------------------------------------------------------------------------------


class AbstractFilter(eqx.Module):
    """A separable pixel filter `h(x, y) = h1(x) h1(y)` of radius `r` (pixels), `h ≥ 0`.

    `sample(u)` draws an offset from the pixel center with density `h / ∫ h` (so camera
    samples carry weight 1); `eval(offset)` is `h` itself, for splats.
    """

    name: ClassVar[str]

    @property
    @abc.abstractmethod
    def radius(self) -> float:
        """The half-width `r` of the support `[-r, r]²`, in pixels."""

    @abc.abstractmethod
    def eval_1d(self, x: Float[Array, "..."], xp=jnp) -> Float[Array, "..."]:
        """`h1(x)`, zero for `|x| ≥ r` (`xp`: `jax.numpy`, or `numpy` on the host)."""

    @abc.abstractmethod
    def sample_1d(self, u: Float[Array, "..."]) -> Float[Array, "..."]:
        """An offset `x ∈ (-r, r)` with density `h1 / ∫ h1`, by the inverse CDF of `u`."""

    @abc.abstractmethod
    def integral_1d(self) -> float:
        """`∫ h1`; the 2D filter integrates to its square."""

    def eval(self, offset: Float[Array, "... 2"], xp=jnp) -> Float[Array, "..."]:
        """`h(offset) = h1(x) h1(y)`."""
        return self.eval_1d(offset[..., 0], xp) * self.eval_1d(offset[..., 1], xp)

    def normalized(self, offset: Float[Array, "... 2"], xp=jnp) -> Float[Array, "..."]:
        """`h(offset) / ∫ h`, the density the camera samples are drawn from."""
        return self.eval(offset, xp) / self.integral_1d() ** 2

    def pixel_position(self, u: Vec2) -> Vec2:
        """A raster position relative to the pixel's corner: `0.5 + sample(u)` per axis."""
        return 0.5 + self.sample_1d(u)

    @property
    def reach(self) -> int:
        """Pixels per axis a splat can reach: `⌈2 r⌉` (1 for the box of radius 1/2)."""
        return max(1, math.ceil(2.0 * self.radius - 1e-9))


class BoxFilter(AbstractFilter):
    """The box `h1(x) = 1` for `|x| < 1/2`: each sample counts for its own pixel only."""

    name: ClassVar[str] = "box"

    @property
    def radius(self) -> float:
        return 0.5

    def eval_1d(self, x, xp=jnp):
        return xp.where((x >= -0.5) & (x < 0.5), 1.0, 0.0)

    def sample_1d(self, u):
        return u - 0.5

    def integral_1d(self) -> float:
        return 1.0

    def pixel_position(self, u: Vec2) -> Vec2:
        """`u` itself: uniform over the pixel `[0, 1)²` (bitwise, no round trip)."""
        return u


def tent(u):
    """Warp `u ∈ [0, 1)` to the tent density `1 - |x|` on (-1, 1) (inverse CDF)."""
    return jnp.where(u < 0.5, jnp.sqrt(2.0 * u) - 1.0, 1.0 - jnp.sqrt(2.0 - 2.0 * u))


class TentFilter(AbstractFilter):
    """The tent `h1(x) = 1 - |x|` for `|x| < 1` (radius one pixel), `∫ h1 = 1`."""

    name: ClassVar[str] = "tent"

    @property
    def radius(self) -> float:
        return 1.0

    def eval_1d(self, x, xp=jnp):
        return xp.maximum(1.0 - xp.abs(x), 0.0)

    def sample_1d(self, u):
        return tent(u)

    def integral_1d(self) -> float:
        return 1.0


class GaussianFilter(AbstractFilter):
    """The truncated Gaussian `h1(x) = exp(-x² / 2σ²)` for `|x| < r` (σ = 0.5, r = 1.5).

    Truncated, not shifted to zero at `r` (pbrt's form): the density is then exactly a
    truncated normal, sampled by its inverse CDF, so camera samples keep weight 1. The
    step at the edge is `exp(-r²/2σ²) = 1.1 %` of the peak.
    """

    name: ClassVar[str] = "gaussian"
    sigma: float = eqx.field(static=True, default=0.5)
    half_width: float = eqx.field(static=True, default=1.5)

    @property
    def radius(self) -> float:
        return self.half_width

    def eval_1d(self, x, xp=jnp):
        inside = xp.abs(x) < self.half_width
        return xp.where(inside, xp.exp(-0.5 * (x / self.sigma) ** 2), 0.0)

    def _tail(self) -> float:
        """`Φ(-r / σ)`, the normal mass beyond the truncation on one side."""
        return 0.5 * math.erfc(self.half_width / (self.sigma * math.sqrt(2.0)))

    def sample_1d(self, u):
        edge = self._tail()
        x = self.sigma * ndtri(edge + u * (1.0 - 2.0 * edge))
        return jnp.clip(x, -self.half_width, self.half_width)

    def integral_1d(self) -> float:
        return self.sigma * math.sqrt(2.0 * math.pi) * (1.0 - 2.0 * self._tail())


FILTERS = ("box", "tent", "gaussian")
"""The pixel filters `render(..., pixel_filter=...)` accepts by name."""


def make_filter(pixel_filter: "str | AbstractFilter") -> AbstractFilter:
    """The filter named `pixel_filter` (one of `FILTERS`), or the filter itself."""
    if isinstance(pixel_filter, AbstractFilter):
        return pixel_filter
    by_name = {"box": BoxFilter, "tent": TentFilter, "gaussian": GaussianFilter}
    if pixel_filter not in by_name:
        raise ValueError(
            f"`pixel_filter` must be one of {FILTERS} or an AbstractFilter, got {pixel_filter!r}."
        )
    return by_name[pixel_filter]()


# ----------------------------------------------------------------------------------
# Camera samples
# ----------------------------------------------------------------------------------


class Strata(eqx.Module):
    """The jitter grid of a render: `n × n` strata visited in a shuffled order.

    Sample `s` of a pixel goes to stratum `(b + a s) mod n²`, with `b` a random
    offset per pixel and `a` coprime to `n²` (near `0.618 n²`, so consecutive
    samples land far apart). Over all `n²` samples every stratum is used once;
    and since `b` is uniform, *each* sample is uniform over the pixel on its own,
    so the image after any number of samples (a progressive snapshot) is
    unbiased too. Traced integers: renders at different spp share compiled code.
    """

    n: UInt32[Array, ""]
    step: UInt32[Array, ""]

    @staticmethod
    def for_spp(spp: int) -> "Strata":
        """`n = √spp` when spp is a square (else 1: no stratification) and the step `a`."""
        n = math.isqrt(spp)
        n = n if n * n == spp else 1
        count = n * n
        step = max(1, round(0.6180339887 * count))
        while math.gcd(step, count) != 1:
            step += 1
        return Strata(n=jnp.uint32(n), step=jnp.uint32(step % count if count > 1 else 0))


def film_position(u, sample, offset, strata: Strata, pixel_filter="box"):
    """The raster position, relative to the pixel's corner, of camera sample `sample`.

    `u` jitters the sample inside its stratum `(offset + a·sample) mod n²` (see
    `Strata`); the filter's warp then maps the stratified square to its density
    (`[0, 1)²` itself for the box).
    """
    count = strata.n * strata.n
    stratum = (offset + strata.step * sample) % count
    cell = jnp.stack([stratum % strata.n, stratum // strata.n]).astype(jnp.float32)
    u = (cell + u) / strata.n.astype(jnp.float32)
    return make_filter(pixel_filter).pixel_position(u)


def camera_sample(
    scene, key, pixel: UInt32[Array, ""], sample: UInt32[Array, ""], strata: Strata, pixel_filter
) -> CameraSample:
    """The camera ray of sample `sample` of pixel `pixel`, and its random numbers.

    Film position from the filter (stratified), lens point and time from the streams
    `"film"`, `"lens"`, `"time"`; the stratum offset from `"strata"` (per pixel).
    """
    width, _ = scene.camera.resolution
    raw = Sampler(key=key, pixel=pixel, sample=sample)  # no anchor: materialized together
    offset, u_film, u_lens, u_time = materialize(
        (
            raw.per_pixel("strata", 1)[0],
            raw.uniforms("film", 2),
            raw.uniforms("lens", 2),
            raw.uniforms("time", 1)[0],
        ),
        scene.faces,
    )
    offset = (offset * (strata.n * strata.n).astype(jnp.float32)).astype(jnp.uint32)
    u = film_position(u_film, sample, offset, strata, pixel_filter)
    xy = jnp.stack([(pixel % width).astype(jnp.float32), (pixel // width).astype(jnp.float32)])
    origin, direction, t = scene.camera.generate_ray(xy + u, u_lens, u_time)
    margin = make_filter(pixel_filter).radius
    return CameraSample(origin, direction, t, raw._replace_anchor(scene.faces), margin)


# ----------------------------------------------------------------------------------
# Splats
# ----------------------------------------------------------------------------------


def _taps(xp, pixel_filter: AbstractFilter, position, resolution):
    """The pixels a splat at `position` reaches, and the weights `h_q(p)` it gives them.

    `xp` is `numpy` (host) or `jax.numpy` (traced). Returns `(pixel (m, T), weight
    (m, T))` for `T = reach²` taps; taps outside the image get pixel `-1`.
    """
    width, height = resolution
    reach = pixel_filter.reach
    # The first pixel whose center lies within the radius: c = i + 1/2 > p - r.
    first = xp.floor(position - pixel_filter.radius - 0.5) + 1.0
    pixels, weights = [], []
    for dy in range(reach):
        for dx in range(reach):
            i = first[..., 0] + dx
            j = first[..., 1] + dy
            offset = xp.stack([position[..., 0] - (i + 0.5), position[..., 1] - (j + 0.5)], -1)
            inside = (i >= 0) & (i < width) & (j >= 0) & (j < height)
            weight = pixel_filter.normalized(offset, xp)
            index = xp.where(inside, j * width + i, -1.0).astype(xp.int32)
            pixels.append(index)
            weights.append(xp.where(inside, weight, 0.0))
    return xp.stack(pixels, -1), xp.stack(weights, -1)


def _on_film(xp, pixel_filter: AbstractFilter, position, value, resolution):
    """Splats that count: finite, nonzero, within the filter's reach of the image."""
    width, height = resolution
    r = pixel_filter.radius
    finite = xp.all(xp.isfinite(position), -1) & xp.all(xp.isfinite(value), -1)
    x, y = position[..., 0], position[..., 1]
    inside = (x > -r) & (x < width + r) & (y > -r) & (y < height + r)
    nonzero = xp.any(value != 0, -1)
    return finite & inside, nonzero & ~(finite & inside)


def splat_image(
    pixel_filter: AbstractFilter, position: np.ndarray, value: np.ndarray, resolution
) -> tuple[np.ndarray, int]:
    """One batch's splat image `S_q = Σ h_q(p) C` (float64, host) and the splats dropped.

    **Arguments:**

    - `pixel_filter`: the film's filter.
    - `position`: `(m, 2)` raster positions, in a fixed order (pixel slot, vertex).
    - `value`: `(m, 3)` contributions `C`.
    - `resolution`: `(width, height)`.

    **Returns:**

    `(image (width·height, 3), dropped)`: sums in the order given (`np.bincount`), so
    equal inputs give equal bits; `dropped` counts nonzero splats that are non-finite
    or beyond the filter's reach of every pixel.
    """
    width, height = resolution
    keep, dropped = _on_film(np, pixel_filter, position, value, resolution)
    keep &= np.any(value != 0, -1)
    position, value = position[keep].astype(np.float64), value[keep].astype(np.float64)
    pixels, weights = _taps(np, pixel_filter, position, resolution)
    image = np.zeros((width * height, 3))
    inside = pixels >= 0
    index = pixels[inside]
    for c in range(3):
        tap_values = weights * value[:, c : c + 1]
        image[:, c] = np.bincount(index, tap_values[inside], minlength=width * height)
    return image, int(np.sum(dropped))


def splat_image_traced(
    pixel_filter: AbstractFilter,
    position: Float[Array, "m 2"],
    value: Float[Array, "m 3"],
    resolution,
) -> tuple[Float[Array, "p 3"], Scalar]:
    """`splat_image` as a traceable (differentiable) scatter-add, float32."""
    width, height = resolution
    keep, dropped = _on_film(jnp, pixel_filter, position, value, resolution)
    position = jnp.where(keep[:, None], position, 0.0)
    value = jnp.where(keep[:, None], value, 0.0)
    pixels, weights = _taps(jnp, pixel_filter, position, resolution)
    contributions = weights[..., None] * value[:, None, :]
    index = jnp.where(pixels >= 0, pixels, width * height)
    image = jnp.zeros((width * height, 3), value.dtype)
    image = image.at[index.reshape(-1)].add(contributions.reshape(-1, 3), mode="drop")
    return image, jnp.sum(dropped)


# ----------------------------------------------------------------------------------
# Arbitrary output values: what denoisers take beside the image
# ----------------------------------------------------------------------------------

AOVS = {"albedo": 3, "normal": 3, "depth": 1, "position": 3}
"""The first-hit AOVs `render(..., aovs=...)` can average per pixel, with their channels."""


def check_aovs(aovs) -> tuple[str, ...]:
    """`aovs` as a tuple of known names, or a `ValueError` naming the unknown one."""
    aovs = tuple(aovs)
    for name in aovs:
        if name not in AOVS:
            raise ValueError(f"`aovs` may hold {', '.join(AOVS)}; got {name!r}.")
    if len(set(aovs)) != len(aovs):
        raise ValueError(f"`aovs` names a value twice: {aovs!r}.")
    return aovs


def first_hit_aovs(scene, sample: CameraSample, aovs: tuple[str, ...]) -> Float[Array, " c"]:
    """The AOVs of a camera ray's first hit, concatenated (0 where the ray escapes).

    - `albedo`: the BSDF's `directional_albedo` towards the camera (RGB; for a mirror its
      reflectance, for glass its radiance-weighted `F + (1 - F) / η²`);
    - `normal`: the shading normal, on the camera's side for two-sided materials;
    - `depth`: the distance along the ray;
    - `position`: the hit point.
    """
    from mcrender.frame import to_local

    si = scene.intersect(sample.origin, sample.direction, sample.time)
    n = scene.shading_frame_normal(si)
    wo = to_local(si.wo, n)
    parts = []
    for name in aovs:
        if name == "albedo":
            value = scene.materials.dispatch(si.material_id, lambda b: b.directional_albedo(wo))
        elif name == "normal":
            value = n
        elif name == "depth":
            value = si.t[None]
        else:
            value = si.position
        parts.append(jnp.where(si.hit, value, 0.0))
    return jnp.concatenate(parts)

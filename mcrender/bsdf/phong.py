"""The Phong BRDF as the lecture writes it (Phong 1975, normalized lobe).

    f(wi, wo) = kd / pi + ks (r + 1) / (2 pi) max(0, w_r . wo)^r / cos theta_i

with `w_r = (-wi_x, -wi_y, wi_z)` the mirror of `wi` about the normal (so
`w_r . wo = wi . m(wo) = cos alpha`, `alpha` the angle between `wi` and the mirror
direction `m(wo)` of `wo`), and 0 unless both directions are above the surface.

- **Energy: conserving by construction.** The specular term times the cosine is
  `ks (r + 1) / (2 pi) cos^r alpha`, a normalized Phong lobe around `m(wo)` scaled
  by `ks`, so `int f cos dw_i = kd + ks * P(lobe above the horizon) <= kd + ks`;
  conserving for `kd + ks <= 1` (per channel), with equality at normal incidence.
- **Not reciprocal.** The `1 / cos theta_i` makes `f(wi, wo) / f(wo, wi) =
  cos theta_o / cos theta_i` for the specular part (`is_reciprocal = False`); it
  is the price of the exact normalization above. `ModifiedPhong` is the reciprocal
  variant.
- **Sampling:** a mixture. With probability `p_s = mean(ks) / (mean(kd) + mean(ks))`
  a Phong lobe `(r + 1) / (2 pi) cos^r alpha` around `m(wo)`, else cosine-weighted.
  The pdf, with respect to **solid angle**, is the mixture density
  `p_s (r + 1) / (2 pi) cos^r alpha + (1 - p_s) cos theta_i / pi` for `wi` above the
  surface (both lobes evaluated for the given `wi`, as MIS requires). Lobe samples
  that fall below the horizon fail (`weight = 0`, `pdf = 0`); the pdf therefore
  integrates to `1 - p_s P(lobe below the horizon)` over the hemisphere.
"""

from typing import ClassVar, final

import equinox as eqx
import jax.numpy as jnp

from mcrender import warp
from mcrender._typing import RGB, Array, Float, Scalar, Vec3
from mcrender.bsdf.base import (
    RADIANCE,
    AbstractBSDF,
    BSDFSample,
    TransportMode,
    _as_rgb,
    _as_scalar,
    _cos_power,
    _sample_mixture,
    _specular_probability,
    _upper,
)
from mcrender.bsdf.mirror import mirror_direction
from mcrender.frame import dot, to_local, to_world

__all__ = ["Phong"]


def _lobe_pdf(wi: Vec3, wo: Vec3, exponent: Scalar) -> Scalar:
    """Solid-angle pdf `(r + 1) / (2 pi) cos^r alpha` of the Phong lobe around `m(wo)`."""
    w = to_local(wi, mirror_direction(wo))
    return jnp.where(w[2] > 0, warp.square_to_phong_lobe_pdf(w, exponent), 0.0)


def _phong_mixture_pdf(wi: Vec3, wo: Vec3, p_s: Scalar, exponent: Scalar) -> Scalar:
    """`p_s lobe(wi) + (1 - p_s) cos theta_i / pi` for both directions above, else 0."""
    diffuse = warp.square_to_cosine_hemisphere_pdf(wi)
    mixture = p_s * _lobe_pdf(wi, wo, exponent) + (1.0 - p_s) * diffuse
    return jnp.where(_upper(wi, wo), mixture, 0.0)


def _sample_phong_mixture(
    bsdf: AbstractBSDF, u: Float[Array, "3"], wo: Vec3, exponent: Scalar, mode: TransportMode
) -> BSDFSample:
    """The Phong-lobe-or-cosine mixture sample of `Phong` and `ModifiedPhong`."""
    lobe = to_world(warp.square_to_phong_lobe(u[1:3], exponent), mirror_direction(wo))
    return _sample_mixture(bsdf, u, wo, _specular_probability(bsdf.kd, bsdf.ks), lobe, mode)


@final
class Phong(AbstractBSDF):
    """The lecture's normalized Phong BRDF (energy conserving, not reciprocal).

    `f = kd / pi + ks (r + 1) / (2 pi) max(0, w_r . wo)^r / cos theta_i`.

    **Arguments:**

    - `kd`: diffuse reflectance, RGB (a scalar means gray).
    - `ks`: specular reflectance, RGB; `kd + ks <= 1` conserves energy.
    - `exponent`: the Phong exponent `r >= 0` (a scalar array, differentiable).
    """

    kd: RGB = eqx.field(converter=_as_rgb)
    ks: RGB = eqx.field(converter=_as_rgb)
    exponent: Scalar = eqx.field(converter=_as_scalar)

    is_delta: ClassVar[bool] = False
    is_reciprocal: ClassVar[bool] = False
    two_sided: ClassVar[bool] = True
    parameter_domains: ClassVar[dict[str, str]] = {
        "kd": "reflectance",
        "ks": "reflectance",
        "exponent": "exponent",
    }

    def eval(self, wi: Vec3, wo: Vec3) -> RGB:
        """`kd / pi + ks (r + 1) / (2 pi) cos^r alpha / cos theta_i`, 0 off the support."""
        ok = _upper(wi, wo)
        cos_i = jnp.where(ok, wi[2], 1.0)
        lobe = (
            (self.exponent + 1.0)
            / (2.0 * jnp.pi)
            * _cos_power(dot(mirror_direction(wi), wo), self.exponent)
        )
        return jnp.where(ok, self.kd / jnp.pi + self.ks * (lobe / cos_i), 0.0)

    def pdf(self, wi: Vec3, wo: Vec3) -> Scalar:
        """Mixture pdf (solid angle): `p_s (r+1)/(2 pi) cos^r alpha + (1-p_s) cos theta_i/pi`."""
        return _phong_mixture_pdf(wi, wo, _specular_probability(self.kd, self.ks), self.exponent)

    def sample(self, u: Float[Array, "3"], wo: Vec3, mode: TransportMode = RADIANCE) -> BSDFSample:
        """Lobe around `m(wo)` if `u[0] < p_s`, else cosine; weight `f cos / pdf`."""
        return _sample_phong_mixture(self, u, wo, self.exponent, mode)

    def directional_albedo(self, wo: Vec3) -> RGB:
        """Upper bound `kd + ks` (exact at normal incidence; the lobe's horizon cut lowers it)."""
        return jnp.where(wo[2] > 0, self.kd + self.ks, 0.0)

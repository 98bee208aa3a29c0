"""The modified Phong BRDF of Lafortune & Willems (1994), reciprocal and normalized.

    f(wi, wo) = kd / pi + ks (r + 2) / (2 pi) cos^r alpha,   cos alpha = max(0, wi . m(wo))

with `m(wo) = (-wo_x, -wo_y, wo_z)` the mirror direction of `wo`, and 0 unless both
directions are above the surface.

- **Reciprocity:** yes: `wi . m(wo) = m(wi) . wo` (`is_reciprocal = True`).
- **Energy:** `int f cos dw_i = kd + ks a(wo)` with the specular albedo
  `a(wo) <= 1`, reaching 1 at normal incidence (the `(r + 2) / (2 pi)` makes
  `int cos^r theta cos theta dw = 1`; Lafortune & Willems show it is the maximum).
  Conserving when `kd + ks <= 1` per channel; the tests draw parameters that way.
- **Sampling:** the same mixture as `Phong`: with probability
  `p_s = mean(ks) / (mean(kd) + mean(ks))` a Phong lobe `(r + 1) / (2 pi) cos^r alpha`
  around `m(wo)`, else cosine-weighted. `pdf`, with respect to **solid angle**, is
  `p_s (r + 1) / (2 pi) cos^r alpha + (1 - p_s) cos theta_i / pi` for `wi` above the
  surface; lobe samples below the horizon fail (`weight = 0`, `pdf = 0`), so the
  pdf integrates to `1 - p_s P(lobe below the horizon)`. The weight
  `f cos / pdf` stays bounded (the lobe lacks only one cosine factor).
"""

from typing import ClassVar, final

import equinox as eqx
import jax.numpy as jnp

from mcrender._typing import RGB, Array, Float, Scalar, Vec3
from mcrender.bsdf.base import (
    RADIANCE,
    AbstractBSDF,
    BSDFSample,
    TransportMode,
    _as_rgb,
    _as_scalar,
    _cos_power,
    _specular_probability,
    _upper,
)
from mcrender.bsdf.mirror import mirror_direction
from mcrender.bsdf.phong import _phong_mixture_pdf, _sample_phong_mixture
from mcrender.frame import dot

__all__ = ["ModifiedPhong"]


@final
class ModifiedPhong(AbstractBSDF):
    """The modified (reciprocal, energy-normalized) Phong BRDF of Lafortune & Willems.

    `f = kd / pi + ks (r + 2) / (2 pi) cos^r alpha`.

    **Arguments:**

    - `kd`: diffuse reflectance, RGB (a scalar means gray).
    - `ks`: specular reflectance, RGB; `kd + ks <= 1` conserves energy.
    - `exponent`: the Phong exponent `r >= 0` (a scalar array, differentiable).
    """

    kd: RGB = eqx.field(converter=_as_rgb)
    ks: RGB = eqx.field(converter=_as_rgb)
    exponent: Scalar = eqx.field(converter=_as_scalar)

    is_delta: ClassVar[bool] = False
    is_reciprocal: ClassVar[bool] = True
    two_sided: ClassVar[bool] = True
    parameter_domains: ClassVar[dict[str, str]] = {
        "kd": "reflectance",
        "ks": "reflectance",
        "exponent": "exponent",
    }

    def eval(self, wi: Vec3, wo: Vec3) -> RGB:
        """`kd / pi + ks (r + 2) / (2 pi) cos^r alpha`, 0 off the support."""
        lobe = (
            (self.exponent + 2.0)
            / (2.0 * jnp.pi)
            * _cos_power(dot(wi, mirror_direction(wo)), self.exponent)
        )
        return jnp.where(_upper(wi, wo), self.kd / jnp.pi + self.ks * lobe, 0.0)

    def pdf(self, wi: Vec3, wo: Vec3) -> Scalar:
        """Mixture pdf (solid angle): `p_s (r+1)/(2 pi) cos^r alpha + (1-p_s) cos theta_i/pi`."""
        return _phong_mixture_pdf(wi, wo, _specular_probability(self.kd, self.ks), self.exponent)

    def sample(self, u: Float[Array, "3"], wo: Vec3, mode: TransportMode = RADIANCE) -> BSDFSample:
        """Lobe around `m(wo)` if `u[0] < p_s`, else cosine; weight `f cos / pdf`."""
        return _sample_phong_mixture(self, u, wo, self.exponent, mode)

    def directional_albedo(self, wo: Vec3) -> RGB:
        """Upper bound `kd + ks`, exact at normal incidence."""
        return jnp.where(wo[2] > 0, self.kd + self.ks, 0.0)

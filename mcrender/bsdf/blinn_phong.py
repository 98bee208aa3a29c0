"""A reciprocal, energy-bounded Blinn-Phong BRDF (Ashikhmin-Shirley normalization).

With the half vector `h = (wi + wo) / |wi + wo|` and the normalized Blinn-Phong
microfacet distribution `D(h) = (r + 2) / (2 pi) cos^r theta_h`
(`int D(h) cos theta_h dw_h = 1`),

    f(wi, wo) = kd / pi + ks D(h) cos theta_h / (4 (wo . h) max(cos theta_i, cos theta_o))
              = kd / pi + ks (r + 2) / (8 pi) cos^(r+1) theta_h / ((wo . h) max(cos_i, cos_o))

for both directions above the surface, else 0. This is the specular term of
Ashikhmin & Shirley (2000, "An anisotropic Phong BRDF model"), isotropic and
without Fresnel, written for the half-vector density `D(h) cos theta_h` that
`warp.square_to_blinn_phong_half` samples.

**Why this normalization.** Sampling `h ~ D(h) cos theta_h` and reflecting `wo`
gives `wi` the density `pdf_s(wi) = D(h) cos theta_h / (4 (wo . h))`, so the
specular term is `f_s cos theta_i = ks pdf_s(wi) cos theta_i / max(cos theta_i,
cos theta_o) <= ks pdf_s(wi)`. Hence

- **Energy:** `int f cos dw_i <= kd + ks` for *every* `wo` (`pdf_s` integrates to at
  most 1), conserving for `kd + ks <= 1`, and the sampling weight is bounded by
  `ks / p_s`. The popular `(r + 8) / (8 pi) cos^r theta_h` approximation (Akenine-Moller
  et al., Giesen's "Blinn-Phong normalization zoo") overshoots 1 by up to about 7.5 %
  near normal incidence for `ks = 1`, and the bare microfacet form
  `D(h) / (4 cos theta_i cos theta_o)` (no shadowing term) exceeds 1 at grazing
  angles; neither has a bound that holds for all `wo`.
- **Reciprocity:** yes: `wo . h = wi . h` and the `max` is symmetric.

**Sampling:** a mixture. With probability `p_s = mean(ks) / (mean(kd) + mean(ks))`
draw `h` from `warp.square_to_blinn_phong_half` and reflect, `wi = 2 (wo . h) h - wo`,
else cosine-weighted. The pdf, with respect to **solid angle** of `wi`, is

    p_s (r + 2) / (2 pi) cos^(r+1) theta_h / (4 (wo . h)) + (1 - p_s) cos theta_i / pi

(the `1 / (4 (wo . h))` is the Jacobian `dw_h / dw_i` of the reflection), for `wi`
above the surface; reflected directions below the horizon fail (`weight = 0`,
`pdf = 0`), so the pdf integrates to `1 - P(failure)`.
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
    _sample_mixture,
    _specular_probability,
    _upper,
)
from mcrender.frame import dot, safe_normalize

__all__ = ["BlinnPhong"]


def _half_vector(wi: Vec3, wo: Vec3) -> tuple[Vec3, Scalar]:
    """`(h, wo . h)` with `h = normalize(wi + wo)`."""
    h = safe_normalize(wi + wo)
    return h, dot(wo, h)


def _specular_pdf(wi: Vec3, wo: Vec3, exponent: Scalar) -> Scalar:
    """`pdf_h(h) / (4 (wo . h))`: the solid-angle pdf of `wi` from half-vector sampling."""
    h, wo_h = _half_vector(wi, wo)
    ok = wo_h > 0
    pdf_h = warp.square_to_blinn_phong_half_pdf(h, exponent)
    return jnp.where(ok, pdf_h / (4.0 * jnp.where(ok, wo_h, 1.0)), 0.0)


@final
class BlinnPhong(AbstractBSDF):
    """Blinn-Phong with the Ashikhmin-Shirley normalization: reciprocal, energy <= kd + ks.

    `f = kd / pi + ks (r + 2) / (8 pi) cos^(r+1) theta_h / ((wo . h) max(cos_i, cos_o))`.

    **Arguments:**

    - `kd`: diffuse reflectance, RGB (a scalar means gray).
    - `ks`: specular reflectance, RGB; `kd + ks <= 1` conserves energy.
    - `exponent`: the Blinn-Phong exponent `r >= 0` of `cos^r theta_h` in `D(h)`.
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
        """`kd / pi + ks pdf_h(h) / (4 (wo . h) max(cos_i, cos_o))`, 0 off the support."""
        ok = _upper(wi, wo)
        cos_max = jnp.where(ok, jnp.maximum(wi[2], wo[2]), 1.0)
        specular = _specular_pdf(wi, wo, self.exponent) / cos_max
        return jnp.where(ok, self.kd / jnp.pi + self.ks * specular, 0.0)

    def pdf(self, wi: Vec3, wo: Vec3) -> Scalar:
        """Mixture pdf (solid angle): `p_s pdf_h(h) / (4 wo.h) + (1 - p_s) cos theta_i / pi`."""
        p_s = _specular_probability(self.kd, self.ks)
        diffuse = warp.square_to_cosine_hemisphere_pdf(wi)
        mixture = p_s * _specular_pdf(wi, wo, self.exponent) + (1.0 - p_s) * diffuse
        return jnp.where(_upper(wi, wo), mixture, 0.0)

    def sample(self, u: Float[Array, "3"], wo: Vec3, mode: TransportMode = RADIANCE) -> BSDFSample:
        """Reflect `wo` about a sampled `h` if `u[0] < p_s`, else cosine; `f cos / pdf`."""
        h = warp.square_to_blinn_phong_half(u[1:3], self.exponent)
        reflected = 2.0 * dot(wo, h) * h - wo
        p_s = _specular_probability(self.kd, self.ks)
        return _sample_mixture(self, u, wo, p_s, reflected, mode)

    def directional_albedo(self, wo: Vec3) -> RGB:
        """Upper bound `kd + ks` (see the module docstring for the proof)."""
        return jnp.where(wo[2] > 0, self.kd + self.ks, 0.0)

"""The Lambertian (ideal diffuse) BRDF.

    f(wi, wo) = rho / pi                     for cos theta_i > 0 and cos theta_o > 0

- **Sampling:** cosine-weighted hemisphere, `pdf(wi) = cos theta_i / pi` per unit
  **solid angle**, so `weight = f cos / pdf = rho` exactly (zero variance per
  bounce). Sampling never fails for `wo` above the surface.
- **Reciprocity:** yes (constant).
- **Energy:** `int f cos dw_i = rho`; conserving for `0 <= rho <= 1`.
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
    _upper,
)

__all__ = ["Lambert"]


@final
class Lambert(AbstractBSDF):
    """Ideal diffuse reflection, `f = rho / pi`.

    **Arguments:**

    - `albedo`: the reflectance `rho`, RGB in [0, 1] (a scalar means gray).
    """

    albedo: RGB = eqx.field(converter=_as_rgb)

    is_delta: ClassVar[bool] = False
    is_reciprocal: ClassVar[bool] = True
    two_sided: ClassVar[bool] = True
    parameter_domains: ClassVar[dict[str, str]] = {"albedo": "reflectance"}

    def eval(self, wi: Vec3, wo: Vec3) -> RGB:
        """`rho / pi` where both directions are above the surface, else 0."""
        return jnp.where(_upper(wi, wo), self.albedo / jnp.pi, 0.0)

    def pdf(self, wi: Vec3, wo: Vec3) -> Scalar:
        """`cos theta_i / pi` (solid angle) where both directions are above, else 0."""
        return jnp.where(_upper(wi, wo), warp.square_to_cosine_hemisphere_pdf(wi), 0.0)

    def sample(self, u: Float[Array, "3"], wo: Vec3, mode: TransportMode = RADIANCE) -> BSDFSample:
        """Cosine-weighted `wi` from `u[1:3]`; `weight = rho`, `pdf = cos theta_i / pi`."""
        wi = warp.square_to_cosine_hemisphere(u[1:3])
        ok = _upper(wi, wo)
        pdf = jnp.where(ok, warp.square_to_cosine_hemisphere_pdf(wi), 0.0)
        weight = jnp.where(ok, self.albedo, 0.0)  # reciprocal: the same in both modes
        return BSDFSample(wi, weight, pdf, jnp.array(False), jnp.ones((), pdf.dtype))

    def directional_albedo(self, wo: Vec3) -> RGB:
        """Exact: `rho` for `wo` above the surface, 0 below."""
        return jnp.where(wo[2] > 0, self.albedo, 0.0)

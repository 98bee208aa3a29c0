"""The ideal mirror: a Dirac delta in the mirror direction.

    f(wi, wo) = R delta(wi - m(wo)) / |cos theta_i|,     m(w) = (-w_x, -w_y, w_z)

- **Sampling:** deterministic, `wi = m(wo)` with discrete probability 1; `sample`
  returns `weight = R` and `pdf = 1`. There is no solid-angle density, so `eval` and
  `pdf` return 0 for every given pair (`is_delta = True`): estimators handle the
  mirror explicitly and never light-sample or MIS against it.
- **One-sided:** for `wo` below the surface (`cos theta_o <= 0`) sampling fails
  (`weight = 0`, `pdf = 0`); integrators flip the frame for two-sided surfaces.
- **Reciprocity:** yes. **Energy:** reflects the fraction `R` (conserving for
  `R <= 1`).
"""

from typing import ClassVar, final

import equinox as eqx
import jax.numpy as jnp

from mcrender._typing import RGB, Array, Float, Scalar, Vec3
from mcrender.bsdf.base import RADIANCE, AbstractBSDF, BSDFSample, TransportMode, _as_rgb

__all__ = ["Mirror", "mirror_direction"]


def mirror_direction(w: Float[Array, "... 3"]) -> Float[Array, "... 3"]:
    """Mirror `w` about the local normal +z: `(-w_x, -w_y, w_z)` (both point away)."""
    return jnp.stack([-w[..., 0], -w[..., 1], w[..., 2]], axis=-1)


@final
class Mirror(AbstractBSDF):
    """Ideal specular reflection with reflectance `R`.

    **Arguments:**

    - `reflectance`: `R`, RGB in [0, 1] (a scalar means gray); default 1.
    """

    reflectance: RGB = eqx.field(converter=_as_rgb, default=1.0)

    is_delta: ClassVar[bool] = True
    is_reciprocal: ClassVar[bool] = True
    two_sided: ClassVar[bool] = True
    parameter_domains: ClassVar[dict[str, str]] = {"reflectance": "reflectance"}

    def eval(self, wi: Vec3, wo: Vec3) -> RGB:
        """0: a delta BSDF has no value for a given pair of directions."""
        return jnp.zeros(3, dtype=self.reflectance.dtype)

    def pdf(self, wi: Vec3, wo: Vec3) -> Scalar:
        """0: the delta direction has no solid-angle density."""
        return jnp.zeros((), dtype=self.reflectance.dtype)

    def sample(self, u: Float[Array, "3"], wo: Vec3, mode: TransportMode = RADIANCE) -> BSDFSample:
        """`wi = m(wo)`, `weight = R`, `pdf = 1` (discrete); fails for `wo` below."""
        ok = wo[2] > 0
        weight = jnp.where(ok, self.reflectance, 0.0)  # reciprocal: the same in both modes
        pdf = jnp.where(ok, 1.0, 0.0).astype(weight.dtype)
        return BSDFSample(mirror_direction(wo), weight, pdf, jnp.array(True), jnp.ones_like(pdf))

    def directional_albedo(self, wo: Vec3) -> RGB:
        """Exact: `R` for `wo` above the surface, 0 below."""
        return jnp.where(wo[2] > 0, self.reflectance, 0.0)

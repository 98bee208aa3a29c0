"""A smooth dielectric interface (glass): Fresnel reflection and Snell refraction.

The interior (the side `cos theta < 0` of the local frame) has index of refraction
`eta`, the exterior 1. For `wo` on the side with index `eta_o` and the other side
with index `eta_t`, the relative index is `eta_rel = eta_t / eta_o`,

    sin theta_t = sin theta_o / eta_rel                         (Snell's law)

and the exact unpolarized Fresnel reflectance, with `c_o = |cos theta_o|`,
`c_t = cos theta_t`, is

    r_s = (c_o - eta_rel c_t) / (c_o + eta_rel c_t),
    r_p = (eta_rel c_o - c_t) / (eta_rel c_o + c_t),     F = (r_s^2 + r_p^2) / 2,

with `F = 1` past the critical angle (total internal reflection, `sin theta_t >= 1`).

- **Sampling:** reflect (`wi = (-wo_x, -wo_y, wo_z)`) with probability `F`, refract
  with probability `1 - F`. `pdf` is that discrete probability. Both events are
  Dirac deltas (`is_delta = True`): `eval` and `pdf` return 0 for any given pair.
- **Transport mode: radiance** (camera paths: `wo` points towards the camera,
  radiance arrives along `wi`). Radiance crossing into `wo`'s medium is scaled by
  `(eta_o / eta_t)^2 = 1 / eta_rel^2` (radiance / eta^2 is invariant along a ray),
  so `weight = 1` for reflection and `weight = 1 / eta_rel^2` for refraction: the
  throughput of the event (`F`, or `(1 - F) / eta_rel^2`) divided by its probability.
  Light paths (importance transport) must not apply that factor.
- **Reciprocity:** not in radiance mode: the scaling makes
  `f(wi, wo) / eta_o^2 = f(wo, wi) / eta_t^2` (the generalized form), hence
  `is_reciprocal = False`.
- **Energy:** `F + (1 - F) = 1` of the *power* is kept; the expected radiance
  weight is `F + (1 - F) / eta_rel^2` (`directional_albedo`).
"""

from typing import ClassVar, final

import equinox as eqx
import jax.numpy as jnp

from mcrender._typing import RGB, Array, Float, Scalar, Vec3
from mcrender.bsdf.base import (
    IMPORTANCE,
    RADIANCE,
    AbstractBSDF,
    BSDFSample,
    TransportMode,
    _as_scalar,
    _check_mode,
)
from mcrender.bsdf.mirror import mirror_direction
from mcrender.frame import safe_sqrt

__all__ = ["Dielectric", "fresnel_dielectric"]


def fresnel_dielectric(cos_o: Scalar, eta_rel: Scalar) -> tuple[Scalar, Scalar]:
    """Exact unpolarized Fresnel reflectance of a smooth dielectric interface.

    `F = (r_s^2 + r_p^2) / 2` as in the module docstring; `F = 1` under total
    internal reflection.

    **Arguments:**

    - `cos_o`: `|cos|` of the angle between the incident direction and the normal.
    - `eta_rel`: `eta_t / eta_o`, the index beyond the interface over the index on
      the side of the incident direction.

    **Returns:**

    `(F, cos_t)`: the reflectance and the cosine of the refracted angle (0 under
    total internal reflection).
    """
    sin2_t = (1.0 - cos_o * cos_o) / (eta_rel * eta_rel)
    tir = sin2_t >= 1.0
    cos_t = safe_sqrt(1.0 - sin2_t)
    s_den = cos_o + eta_rel * cos_t
    p_den = eta_rel * cos_o + cos_t
    ok = (s_den > 0) & (p_den > 0) & ~tir
    r_s = (cos_o - eta_rel * cos_t) / jnp.where(ok, s_den, 1.0)
    r_p = (eta_rel * cos_o - cos_t) / jnp.where(ok, p_den, 1.0)
    F = jnp.where(ok, 0.5 * (r_s * r_s + r_p * r_p), 1.0)
    return F, jnp.where(tir, 0.0, cos_t)


def _event(wo: Vec3, eta: Scalar) -> tuple[Scalar, Scalar, Scalar, Scalar]:
    """`(F, cos_t, eta_rel, side)` of the interface seen from `wo` (side = sign of cos)."""
    outside = wo[2] >= 0
    eta_rel = jnp.where(outside, eta, 1.0 / eta)
    F, cos_t = fresnel_dielectric(jnp.abs(wo[2]), eta_rel)
    return F, cos_t, eta_rel, jnp.where(outside, 1.0, -1.0)


def _refract(wo: Vec3, cos_t: Scalar, eta_rel: Scalar, side: Scalar) -> Vec3:
    """Snell refraction of `wo` through the interface: `-wo / eta_rel + (c_o / eta_rel - c_t) n`.

    `n = side * (0, 0, 1)` faces `wo`; the result lies on the other side.
    """
    c_o = jnp.abs(wo[2])
    n = jnp.stack([jnp.zeros_like(side), jnp.zeros_like(side), side])
    return -wo / eta_rel + (c_o / eta_rel - cos_t) * n


@final
class Dielectric(AbstractBSDF):
    """Smooth glass: exact Fresnel reflection and Snell refraction (radiance transport).

    **Arguments:**

    - `eta`: index of refraction of the interior (the `-z` side); the exterior has 1.
      Default 1.5.
    """

    eta: Scalar = eqx.field(converter=_as_scalar, default=1.5)

    is_delta: ClassVar[bool] = True
    is_reciprocal: ClassVar[bool] = False
    two_sided: ClassVar[bool] = False
    parameter_domains: ClassVar[dict[str, str]] = {"eta": "ior"}

    def eval(self, wi: Vec3, wo: Vec3) -> RGB:
        """0: a delta BSDF has no value for a given pair of directions."""
        return jnp.zeros(3, dtype=self.eta.dtype)

    def pdf(self, wi: Vec3, wo: Vec3) -> Scalar:
        """0: the delta directions have no solid-angle density."""
        return jnp.zeros((), dtype=self.eta.dtype)

    def sample(self, u: Float[Array, "3"], wo: Vec3, mode: TransportMode = RADIANCE) -> BSDFSample:
        """Reflect if `u[0] < F` (`weight = 1`, `pdf = F`), else refract (`pdf = 1 - F`,
        `weight = 1 / eta_rel^2` for radiance, 1 for importance; `eta = eta_rel`)."""
        _check_mode(mode)
        F, cos_t, eta_rel, side = _event(wo, self.eta)
        reflect = u[0] < F
        wi = jnp.where(reflect, mirror_direction(wo), _refract(wo, cos_t, eta_rel, side))
        refracted = 1.0 if mode == IMPORTANCE else 1.0 / (eta_rel * eta_rel)
        weight = jnp.where(reflect, 1.0, refracted)
        pdf = jnp.where(reflect, F, 1.0 - F)
        eta = jnp.where(reflect, 1.0, eta_rel)
        return BSDFSample(wi, jnp.broadcast_to(weight, (3,)), pdf, jnp.array(True), eta)

    def directional_albedo(self, wo: Vec3) -> RGB:
        """Exact expected weight: `F + (1 - F) / eta_rel^2` (radiance transport)."""
        F, _, eta_rel, _ = _event(wo, self.eta)
        return jnp.broadcast_to(F + (1.0 - F) / (eta_rel * eta_rel), (3,))

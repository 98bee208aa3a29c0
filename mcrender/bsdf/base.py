"""The BSDF interface: per-sample kernels in the local shading frame.

Conventions shared by every model:

- Local frame: the shading normal is +z, `cos_theta(w) = w_z`. Both `wi` (towards
  the light, the direction that is sampled) and `wo` (towards the camera or the
  previous vertex) point *away* from the surface.
- `eval(wi, wo)` is the BSDF value `f(wi, wo)` *without* the cosine; a reflection
  model returns 0 unless both directions lie in the upper hemisphere.
- `pdf(wi, wo)` is the density of `sample()` producing `wi`, with respect to
  **solid angle**. Where sampling can fail (a lobe sample below the horizon), the
  density integrates to `1 - P(failure)` over the sphere, never more.
- `sample(u, wo, mode) -> BSDFSample(wi, weight, pdf, is_delta, eta)` with
  `weight = f(wi, wo) |cos theta_i| / pdf`. `u[0]` picks the lobe or event, `u[1:3]`
  warps the direction. A failed sample returns `weight = 0` and `pdf = 0` (never an
  exception, never a NaN). `eta` is the relative index of refraction of the event
  (`eta_t / eta_o` for a refraction, 1 otherwise).
- Kernels are written for *one* sample; callers lift them with `jax.vmap`.

**Transport modes.** A path from the camera carries radiance: at a vertex, `wo` points
back towards the camera and the sampled `wi` towards the light, and the throughput
factor is `f(wi, wo) |cos theta_i| / pdf`. A path from a light carries importance
(`IMPORTANCE`): `wo` points back towards the light and the sampled `wi` onwards, and
the factor is the adjoint BSDF `f*(wi, wo) = f(wo, wi)` (Veach's thesis, §3.7), which
equals `f(wi, wo)` for a reciprocal model. The non-symmetric factors belong to one
mode: the dielectric's `1 / eta_rel^2` on refraction scales radiance only. Every model
samples `wi` from the same density in both modes; only the weight differs.

**What a model is** lives in the model, as class variables: `is_delta`,
`is_reciprocal`, `two_sided` (whether shading flips the frame to the side of `wo`:
opaque models; a dielectric keeps its orientation, the inside being where its normal
points away from) and `parameter_domains` (which fields are reflectances in [0, 1],
exponents, scales, indices of refraction: what scene validation checks and what
fitting constrains).

Delta models (`is_delta = True`, mirror and smooth glass) have no density with
respect to solid angle: their `eval` and `pdf` return 0 for every given pair, and
`sample` returns the delta direction, `weight` = the throughput of the chosen event
divided by the discrete probability of choosing it, and `pdf` = that probability.
Estimators must treat them explicitly (no light sampling, no MIS against them).
"""

import abc
from collections.abc import Mapping
from typing import Literal, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from mcrender import warp
from mcrender._typing import RGB, Array, Bool, Float, Scalar, Vec3

__all__ = [
    "IMPORTANCE",
    "PARAMETER_DOMAINS",
    "RADIANCE",
    "TRANSPORT_MODES",
    "AbstractBSDF",
    "BSDFSample",
    "TransportMode",
    "detached_sample",
]

TransportMode = Literal["radiance", "importance"]
RADIANCE: TransportMode = "radiance"
"""Paths from the camera: the weight is `f(wi, wo) |cos theta_i| / pdf`."""
IMPORTANCE: TransportMode = "importance"
"""Paths from the lights: the weight is the adjoint's, `f(wo, wi) |cos theta_i| / pdf`."""
TRANSPORT_MODES = (RADIANCE, IMPORTANCE)

PARAMETER_DOMAINS = ("reflectance", "exponent", "scale", "ior")
"""What a BSDF parameter can be: a reflectance in [0, 1], a lobe exponent `>= 0`, a
positive scale, or an index of refraction `> 0` (`AbstractBSDF.parameter_domains`)."""


class BSDFSample(NamedTuple):
    """A sampled direction and what the estimator needs of it (one sample).

    **Fields:**

    - `wi`: the sampled unit direction (local frame).
    - `weight`: `f |cos theta_i| / pdf` in the transport mode asked for (RGB); 0 on failure.
    - `pdf`: the solid-angle density of `wi`, or for a delta event its discrete probability.
    - `is_delta`: whether `wi` came from a Dirac delta lobe (no density, no MIS, no
      connection to it).
    - `eta`: the relative index of refraction `eta_t / eta_o` of a refraction, else 1
      (Russian roulette divides radiance's `1 / eta^2` back out).
    """

    wi: Vec3
    weight: RGB
    pdf: Scalar
    is_delta: Bool[Array, ""]
    eta: Scalar


def _check_mode(mode) -> None:
    if mode not in TRANSPORT_MODES:
        raise ValueError(f"`mode` must be 'radiance' or 'importance', got {mode!r}.")


class AbstractBSDF(eqx.Module):
    """A bidirectional scattering distribution function in the local frame (normal +z).

    Concrete models are final `equinox.Module`s whose array fields are the
    (differentiable) parameters; they set the class variables and implement
    `eval`, `pdf`, `sample` and `directional_albedo`.

    **Class variables:**

    - `is_delta`: `True` when the BSDF is a Dirac delta in `wi` (mirror, smooth
      glass): `eval` and `pdf` are 0 and only `sample` is meaningful.
    - `is_reciprocal`: `True` when `f(wi, wo) = f(wo, wi)` for all pairs (Helmholtz
      reciprocity), so the same BSDF serves camera and light paths.
    - `two_sided`: whether a surface of this model shades both sides alike (the frame
      flipped to the side of `wo`; default `True`, `False` for dielectrics).
    - `parameter_domains`: `{field: domain}` for the parameter fields, each domain one
      of `PARAMETER_DOMAINS`.
    """

    is_delta: eqx.AbstractClassVar[bool]
    is_reciprocal: eqx.AbstractClassVar[bool]
    parameter_domains: eqx.AbstractClassVar[Mapping[str, str]]
    two_sided: eqx.AbstractClassVar[bool]

    def f(self, wi: Vec3, wo: Vec3, mode: TransportMode = RADIANCE) -> RGB:
        """The BSDF in transport `mode`: `eval(wi, wo)`, or the adjoint `eval(wo, wi)`.

        For importance transport of a non-reciprocal model the arguments swap (module
        docstring); otherwise this is `eval`.
        """
        _check_mode(mode)
        if mode == IMPORTANCE and not type(self).is_reciprocal:
            return self.eval(wo, wi)
        return self.eval(wi, wo)

    def parameters_in(self, domain: str) -> dict[str, Array]:
        """The parameter fields whose domain is `domain` (e.g. every reflectance)."""
        return {
            name: getattr(self, name)
            for name, d in type(self).parameter_domains.items()
            if d == domain
        }

    @abc.abstractmethod
    def eval(self, wi: Vec3, wo: Vec3) -> RGB:
        """The BSDF value `f(wi, wo)` without the cosine factor.

        **Arguments:**

        - `wi`: unit direction towards the light, local frame.
        - `wo`: unit direction towards the viewer, local frame.

        **Returns:**

        `f(wi, wo)` as RGB, in 1/sr.
        """

    @abc.abstractmethod
    def pdf(self, wi: Vec3, wo: Vec3) -> Scalar:
        """The solid-angle density with which `sample(., wo)` produces `wi`.

        **Arguments:**

        - `wi`: unit direction towards the light, local frame.
        - `wo`: unit direction towards the viewer, local frame.

        **Returns:**

        The density in 1/sr (0 where `sample` never goes).
        """

    @abc.abstractmethod
    def sample(self, u: Float[Array, "3"], wo: Vec3, mode: TransportMode = RADIANCE) -> BSDFSample:
        """Importance-sample `wi` given `wo`.

        **Arguments:**

        - `u`: three uniforms in [0, 1): `u[0]` picks the lobe or event, `u[1:3]`
          warps the direction.
        - `wo`: unit direction the path arrives from (towards the viewer for radiance,
          towards the light for importance), local frame.
        - `mode`: `RADIANCE` (default) or `IMPORTANCE` (module docstring).

        **Returns:**

        A `BSDFSample`: `weight = f(wi, wo) |cos theta_i| / pdf` in `mode` (RGB), `pdf`
        the solid-angle density of `wi` (for delta models: the discrete probability of
        the chosen event). Failure: `weight = 0`, `pdf = 0`.
        """

    @abc.abstractmethod
    def directional_albedo(self, wo: Vec3) -> RGB:
        """The directional albedo `rho(wo) = int f(wi, wo) |cos theta_i| dw_i`, or a bound.

        Each model states whether it returns the exact value, an upper bound or a
        tabulated estimate; estimators use it for Russian roulette and as the
        albedo auxiliary output. For delta models it is the expected `weight`.

        **Arguments:**

        - `wo`: unit direction towards the viewer, local frame.

        **Returns:**

        RGB, dimensionless.
        """


def _as_rgb(x) -> Float[Array, "*batch 3"]:
    """A float array of RGB values; a scalar becomes a gray `(x, x, x)`."""
    x = jnp.asarray(x, dtype=float)
    return jnp.broadcast_to(x, (3,)) if x.ndim == 0 else x


def _as_scalar(x) -> Float[Array, "*batch"]:
    """A float array (a scalar parameter, or a batch of them)."""
    return jnp.asarray(x, dtype=float)


def _upper(wi: Vec3, wo: Vec3) -> Bool[Array, ""]:
    """Boolean: both directions strictly above the surface (the support of a BRDF)."""
    return (wi[2] > 0) & (wo[2] > 0)


def _cos_power(c: Scalar, exponent: Scalar) -> Scalar:
    """`max(0, c)^exponent`, with finite gradients in both arguments (0 for `c <= 0`)."""
    positive = c > 0
    return jnp.where(positive, jnp.power(jnp.where(positive, c, 1.0), exponent), 0.0)


def _specular_probability(kd: RGB, ks: RGB) -> Scalar:
    """`p_s = mean(ks) / (mean(kd) + mean(ks))`, the chance of sampling the glossy lobe."""
    s, d = jnp.mean(ks), jnp.mean(kd)
    total = s + d
    return jnp.where(total > 0, s / jnp.where(total > 0, total, 1.0), 0.0)


def _sample_mixture(
    bsdf: AbstractBSDF,
    u: Float[Array, "3"],
    wo: Vec3,
    p_s: Scalar,
    lobe_wi: Vec3,
    mode: TransportMode = RADIANCE,
) -> BSDFSample:
    """Sample a glossy-lobe-or-cosine mixture: `lobe_wi` if `u[0] < p_s`, else cosine.

    `lobe_wi` is the glossy lobe's sample warped from `u[1:3]`; the cosine sample is
    warped from the same `u[1:3]`. The returned pdf is `bsdf.pdf(wi, wo)`, the
    mixture density (both lobes evaluated for the chosen `wi`), and
    `weight = f cos / pdf` (`f` in `mode`); a sample with `pdf = 0` (below the horizon)
    fails.
    """
    wi = jnp.where(u[0] < p_s, lobe_wi, warp.square_to_cosine_hemisphere(u[1:3]))
    return _sampled(bsdf, wi, wo, bsdf.pdf(wi, wo), mode)


def _sampled(bsdf: AbstractBSDF, wi: Vec3, wo: Vec3, pdf: Scalar, mode) -> BSDFSample:
    """The record of a non-delta sample `wi` of density `pdf`: `weight = f |cos| / pdf`."""
    ok = pdf > 0
    weight = bsdf.f(wi, wo, mode) * (jnp.abs(wi[2]) / jnp.where(ok, pdf, 1.0))
    return BSDFSample(
        wi=wi,
        weight=jnp.where(ok, weight, 0.0),
        pdf=jnp.where(ok, pdf, 0.0),
        is_delta=jnp.array(False),
        eta=jnp.ones((), pdf.dtype),
    )


def detached_sample(
    bsdf: AbstractBSDF,
    sampler: AbstractBSDF,
    u: Float[Array, "3"],
    wo: Vec3,
    mode: TransportMode = RADIANCE,
) -> BSDFSample:
    """A sample whose direction and pdf carry no gradient: `wi`, `f_θ(wi) |cos θ_i| / p`, `p`.

    `wi ~ p` is drawn by `sampler` (usually `bsdf` itself; a frozen copy for gradient
    checks) with its parameters detached, and the weight is recomputed from
    `bsdf.eval`. For `wi ~ p_θ0` held fixed the estimator `f_θ(wi) |cos θ_i| / p_θ0(wi)`
    has the expectation `∫ f_θ |cos θ_i| dω` for every `θ`, so its derivative is an
    unbiased estimate of the integral's; differentiating through the sampler (the
    moved direction, the lobe choice `u[0] < p_s(θ)`) is biased. A delta BSDF (`eval`
    = 0) keeps its own sampler weight: its direction does not depend on the parameters
    that scale it. `f` is taken in transport `mode` (`AbstractBSDF.f`).
    """
    _check_mode(mode)
    s = jax.lax.stop_gradient(sampler.sample(u, jax.lax.stop_gradient(wo), mode))
    if type(bsdf).is_delta:
        # The same direction; the weight carries θ.
        return s._replace(weight=bsdf.sample(u, wo, mode).weight)
    return _sampled(bsdf, s.wi, wo, s.pdf, mode)

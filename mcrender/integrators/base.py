"""What every image integrator shares: the per-sample random numbers and the interface.

A render estimates each pixel's value `I_p = ∫ W_p(x, ω) L(x, ω) dA dω` (the
pixel filter times the radiance arriving at the camera). One *camera sample* is
a ray drawn through the pixel (film position, lens position, time); the
integrator returns one sample of the radiance `L` along it. `mcrender.render`
averages them.
"""

import abc
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from mcrender import rng
from mcrender._typing import RGB, Array, Float, Int, PRNGKey, Scalar, UInt32, Vec3

__all__ = ["AbstractIntegrator", "CameraSample", "Sampler"]


class Sampler(eqx.Module):
    """The random numbers of one camera sample, `U(key, purpose, (pixel, sample, bounce), d)`.

    Each purpose ("film", "lens", "time", "light", "bsdf", "roulette", ...) is
    its own stream and each bounce its own counter, so no two decisions share a
    number and the image does not depend on batch layout or device count.
    """

    key: PRNGKey
    pixel: UInt32[Array, ""]
    sample: UInt32[Array, ""]

    def uniforms(self, purpose: str, num_dims: int, bounce=0) -> Float[Array, " num_dims"]:
        """`num_dims` uniforms in [0, 1) for `purpose` at vertex `bounce` of this sample."""
        counters = (self.pixel, self.sample, jnp.asarray(bounce, jnp.uint32))
        return rng.uniform(rng.stream(self.key, purpose), counters, num_dims)


class CameraSample(NamedTuple):
    """A camera ray `origin + t direction` at `time`, and its sample's random numbers."""

    origin: Vec3
    direction: Vec3
    time: Scalar
    sampler: Sampler


class AbstractIntegrator(eqx.Module):
    """An estimator of the radiance arriving along a camera ray.

    Subclasses are equinox Modules whose fields are their settings (static
    Python values, e.g. `max_depth`) and implement `radiance`, a per-sample
    kernel that `mcrender.render` lifts with `vmap`.
    """

    @abc.abstractmethod
    def radiance(
        self, scene, origin: Vec3, direction: Vec3, time: Scalar, sampler: Sampler
    ) -> tuple[RGB, dict]:
        """One sample of `L(origin, -direction)`: `(rgb, aux)` with `aux` a dict of extras."""

    def sample_values(
        self, scene, camera_sample: Callable[[Int[Array, ""]], CameraSample], num_samples: int
    ) -> Float[Array, "num_samples 3"]:
        """The values `L̂` of camera samples `j = 0, …, num_samples - 1` (forward only).

        `camera_sample(j)` gives sample `j`'s ray and random numbers (a per-sample
        function, vmappable). `mcrender.render` calls this for each chunk of a concrete
        render; the value of sample `j` depends on `j` alone, never on `num_samples`.
        The default vmaps `radiance`; an integrator may schedule its work otherwise
        (the path tracer regenerates finished paths) as long as every sample's value
        stays the same function of its random numbers. Differentiable renders vmap
        `radiance` itself.
        """
        return jax.vmap(lambda j: _radiance_of(self, scene, camera_sample(j)))(
            jnp.arange(num_samples, dtype=jnp.int32)
        )


def _radiance_of(integrator: AbstractIntegrator, scene, sample: CameraSample) -> RGB:
    """`integrator.radiance` of one camera sample, without its aux dict."""
    return integrator.radiance(scene, *sample)[0]

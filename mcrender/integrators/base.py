"""What every integrator shares: the per-sample random numbers and the contract with the film.

A render estimates each pixel's value `I_q = ∫ W_q(x, ω) L(x, ω) dA dω` (the pixel
filter times the radiance arriving at the camera, `mcrender.film`). One *sample* of an
integrator is indexed by `(pixel slot, sample index)` and gives the film either or both
of

- a **camera-sample value**: one sample of the radiance `L` along a camera ray drawn
  through the pixel (film position, lens position, time) — path tracing, AO, direct
  lighting, BDPT's `t ≥ 2` strategies;
- **splats**: contributions to arbitrary raster positions, each an estimate of the whole
  image through the camera's importance — light tracing, BDPT's `t = 1` strategies.

`AbstractIntegrator.estimate` returns both for one sample (`Estimate`); the film adds
them up (`mcrender.film`). An integrator that only estimates radiance along camera rays
implements `radiance` and gets `estimate` for free.
"""

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from mcrender import rng
from mcrender._typing import RGB, Array, Float, Int, PRNGKey, Scalar, UInt32, Vec3
from mcrender._xla import materialize

__all__ = ["AbstractIntegrator", "CameraSample", "Estimate", "Sampler", "Splats"]


class Sampler(eqx.Module):
    """The random numbers of one sample, `U(key, purpose, (pixel, sample, bounce), d)`.

    Each purpose ("film", "lens", "time", "light", "bsdf", "roulette", ...) is
    its own stream and each bounce its own counter, so no two decisions share a
    number and the image does not depend on batch layout or device count.

    `anchor` (the scene's faces, an integer array that is `≥ 0` at run time but unknown
    to the compiler) lets `uniforms` return its numbers materialized
    (`mcrender._xla.materialize`): XLA's CPU backend would otherwise re-hash them in
    every consumer. Without an anchor they are returned as computed.
    """

    key: PRNGKey
    pixel: UInt32[Array, ""]
    sample: UInt32[Array, ""]
    anchor: Int[Array, "..."] | None = None

    def uniforms(self, purpose: str, num_dims: int, bounce=0) -> Float[Array, " num_dims"]:
        """`num_dims` uniforms in [0, 1) for `purpose` at vertex `bounce` of this sample."""
        counters = (self.pixel, self.sample, jnp.asarray(bounce, jnp.uint32))
        return self._materialized(rng.uniform(rng.stream(self.key, purpose), counters, num_dims))

    def per_pixel(self, purpose: str, num_dims: int) -> Float[Array, " num_dims"]:
        """`num_dims` uniforms for `purpose` that depend on the pixel alone (not the sample)."""
        return self._materialized(rng.uniform(rng.stream(self.key, purpose), self.pixel, num_dims))

    def _replace_anchor(self, anchor) -> "Sampler":
        """The same random numbers, materialized on `anchor`."""
        return Sampler(key=self.key, pixel=self.pixel, sample=self.sample, anchor=anchor)

    def _materialized(self, u: Float[Array, " num_dims"]) -> Float[Array, " num_dims"]:
        return u if self.anchor is None else materialize(u, self.anchor)


class CameraSample(NamedTuple):
    """A camera ray `origin + t direction` at `time`, and its sample's random numbers.

    `margin` is the film's pixel-filter radius in pixels: a splat at a raster position up
    to `margin` off the image still reaches a pixel (`Camera.sample_wi`).
    """

    origin: Vec3
    direction: Vec3
    time: Scalar
    sampler: Sampler
    margin: float = 0.5


class Splats(NamedTuple):
    """Contributions `value` to the film at raster positions `position` (`m` per sample).

    `value` is the contribution `C` of the module docstring of `mcrender.film` (already
    divided by every pdf); a zero value is no splat.
    """

    position: Float[Array, "*batch m 2"]
    value: Float[Array, "*batch m 3"]


class Estimate(NamedTuple):
    """What one sample gives the film: its camera-sample value and its splats (or `None`)."""

    value: Float[Array, "*batch 3"]
    splats: Splats | None


class AbstractIntegrator(eqx.Module):
    """An estimator of the image: camera-sample values, splats, or both (module docstring).

    Subclasses are equinox Modules whose fields are their settings (static Python
    values, e.g. `max_depth`). A camera integrator implements `radiance`, a per-sample
    kernel that `mcrender.render` lifts with `vmap`; an integrator that splats
    implements `estimate` and says how many splats one sample makes (`num_splats`).
    """

    def __check_init__(self):
        cls = type(self)
        if cls.radiance is AbstractIntegrator.radiance and (
            cls.estimate is AbstractIntegrator.estimate
        ):
            raise TypeError(
                f"{cls.__name__} must implement `radiance` (a camera integrator) or "
                "`estimate` (values and splats)."
            )

    def radiance(
        self, scene, origin: Vec3, direction: Vec3, time: Scalar, sampler: Sampler
    ) -> tuple[RGB, dict]:
        """One sample of `L(origin, -direction)`: `(rgb, aux)` with `aux` a dict of extras."""
        raise TypeError(
            f"{type(self).__name__} does not estimate the radiance along a camera ray: it "
            "splats its estimates onto the film (render it with mcrender.render)."
        )

    def estimate(self, scene, sample: CameraSample) -> Estimate:
        """One sample's camera-sample value and splats; by default `radiance`, no splats."""
        return Estimate(_radiance_of(self, scene, sample), None)

    def check_traced(self, scene) -> None:
        """Raise if a traced render of `scene` (as its caller traces it) cannot be done.

        `mcrender.render` calls it before its loops, where `scene`'s leaves still show how
        they are being transformed (`jax.jvp`, `jax.grad`, ...). Nothing by default.
        """

    @property
    def num_splats(self) -> int:
        """How many splats one sample makes (a static bound; 0: a camera integrator)."""
        return 0

    @property
    def has_values(self) -> bool:
        """Whether samples have camera-sample values (`False` for a pure light tracer)."""
        return True

    def sample_values(
        self, scene, camera_sample: Callable[[Int[Array, ""]], CameraSample], num_samples: int
    ) -> Estimate:
        """The estimates of samples `j = 0, …, num_samples - 1` (forward only).

        `camera_sample(j)` gives sample `j`'s ray and random numbers (a per-sample
        function, vmappable). `mcrender.render` calls this for each chunk of a concrete
        render; the estimate of sample `j` depends on `j` alone, never on `num_samples`.
        The default vmaps `estimate`; an integrator may schedule its work otherwise
        (the path tracer regenerates finished paths, `mcrender.integrators.wavefront`)
        as long as every sample's estimate stays the same function of its random
        numbers. Differentiable renders vmap `estimate` itself.
        """
        return jax.vmap(lambda j: self.estimate(scene, camera_sample(j)))(
            jnp.arange(num_samples, dtype=jnp.int32)
        )


def _radiance_of(integrator: AbstractIntegrator, scene, sample: CameraSample) -> RGB:
    """`integrator.radiance` of one camera sample, without its aux dict."""
    return integrator.radiance(scene, sample.origin, sample.direction, sample.time, sample.sampler)[
        0
    ]

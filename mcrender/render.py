r"""The renderer: samples of every pixel, processed in chunks, averaged progressively.

Each pixel `q` of the image is the Monte Carlo estimate

    I_q ≈ (1/N) Σ_s v_{s,q},

`v_{s,q}` the film's value of sample `s` of pixel `q`: a camera-sample value (the
integrator's estimate of the radiance along a camera ray drawn through the pixel) plus
the splat image of the sample index's batch of light paths (`mcrender.film` says what
both are, and why each sample index's values are independent). Camera rays come from
the pixel filter (box, tent, Gaussian), jittered on a √N × √N grid when N is a square
(`Strata`), with a lens point (thin lens) and a time over the shutter (motion blur).

Work is laid out as (pixels × a chunk of samples): one jitted function per
scene shape and chunk size evaluates a chunk (a last, shorter chunk compiles
once more; the integrator schedules the chunk's samples, `sample_values`: the path
tracer regenerates ended paths, a differentiated render vmaps `estimate`), and the
host adds its values to per-pixel float64 sums of `v` and `v²` in sample order, so
memory is bounded by the chunk and the image is bitwise independent of the chunking.
Pixels are sharded over `jax.devices()`, each device evaluating its own pixels
(`shard_map`: no cross-device work until the values are gathered); on a CPU,
`use_cpu_cores()` makes one device per core. Every random number is a function of
(key, pixel, sample, bounce, purpose) alone, and each batch's splats are summed in a
fixed order, so the image is bitwise identical on 1 and on N devices and for any chunk
size.

Non-finite samples (NaN, ±inf) are counted per pixel, replaced by 0 and reported with
a warning, and splats that land off the film or are not finite are dropped and
counted: never averaged silently into the image.
"""

import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from mcrender import rng
from mcrender._typing import Array
from mcrender._xla import filter_jit, opaque_constants
from mcrender.film import (
    AOVS,
    FILTERS,
    Strata,
    camera_sample,
    check_aovs,
    film_position,
    first_hit_aovs,
    make_filter,
    splat_image,
    splat_image_traced,
    tent,
)
from mcrender.integrators.base import AbstractIntegrator, Estimate

__all__ = [
    "FILTERS",
    "RenderResult",
    "Strata",
    "compile_seconds",
    "film_position",
    "render",
    "render_progressive",
    "tent",
    "use_cpu_cores",
]

_COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)
_compile_seconds = [0.0]


def _record_compile_time(event: str, seconds: float, **_) -> None:
    if event in _COMPILE_EVENTS:
        _compile_seconds[0] += seconds


jax.monitoring.register_event_duration_secs_listener(_record_compile_time)


def compile_seconds() -> float:
    """Seconds JAX has spent tracing and compiling in this process so far (all functions).

    Differences of it around a call give that call's compile time (what `RenderResult`
    reports, and what benchmarks subtract from wall times).
    """
    return _compile_seconds[0]


class RenderResult(eqx.Module):
    """A rendered image with its per-pixel error estimate.

    **Fields:**

    - `image`: `(H, W, 3)` float32 linear RGB, the per-pixel sample mean.
    - `variance`: `(H, W, 3)` the per-pixel *sample* variance of the camera-sample
      values (`M2 / (N - 1)`); the variance of the pixel estimate is `variance / spp`.
    - `nonfinite`: `(H, W)` how many samples of each pixel were not finite (set to 0).
    - `spp`: samples per pixel accumulated so far.
    - `seconds`: wall time of the samples so far, excluding compilation.
    - `compile_seconds`: time spent tracing and compiling the chunk function.
    - `dropped_splats`: splats dropped because they were not finite or lay beyond the
      filter's reach of every pixel (0 for camera integrators).
    - `aovs`: the first-hit AOVs asked for (`render(..., aovs=...)`), each `(H, W, c)`:
      the per-pixel mean over the camera samples.
    """

    image: np.ndarray
    variance: np.ndarray
    nonfinite: np.ndarray
    spp: int
    seconds: float
    compile_seconds: float
    dropped_splats: int = 0
    aovs: dict = eqx.field(default_factory=dict)

    @property
    def stderr(self) -> np.ndarray:
        """The standard error of each pixel's mean, `√(variance / spp)`."""
        return np.sqrt(self.variance / max(self.spp, 1))


def _chunk_values(
    scene, integrator, key, pixels, first_sample, chunk: int, strata, filt, aovs=(), *,
    traced=False, at=None,
) -> tuple[Estimate, Array | None]:  # fmt: skip
    """The estimates of samples `first_sample + [0, chunk)` of every pixel in `pixels`.

    Sample `j = p · chunk + s` is sample `first_sample + s` of the `p`-th pixel. A
    concrete render lets the integrator schedule its samples (`sample_values`);
    `traced=True` vmaps the per-sample `estimate`, as differentiated renders do, with
    sample `j` computing with `at(j)`'s `(scene, integrator)` (default: the given ones;
    `_render_traced` gives each pixel block its own parameters). Returns the values as
    `(pixels, chunk, 3)` and the splats as `(pixels, chunk, m, ...)` (or `None`), and the
    first-hit AOVs `(pixels, chunk, c)` of the camera samples (or `None`).
    """

    def sample_of(j, scene=scene):
        sample = first_sample + (j % chunk).astype(jnp.uint32)
        return camera_sample(scene, key, pixels[j // chunk], sample, strata, filt)

    num_samples = pixels.shape[0] * chunk
    j = jnp.arange(num_samples, dtype=jnp.int32)
    if traced:
        at = (lambda _: (scene, integrator)) if at is None else at

        def one(i):
            sample_scene, sample_integrator = at(i)
            sample = sample_of(i, sample_scene)
            aov = first_hit_aovs(sample_scene, sample, aovs) if aovs else None
            return sample_integrator.estimate(sample_scene, sample), aov

        (values, splats), aov = jax.vmap(one)(j)
    else:
        values, splats = type(integrator).sample_values(integrator, scene, sample_of, num_samples)
        aov = jax.vmap(lambda i: first_hit_aovs(scene, sample_of(i), aovs))(j) if aovs else None
    by_pixel = lambda x: x.reshape(pixels.shape[0], chunk, *x.shape[1:])  # noqa: E731
    estimate = Estimate(
        by_pixel(values), None if splats is None else jax.tree.map(by_pixel, splats)
    )
    return estimate, None if aov is None else by_pixel(aov)


def _sharded_chunk_values(
    mesh, scene, integrator, key, pixels, first_sample, chunk, strata, filt, aovs
):
    """`_chunk_values` with each device evaluating its own pixels, independently.

    `shard_map` runs the per-device program as written (no cross-device traffic until
    the values are gathered), where the SPMD partitioner would have made the traversal
    loop's termination test and its pool refill global collectives.
    """

    def local(shard):
        return _chunk_values(scene, integrator, key, shard, first_sample, chunk, strata, filt, aovs)

    spec = PartitionSpec("pixels")
    return jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)(pixels)


_render_chunk = filter_jit(_sharded_chunk_values)


class _Accumulator:
    """Per-pixel float64 sums `Σ v` and `Σ v²`, added in sample order on the host.

    Adding one sample index at a time, in order, makes the sums independent of
    how samples were grouped into chunks: the image is bitwise the same for any
    `chunk_spp`. (A per-chunk mean merged with Chan's formula is exact only up
    to rounding, which differs between chunkings.) `slots` are the full-image indices of
    the pixels rendered (all of them, or a crop window's).
    """

    def __init__(self, slots: np.ndarray, resolution, pixel_filter, aov_channels: int = 0):
        self.slots, self.resolution, self.pixel_filter = slots, resolution, pixel_filter
        self.count = 0
        self.sum = np.zeros((slots.size, 3))
        self.sum_sq = np.zeros((slots.size, 3))
        self.aov_sum = np.zeros((slots.size, aov_channels))
        self.nonfinite = np.zeros(slots.size, np.int64)
        self.dropped_splats = 0

    def add(self, values: np.ndarray, splats=None, aovs=None) -> None:
        """Add a chunk: values `(pixels, chunk, 3)`, splats `(pixels, chunk, m, ...)`, AOVs.

        Sample `s`'s value of every pixel is its camera-sample value plus the splat image
        of batch `s` (`mcrender.film.splat_image`).
        """
        finite = np.all(np.isfinite(values), axis=-1)
        self.nonfinite += np.sum(~finite, axis=1)
        values = np.where(finite[..., None], values, 0.0).astype(np.float64)
        for s in range(values.shape[1]):
            value = values[:, s]
            if splats is not None:
                image, dropped = splat_image(
                    self.pixel_filter,
                    splats.position[:, s].reshape(-1, 2),
                    splats.value[:, s].reshape(-1, 3),
                    self.resolution,
                )
                value = value + image[self.slots]
                self.dropped_splats += dropped
            self.sum += value
            self.sum_sq += value**2
            if aovs is not None:
                self.aov_sum += aovs[:, s]
        self.count += values.shape[1]

    def mean(self) -> np.ndarray:
        return self.sum / self.count

    def variance(self) -> np.ndarray:
        if self.count < 2:
            return np.full_like(self.sum, np.nan)
        mean = self.mean()
        return np.maximum(self.sum_sq - self.count * mean**2, 0.0) / (self.count - 1)


def use_cpu_cores(count: int | None = None) -> int:
    """Expose the CPU as `count` JAX devices (default: every usable core) for `render`.

    XLA's CPU backend runs one program on one device mostly on one thread, while
    `render` evaluates each device's pixels independently (`shard_map`), so `N` CPU
    devices render about `N` times as fast on `N` cores (Cornell box, 2 cores: 1.7x;
    `benchmarks/RESULTS.md`); the image is bitwise the same. JAX fixes its device
    count when it first runs an operation, so call this first (the `mcrender` command
    line does); later it changes nothing and says so.

    **Returns:** the number of CPU devices in use.
    """
    count = len(os.sched_getaffinity(0)) if count is None else count
    if count < 1:
        raise ValueError(f"`count` must be a positive int, got {count!r}.")
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:  # the backend is already initialized
        warnings.warn(
            "use_cpu_cores: JAX has already run an operation, so its CPU device count "
            f"stays {jax.device_count('cpu')}; call use_cpu_cores() before any JAX work.",
            stacklevel=2,
        )
    return jax.device_count("cpu")


def _pixel_layout(slots: np.ndarray):
    """The pixel indices `slots` padded to a multiple of the device count, sharded."""
    devices = jax.devices()
    padded = -(-slots.size // len(devices)) * len(devices)
    pixels = slots[np.minimum(np.arange(padded), slots.size - 1)].astype(np.uint32)
    mesh = Mesh(np.asarray(devices), ("pixels",))
    sharding = NamedSharding(mesh, PartitionSpec("pixels"))
    # From a callback, so that under jax.distributed every process supplies its own shards.
    return jax.make_array_from_callback(pixels.shape, sharding, lambda index: pixels[index])


def _to_host(values: jax.Array) -> np.ndarray:
    """The whole array on this host (gathered from every process under jax.distributed)."""
    if values.is_fully_addressable:
        return np.asarray(values)
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(values, tiled=True))


def _check(scene, integrator, spp, chunk_spp, pixel_filter, aovs, crop):
    if not isinstance(integrator, AbstractIntegrator):
        raise TypeError(
            f"`integrator` must be an mcrender integrator (an AbstractIntegrator), "
            f"got {type(integrator).__name__}."
        )
    if not isinstance(spp, int) or spp < 1:
        raise ValueError(f"`spp` must be a positive int, got {spp!r}.")
    if chunk_spp is not None and (not isinstance(chunk_spp, int) or chunk_spp < 1):
        raise ValueError(f"`chunk_spp` must be a positive int or None, got {chunk_spp!r}.")
    make_filter(pixel_filter)  # a clear error for an unknown filter
    if hasattr(scene, "validate_for_rendering"):
        scene.validate_for_rendering()
    _slots(scene.camera.resolution, crop, integrator)
    return check_aovs(aovs)


def _crop_window(crop, resolution) -> tuple[int, int, int, int]:
    """`(x0, y0, x1, y1)` as ints within the film (half-open), or `ValueError`."""
    width, height = resolution
    try:
        x0, y0, x1, y1 = (int(c) for c in crop)
    except (TypeError, ValueError):
        raise ValueError(f"`crop` must be (x0, y0, x1, y1) in pixels, got {crop!r}.") from None
    if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
        raise ValueError(
            f"`crop` {crop!r} must satisfy 0 <= x0 < x1 <= {width} and 0 <= y0 < y1 <= "
            f"{height} (the film is {width}x{height})."
        )
    return x0, y0, x1, y1


def _slots(resolution, crop, integrator) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """`(slots, shown, (w, h))`: the pixels to evaluate, which of them form the image, its size.

    Without a crop window every pixel is both. With one, a camera integrator evaluates
    the window's pixels only (the same pixels and random numbers as the whole image);
    an integrator that splats evaluates every pixel slot, since every light path may
    land in the window, and the image is the window of the whole.
    """
    width, height = resolution
    every = np.arange(width * height)
    if crop is None:
        return every, every, (width, height)
    x0, y0, x1, y1 = _crop_window(crop, resolution)
    xs, ys = np.meshgrid(np.arange(x0, x1), np.arange(y0, y1))
    window = (ys * width + xs).reshape(-1)
    if integrator.num_splats > 0:
        return every, window, (x1 - x0, y1 - y0)
    return window, np.arange(window.size), (x1 - x0, y1 - y0)


def _default_chunk_spp(integrator, spp: int, max_rays_per_chunk: int, num_pixels: int) -> int:
    """Samples per pixel in one chunk: `max_rays_per_chunk` samples, fewer if each has more
    than 8 splats (their buffers are what bounds a chunk's memory then)."""
    samples = max_rays_per_chunk * 8 // max(8, integrator.num_splats)
    return max(1, min(spp, samples // num_pixels))


def _aov_images(aov_mean: np.ndarray, aovs, shape) -> dict:
    """The AOV channels `(pixels, c)` split into named `(h, w, c_name)` images."""
    out, first = {}, 0
    for name in aovs:
        c = AOVS[name]
        out[name] = aov_mean[:, first : first + c].reshape(*shape, c).astype(np.float32)
        first += c
    return out


def render_progressive(
    scene,
    integrator: AbstractIntegrator,
    *,
    spp: int,
    key,
    chunk_spp: int | None = None,
    max_rays_per_chunk: int = 1 << 18,
    pixel_filter: str = "box",
    aovs=(),
    crop=None,
) -> Iterator[RenderResult]:
    """Render, yielding the image accumulated so far after every chunk of samples.

    Arguments as for `render`. The last result yielded is the final image.
    """
    aovs = _check(scene, integrator, spp, chunk_spp, pixel_filter, aovs, crop)
    resolution = scene.camera.resolution
    slots, shown, (width, height) = _slots(resolution, crop, integrator)
    if chunk_spp is None:
        chunk_spp = _default_chunk_spp(integrator, spp, max_rays_per_chunk, slots.size)
    pixels = _pixel_layout(slots)
    strata = Strata.for_spp(spp)
    filt = make_filter(pixel_filter)
    acc = _Accumulator(slots, resolution, filt, sum(AOVS[a] for a in aovs))
    compile_seconds = seconds = 0.0
    for first in range(0, spp, chunk_spp):
        chunk = min(chunk_spp, spp - first)
        start, compiled_before = time.perf_counter(), _compile_seconds[0]
        out = _render_chunk(
            pixels.sharding.mesh,
            scene,
            integrator,
            key,
            pixels,
            jnp.uint32(first),
            chunk,
            strata,
            filt,
            aovs,
        )
        (values, splats), aov = jax.tree.map(lambda x: _to_host(x)[: slots.size], out)
        compiling = _compile_seconds[0] - compiled_before  # JAX's own compile-time events
        compile_seconds += compiling
        acc.add(values, splats, aov)
        seconds += time.perf_counter() - start - compiling
        image_shape = (height, width)
        yield RenderResult(
            image=acc.mean()[shown].reshape(*image_shape, 3).astype(np.float32),
            variance=acc.variance()[shown].reshape(*image_shape, 3).astype(np.float32),
            nonfinite=acc.nonfinite[shown].reshape(image_shape).copy(),
            spp=acc.count,
            seconds=seconds,
            compile_seconds=compile_seconds,
            dropped_splats=acc.dropped_splats,
            aovs=_aov_images(acc.aov_sum[shown] / acc.count, aovs, image_shape),
        )


def render(
    scene,
    integrator: AbstractIntegrator,
    *,
    spp: int,
    key,
    chunk_spp: int | None = None,
    max_rays_per_chunk: int = 1 << 18,
    pixel_filter: str = "box",
    aovs=(),
    crop=None,
    progress: bool = False,
    callback: Callable[[RenderResult], None] | None = None,
) -> RenderResult:
    """Render `scene` with `integrator` at `spp` samples per pixel.

    **Arguments:**

    - `scene`: a `mcrender.scene.Scene` (its camera fixes the resolution).
    - `integrator`: e.g. `PathTracer(...)`, `LightTracer(...)`, `AmbientOcclusion(...)`.
    - `spp`: samples per pixel.
    - `key`: a `jax.random` key; the same key gives the bitwise-same image.
    - `chunk_spp`: samples per pixel in one compiled chunk (default: as many as
      fit `max_rays_per_chunk` camera rays). The image does not depend on it.
    - `pixel_filter`: "box" (uniform over the pixel), "tent" (radius one pixel),
      "gaussian" (truncated, σ = 1/2, radius 3/2 pixels) or an `AbstractFilter`.
    - `aovs`: first-hit values to average per pixel beside the image, the inputs
      denoisers take: any of `"albedo"`, `"normal"`, `"depth"`, `"position"`
      (`mcrender.film.first_hit_aovs`); they come back in `RenderResult.aovs`.
    - `crop`: `(x0, y0, x1, y1)`: render only that window of the film (pixels
      `x0 <= x < x1`, `y0 <= y < y1`), with the same pixels and random numbers as the
      whole image. An integrator that splats still traces every light path (any of them
      may land in the window), so for it a crop saves nothing.
    - `progress`: print a progress bar (samples per second, time left) on stderr.
    - `callback`: called with the `RenderResult` so far after every chunk.

    **Returns:**

    A `RenderResult` (image, per-pixel variance, non-finite counts, timings, AOVs).

    **Differentiable.** Called with a traced scene or key (inside `jax.grad`,
    `jax.jvp`, `jax.jit`, ...), `render` runs as one traceable function and returns a
    `RenderResult` of jax arrays (zero timings; no progress bar, callback or warning):
    the image is then differentiable with respect to the scene's material parameters
    and emitter radiances, e.g.

        jax.grad(lambda a: loss(render(scene_with_albedo(a), integrator, spp=16,
                                       key=key).image))(a)

    Visibility is not differentiated (no edge sampling): the gradient is that of the
    image with every path's geometry held fixed, which is exact for parameters that do
    not move geometry (materials, emission). Memory: reverse mode keeps one chunk of
    `chunk_spp` samples per pixel at a time (`PathTracer(adjoint="replay")` also makes
    it independent of the path depth). Traced renders run on every device too, each
    evaluating its own blocks of pixels (two CPU devices made a 64x64 gradient 1.4-1.9x
    faster, `benchmarks/RESULTS.md` round 8); their image and gradient are bitwise the
    same on 1, 2, 4 or 8 devices (a fixed number of pixel blocks, `GRADIENT_BLOCKS`,
    each with its own copy of the parameters; `_render_traced`).
    """
    if _is_traced(scene, integrator, key):
        aovs = _check(scene, integrator, spp, chunk_spp, pixel_filter, aovs, crop)
        slots, shown, shape = _slots(scene.camera.resolution, crop, integrator)
        if chunk_spp is None:
            chunk_spp = _default_chunk_spp(integrator, spp, max_rays_per_chunk, slots.size)
        filt = make_filter(pixel_filter)
        return _render_traced(
            scene, integrator, spp, key, min(chunk_spp, spp), filt, aovs, (slots, shown, shape)
        )
    rng.seed_words(key)  # a clear error for a bad key before any tracing
    result = None
    for result in render_progressive(
        scene,
        integrator,
        spp=spp,
        key=key,
        chunk_spp=chunk_spp,
        max_rays_per_chunk=max_rays_per_chunk,
        pixel_filter=pixel_filter,
        aovs=aovs,
        crop=crop,
    ):
        if progress:
            _print_progress(result, spp, result.image.shape[0] * result.image.shape[1])
        if callback is not None:
            callback(result)
    if progress:
        print(file=sys.stderr)
    bad = int(result.nonfinite.sum())
    if bad:
        samples = spp * result.image.shape[0] * result.image.shape[1]
        warnings.warn(
            f"{bad} of {samples} samples were not finite (NaN or inf) and were "
            f"counted as 0; `RenderResult.nonfinite` shows where.",
            RuntimeWarning,
            stacklevel=2,
        )
    if result.dropped_splats:
        warnings.warn(
            f"{result.dropped_splats} splats were dropped: not finite, or beyond the pixel "
            "filter's reach of every pixel (`RenderResult.dropped_splats`).",
            RuntimeWarning,
            stacklevel=2,
        )
    return result


def _is_traced(*trees) -> bool:
    """Whether any leaf is a tracer (the call is inside `jax.grad`, `jax.jit`, ...)."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(trees))


GRADIENT_BLOCKS = 8
"""Pixel blocks of a traced render, a number that does not depend on the device count."""


def _gradient_blocks(devices: int) -> int:
    """`GRADIENT_BLOCKS`, or the device count where that does not divide it."""
    return GRADIENT_BLOCKS if GRADIENT_BLOCKS % devices == 0 else devices


COPIED_PARAMETER_SIZE = 4096
"""Traced float arrays up to this many elements get a copy per pixel block (each sample
reads its block's copy, so larger ones could cost a copy per sample)."""


def _is_copied(x) -> bool:
    """Whether `x` is a traced float array small enough to copy per block (a parameter)."""
    return (
        isinstance(x, jax.core.Tracer)
        and jnp.issubdtype(x.dtype, jnp.inexact)
        and x.size <= COPIED_PARAMETER_SIZE
    )


def _per_block_copies(tree, blocks: int):
    """`(copies, fixed)`: the traced float leaves of `tree` stacked `blocks` times, and the rest.

    Block `b` computes with copy `b`, so reverse mode gives each block its own cotangent,
    and the transpose of the stack adds the `blocks` cotangents one after another in
    block order, the same on any device count. (A leaf shared by every device has its
    cotangent summed over the devices instead, which rounds differently on 1 and on 2.)
    Only parameters are copied (`COPIED_PARAMETER_SIZE`: albedos, radiances, BRDF
    parameters); a larger traced array, such as a traced mesh or a measured table, is
    shared, and its gradient is the same on any device count up to that rounding.
    """
    traced, fixed = eqx.partition(tree, _is_copied)
    return jax.tree.map(lambda x: jnp.stack([x] * blocks), traced), fixed


def _render_traced(
    scene, integrator, spp: int, key, chunk_spp: int, filt, aovs, layout
) -> RenderResult:
    r"""`render` as one traceable function: differentiable, jittable, no host work.

    The same estimate `I_q = (1/N) Σ_s v_{s,q}` as the host loop, with float32 sums
    (equal up to summation rounding). The pixel slots are cut into `B` blocks
    (`GRADIENT_BLOCKS`), each device evaluates its own blocks (`shard_map`), and every
    sample computes with its block's copy of the traced parameters
    (`_per_block_copies`). Reverse mode then scatters each sample's cotangent into its
    block's copy in sample order, and the transpose of the copying adds the blocks'
    gradients in block order: image and gradient are bitwise the same on any device
    count that divides `B`. A chunk's splat image, made by the light paths of every
    block, is the blocks' splat images added in block order. (A `lax.map` over the
    blocks, each with its copy, was as exact but compiled 1.3-2 s longer: its reverse
    pass stacks every residual of the block.) Chunks of
    `chunk_spp` samples run in a `lax.scan` whose body is `jax.checkpoint`-ed, so reverse
    mode keeps one chunk's intermediate values at a time (it recomputes each chunk's
    forward pass during the backward pass). The scene's concrete arrays (the mesh a
    user's closure holds) reach the samples as run-time values (`opaque_constants`):
    as compile-time constants they made a differentiated render of a 36-triangle box
    run 1.4-1.9x slower and compile 2-4 s longer. Samples past `spp` in the last chunk are
    masked out; non-finite samples count 0 and are counted in `nonfinite` (no warning
    can be raised under a trace).
    """
    slots, shown, (width, height) = layout
    resolution = scene.camera.resolution
    strata = Strata.for_spp(spp)
    offsets = jnp.arange(0, spp, chunk_spp, dtype=jnp.uint32)
    devices = jax.devices()
    blocks = _gradient_blocks(len(devices))
    padded = -(-slots.size // blocks) * blocks
    index = np.minimum(np.arange(padded), slots.size - 1)
    pixels = jnp.asarray(slots[index], jnp.uint32).reshape(blocks, -1)
    live = jnp.asarray(np.arange(padded) < slots.size).reshape(blocks, -1)
    integrator.check_traced(scene)
    copies, fixed = _per_block_copies((scene, integrator), blocks)
    aov_channels = sum(AOVS[a] for a in aovs)
    mesh = Mesh(np.asarray(devices), ("pixels",))

    def local(pixels, live, copies):
        """The device's blocks: `(blocks / devices, pixels per block)`."""
        fixed_values = opaque_constants(fixed)

        def chunk_values(first):
            """The device's chunk: sample `j` computes with its block's parameter copy.

            Reverse mode scatters each sample's cotangent into its block's copy, in sample
            order; the per-block splat images are added in block order.
            """
            samples_per_block = pixels.shape[1] * chunk_spp

            def at(j):
                copy = jax.tree.map(lambda c: c[j // samples_per_block], copies)
                return eqx.combine(copy, fixed_values)

            (values, splats), aov = _chunk_values(
                scene, integrator, key, pixels.reshape(-1), first, chunk_spp, strata, filt,
                aovs, traced=True, at=at,
            )  # fmt: skip
            blocked = lambda x: x.reshape(*pixels.shape, *x.shape[1:])  # noqa: E731
            values, aov = blocked(values), None if aov is None else blocked(aov)
            if splats is None:
                return values, None, aov
            splats = jax.tree.map(blocked, splats)

            def block_images(block):
                position, value, block_live = block
                value = jnp.where(block_live[:, None, None, None], value, 0.0)

                def image(p, v):
                    return splat_image_traced(filt, p.reshape(-1, 2), v.reshape(-1, 3), resolution)

                return jax.vmap(image, in_axes=1, out_axes=(1, 0))(position, value)[0]

            images = jax.lax.map(block_images, (splats.position, splats.value, live))
            return values, images, aov

        def add_chunk(sums, first):
            values, images, aov = chunk_values(first)
            if images is not None:  # each sample index's splat image, (pixels, chunk, 3)
                every = jax.lax.all_gather(images, "pixels", tiled=True)
                images = every[0]
                for b in range(1, every.shape[0]):  # every block's light paths, in order
                    images = images + every[b]
                values = values + images[pixels.astype(jnp.int32)]
            values = values.reshape(-1, *values.shape[2:])
            aov = None if aov is None else aov.reshape(-1, *aov.shape[2:])
            in_range = ((first + jnp.arange(chunk_spp, dtype=jnp.uint32)) < spp)[None, :]
            finite = jnp.all(jnp.isfinite(values), axis=-1)
            values = jnp.where((finite & in_range)[..., None], values, 0.0)
            total, total_sq, bad, aov_total = sums
            if aov is not None:
                aov_total = aov_total + jnp.sum(jnp.where(in_range[..., None], aov, 0.0), axis=1)
            return (
                total + jnp.sum(values, axis=1),
                total_sq + jnp.sum(values * values, axis=1),
                bad + jnp.sum(~finite & in_range, axis=1),
                aov_total,
            ), None

        n = pixels.size
        zeros = jnp.zeros((n, 3), jnp.float32)
        sums = (zeros, zeros, jnp.zeros(n, jnp.int32), jnp.zeros((n, aov_channels), jnp.float32))
        if offsets.shape[0] == 1:
            sums, _ = add_chunk(sums, offsets[0])
        else:
            sums, _ = jax.lax.scan(jax.checkpoint(add_chunk), sums, offsets)
        return sums

    spec = PartitionSpec("pixels")
    sums = jax.shard_map(
        local, mesh=mesh, in_specs=(spec, spec, spec), out_specs=spec, check_vma=False
    )(pixels, live, copies)
    total, total_sq, bad, aov_total = (x[: slots.size][shown] for x in sums)
    mean = total / spp
    variance = jnp.maximum(total_sq - spp * mean * mean, 0.0) / max(spp - 1, 1)
    shape = (height, width)
    aov_images, first = {}, 0
    for name in aovs:
        c = AOVS[name]
        aov_images[name] = (aov_total[:, first : first + c] / spp).reshape(*shape, c)
        first += c
    return RenderResult(
        image=mean.reshape(*shape, 3),
        variance=variance.reshape(*shape, 3),
        nonfinite=bad.reshape(shape),
        spp=spp,
        seconds=0.0,
        compile_seconds=0.0,
        aovs=aov_images,
    )


def _print_progress(result: RenderResult, spp: int, num_pixels: int) -> None:
    rate = result.spp * num_pixels / max(result.seconds, 1e-9)
    left = (spp - result.spp) * num_pixels / rate
    width = 30
    filled = int(width * result.spp / spp)
    bar = "#" * filled + "-" * (width - filled)
    print(
        f"\r[{bar}] {result.spp}/{spp} spp  {rate / 1e6:6.2f} M samples/s  {left:6.1f} s left",
        end="",
        file=sys.stderr,
        flush=True,
    )

r"""Stochastic progressive photon mapping (Hachisuka and Jensen 2009): consistent in one run.

**Why SPPM and not PPM.** Progressive photon mapping (Hachisuka, Ogaki and Jensen 2008)
fixes each pixel's *hit points* in a first ray-tracing pass and refines the radiance
estimate at those points with passes of photons: a pixel converges to the radiance at
its fixed points, so antialiasing, depth of field, motion blur and glossy reflections
need many hit points per pixel, stored for the whole run. Stochastic PPM draws a fresh
*visible point* per pixel in every pass (a new camera sample: film position, lens,
time) and shares the photon statistics per pixel, so it converges to the pixel's
*integral* with one point per pixel in memory; each pass is one camera sample of every
pixel, which is what `mcrender.film.camera_sample` already gives, so the image is the
same estimator as the others' at the pixel level.

**A pass** `i = 0, 1, ...`:

1. every pixel traces camera sample `i` through delta surfaces to its visible point `x`
   (`trace_to_surface`: `c` segments, throughput `β`), adding the emission it sees and
   next-event estimation at `x` to the pixel's direct sum `Σ L_d`;
2. `photons_per_pass` fresh light paths store their photons of depth `k ≥ 2`
   (`trace_photons(min_depth=2)`: the direct light is NEE's), with power `Φ_p = β_k / N`,
   and a kd-tree over them (host);
3. each pixel gathers the photons within its radius `R_i` of `x` (`radius_search`):
   `M_i` of them on `x`'s surface (normal test) and the flux
   `Φ_i = β Σ_p f(x, ω_p, ω_o) (|n_s·ω_p|/|n_g·ω_p|) Φ_p` over those whose depth fits
   (`c + k ≤ max_depth`); then, as Hachisuka's radius reduction with `α ∈ (0, 1)`,

       N_{i+1} = N_i + α M_i,    R_{i+1} = R_i √(N_{i+1} / (N_i + M_i)),
       τ_{i+1} = (τ_i + Φ_i) (R_{i+1} / R_i)²,

   (nothing changes where `M_i = 0`). After `n` passes the pixel is

       L̂ = (1/n) Σ_i L_d,i + τ_n / (n π R_n²).

**Bias and consistency.** The direct part is unbiased. The photon part is a density
estimate over a disc of radius `R_n` whose bias is `O(R_n²)` (the density's curvature)
in the interior of a surface and `O(R_n)` at its edges; keeping the fraction `α` of the
new photons lets `R_n → 0` while the photon count inside the disc still grows, so the
variance goes to zero too: the estimator is **consistent**. For `α = 2/3` (the default)
`R_n² ∝ n^{-(1-α)} = n^{-1/3}` where the density is smooth, so the bias falls as
`n^{-1/3}` and the variance as `n^{-α} = n^{-2/3}`: the RMSE falls as `n^{-1/3}`, the rate
`experiments/photon_mapping.py` measures. (`α` closer to 1 keeps the radius larger: less
noise, slower bias decay.)

**Initial radius.** `initial_radius=None` (default) gives each pixel `R_0` = the
distance from its pass-0 visible point to the `initial_k`-th nearest photon of a *pilot*
photon pass (its own random numbers, not used in the estimate, so `R_0` is independent
of the photons it then gathers); pixels without one take the median of the others.

**Accumulation and determinism.** `N`, `τ`, `R` and the direct sums are float64 on
the host; the photon passes and the visible points depend on the key and the settings
alone, so the image is a deterministic function of the key. The direct part's samples
are i.i.d. across passes but the photon part's are not (the radius of pass `i` depends on
the earlier ones), so `RenderResult.variance` is `NaN`: measure SPPM's error against a
reference, or across independent keys.

Random numbers: camera samples as `render`'s (`camera_sample`, sample index = the
pass), then `"bsdf"` and `"light"` as `PhotonMapper`'s camera path; photon passes on the
stream `"sppm photons"` with `sample = pass`, the pilot on `"sppm pilot"`.
"""

import math
import sys
import time
import warnings
from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec

from mcrender import rng
from mcrender._xla import filter_jit, ordered_sum
from mcrender.film import Strata, camera_sample, make_filter
from mcrender.geometry import knn, radius_search
from mcrender.integrators.path import RR_MODES
from mcrender.integrators.photon_mapping import (
    _check_depth,
    direct_lighting,
    photon_mask,
    reflected_weights,
    trace_to_surface,
)
from mcrender.integrators.photons import (
    _as_map,
    _device_mesh,
    _photon_tracer,
    _trace_stored,
    available_memory,
    photon_capacity,
)
from mcrender.render import RenderResult, compile_seconds

__all__ = ["StochasticPPM", "render_progressive_photons"]


class StochasticPPM(eqx.Module):
    r"""The settings of stochastic progressive photon mapping (module docstring).

    **Fields** (static):

    - `photons_per_pass`: light paths `N` traced per pass (default 100,000).
    - `alpha`: the fraction of new photons kept, `α ∈ (0, 1)` (default 2/3).
    - `initial_radius`: `R_0` in scene units for every pixel, or `None` (default) for
      the pilot pass's `initial_k`-th neighbour distance per pixel.
    - `initial_k`: neighbours for the automatic `R_0` (default 16).
    - `max_lookup`: photons listed per pixel and pass (`radius_search`'s `max_count`,
      default 256): a pixel with more within its radius has its flux and count scaled
      by `count / max_lookup` and is reported in a warning.
    - `max_depth`: segments of the whole path (default 8, at least 2), or `None` with
      roulette; `rr`, `rr_depth`, `depth_bound`: the photon paths', as `LightTracer`'s.
    - `pixel_filter`: the film's (default `"box"`); camera samples as `render`'s.
    """

    photons_per_pass: int = eqx.field(static=True, default=100_000)
    alpha: float = eqx.field(static=True, default=2.0 / 3.0)
    initial_radius: float | None = eqx.field(static=True, default=None)
    initial_k: int = eqx.field(static=True, default=16)
    max_lookup: int = eqx.field(static=True, default=256)
    max_depth: int | None = eqx.field(static=True, default=8)
    rr: str | None = eqx.field(static=True, default=None)
    rr_depth: int = eqx.field(static=True, default=3)
    depth_bound: int = eqx.field(static=True, default=64)
    pixel_filter: str = eqx.field(static=True, default="box")

    def __check_init__(self):
        for name in ("photons_per_pass", "initial_k", "max_lookup", "rr_depth", "depth_bound"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"`{name}` must be a positive int, got {value!r}.")
        if not isinstance(self.alpha, (int, float)) or not 0.0 < self.alpha < 1.0:
            raise ValueError(
                f"`alpha` (the fraction of new photons kept) must lie in (0, 1), got "
                f"{self.alpha!r}: 1 would never shrink the radius (not consistent), 0 would "
                "keep no photon."
            )
        r = self.initial_radius
        if r is not None and (
            not isinstance(r, (int, float)) or isinstance(r, bool) or not 0.0 < r < math.inf
        ):
            raise ValueError(
                f"`initial_radius` must be a positive finite distance (scene units) or None "
                f"(automatic), got {r!r}."
            )
        if self.rr not in RR_MODES:
            raise ValueError(
                f"`rr` (Russian roulette) must be None, 'throughput' or 'albedo', got {self.rr!r}."
            )
        _check_depth(self.max_depth, self.rr)
        make_filter(self.pixel_filter)

    @property
    def num_segments(self) -> int:
        """The largest number of segments: `max_depth`, or `depth_bound` without a limit."""
        return self.depth_bound if self.max_depth is None else self.max_depth


class _State(NamedTuple):
    """The per-pixel statistics on the host (float64): module docstring's `N`, `τ`, `R`."""

    count: np.ndarray  # N
    tau: np.ndarray  # (pixels, 3)
    radius: np.ndarray  # R
    direct: np.ndarray  # (pixels, 3) Σ L_d
    nonfinite: np.ndarray  # (pixels,)
    passes: int


def _update(state: _State, alpha: float, flux, found, direct) -> _State:
    """One pass's radius reduction (module docstring), non-finite values counted as 0."""
    flux = np.asarray(flux, np.float64)
    found = np.asarray(found, np.float64)
    direct = np.asarray(direct, np.float64)
    bad = ~(np.all(np.isfinite(flux), axis=1) & np.all(np.isfinite(direct), axis=1))
    bad |= ~np.isfinite(found)
    flux = np.where(bad[:, None], 0.0, flux)
    found = np.where(bad, 0.0, found)
    direct = np.where(bad[:, None], 0.0, direct)
    gained = state.count + alpha * found
    shrink = np.where(found > 0, gained / np.maximum(state.count + found, 1e-300), 1.0)
    radius = state.radius * np.sqrt(shrink)
    return _State(
        count=gained,
        tau=(state.tau + flux) * shrink[:, None],
        radius=radius,
        direct=state.direct + direct,
        nonfinite=state.nonfinite + bad,
        passes=state.passes + 1,
    )


def _image(state: _State, height: int, width: int) -> np.ndarray:
    """`(1/n) Σ L_d + τ / (n π R²)` as an `(H, W, 3)` float32 image."""
    n = max(state.passes, 1)
    area = np.pi * state.radius**2
    photons = np.where(area[:, None] > 0, state.tau / np.maximum(area, 1e-300)[:, None], 0.0)
    return ((state.direct + photons) / n).reshape(height, width, 3).astype(np.float32)


def _per_device(fn, *sharded):
    """`fn(*sharded)` with the leading axis of every argument split over the devices.

    Each device evaluates its own rows (`shard_map`, as `render` does for pixels); the
    leading axis must be a multiple of the device count (`_padded_pixels`).
    """
    spec = PartitionSpec("paths")
    return jax.shard_map(fn, mesh=_device_mesh(), in_specs=spec, out_specs=spec, check_vma=False)(
        *sharded
    )


def _padded_pixels(num_pixels: int) -> jax.Array:
    """The pixel indices, padded (last pixel repeated) to a multiple of the device count."""
    devices = jax.device_count()
    padded = -(-num_pixels // devices) * devices
    return jnp.minimum(jnp.arange(padded, dtype=jnp.uint32), num_pixels - 1)


@filter_jit
def _visible_points(scene, sppm: StochasticPPM, key, pass_index, strata, pixels):
    """Every pixel's camera sample `pass_index` to its visible point: `(vp, L_d)`."""
    D = sppm.num_segments
    filt = make_filter(sppm.pixel_filter)

    def one(pixel):
        sample = camera_sample(scene, key, pixel, pass_index, strata, filt)
        vp = trace_to_surface(
            scene, sample.sampler, sample.origin, sample.direction, sample.time, D,
            count_emission=True,
        )  # fmt: skip
        c = vp.segments
        nee = direct_lighting(scene, sample.sampler, vp.si, c - 1, vp.found & (c + 1 <= D))
        return vp, vp.emitted + vp.beta * nee

    return _per_device(jax.vmap(one), pixels)


@filter_jit
def _gathered(scene, sppm: StochasticPPM, pmap, vp, radius):
    """Each pixel's photons within `radius` of its visible point: `(Φ_i, M_i, overflow)`."""
    D = sppm.num_segments

    def one(vp_one, index, count, overflow):
        si, c = vp_one.si, vp_one.segments
        same_surface, direction, power, depth = photon_mask(pmap, index, si, si.wo)
        ok = same_surface & (depth <= D - c)
        weights = reflected_weights(scene, si, si.wo, direction, power, ok)  # (3, m)
        listed = ordered_sum((index >= 0).astype(jnp.float32))
        scale = jnp.where(overflow, count.astype(jnp.float32) / jnp.maximum(listed, 1.0), 1.0)
        flux = vp_one.beta * ordered_sum(weights, axis=1) * scale
        found = ordered_sum(same_surface.astype(jnp.float32)) * scale
        live = vp_one.found
        return jnp.where(live, flux, 0.0), jnp.where(live, found, 0.0), overflow & live

    def local(vp, radius):
        ball = radius_search(pmap.tree, vp.si.position, radius, sppm.max_lookup)
        return jax.vmap(one)(vp, ball.index, ball.count, ball.overflow)

    return _per_device(local, vp, radius)


@filter_jit
def _pilot_radius(pmap, vp, k: int):
    """The distance from each visible point to its `k`-th nearest pilot photon (inf: none)."""

    def local(vp):
        neighbours = knn(pmap.tree, vp.si.position, k)
        return jnp.where(vp.found, neighbours.radius, jnp.inf)

    return _per_device(local, vp)


def _initial_radius(sppm, scene, pilot, vp, pixels: int) -> np.ndarray:
    """`R_0` of the first `pixels` visible points: the setting, or the pilot's
    `initial_k`-th neighbour distance (the median of the others where there is none)."""
    if sppm.initial_radius is not None:
        return np.full(pixels, float(sppm.initial_radius))
    k = min(sppm.initial_k, pilot.capacity)
    radius = np.asarray(_pilot_radius(pilot, vp, k), np.float64)[:pixels]
    finite = np.isfinite(radius) & (radius > 0)
    if finite.any():
        fallback = float(np.median(radius[finite]))
    else:  # no photon of depth >= 2 near any pixel: the radius matters nowhere yet
        lo, hi = scene.bounds()
        fallback = float(np.linalg.norm(hi - lo)) / 100.0
    return np.where(finite, radius, fallback)


def render_progressive_photons(
    scene,
    sppm: StochasticPPM,
    *,
    passes: int,
    key,
    progress: bool = False,
    callback: Callable[[RenderResult], None] | None = None,
    memory_limit: int | None = None,
) -> RenderResult:
    """Render `scene` by `passes` passes of stochastic progressive photon mapping.

    **Arguments:**

    - `scene`: a `Scene` with a camera, a light and a non-delta surface.
    - `sppm`: the `StochasticPPM` settings.
    - `passes`: camera samples per pixel, each followed by a photon pass.
    - `key`: a `jax.random` key; the same key gives the same image.
    - `progress`: print a progress bar on stderr.
    - `callback`: called with the `RenderResult` after every pass (convergence studies).
    - `memory_limit`: bytes a pass's photons may take (default: half the available).

    **Returns:**

    A `RenderResult`: `image` (module docstring's `L̂`), `variance` `NaN` (the passes are
    not independent), `nonfinite` (passes whose values were not finite, counted 0),
    `spp = passes`, `seconds` without compilation, `compile_seconds`.
    """
    if not isinstance(sppm, StochasticPPM):
        raise TypeError(f"`sppm` must be a StochasticPPM, got {type(sppm).__name__}.")
    if not isinstance(passes, int) or isinstance(passes, bool) or passes < 1:
        raise ValueError(f"`passes` must be a positive int, got {passes!r}.")
    rng.seed_words(key)
    scene.validate_for_rendering()
    tracer, batch = _photon_tracer(
        scene, sppm.photons_per_pass, "global", 2, sppm.max_depth, sppm.rr, sppm.rr_depth,
        sppm.depth_bound, None, 8192,
    )  # fmt: skip
    limit = available_memory() if memory_limit is None else memory_limit
    width, height = scene.camera.resolution
    pixels = width * height
    strata = Strata.for_spp(passes)
    photon_key = rng.stream(key, "sppm photons")
    compiled_before, start = compile_seconds(), time.perf_counter()

    def photon_pass(stream, index, capacity):
        arrays, stored = _trace_stored(
            scene, tracer, stream, sppm.photons_per_pass, "global", 2, index, batch, 8192, limit
        )
        capacity = max(capacity, photon_capacity(stored))
        return _as_map(arrays, stored, sppm.photons_per_pass, capacity), capacity

    pilot, capacity = photon_pass(rng.stream(key, "sppm pilot"), 0, 16)
    # Room for the pass-to-pass spread, and for a full lookup list (radius_search).
    capacity = photon_capacity(max(int(1.25 * pilot.num_stored) + 1, sppm.max_lookup))
    state = None
    overflows = 0
    result = None
    padded = _padded_pixels(pixels)
    for i in range(passes):
        vp, direct = _visible_points(scene, sppm, key, jnp.uint32(i), strata, padded)
        if state is None:
            radius0 = _initial_radius(sppm, scene, pilot, vp, pixels)
            z = np.zeros(pixels)
            state = _State(z, np.zeros((pixels, 3)), radius0, np.zeros((pixels, 3)),
                           np.zeros(pixels, np.int64), 0)  # fmt: skip
        pmap, capacity = photon_pass(photon_key, i, capacity)
        radius = np.concatenate([state.radius, state.radius[-1:].repeat(len(padded) - pixels)])
        flux, found, overflow = _gathered(scene, sppm, pmap, vp, jnp.asarray(radius, jnp.float32))
        flux, found, direct = (np.asarray(x)[:pixels] for x in (flux, found, direct))
        overflows += int(np.asarray(overflow)[:pixels].sum())
        state = _update(state, sppm.alpha, flux, found, direct)
        compiling = compile_seconds() - compiled_before
        result = RenderResult(
            image=_image(state, height, width),
            variance=np.full((height, width, 3), np.nan, np.float32),
            nonfinite=state.nonfinite.reshape(height, width).copy(),
            spp=state.passes,
            seconds=time.perf_counter() - start - compiling,
            compile_seconds=compiling,
        )
        if progress:
            _print_progress(result, passes, sppm.photons_per_pass)
        if callback is not None:
            callback(result)
    if progress:
        print(file=sys.stderr)
    if overflows:
        warnings.warn(
            f"{overflows} pixel lookups found more than max_lookup = {sppm.max_lookup} photons "
            "within their radius; their flux was scaled from the photons listed. Raise "
            "`max_lookup` or lower `initial_radius` / `initial_k`.",
            RuntimeWarning,
            stacklevel=2,
        )
    bad = int(result.nonfinite.sum())
    if bad:
        warnings.warn(
            f"{bad} pixel passes were not finite and were counted as 0 (`RenderResult.nonfinite`).",
            RuntimeWarning,
            stacklevel=2,
        )
    return result


def _print_progress(result: RenderResult, passes: int, photons: int) -> None:
    rate = result.spp * photons / max(result.seconds, 1e-9)
    left = (passes - result.spp) * result.seconds / max(result.spp, 1)
    width = 30
    filled = int(width * result.spp / passes)
    bar = "#" * filled + "-" * (width - filled)
    print(
        f"\r[{bar}] pass {result.spp}/{passes}  {rate / 1e6:6.3f} M photon paths/s  "
        f"{left:6.1f} s left",
        end="",
        file=sys.stderr,
        flush=True,
    )

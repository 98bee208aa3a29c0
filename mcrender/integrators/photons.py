r"""Photon tracing: light paths whose non-delta vertices are stored as photons, and photon maps.

**What a photon is.** A light path (`mcrender.integrators.light`: an emitted ray from
`Emitters.sample_le`, continued by sampling the adjoint BSDF, roulette from `rr_depth`
on) reaches vertex `y_k` after `k` segments with throughput

    β_1 = L_e |cos θ_0| / (p_A(y_0) p_ω),    β_{k+1} = β_k f*(y_k) |cos θ_k| / p(ω_k).

At every vertex on a surface that is not a Dirac delta the path leaves a *photon*:
its position `y_k`, its incident direction `ω_p` (towards `y_{k-1}`), its power
`Φ_p = β_k / N` (`N` the number of emitted paths of the map: the normalization), the
geometric normal of its surface on the side it arrived from, and its depth `k`. For any
region `A` of the surfaces and any direction set, `Σ_{p ∈ A} Φ_p` is an **unbiased**
estimate of the flux the light (paths of up to `max_depth` segments in all, see below)
brings to `A` from those directions: a photon map is a Monte Carlo estimate of the
incident flux density, which density estimation (`mcrender.integrators.density`) turns
into reflected radiance.

**Two maps, as Jensen's.** The *global* map keeps every photon (paths `L (S|D)* D`,
`S` a delta vertex, `D` a non-delta one); with `min_depth = 2` (progressive photon
mapping) it leaves out the direct photons `k = 1`, which next-event estimation
computes better. The *caustic* map keeps the photons of paths `L S+ D` only: the first
non-delta vertex after one or more delta vertices and nothing else; those paths end
there, so a caustic pass is cheap and can shoot many more paths.

**Depth.** `max_depth = D` counts the segments of the whole path, camera end included
(the path tracer's convention): a photon at `y_k` can serve a camera path of `c ≥ 1`
segments only if `c + k ≤ D`, so photons are stored for `k ≤ D - 1` and each keeps its
`k` for the lookups to check (`mcrender.integrators.photon_mapping`).

**Memory and shapes.** Paths are traced in batches of `batch_paths` (one compiled
program for every batch: the path index is traced), each a wavefront
(`mcrender.integrators.wavefront.run_wavefront`) whose step `i` of path `j` emits the
photon of vertex `y_{i+1}` into slot `(j, i)`; the host keeps the valid slots in path
order, so the map is the same for any batch size and device. The stored photons are
padded to a fixed `capacity` (by default the next power of two, so that consecutive
passes usually keep their shapes and the queries do not recompile) with a validity
mask, and the kd-tree (`mcrender.geometry.build_kdtree`) is built on the host. The
first batch measures how many photons a path stores; a budget whose projected maps do
not fit in the memory available is refused with what it would need.

Random numbers: the light path's (`"emit"`, `"bsdf"`, `"roulette"`) from a sampler
with `pixel = j` (the path index) and `sample = pass_index`, on the key given, which
callers derive from their own (`rng.stream(key, "photons ...")`) so that photon paths
and camera samples never share numbers.
"""

import os

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, PartitionSpec

from mcrender._typing import RGB, Array, Bool, Float, Int, Vec3
from mcrender._xla import filter_jit
from mcrender.frame import dot
from mcrender.geometry import KDTree, build_kdtree
from mcrender.integrators.base import Sampler
from mcrender.integrators.light import LightTracer, emitted_path, idle_path
from mcrender.integrators.wavefront import Walk, run_wavefront

__all__ = [
    "BYTES_PER_PHOTON",
    "MAP_KINDS",
    "PhotonMap",
    "available_memory",
    "photon_capacity",
    "trace_photons",
]

MAP_KINDS = ("global", "caustic")
"""Which photons a pass stores: every non-delta vertex, or the `L S+ D` vertices only."""

BYTES_PER_PHOTON = 52 + 20
"""Device memory per stored photon: 13 four-byte fields, plus ~20 bytes of kd-tree."""

_RECORDS_PER_BATCH = 1 << 20
"""A batch's emit buffer holds at most this many photon slots (paths x steps), ~53 MB."""


class PhotonMap(eqx.Module):
    """The photons of one map as fixed-capacity arrays, with their kd-tree.

    **Fields** (rows `≥ num_stored` are padding; `tree` never returns them):

    - `tree`: the `KDTree` over `position` (its `num_points` is the stored count).
    - `position`: `(n, 3)` where the photon landed, `y_k`.
    - `direction`: `(n, 3)` its incident direction `ω_p`, unit, pointing back along
      the path (towards `y_{k-1}`).
    - `power`: `(n, 3)` its flux `Φ_p = β_k / N`, already divided by the number of
      emitted paths `N`.
    - `normal`: `(n, 3)` the geometric normal of its surface, on the side of `ω_p`.
    - `depth`: `(n,)` int32, the segments `k` of the light path up to the photon.
    - `num_paths`: `N`, the light paths emitted for this map (float32 scalar).
    """

    tree: KDTree
    position: Float[Array, "n 3"]
    direction: Float[Array, "n 3"]
    power: Float[Array, "n 3"]
    normal: Float[Array, "n 3"]
    depth: Int[Array, " n"]
    num_paths: Float[Array, ""]

    @property
    def capacity(self) -> int:
        """Rows of the photon arrays (static)."""
        return self.tree.capacity

    @property
    def num_stored(self) -> int:
        """How many photons are stored (host)."""
        return int(self.tree.num_points)


class _PhotonPath(eqx.Module):
    """A photon path: the light path and whether every vertex so far was a delta."""

    path: object  # mcrender.integrators.light._LightPath
    specular: Bool[Array, ""]


class _Photon(eqx.Module):
    """One step's photon record (the walk's emit): `store` says whether it is one."""

    position: Vec3
    direction: Vec3
    power: RGB
    normal: Vec3
    depth: Int[Array, ""]
    store: Bool[Array, ""]


def photon_capacity(num_stored: int) -> int:
    """The default capacity of a map of `num_stored` photons: the next power of two (≥ 16)."""
    return max(16, 1 << max(0, int(num_stored - 1).bit_length()))


def available_memory() -> int:
    """Bytes of memory this process may use for photon maps: half of what is available.

    `MemAvailable` of `/proc/meminfo` where there is one, else the physical memory.
    """
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024 // 2
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2


def _check_positive_int(name: str, value) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
        raise ValueError(f"`{name}` must be a positive int, got {value!r}.")
    return int(value)


def _check_landing_surfaces(scene) -> None:
    """A `ValueError` for a scene where no photon can land (every surface a delta)."""
    if all(type(b).is_delta for b in scene.materials.bsdfs):
        raise ValueError(
            f"{scene.source}: every material is a Dirac delta (mirror or smooth glass), so "
            "no photon can be stored: photon mapping needs a non-delta surface to estimate "
            "radiance on."
        )


def _photon_walk(scene, tracer: LightTracer, key, pass_index, first, num_paths, caustic, min_depth):
    """The photon paths `first + j` as a `Walk` of `num_segments - 1` steps.

    Step `i` traces the ray arriving at `y_k`, `k = i + 1`, emits its photon, and
    continues the path with the light tracer's `_scatter` (a caustic path only through
    delta vertices).
    """

    def sampler(j):
        index = (first + j).astype(jnp.uint32)
        return Sampler(key=key, pixel=index, sample=pass_index, anchor=scene.faces)

    def start(j):
        path = emitted_path(scene, sampler(j), jnp.zeros((), jnp.float32))
        live = (first + j) < num_paths
        origin, direction = scene.masked_ray(live, path.origin, path.direction)
        path = path._replace(origin=origin, direction=direction, active=live)
        return _PhotonPath(path=path, specular=jnp.array(True))

    def step(j, i, state: _PhotonPath):
        path = state.path
        k = i + 1
        si = scene.intersect(path.origin, path.direction, path.time)
        on_surface = path.active & si.hit
        delta = scene.bsdf_is_delta(si)
        lands = on_surface & ~delta
        store = jnp.where(caustic, lands & state.specular & (k >= 2), lands & (k >= min_depth))
        n_g = si.geometric_normal
        normal = jnp.where(dot(n_g, si.wo) < 0, -n_g, n_g)
        photon = _Photon(
            position=si.position,
            direction=si.wo,
            power=path.beta,
            normal=normal,
            depth=jnp.asarray(k, jnp.int32),
            store=store,
        )
        # A caustic path goes on only through delta vertices.
        goes_on = on_surface & (delta | ~caustic)
        path = tracer._scatter(scene, sampler(j), k, path, si, goes_on)
        return _PhotonPath(path=path, specular=state.specular & delta), photon

    idle = _PhotonPath(path=idle_path(scene), specular=jnp.array(False))
    return Walk(
        start=start,
        step=step,
        value=lambda state: jnp.zeros(3, jnp.float32),
        active=lambda state: state.path.active,
        idle=idle,
        num_steps=tracer.num_segments - 1,
        anchor=scene.faces,
    )


def _device_mesh() -> Mesh:
    """Every JAX device along one axis, `"paths"` (`mcrender.use_cpu_cores` makes several)."""
    return Mesh(np.asarray(jax.devices()), ("paths",))


@filter_jit
def _trace_batch(scene, tracer, key, pass_index, first, paths, caustic, min_depth, batch, lanes):
    """The photon slots `(batch, steps, ...)` of paths `first ... first + batch - 1`.

    The batch is split evenly over the devices, each tracing its own paths
    (`shard_map`: no cross-device work), so the slots are the same on any device count.
    """
    mesh = _device_mesh()
    per_device = batch // mesh.size

    def local(offset):
        start = first + offset[0]
        walk = _photon_walk(scene, tracer, key, pass_index, start, paths, caustic, min_depth)
        return run_wavefront(walk, per_device, lanes)[1]

    offsets = jnp.arange(mesh.size, dtype=jnp.int32) * per_device
    spec = PartitionSpec("paths")
    return jax.shard_map(local, mesh=mesh, in_specs=spec, out_specs=spec, check_vma=False)(offsets)


def trace_photons(
    scene,
    key,
    num_paths: int,
    *,
    kind: str = "global",
    max_depth: int | None = 8,
    rr: str | None = None,
    rr_depth: int = 3,
    depth_bound: int = 64,
    min_depth: int = 1,
    pass_index: int = 0,
    capacity: int | None = None,
    batch_paths: int | None = None,
    lanes: int = 8192,
    memory_limit: int | None = None,
) -> PhotonMap:
    """Trace `num_paths` light paths and store their photons in a map (module docstring).

    **Arguments:**

    - `scene`: a `Scene` with at least one light and one non-delta material.
    - `key`: the photon paths' key (derive it from the render's: `rng.stream`).
    - `num_paths`: `N`, the light paths emitted (the normalization of every photon).
    - `kind`: `"global"` (every non-delta vertex of depth `≥ min_depth`) or
      `"caustic"` (the first non-delta vertex of paths `L S+ D`).
    - `max_depth`, `rr`, `rr_depth`, `depth_bound`: the light paths, as `LightTracer`'s:
      photons are stored at depths `k ≤ max_depth - 1`.
    - `min_depth`: the smallest depth stored in a global map (1: all; 2: no direct
      photons).
    - `pass_index`: the `sample` counter of the paths' random numbers (progressive
      passes use fresh ones).
    - `capacity`: rows of the photon arrays (`≥` the stored count; default
      `photon_capacity(stored)`).
    - `batch_paths`: paths per compiled batch at most (default: as many as fit a ~53 MB
      emit buffer, at most 65,536; batches are made equal, a multiple of the device
      count); the map does not depend on it, nor on the devices.
    - `lanes`: paths in flight in a batch's wavefront.
    - `memory_limit`: bytes the maps may take (default `available_memory()`).

    **Returns:**

    A `PhotonMap`. Raises `ValueError` for bad settings, a scene without a surface to
    store photons on, a budget that does not fit in `memory_limit` (with what it
    needs), or a `capacity` below the stored count.
    """
    tracer, batch = _photon_tracer(
        scene, num_paths, kind, min_depth, max_depth, rr, rr_depth, depth_bound, batch_paths, lanes
    )
    limit = available_memory() if memory_limit is None else memory_limit
    arrays, stored = _trace_stored(
        scene, tracer, key, num_paths, kind, min_depth, pass_index, batch, lanes, limit
    )
    return _as_map(arrays, stored, num_paths, capacity)


def _photon_tracer(
    scene, num_paths, kind, min_depth, max_depth, rr, rr_depth, depth_bound, batch_paths, lanes
) -> tuple[LightTracer, int]:
    """The light tracer whose walk photon paths follow, and the paths per batch (checked)."""
    if kind not in MAP_KINDS:
        raise ValueError(f"`kind` must be one of {MAP_KINDS}, got {kind!r}.")
    num_paths = _check_positive_int("num_paths", num_paths)
    _check_positive_int("min_depth", min_depth)
    _check_landing_surfaces(scene)
    tracer = LightTracer(
        max_depth=max_depth, rr=rr, rr_depth=rr_depth, depth_bound=depth_bound, lanes=lanes
    )
    steps = tracer.num_segments - 1
    if steps < 1:
        raise ValueError(
            "`max_depth` = 1 leaves no segment for a photon (a photon at depth k serves "
            "camera paths of k + 1 segments or more): use max_depth >= 2."
        )
    if batch_paths is None:
        batch_paths = min(1 << 16, max(256, _RECORDS_PER_BATCH // steps))
    batch = min(_check_positive_int("batch_paths", batch_paths), num_paths)
    # Batches of equal size (the last one is not mostly idle), a multiple of the devices.
    batches = -(-num_paths // batch)
    devices = jax.device_count()
    return tracer, -(-num_paths // (batches * devices)) * devices


def _trace_stored(scene, tracer, key, num_paths, kind, min_depth, pass_index, batch, lanes, limit):
    """The stored photons as host arrays in path order, and their count."""
    arrays = {name: [] for name in ("position", "direction", "power", "normal", "depth")}
    caustic = jnp.asarray(kind == "caustic")
    stored = 0
    for first in range(0, num_paths, batch):
        slots = _trace_batch(
            scene,
            tracer,
            key,
            jnp.uint32(pass_index),
            jnp.int32(first),
            jnp.int32(num_paths),
            caustic,
            jnp.int32(min_depth),
            batch,
            min(lanes, batch // jax.device_count()),
        )
        valid = np.asarray(slots.store).reshape(-1)
        for name, parts in arrays.items():
            value = np.asarray(getattr(slots, name))
            parts.append(value.reshape(-1, *value.shape[2:])[valid])
        stored += int(valid.sum())
        if first == 0:
            _check_memory(stored, batch, num_paths, limit, kind)
    return {name: np.concatenate(parts) for name, parts in arrays.items()}, stored


def _check_memory(stored: int, traced: int, num_paths: int, limit: int, kind: str) -> None:
    """Refuse a budget whose projected map (from the first batch's rate) exceeds `limit`."""
    projected = stored / traced * num_paths
    need = projected * BYTES_PER_PHOTON * 2  # the arrays and their padding to capacity
    if need > limit:
        raise ValueError(
            f"{num_paths:,} light paths for the {kind} photon map would store about "
            f"{projected:,.0f} photons ({stored / traced:.2f} per path), needing about "
            f"{need / 2**30:.2f} GiB ({BYTES_PER_PHOTON} bytes per photon, padded to the "
            f"capacity), more than the {limit / 2**30:.2f} GiB available: lower the photon "
            "count, or spread the photons over progressive passes."
        )


def _as_map(arrays: dict, stored: int, num_paths: int, capacity: int | None) -> PhotonMap:
    """Pad the stored photons to the capacity and build their kd-tree (host)."""
    if capacity is None:
        capacity = photon_capacity(stored)
    capacity = _check_positive_int("capacity", capacity)
    if capacity < stored:
        raise ValueError(
            f"`capacity` = {capacity:,} is below the {stored:,} photons stored; raise it or "
            "leave it to the default."
        )
    padded = {}
    for name, value in arrays.items():
        rows = np.zeros((capacity, *value.shape[1:]), value.dtype)
        rows[:stored] = value
        padded[name] = rows
    padded["power"] = padded["power"] / np.float32(num_paths)
    valid = np.arange(capacity) < stored
    tree = build_kdtree(padded["position"], valid)
    return PhotonMap(
        tree=tree,
        position=jnp.asarray(padded["position"], jnp.float32),
        direction=jnp.asarray(padded["direction"], jnp.float32),
        power=jnp.asarray(padded["power"], jnp.float32),
        normal=jnp.asarray(padded["normal"], jnp.float32),
        depth=jnp.asarray(padded["depth"], jnp.int32),
        num_paths=jnp.asarray(num_paths, jnp.float32),
    )

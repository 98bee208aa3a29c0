r"""Tests of mcrender.integrators.path: closed forms, consistency, delta paths, determinism.

Statistical tests compare a render's mean with its own standard error: `render` returns
the per-pixel sample variance `s²` of the camera-sample values, pixels are independent,
so a region of `n` pixels has mean `m = Σ I_p / n` with standard error
`√(Σ s_p² / spp) / n`. Each test states its family-wise false-alarm rate `α`; the
threshold is the Šidák-corrected normal quantile `z = Φ⁻¹(1 - α₁/2)`,
`α₁ = 1 - (1 - α)^(1/m)` for `m` tests. Every key is a fixed literal (seed 0 folded
with a per-render index), so a run is deterministic.

Compilation dominates the run time: every (scene shape, integrator configuration, spp,
chunk size) compiles once (`render` keys its jitted chunk function on them), so the
renders are module-scoped fixtures and the Cornell box tests use the configurations,
spp and chunk size of experiments/path_tracing.py, whose test then compiles only one
more function.
"""

import csv
import importlib.util
import math
import os
import pathlib
import subprocess
import sys
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from mcrender import scenes
from mcrender.bsdf import Dielectric, Lambert, Mirror
from mcrender.camera import Camera
from mcrender.geometry.meshes import geodesic_sphere
from mcrender.integrators.base import AbstractIntegrator
from mcrender.integrators.path import PathTracer
from mcrender.render import Strata, _chunk_values, render
from mcrender.scene import Mesh, Scene

EXPERIMENTS = pathlib.Path(__file__).parent.parent / "experiments"
SEED = 0


def _key(index: int):
    """`fold_in(key(0), index)`: one independent key per render."""
    return jax.random.fold_in(jax.random.key(SEED), index)


def _z_threshold(alpha: float, num_tests: int) -> float:
    """The two-sided Šidák threshold for `num_tests` z-tests at family-wise rate `alpha`."""
    alpha_1 = 1.0 - (1.0 - alpha) ** (1.0 / num_tests)
    return float(stats.norm.isf(0.5 * alpha_1))


def _region_mean(result, mask=None) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean over the pixels in `mask` (default: all) and its standard error."""
    image = result.image.astype(np.float64)
    variance = result.variance.astype(np.float64)
    if mask is not None:
        image, variance = image[mask], variance[mask]
    image, variance = image.reshape(-1, 3), variance.reshape(-1, 3)
    n = image.shape[0]
    return image.mean(axis=0), np.sqrt(variance.sum(axis=0) / result.spp) / n


def _assert_finite(result):
    assert result.nonfinite.sum() == 0
    assert np.all(np.isfinite(result.image))


# ----------------------------------------------------------------------------------
# The white furnace: a closed diffuse box emitting L_e everywhere, albedo rho
# ----------------------------------------------------------------------------------
#
# The solution of L = L_e + rho L is L_e / (1 - rho). With the depth convention of
# PathTracer (max_depth = D segments), the expectation is the truncated series
# L_e sum_{k=0}^{D-1} rho^k; with max_depth=None the loop's bound B = 64 truncates at
# L_e sum_{k=0}^{63} rho^k, which differs from L_e / (1 - rho) by rho^64 ~ 6e-15 relative.

RHO = 0.6
FURNACE_LE = np.array([1.0, 0.5, 2.0])
FURNACE_DEPTH = 4
FURNACE_SPP = 256
CHUNK = 16  # 8 x 8 pixels x 16 samples per compiled chunk: XLA's compile time grows with it


def _truncated_series(depth: int) -> np.ndarray:
    return FURNACE_LE * sum(RHO**k for k in range(depth))


@pytest.fixture(scope="module")
def furnace():
    return scenes.furnace_box(albedo=RHO, emission=FURNACE_LE.tolist(), resolution=(8, 8))


def test_furnace_implicit_fixed_depth_is_exact_with_zero_variance(furnace):
    # Lambert + cosine sampling: every BSDF weight is exactly rho and every vertex sees
    # L_e, so each path returns L_e (1 + rho + rho^2 + rho^3) exactly: no variance.
    result = render(
        furnace, PathTracer(strategy="implicit", max_depth=FURNACE_DEPTH), spp=16, key=_key(0)
    )
    _assert_finite(result)
    expected = _truncated_series(FURNACE_DEPTH)
    np.testing.assert_allclose(result.image, np.broadcast_to(expected, (8, 8, 3)), rtol=1e-6)
    assert np.all(result.variance <= 1e-10 * expected**2)
    # One bounce fewer is a different (smaller) value: the depth convention is exact.
    assert np.all(np.abs(result.image - _truncated_series(FURNACE_DEPTH - 1)) > 0.1)


@pytest.mark.parametrize(
    "integrator",
    [
        PathTracer(strategy="explicit", max_depth=FURNACE_DEPTH),
        PathTracer(strategy="mis", max_depth=FURNACE_DEPTH),
        PathTracer(strategy="implicit", max_depth=None, rr="albedo"),
        PathTracer(strategy="explicit", max_depth=None, rr="throughput"),
        PathTracer(strategy="mis", max_depth=None, rr="throughput", rr_depth=1),
    ],
    ids=lambda pt: f"{pt.strategy}-D{pt.max_depth}-rr_{pt.rr}",
)
def test_furnace_mean_is_the_closed_form(furnace, integrator):
    # Without a depth limit every path runs the loop's 64 iterations: fewer samples.
    spp = FURNACE_SPP if integrator.max_depth else FURNACE_SPP // 4
    result = render(furnace, integrator, spp=spp, key=_key(1), chunk_spp=CHUNK)
    _assert_finite(result)
    if integrator.max_depth is None:
        expected = FURNACE_LE / (1.0 - RHO)
    else:
        expected = _truncated_series(integrator.max_depth)
    mean, stderr = _region_mean(result)
    # Family: the 3 channels of the image mean, alpha = 1e-4. NEE in a box has a heavy
    # tail (light points next to an edge: contribution ~ 1/d^2, infinite variance), but
    # the self-normalized mean of >= 4096 samples stays far from this threshold.
    z = (mean - expected) / stderr
    assert np.all(np.abs(z) < _z_threshold(1e-4, 3)), (mean, expected, z)
    assert np.all(np.abs(mean - expected) < 0.1 * expected)  # and it is a precise estimate
    if integrator.strategy != "explicit":
        # Bounded sample values (no NEE tail): every pixel is the closed form too.
        # Family: 64 pixels x 3 channels, alpha = 1e-4.
        z_pixel = (result.image - expected) / np.sqrt(result.variance / result.spp)
        assert np.all(np.abs(z_pixel) < _z_threshold(1e-4, z_pixel.size))


# ----------------------------------------------------------------------------------
# A diffuse sphere lit from inside by an emissive cap
# ----------------------------------------------------------------------------------
#
# For a sphere of radius R, points x and y on it see each other with
# cos(theta_x) = cos(theta_y) = d / 2R (d = |x - y|), so the irradiance at x from radiance
# L(y) leaving the sphere is
#     E(x) = ∫ L(y) cos(theta_x) cos(theta_y) / d^2 dA_y = ∫ L(y) dA_y / (4 R^2) = pi <L>,
# with <L> the area average of L: the same at every x (the form factor from any point to
# a patch j is A_j / A). With a cap of area A_e emitting L_e and albedo rho everywhere,
# <L> = L_e a + rho E / pi with a = A_e / A, so E = pi L_e a / (1 - rho) and the
# radiance reflected at every point is L_r = rho L_e a / (1 - rho). The camera at the
# center looks away from the cap, so every pixel sees L_r. Bounce by bounce: the light
# of paths of exactly k segments (k - 1 reflections) is rho^(k-1) L_e a at every point,
# so with max_depth = D the expectation is rho L_e a (1 - rho^(D-1)) / (1 - rho).
#
# The mesh is a flat-faceted geodesic sphere (1280 triangles), for which the property
# holds only approximately: with Lambert's contour formula the one-bounce form factor
# from a facet point to the cap varies by -4%..+3% over the visible facets, but its
# average over the image is A_e / A within 0.06% (numpy quadrature, 20000 rays), and
# MIS renders at 2048 spp agree with that to 0.01% (direct light) and with the closed
# form to 0.05% (12 segments). The test allows 0.3% for the discretization on top of
# the statistical error.

SPHERE_RHO = 0.6
SPHERE_LE = np.array([4.0, 2.0, 1.0])
SPHERE_DISCRETIZATION = 3e-3


@pytest.fixture(scope="module")
def lit_sphere():
    v, f = geodesic_sphere(8)
    f = f[:, ::-1]  # wound counterclockwise seen from inside: the emitting side
    corners = v[f]
    cap = corners.mean(axis=1)[:, 1] > 0.7
    area = 0.5 * np.linalg.norm(
        np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
    )
    white = Lambert(SPHERE_RHO)
    camera = Camera.look_at(
        eye=(0.0, 0.0, 0.0),
        target=(0.0, -1.0, 0.0),
        up=(0.0, 0.0, 1.0),
        fov=90.0,
        resolution=(8, 8),
    )
    scene = Scene.from_meshes(
        [
            Mesh(v, f[~cap], material=white, name="sphere"),
            Mesh(v, f[cap], material=white, emission=SPHERE_LE.tolist(), name="cap"),
        ],
        camera=camera,
        name="lit_sphere",
    )
    return scene, float(area[cap].sum() / area.sum())


def test_sphere_lit_from_inside(lit_sphere):
    # Explicit path tracing: on a sphere NEE is nearly constant (cos cos / d^2 = 1/4R^2),
    # the sharpest test of the light-sampling pdf; roulette by albedo.
    scene, cap_fraction = lit_sphere
    depth = 12
    integrator = PathTracer(strategy="explicit", max_depth=depth, rr="albedo")
    result = render(scene, integrator, spp=256, key=_key(2), chunk_spp=CHUNK)
    _assert_finite(result)
    series = (1.0 - SPHERE_RHO ** (depth - 1)) / (1.0 - SPHERE_RHO)
    expected = SPHERE_RHO * SPHERE_LE * cap_fraction * series
    mean, stderr = _region_mean(result)
    # Family: 3 channels, alpha = 1e-4; plus the discretization allowance.
    tolerance = _z_threshold(1e-4, 3) * stderr + SPHERE_DISCRETIZATION * expected
    assert np.all(np.abs(mean - expected) < tolerance), (mean, expected, stderr)
    assert np.all(stderr < 0.01 * expected)  # the test is sharp


# ----------------------------------------------------------------------------------
# The Cornell box: strategies and roulette agree; MIS beats implicit
# ----------------------------------------------------------------------------------

CORNELL_SPP = 32  # as experiments/path_tracing.py --quick (shared compiled functions)
CORNELL_CHUNK = 4
CORNELL_CONFIGS = {
    "implicit": PathTracer(strategy="implicit", max_depth=None, rr="throughput"),
    "explicit": PathTracer(strategy="explicit", max_depth=None, rr="throughput"),
    "mis": PathTracer(strategy="mis", max_depth=None, rr="throughput"),
    # Same expectation as "mis": 64 segments at most, every path traced to the end.
    "mis_no_rr": PathTracer(strategy="mis", max_depth=64, rr=None),
}
CORNELL_KEYS = {"implicit": 10, "explicit": 11, "mis": 12, "mis_no_rr": 13}


@pytest.fixture(scope="module")
def cornell():
    return scenes.cornell_box(resolution=(16, 16))


@pytest.fixture(scope="module")
def cornell_renders(cornell):
    out = {}
    for name, integrator in CORNELL_CONFIGS.items():
        out[name] = render(
            cornell,
            integrator,
            spp=CORNELL_SPP,
            key=_key(CORNELL_KEYS[name]),
            chunk_spp=CORNELL_CHUNK,
        )
        _assert_finite(out[name])
    return out


def _quadrants(height: int, width: int) -> list:
    h, w = height // 2, width // 2
    regions = []
    for rows in (slice(0, h), slice(h, height)):
        for cols in (slice(0, w), slice(w, width)):
            mask = np.zeros((height, width), bool)
            mask[rows, cols] = True
            regions.append(mask)
    return regions + [np.ones((height, width), bool)]


def _agreement_z(a, b, regions) -> np.ndarray:
    """z of the difference of two independent renders' region means, `(regions, 3)`."""
    z = []
    for mask in regions:
        (m_a, s_a), (m_b, s_b) = _region_mean(a, mask), _region_mean(b, mask)
        z.append((m_a - m_b) / np.sqrt(s_a**2 + s_b**2))
    return np.asarray(z)


def test_strategies_agree_on_the_cornell_box(cornell_renders):
    r = cornell_renders
    regions = _quadrants(16, 16)
    z = np.stack(
        [
            _agreement_z(r["implicit"], r["mis"], regions),
            _agreement_z(r["explicit"], r["mis"], regions),
        ]
    )
    # Family: 2 pairs x 5 regions x 3 channels, alpha = 1e-3 (independent keys).
    assert np.all(np.abs(z) < _z_threshold(1e-3, z.size)), z


def test_mis_has_much_lower_variance_than_implicit(cornell, cornell_renders):
    # Off the directly visible light (whose pixels' variance, the film jitter across its
    # edge, is the same for every strategy), the pooled per-sample variance of implicit
    # path tracing is ~100x that of MIS on this small light (measured at 32 and 64 spp,
    # several keys: 100..190). The margin 10x is safe against the noise of the variance
    # estimates themselves.
    mask = scenes.cornell_light_free_pixels(cornell.camera)
    assert mask.sum() > 200
    var_implicit = cornell_renders["implicit"].variance[mask].sum(axis=0)
    var_mis = cornell_renders["mis"].variance[mask].sum(axis=0)
    assert np.all(var_implicit > 10.0 * var_mis), var_implicit / var_mis


def test_russian_roulette_is_unbiased(cornell_renders):
    # max_depth=None with roulette truncates at the loop bound of 64 segments, exactly as
    # max_depth=64 without roulette: equal expectations, independent keys.
    z = _agreement_z(cornell_renders["mis"], cornell_renders["mis_no_rr"], _quadrants(16, 16))
    # Family: 5 regions x 3 channels, alpha = 1e-3.
    assert np.all(np.abs(z) < _z_threshold(1e-3, z.size)), z


def test_render_is_bitwise_independent_of_the_chunk_size(cornell, cornell_renders):
    chunked = cornell_renders["mis"]  # chunk_spp = 4
    single = render(
        cornell,
        CORNELL_CONFIGS["mis"],
        spp=CORNELL_SPP,
        key=_key(CORNELL_KEYS["mis"]),
        chunk_spp=1,
    )
    assert np.array_equal(single.image, chunked.image)
    assert np.array_equal(single.variance, chunked.variance)


_TWO_DEVICE_SCRIPT = textwrap.dedent(
    """
    import sys

    import jax
    import numpy as np

    jax.config.update("jax_numpy_rank_promotion", "raise")
    assert jax.device_count() == 2, jax.devices()

    from mcrender import scenes
    from mcrender.integrators.path import PathTracer
    from mcrender.render import Strata, _chunk_values, render

    scene = scenes.cornell_box(resolution=(16, 16))
    result = render(
        scene,
        PathTracer(strategy="mis", max_depth=None, rr="throughput"),
        spp={spp},
        key=jax.random.fold_in(jax.random.key({seed}), {index}),
        chunk_spp={chunk},
    )
    np.save(sys.argv[1], np.stack([result.image, result.variance]))
    """
)


def test_render_is_bitwise_identical_on_two_devices(tmp_path, cornell_renders):
    path = tmp_path / "two_devices.npy"
    script = _TWO_DEVICE_SCRIPT.format(
        spp=CORNELL_SPP, seed=SEED, index=CORNELL_KEYS["mis"], chunk=CORNELL_CHUNK
    )
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        XLA_FLAGS="--xla_force_host_platform_device_count=2 --xla_cpu_multi_thread_eigen=false",
    )
    done = subprocess.run(
        [sys.executable, "-c", script, str(path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    image, variance = np.load(path)
    one_device = cornell_renders["mis"]
    assert np.array_equal(image, one_device.image)
    assert np.array_equal(variance, one_device.variance)


@pytest.mark.parametrize(
    "integrator",
    [
        PathTracer(strategy="mis", max_depth=None, rr="throughput", lanes=100),
        PathTracer(strategy="explicit", max_depth=5, rr="albedo", rr_depth=2, lanes=333),
    ],
    ids=["mis-rr-100-lanes", "explicit-albedo-333-lanes"],
)
def test_regenerated_paths_equal_the_vmapped_per_sample_kernel(cornell, integrator):
    # `PathTracer.sample_values` (what a concrete render runs: lanes of paths, a finished
    # path's lane starting the next sample, at most lanes / 4 new ones per iteration)
    # against `vmap(radiance)` (what a differentiated render runs), sample by sample:
    # 1024 samples over 100 or 333 lanes exercise the refill budget and idle lanes. Equal
    # up to float rounding (the two programs' fusions contract multiply-adds
    # differently): measured max relative difference 1.6e-5.
    pixels = jnp.arange(16 * 16, dtype=jnp.uint32)
    strata = Strata.for_spp(4)

    def values(traced):
        return jax.jit(
            lambda key: (
                _chunk_values(
                    cornell, integrator, key, pixels, jnp.uint32(0), 4, strata, "box", traced=traced
                )[0].value
            )
        )(_key(20))

    regenerated, vmapped = np.asarray(values(False)), np.asarray(values(True))
    assert np.all(np.isfinite(regenerated)) and np.any(regenerated > 0)
    np.testing.assert_allclose(regenerated, vmapped, rtol=1e-4, atol=1e-6)


# ----------------------------------------------------------------------------------
# Delta BSDFs: a light seen only in a mirror, and through a glass slab
# ----------------------------------------------------------------------------------
#
# The camera at the origin looks along +z. A mirror (reflectance R) in the plane
# y = z - 3 reflects the view up into a large one-sided light (L_e, black Lambert) at
# y = 2 facing down; the camera cannot see the light directly. On the image's right
# half (world x < -0.05) the view first crosses a glass slab z in [1, 1.2] (eta 1.5).
#
# - Mirror pixels: camera -> mirror -> light, every path returns R L_e exactly (the
#   mirror is a delta: no NEE there, the light is counted with weight 1).
# - Glass pixels: a path crosses both faces (probability (1 - F)^2, weight 1/eta^2 then
#   eta^2) after 2m internal reflections (F^2m); reflections towards the camera escape
#   (no sky). The slab's faces are parallel, so F is the same at both and the expected
#   transmittance is (1 - F)^2 sum_m F^2m = (1 - F) / (1 + F), F = Fresnel(theta) at the
#   pixel's incidence angle: E[L] = R L_e (1 - F) / (1 + F). A path with m internal
#   reflections has 4 + 2m segments: max_depth = 8 (12) cuts m >= 3 (5), a relative
#   bias below F^6 < 1e-8.

MIRROR_R = np.array([0.9, 0.6, 0.3])
DELTA_LE = np.array([4.0, 2.0, 1.0])
ETA = 1.5
SLAB_X = -0.05


def _quad(corners, facing):
    v = np.asarray(corners, np.float64)
    n = np.cross(v[1] - v[0], v[2] - v[0])
    f = [[0, 1, 2], [0, 2, 3]] if float(np.dot(n, facing)) > 0 else [[0, 2, 1], [0, 3, 2]]
    return v, np.asarray(f)


def _box(lo, hi):
    """An axis-aligned box wound outwards (a closed dielectric's front side is outside)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    vertices, faces = [], []
    for axis in range(3):
        b, c = [k for k in range(3) if k != axis]
        for side, bound in ((-1.0, lo), (1.0, hi)):
            corners = []
            for ub, uc in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = np.zeros(3)
                p[axis] = bound[axis]
                p[b] = (lo, hi)[ub][b]
                p[c] = (lo, hi)[uc][c]
                corners.append(p)
            facing = np.zeros(3)
            facing[axis] = side
            v, f = _quad(corners, facing)
            faces.append(f + 4 * len(vertices))
            vertices.append(v)
    return np.concatenate(vertices), np.concatenate(faces)


@pytest.fixture(scope="module")
def delta_scene():
    mirror = _quad(
        [(-3.0, -1.5, 1.5), (3.0, -1.5, 1.5), (3.0, 1.5, 4.5), (-3.0, 1.5, 4.5)], (0, 1, -1)
    )
    light = _quad(
        [(-3.0, 2.0, 1.0), (3.0, 2.0, 1.0), (3.0, 2.0, 5.0), (-3.0, 2.0, 5.0)], (0, -1, 0)
    )
    slab = _box((-3.0, -1.5, 1.0), (SLAB_X, 1.5, 1.2))
    camera = Camera.look_at(
        eye=(0.0, 0.0, 0.0), target=(0.0, 0.0, 1.0), up=(0.0, 1.0, 0.0), fov=20.0, resolution=(8, 8)
    )
    return Scene.from_meshes(
        [
            Mesh(*mirror, material=Mirror(MIRROR_R), name="mirror"),
            Mesh(*light, material=Lambert(0.0), emission=DELTA_LE.tolist(), name="light"),
            Mesh(*slab, material=Dielectric(ETA), name="glass"),
        ],
        camera=camera,
        name="delta_scene",
    )


def _fresnel(cos_i, eta):
    """Unpolarized Fresnel reflectance of a smooth dielectric, entering from index 1."""
    cos_t = np.sqrt(1.0 - (1.0 - cos_i**2) / eta**2)
    r_s = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    r_p = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    return 0.5 * (r_s**2 + r_p**2)


def _delta_pixels(camera):
    """`(mirror mask, glass mask, expected glass transmittance per pixel)` (numpy).

    A pixel is a mirror (glass) pixel when the rays through all its points pass the
    slab's side face x = SLAB_X on the open (glass) side with a margin; the expected
    transmittance is `(1 - F)/(1 + F)` averaged over an 8 x 8 grid of film points.
    """
    width, height = camera.resolution
    grid = (np.arange(8) + 0.5) / 8
    mirror = np.zeros((height, width), bool)
    glass = np.zeros((height, width), bool)
    transmittance = np.zeros((height, width))
    for j in range(height):
        for i in range(width):
            xy = np.stack(np.meshgrid(i + grid, j + grid), axis=-1).reshape(-1, 2)
            xy = np.concatenate([xy, [[i, j], [i + 1, j], [i, j + 1], [i + 1, j + 1]]])
            d = np.asarray(jax.vmap(camera.film_direction)(jnp.asarray(xy, jnp.float32)))
            d = d / np.linalg.norm(d, axis=1, keepdims=True)
            x_front, x_back = d[:, 0] / d[:, 2] * 1.0, d[:, 0] / d[:, 2] * 1.2
            mirror[j, i] = np.all(np.minimum(x_front, x_back) > SLAB_X + 0.02)
            glass[j, i] = np.all(np.maximum(x_front, x_back) < SLAB_X - 0.02)
            F = _fresnel(d[:-4, 2], ETA)
            transmittance[j, i] = np.mean((1.0 - F) / (1.0 + F))
    return mirror, glass, transmittance


@pytest.mark.parametrize(
    "integrator",
    [
        PathTracer(strategy="explicit", max_depth=8, rr=None),
        PathTracer(strategy="mis", max_depth=12, rr="throughput", rr_depth=1),
    ],
    ids=lambda pt: f"{pt.strategy}-rr_{pt.rr}",
)
def test_caustic_paths_through_mirror_and_glass(delta_scene, integrator):
    result = render(delta_scene, integrator, spp=256, key=_key(3), chunk_spp=CHUNK)
    _assert_finite(result)
    mirror, glass, transmittance = _delta_pixels(delta_scene.camera)
    assert mirror.sum() >= 24 and glass.sum() >= 12
    seen = MIRROR_R * DELTA_LE
    if integrator.rr is None:
        # A deterministic path: exactly R L_e, zero variance.
        np.testing.assert_allclose(
            result.image[mirror], np.broadcast_to(seen, (mirror.sum(), 3)), rtol=1e-6
        )
        assert np.all(result.variance[mirror] <= 1e-10 * seen**2)
    else:
        # Roulette at the mirror (q = max R = 0.9): unbiased, not exact.
        mean, stderr = _region_mean(result, mirror)
        assert np.all(np.abs(mean - seen) < _z_threshold(1e-4, 3) * stderr), (mean, seen)
    # Through the glass: z-test of the mean over the glass pixels of the image divided
    # by its expectation (family: 3 channels, alpha = 1e-4); T ~ 0.92, and a missing eta^2
    # or a halved MIS weight would be off by > 40%.
    expected = transmittance[glass][:, None] * seen
    ratio = (result.image[glass] / expected).mean(axis=0)
    stderr = np.sqrt((result.variance[glass] / expected**2).sum(axis=0) / result.spp) / glass.sum()
    assert np.all(np.abs(ratio - 1.0) < _z_threshold(1e-4, 3) * stderr), (ratio, stderr)
    assert np.all(stderr < 0.01)


# ----------------------------------------------------------------------------------
# Non-finite samples are counted, never averaged silently
# ----------------------------------------------------------------------------------


class _NonFinite(AbstractIntegrator):
    """Returns 1, NaN where `pixel % 3 == 0` and `sample` is even, inf at sample 0 of
    pixels `% 5 == 1`."""

    def radiance(self, scene, origin, direction, time, sampler):
        nan = (sampler.pixel % 3 == 0) & (sampler.sample % 2 == 0)
        inf = (sampler.pixel % 5 == 1) & (sampler.sample == 0)
        value = jnp.where(nan, jnp.nan, jnp.where(inf, jnp.inf, 1.0))
        return jnp.broadcast_to(value, (3,)), {}


def test_nonfinite_samples_are_counted_exactly(furnace):
    spp = 4
    with pytest.warns(RuntimeWarning, match="not finite"):
        result = render(furnace, _NonFinite(), spp=spp, key=_key(4))
    pixel, sample = np.meshgrid(np.arange(64), np.arange(spp), indexing="ij")
    bad = ((pixel % 3 == 0) & (sample % 2 == 0)) | ((pixel % 5 == 1) & (sample == 0))
    expected = bad.sum(axis=1).reshape(8, 8)
    assert np.array_equal(result.nonfinite, expected)
    # The non-finite samples count as 0 in the mean.
    np.testing.assert_allclose(result.image[..., 0], (spp - expected) / spp, rtol=1e-6)


# ----------------------------------------------------------------------------------
# Configuration errors
# ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(strategy="bdpt"), "strategy"),
        (dict(rr="always"), "Russian roulette"),
        (dict(max_depth=None, rr=None), "needs Russian roulette"),
        (dict(max_depth=0), "max_depth"),
        (dict(max_depth=2.5), "max_depth"),
        (dict(rr_depth=0), "rr_depth"),
        (dict(lanes=0), "lanes"),
    ],
)
def test_configuration_errors_name_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PathTracer(**kwargs)


def test_path_tracer_is_a_static_configuration():
    # Every field is static: the integrator is a pytree without leaves, so equal
    # configurations share one compiled render function.
    pt = PathTracer(strategy="explicit", max_depth=5, rr="albedo", rr_depth=2)
    assert jax.tree.leaves(pt) == []
    assert pt == PathTracer(strategy="explicit", max_depth=5, rr="albedo", rr_depth=2)
    assert PathTracer(max_depth=None, rr="throughput").num_segments == 64
    assert eqx.tree_equal(pt, PathTracer(strategy="explicit", max_depth=5, rr="albedo", rr_depth=2))


# ----------------------------------------------------------------------------------
# The experiment
# ----------------------------------------------------------------------------------


def test_path_tracing_experiment(tmp_path):
    spec = importlib.util.spec_from_file_location("path_tracing", EXPERIMENTS / "path_tracing.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(["--quick", "--out", str(tmp_path)])
    for name in ("path_tracing.png", "path_tracing_images.png"):
        assert (tmp_path / name).stat().st_size > 20_000
    with open(tmp_path / "path_tracing.csv") as f:
        rows = list(csv.DictReader(f))
    assert {"config", "strategy", "max_depth", "rr", "spp", "seconds", "rmse"} <= set(rows[0])
    last = {}
    for row in rows:
        if int(row["spp"]) == max(int(r["spp"]) for r in rows):
            last[row["config"]] = float(row["rmse"])
    assert {"implicit", "explicit", "mis"} <= set(last)
    # At equal spp MIS is ~10x more accurate than implicit on the small light (the
    # per-sample variance ratio is ~100): a factor 3 is a wide margin.
    assert last["mis"] < last["implicit"] / 3
    assert all(math.isfinite(float(r["rmse"])) for r in rows)

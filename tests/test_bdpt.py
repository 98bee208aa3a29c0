r"""Tests of mcrender.integrators.bdpt: every strategy, the MIS sum, closed forms, determinism.

**Error bars.** Images are taken in `K` chunks (independent: each chunk has its own
camera and light subpaths) and a region's mean is tested with the spread of its chunk
means, `t = (m_a - m_b) / √(s_a² / K + s_b² / K)`, close to normal for `K = 32` (about 30
degrees of freedom). Each test states its family-wise false-alarm rate; its threshold is
the Šidák-corrected normal quantile, at least 4. Keys are fixed literals.
"""

import math

import jax
import numpy as np
import pytest
from scipy import stats

import mcrender
from mcrender import scenes
from mcrender.bsdf import Lambert
from mcrender.camera import Camera
from mcrender.emitters import ConstantSky, PointLights
from mcrender.geometry.meshes import geodesic_sphere
from mcrender.integrators import PathTracer
from mcrender.integrators.bdpt import BidirectionalPathTracer, strategy_images
from mcrender.render import render_progressive
from mcrender.scene import Mesh, Scene

CHUNKS = 32


def _key(index: int):
    return jax.random.fold_in(jax.random.key(0), index)


def _threshold(alpha: float, num_tests: int) -> float:
    alpha_1 = 1.0 - (1.0 - alpha) ** (1.0 / num_tests)
    return max(4.0, float(stats.norm.isf(0.5 * alpha_1)))


def _chunk_images(scene, integrator, key, chunk_spp, chunks=CHUNKS):
    """`(chunks, H, W, 3)`: the mean image of each chunk of one render (and the result)."""
    totals, result = [], None
    for result in render_progressive(
        scene, integrator, spp=chunks * chunk_spp, key=key, chunk_spp=chunk_spp
    ):
        totals.append(result.image.astype(np.float64) * result.spp)
    return np.diff(np.stack(totals), axis=0, prepend=0.0) / chunk_spp, result


def _quadrants(shape):
    h, w = shape
    masks = [np.ones(shape, bool)]
    for i in range(2):
        for j in range(2):
            m = np.zeros(shape, bool)
            m[i * h // 2 : (i + 1) * h // 2, j * w // 2 : (j + 1) * w // 2] = True
            masks.append(m)
    return masks


def _t(a, b, masks):
    """`t` per region and channel between chunk images `a` and `b` (`(K, H, W, 3)` each)."""
    out = []
    for m in masks:
        ra, rb = a[:, m].mean(axis=1), b[:, m].mean(axis=1)
        se = np.sqrt(ra.var(axis=0, ddof=1) / len(ra) + rb.var(axis=0, ddof=1) / len(rb))
        difference = ra.mean(axis=0) - rb.mean(axis=0)
        # Where both are exactly 0 (a region a length never reaches), t = 0; else inf.
        safe = np.where(se > 0, se, 1.0)
        out.append(np.where(se > 0, difference / safe, np.where(difference == 0, 0.0, np.inf)))
    return np.asarray(out)


# ----------------------------------------------------------------------------------
# Per path length and per strategy, against the path tracer
# ----------------------------------------------------------------------------------

DEPTH = 3
SIZE = 8
CHUNK_SPP = 16


@pytest.fixture(scope="module")
def cornell():
    return scenes.cornell_box((SIZE, SIZE))


@pytest.fixture(scope="module")
def path_by_length(cornell):
    """The path tracer's length-k images, per chunk: `PT(D = k) - PT(D = k - 1)`, one key.

    With one key, the renders at depths `k` and `k - 1` trace the same paths for their
    first `k - 1` segments (counter-based random numbers), so their difference is exactly
    what the paths of `k` segments add.
    """
    images = [
        _chunk_images(cornell, PathTracer(max_depth=d), _key(1), CHUNK_SPP)[0]
        for d in range(1, DEPTH + 1)
    ]
    return [images[0]] + [b - a for a, b in zip(images[:-1], images[1:], strict=True)]


@pytest.fixture(scope="module")
def pyramid(cornell):
    integrator = BidirectionalPathTracer(max_depth=DEPTH)
    return strategy_images(
        cornell, integrator, spp=CHUNKS * CHUNK_SPP, key=_key(2), chunk_spp=CHUNK_SPP
    )


def test_every_strategy_alone_is_unbiased_for_its_path_length(pyramid, path_by_length):
    # Each unweighted strategy (s, t) of length k = s + t - 1 estimates the length-k
    # transport (the Cornell box: every strategy can make every path), and the
    # MIS-weighted strategies of length k sum to it. Regions: the image and its quadrants.
    masks = _quadrants((SIZE, SIZE))
    tests = []
    for k in range(1, DEPTH + 1):
        rows = [n for n, (s, t) in enumerate(pyramid.pairs) if s + t - 1 == k]
        assert len(rows) == k + 1
        for n in rows:
            tests.append((f"{tuple(pyramid.pairs[n])} alone", pyramid.unweighted[:, n], k))
        weighted = pyramid.weighted[:, rows].sum(axis=1)
        tests.append((f"length {k} weighted", weighted, k))
    # 12 images x 5 regions x 3 channels at a family-wise false-alarm rate of 1e-3.
    z = _threshold(1e-3, len(tests) * len(masks) * 3)
    for name, image, k in tests:
        t = _t(image, path_by_length[k - 1], masks)
        assert np.all(np.abs(t) < z), (name, t)


# ----------------------------------------------------------------------------------
# Closed forms: the inside of a diffuse sphere
# ----------------------------------------------------------------------------------
#
# A sphere of radius R, normals inward, albedo ρ (per channel), emitting L_e (per
# channel) from its inside, with a point light of intensity I at its center. Each channel
# is its own closed form (they never mix):
#   R: the point light alone, ρ = 1/2: the wall's direct radiance is L_1 = ρ I / (π R²),
#      and every bounce multiplies by ρ: L(D) = L_1 Σ_{j=0}^{D-2} ρ^j -> L_1 / (1 - ρ) = 1
#      for I = π R² (1 - ρ) / ρ.
#   G: the sphere emitting, ρ = 1/2: L(D) = L_e Σ_{j=0}^{D-1} ρ^j -> L_e / (1 - ρ) = 1.
#   B: the same at ρ = 0.8 (a furnace closer to the white limit).

SPHERE_R = 1.0
SPHERE_RHO = np.array([0.5, 0.5, 0.8])
SPHERE_LE = np.array([0.0, 0.5, 0.2])
SPHERE_I = np.array([math.pi * SPHERE_R**2, 0.0, 0.0])  # (1 - ρ)/ρ = 1 for ρ = 1/2
SPHERE_DEPTH = 4


def _inward_sphere():
    v, f = geodesic_sphere(8)
    sphere = Mesh(v * SPHERE_R, f[:, ::-1], Lambert(SPHERE_RHO), emission=SPHERE_LE)
    # Looking away from the point light (a camera seeing it would image it as a dot).
    camera = Camera.look_at((0.0, 0.0, 0.3), (0.0, 0.0, 1.0), fov=60.0, resolution=(4, 4))
    light = PointLights([0.0, 0.0, 0.0], SPHERE_I)
    return Scene.from_meshes([sphere], emitters=[light], camera=camera, name="inward sphere")


def _sphere_closed_form(depth: int) -> np.ndarray:
    rho = SPHERE_RHO
    direct = rho * SPHERE_I / (math.pi * SPHERE_R**2)
    point = direct * sum(rho**j for j in range(depth - 1))
    emitted = SPHERE_LE * sum(rho**j for j in range(depth))
    return point + emitted


def test_inside_a_diffuse_sphere():
    scene = _inward_sphere()
    images, result = _chunk_images(
        scene, BidirectionalPathTracer(max_depth=SPHERE_DEPTH), _key(3), chunk_spp=32
    )
    whole = images.mean(axis=(1, 2))  # (K, 3)
    mean, se = whole.mean(axis=0), whole.std(axis=0, ddof=1) / math.sqrt(len(whole))
    # The geodesic sphere's triangles are flat: its radiance is that of a sphere up to the
    # tessellation (the faces' distances to the center are within 0.2 % of R).
    expected = _sphere_closed_form(SPHERE_DEPTH)
    tolerance = _threshold(1e-3, 3) * se + 0.01 * expected
    assert np.all(np.abs(mean - expected) < tolerance), (mean, expected, se)
    assert np.all(se < 0.01 * expected)  # power: known to 1 %
    assert result.dropped_splats == 0 and result.nonfinite.sum() == 0
    # The series tends to 1 in every channel: at this depth, within ρ^(D-1) of it.
    assert np.all(
        1.0 - _sphere_closed_form(SPHERE_DEPTH) <= SPHERE_RHO ** (SPHERE_DEPTH - 1) + 1e-9
    )


# ----------------------------------------------------------------------------------
# Glass and mirror, against the path tracer
# ----------------------------------------------------------------------------------


SPHERES_DEPTH = 5


@pytest.fixture(scope="module")
def spheres():
    """The box with a mirror and a glass sphere, and a BDPT render of it in 32 chunks."""
    scene = scenes.cornell_spheres((SIZE, SIZE), subdivisions=2)
    images, result = _chunk_images(
        scene, BidirectionalPathTracer(max_depth=SPHERES_DEPTH), _key(5), 8
    )
    return scene, images, result


def test_bdpt_agrees_with_the_path_tracer_around_glass_and_mirror(spheres):
    # Every strategy that would connect through a delta vertex drops out (the sphere seen
    # directly is found by the camera subpath alone, s = 0 and 1), so BDPT and the path
    # tracer estimate the same image everywhere. The path tracer's caustic is
    # heavy-tailed (tests/test_light.py): it gets 8 times BDPT's samples.
    scene, bdpt, _ = spheres
    path, _ = _chunk_images(scene, PathTracer(max_depth=SPHERES_DEPTH), _key(6), 64)
    masks = _quadrants((SIZE, SIZE))
    t = _t(bdpt, path, masks)
    assert np.all(np.abs(t) < _threshold(1e-3, t.size)), t


def test_bitwise_independent_of_chunking(spheres):
    # Chunks of 8 (the fixture's render, progressively) and of 32 samples batch different
    # samples and pixels together (as devices do): the image must not change by a bit,
    # around glass and mirror too. Device invariance of splatted images, through the same
    # film, is checked on two CPU devices for the light tracer (tests/test_light.py); here
    # it would compile BDPT once more in a subprocess.
    scene, _, eight = spheres
    bdpt = BidirectionalPathTracer(max_depth=SPHERES_DEPTH)
    whole = mcrender.render(scene, bdpt, spp=eight.spp, key=_key(5), chunk_spp=32)
    assert np.all(np.isfinite(whole.image)) and whole.image.mean() > 0
    np.testing.assert_array_equal(whole.image, eight.image)
    np.testing.assert_array_equal(whole.variance, eight.variance)


def test_configuration_errors():
    with pytest.raises(ValueError, match="max_depth"):
        BidirectionalPathTracer(max_depth=None)
    with pytest.raises(ValueError, match="heuristic"):
        BidirectionalPathTracer(heuristic="maximum")
    with pytest.raises(ValueError, match="only"):
        BidirectionalPathTracer(max_depth=2, only=(0, 1))
    bdpt = BidirectionalPathTracer(max_depth=4)
    assert len(bdpt.strategies()) == 4 + 4 * 5 // 2 and bdpt.num_splats == 4
    sky = scenes.cornell_box((4, 4), emitters=[ConstantSky(1.0)])
    with pytest.raises(ValueError, match="ConstantSky"):
        mcrender.render(sky, bdpt, spp=1, key=jax.random.key(0))

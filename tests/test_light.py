r"""Tests of mcrender.integrators.light: light tracing against closed forms and the path tracer.

**Error bars of a splatted image.** One light path splats onto several pixels, so the
pixels of one batch (sample index) are correlated and a region's standard error is not
`√(Σ s_p² / N) / n`. Renders here are taken in `K` chunks (`render_progressive`), each
chunk's image is recovered from the running means, and a region's mean is tested with
the spread of its `K` chunk means: `t = (m_a - m_b) / √(s_a² / K + s_b² / K)` is close to
normal for `K = 64` (Student's t with ~60 degrees of freedom: `|t| < 4` has a two-sided
false-alarm rate of 1.6e-4 per test). Each test states its family-wise rate. Keys are
fixed literals, so a run is deterministic.
"""

import math
import textwrap

import jax
import numpy as np
import pytest
from helpers import run_on_two_cpu_devices
from scipy import stats

import mcrender
from mcrender import scenes
from mcrender.bsdf import Lambert
from mcrender.camera import Camera
from mcrender.emitters import PointLights
from mcrender.integrators import LightTracer, PathTracer
from mcrender.render import render_progressive
from mcrender.scene import Scene

SIZE = 16
CHUNKS = 64
CHUNK_SPP = 4
DEPTH = 5


def _key(index: int):
    return jax.random.fold_in(jax.random.key(0), index)


def _chunk_images(scene, integrator, key, chunks=CHUNKS, chunk_spp=CHUNK_SPP, **kwargs):
    """The `(chunks, H, W, 3)` mean images of each chunk of a render, and the last result."""
    means, result = [], None
    for result in render_progressive(
        scene, integrator, spp=chunks * chunk_spp, key=key, chunk_spp=chunk_spp, **kwargs
    ):
        means.append(result.image.astype(np.float64) * result.spp)
    totals = np.stack(means)
    return np.diff(totals, axis=0, prepend=0.0) / chunk_spp, result


def _regions(shape, grid=4, exclude=None):
    """Boolean masks of a `grid x grid` partition of the image (minus `exclude`)."""
    height, width = shape
    masks = []
    for i in range(grid):
        for j in range(grid):
            m = np.zeros(shape, bool)
            m[
                i * height // grid : (i + 1) * height // grid,
                j * width // grid : (j + 1) * width // grid,
            ] = True
            if exclude is not None:
                m &= ~exclude
            if m.sum() >= 4:
                masks.append(m)
    return masks


def _region_t(a, b, masks):
    """`t` per region and channel between two sets of chunk images (module docstring)."""
    out = []
    for m in masks:
        ra, rb = a[:, m].mean(axis=1), b[:, m].mean(axis=1)  # (K, 3)
        se = np.sqrt(ra.var(axis=0, ddof=1) / len(ra) + rb.var(axis=0, ddof=1) / len(rb))
        out.append((ra.mean(axis=0) - rb.mean(axis=0)) / se)
    return np.asarray(out)


def _threshold(alpha, num_tests):
    """The two-sided Šidák-corrected normal quantile for `num_tests` at rate `alpha`."""
    alpha_1 = 1.0 - (1.0 - alpha) ** (1.0 / num_tests)
    return float(stats.norm.isf(0.5 * alpha_1))


# ----------------------------------------------------------------------------------
# Against the path tracer, in expectation, at equal depth
# ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def cornell():
    return scenes.cornell_box((SIZE, SIZE))


@pytest.fixture(scope="module")
def cornell_light(cornell):
    return _chunk_images(cornell, LightTracer(max_depth=DEPTH), _key(1))


def test_light_tracer_agrees_with_the_path_tracer_on_the_cornell_box(cornell, cornell_light):
    light, _ = cornell_light
    path, _ = _chunk_images(cornell, PathTracer(max_depth=DEPTH), _key(2))
    masks = _regions((SIZE, SIZE))
    t = _region_t(light, path, masks)
    # 16 regions x 3 channels at a family-wise false-alarm rate of 1e-3 (|t| < 4.5).
    assert np.all(np.abs(t) < max(4.0, _threshold(1e-3, t.size))), t
    # The test has power: each region's mean is known to a few percent.
    region = np.stack([light[:, m].mean(axis=1) for m in masks])  # (regions, K, 3)
    relative = region.std(axis=1, ddof=1) / math.sqrt(CHUNKS) / region.mean(axis=1)
    assert np.median(relative) < 0.05, relative


def _first_hits_delta(scene, samples=4):
    """`(H, W)` True where some film position of the pixel sees a delta surface first."""
    width, height = scene.camera.resolution
    offsets = (np.arange(samples) + 0.5) / samples
    xs, ys = np.meshgrid(np.arange(width), np.arange(height))
    seen = np.zeros((height, width), bool)
    delta = np.array([type(b).is_delta for b in scene.materials.bsdfs])
    for dx in offsets:
        for dy in offsets:
            xy = np.stack([xs + dx, ys + dy], -1).reshape(-1, 2).astype(np.float32)
            o, d, _ = jax.vmap(scene.camera.generate_ray)(xy)
            si = scene.intersect(o, d)
            mid = np.asarray(si.material_id)
            seen |= (np.asarray(si.hit) & delta[np.maximum(mid, 0)]).reshape(height, width)
    return seen


def test_light_tracer_agrees_with_the_path_tracer_around_glass_and_mirror():
    # The pixels that see a sphere directly carry light the light tracer cannot connect
    # (its last vertex before the camera is a delta): they are left out. Everywhere else,
    # caustics on the floor included, both estimate the same image. The path tracer's
    # caustic is heavy-tailed (rare BSDF samples from the floor through the glass onto
    # the small light), so at equal spp its sample variance underestimates its error
    # (|t| reached 4.3 there): it gets 16 times the light tracer's samples.
    scene = scenes.cornell_spheres((SIZE, SIZE), subdivisions=2)
    light, _ = _chunk_images(scene, LightTracer(max_depth=DEPTH), _key(3))
    path, _ = _chunk_images(scene, PathTracer(max_depth=DEPTH), _key(4), chunk_spp=16 * CHUNK_SPP)
    masks = _regions((SIZE, SIZE), exclude=_first_hits_delta(scene))
    t = _region_t(light, path, masks)
    assert np.all(np.abs(t) < max(4.0, _threshold(1e-3, t.size))), t
    # Where the camera sees the mirror, the light tracer has (almost) nothing.
    seen = _first_hits_delta(scene)
    assert light.mean(axis=0)[seen].mean() < 0.5 * path.mean(axis=0)[seen].mean()


# ----------------------------------------------------------------------------------
# Closed forms
# ----------------------------------------------------------------------------------

PLANE_RHO = 0.6
PLANE_INTENSITY = np.array([2.0, 1.0, 0.5])
PLANE_LIGHT = np.array([0.3, -1.5, 1.2])  # (x, y, height): behind the camera, out of view


def _plane_scene():
    half = 4.0
    v = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]], float)
    camera = Camera.look_at((0.0, -1.0, 0.9), (0.0, 0.8, 0.0), (0.0, 0.0, 1.0), fov=30.0,
                            resolution=(SIZE, SIZE))  # fmt: skip
    return Scene.from_arrays(
        v,
        np.array([[0, 1, 2], [0, 2, 3]]),
        0,
        [Lambert(PLANE_RHO)],
        emitters=[PointLights(PLANE_LIGHT, PLANE_INTENSITY)],
        camera=camera,
    )


def _plane_radiance(scene, nodes=8):
    """The exact pixel values: `L(x) = ρ I h / (π r³)` averaged over each pixel (quadrature)."""
    width, height = scene.camera.resolution
    g, w = np.polynomial.legendre.leggauss(nodes)
    g, w = 0.5 * (g + 1.0), 0.5 * w
    image = np.zeros((height, width, 3))
    xs, ys = np.meshgrid(np.arange(width), np.arange(height))
    for a, wa in zip(g, w, strict=True):
        for b, wb in zip(g, w, strict=True):
            xy = np.stack([xs + a, ys + b], -1).reshape(-1, 2).astype(np.float32)
            o, d, _ = (np.asarray(x, np.float64) for x in jax.vmap(scene.camera.generate_ray)(xy))
            t = -o[:, 2] / d[:, 2]
            x = o + t[:, None] * d
            on_plane = (t > 0) & np.all(np.abs(x[:, :2]) < 4.0, axis=1)
            assert np.all(on_plane), "the view must stay on the plane"
            r = np.linalg.norm(x - PLANE_LIGHT, axis=1)
            radiance = PLANE_RHO * PLANE_INTENSITY[None] * PLANE_LIGHT[2] / (np.pi * r**3)[:, None]
            image += wa * wb * radiance.reshape(height, width, 3)
    return image


def test_diffuse_plane_under_a_point_light():
    scene = _plane_scene()
    light, result = _chunk_images(scene, LightTracer(max_depth=2), _key(5), chunks=32, chunk_spp=8)
    exact = _plane_radiance(scene)
    masks = _regions((SIZE, SIZE))
    z = []
    for m in masks:
        r = light[:, m].mean(axis=1)
        z.append(
            (r.mean(axis=0) - exact[m].mean(axis=0)) / (r.std(axis=0, ddof=1) / math.sqrt(len(r)))
        )
    # 16 regions x 3 channels, family-wise false-alarm rate 1e-3.
    assert np.all(np.abs(z) < _threshold(1e-3, 48)), z
    assert result.dropped_splats == 0 and result.nonfinite.sum() == 0


def test_light_tracer_furnace():
    # Every face emits L_e and reflects ρ: L = L_e Σ_{k<D} ρ^k for depth D.
    rho, le, depth = 0.5, np.array([1.0, 0.5, 2.0]), 3
    scene = scenes.furnace_box(albedo=rho, emission=le.tolist(), resolution=(8, 8))
    light, _ = _chunk_images(scene, LightTracer(max_depth=depth), _key(6), chunks=32, chunk_spp=8)
    expected = le * sum(rho**k for k in range(depth))
    whole = light.mean(axis=(1, 2))  # (K, 3) per-chunk image means
    se = whole.std(axis=0, ddof=1) / math.sqrt(len(whole))
    assert np.all(np.abs(whole.mean(axis=0) - expected) < 4.5 * se), (whole.mean(axis=0), se)
    assert np.all(se < 0.01 * expected)  # power: known to 1 %


# ----------------------------------------------------------------------------------
# Determinism: chunking and devices
# ----------------------------------------------------------------------------------


_TWO_DEVICES = textwrap.dedent(
    """
    import sys

    import jax
    import numpy as np

    from mcrender import scenes
    from mcrender.integrators import LightTracer
    from mcrender.render import render

    assert jax.device_count() == 2
    scene = scenes.cornell_box(({size}, {size}))
    result = render(scene, LightTracer(max_depth={depth}), spp={spp},
                    key=jax.random.fold_in(jax.random.key(0), 1), chunk_spp=16)
    np.save(sys.argv[1], np.stack([result.image, result.variance]))
    """
)


def test_splatted_image_is_bitwise_independent_of_chunking_and_devices(
    tmp_path, cornell, cornell_light
):
    _, result = cornell_light  # 256 spp in chunks of 4
    again = mcrender.render(
        cornell, LightTracer(max_depth=DEPTH), spp=CHUNKS * CHUNK_SPP, key=_key(1), chunk_spp=16
    )
    np.testing.assert_array_equal(again.image, result.image)
    np.testing.assert_array_equal(again.variance, result.variance)
    path = tmp_path / "two.npy"
    script = _TWO_DEVICES.format(size=SIZE, depth=DEPTH, spp=CHUNKS * CHUNK_SPP)
    run_on_two_cpu_devices(script, str(path))
    image, variance = np.load(path)
    np.testing.assert_array_equal(image, result.image)
    np.testing.assert_array_equal(variance, result.variance)


def test_light_tracer_configuration_errors():
    with pytest.raises(ValueError, match="max_depth=None"):
        LightTracer(max_depth=None)
    with pytest.raises(ValueError, match="`rr`"):
        LightTracer(rr="always")
    assert LightTracer(max_depth=3).num_splats == 3 and not LightTracer().has_values

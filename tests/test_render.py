"""The renderer: the estimate it averages, its error bars, determinism, non-finite samples.

Statistical checks use |z| < 4.5 (two-sided p ≈ 7e-6 each; under 1e-4 for the file).
"""

import os
import subprocess
import sys
import textwrap

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcrender import scenes
from mcrender.frame import dot
from mcrender.integrators.base import AbstractIntegrator
from mcrender.render import (
    Strata,
    film_position,
    render,
    render_progressive,
    tent,
    use_cpu_cores,
)


class _EyeLight(AbstractIntegrator):
    """|cos| between the camera ray and the hit's normal, plus emission: a cheap deterministic
    function of the ray, so the render's only randomness is the film sample."""

    def radiance(self, scene, origin, direction, time, sampler):
        si = scene.intersect(origin, direction, time)
        shade = jnp.where(si.hit, jnp.abs(dot(si.geometric_normal, direction)), 0.0)
        return shade * jnp.ones(3) + si.emission, {}


class _Uniform(AbstractIntegrator):
    """Radiance = one uniform of the "test" stream: E = 1/2, Var = 1/12, known exactly."""

    def radiance(self, scene, origin, direction, time, sampler):
        return sampler.uniforms("test", 1)[0] * jnp.ones(3), {}


class _NaNLeft(AbstractIntegrator):
    """NaN on the left half of the image (film x < 0 in camera space), 1 elsewhere."""

    def radiance(self, scene, origin, direction, time, sampler):
        left = dot(direction, scene.camera.right) < 0
        return jnp.where(left, jnp.nan, 1.0) * jnp.ones(3), {}


@pytest.fixture(scope="module")
def box():
    scene = scenes.cornell_box()
    return eqx.tree_at(lambda s: s.camera, scene, scene.camera.with_resolution(16, 12))


def test_image_shape_and_error_estimate_of_a_known_estimator(box):
    spp = 64
    result = render(box, _Uniform(), spp=spp, key=jax.random.key(0))
    assert result.image.shape == (12, 16, 3) and result.spp == spp
    # Each pixel's mean of 64 U(0,1) values: sd sqrt(1/12/64) = 0.036. Over all pixels
    # the grand mean has sd 0.036 / sqrt(192).
    grand = result.image[..., 0].mean()
    assert abs(grand - 0.5) < 4.5 * np.sqrt(1 / 12 / spp / 192)
    # The per-pixel sample variance averages to 1/12 (sd of the average ≈ 0.0013).
    assert result.variance[..., 0].mean() == pytest.approx(1 / 12, abs=0.006)
    np.testing.assert_allclose(result.stderr, np.sqrt(result.variance / spp))


def test_bitwise_identical_for_any_chunking(box):
    key = jax.random.key(3)
    whole = render(box, _EyeLight(), spp=9, key=key)
    for chunk in (1, 4):
        part = render(box, _EyeLight(), spp=9, key=key, chunk_spp=chunk)
        np.testing.assert_array_equal(part.image, whole.image)
        np.testing.assert_array_equal(part.variance, whole.variance)
    other = render(box, _EyeLight(), spp=9, key=jax.random.key(4))
    assert not np.array_equal(other.image, whole.image)


def test_progressive_results_and_callback(box):
    seen = []
    final = render(box, _Uniform(), spp=6, key=jax.random.key(0), chunk_spp=2, callback=seen.append)
    assert [r.spp for r in seen] == [2, 4, 6]
    np.testing.assert_array_equal(seen[-1].image, final.image)
    steps = list(render_progressive(box, _Uniform(), spp=4, key=jax.random.key(0), chunk_spp=3))
    assert [r.spp for r in steps] == [3, 4]
    assert final.compile_seconds >= 0 and final.seconds >= 0


def test_progress_bar_prints_rate_and_time_left(box, capsys):
    render(box, _Uniform(), spp=2, key=jax.random.key(0), chunk_spp=1, progress=True)
    err = capsys.readouterr().err
    assert "2/2 spp" in err and "samples/s" in err and "left" in err


def test_non_finite_samples_are_counted_and_reported(box):
    with pytest.warns(RuntimeWarning, match="not finite"):
        result = render(box, _NaNLeft(), spp=4, key=jax.random.key(0))
    # Pixel columns 0..7 of 16 look left of the view axis: exactly half the pixels.
    assert result.nonfinite.sum() == 4 * 12 * 8
    assert np.all(result.nonfinite[:, :8] == 4) and np.all(result.nonfinite[:, 8:] == 0)
    assert np.all(np.isfinite(result.image))


def test_tent_filter_warp_and_stratified_film_positions():
    u = jnp.linspace(0.0, 1.0, 100_001)[:-1]
    x = np.asarray(tent(u))
    # The tent's CDF at x: F(x) = (1 + x)²/2 for x < 0, so F(-0.5) = 1/8.
    assert np.mean(x < -0.5) == pytest.approx(1 / 8, abs=1e-4)
    assert x.min() >= -1 and x.max() <= 1
    strata = Strata.for_spp(16)
    for offset in (0, 5):
        positions = jax.vmap(
            lambda s, o=offset: film_position(jnp.full(2, 0.5), s, jnp.uint32(o), strata, "box")
        )(jnp.arange(16, dtype=jnp.uint32))
        cells = np.floor(np.asarray(positions) * 4).astype(int)
        assert len({tuple(c) for c in cells}) == 16  # one sample per stratum of the 4x4 grid
        # Consecutive samples are not in the same row (the order is shuffled).
        assert len({c[1] for c in cells[:4]}) > 1
    assert int(Strata.for_spp(15).n) == 1  # not a square: no stratification


def test_progressive_snapshots_are_unbiased(box):
    """After 4 of 16 samples each pixel's film positions are still uniform over the pixel.

    The radiance is the ray's vertical film coordinate. Visiting the strata row by row
    would put the first 4 samples in the top row of the 4x4 grid and fail this."""

    class FilmY(AbstractIntegrator):
        def radiance(self, scene, origin, direction, time, sampler):
            return dot(direction, scene.camera.up) * jnp.ones(3), {}

    first = next(render_progressive(box, FilmY(), spp=16, key=jax.random.key(0), chunk_spp=4))
    whole = render(box, FilmY(), spp=16, key=jax.random.key(0))
    # Each pixel's mean direction component after 4 samples vs after all 16: the difference
    # is zero-mean noise if and only if the first 4 samples are unbiased.
    diff = (first.image - whole.image)[..., 0]
    scale = np.sqrt(first.variance[..., 0] / 4).mean()
    assert abs(diff.mean()) < 4.5 * scale / np.sqrt(diff.size)


def test_bad_arguments_raise_clear_errors(box):
    with pytest.raises(TypeError, match="integrator"):
        render(box, lambda *a: 0, spp=1, key=jax.random.key(0))
    with pytest.raises(ValueError, match="spp"):
        render(box, _Uniform(), spp=0, key=jax.random.key(0))
    with pytest.raises(ValueError, match="pixel_filter"):
        render(box, _Uniform(), spp=1, key=jax.random.key(0), pixel_filter="gauss")


_TWO_DEVICES = textwrap.dedent(
    """
    import sys, equinox as eqx, jax, jax.numpy as jnp, numpy as np
    sys.path.insert(0, {tests!r})
    from test_render import _EyeLight, _traced_image_and_gradient
    from mcrender import scenes
    from mcrender.render import render, use_cpu_cores
    assert use_cpu_cores(2) == 2 and len(jax.devices()) == 2, jax.devices()
    scene = scenes.cornell_box()
    scene = eqx.tree_at(lambda s: s.camera, scene, scene.camera.with_resolution(16, 12))
    image, gradient = _traced_image_and_gradient(scene)
    np.savez({out!r}, image=render(scene, _EyeLight(), spp=9, key=jax.random.key(3)).image,
             traced=image, gradient=gradient)
    """
)


def _traced_image_and_gradient(scene):
    """A differentiated render (the path tracer, depth 2): its image, and the gradient of
    the image's mean with respect to the red wall's albedo."""
    from mcrender.integrators import PathTracer

    red = scene.materials.names.index("left_wall")

    def mean(albedo):
        s = eqx.tree_at(lambda s: s.materials.bsdfs[red].albedo, scene, albedo)
        image = render(s, PathTracer(max_depth=2), spp=4, key=jax.random.key(5)).image
        return jnp.mean(image), image

    (_, image), gradient = jax.jit(jax.value_and_grad(mean, has_aux=True))(
        scene.materials.bsdfs[red].albedo
    )
    return np.asarray(image), np.asarray(gradient)


def test_bitwise_identical_on_two_devices(box, tmp_path):
    # Concrete renders are bitwise the same on two devices; differentiated ones too, image
    # and gradient (a fixed number of pixel blocks, each with its own copy of the albedo,
    # their gradients added in block order).
    out = tmp_path / "two.npz"
    script = _TWO_DEVICES.format(tests=os.path.dirname(__file__), out=str(out))
    subprocess.run([sys.executable, "-c", script], check=True, timeout=600)
    two = np.load(out)
    one = render(box, _EyeLight(), spp=9, key=jax.random.key(3)).image
    np.testing.assert_array_equal(two["image"], one)
    image, gradient = _traced_image_and_gradient(box)
    np.testing.assert_array_equal(two["traced"], image)
    np.testing.assert_array_equal(two["gradient"], gradient)
    assert np.all(np.abs(gradient) > 0)


def test_aovs_are_first_hit_averages(box):
    result = render(
        box,
        _EyeLight(),
        spp=4,
        key=jax.random.key(6),
        aovs=("albedo", "normal", "depth", "position"),
    )
    aovs = result.aovs
    assert {k: v.shape[-1] for k, v in aovs.items()} == {
        "albedo": 3,
        "normal": 3,
        "depth": 1,
        "position": 3,
    }
    # Inside the box's view every pixel sees a wall, whose albedo is one of the Cornell
    # reflectances (mixed at edges); the 4:3 film's corners see past the box: all zero.
    depth = aovs["depth"][..., 0]
    seen = depth > 0
    assert 0.5 < seen.mean() < 1.0 and np.all((depth[seen] > 0.4) & (depth[seen] < 2.0))
    assert np.all(aovs["albedo"][depth == 0] == 0) and np.all(aovs["normal"][depth == 0] == 0)
    norms = np.linalg.norm(aovs["normal"], axis=-1)
    assert np.all(norms <= 1.0 + 1e-5) and np.median(norms[seen]) > 0.999
    red = np.asarray(scenes.CORNELL_REFLECTANCE["red"], np.float32)
    assert np.any(np.all(np.abs(aovs["albedo"] - red) < 1e-6, axis=-1))
    # The position lies at the depth from the eye: |mean p - eye| = mean |p - eye| up to
    # the curvature of the distance over a pixel's footprint (below 1e-3 relative).
    eye = np.asarray(box.camera.eye)
    distance = np.linalg.norm(aovs["position"] - eye, axis=-1)
    assert np.median(np.abs(distance / np.where(seen, depth, 1.0) - 1.0)[seen]) < 1e-3
    with pytest.raises(ValueError, match="aovs"):
        render(box, _EyeLight(), spp=1, key=jax.random.key(0), aovs=("roughness",))


def test_crop_window_renders_the_same_pixels():
    from mcrender.integrators import LightTracer

    scene = scenes.cornell_box((12, 10))
    for integrator in (_Uniform(), LightTracer(max_depth=2)):
        whole = render(scene, integrator, spp=4, key=jax.random.key(7))
        window = render(scene, integrator, spp=4, key=jax.random.key(7), crop=(3, 2, 10, 7))
        assert window.image.shape == (5, 7, 3)
        np.testing.assert_array_equal(window.image, whole.image[2:7, 3:10])
        np.testing.assert_array_equal(window.variance, whole.variance[2:7, 3:10])
    with pytest.raises(ValueError, match="crop"):
        render(scene, _Uniform(), spp=1, key=jax.random.key(0), crop=(5, 5, 5, 8))


def test_use_cpu_cores_after_jax_started_warns_and_keeps_the_count():
    jnp.zeros(1).block_until_ready()  # JAX has run an operation
    with pytest.warns(UserWarning, match="before any JAX work"):
        assert use_cpu_cores(3) == jax.device_count("cpu")
    with pytest.raises(ValueError, match="positive"):
        use_cpu_cores(0)

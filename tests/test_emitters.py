"""Tests of the emitters' emitted rays (`sample_le`, `pdf_le`): what light paths start from.

Flux identities: `radiance |cos θ| / (pdf_pos pdf_dir)` estimates the emitted power
without bias. Each z-test uses the estimator's own standard error with |z| < 4.5 (a
two-sided false-alarm rate of 7e-6 per test, under 1e-4 for the file); direction
chi-square tests run at 1e-3 (Šidák over the two).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcrender import stats
from mcrender.bsdf import Lambert
from mcrender.emitters import ConstantSky, PointLights
from mcrender.frame import to_local
from mcrender.scene import Scene

Z = 4.5
N = 200_000


def _quad_scene(emitters=(), emission=None):
    """Two one-sided emitting quads (areas 1 and 0.5) facing +z and -x, or plain quads."""
    v = np.array(
        [
            [0, 0, 0],
            [1, 0, 0],
            [1, 1, 0],
            [0, 1, 0],
            [2, 0, 0],
            [2, 0.5, 0],
            [2, 0.5, 1],
            [2, 0, 1],
        ],
        float,
    )
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 6, 5], [4, 7, 6]])
    return Scene.from_arrays(
        v, f, [0, 0, 1, 1], [Lambert(0.5), Lambert(0.5)], emission=emission, emitters=emitters
    )


_emit = jax.jit(lambda emitters, u: jax.vmap(emitters.sample_le)(u))


def _weights(scene, key):
    rays = _emit(scene.emitters, jax.random.uniform(key, (N, 5)))
    return rays, np.asarray(jax.vmap(lambda r: r.throughput())(rays), np.float64)


def _assert_mean(samples, expected):
    mean, stderr = samples.mean(axis=0), samples.std(axis=0) / math.sqrt(samples.shape[0])
    tolerance = Z * stderr + 1e-6 * np.abs(expected)
    assert np.all(np.abs(mean - expected) <= tolerance), (mean, expected, stderr)


def test_area_lights_emit_pi_a_le():
    le = np.array([[2.0, 1.0, 0.5], [0.3, 3.0, 1.0]])
    scene = _quad_scene(emission=le)
    rays, beta = _weights(scene, jax.random.key(1))
    _assert_mean(beta, math.pi * (1.0 * le[0] + 0.5 * le[1]))
    # Every ray leaves its light on the emitting side.
    assert np.all(np.asarray(jax.vmap(jnp.dot)(rays.normal, rays.direction)) > 0)


def test_point_lights_emit_four_pi_i():
    intensity = np.array([[1.0, 2.0, 3.0], [0.5, 0.5, 0.1]])
    lights = PointLights([[0.5, 0.5, 1.0], [1.5, 0.2, 0.4]], intensity)
    scene = _quad_scene(emitters=[lights])
    _, beta = _weights(scene, jax.random.key(2))
    _assert_mean(beta, 4.0 * math.pi * intensity.sum(axis=0))


def test_sky_rays_carry_pi_l_pi_r2_through_the_bounding_disk():
    # The flux through a disk of radius R about the bounding sphere's center c, crossing
    # from one side, is π L · π R²: count the rays that cross it that way.
    radiance = np.array([1.0, 0.5, 2.0])
    scene = _quad_scene(emitters=[ConstantSky(radiance)])
    rays, beta = _weights(scene, jax.random.key(3))
    center = np.asarray(scene.emitters.scene_center, np.float64)
    r = float(scene.emitters.scene_radius)
    for normal in (np.array([0.0, 0.0, 1.0]), np.array([0.6, 0.0, 0.8])):
        o = np.asarray(rays.origin, np.float64) - center
        d = np.asarray(rays.direction, np.float64)
        along = d @ normal
        t = -(o @ normal) / np.where(along != 0, along, 1.0)
        hit = o + t[:, None] * d
        crosses = (along < 0) & (t > 0) & (np.sum(hit * hit, axis=1) < r * r)
        _assert_mean(beta * crosses[:, None], math.pi * radiance * math.pi * r * r)


def test_emitted_directions_follow_their_pdfs():
    le = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    area = _quad_scene(emission=le)
    point = _quad_scene(emitters=[PointLights([0.5, 0.5, 1.0], 1.0)])

    def cosine_sample(key, n):  # area light directions in the light's frame
        rays = _emit(area.emitters, jax.random.uniform(key, (n, 5)))
        return jax.vmap(to_local)(rays.direction, rays.normal)

    def sphere_sample(key, n):
        return _emit(point.emitters, jax.random.uniform(key, (n, 5))).direction

    for sample, pdf, domain in (
        (cosine_sample, lambda w: jnp.maximum(w[:, 2], 0.0) / jnp.pi, "hemisphere"),
        (sphere_sample, lambda w: jnp.full(w.shape[0], 1.0 / (4 * jnp.pi)), "sphere"),
    ):
        result = stats.chi2_test(
            sample,
            pdf,
            domain,
            key=jax.random.key(4),
            num_samples=100_000,
            significance=1e-3,
            num_tests=2,
        )
        assert result.passed, result


@pytest.mark.parametrize("kind", ["area", "point", "sky"])
def test_pdf_le_equals_the_sampled_densities(kind):
    if kind == "area":
        scene = _quad_scene(emission=np.array([[1.0, 1.0, 1.0], [2.0, 0.0, 1.0]]))
    elif kind == "point":
        scene = _quad_scene(
            emitters=[PointLights([[0.5, 0.5, 1.0], [0.0, 2.0, 0.0]], [[1.0, 1, 1], [3.0, 3, 3]])]
        )
    else:
        scene = _quad_scene(
            emission=np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]), emitters=[ConstantSky(0.5)]
        )
    rays = _emit(scene.emitters, jax.random.uniform(jax.random.key(5), (2000, 5)))
    pdf_pos, pdf_dir = jax.vmap(scene.emitters.pdf_le)(rays.light, rays.normal, rays.direction)
    np.testing.assert_allclose(pdf_pos, rays.pdf_pos, rtol=1e-6)
    np.testing.assert_allclose(pdf_dir, rays.pdf_dir, rtol=1e-5, atol=1e-7)


def test_a_scene_without_lights_cannot_start_a_light_path():
    scene = _quad_scene()
    with pytest.raises(ValueError, match="no light to start a light path"):
        scene.emitters.sample_le(jnp.zeros(5))

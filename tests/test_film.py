"""Tests of mcrender.film: pixel filters, their sampling, and the splat image.

Statistical checks use a fixed seed; chi-square tests run at a family-wise false-alarm
rate of 1e-3 over the three filters (Šidák), each filter's two axes pooled into one
histogram of the square.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcrender import film, stats

FILTERS = (film.BoxFilter(), film.TentFilter(), film.GaussianFilter())


@pytest.mark.parametrize("pixel_filter", FILTERS, ids=lambda f: f.name)
def test_filter_integral_by_quadrature(pixel_filter):
    r = pixel_filter.radius
    x, w = np.polynomial.legendre.leggauss(64)
    # Composite rule on 16 panels of [-r, r] (the box and tent have kinks at 0 and ±r).
    edges = np.linspace(-r, r, 17)
    total = 0.0
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        nodes = 0.5 * (hi - lo) * x + 0.5 * (hi + lo)
        total += 0.5 * (hi - lo) * np.sum(w * pixel_filter.eval_1d(nodes, np))
    assert total == pytest.approx(pixel_filter.integral_1d(), rel=1e-6)


@pytest.mark.parametrize("pixel_filter", FILTERS, ids=lambda f: f.name)
def test_filter_sampling_follows_the_filter(pixel_filter):
    r = pixel_filter.radius

    def sample(key, n):  # offsets scaled to the unit square
        u = jax.random.uniform(key, (n, 2))
        return (pixel_filter.sample_1d(u) + r) / (2 * r)

    def pdf(p):  # the density of the scaled offsets
        offset = p * (2 * r) - r
        return pixel_filter.normalized(offset) * (2 * r) ** 2

    result = stats.chi2_test(
        sample,
        pdf,
        "square",
        key=jax.random.key(11),
        num_samples=200_000,
        resolution=(24, 24),
        significance=1e-3,
        num_tests=len(FILTERS),
    )
    assert result.passed, result


@pytest.mark.parametrize("pixel_filter", FILTERS, ids=lambda f: f.name)
def test_splat_taps_are_the_filter_weights_of_every_pixel(pixel_filter):
    rng = np.random.default_rng(3)
    resolution = (9, 7)
    position = rng.uniform(-1.0, 10.0, (200, 2))
    value = rng.uniform(0.0, 1.0, (200, 3))
    image, dropped = film.splat_image(pixel_filter, position, value, resolution)
    # Brute force: every pixel q gets h_q(p) C with h_q(p) = h(p - c_q) / ∫ h.
    width, height = resolution
    centers = np.stack(np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5), -1)
    offsets = position[:, None, :] - centers.reshape(-1, 2)[None]
    weights = pixel_filter.normalized(offsets, np)
    reach = pixel_filter.radius
    x, y = position[:, 0], position[:, 1]
    within = (x > -reach) & (x < width + reach) & (y > -reach) & (y < height + reach)
    expected = np.einsum("mq,mc->qc", weights * within[:, None], value)
    np.testing.assert_allclose(image, expected, rtol=1e-12, atol=1e-14)
    assert dropped == int(np.sum(~within))


def test_splat_mass_is_kept_away_from_the_border():
    # The box's and the tent's weights over the pixel lattice sum to 1 (a partition of
    # unity), so a splat's mass is kept; the Gaussian's sum is ∫h only on average (each
    # pixel still gets its own filtered measurement, which is what is estimated).
    rng = np.random.default_rng(4)
    position = rng.uniform(3.0, 13.0, (500, 2))
    value = rng.uniform(0.0, 1.0, (500, 3))
    for pixel_filter in FILTERS[:2]:
        image, dropped = film.splat_image(pixel_filter, position, value, (16, 16))
        np.testing.assert_allclose(image.sum(axis=0), value.sum(axis=0), rtol=1e-12)
        assert dropped == 0


def test_non_finite_splats_are_dropped_and_counted():
    position = np.array([[1.5, 1.5], [np.nan, 1.0], [2.5, 0.5], [1.0, 1.0], [40.0, 2.0]])
    value = np.array([[1.0, 1, 1], [1, 1, 1], [np.inf, 0, 0], [0, 0, 0], [1, 1, 1]])
    image, dropped = film.splat_image(film.BoxFilter(), position, value, (4, 4))
    assert dropped == 3  # the NaN position, the infinite value, the splat off the film
    assert image.sum() == 3.0 and image[1 * 4 + 1].tolist() == [1.0, 1.0, 1.0]


def test_traced_splat_image_matches_the_host_one():
    rng = np.random.default_rng(5)
    position = rng.uniform(-2.0, 12.0, (300, 2)).astype(np.float32)
    value = rng.uniform(0.0, 1.0, (300, 3)).astype(np.float32)
    for pixel_filter in FILTERS:
        host, dropped = film.splat_image(pixel_filter, position, value, (10, 8))
        traced, traced_dropped = jax.jit(
            lambda p, v, f=pixel_filter: film.splat_image_traced(f, p, v, (10, 8))
        )(jnp.asarray(position), jnp.asarray(value))
        np.testing.assert_allclose(np.asarray(traced), host, rtol=2e-5, atol=1e-6)
        assert int(traced_dropped) == dropped


def test_unknown_filter_names_the_argument():
    with pytest.raises(ValueError, match="pixel_filter"):
        film.make_filter("mitchell")

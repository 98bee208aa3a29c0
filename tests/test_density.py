"""Tests of mcrender.integrators.density: the k-NN and fixed-radius density estimates.

The statistical tests use a case where the density is known exactly: `N` points
uniform on a sphere of radius `R`. By Archimedes' hat-box theorem the area of the
sphere within *Euclidean* distance `d` of a point of the sphere is exactly `π d²`, so
the area element in terms of `d` is `2π d dd`, as in the plane: every disc kernel
integrates to 1 over the cap, and the k-NN radius obeys `π r_k² / A ~ Beta(k, N - k + 1)`
(module docstring of `density`). With weights `A / N` the density is exactly 1.

Queries are `M` points of a Fibonacci lattice on the sphere, far enough apart that
their caps do not overlap, so their estimates are (negatively, through the fixed `N`)
nearly independent and the variance of their mean is at most the per-query variance
over `M`. Each z-test is two-sided at 4.42 standard errors: a false alarm rate of 1e-5
under the normal approximation of the mean of `M` estimates (the skewness of the k-NN
estimate, inverse gamma, makes the upper tail up to twice that), fixed seeds.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcrender.geometry import build_kdtree, knn, radius_search
from mcrender.integrators.density import (
    KERNELS,
    disc_kernel,
    fixed_radius_estimate,
    knn_estimate,
)

R = 2.0
AREA = 4.0 * np.pi * R**2
N = 80_000
M = 1000
K = 8
MEAN_COUNT = 24.0  # fixed-radius: expected number of points within r
Z = 4.42  # two-sided false alarm rate 1e-5 per test
SEED = 2024


def _fibonacci_sphere(m: int) -> np.ndarray:
    i = np.arange(m) + 0.5
    z = 1.0 - 2.0 * i / m
    phi = np.pi * (1.0 + np.sqrt(5.0)) * i
    s = np.sqrt(1.0 - z * z)
    return R * np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


@pytest.fixture(scope="module")
def sphere():
    """Points uniform on the sphere, their tree, the lattice queries, and random marks of
    mean `A / N`."""
    rng = np.random.default_rng(SEED)
    d = rng.normal(size=(N, 3))
    points = (R * d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    queries = _fibonacci_sphere(M).astype(np.float32)
    marks = (AREA / N) * rng.uniform(0.5, 1.5, N)
    return {"tree": build_kdtree(points), "queries": queries, "marks": marks}


@pytest.fixture(scope="module")
def knn_result(sphere):
    result = knn(sphere["tree"], sphere["queries"], K)
    # Disjoint caps: the largest k-NN radius is well below half the lattice spacing.
    spacing = R * np.sqrt(4.0 * np.pi / M)
    assert float(jnp.max(result.radius)) < 0.4 * spacing
    return result


@pytest.fixture(scope="module")
def ball_result(sphere):
    radius = np.sqrt(MEAN_COUNT * AREA / (np.pi * N))
    result = radius_search(sphere["tree"], sphere["queries"], radius, 64)
    assert not bool(jnp.any(result.overflow))
    return radius, result


def _z(estimates, mean, variance=None):
    """z-score of the mean of the estimates against `mean`, with the per-estimate
    `variance` given (exact) or estimated from the estimates."""
    estimates = np.asarray(estimates, np.float64)
    if variance is None:
        variance = estimates.var(ddof=1)
    return (estimates.mean() - mean) / np.sqrt(variance / estimates.size)


def _unit_weights(index):
    return jnp.full(index.shape, AREA / N, jnp.float32)


def _mark_weights(marks, index):
    return jnp.where(index >= 0, jnp.asarray(marks, jnp.float32)[index], 0.0)


KNN_VARIANCE = (N - K + 1) / (N * (K - 2))  # interior, uniform kernel, unit weights


# ----------------------------------------------------------------------------- kernels


@pytest.mark.parametrize("name", KERNELS)
def test_disc_kernels_normalized(name):
    """`∫₀^r K(ρ; r) 2πρ dρ = 1` (midpoint rule, 20,000 cells), and `K = 0` past `r`."""
    r = 0.7
    edges = np.linspace(0.0, r, 20_001)
    rho = 0.5 * (edges[1:] + edges[:-1])
    values = np.asarray(disc_kernel(jnp.asarray(rho**2), r * r, name), np.float64)
    np.testing.assert_allclose(np.sum(values * 2 * np.pi * rho * np.diff(edges)), 1.0, rtol=1e-5)
    outside = disc_kernel(jnp.asarray([0.49001, 1.0, np.inf]), 0.49, name)
    assert np.all(np.asarray(outside) == 0)
    assert np.all(np.asarray(disc_kernel(jnp.asarray([0.1]), jnp.asarray([0.0]), name)) == 0)


# ----------------------------------------------------------------------------- statistical


def test_knn_estimate_unbiased_on_sphere(knn_result):
    """The interior uniform estimate `(k - 1) w / (π r_k²)` has mean exactly 1 and variance
    `(N - k + 1) / (N (k - 2))` (binomial process); its mean over `M` caps is within 4.42
    standard errors of 1 (false alarm rate 1e-5)."""
    est = knn_estimate(_unit_weights(knn_result.index), knn_result.distance2)
    assert abs(_z(est, 1.0, KNN_VARIANCE)) < Z


def test_classic_knn_estimate_biased_by_k_over_k_minus_1(knn_result):
    """The classic estimate `k w / (π r_k²)` is high by `k / (k - 1)` in expectation: its
    mean is within 4.42 standard errors of `k / (k - 1)` (false alarm rate 1e-5) and more
    than 4.42 above 1 (expected z = 9.7: the test misses the bias with probability
    below 1e-7)."""
    est = knn_estimate(_unit_weights(knn_result.index), knn_result.distance2, correction="none")
    factor = K / (K - 1)
    assert abs(_z(est, factor, factor**2 * KNN_VARIANCE)) < Z
    assert _z(est, 1.0, factor**2 * KNN_VARIANCE) > Z


@pytest.mark.parametrize(
    "kernel, correction",
    [("uniform", "interior"), ("uniform", "rescale"), ("cone", "interior")]
    + [("epanechnikov", "interior"), ("cone", "none")],
)
def test_knn_estimate_with_marks_unbiased(sphere, knn_result, kernel, correction):
    """Random weights of mean `A / N` (uniform in [0.5, 1.5] times it), every kernel: the
    mean over `M` caps is within 4.42 estimated standard errors of 1 (false alarm rate
    1e-5; the variance estimated from the `M` estimates). The cone kernel vanishes at
    `r_k`, so its classic sum is the interior one."""
    weights = _mark_weights(sphere["marks"], knn_result.index)
    est = knn_estimate(weights, knn_result.distance2, kernel=kernel, correction=correction)
    assert abs(_z(est, 1.0)) < Z


def test_fixed_radius_estimate_unbiased_on_sphere(ball_result):
    """`Σ_{d ≤ r} w / (π r²)` with unit weights: the count is Binomial(N, q), `q = π r²/A`,
    so the estimate has mean exactly 1 and variance `(1 - q) / (N q)`; its mean over `M`
    caps is within 4.42 standard errors of 1 (false alarm rate 1e-5)."""
    radius, result = ball_result
    q = np.pi * radius**2 / AREA
    est = fixed_radius_estimate(_unit_weights(result.index), result.distance2, radius)
    np.testing.assert_allclose(
        np.asarray(est), np.asarray(result.count) / (N * q), rtol=1e-5
    )  # the estimate is the count, scaled
    assert abs(_z(est, 1.0, (1 - q) / (N * q))) < Z


@pytest.mark.parametrize("kernel", KERNELS)
def test_fixed_radius_estimate_with_marks_unbiased(sphere, ball_result, kernel):
    """Random weights, every kernel (each integrates to 1 over the cap, hat-box): the mean
    over `M` caps is within 4.42 estimated standard errors of 1 (false alarm rate 1e-5)."""
    radius, result = ball_result
    weights = _mark_weights(sphere["marks"], result.index)
    est = fixed_radius_estimate(weights, result.distance2, radius, kernel=kernel)
    assert abs(_z(est, 1.0)) < Z


# ----------------------------------------------------------------------------- exact properties


def test_knn_corrections_agree_for_unit_weights():
    """With equal weights `rescale` equals `interior` exactly, and `none` is `k / (k - 1)`
    times it; the k-th neighbour sits on the boundary of the disc."""
    rng = np.random.default_rng(1)
    d2 = jnp.asarray(np.sort(rng.random((50, 6)), axis=1), jnp.float32)
    w = jnp.full((50, 6), 0.25, jnp.float32)
    interior = np.asarray(knn_estimate(w, d2))
    np.testing.assert_allclose(
        np.asarray(knn_estimate(w, d2, correction="rescale")), interior, rtol=1e-6
    )
    none = np.asarray(knn_estimate(w, d2, correction="none"))
    np.testing.assert_allclose(none, interior * 6 / 5, rtol=1e-6)
    np.testing.assert_allclose(interior, 5 * 0.25 / (np.pi * np.asarray(d2)[:, -1]), rtol=1e-6)


def test_missing_neighbours_contribute_nothing():
    """Entries with `distance2 = inf` (index -1) add nothing whatever their weights (NaN
    here); fewer than k neighbours (`r_k = inf`) give 0."""
    d2 = jnp.asarray([[0.1, 0.2, 0.3, np.inf], [0.1, 0.2, np.inf, np.inf]], jnp.float32)
    w = jnp.asarray([[1.0, 1.0, 1.0, np.nan], [1.0, 1.0, np.nan, np.nan]], jnp.float32)
    for kernel in KERNELS:
        assert np.all(np.asarray(knn_estimate(w, d2, kernel=kernel)) == 0)
        fixed = np.asarray(fixed_radius_estimate(w, d2, 0.5, kernel=kernel))
        assert np.all(np.isfinite(fixed)) and np.all(fixed > 0)
    np.testing.assert_allclose(
        np.asarray(fixed_radius_estimate(w, d2, 0.5)), [2 / (np.pi * 0.25), 2 / (np.pi * 0.25)]
    )


def test_estimates_differentiable_in_weights():
    """`∂/∂w_p` of the estimate is the kernel value of neighbour `p` (0 for the k-th one
    in the interior estimate, and past `r` for the fixed radius)."""
    d2 = jnp.asarray([0.01, 0.04, 0.09, 0.16], jnp.float32)
    w = jnp.ones(4, jnp.float32)
    for kernel in KERNELS:
        grad = jax.grad(lambda w: knn_estimate(w, d2, kernel=kernel))(w)  # noqa: B023
        want = np.asarray(disc_kernel(d2, d2[-1], kernel)).copy()
        want[-1] = 0.0
        np.testing.assert_allclose(np.asarray(grad), want, rtol=1e-6)
        grad = jax.grad(lambda w: fixed_radius_estimate(w, d2, 0.25, kernel=kernel))(w)  # noqa: B023
        np.testing.assert_allclose(
            np.asarray(grad), np.asarray(disc_kernel(d2, 0.0625, kernel)), rtol=1e-6
        )


def test_estimate_errors():
    d2 = jnp.ones((3, 4), jnp.float32)
    with pytest.raises(ValueError, match="`kernel` must be one of"):
        knn_estimate(d2, d2, kernel="gaussian")
    with pytest.raises(ValueError, match="`kernel` must be one of"):
        fixed_radius_estimate(d2, d2, 1.0, kernel="box")
    with pytest.raises(ValueError, match="`correction` must be one of"):
        knn_estimate(d2, d2, correction="jensen")
    with pytest.raises(ValueError, match="needs k >= 2"):
        knn_estimate(d2[:, :1], d2[:, :1])
    with pytest.raises(ValueError, match="uniform kernel only"):
        knn_estimate(d2, d2, kernel="cone", correction="rescale")
    assert knn_estimate(d2[:, :1], d2[:, :1], correction="none").shape == (3,)

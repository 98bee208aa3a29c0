"""Tests of mcrender.stats: the chi-square and mean tests must accept right and reject wrong.

The samplers here are built without mcrender.warp (Gaussian directions, order
statistics), so the tests of the tester do not lean on the code it tests elsewhere.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from mcrender import stats
from mcrender.stats import _pooled_statistic

SEED = 7
NUM_SAMPLES = 100_000


def _key(i):
    return jax.random.fold_in(jax.random.key(SEED), i)


# --------------------------------------------------------------------------- samplers


@jax.jit
def _gaussian_sphere(key):
    w = jax.random.normal(key, (NUM_SAMPLES, 3))
    return w / jnp.linalg.norm(w, axis=-1, keepdims=True)


def sample_square(key, n):
    return jax.random.uniform(key, (n, 2))


def sample_max_square(key, n):
    """x = max(u1, u2) has the cdf x^2, so the density 2 x; y is uniform."""
    u = jax.random.uniform(key, (n, 3))
    return jnp.stack([jnp.maximum(u[:, 0], u[:, 1]), u[:, 2]], axis=-1)


def sample_sphere(key, n):
    assert n == NUM_SAMPLES
    return _gaussian_sphere(key)


def sample_hemisphere(key, n):
    w = sample_sphere(key, n)
    return w.at[:, 2].set(jnp.abs(w[:, 2]))


def sample_cosine(key, n):
    """normalize(+z + uniform unit vector) is cosine distributed around +z."""
    w = sample_sphere(key, n)
    return w.at[:, 2].add(1.0) / jnp.linalg.norm(w.at[:, 2].add(1.0), axis=-1, keepdims=True)


def pdf_square(x):
    return jnp.ones(x.shape[:1])


def pdf_linear(x):
    return 2.0 * x[:, 0]


def pdf_cubic(x):
    return 3.0 * x[:, 0] ** 2


def pdf_sphere(w):
    return jnp.full(w.shape[:1], 1.0 / (4 * math.pi))


def pdf_hemisphere(w):
    return jnp.full(w.shape[:1], 1.0 / (2 * math.pi))


def pdf_cosine(w):
    return jnp.maximum(w[:, 2], 0.0) / math.pi


def pdf_tilted_sphere(w):
    return (1.0 + w[:, 2]) / (4 * math.pi)


CORRECT = [
    pytest.param(sample_square, pdf_square, "square", id="uniform-square"),
    pytest.param(sample_max_square, pdf_linear, "square", id="linear-square"),
    pytest.param(sample_sphere, pdf_sphere, "sphere", id="uniform-sphere"),
    pytest.param(sample_hemisphere, pdf_hemisphere, "hemisphere", id="uniform-hemisphere"),
    pytest.param(sample_cosine, pdf_cosine, "hemisphere", id="cosine-hemisphere"),
]
WRONG = [
    pytest.param(sample_square, pdf_linear, "square", id="uniform-vs-linear"),
    pytest.param(sample_max_square, pdf_cubic, "square", id="linear-vs-cubic"),
    pytest.param(sample_sphere, pdf_tilted_sphere, "sphere", id="uniform-vs-tilted"),
    pytest.param(sample_hemisphere, pdf_cosine, "hemisphere", id="uniform-vs-cosine"),
    pytest.param(sample_cosine, pdf_hemisphere, "hemisphere", id="cosine-vs-uniform"),
]

# The chi-square tests here that must pass (CORRECT, pooling, failure cell) form one family
# at the Sidak-corrected level, so the chance that any of them fails for correct code is
# 1 - (1 - alpha_1)^m = SIGNIFICANCE = 1% (exact for independent tests; fixed seeds make
# the outcome deterministic). The tests that must fail use the same level.
NUM_CHI2_TESTS = len(CORRECT) + 2
SIGNIFICANCE = 0.01


def _chi2(sample_fn, pdf_fn, domain, seed, **kwargs):
    kwargs.setdefault("num_samples", NUM_SAMPLES)
    result = stats.chi2_test(
        sample_fn,
        pdf_fn,
        domain,
        key=_key(seed),
        significance=SIGNIFICANCE,
        num_tests=NUM_CHI2_TESTS,
        **kwargs,
    )
    print(f"\nchi2 p-value: {result.p_value:.6g} ({result})")
    return result


# --------------------------------------------------------------------------- chi-square


@pytest.mark.parametrize(("sample_fn", "pdf_fn", "domain"), CORRECT)
def test_chi2_passes_on_correct_samplers(sample_fn, pdf_fn, domain):
    result = _chi2(sample_fn, pdf_fn, domain, seed=1)
    assert result.passed, str(result)
    assert result.observed.shape == result.expected.shape == (10, 20)
    assert result.observed.sum() + result.failure_observed == NUM_SAMPLES
    assert result.expected.sum() + result.failure_expected == pytest.approx(NUM_SAMPLES)
    assert result.integral == pytest.approx(1.0, abs=1e-5)


@pytest.mark.parametrize(("sample_fn", "pdf_fn", "domain"), WRONG)
def test_chi2_fails_on_wrong_samplers(sample_fn, pdf_fn, domain):
    result = _chi2(sample_fn, pdf_fn, domain, seed=2)
    assert not result.passed
    assert result.p_value < result.significance


def test_sidak_significance():
    assert stats.sidak_significance(0.01, 1) == pytest.approx(0.01)
    assert stats.sidak_significance(0.01, 10) == pytest.approx(1 - 0.99 ** (1 / 10), rel=1e-12)
    result = _chi2(sample_square, pdf_square, "square", seed=3, num_samples=1000)
    assert result.significance == pytest.approx(1 - 0.99 ** (1 / NUM_CHI2_TESTS), rel=1e-12)


def test_pooled_statistic_by_hand():
    # Cells expecting 0.5, 1.5 and 3 (< 5) pool into one cell with O = 0 + 1 + 2 = 3 and
    # E = 5; the (0, 0) cell is dropped. Statistic (3 - 5)^2 / 5 + (50 - 48)^2 / 48 + 0,
    # cells: pooled, 48, 47 -> 3.
    observed = np.array([0.0, 50.0, 1.0, 0.0, 47.0, 2.0])
    expected = np.array([0.5, 48.0, 1.5, 0.0, 47.0, 3.0])
    statistic, num_cells, num_pooled = _pooled_statistic(observed, expected, 5.0)
    assert statistic == pytest.approx(4 / 5 + 4 / 48)
    assert (num_cells, num_pooled) == (3, 3)
    # A pooled cell still short of min_expected takes the next-smallest cell: 1 + 2 < 5, so
    # the 6-cell joins: O = 0 + 3 + 4 = 7, E = 1 + 2 + 6 = 9.
    statistic, num_cells, num_pooled = _pooled_statistic(
        np.array([0.0, 3.0, 4.0, 20.0]), np.array([1.0, 2.0, 6.0, 21.0]), 5.0
    )
    assert statistic == pytest.approx(4 / 9 + 1 / 21)
    assert (num_cells, num_pooled) == (2, 3)


def test_chi2_pools_tiny_cells():
    # x = u^(1/31) has the density 31 x^30: the cells near x = 0 expect almost nothing.
    def sample(key, n):
        u = jax.random.uniform(key, (n, 2))
        return u.at[:, 0].set(u[:, 0] ** (1.0 / 31.0))

    result = _chi2(sample, lambda x: 31.0 * x[:, 0] ** 30, "square", seed=4, resolution=(20, 5))
    assert result.passed, str(result)
    assert result.num_pooled > 5
    assert np.any(result.expected < 1e-3)
    cells = np.sum((result.expected > 0) | (result.observed > 0))
    cells += (result.failure_expected > 0) or (result.failure_observed > 0)  # the failure cell
    assert result.dof == cells - result.num_pooled  # pooled count as one; minus one dof


def _sample_with_failures(key, n, fraction=0.2):
    """Uniform points of the square, with each row NaN with probability `fraction`."""
    key_points, key_fail = jax.random.split(key)
    x = jax.random.uniform(key_points, (n, 2))
    failed = jax.random.uniform(key_fail, (n, 1)) < fraction
    return jnp.where(failed, jnp.nan, x)


def test_chi2_failure_cell():
    result = _chi2(_sample_with_failures, lambda x: jnp.full(x.shape[:1], 0.8), "square", seed=5)
    assert result.passed, str(result)
    assert result.failure_expected == pytest.approx(0.2 * NUM_SAMPLES, rel=1e-5)
    # Binomial(N, 0.2) failures: within 5 standard deviations.
    assert abs(result.failure_observed - 0.2 * NUM_SAMPLES) < 5 * math.sqrt(NUM_SAMPLES * 0.16)


def test_chi2_failure_cell_detects_unexpected_failures():
    # The same sampler against a pdf that claims it never fails, and a sampler that never
    # fails against a pdf that says it does 20% of the time: both rejected.
    result = _chi2(_sample_with_failures, pdf_square, "square", seed=6)
    assert not result.passed
    assert result.failure_expected == pytest.approx(0.0, abs=1.0)
    result = _chi2(sample_square, lambda x: jnp.full(x.shape[:1], 0.8), "square", seed=6)
    assert not result.passed


def test_chi2_rejects_samples_outside_the_domain():
    result = _chi2(sample_sphere, pdf_hemisphere, "hemisphere", seed=7)
    assert not result.passed and result.p_value == 0.0
    assert result.num_outside > 0.4 * NUM_SAMPLES
    assert "outside" in result.message

    def not_unit(key, n):
        return 1.01 * sample_sphere(key, n)

    assert _chi2(not_unit, pdf_sphere, "sphere", seed=7).num_outside == NUM_SAMPLES


def test_chi2_rejects_samples_where_the_pdf_is_zero():
    # Uniform on the square against a pdf that is zero on x > 0.5 (and 2 elsewhere).
    result = _chi2(sample_square, lambda x: jnp.where(x[:, 0] < 0.5, 2.0, 0.0), "square", seed=8)
    assert not result.passed and result.p_value == 0.0
    assert result.num_in_zero_cells > 0.4 * NUM_SAMPLES


def test_chi2_false_alarm_rate():
    # 100 independent fixed-seed tests of a correct sampler at significance 0.05: the number
    # of rejections is Binomial(100, 0.05) if the statistic follows its chi-square law
    # (about 20 expected counts per cell here). A wrong dof or pooling rule shifts it
    # out of the 99.9% interval; a false alarm of this check has probability <= 0.1%.
    trials = 100
    rejections = sum(
        not stats.chi2_test(
            sample_square,
            pdf_square,
            "square",
            key=_key(1000 + i),
            num_samples=1000,
            resolution=(5, 10),
            significance=0.05,
        ).passed
        for i in range(trials)
    )
    low, high = scipy.stats.binom.interval(0.999, trials, 0.05)
    print(f"\nchi2 rejections at 5%: {rejections} of {trials} (99.9% interval [{low}, {high}])")
    assert low <= rejections <= high


# --------------------------------------------------------------------------- chi-square errors


def test_chi2_errors():
    key = _key(9)
    with pytest.raises(ValueError, match="domain must be one of"):
        stats.chi2_test(sample_square, pdf_square, "disk", key=key)
    with pytest.raises(ValueError, match=r"must return an array of shape \(1000, 3\)"):
        stats.chi2_test(sample_square, pdf_sphere, "sphere", key=key, num_samples=1000)
    with pytest.raises(ValueError, match="negative or non-finite values"):
        stats.chi2_test(sample_square, lambda x: 1.0 - 2.0 * x[:, 0], "square", key=key)
    with pytest.raises(ValueError, match="negative or non-finite values"):
        stats.chi2_test(sample_square, lambda x: jnp.log(x[:, 0] - 0.5), "square", key=key)
    with pytest.raises(ValueError, match="integrates to 1.5"):
        stats.chi2_test(sample_square, lambda x: jnp.full(x.shape[:1], 1.5), "square", key=key)
    with pytest.raises(ValueError, match="densities of shape"):
        stats.chi2_test(sample_square, lambda x: x, "square", key=key)
    with pytest.raises(ValueError, match="resolution must be a pair"):
        stats.chi2_test(sample_square, pdf_square, "square", key=key, resolution=(0, 3))
    with pytest.raises(ValueError, match="num_tests must be a positive integer"):
        stats.chi2_test(sample_square, pdf_square, "square", key=key, num_tests=0)
    with pytest.raises(ValueError, match="Fewer than two cells"):
        stats.chi2_test(sample_square, pdf_square, "square", key=key, num_samples=8)


# --------------------------------------------------------------------------- quadrature


def test_integrate_closed_forms():
    assert stats.integrate_sphere(pdf_sphere) == pytest.approx(1.0, rel=1e-6)
    assert stats.integrate_sphere(lambda w: w[:, 2] ** 2) == pytest.approx(4 * math.pi / 3)
    assert stats.integrate_hemisphere(lambda w: w[:, 2]) == pytest.approx(math.pi, rel=1e-6)
    # The x^4 lobe is off the quadrature axes: integral of x^4 over the sphere is 4 pi / 5.
    assert stats.integrate_sphere(lambda w: w[:, 0] ** 4) == pytest.approx(4 * math.pi / 5)
    assert stats.integrate_square(lambda x: x[:, 0] * x[:, 1]) == pytest.approx(0.25, rel=1e-6)
    vector = stats.integrate_square(lambda x: jnp.stack([x[:, 0], x[:, 1] ** 2], axis=-1))
    np.testing.assert_allclose(vector, [0.5, 1 / 3], rtol=1e-6)
    with pytest.raises(ValueError, match="quadrature_points must be a positive integer"):
        stats.integrate_square(pdf_square, quadrature_points=0)


# --------------------------------------------------------------------------- mean test


def test_mean_test_known_values():
    # mean 2.5, s^2 = 5/3, stderr = sqrt(5/12), z = 0.5 / stderr.
    result = stats.mean_test(np.array([1.0, 2.0, 3.0, 4.0]), 2.0)
    stderr = math.sqrt(5 / 12)
    assert result.mean == pytest.approx(2.5)
    assert result.stderr == pytest.approx(stderr)
    assert result.z == pytest.approx(0.5 / stderr)
    assert result.p_value == pytest.approx(math.erfc(0.5 / stderr / math.sqrt(2)))


def test_mean_test_zero_variance():
    exact = stats.mean_test(jnp.full(10, 3.0), 3.0)
    assert (exact.z, exact.p_value, exact.stderr) == (0.0, 1.0, 0.0)
    wrong = stats.mean_test(jnp.full(10, 3.0), 2.0)
    assert wrong.z == math.inf and wrong.p_value == 0.0
    assert stats.mean_test(jnp.full(10, 3.0), 4.0).z == -math.inf


def test_mean_test_axis_and_vector_expected():
    samples = np.stack([np.arange(10.0), 2 * np.arange(10.0)], axis=1)  # columns: means 4.5, 9
    result = stats.mean_test(samples, np.array([4.5, 9.0]))
    np.testing.assert_allclose(result.z, 0.0)
    np.testing.assert_allclose(result.mean, [4.5, 9.0])
    transposed = stats.mean_test(samples.T, np.array([4.5, 9.0]), axis=1)
    np.testing.assert_allclose(transposed.stderr, result.stderr)


def test_mean_test_errors():
    with pytest.raises(ValueError, match="at least two samples"):
        stats.mean_test(np.array([1.0]), 1.0)
    with pytest.raises(ValueError, match="non-finite"):
        stats.mean_test(np.array([1.0, np.nan, 2.0]), 1.0)


def test_mean_test_false_alarm_rate():
    # 200 independent sets of 100 uniforms with mean 1/2, tested at alpha = 0.05. The z-test
    # with the samples' own variance rejects with probability close to 0.05 (the t
    # distribution with 99 dof gives about 0.053); the count must lie in the 99.9% binomial
    # interval for 0.05, so a false alarm of this check has probability about 0.1%.
    rng = np.random.default_rng(SEED)
    trials = 200
    samples = rng.uniform(size=(100, trials))
    result = stats.mean_test(samples, 0.5)
    rejections = int(np.sum(result.p_value < 0.05))
    low, high = scipy.stats.binom.interval(0.999, trials, 0.05)
    print(f"\nmean_test rejections at 5%: {rejections} of {trials} ([{low}, {high}])")
    assert low <= rejections <= high
    # And it has power: against 0.35 (5 standard errors off) nearly every set is rejected.
    assert np.mean(stats.mean_test(samples, 0.35).p_value < 0.05) > 0.95

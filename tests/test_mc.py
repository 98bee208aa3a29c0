"""The Monte Carlo kit: unbiasedness, error estimates, stratification, roulette.

z tests use |z| < 4.4 (two-sided p ≈ 1e-5 each); the file has fewer than 10,
so its family-wise false alarm rate is below 1e-4. Variance-ratio checks use
the chi-square distribution of a sample variance (bounds stated beside them).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from mcrender import mc

Z_MAX = 4.4
QUARTER_PI = np.pi / 4


def quarter_circle(x):
    return jnp.sqrt(jnp.clip(1.0 - x * x, 0.0, None))


def _z(values, expected):
    values = np.asarray(values, np.float64)
    return (values.mean() - expected) / (values.std(ddof=1) / np.sqrt(values.size))


def test_uniform_estimator_is_unbiased_and_its_variance_is_right(key):
    est = mc.estimate(mc.uniform_estimator(quarter_circle), key, 1 << 16)
    z = (float(est.mean) - QUARTER_PI) / float(est.stderr)
    assert abs(z) < Z_MAX
    # Var[f(U)] = ∫ f² − I² = 2/3 − π²/16; the sample variance of n samples has
    # relative standard deviation ≈ √(2/n) · √(1 + κ/2) < 0.01 here, so 5 % is > 5σ.
    assert float(est.variance) == pytest.approx(2 / 3 - QUARTER_PI**2, rel=0.05)


def test_estimate_rejects_too_few_samples(key):
    with pytest.raises(ValueError, match="at least 2"):
        mc.estimate(mc.uniform_estimator(quarter_circle), key, 1)


def test_importance_sampling_with_pdf_proportional_to_f_has_zero_variance(key):
    # f(x) = 3x², p(x) = 3x² sampled by x = u^(1/3): f/p ≡ 1 exactly.
    estimator = mc.importance_estimator(
        lambda x: 3 * x**2, lambda u: jnp.cbrt(u), lambda x: 3 * x**2
    )
    y = np.asarray(estimator(key, 4096))
    nonzero = y[y != 0]  # u = 0 gives x = 0, p = 0: a zero-pdf sample contributes 0
    np.testing.assert_allclose(nonzero, 1.0, rtol=1e-5)


def test_importance_estimator_is_unbiased(key):
    # p(x) = 1.5 − x on [0, 1), x = (3 − √(9 − 8u)) / 2.
    estimator = mc.importance_estimator(
        quarter_circle, lambda u: (3 - jnp.sqrt(9 - 8 * u)) / 2, lambda x: 1.5 - x
    )
    assert abs(_z(estimator(key, 1 << 16), QUARTER_PI)) < Z_MAX


def test_stratified_points_fill_one_stratum_each(key):
    u = jax.random.uniform(key, (64,))
    x = np.asarray(mc.stratified_1d(u))
    np.testing.assert_array_equal(np.floor(x * 64), np.arange(64))
    xy = np.asarray(mc.stratified_2d(jax.random.uniform(key, (8 * 4, 2)), 8, 4))
    cells = np.floor(xy * np.array([8, 4])).astype(int)
    assert len({tuple(c) for c in cells}) == 32
    with pytest.raises(ValueError, match="shape"):
        mc.stratified_2d(jnp.zeros((5, 2)), 2, 2)


def test_running_stats_merge_equals_whole(key):
    x = np.asarray(jax.random.normal(key, (1000, 3)), np.float64) * 2 + 1
    whole = mc.RunningStats.of(jnp.asarray(x))
    chunked = mc.RunningStats.init((3,))
    for start in range(0, 1000, 137):
        chunked = chunked.update(jnp.asarray(x[start : start + 137]))
    np.testing.assert_allclose(chunked.mean, x.mean(axis=0), rtol=1e-5)
    np.testing.assert_allclose(chunked.variance, x.var(axis=0, ddof=1), rtol=1e-4)
    np.testing.assert_allclose(chunked.variance, whole.variance, rtol=1e-4)
    assert float(chunked.count) == 1000
    assert np.isnan(float(mc.RunningStats.init().variance))


def test_russian_roulette_is_unbiased_with_the_predicted_variance(key):
    q = 0.3
    base = mc.uniform_estimator(quarter_circle)
    y = np.asarray(mc.with_russian_roulette(base, q)(key, 1 << 16), np.float64)
    assert abs(_z(y, QUARTER_PI)) < Z_MAX
    # Var = E[f²]/q − I²  (= Var[f] + E[f²](1−q)/q).
    predicted = (2 / 3) / q - QUARTER_PI**2
    n = y.size
    # The sample variance's relative error is well under 3 % here (kurtosis of a
    # two-point-like mixture is modest): 10 % is a > 4σ bound.
    assert y.var(ddof=1) == pytest.approx(predicted, rel=0.1)
    assert np.mean(y == 0) == pytest.approx(1 - q, abs=5 * np.sqrt(q * (1 - q) / n))
    with pytest.raises(ValueError, match="survival"):
        mc.with_russian_roulette(base, 0.0)


def test_convergence_variance_scales_as_one_over_n_and_stratification_wins(key):
    counts = [16, 64, 256]
    trials = 512
    crude = mc.convergence(mc.uniform_estimator(quarter_circle), key, counts, trials)
    strat = mc.convergence(mc.stratified_estimator(quarter_circle), key, counts, trials)
    sigma2 = 2 / 3 - QUARTER_PI**2
    # Var[Î_N] = σ²/N. The across-trials variance of 512 trials is σ²/N · χ²_511/511:
    # the 1e-5 quantiles of χ²_511/511 bound the ratio.
    lo, hi = scipy.stats.chi2.ppf([1e-5, 1 - 1e-5], trials - 1) / (trials - 1)
    ratio = crude["variance"] * crude["N"] / sigma2
    assert np.all((lo < ratio) & (ratio < hi)), ratio
    assert np.all(np.abs(crude["mean"] - QUARTER_PI) < Z_MAX * crude["stderr"])
    assert np.all(np.abs(strat["mean"] - QUARTER_PI) < Z_MAX * strat["stderr"])
    # Stratified variance falls faster than 1/N: at N = 256 it is far below σ²/N.
    assert strat["variance"][-1] < 0.05 * sigma2 / counts[-1]
    slope = np.polyfit(np.log(strat["N"]), np.log(strat["variance"]), 1)[0]
    assert slope < -1.5

"""The one key design: uniformity, independence, batch invariance, stream separation.

Every statistical check here is a fixed-seed test at significance 1e-4 (z
tests: |z| < 3.9); with the 12 such checks in this file the family-wise false
alarm rate is below 12 * 1e-4 = 0.12 % for a perfect generator, and since the
seeds are fixed, CI is deterministic.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from mcrender import rng

ALPHA = 1e-4
Z_MAX = scipy.stats.norm.isf(ALPHA / 2)  # two-sided, ≈ 3.89
N = 1 << 18

sample_uniforms = jax.jit(rng.sample_uniforms, static_argnums=(1, 2))


@pytest.fixture(scope="module")
def u():
    return np.asarray(sample_uniforms(jax.random.key(1), N, 4), dtype=np.float64)


def test_range_and_dtype(u):
    v = sample_uniforms(jax.random.key(1), 16, 4)
    assert v.dtype == jnp.float32 and v.shape == (16, 4)
    assert u.min() >= 0.0 and u.max() < 1.0


@pytest.mark.parametrize("dim", [0, 3])
def test_uniform_1d_histogram(u, dim):
    counts = np.histogram(u[:, dim], bins=256, range=(0, 1))[0]
    assert scipy.stats.chisquare(counts).pvalue > ALPHA


def test_uniform_2d_histogram_of_adjacent_dimensions(u):
    counts = np.histogram2d(u[:, 0], u[:, 1], bins=32, range=[[0, 1], [0, 1]])[0]
    assert scipy.stats.chisquare(counts.ravel()).pvalue > ALPHA


def test_uniform_2d_histogram_of_adjacent_indices(u):
    counts = np.histogram2d(u[:-1, 0], u[1:, 0], bins=32, range=[[0, 1], [0, 1]])[0]
    assert scipy.stats.chisquare(counts.ravel()).pvalue > ALPHA


def _correlation_z(a, b):
    """Pearson correlation scaled by sqrt(n): ≈ N(0, 1) for independent samples."""
    return np.corrcoef(a, b)[0, 1] * np.sqrt(a.size)


@pytest.mark.parametrize(
    "pair",
    [
        lambda u: (u[:-1, 0], u[1:, 0]),  # adjacent indices
        lambda u: (u[:, 0], u[:, 1]),  # adjacent dimensions
        lambda u: (u[:, 2], u[:, 3]),
        lambda u: (u[:-1, 3], u[1:, 0]),  # last dimension of one sample, first of the next
    ],
    ids=["index", "dim01", "dim23", "wrap"],
)
def test_no_linear_correlation(u, pair):
    assert abs(_correlation_z(*pair(u))) < Z_MAX


def test_low_bits_are_random(u):
    """The low bit of the 24 kept is a fair coin (a weak hash fails this first)."""
    low_bit = (u[:, 0] * 2**24).astype(np.int64) & 1
    assert abs((low_bit.mean() - 0.5) / np.sqrt(0.25 / low_bit.size)) < Z_MAX


def test_bitwise_batch_invariance():
    key = jax.random.key(7)
    whole = np.asarray(rng.sample_uniforms(key, 1000, 3))
    for chunk in (1, 7, 64, 333):
        parts = [
            np.asarray(rng.sample_uniforms(key, min(chunk, 1000 - start), 3, offset=start))
            for start in range(0, 1000, chunk)
        ]
        np.testing.assert_array_equal(np.concatenate(parts), whole)
    # And under vmap over single indices, and for a permuted batch.
    single = jax.vmap(lambda i: rng.uniform(key, i, 3))(jnp.arange(1000, dtype=jnp.uint32))
    np.testing.assert_array_equal(np.asarray(single), whole)
    perm = np.random.default_rng(0).permutation(1000)
    permuted = rng.uniform(key, jnp.asarray(perm, jnp.uint32), 3)
    np.testing.assert_array_equal(np.asarray(permuted), whole[perm])


def test_multiword_counters_are_invariant_and_distinct():
    key = jax.random.key(3)
    pixel, sample = jnp.meshgrid(jnp.arange(64), jnp.arange(32), indexing="ij")
    grid = np.asarray(rng.uniform(key, (pixel, sample), 2))
    one = np.asarray(rng.uniform(key, (jnp.array(5), jnp.array(9)), 2))
    np.testing.assert_array_equal(grid[5, 9], one)
    # (pixel, sample) and (sample, pixel) are different samples.
    assert not np.array_equal(grid[5, 9], grid[9, 5])
    flat = grid.reshape(-1, 2)
    assert np.unique(flat[:, 0]).size > 0.999 * flat.shape[0]


def test_different_keys_give_independent_streams():
    a = np.asarray(sample_uniforms(jax.random.key(1), N, 4), dtype=np.float64)
    b = np.asarray(sample_uniforms(jax.random.key(2), N, 4), dtype=np.float64)
    assert not np.array_equal(a, b)
    assert abs(_correlation_z(a[:, 0], b[:, 0])) < Z_MAX
    # Even a shifted alignment of the two streams shares no values by construction.
    assert np.intersect1d(a[:4096, 0], b[:4096, 0]).size < 8


def test_purpose_streams_are_independent():
    key = jax.random.key(0)
    light = np.asarray(sample_uniforms(rng.stream(key, "light"), N, 1), dtype=np.float64)
    bsdf = np.asarray(sample_uniforms(rng.stream(key, "bsdf"), N, 1), dtype=np.float64)
    assert abs(_correlation_z(light[:, 0], bsdf[:, 0])) < Z_MAX
    counts = np.histogram2d(light[:, 0], bsdf[:, 0], bins=32, range=[[0, 1], [0, 1]])[0]
    assert scipy.stats.chisquare(counts.ravel()).pvalue > ALPHA
    same = np.asarray(sample_uniforms(rng.stream(key, "light"), 8, 1))
    np.testing.assert_array_equal(same, light[:8].astype(np.float32))


def test_raw_and_typed_keys_agree():
    raw = rng.sample_uniforms(jax.random.PRNGKey(5), 8, 2)
    typed = rng.sample_uniforms(jax.random.key(5), 8, 2)
    np.testing.assert_array_equal(np.asarray(raw), np.asarray(typed))


def test_bad_arguments_raise_clear_errors():
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="num_dims"):
        rng.uniform(key, jnp.arange(3), 0)
    with pytest.raises(TypeError, match="index"):
        rng.uniform(key, jnp.linspace(0, 1, 3), 2)
    with pytest.raises(TypeError, match="purpose"):
        rng.stream(key, "")
    with pytest.raises(TypeError, match="key"):
        rng.uniform(jnp.zeros(2, jnp.float32), jnp.arange(3), 2)

"""The one key design: counter-based uniforms derived from an explicit `jax.random` key.

Every random number in mcrender is a pure function of

    (key, counter words, dimension)  ->  u in [0, 1)

where the counter words name *which* sample it is (a sample index, or a
(pixel, sample) pair, or (pixel, sample, bounce)) and the dimension names
*which coordinate* of that sample. Because nothing depends on the order or the
grouping in which samples are generated:

- the same key gives bitwise-identical numbers whatever the batch size,
  chunking or number of devices;
- two keys give independent streams;
- `stream(key, purpose)` derives a substream per purpose ("light", "bsdf",
  "roulette", ...), so decisions of different kinds never share numbers.

The key is turned into 32-bit seed words once (a `jax.random.fold_in` per
purpose, i.e. one threefry call per render, not per sample); the per-sample
work is an integer hash. We use Chris Wellons' `lowbias32` mixer, a bijection
of 32-bit words with very low avalanche bias, chained over the counter words
(each step `h <- mix(h ^ c) + s`, keyed by seed words `s`). One mix per counter
word and one per output dimension makes it far cheaper than threefry (20
rounds of a 2x32 Feistel network per pair of words); benchmarks/rng.py measures
the ratio and tests/test_rng.py tests the quality.

Uniforms have 24 random bits, `u = (h >> 8) * 2^-24`, so that every value is
exactly representable in float32 and `u < 1` always.
"""

import zlib

import jax
import jax.numpy as jnp
import numpy as np

from mcrender._typing import Array, Float, PRNGKey, UInt32

__all__ = ["stream", "uniform", "sample_uniforms", "hash_uint32", "seed_words"]

_KEY_SALT = np.uint32(0x9E3779B9)  # 2^32 / golden ratio: decorrelates the seed words.
_DIM_SALT = np.uint32(0x85EBCA6B)


def _mix32(x: UInt32[Array, "..."]) -> UInt32[Array, "..."]:
    """Wellons' lowbias32 integer hash: a bijection of uint32 with near-ideal avalanche."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def hash_uint32(x: UInt32[Array, "..."]) -> UInt32[Array, "..."]:
    """The integer mixer behind every uniform (public for tests and experiments)."""
    return _mix32(jnp.asarray(x, jnp.uint32))


def seed_words(key: PRNGKey) -> tuple[UInt32[Array, ""], UInt32[Array, ""], UInt32[Array, ""]]:
    """Three 32-bit seed words hashed from all the words of a `jax.random` key.

    Accepts new-style typed keys (`jax.random.key`) and legacy raw `uint32` keys
    (`jax.random.PRNGKey`), of any PRNG implementation.
    """
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        words = jax.random.key_data(key)
    else:
        words = key
    if words.dtype != jnp.uint32:
        raise TypeError(f"`key` must be a jax.random key, got an array of dtype {key.dtype}.")
    words = words.reshape(-1)
    h = jnp.uint32(0)
    for i in range(words.shape[0]):
        h = _mix32(h ^ words[i]) + _KEY_SALT
    s0 = _mix32(h)
    s1 = _mix32(s0 ^ _KEY_SALT) | jnp.uint32(1)
    s2 = _mix32(s1 ^ _DIM_SALT)
    return s0, s1, s2


def stream(key: PRNGKey, purpose: str) -> PRNGKey:
    """An independent substream of `key` for one purpose ("camera", "light", "bsdf", ...).

    `jax.random.fold_in(key, crc32(purpose))`: one threefry evaluation, done
    once per render rather than once per sample.
    """
    if not isinstance(purpose, str) or not purpose:
        raise TypeError(f"`purpose` must be a non-empty string naming the stream, got {purpose!r}.")
    return jax.random.fold_in(key, zlib.crc32(purpose.encode()))


def _counter_words(index) -> tuple[UInt32[Array, "..."], ...]:
    words = index if isinstance(index, tuple) else (index,)
    if not words:
        raise ValueError("`index` must be an array or a non-empty tuple of arrays.")
    words = tuple(jnp.asarray(w) for w in words)
    for w in words:
        if not (jnp.issubdtype(w.dtype, jnp.integer) or w.dtype == jnp.bool_):
            raise TypeError(f"`index` words must be integer arrays, got dtype {w.dtype}.")
    shape = jnp.broadcast_shapes(*(w.shape for w in words))
    return tuple(jnp.broadcast_to(w.astype(jnp.uint32), shape) for w in words)


def uniform(key: PRNGKey, index, num_dims: int) -> Float[Array, "*index num_dims"]:
    """Uniforms `u[..., d] = U(key, index, d)` in [0, 1), float32, for `d < num_dims`.

    The value depends only on the key, the counter words and the dimension:
    computing it for a batch, for chunks of the batch, or on another device
    gives the same bits.

    **Arguments:**

    - `key`: a `jax.random` key (typed or raw).
    - `index`: an integer array of any shape, or a tuple of integer arrays of
      broadcastable shapes (e.g. `(pixel, sample)`), converted to uint32.
    - `num_dims`: how many independent uniforms per index (a Python int).

    **Returns:**

    A float32 array of shape `index.shape + (num_dims,)`.
    """
    if not isinstance(num_dims, int) or num_dims < 1:
        raise ValueError(f"`num_dims` must be a positive Python int, got {num_dims!r}.")
    s0, s1, s2 = seed_words(key)
    h = s0
    for word in _counter_words(index):
        h = _mix32(h ^ word) + s1
    dim_salt = _mix32(jnp.arange(num_dims, dtype=jnp.uint32) ^ s2)
    bits = _mix32(h[..., None] ^ dim_salt.reshape((1,) * h.ndim + (num_dims,)))
    # Through int32: the 24 kept bits fit, and int32 -> float32 vectorizes on CPU where
    # uint32 -> float32 does not.
    return (bits >> 8).astype(jnp.int32).astype(jnp.float32) * jnp.float32(2.0**-24)


def sample_uniforms(
    key: PRNGKey, num_samples: int, num_dims: int, *, offset=0
) -> Float[Array, "num_samples num_dims"]:
    """`num_samples` points of `[0, 1)^num_dims`: samples `offset, ..., offset + n - 1`.

    Chunked generation is exact: `sample_uniforms(key, n, d, offset=k)` equals rows
    `k .. k+n-1` of any larger call with the same key.
    """
    index = jnp.asarray(offset, jnp.uint32) + jnp.arange(num_samples, dtype=jnp.uint32)
    return uniform(key, index, num_dims)

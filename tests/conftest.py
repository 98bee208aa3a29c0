"""Test configuration shared by the whole suite.

- Implicit rank promotion raises (`(3,) * (n, 3)` is an error), so shape bugs
  surface in tests instead of broadcasting silently.
- x64 is *not* enabled globally: the library runs in float32 as users get it,
  and float64 references are computed in numpy/scipy. (STYLE suggests enabling
  x64 for references; doing it globally would test float64 code paths that no
  user runs, and hide float32 precision bugs such as self-intersection.)
- Every statistical test takes its seed from the `key` fixture or a fixed
  literal, so CI is deterministic; the seed is printed on failure.
"""

import jax
import pytest

jax.config.update("jax_numpy_rank_promotion", "raise")

SEED = 0


@pytest.fixture
def key():
    """A fixed `jax.random` key; its seed is printed so a failure reproduces."""
    print(f"jax.random.key({SEED})")
    return jax.random.key(SEED)

"""Test configuration shared by the whole suite.

- Implicit rank promotion raises (`(3,) * (n, 3)` is an error), so shape bugs
  surface in tests instead of broadcasting silently.
- x64 is *not* enabled globally: the library runs in float32 as users get it,
  and float64 references are computed in numpy/scipy. (STYLE suggests enabling
  x64 for references; doing it globally would test float64 code paths that no
  user runs, and hide float32 precision bugs such as self-intersection.)
- Every statistical test takes its seed from the `key` fixture or a fixed
  literal, so CI is deterministic; the seed is printed on failure.
- The test processes (both pytest-xdist workers, the notebooks' kernels, the
  subprocess tests) share one persistent compilation cache for the run
  (`mcrender.cache`), so a program that two of them build compiles once.
"""

import os
import pathlib
import tempfile

_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID") or f"pid{os.getpid()}"
os.environ.setdefault(
    "MCRENDER_COMPILATION_CACHE",
    str(pathlib.Path(tempfile.gettempdir()) / f"mcrender-tests-{_RUN}" / "jax"),
)

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")

SEED = 0


@pytest.fixture
def key():
    """A fixed `jax.random` key; its seed is printed so a failure reproduces."""
    print(f"jax.random.key({SEED})")
    return jax.random.key(SEED)

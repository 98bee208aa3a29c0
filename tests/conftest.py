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
- The files that take longest run first (`HEAVIEST_FIRST`, measured), so that the two
  workers of `-n 2 --dist loadfile --no-loadscope-reorder` end together. xdist's default
  order, by the number of tests per file, put the experiments and notebooks (few tests,
  minutes each) last, and one worker ran them alone for minutes at the end.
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

HEAVIEST_FIRST = (
    "test_experiments.py",
    "test_path.py",
    "test_bdpt.py",
    "test_gradients.py",
    "test_light.py",
    "test_geometry.py",
    "test_notebooks.py",
    "test_photon_mapping.py",
    "test_bsdf.py",
    "test_inverse.py",
    "test_direct.py",
    "test_radiosity.py",
    "test_ao.py",
    "test_render.py",
    "test_scene.py",
    "test_readme.py",
)
"""Test files by their measured time on 2 cores, longest first; the others follow."""


def pytest_collection_modifyitems(config, items):
    """Run the longest files first (a stable sort: each file's own order is kept)."""
    rank = {name: i for i, name in enumerate(HEAVIEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture
def key():
    """A fixed `jax.random` key; its seed is printed so a failure reproduces."""
    print(f"jax.random.key({SEED})")
    return jax.random.key(SEED)


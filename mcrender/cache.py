"""JAX's persistent compilation cache: compile a program once, reuse it in later processes.

A differentiated path-tracer render compiles for several seconds (7-8 s for the Cornell
box at depth 8 on this 2-core machine; `benchmarks/RESULTS.md`), and every new process
compiles it again: a notebook restarted, an experiment rerun, each test process. With
the cache on, XLA's executables are written to a directory and read back by any later
process that builds the same program (the same HLO, shapes, JAX/XLA version and
flags), which then spends only the tracing and lowering (about a second) instead of the
whole compile.

Turn it on with `mcrender.use_compilation_cache()` before the first compile, or by
setting the environment variable `MCRENDER_COMPILATION_CACHE` to a directory before
importing mcrender (`1` for the default directory). The cache only grows: delete the
directory to clear it.
"""

import os
import pathlib

import jax

__all__ = ["ENVIRONMENT_VARIABLE", "default_directory", "use_compilation_cache"]

ENVIRONMENT_VARIABLE = "MCRENDER_COMPILATION_CACHE"
"""Set to a directory (or `1`: `default_directory()`) to turn the cache on at import."""


def default_directory() -> pathlib.Path:
    """`$XDG_CACHE_HOME/mcrender/jax` (default `~/.cache/mcrender/jax`)."""
    root = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return pathlib.Path(root) / "mcrender" / "jax"


def use_compilation_cache(directory: str | os.PathLike | None = None) -> pathlib.Path:
    """Turn on JAX's persistent compilation cache in `directory` (created if needed).

    Every program is cached, however quickly it compiled (JAX's default skips programs
    that compile in under a second: the small eager operations around a fit add up to
    seconds on a loaded machine). Call it before the programs to cache are compiled;
    it affects the whole process (it sets `jax_compilation_cache_dir`).

    **Arguments:**

    - `directory`: where to keep the cache (default `default_directory()`).

    **Returns:**

    The directory, as a `pathlib.Path`.
    """
    path = default_directory() if directory is None else pathlib.Path(directory)
    path = path.expanduser()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def _from_environment() -> None:
    """Turn the cache on if `MCRENDER_COMPILATION_CACHE` is set (at import)."""
    value = os.environ.get(ENVIRONMENT_VARIABLE, "").strip()
    if value and value != "0":
        use_compilation_cache(None if value == "1" else value)

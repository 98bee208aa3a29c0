"""Tests of mcrender.cache: the persistent compilation cache, turned on from the environment."""

import os
import subprocess
import sys


def test_compilation_cache_from_the_environment(tmp_path):
    """`MCRENDER_COMPILATION_CACHE=dir` at import writes compiled programs to `dir`."""
    code = (
        "import jax, jax.numpy as jnp, mcrender; "
        "print(jax.config.jax_compilation_cache_dir); "
        "jax.jit(lambda x: jnp.sin(x) * 2)(jnp.ones(3)).block_until_ready()"
    )
    env = dict(os.environ, MCRENDER_COMPILATION_CACHE=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == str(tmp_path / "cache")
    assert any((tmp_path / "cache").iterdir())

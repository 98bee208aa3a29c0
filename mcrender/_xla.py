"""Working with XLA's CPU code generator: values computed once, constants, vector width.

XLA's CPU backend fuses cheap elementwise producers into *every* consumer: a value
used by several fusions is recomputed by each of them, and a value read through a
transpose or a per-coordinate slice is re-read with a stride by each. In the BVH
traversal the slab test ran six times per step, and in the path tracer a spawned
ray's origin offset (`nextafter` and all) three times, once per coordinate.
`materialize` is the identity, computed once into buffers that later fusions read.
(`jax.lax.optimization_barrier` does not do this: XLA CPU drops it before fusion. A
conditional whose branches are identical is folded, hence the zeros in the branch
never taken.)

A reduction (`jnp.sum`) is vectorized differently for different batch shapes, which
changes its last bit: a per-sample sum inside a batched kernel then depends on the
chunk size or the device count. `ordered_sum` adds in a fixed order instead.

A function traced under `jit` that closes over concrete arrays (a user's
`lambda albedo: render(with_albedo(scene, albedo), ...)` closes over the scene's
mesh) compiles them as constants, and XLA's CPU passes then fuse and duplicate the
work around them differently: a differentiated render of a 36-triangle Cornell box
ran 1.4-1.9x slower and compiled 2-4 s longer than with the same arrays as run-time
values (`benchmarks/RESULTS.md`, round 8).
`opaque_constants` hides them behind an optimization barrier: with it the optimized
program is the size of the arrays-as-arguments one (16,822 against 16,939 and, as
constants, 20,585 HLO lines), and as fast. (`materialize` does not do it: XLA removed
its conditional, the program was the constants' one.)

XLA's CPU code generator prefers SIMD vectors of 256 bits, half of what an AVX-512 core
holds. With the environment variable `MCRENDER_CPU_VECTOR_WIDTH=512` (or 128, 256; read
at import) mcrender's top-level programs (a render's chunk, a fit's linearization, the
photon and SPPM passes: `filter_jit`, `jit`, through `jax.jit`'s `compiler_options`)
ask for that width instead. On an AMD EPYC with AVX-512, 512 ran the path tracer, the
light tracer, BDPT and the fit's Jacobian program 1.04-1.13x as fast and compiled them
0.93-1.12x as long, 1.04x at the median (`benchmarks/vector_width.py`;
`benchmarks/RESULTS.md`, round 10): worth it for long renders and fits, and with a warm
compilation cache, but not for the short programs of tests and notebooks, whose time
is mostly compiling, so it is not the default. On a CPU without AVX-512 the
code is the same either way (checked with `--xla_cpu_max_isa=AVX2`). A render's last
bits depend on the width (reductions vectorize differently); chunk and device
invariance hold at any one width. JAX accepts `compiler_options` only on a jit that is
not traced inside another, so functions a user may call under a trace
(`geometry.intersect`, the kd-tree queries) keep plain jits and take the options of
the program they are traced into.

Not XLA's but JAX's: under `vmap`, a loop whose carry starts the same for every sample
and is made per-sample by its body is batched twice (the loop's batching rule iterates
to a fixed point), a second trace of the whole body. `varying` makes such a carry
per-sample from the start.
"""

import os

import equinox as eqx
import jax
import jax.numpy as jnp

__all__ = [
    "COMPILER_OPTIONS",
    "CPU_VECTOR_WIDTH",
    "filter_jit",
    "jit",
    "materialize",
    "opaque_constants",
    "ordered_sum",
    "varying",
]


def _vector_width(value: str | None) -> int | None:
    """`MCRENDER_CPU_VECTOR_WIDTH` in bits (`None`: unset or empty, XLA's default), checked."""
    if not value:
        return None
    if value not in ("128", "256", "512"):
        raise ValueError(f"MCRENDER_CPU_VECTOR_WIDTH must be 128, 256 or 512, got {value!r}.")
    return int(value)


CPU_VECTOR_WIDTH = _vector_width(os.environ.get("MCRENDER_CPU_VECTOR_WIDTH"))
"""SIMD width in bits that XLA's CPU code generator is asked to prefer (`None`: XLA's)."""

COMPILER_OPTIONS = (
    None if CPU_VECTOR_WIDTH is None else {"xla_cpu_prefer_vector_width": CPU_VECTOR_WIDTH}
)
"""XLA options of mcrender's top-level programs (the module docstring says why)."""


def filter_jit(fun, **kwargs):
    """`equinox.filter_jit(fun, **kwargs)` compiled with `COMPILER_OPTIONS`."""
    return eqx.filter_jit(fun, compiler_options=COMPILER_OPTIONS, **kwargs)


def jit(fun, **kwargs):
    """`jax.jit(fun, **kwargs)` compiled with `COMPILER_OPTIONS`."""
    return jax.jit(fun, compiler_options=COMPILER_OPTIONS, **kwargs)


def materialize(tree, anchor):
    """`tree`, unchanged, as one materialized result (see the module docstring).

    **Arguments:**

    - `tree`: a pytree of arrays.
    - `anchor`: an integer array whose first element is `>= 0` at run time (a stack
      size, a face index), so that the predicate `anchor[0] >= 0` is always true but
      cannot be folded by the compiler. Under `vmap` it should be unbatched (a batched
      predicate turns the conditional into a select: still correct, not materialized).
    """
    token = jnp.ravel(anchor)[0] >= 0
    return jax.lax.cond(token, lambda x: x, lambda x: jax.tree.map(jnp.zeros_like, x), tree)


def opaque_constants(tree):
    """`tree` with its concrete arrays (not tracers) passed through an optimization barrier.

    Under a trace the result holds the same values, as run-time values rather than
    compile-time constants (the module docstring says why that matters). Tracers are
    left alone, so differentiation does not see the barrier.
    """

    def constant(x) -> bool:
        return eqx.is_array(x) and not isinstance(x, jax.core.Tracer)

    constants, rest = eqx.partition(tree, constant)
    if not jax.tree.leaves(constants):
        return tree
    return eqx.combine(jax.lax.optimization_barrier(constants), rest)


def ordered_sum(x, axis: int = -1):
    """`Σ x` along `axis` in a fixed order, bitwise the same for any batch shape.

    A pairwise tree of elementwise additions (the axis zero-padded to a power of two,
    then halved `log2 n` times): no reduction for XLA to vectorize by the batch shape.
    """
    x = jnp.moveaxis(jnp.asarray(x), axis, -1)
    n = x.shape[-1]
    if n == 0:
        return jnp.zeros(x.shape[:-1], x.dtype)
    width = 1 << (n - 1).bit_length()
    x = jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(0, width - n)])
    while x.shape[-1] > 1:
        half = x.shape[-1] // 2
        x = x[..., :half] + x[..., half:]
    return x[..., 0]


def varying(tree, like):
    """`tree`, unchanged, but batched under `vmap` wherever `like` is.

    For the initial carry of a loop under `vmap` (see the module docstring): BDPT's
    subpath walks and strategy loops trace in 15-25 % less time with it (the Cornell
    box, depth 8), while the program grows by about 1 % (`select(p, x, x)` with a
    per-sample `p`, which XLA folds to `x` only where both are one value), so it pays
    only where the loop bodies are large.
    """
    flag = jnp.ravel(like)[0] == 0
    return jax.tree.map(lambda x: jnp.where(flag, x, x), tree)

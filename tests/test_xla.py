"""`mcrender._xla`: `materialize` is the identity (traced or not, batched or not,
differentiable); `ordered_sum` is the sum, bitwise the same for any batch shape;
`opaque_constants` hides a traced function's constants and leaves its tracers alone;
`filter_jit` and `jit` compile with `COMPILER_OPTIONS`, whose option XLA knows."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcrender._xla import (
    _vector_width,
    filter_jit,
    jit,
    materialize,
    opaque_constants,
    ordered_sum,
)


def test_materialize_is_the_identity_under_jit_vmap_and_grad():
    x = jnp.linspace(-1.0, 2.0, 7)
    tree = (x, {"ids": jnp.arange(7), "flag": x > 0})
    anchor = jnp.zeros(3, jnp.int32)
    out = jax.jit(materialize)(tree, anchor)
    for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(tree), strict=True):
        np.testing.assert_array_equal(a, b)
    # A batched anchor turns the conditional into a select: still the identity.
    batched = jax.vmap(lambda xi, ai: materialize(xi * 2.0, ai))(x, jnp.arange(7))
    np.testing.assert_array_equal(batched, x * 2.0)
    grad = jax.grad(lambda y: jnp.sum(materialize(y**2, anchor)))(x)
    np.testing.assert_allclose(grad, 2.0 * x)


def test_ordered_sum_is_the_sum_and_does_not_depend_on_the_batch_shape():
    x = jax.random.uniform(jax.random.key(3), (24, 37), jnp.float32)
    total = jax.jit(ordered_sum)(x)
    np.testing.assert_allclose(total, np.asarray(x, np.float64).sum(axis=-1), rtol=1e-6)
    # Each row's sum is the same bits in a batch of 24, of 5, or alone.
    np.testing.assert_array_equal(jax.jit(ordered_sum)(x[:5]), total[:5])
    np.testing.assert_array_equal(jax.vmap(jax.jit(ordered_sum))(x[:, None])[:, 0], total)
    np.testing.assert_array_equal(ordered_sum(x.T, axis=0), total)
    assert ordered_sum(jnp.zeros((4, 0))).shape == (4,)


def test_opaque_constants_hides_constants_not_tracers():
    table = np.linspace(0.0, 1.0, 5, dtype=np.float32)  # a closed-over constant

    def f(x):
        consts, traced = opaque_constants((table, x))
        assert traced is x  # a tracer passes through untouched: differentiation is as before
        return jnp.sum(consts * traced)

    x = jnp.arange(5.0)
    jaxpr = str(jax.make_jaxpr(f)(x))
    assert "optimization_barrier" in jaxpr
    np.testing.assert_allclose(jax.jit(f)(x), table @ np.arange(5.0))
    np.testing.assert_allclose(jax.grad(f)(x), table)
    # Nothing to hide: no barrier in the program.
    assert "optimization_barrier" not in str(jax.make_jaxpr(lambda y: opaque_constants(y))(x))


def test_the_vector_width_option_is_one_xla_knows_and_bad_widths_are_refused():
    # XLA refuses an option it does not know ("No such compile option"), so these calls
    # compiling at all checks the option's name against this jaxlib.
    x = jnp.arange(5.0)
    wide = {"xla_cpu_prefer_vector_width": 512}
    np.testing.assert_array_equal(jax.jit(lambda v: v * v, compiler_options=wide)(x), x * x)
    np.testing.assert_array_equal(filter_jit(lambda v, n: v * n)(x, 2), x * 2)  # n static
    np.testing.assert_array_equal(jit(lambda v: v + 1.0)(x), x + 1.0)
    np.testing.assert_array_equal(jit(lambda v, n: v * n, static_argnums=1)(x, 3), x * 3)
    assert _vector_width(None) is None and _vector_width("") is None  # XLA's own default
    assert _vector_width("512") == 512
    with pytest.raises(ValueError, match="MCRENDER_CPU_VECTOR_WIDTH must be 128, 256 or 512"):
        _vector_width("300")

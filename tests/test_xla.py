"""`mcrender._xla.materialize`: the identity, traced or not, batched or not, differentiable."""

import jax
import jax.numpy as jnp
import numpy as np

from mcrender._xla import materialize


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

"""Working with XLA's CPU code generator: forcing a value to be computed once.

XLA's CPU backend fuses cheap elementwise producers into *every* consumer: a value
used by several fusions is recomputed by each of them, and a value read through a
transpose or a per-coordinate slice is re-read with a stride by each. In the BVH
traversal the slab test ran six times per step, and in the path tracer a spawned
ray's origin offset (`nextafter` and all) three times, once per coordinate.
`materialize` is the identity, computed once into buffers that later fusions read.
(`jax.lax.optimization_barrier` is dropped by XLA CPU, and a conditional whose
branches are identical is folded, hence the zeros in the branch never taken.)
"""

import jax
import jax.numpy as jnp

__all__ = ["materialize"]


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

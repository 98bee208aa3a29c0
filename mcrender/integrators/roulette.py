r"""Russian roulette: ending random walks early without bias.

A walk that has reached the roulette depth continues with probability `q` and its
throughput is divided by `q`:

    β' = 1{u < q} β / q,     E[β'] = q (β / q) + (1 - q) 0 = β,

so every estimate built on `β'` keeps its expectation, for any `q ∈ (0, 1]` fixed
before `u` is drawn (a `q` moving with differentiated parameters would add the biased
term `-β ∂q / q` to the gradient: callers pass a detached `q`). Camera paths, light
paths and photon paths all end this way.
"""

import jax
import jax.numpy as jnp

from mcrender._typing import RGB, Array, Bool, Scalar
from mcrender._xla import materialize
from mcrender.frame import safe_divide

__all__ = ["MAX_SURVIVAL", "max_component", "russian_roulette"]

MAX_SURVIVAL = 0.95
"""The largest survival probability (Mitsuba's cap): walks always may end."""


def max_component(c: RGB) -> Scalar:
    """`max(c_r, c_g, c_b)`, written out (no reduction over the xyz axis)."""
    return jnp.maximum(jnp.maximum(c[0], c[1]), c[2])


def russian_roulette(
    extend: Bool[Array, ""],
    beta: RGB,
    q: Scalar,
    u: Scalar,
    decide: Bool[Array, ""],
    anchor: Array,
) -> tuple[Bool[Array, ""], RGB]:
    """`(extend', β')` after roulette: where `decide`, survive iff `u < q` and divide by `q`.

    **Arguments:**

    - `extend`: whether the walk would continue without roulette.
    - `beta`: its throughput `β`.
    - `q`: the survival probability (detached; clipped to `MAX_SURVIVAL` by the caller).
    - `u`: a uniform for the decision.
    - `decide`: whether roulette applies at this vertex (the walk is deep enough).
    - `anchor`: the scene's faces (`mcrender._xla.materialize`).

    **Returns:**

    The decision and the new throughput, materialized: every field of the walk's next
    state selects on them, and XLA's CPU backend would otherwise redo `q` and the test
    in each.
    """
    q = jax.lax.stop_gradient(q)
    roulette = decide & extend
    extend = extend & ((u < q) | ~roulette)
    beta = jnp.where(roulette, safe_divide(beta, q), beta)
    return materialize((extend, beta), anchor)

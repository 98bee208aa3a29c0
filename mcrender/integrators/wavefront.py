r"""Scheduling random walks: a bounded loop per sample, or a wavefront that regenerates.

Path tracing, light tracing, BDPT's subpaths and photon tracing all follow a random
walk of at most `num_steps` steps per sample: a state (ray, throughput, ...) that one
step (trace a segment, process the vertex it ends at) turns into the next, until it
ends. A `Walk` gives the per-sample pieces; this module runs them two ways, with the
same step function, so every sample's result is the same function of its random
numbers either way:

- `run_bounded(walk, j)`: one sample, `lax.scan` over `num_steps` steps (every step
  runs, ended walks masked). Reverse-mode differentiable; what differentiated renders
  vmap.
- `run_wavefront(walk, num_samples, lanes)`: `lanes` walks in flight in a `while`
  loop; every iteration takes one step of every lane, and a lane whose walk has ended
  writes its value and starts the next sample (*path regeneration*), at most `lanes /
  4` per iteration. No iteration is spent on ended walks (on the Cornell box at depth
  8 a camera path ends after 3.9 segments on average; the bounded loop runs 8 for
  every path). Forward only.

A step may *emit* a record (a splat, a photon) that belongs to the sample: step `i` of
sample `j` writes it to slot `(j, i)` of the emit buffer, so the buffer too is the same
whatever the schedule. What XLA needs to run this fast (the fresh states materialized
once, idle lanes that trace rays the traversal rejects at the root) is done here, not
by the walks.
"""

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.extend
import jax.numpy as jnp

from mcrender._typing import RGB, Array, Bool, Float, Int
from mcrender._xla import materialize

__all__ = ["Walk", "run_bounded", "run_wavefront"]

_REFILL_DIVISOR = 4
"""A wavefront iteration starts at most `lanes / _REFILL_DIVISOR` new walks."""


class Walk(NamedTuple):
    """The per-sample pieces of a random walk (each written for one sample; vmappable).

    - `start(j)`: the state of sample `j` before its first step.
    - `step(j, i, state)`: `(state, emit)` after step `i` (`emit` a pytree of arrays, or
      `None`); a step of an ended walk must leave it ended.
    - `value(state)`: the sample's camera-sample value (RGB) once it has ended.
    - `active(state)`: whether the walk goes on.
    - `idle`: an ended state whose steps are cheap (its rays are switched off,
      `Scene.masked_ray`), for lanes with no sample left.
    - `num_steps`: the largest number of steps.
    - `anchor`: an integer array `≥ 0` at run time (the scene's faces), for `materialize`.
    """

    start: Callable[[Int[Array, ""]], Any]
    step: Callable[[Int[Array, ""], Int[Array, ""], Any], tuple[Any, Any]]
    value: Callable[[Any], RGB]
    active: Callable[[Any], Bool[Array, ""]]
    idle: Any
    num_steps: int
    anchor: Array


def run_bounded(walk: Walk, j: Int[Array, ""]) -> tuple[RGB, Any]:
    """Sample `j`'s value and its emits (stacked, `(num_steps, ...)`) by a bounded scan."""

    def step(state, i):
        return walk.step(j, i, state)

    state, emits = jax.lax.scan(step, walk.start(j), jnp.arange(walk.num_steps, dtype=jnp.int32))
    return walk.value(state), emits


def run_wavefront(walk: Walk, num_samples: int, lanes: int) -> tuple[Float[Array, "n 3"], Any]:
    """The values `(num_samples, 3)` and emits `(num_samples, num_steps, ...)` of every sample.

    The module docstring's wavefront: `min(lanes, num_samples)` lanes in a `while` loop,
    ended lanes refilled with the next samples in order. Emit slots of steps a sample
    never took stay zero.
    """
    lanes = min(lanes, num_samples)
    refills = max(1, lanes // _REFILL_DIVISOR)
    last = num_samples - 1

    def fresh(j):
        """Lane state for sample `j`, or the idle state for `j >= num_samples`."""
        state = walk.start(jnp.minimum(j, last))
        return jax.tree.map(lambda s, i: jnp.where(j < num_samples, s, i), state, walk.idle)

    def step(j, i, state):
        return walk.step(jnp.minimum(j, last), i, state)

    j = jnp.arange(lanes, dtype=jnp.int32)
    i = jnp.zeros(lanes, jnp.int32)
    state = jax.vmap(fresh)(j)
    # The lanes' step, traced once: its output shapes lay out the emit buffer.
    lane_step, (_, emit_shape) = _traced_once(jax.vmap(step), j, i, state)
    emits = jax.tree.map(
        lambda s: jnp.zeros((num_samples, walk.num_steps, *s.shape[1:]), s.dtype), emit_shape
    )
    values = jnp.zeros((num_samples, 3), jnp.float32)

    def iteration(carry):
        j, i, state, next_j, values, emits = carry
        state, emit = lane_step(j, i, state)
        live = j < num_samples
        row = jnp.where(live, j, num_samples)
        emits = jax.tree.map(lambda buffer, e: buffer.at[row, i].set(e, mode="drop"), emits, emit)
        done = ~jax.vmap(walk.active)(state)
        slot = jnp.where(done & live, j, num_samples)
        values = values.at[slot].set(jax.vmap(walk.value)(state), mode="drop")
        # The r-th ended lane starts sample next_j + r, for r < refills; the others wait
        # idle for the next iteration.
        rank = jnp.cumsum(done, dtype=jnp.int32) - 1
        refill = done & (rank < refills)
        new_j = jnp.minimum(next_j + jnp.arange(refills, dtype=jnp.int32), num_samples)
        start = materialize(jax.vmap(fresh)(new_j), walk.anchor)
        take = jnp.minimum(rank, refills - 1)
        state = jax.tree.map(
            lambda s, idle, old: _select(refill, s[take], _select(done, idle[None], old)),
            start,
            walk.idle,
            state,
        )
        j = jnp.where(refill, new_j[take], jnp.where(done, num_samples, j))
        i = jnp.where(done, 0, i + 1)
        next_j = next_j + jnp.minimum(jnp.sum(done, dtype=jnp.int32), refills)
        return j, i, state, next_j, values, emits

    carry = (j, i, state, jnp.int32(lanes), values, emits)
    carry = jax.lax.while_loop(lambda c: jnp.any(c[0] < num_samples), iteration, carry)
    return carry[4], carry[5]


def _traced_once(fn: Callable, *args) -> tuple[Callable, Any]:
    """`(traced, out_shape)`: `fn` traced once at the shapes of `args`.

    `traced(*args)` inlines that trace, so the program is the one `fn(*args)` gives,
    while its shapes (which size the buffers around a loop that calls it) cost no
    second trace (tracing is a quarter to a third of an estimator's compile time).
    """
    closed, out_shape = jax.make_jaxpr(fn, return_shape=True)(*args)
    call = jax.extend.core.jaxpr_as_fun(closed)
    out_tree = jax.tree.structure(out_shape)
    return lambda *a: jax.tree.unflatten(out_tree, call(*jax.tree.leaves(a))), out_shape


def _select(mask: Bool[Array, " n"], a: Array, b: Array) -> Array:
    """`a` where `mask`, else `b`, for `(n, ...)` arrays."""
    return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)

r"""Density estimation: the k-nearest-neighbour and fixed-radius estimates of photon mapping.

Photon mapping estimates reflected radiance at a surface point `x` from the photons
stored near it,

    L_r(x, ωo) ≈ Σ_p f_r(x, ω_p, ωo) Φ_p K(|x_p - x|; r),

a kernel density estimate of the flux arriving per unit area, with `K` a kernel
normalized over the disc of radius `r` on the surface (`∫ K dA = 1`). This module
computes `Σ_p w_p K(d_p; r)` from a query's neighbours (`mcrender.geometry.knn` or
`radius_search`) and per-neighbour weights `w_p` that the caller supplies (photon
power times the BSDF value, or 1 to count).

**Kernels** (per unit area, `0` for `d > r`):

| kernel            | `K(d; r)`                        |
|-------------------|----------------------------------|
| `"uniform"`       | `1 / (π r²)`                     |
| `"cone"`          | `3 (1 - d/r) / (π r²)` (Jensen's cone filter, `k = 1`) |
| `"epanechnikov"`  | `2 (1 - d²/r²) / (π r²)`         |

each normalized by `∫₀^r K(ρ) 2πρ dρ = 1`.

**Fixed radius** (`fixed_radius_estimate`, what progressive photon mapping uses):
`Σ_{d_p ≤ r} w_p K(d_p; r)`. For points of density `λ` per unit area with marks of
mean `w̄`, `E = w̄ ∫ K λ dA = w̄ λ` wherever `λ` is constant over the disc: unbiased
there (the bias of photon mapping is the variation of `λ` across the disc).

**k nearest neighbours** (`knn_estimate`): the disc reaches the `k`-th neighbour,
`r = r_k`. Derivation, for a Poisson process of intensity `λ` on a (locally flat)
surface, marks `w_p` independent of the positions with mean `w̄`:

- the disc's area `A_k = π r_k²` has `λ A_k ~ Gamma(k, 1)`, so for `k ≥ 2`
  `E[1 / (π r_k²)] = λ E[1/G] = λ / (k - 1)`;
- given `r_k`, the `k - 1` interior neighbours are independent and uniform in the
  disc, and the `k`-th lies on its boundary `d = r_k`.

Hence the *interior* sum over the `k - 1` nearer neighbours,

    E[ Σ_{p<k} w_p K(d_p; r_k) | r_k ] = (k - 1) w̄ ∫ K dA / (π r_k²) = (k - 1) w̄ / (π r_k²),
    E[ Σ_{p<k} w_p K(d_p; r_k) ] = (k - 1) w̄ λ / (k - 1) = w̄ λ,

is unbiased for every normalized kernel (`correction="interior"`, the default). The
classic estimate `Σ_{p≤k} w_p / (π r_k²)` (`correction="none"`) also counts the
boundary neighbour, whose term has expectation `w̄ λ / (k - 1)`: it is high by the
factor `k / (k - 1)`, and `(k - 1)/k` times it is unbiased too
(`correction="rescale"`, uniform kernel only; the cone and Epanechnikov kernels vanish
at `d = r_k`, so for them the classic sum already equals the interior one). The same
holds exactly for `N` points uniform on a region of area `A` (a binomial process):
`π r_k² / A ~ Beta(k, N - k + 1)` and `E[1 / (π r_k²)] = N / ((k - 1) A)`. With unit
weights the interior uniform estimate has relative variance `1 / (k - 2)` (Poisson;
`(N - k + 1) / (N (k - 2))` binomial).

Missing neighbours (`index = -1`, `distance2 = inf`, when fewer points are stored) and
points outside the disc contribute nothing, whatever their weights hold (a weight
gathered with index `-1` reads the last row). Every estimate is differentiable in the
weights.
"""

import jax.numpy as jnp

from mcrender._typing import Array, Float
from mcrender._xla import ordered_sum

__all__ = ["CORRECTIONS", "KERNELS", "disc_kernel", "fixed_radius_estimate", "knn_estimate"]

KERNELS = ("uniform", "cone", "epanechnikov")
"""The density kernels, normalized over a disc (module docstring)."""

CORRECTIONS = ("interior", "rescale", "none")
"""How `knn_estimate` treats the k-th neighbour on the disc's boundary (module docstring)."""


def _check_kernel(name: str) -> None:
    if name not in KERNELS:
        raise ValueError(f"`kernel` must be one of {KERNELS}, got {name!r}.")


def disc_kernel(
    distance2: Float[Array, "..."], radius2: Float[Array, "..."], name: str = "uniform"
) -> Float[Array, "..."]:
    """The normalized disc kernel `K(d; r)` per unit area (table in the module docstring).

    **Arguments:**

    - `distance2`: `d²`, squared distances from the query.
    - `radius2`: `r²`, the disc's squared radius (broadcast against `distance2`).
    - `name`: one of `KERNELS`.

    **Returns:**

    `K(d; r)`, 0 where `d > r`, where `d²` is not finite, or where `r²` is not positive
    and finite.
    """
    _check_kernel(name)
    distance2 = jnp.asarray(distance2, jnp.float32)
    radius2 = jnp.asarray(radius2, jnp.float32)
    shape = jnp.broadcast_shapes(distance2.shape, radius2.shape)
    distance2, radius2 = jnp.broadcast_to(distance2, shape), jnp.broadcast_to(radius2, shape)
    ok = jnp.isfinite(radius2) & (radius2 > 0)
    r2 = jnp.where(ok, radius2, 1.0)
    inside = ok & jnp.isfinite(distance2) & (distance2 <= r2)
    t2 = jnp.where(inside, distance2 / r2, 0.0)  # (d / r)², in [0, 1]
    if name == "uniform":
        profile = jnp.ones_like(t2)
    elif name == "cone":
        profile = 3.0 * (1.0 - jnp.sqrt(t2))
    else:
        profile = 2.0 * (1.0 - t2)
    return jnp.where(inside, profile / (jnp.pi * r2), 0.0)


def _weighted_sum(weights, kernel_values):
    """`Σ_p w_p K_p` over the last axis, terms with `K_p = 0` dropped (NaN-safe).

    In a fixed order (`ordered_sum`): a photon mapper's image stays bitwise the same
    for any chunking and device count.
    """
    weights = jnp.asarray(weights)
    terms = jnp.where(kernel_values > 0, weights * kernel_values, 0.0)
    return ordered_sum(terms, axis=-1)


def fixed_radius_estimate(
    weights: Float[Array, "... m"],
    distance2: Float[Array, "... m"],
    radius: Float[Array, "..."] | float,
    *,
    kernel: str = "uniform",
) -> Float[Array, "..."]:
    """The fixed-radius density estimate `Σ_{d_p ≤ r} w_p K(d_p; r)`.

    Unbiased where the density is constant over the disc (module docstring).

    **Arguments:**

    - `weights`: `(..., m)` per-neighbour weights `w_p` (e.g. `Φ_p f_r`).
    - `distance2`: `(..., m)` the neighbours' squared distances (`BallNeighbors`;
      `inf` for unused entries).
    - `radius`: `r > 0`, scalar or `(...)`.
    - `kernel`: one of `KERNELS`.

    **Returns:**

    `(...)` the estimate per unit area. If the search overflowed (more than `m`
    points within `r`) the neighbours past `m` are missing from the sum.
    """
    distance2 = jnp.asarray(distance2, jnp.float32)
    radius = jnp.asarray(radius, jnp.float32)
    radius2 = jnp.broadcast_to(radius * radius, distance2.shape[:-1])[..., None]
    values = disc_kernel(distance2, radius2, kernel)
    return _weighted_sum(weights, values)


def knn_estimate(
    weights: Float[Array, "... k"],
    distance2: Float[Array, "... k"],
    *,
    kernel: str = "uniform",
    correction: str = "interior",
) -> Float[Array, "..."]:
    """The k-nearest-neighbour density estimate over the disc reaching the k-th neighbour.

    With `r_k² = distance2[..., k-1]`:

    - `correction="interior"`: `Σ_{p<k} w_p K(d_p; r_k)`, the `k - 1` interior
      neighbours; unbiased for a Poisson (or binomial) process, every kernel.
    - `correction="rescale"`: `(k - 1)/k Σ_{p≤k} w_p / (π r_k²)`; unbiased, uniform
      kernel only.
    - `correction="none"`: `Σ_{p≤k} w_p K(d_p; r_k)`, the classic estimate; with the
      uniform kernel it is high by the factor `k / (k - 1)` in expectation.

    **Arguments:**

    - `weights`: `(..., k)` per-neighbour weights `w_p`.
    - `distance2`: `(..., k)` squared distances in ascending order (`Neighbors`).
    - `kernel`: one of `KERNELS`.
    - `correction`: one of `CORRECTIONS`; `"interior"` and `"rescale"` need `k >= 2`.

    **Returns:**

    `(...)` the estimate per unit area; 0 where fewer than `k` neighbours exist
    (`r_k = inf`).
    """
    _check_kernel(kernel)
    if correction not in CORRECTIONS:
        raise ValueError(f"`correction` must be one of {CORRECTIONS}, got {correction!r}.")
    distance2 = jnp.asarray(distance2, jnp.float32)
    k = distance2.shape[-1]
    if correction != "none" and k < 2:
        raise ValueError(
            f'`correction="{correction}"` needs k >= 2 neighbours (E[1/r_1^2] is infinite), '
            f"got k = {k}."
        )
    if correction == "rescale" and kernel != "uniform":
        raise ValueError(
            f'`correction="rescale"` applies to the uniform kernel only, got {kernel!r}; '
            'use "interior".'
        )
    radius2 = distance2[..., -1:]
    values = disc_kernel(distance2, radius2, kernel)
    if correction == "interior":
        return _weighted_sum(jnp.asarray(weights)[..., :-1], values[..., :-1])
    total = _weighted_sum(weights, values)
    return total * ((k - 1) / k) if correction == "rescale" else total

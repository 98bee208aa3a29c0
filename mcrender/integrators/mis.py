r"""Multiple importance sampling: Veach's balance and power heuristics (pbrt's names).

Two sampling techniques `f` and `g` (say light sampling and BSDF sampling) take
`n_f` and `n_g` samples of the same integral `I = ∫ h(x) dx`. The multi-sample MIS
estimator

    F = Σ_{j ≤ n_f} w_f(X_j) h(X_j) / (n_f p_f(X_j)) + Σ_{k ≤ n_g} w_g(Y_k) h(Y_k) / (n_g p_g(Y_k))

is unbiased whenever `w_f(x) + w_g(x) = 1` wherever `h(x) ≠ 0` (and `w_t = 0` where
`p_t = 0`). Both heuristics below satisfy it; `p_f` and `p_g` must be densities
with respect to the *same* measure (solid angle for direct lighting).

- balance: `w_f = n_f p_f / (n_f p_f + n_g p_g)`; Veach's Theorem 9.2: its variance
  exceeds that of *any* other weighting of the same samples by at most
  `(1 / min(n_f, n_g) - 1 / (n_f + n_g)) I²`.
- power (exponent β, default 2): `w_f = (n_f p_f)^β / ((n_f p_f)^β + (n_g p_g)^β)`,
  which sharpens the weights where one technique is much better (low-variance
  regions stay low-variance) and is usually a little better in practice.

Both are written through the ratio `r = n_g p_g / (n_f p_f)` as `1 / (1 + r^β)`,
so huge pdfs (a light seen at grazing angle has `pdf = d² / (A cos θ')`) neither
overflow nor produce `inf / inf`: `p_f = inf` gives 1, `p_f = 0` gives 0. Delta
techniques (point lights, mirrors) have no density; callers give them weight 1
explicitly and never call these functions for them.
"""

import jax.numpy as jnp

from mcrender._typing import Array, Float

__all__ = ["balance_heuristic", "power_heuristic"]


def _ratio_weight(num_f, pdf_f, num_g, pdf_g, exponent) -> Float[Array, "..."]:
    """`1 / (1 + (n_g p_g / (n_f p_f))^β)`, 0 where `n_f p_f = 0`, NaN-free gradients."""
    a = jnp.asarray(num_f, jnp.float32) * jnp.asarray(pdf_f)
    b = jnp.asarray(num_g, jnp.float32) * jnp.asarray(pdf_g)
    positive = a > 0
    finite = jnp.isfinite(a)
    ratio = b / jnp.where(positive & finite, a, 1.0)
    weight = 1.0 / (1.0 + jnp.power(ratio, exponent))
    return jnp.where(positive, jnp.where(finite, weight, 1.0), 0.0)


def balance_heuristic(
    num_f: int | Float[Array, "..."],
    pdf_f: Float[Array, "..."],
    num_g: int | Float[Array, "..."],
    pdf_g: Float[Array, "..."],
) -> Float[Array, "..."]:
    """Veach's balance heuristic: the MIS weight of technique `f` against `g`.

        w_f = n_f p_f / (n_f p_f + n_g p_g)

    **Arguments:**

    - `num_f`, `pdf_f`: the sample count and density (at the sample) of technique `f`.
    - `num_g`, `pdf_g`: the same for the other technique, in the same measure.

    **Returns:**

    `w_f` in [0, 1]; 0 where `n_f p_f = 0`, 1 where `p_f = inf`. With `w_g` the same
    call with the roles exchanged, `w_f + w_g = 1` wherever either density is positive.
    """
    return _ratio_weight(num_f, pdf_f, num_g, pdf_g, 1.0)


def power_heuristic(
    num_f: int | Float[Array, "..."],
    pdf_f: Float[Array, "..."],
    num_g: int | Float[Array, "..."],
    pdf_g: Float[Array, "..."],
    exponent: float = 2.0,
) -> Float[Array, "..."]:
    """Veach's power heuristic: the MIS weight of technique `f` against `g`.

        w_f = (n_f p_f)^β / ((n_f p_f)^β + (n_g p_g)^β),      β = `exponent` (2 in pbrt)

    **Arguments:**

    - `num_f`, `pdf_f`: the sample count and density (at the sample) of technique `f`.
    - `num_g`, `pdf_g`: the same for the other technique, in the same measure.
    - `exponent`: `β > 0`; `β = 1` is the balance heuristic.

    **Returns:**

    `w_f` in [0, 1]; 0 where `n_f p_f = 0`, 1 where `p_f = inf`. With `w_g` the same
    call with the roles exchanged, `w_f + w_g = 1` wherever either density is positive.
    """
    return _ratio_weight(num_f, pdf_f, num_g, pdf_g, exponent)

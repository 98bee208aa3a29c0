r"""Inverse rendering: image losses, an unbiased stochastic gradient, constraints, fitting.

A *fit* finds parameters `θ` (albedos, Phong `kd`, `ks`, exponents, ...) whose render
`I(θ)` matches a target image `T`. Everything here works for any
`image_fn(params, key) -> image`; in practice

    image_fn = lambda p, key: mcrender.render(scene_of(p), integrator, spp=16, key=key).image

(`render` is differentiable when called under a trace: `jax.grad`, `jax.jvp`, `jax.jit`).

**Two objectives.** A Monte Carlo render is a random function `I(θ, ξ)` of the random
numbers `ξ` (the key).

- *Common random numbers*: fix the key. `θ -> I(θ, ξ0)` is then a deterministic
  function (smooth in the material parameters once `Scene.with_frozen_sampling()`
  fixes the sampled directions), and least squares (Levenberg-Marquardt,
  Gauss-Newton) or BFGS solve `min_θ ||I(θ, ξ0) - T||²` to convergence. Its minimizer
  carries the noise of that one render: a fluctuation of order
  `sqrt(diag((JᵀJ)⁻¹ Jᵀ Σ J (JᵀJ)⁻¹))` (`Σ` the per-pixel variance), and a *bias*:
  the render's squared noise depends on the parameters (`ρ² Var X` for `I = ρ X`), and
  the minimizer trades fit for less noise (for a lone albedo, a pull towards 0 by the
  factor `1 / (1 + CV²)`; see `fit`'s warning).
  `fit(..., method="bfgs", decorrelate=True)` minimizes the product of two
  independent fixed-key renders' residuals instead, whose mean is `||E I(θ) - T||²`:
  no bias, the fluctuation only.
- *Stochastic gradients*: a fresh key every step, with the unbiased gradient of
  `||E I(θ) - T||²` from two independent renders (`decorrelated_l2`), and Adam.
  No fixed key, hence neither bias nor fixed noise, but the iterates fluctuate with
  the step size.

**Constraints by reparametrization.** The solvers work on unconstrained `u`; each
parameter leaf is `x = c.forward(u)` for its constraint `c`: `unit_interval`
(`sigmoid`, for albedos in (0, 1)), `positive` (`softplus`), `log_positive` (`exp`,
for Phong exponents, whose natural scale is relative), or none.

Public: the losses `l2`, `relative_l2`, `decorrelated_l2`; the constraints
`UnitInterval`, `Positive`, `LogPositive`, `Unconstrained` and their instances
`unit_interval`, `positive`, `log_positive`, `unconstrained`; `bsdf_constraints`; `fit` and its
`FitResult`; the BRDF-space fit `fit_brdf` with its direction grid `brdf_directions`.
"""

import abc
import math
import time
from collections.abc import Callable
from typing import Any, ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.tree_util as jtu
import numpy as np
import optimistix as optx

from mcrender._typing import Array, Float, PRNGKey, Scalar
from mcrender.bsdf.base import AbstractBSDF

__all__ = [
    "AbstractConstraint",
    "FitResult",
    "LOSSES",
    "LogPositive",
    "METHODS",
    "Positive",
    "Unconstrained",
    "UnitInterval",
    "brdf_directions",
    "bsdf_constraints",
    "decorrelated_l2",
    "fit",
    "fit_brdf",
    "l2",
    "log_positive",
    "positive",
    "relative_l2",
    "unconstrained",
    "unit_interval",
]

METHODS = ("levenberg_marquardt", "gauss_newton", "bfgs", "adam")
"""The methods of `fit`: three optimistix solvers on a fixed key, and stochastic Adam."""

LOSSES = ("l2", "relative_l2")
"""The image losses `fit` accepts (`l2`, `relative_l2`)."""


# --------------------------------------------------------------------------- losses


def l2(image: Float[Array, "..."], target: Float[Array, "..."]) -> Scalar:
    """The mean squared error `(1/n) Σ_p (I_p - T_p)²` over all pixels and channels.

    **Arguments:**

    - `image`, `target`: arrays of the same shape.

    **Returns:**

    The scalar loss.
    """
    return jnp.mean(jnp.square(image - target))


def relative_l2(
    image: Float[Array, "..."], target: Float[Array, "..."], eps: float = 1e-2
) -> Scalar:
    """The relative squared error `(1/n) Σ_p (I_p - T_p)² / (T_p² + eps)`.

    Dark and bright pixels count alike (HDR images), `eps` keeps black pixels finite.
    The weights depend on the target only, so the loss stays a weighted L2: quadratic
    in `I`, and `decorrelated_l2` (with `weight = 1 / (T² + eps)`) estimates it without
    bias.

    **Arguments:**

    - `image`, `target`: arrays of the same shape.
    - `eps`: the regularizer of the denominator (default `1e-2`).

    **Returns:**

    The scalar loss.
    """
    return jnp.mean(jnp.square(image - target) / (jnp.square(target) + eps))


def decorrelated_l2(
    image_fn: Callable[[Any, PRNGKey], Array],
    params,
    target: Float[Array, "..."],
    key: PRNGKey,
    *,
    weight: Float[Array, "..."] | None = None,
) -> Scalar:
    r"""A surrogate for `L(θ) = (1/n) Σ_p w_p (E[I_p(θ)] - T_p)²` with an unbiased gradient.

    Two renders with independent keys (`jax.random.split(key)`), `I_a` and `I_b`. The
    returned scalar has

    - the **value** `(1/n) Σ_p w_p (I_a - T)_p (I_b - T)_p`, an unbiased estimate of
      `L(θ)` (independence: `E[(I_a - T)(I_b - T)] = (E I - T)²`); it can be
      negative near the optimum, where `L` is close to 0;
    - the **gradient** `(2/n) Σ_p w_p stop_gradient(I_a - T)_p ∂I_{b,p}`, an unbiased
      estimate of `∂L = (2/n) Σ_p w_p (E I - T)_p E[∂I_p]` (the gradient of `I_b` is
      unbiased, and independent of `I_a`). Only `I_b` is differentiated: one backward
      pass.

    !!! warning "Why two renders"

        The same render used twice, `(2/n) Σ w (I - T) ∂I`, has the expectation
        `∂L + (2/n) Σ w Cov(I, ∂I)`: biased wherever a pixel's noise correlates with
        its derivative, which it does for every parameter that scales the pixel (an
        albedo: `∂I = I / ρ`, so `Cov = Var(I) / ρ`). The bias does not vanish at the
        optimum, so a stochastic fit drifts to the wrong answer.

    **Arguments:**

    - `image_fn`: `image_fn(params, key) -> image`.
    - `params`: the parameters (any pytree `image_fn` takes).
    - `target`: the target image, the shape of `image_fn`'s output.
    - `key`: a `jax.random` key (split into the two render keys).
    - `weight`: optional per-pixel weights `w` broadcastable to the image (default 1;
      `1 / (T² + eps)` gives `relative_l2`).

    **Returns:**

    The surrogate scalar (value and gradient as above).
    """
    key_a, key_b = jax.random.split(key)
    a = jax.lax.stop_gradient(image_fn(jax.lax.stop_gradient(params), key_a) - target)
    b = image_fn(params, key_b) - target
    w = 1.0 if weight is None else weight
    # value a·b; gradient 2 a ∂b: the second factor is 2b - b with the copy detached.
    return jnp.mean(w * a * (2.0 * b - jax.lax.stop_gradient(b)))


def _loss_weight(loss: str, target: Array, eps: float) -> Array | None:
    """The per-pixel weight `w` of the loss: none for `l2`, `1 / (T² + eps)` for relative."""
    return None if loss == "l2" else 1.0 / (jnp.square(target) + eps)


def _weighted_residuals(image: Array, target: Array, weight: Array | None) -> Array:
    """`r = sqrt(w / n) (I - T)`, flattened: `Σ r² = (1/n) Σ w (I - T)²`, the loss."""
    r = (image - target) / math.sqrt(target.size)
    if weight is not None:
        r = r * jnp.sqrt(weight)
    return jnp.ravel(r)


# --------------------------------------------------------------------------- constraints


class AbstractConstraint(eqx.Module):
    """A bijection `forward` from the real line onto a parameter domain, and its inverse.

    Solvers work on unconstrained `u`; the parameter is `x = forward(u)`. Elementwise.

    **Class variables:** `domain`, the domain in words (for error messages).
    """

    domain: ClassVar[str]

    @abc.abstractmethod
    def forward(self, u: Float[Array, "..."]) -> Float[Array, "..."]:
        """The constrained value `x = forward(u)` of an unconstrained `u`."""

    @abc.abstractmethod
    def inverse(self, x: Float[Array, "..."]) -> Float[Array, "..."]:
        """The unconstrained `u` with `forward(u) = x` (`x` inside the domain)."""

    @abc.abstractmethod
    def contains(self, x: np.ndarray) -> np.ndarray:
        """Boolean: `x` lies inside the (open) domain (host check)."""


class Unconstrained(AbstractConstraint):
    """The identity: `x = u`, any real value."""

    domain: ClassVar[str] = "the real line"

    def forward(self, u):
        """`x = u`."""
        return u

    def inverse(self, x):
        """`u = x`."""
        return x

    def contains(self, x):
        """Every finite value."""
        return np.isfinite(x)


class UnitInterval(AbstractConstraint):
    """`x = sigmoid(u) = 1 / (1 + e^-u)` in (0, 1); inverse `u = logit(x) = log(x / (1 - x))`.

    For albedos and reflectances. `dx/du = x (1 - x)`: steps in `u` are relative steps
    near either end.
    """

    domain: ClassVar[str] = "the open interval (0, 1)"

    def forward(self, u):
        """`sigmoid(u)`."""
        return jax.nn.sigmoid(u)

    def inverse(self, x):
        """`logit(x) = log(x) - log1p(-x)`."""
        return jnp.log(x) - jnp.log1p(-x)

    def contains(self, x):
        """`0 < x < 1`."""
        return (x > 0) & (x < 1)


class Positive(AbstractConstraint):
    """`x = softplus(u) = log(1 + e^u)` in (0, ∞); inverse `u = x + log(-expm1(-x))`.

    Linear for large `u` (`x ≈ u`), exponential towards 0: absolute steps for values
    well above 1.
    """

    domain: ClassVar[str] = "the positive reals (0, inf)"

    def forward(self, u):
        """`softplus(u)`."""
        return jax.nn.softplus(u)

    def inverse(self, x):
        """`log(expm1(x))`, written `x + log(-expm1(-x))` (no overflow for large `x`)."""
        return x + jnp.log(-jnp.expm1(-x))

    def contains(self, x):
        """`0 < x < inf`."""
        return (x > 0) & np.isfinite(x)


class LogPositive(AbstractConstraint):
    """`x = exp(u)` in (0, ∞); inverse `u = log(x)`.

    A log scale: a step in `u` changes `x` by a *factor*, the natural scale of a Phong
    exponent (10 -> 20 is as big a change as 100 -> 200).
    """

    domain: ClassVar[str] = "the positive reals (0, inf)"

    def forward(self, u):
        """`exp(u)`."""
        return jnp.exp(u)

    def inverse(self, x):
        """`log(x)`."""
        return jnp.log(x)

    def contains(self, x):
        """`0 < x < inf`."""
        return (x > 0) & np.isfinite(x)


unconstrained = Unconstrained()
unit_interval = UnitInterval()
positive = Positive()
log_positive = LogPositive()

_BSDF_FIELD_CONSTRAINTS = {
    "albedo": unit_interval,
    "kd": unit_interval,
    "ks": unit_interval,
    "exponent": log_positive,
    "scale": positive,
}


def bsdf_constraints(bsdf: AbstractBSDF):
    """The natural constraints of a BSDF's parameters, as a pytree prefix of `bsdf`.

    `albedo`, `kd`, `ks` in (0, 1) (`unit_interval`), `exponent` on a log scale
    (`log_positive`), `scale` positive (`positive`); other fields unconstrained.

    **Arguments:**

    - `bsdf`: e.g. `Lambert(...)`, `Phong(...)`, `BlinnPhong(...)`.

    **Returns:**

    A pytree of the structure of `bsdf` whose leaves are constraints or `None`, to pass
    as `fit(..., constraints=...)` (or as part of a larger constraints pytree).
    """
    skeleton = jtu.tree_map(lambda _: None, bsdf)
    names = [n for n in _BSDF_FIELD_CONSTRAINTS if eqx.is_array(getattr(bsdf, n, None))]
    if not names:
        return skeleton
    return eqx.tree_at(
        lambda b: tuple(getattr(b, n) for n in names),
        skeleton,
        tuple(_BSDF_FIELD_CONSTRAINTS[n] for n in names),
        is_leaf=lambda x: x is None,
    )


class _Leaf:
    """An opaque (non-pytree) box: carries one leaf's constraint through `tree_leaves`."""

    def __init__(self, constraint: AbstractConstraint):
        self.constraint = constraint


def _is_constraint_or_none(x) -> bool:
    return x is None or isinstance(x, AbstractConstraint)


def _per_leaf_constraints(constraints, dynamic) -> list[AbstractConstraint]:
    """One constraint per array leaf of `dynamic`, from a pytree prefix `constraints`."""
    if constraints is None:
        return [unconstrained] * len(jtu.tree_leaves(dynamic))

    def expand(c, subtree):
        c = unconstrained if c is None else c
        return jtu.tree_map(lambda _: _Leaf(c), subtree)

    try:
        boxed = jtu.tree_map(expand, constraints, dynamic, is_leaf=_is_constraint_or_none)
    except (ValueError, TypeError) as error:
        raise ValueError(
            "`constraints` must be a pytree prefix of `params0` whose leaves are "
            "constraints (`unit_interval`, `positive`, ...) or None; it does not match "
            f"the parameters' structure: {error}"
        ) from None
    leaves = jtu.tree_leaves(boxed, is_leaf=lambda x: isinstance(x, _Leaf))
    return [leaf.constraint for leaf in leaves]


# --------------------------------------------------------------------------- parameters


class _Parametrization(eqx.Module):
    """`params = combine(forward(u), static)`: the map from solver space to parameters."""

    constraints: tuple[AbstractConstraint, ...]
    treedef: Any = eqx.field(static=True)
    static: Any = eqx.field(static=True)

    def to_params(self, u):
        leaves = jtu.tree_leaves(u)
        x = [c.forward(leaf) for c, leaf in zip(self.constraints, leaves, strict=True)]
        return eqx.combine(jtu.tree_unflatten(self.treedef, x), self.static)

    def to_unconstrained(self, dynamic):
        leaves = jtu.tree_leaves(dynamic)
        u = [c.inverse(leaf) for c, leaf in zip(self.constraints, leaves, strict=True)]
        return jtu.tree_unflatten(self.treedef, u)


def _as_float_leaves(params):
    """Python floats and float numpy arrays become float32 jax arrays (the parameters)."""

    def convert(x):
        if isinstance(x, float) or (
            isinstance(x, np.ndarray | np.floating) and np.issubdtype(x.dtype, np.floating)
        ):
            return jnp.asarray(x, jnp.float32)
        return x

    return jtu.tree_map(convert, params)


def _leaf_names(tree) -> list[str]:
    return [jtu.keystr(path) for path, _ in jtu.tree_flatten_with_path(tree)[0]]


def _parametrize(params0, constraints) -> tuple[_Parametrization, Any]:
    """Split `params0` into float arrays and the rest; check them; the unconstrained start."""
    params0 = _as_float_leaves(params0)
    dynamic, static = eqx.partition(params0, eqx.is_inexact_array)
    leaves = jtu.tree_leaves(dynamic)
    if not leaves:
        raise ValueError("`params0` has no floating-point array leaves to fit.")
    names = _leaf_names(dynamic)
    per_leaf = _per_leaf_constraints(constraints, dynamic)
    for name, leaf, c in zip(names, leaves, per_leaf, strict=True):
        value = np.asarray(leaf)
        if not np.all(np.isfinite(value)):
            raise ValueError(f"`params0` leaf {name or '(root)'} is not finite: {value}.")
        if not np.all(c.contains(value)):
            raise ValueError(
                f"`params0` leaf {name or '(root)'} = {value} lies outside {c.domain}, the "
                f"domain of its constraint {type(c).__name__}."
            )
    treedef = jtu.tree_structure(dynamic)
    parametrization = _Parametrization(tuple(per_leaf), treedef, static)
    return parametrization, parametrization.to_unconstrained(dynamic)


def _check_inputs(image_fn, params0, target, key, method, loss):
    if method not in METHODS:
        raise ValueError(f"`method` must be one of {METHODS}, got {method!r}.")
    if loss not in LOSSES:
        raise ValueError(f"`loss` must be one of {LOSSES}, got {loss!r}.")
    if not (isinstance(key, jax.Array) and not isinstance(key, jax.core.Tracer)):
        raise TypeError(f"`key` must be a jax.random key, got {type(key).__name__}.")
    target = jnp.asarray(target, jnp.float32)
    if not np.all(np.isfinite(np.asarray(target))):
        raise ValueError("`target` has non-finite values (NaN or inf).")
    shape = jax.eval_shape(image_fn, _as_float_leaves(params0), key)
    if not isinstance(shape, jax.ShapeDtypeStruct):
        raise TypeError(
            "`image_fn(params, key)` must return one array (e.g. `render(...).image`), "
            f"got {type(shape).__name__}."
        )
    if shape.shape != target.shape:
        raise ValueError(
            f"`target` has shape {target.shape} but `image_fn` returns images of shape "
            f"{shape.shape}."
        )
    return target


# --------------------------------------------------------------------------- fitting


class FitResult(eqx.Module):
    """The outcome of `fit` / `fit_brdf`.

    **Fields:**

    - `params`: the fitted parameters (constrained, the structure of `params0`).
    - `loss`: `(num_steps + 1,)` the loss at the iterate each step started from, then at
      the final one. Fixed-key methods: the deterministic objective (a rejected trial
      step repeats the previous value); `adam`: the unbiased estimate of
      `decorrelated_l2` with that step's key (noisy, may dip below 0).
    - `history`: the parameters at the same iterates: the structure of `params`, every
      leaf with a leading axis of length `num_steps + 1` (numpy).
    - `num_steps`: solver steps taken (each one evaluates the objective once: for least
      squares with its Jacobian, for BFGS with its gradient; Adam: two renders).
    - `seconds`: wall time of the whole fit, compilation included.
    - `method`: the method's name.
    - `converged`: whether the solver's own termination test passed (`False` for
      `adam`, which runs `max_steps` steps).
    - `message`: why it stopped, in words.
    """

    params: Any
    loss: np.ndarray
    history: Any
    num_steps: int
    seconds: float
    method: str
    converged: bool
    message: str


def _stack(history: list):
    return jtu.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *history)


def fit(
    image_fn: Callable[[Any, PRNGKey], Array],
    params0,
    target: Float[Array, "..."],
    *,
    key: PRNGKey,
    method: str = "levenberg_marquardt",
    loss: str = "l2",
    eps: float = 1e-2,
    pixel_weight: Float[Array, "..."] | None = None,
    constraints=None,
    max_steps: int = 100,
    rtol: float = 1e-5,
    atol: float = 1e-7,
    learning_rate: float | Callable[[int], float] = 0.05,
    jac: str = "fwd",
    decorrelate: bool = False,
    callback: Callable[[int, Any, float], None] | None = None,
) -> FitResult:
    r"""Fit `params` so that `image_fn(params, key)` matches `target`.

    The objective is the `loss` between the render and the target,
    `(1/n) Σ_p w_p (I_p - T_p)²` with `w = 1` (`l2`) or `w = 1 / (T² + eps)`
    (`relative_l2`), times `pixel_weight` where given. Methods:

    - `"levenberg_marquardt"`, `"gauss_newton"` (optimistix least squares): residuals
      `r = sqrt(w / n) (I(θ, key) - T)` with the *fixed* `key` (common random numbers:
      a deterministic objective), their Jacobian by forward-mode (`jac="fwd"`, one
      tangent per parameter; `"bwd"` for reverse mode). Levenberg-Marquardt damps the
      Gauss-Newton step in a trust region: robust from far away; Gauss-Newton takes
      full steps: fast near a solution, may diverge from a poor start. (optimistix
      damps with `λ I`, not Marquardt's `λ diag(JᵀJ)`: a parameter whose Jacobian
      column is small, such as a dark channel through a sigmoid, takes tens of
      steps rather than a few.)
    - `"bfgs"` (optimistix): quasi-Newton minimization of the loss on the fixed key;
      with `decorrelate=True`, of `(1/n) Σ w (I(θ, k_a) - T)(I(θ, k_b) - T)` with the
      two fixed keys `k_a, k_b = split(key)` instead (below).
    - `"adam"`: stochastic gradient descent with Adam (Kingma & Ba 2015; `β1 = 0.9`,
      `β2 = 0.999`, `ε = 1e-8`) on `decorrelated_l2` with a fresh key per step
      (`jax.random.fold_in(key, step)`): unbiased gradients of `||E I - T||²`, no
      fixed-key noise floor; `max_steps` steps, the last iterate returned.

    !!! warning "The fixed-key bias, and `decorrelate`"

        A fixed-key objective averages to `E ||I(θ, ξ) - T||² = ||E I(θ) - T||² +
        Σ_p Var I_p(θ)`, and the variance grows with the parameters that scale the
        image: for an albedo, `I = ρ X` and the least-squares `ρ̂ = Σ X T / Σ X²` is
        pulled *down* by the factor `≈ 1 / (1 + CV²)`, `CV` the pixels' relative
        standard error (regression dilution); coupled parameters can be biased either
        way (`experiments/fit_brdf.py`: -13 % to +32 % at 16 spp). It shrinks as
        `1 / spp`, and cannot be averaged away by restarts. The product of two
        independent renders' residuals averages to `||E I(θ) - T||²` exactly
        (`decorrelated_l2`), so its minimizer (`decorrelate=True`, or `"adam"`) has no
        such bias, only the fluctuation.

    Parameters are reparametrized by `constraints` (module docstring); the solver state
    and the tolerances live in the unconstrained space. Every step is jitted once.

    !!! tip "Fixed keys and sampling"

        With a fixed key, BSDF sampling that depends on the parameters (Phong lobes,
        the lobe choice) makes `θ -> I(θ, key)` piecewise smooth, and its autodiff
        derivative is an unbiased estimate rather than its exact derivative. Render a
        scene with `Scene.with_frozen_sampling()` (sampling fixed at the start guess):
        the objective is then smooth and the Jacobian exact. Refreeze at the result
        and fit again if the guess was far off (importance sampling from the start
        guess stays unbiased, only noisier).

    **Arguments:**

    - `image_fn`: `image_fn(params, key) -> image`, a jax array the shape of `target`.
    - `params0`: the start (any pytree; its float arrays and Python floats are the
      parameters, other leaves are held fixed). Finite and inside the constraints.
    - `target`: the target image.
    - `key`: a `jax.random` key: the fixed key of the deterministic methods, the seed of
      the per-step keys of `"adam"`.
    - `method`: one of `METHODS`.
    - `loss`: `"l2"` or `"relative_l2"` (with `eps`).
    - `pixel_weight`: optional nonnegative weights broadcastable to the image, which
      multiply the loss's terms: e.g. a mask `(H, W, 1)` leaving out the pixels that see
      an emitter, whose anti-aliasing noise (an edge pixel is `L_e` times the fraction
      of its samples that hit the light) dwarfs everything else and correlates with the
      derivative of the rest of the pixel.
    - `constraints`: a pytree prefix of `params0` with `AbstractConstraint` or `None`
      leaves (a constraint applies to every leaf below it); `None`: unconstrained.
    - `max_steps`: the most solver steps.
    - `rtol`, `atol`: optimistix's Cauchy termination (both the step in `u` and the
      change of the residuals, or of the loss for BFGS, below `atol + rtol |·|`).
    - `learning_rate`: Adam's step size, a float or a function of the step index.
    - `jac`: `"fwd"` or `"bwd"` Jacobians for the least-squares methods.
    - `decorrelate`: `"bfgs"` only: minimize the two-render product above.
    - `callback`: `callback(step, params, loss)` after every step (host values).

    **Returns:**

    A `FitResult` (fitted parameters, loss and parameter history, steps, seconds).

    **Raises:**

    `ValueError` for an unknown `method` or `loss`, a non-finite or out-of-domain
    `params0`, non-finite `target`, a `target` whose shape differs from the image's,
    `constraints` that do not match `params0`, `decorrelate` with another method than
    `"bfgs"`; `TypeError` if `image_fn` does not return one array.
    """
    start = time.perf_counter()
    target = _check_inputs(image_fn, params0, target, key, method, loss)
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"`max_steps` must be a positive int, got {max_steps!r}.")
    if jac not in ("fwd", "bwd"):
        raise ValueError(f"`jac` must be 'fwd' or 'bwd', got {jac!r}.")
    parametrization, u0 = _parametrize(params0, constraints)
    weight = _loss_weight(loss, target, eps)
    if pixel_weight is not None:
        pixel_weight = jnp.broadcast_to(jnp.asarray(pixel_weight, jnp.float32), target.shape)
        if not bool(jnp.all(pixel_weight >= 0)):
            raise ValueError("`pixel_weight` must be nonnegative (and finite).")
        weight = pixel_weight if weight is None else weight * pixel_weight
    run = _run_adam if method == "adam" else _run_optimistix
    if decorrelate and method != "bfgs":
        raise ValueError(
            "`decorrelate=True` needs `method='bfgs'`: the decorrelated objective is not a "
            "sum of squares (least squares cannot take it), and 'adam' always decorrelates."
        )
    options = dict(
        max_steps=max_steps,
        rtol=rtol,
        atol=atol,
        lr=learning_rate,
        jac=jac,
        decorrelate=decorrelate,
    )
    u, losses, history, converged, message = run(
        image_fn, parametrization, u0, target, weight, key, method, options, callback
    )
    return FitResult(
        params=parametrization.to_params(u),
        loss=np.asarray(losses, np.float64),
        history=_stack([parametrization.to_params(h) for h in history]),
        num_steps=len(history) - 1,
        seconds=time.perf_counter() - start,
        method=method,
        converged=converged,
        message=message,
    )


def _solver(method: str, rtol: float, atol: float):
    if method == "levenberg_marquardt":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if method == "gauss_newton":
        return optx.GaussNewton(rtol=rtol, atol=atol)
    return optx.BFGS(rtol=rtol, atol=atol)


def _run_optimistix(image_fn, parametrization, u0, target, weight, key, method, opts, callback):
    """Drive an optimistix solver step by step (`init`, jitted `step` and `terminate`).

    `fn(u, args) -> (out, loss)`: `out` the residuals (least squares) or the loss
    (BFGS); the loss rides along as aux. `step` returns the aux of the point it was
    given (optimistix's contract), so the history pairs each input iterate with its
    loss; the final iterate's loss is one more evaluation.

    The solvers see the objective divided by its value at the start, `loss / |loss(u0)|`
    (residuals by its square root). An image loss has a tiny curvature in `u` (`~1e-3`):
    optimistix's BFGS starts from the identity Hessian and Levenberg-Marquardt from the
    damping `λ = 1`, so their first steps would be a thousand times too short (LM then
    spends several steps growing its trust region); normalized, they are about right
    or overshoot, which the line search or trust region corrects in a step or two.
    """
    solver = _solver(method, opts["rtol"], opts["atol"])
    least_squares = method != "bfgs"

    def fn(u, args):
        target, key, scale = args
        params = parametrization.to_params(u)
        if opts["decorrelate"]:
            r_a, r_b = (
                _weighted_residuals(image_fn(params, k), target, weight)
                for k in jax.random.split(key)
            )
            value = jnp.sum(r_a * r_b)
            return scale * value, value
        r = _weighted_residuals(image_fn(params, key), target, weight)
        value = jnp.sum(r * r)
        return (jnp.sqrt(scale) * r if least_squares else scale * value), value

    evaluate = eqx.filter_jit(fn)
    loss0 = abs(float(evaluate(u0, (target, key, jnp.float32(1.0)))[1]))
    scale = jnp.float32(1.0 / loss0 if 0 < loss0 < np.inf else 1.0)
    args = (target, key, scale)
    options = {"jac": opts["jac"]} if least_squares else {}
    tags = frozenset()
    f_struct, aux_struct = jax.eval_shape(fn, u0, args)
    state = solver.init(fn, u0, args, options, f_struct, aux_struct, tags)
    step = eqx.filter_jit(lambda u, s, a: solver.step(fn, u, a, options, s, tags))
    terminate = eqx.filter_jit(lambda u, s, a: solver.terminate(fn, u, a, options, s, tags))

    u, history, losses = u0, [], []
    done, result = terminate(u, state, args)
    while not bool(done) and len(history) < opts["max_steps"]:
        u_next, state, value = step(u, state, args)
        history.append(u)
        losses.append(float(value))
        if callback is not None:
            callback(len(history) - 1, parametrization.to_params(u), float(value))
        u = u_next
        done, result = terminate(u, state, args)
        if not _all_finite(u):
            break
    final = float(evaluate(u, args)[1])
    history.append(u)
    losses.append(final)
    successful = result == optx.RESULTS.successful
    converged = bool(done) and bool(successful)
    if converged:
        message = "converged (optimistix Cauchy termination)"
    elif not bool(successful):
        message = f"stopped: {optx.RESULTS[result]}"
    else:
        message = f"max_steps ({opts['max_steps']}) reached"
    if not (np.isfinite(final) and _all_finite(u)):
        converged, message = False, "diverged: the parameters or the loss are not finite"
    return u, losses, history, converged, message


def _all_finite(tree) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jtu.tree_leaves(tree))


def _run_adam(image_fn, parametrization, u0, target, weight, key, method, opts, callback):
    """Adam on `decorrelated_l2` with the key `fold_in(key, t)` at step `t`."""
    b1, b2, tiny = 0.9, 0.999, 1e-8
    lr = opts["lr"] if callable(opts["lr"]) else (lambda _, lr=opts["lr"]: lr)

    def surrogate(u, step_key):
        render = lambda v, k: image_fn(parametrization.to_params(v), k)  # noqa: E731
        return decorrelated_l2(render, u, target, step_key, weight=weight)

    @eqx.filter_jit
    def adam_step(u, m, v, t, step_key, rate):
        value, g = jax.value_and_grad(surrogate)(u, step_key)
        m = jtu.tree_map(lambda m, g: b1 * m + (1 - b1) * g, m, g)
        v = jtu.tree_map(lambda v, g: b2 * v + (1 - b2) * g * g, v, g)
        m_hat_scale, v_hat_scale = 1.0 / (1.0 - b1**t), 1.0 / (1.0 - b2**t)
        u = jtu.tree_map(
            lambda u, m, v: u - rate * (m * m_hat_scale) / (jnp.sqrt(v * v_hat_scale) + tiny),
            u,
            m,
            v,
        )
        return u, m, v, value

    zeros = jtu.tree_map(jnp.zeros_like, u0)
    u, m, v = u0, zeros, zeros
    history, losses = [], []
    for t in range(opts["max_steps"]):
        step_key = jax.random.fold_in(key, t)
        u_next, m, v, value = adam_step(u, m, v, jnp.float32(t + 1), step_key, jnp.float32(lr(t)))
        history.append(u)
        losses.append(float(value))
        if callback is not None:
            callback(t, parametrization.to_params(u), float(value))
        u = u_next
    final = eqx.filter_jit(surrogate)(u, jax.random.fold_in(key, opts["max_steps"]))
    history.append(u)
    losses.append(float(final))
    finite = _all_finite(u) and np.isfinite(losses[-1])
    message = f"ran max_steps ({opts['max_steps']}) Adam steps" if finite else "diverged"
    return u, losses, history, False, message


# --------------------------------------------------------------------------- BRDF space


def brdf_directions(
    n_theta: int = 16, n_phi: int = 32
) -> tuple[Float[Array, "n 3"], Float[Array, "n 3"], Float[Array, " n"]]:
    """A stratified set of direction pairs `(wi, wo)` over the upper hemisphere, with weights.

    Cell midpoints of the grid `θ_i, θ_o ∈ (0, π/2)` (`n_theta` each) and relative
    azimuth `φ ∈ (0, π)` (`n_phi`): `wi = (sin θ_i, 0, cos θ_i)`,
    `wo = (sin θ_o cos φ, -sin θ_o sin φ, cos θ_o)`. For an isotropic BRDF every pair
    of directions is one of these up to a rotation about the normal and a mirror
    (`φ` and `-φ` agree for isotropic, mirror-symmetric models such as Phong). The
    weights `sin θ_i sin θ_o` (normalized to mean 1) make sums over the grid midpoint
    rules of `∫∫ · dω_i dω_o`.

    !!! note "Why `-sin φ`"

        A half/difference table (`Measured`) is reciprocal by construction: it stores,
        for each unordered pair, the value of the ordering with `(wi × wo)_z <= 0`
        (`tabulate_merl`'s nodes). These pairs are that ordering, so a table made from a
        *non-reciprocal* model (Phong) is compared with the model on the pairs it was
        tabulated from.

    **Arguments:**

    - `n_theta`: cells in `θ_i` and in `θ_o`.
    - `n_phi`: cells in `φ`.

    **Returns:**

    `(wi, wo, weight)` with `n = n_theta² n_phi` pairs.
    """
    theta = (np.arange(n_theta) + 0.5) / n_theta * (0.5 * np.pi)
    phi = (np.arange(n_phi) + 0.5) / n_phi * np.pi
    ti, to, ph = (a.ravel() for a in np.meshgrid(theta, theta, phi, indexing="ij"))
    wi = np.stack([np.sin(ti), np.zeros_like(ti), np.cos(ti)], axis=-1)
    wo = np.stack([np.sin(to) * np.cos(ph), -np.sin(to) * np.sin(ph), np.cos(to)], axis=-1)
    weight = np.sin(ti) * np.sin(to)
    weight = weight / weight.mean()
    return (
        jnp.asarray(wi, jnp.float32),
        jnp.asarray(wo, jnp.float32),
        jnp.asarray(weight, jnp.float32),
    )


_COMPRESSIONS = (None, "cbrt", "log")


def _compress(x: Array, compression: str | None) -> Array:
    """`x`, `(x + δ)^(1/3)` or `log(x + δ)` with `δ = 1e-3` (finite derivatives at 0)."""
    if compression is None:
        return x
    if compression == "cbrt":
        return jnp.cbrt(x + 1e-3)
    return jnp.log(x + 1e-3)


def _reflected(bsdf: AbstractBSDF, wi, wo) -> Float[Array, "n 3"]:
    """`f(wi, wo) cos θ_i` over the pairs."""
    return jax.vmap(bsdf.eval)(wi, wo) * wi[:, 2:3]


def fit_brdf(
    model,
    measured: AbstractBSDF,
    *,
    compression: str | None = None,
    n_theta: int = 16,
    n_phi: int = 32,
    constraints=None,
    max_steps: int = 100,
    rtol: float = 1e-6,
    atol: float = 1e-8,
) -> FitResult:
    r"""Fit an analytic BRDF to a measured one in BRDF space (Levenberg-Marquardt).

    Minimizes, over the pairs of `brdf_directions` with weights `q`,

        (1/3n) Σ_pairs q Σ_rgb [c(f_model(wi, wo) cos θ_i) - c(f_measured(wi, wo) cos θ_i)]²

    with the compression `c` (identity by default), the classic fit of analytic models
    to measured data (e.g. Ngan et al. 2005, "Experimental analysis of BRDF models").

    - **Why `cos θ_i`**: `f cos θ_i` is what the reflection equation integrates and
      what a gonioreflectometer measures; weighting by it makes the error that of
      reflected radiance, and removes Phong's `1 / cos θ_i` blow-up at grazing
      incidence (grazing data, the least reliable, count least).
    - **Why `q = sin θ_i sin θ_o`**: the sum is then a midpoint rule of the integral
      over `dω_i dω_o`, independent of the grid.
    - **Compression**: without it the squared error is dominated by the specular peak
      (values `~ ks (r + 1) / 2π`, tens of times the diffuse `kd / π`), which is right
      when the peak is what renders show; `"cbrt"` (cube root, the lightness curve of
      CIE L*) or `"log"` balance the peak against the diffuse tail, better for a model
      that cannot match both exactly. For data from the model's own family, every
      choice has the same minimizer.

    **Arguments:**

    - `model`: the initial guess, a BSDF such as `Phong(kd, ks, exponent)` or
      `BlinnPhong(...)`, or its class (then `kd = ks = 0.3`, `exponent = 10`).
    - `measured`: the BRDF to approximate: a `Measured` table, or any BSDF.
    - `compression`: `None`, `"cbrt"` or `"log"` (above).
    - `n_theta`, `n_phi`: the direction grid (`brdf_directions`).
    - `constraints`: default `bsdf_constraints(model)`: `kd`, `ks` in (0, 1), the
      exponent on a log scale.
    - `max_steps`, `rtol`, `atol`: as in `fit`.

    **Returns:**

    A `FitResult` whose `params` is the fitted BSDF (the class of `model`).
    """
    if isinstance(model, type):
        model = model(kd=0.3, ks=0.3, exponent=10.0)
    if not isinstance(model, AbstractBSDF) or not isinstance(measured, AbstractBSDF):
        raise TypeError(
            "`model` must be a BSDF (or a BSDF class) and `measured` a BSDF; got "
            f"{type(model).__name__} and {type(measured).__name__}."
        )
    if compression not in _COMPRESSIONS:
        raise ValueError(f"`compression` must be one of {_COMPRESSIONS}, got {compression!r}.")
    wi, wo, q = brdf_directions(n_theta, n_phi)
    sqrt_q = jnp.sqrt(q)[:, None]

    def values(bsdf, _key=None):
        return sqrt_q * _compress(_reflected(bsdf, wi, wo), compression)

    target = jax.jit(values)(measured)
    return fit(
        values,
        model,
        target,
        key=jax.random.key(0),  # unused: BRDF values are deterministic
        method="levenberg_marquardt",
        constraints=bsdf_constraints(model) if constraints is None else constraints,
        max_steps=max_steps,
        rtol=rtol,
        atol=atol,
    )

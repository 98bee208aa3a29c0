r"""Inverse rendering: image losses, an unbiased stochastic gradient, constraints, fitting.

A *fit* finds parameters `θ` (albedos, Phong `kd`, `ks`, exponents, ...) whose render
`I(θ)` matches a target image `T`. Everything here works for any
`image_fn(params, key) -> image`; in practice, with the parameters by name
(`mcrender.parameters`),

    image_fn = lambda p, key: mcrender.render(parameters.set(scene, p), integrator,
                                              spp=16, key=key)

(`render` is differentiable when called under a trace: `jax.grad`, `jax.jvp`, `jax.jit`;
`fit` takes its `RenderResult` or its `.image`).

**Three objectives.** A Monte Carlo render is a random function `I(θ, ξ)` of the random
numbers `ξ` (the key).

- *Decorrelated least squares* (`fit`'s default, `"gauss_newton"`): a fresh pair of
  independent renders every step, each one's Jacobian against the other's residual.
  The expected step vanishes where `E I(θ) = T`: no bias; the answer carries the noise
  of the last step (or of the average of the last few: `rtol`), which `fit` reports.
- *Common random numbers*: fix the key. `θ -> I(θ, ξ0)` is then a deterministic
  function (smooth in the material parameters once `Scene.with_frozen_sampling()`
  fixes the sampled directions), and least squares (`"fixed_key_levenberg_marquardt"`,
  `"fixed_key_gauss_newton"`) or BFGS solve `min_θ ||I(θ, ξ0) - T||²` to convergence.
  Its minimizer carries the noise of that one render: a fluctuation of order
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

**Constraints by reparametrization.** The optimistix solvers and Adam work on
unconstrained `u` (the decorrelated methods step on `x` and fall back to `u` at the
domain's edge); each parameter leaf is `x = c.forward(u)` for its constraint `c`: `unit_interval`
(`sigmoid`, for albedos in (0, 1)), `positive` (`softplus`), `log_positive` (`exp`,
for Phong exponents, whose natural scale is relative), or none.

Public: the losses `l2`, `relative_l2`, `decorrelated_l2`; the constraints
`UnitInterval`, `Positive`, `LogPositive`, `Unconstrained` and their instances
`unit_interval`, `positive`, `log_positive`, `unconstrained`; `bsdf_constraints`; `fit`, its
`METHODS` and `FitResult`; the BRDF-space fit `fit_brdf` with its direction grid `brdf_directions`.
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
from mcrender._xla import filter_jit, jit
from mcrender.bsdf.base import AbstractBSDF
from mcrender.render import RenderResult, compile_seconds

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

METHODS = (
    "gauss_newton",
    "levenberg_marquardt",
    "fixed_key_gauss_newton",
    "fixed_key_levenberg_marquardt",
    "bfgs",
    "adam",
)
"""The methods of `fit`: decorrelated least squares (fresh keys, unbiased; the default),
least squares and BFGS on a fixed key (optimistix), and stochastic Adam."""

DECORRELATED_METHODS = ("gauss_newton", "levenberg_marquardt")
"""The least-squares methods whose Jacobian and residual come from independent renders."""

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


def _loss_weight(loss: str, target: np.ndarray, eps: float) -> np.ndarray | None:
    """The per-pixel weight `w` of the loss: none for `l2`, `1 / (T² + eps)` for relative."""
    return None if loss == "l2" else (1.0 / (np.square(target) + eps)).astype(np.float32)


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

DOMAIN_CONSTRAINTS = {
    "reflectance": unit_interval,
    "exponent": log_positive,
    "scale": positive,
    "ior": positive,
}
"""The natural constraint of each BSDF parameter domain (`AbstractBSDF.parameter_domains`)."""


def bsdf_constraints(bsdf: AbstractBSDF):
    """The natural constraints of a BSDF's parameters, as a pytree prefix of `bsdf`.

    Read from the model's own `parameter_domains` (`DOMAIN_CONSTRAINTS`): reflectances
    (`albedo`, `kd`, `ks`, a mirror's `reflectance`) in (0, 1) (`unit_interval`),
    exponents on a log scale (`log_positive`), scales and indices of refraction positive
    (`positive`); other fields unconstrained.

    **Arguments:**

    - `bsdf`: e.g. `Lambert(...)`, `Phong(...)`, `BlinnPhong(...)`.

    **Returns:**

    A pytree of the structure of `bsdf` whose leaves are constraints or `None`, to pass
    as `fit(..., constraints=...)` (or as part of a larger constraints pytree).
    """
    skeleton = jtu.tree_map(lambda _: None, bsdf)
    domains = {
        name: domain
        for name, domain in type(bsdf).parameter_domains.items()
        if eqx.is_array(getattr(bsdf, name, None))
    }
    if not domains:
        return skeleton
    return eqx.tree_at(
        lambda b: tuple(getattr(b, n) for n in domains),
        skeleton,
        tuple(DOMAIN_CONSTRAINTS[d] for d in domains.values()),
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

    def from_flat(self, x: np.ndarray, shapes: tuple[tuple[int, ...], ...]):
        """The parameters whose leaves, raveled and concatenated, are `x` (host, float32)."""
        sizes = np.cumsum([math.prod(s) for s in shapes])[:-1]
        parts = np.split(np.asarray(x, np.float32), sizes)
        leaves = [jnp.asarray(v.reshape(s)) for v, s in zip(parts, shapes, strict=True)]
        return eqx.combine(jtu.tree_unflatten(self.treedef, leaves), self.static)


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
    """Split `params0` into float arrays and the rest; check them: `(parametrization, start)`.

    `start` is the pytree of the float arrays (`parametrization.to_unconstrained(start)`
    is the solvers' start in `u`).
    """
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
    return _Parametrization(tuple(per_leaf), treedef, static), dynamic


def _image_of(out):
    """The image of an `image_fn` output: the array itself, or a `RenderResult`'s `.image`."""
    return out.image if isinstance(out, RenderResult) else out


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
    return target  # `image_fn`'s output is checked where the methods trace it


def _checked_image(out, target) -> Array:
    """`_check_image`, then the image of `out`."""
    _check_image(out, target)
    return _image_of(out)


def _check_image(out, target, *, need_variance: bool = False) -> None:
    """Trace-time checks of `image_fn`'s output (an abstract value or a tracer)."""
    image = _image_of(out)
    if not isinstance(image, jax.ShapeDtypeStruct | jax.Array):
        raise TypeError(
            "`image_fn(params, key)` must return one array (e.g. `render(...).image`) or a "
            f"`RenderResult`, got {type(out).__name__}."
        )
    if image.shape != target.shape:
        raise ValueError(
            f"`target` has shape {target.shape} but `image_fn` returns images of shape "
            f"{image.shape}."
        )
    if need_variance and not isinstance(out, RenderResult):
        raise TypeError(
            "`pixel_weight='inverse_variance'` needs the per-pixel variance: let `image_fn` "
            f"return the `RenderResult` of `render` (not its `.image`); got {type(out).__name__}."
        )


# --------------------------------------------------------------------------- fitting


class FitResult(eqx.Module):
    """The outcome of `fit` / `fit_brdf`.

    **Fields:**

    - `params`: the fitted parameters (constrained, the structure of `params0`).
    - `loss`: `(num_steps + 1,)` the loss at each iterate of `history`. Decorrelated
      Gauss-Newton and Levenberg-Marquardt: the unbiased two-render estimate
      `(1/n) Σ w (I_a - T)(I_b - T)` at that iterate (fresh keys: noisy, may dip below 0;
      inverse-variance weights not included); fixed-key methods: the deterministic
      objective; `adam`: the unbiased estimate of `decorrelated_l2` with that step's key.
    - `history`: the parameters at the iterates: `params0`, then the point after every
      step (`history[k]` after `k` steps), the structure of `params` with a leading axis
      of length `num_steps + 1` on every leaf (numpy).
    - `num_steps`: the steps taken (Gauss-Newton and Levenberg-Marquardt: each renders
      and linearizes twice; fixed-key least squares: one evaluation with its Jacobian;
      BFGS: one with its gradient; Adam: two renders).
    - `seconds`: wall time of the whole fit, compilation included.
    - `compile_seconds`: the part of `seconds` JAX spent tracing and compiling.
    - `method`: the method's name.
    - `converged`: whether the method's termination test passed (`False` for `adam`,
      which runs `max_steps` steps).
    - `message`: why it stopped, in words.
    - `stderr`: decorrelated methods: the standard error of every parameter at the
      last step (the noise of one step's estimate, the structure of `params`);
      `None` for the others.
    """

    params: Any
    loss: np.ndarray
    history: Any
    num_steps: int
    seconds: float
    method: str
    converged: bool
    message: str
    compile_seconds: float = 0.0
    stderr: Any = None


def _stack(history: list):
    return jtu.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *history)


def fit(
    image_fn: Callable[[Any, PRNGKey], Array],
    params0,
    target: Float[Array, "..."],
    *,
    key: PRNGKey,
    method: str = "gauss_newton",
    loss: str = "l2",
    eps: float = 1e-2,
    pixel_weight: Float[Array, "..."] | str | None = None,
    constraints=None,
    max_steps: int = 100,
    rtol: float | None = None,
    atol: float | None = None,
    learning_rate: float | Callable[[int], float] = 0.05,
    jac: str = "fwd",
    decorrelate: bool = False,
    damping: float | None = None,
    callback: Callable[[int, Any, float], None] | None = None,
) -> FitResult:
    r"""Fit `params` so that `image_fn(params, key)` matches `target`.

    The objective is the `loss` between the expected render and the target,
    `L(θ) = (1/n) Σ_p w_p (E[I_p(θ)] - T_p)²` with `w = 1` (`l2`) or
    `w = 1 / (T² + eps)` (`relative_l2`), times `pixel_weight` where given. Methods:

    - `"gauss_newton"` (the default) and `"levenberg_marquardt"`: **decorrelated**
      least squares, below. Unbiased: no regression dilution.
    - `"fixed_key_gauss_newton"`, `"fixed_key_levenberg_marquardt"` (optimistix): least
      squares on one *fixed* `key` (common random numbers: a deterministic objective;
      for a deterministic `image_fn`, such as `fit_brdf`'s, the methods of choice),
      Jacobians by forward mode (`jac="fwd"`; `"bwd"` for reverse mode). Biased for a
      Monte Carlo render (warning below). optimistix damps with `λ I`, not Marquardt's
      `λ diag(JᵀJ)`.
    - `"bfgs"` (optimistix): quasi-Newton minimization of the loss on the fixed key;
      with `decorrelate=True`, of `(1/n) Σ w (I(θ, k_a) - T)(I(θ, k_b) - T)` with the
      two fixed keys `k_a, k_b = split(key)` instead.
    - `"adam"`: stochastic gradient descent with Adam (Kingma & Ba 2015; `β1 = 0.9`,
      `β2 = 0.999`, `ε = 1e-8`) on `decorrelated_l2` with a fresh key per step
      (`jax.random.fold_in(key, step)`); `max_steps` steps, the last iterate returned.

    **Decorrelated Gauss-Newton.** Step `t` renders twice at `θ_t` with the independent
    keys `k_a, k_b = split(fold_in(key, t))` (fresh every step), each with its Jacobian
    `J = ∂I/∂θ` by forward mode (`jax.jvp`, one tangent per parameter, in one compiled
    program for both keys). With `W` the pixel weights and `r = I - T`, each render's
    Jacobian meets the *other* render's residual:

        Δ_a = -(J_aᵀ W J_a + λ D_a)⁻¹ J_aᵀ W r_b,    Δ_b likewise with a and b swapped,

    `θ_{t+1} = θ_t + (Δ_a + Δ_b) / 2` (`D = diag(JᵀWJ)`, Marquardt's scaling; `λ` is
    `damping`). What is unbiased, precisely:

    - the right-hand side: `E[J_aᵀ W r_b] = E[J]ᵀ W (E[I] - T) = ½ ∇L(θ)`, because the
      two renders are independent;
    - the step's expectation is a linear map of the expected residual:
      `E[Δ_a] = -E[(J_aᵀWJ_a + λD_a)⁻¹ J_aᵀ] W (E[I(θ)] - T)`, zero wherever the expected
      render matches the target. So the parameters that reproduce the target are a
      fixed point of the iteration in expectation: it converges to them, up to the
      noise of the last step. (The step itself is not an unbiased Newton step: the
      inverse of a noisy matrix is biased. That changes its length, not where it
      stops.)

    One render used for both (`J_aᵀ W r_a`: what a fixed-key Gauss-Newton does) has the
    expectation `½∇L + Σ_p w_p Cov(∂I_p, I_p)`, not zero at the answer: an albedo's
    pixels `I = ρ X` have `Cov = Var(I) / ρ`, so the fixed point is pulled towards
    smaller albedos by `≈ 1 / (1 + CV²)` (regression dilution; warning below).

    Parameters are reparametrized by `constraints` (module docstring), but the step is
    taken on the parameters `x` themselves (renders are nearly linear in albedos and
    exactly linear in emission: Gauss-Newton is then nearly Newton); a component whose
    step would leave its constraint's domain takes the step linearized in `u` instead,
    `u + Δ / x'(u)`, which cannot leave it.

    `pixel_weight="inverse_variance"` weights every pixel and channel of render `a` by
    `1 / (σ²_a + 0.01 median σ²_a)`, `σ²_a` the variance of its mean from the render's
    own samples (`image_fn` must return the `RenderResult`), and likewise for `b`: the
    least-noise weighting (pixels that see an emitter's edge, whose noise dwarfs the
    rest, count little). The weights of `Δ_a` come from render `a`, as its Jacobian
    does, so they are independent of the residual `r_b` and the step's expectation is
    still zero where the expected render matches the target.

    **Stopping.** Every step comes with its covariance, estimated from the per-pixel
    terms of `J_aᵀ W r_b` (pixels are independent): `C = ¼ Σ_k H_k⁻¹ S_k H_k⁻¹` with
    `S_a = Σ_p (J_{a,p}ᵀ W r_{b,p})(J_{a,p}ᵀ W r_{b,p})ᵀ`. At the answer the step is pure
    noise and `Δᵀ C⁻¹ Δ` averages `P` (the number of parameters); at a Mahalanobis
    distance `d` from it, `P + d²`. The fit stops (`converged`) at the first iterate
    whose step has `Δᵀ C⁻¹ Δ <= 2P`: closer than about one standard error per
    parameter, where more steps only trade one draw of the noise for another.
    `FitResult.stderr` holds `sqrt(diag C)` of that step. Asked for a smaller standard
    error (`rtol`, `atol`), the fit goes on averaging (below).

    **Levenberg-Marquardt** (`"levenberg_marquardt"`) adapts `λ` (starting at `damping`,
    default `1e-2`): a step after which the loss estimate rose by more than twice its
    standard error is undone (the previous point is stepped from again with `4λ`, from
    its stored linearization, without rendering); otherwise `λ` shrinks by 3 where the
    decrease was more than 3/4 of the predicted one and grows by 2 where it was less
    than 1/4 (both judged only where the predicted decrease exceeds twice the noise).
    Gauss-Newton keeps `λ = damping` (default 0): full steps.

    !!! warning "The fixed-key bias"

        A fixed-key objective averages to `E ||I(θ, ξ) - T||² = ||E I(θ) - T||² +
        Σ_p Var I_p(θ)`, and the variance grows with the parameters that scale the
        image: for an albedo, `I = ρ X` and the least-squares `ρ̂ = Σ X T / Σ X²` is
        pulled *down* by the factor `≈ 1 / (1 + CV²)`, `CV` the pixels' relative
        standard error (regression dilution); coupled parameters can be biased either
        way (-13 % to +32 % at 16 spp in one Cornell box fit). It shrinks as `1 / spp`,
        and cannot be averaged away by restarts. The decorrelated methods, BFGS with
        `decorrelate=True`, and Adam have no such bias, only noise.

    !!! tip "Fixed keys and sampling"

        With a fixed key, BSDF sampling that depends on the parameters (Phong lobes,
        the lobe choice) makes `θ -> I(θ, key)` piecewise smooth, and its autodiff
        derivative is an unbiased estimate rather than its exact derivative. For the
        fixed-key methods render a scene with `Scene.with_frozen_sampling()` (sampling
        fixed at the start guess): the objective is then smooth and the Jacobian exact.
        The decorrelated methods need no freezing (fresh keys every step; the gradient
        of a render is unbiased either way).

    **Arguments:**

    - `image_fn`: `image_fn(params, key) -> image`, a jax array the shape of `target`,
      or the `RenderResult` of `mcrender.render` (its `image` is used). Forward-mode
      differentiable for the least-squares methods (`PathTracer(adjoint="autodiff")`).
    - `params0`: the start (any pytree; its float arrays and Python floats are the
      parameters, other leaves are held fixed), e.g. `mcrender.parameters.values(...)`.
      Finite and inside the constraints.
    - `target`: the target image.
    - `key`: a `jax.random` key: the seed of the per-step keys (decorrelated methods,
      `adam`), or the fixed key (fixed-key methods, `bfgs`).
    - `method`: one of `METHODS`.
    - `loss`: `"l2"` or `"relative_l2"` (with `eps`).
    - `pixel_weight`: optional nonnegative weights broadcastable to the image, which
      multiply the loss's terms (e.g. a mask `(H, W, 1)` leaving out pixels that see an
      emitter); or `"inverse_variance"` (decorrelated methods; above).
    - `constraints`: a pytree prefix of `params0` with `AbstractConstraint` or `None`
      leaves (a constraint applies to every leaf below it); `None`: unconstrained.
    - `max_steps`: the most steps.
    - `rtol`, `atol`: decorrelated methods: the standard error asked of the result
      (default: none, stop at the first step within its noise): once a step is within
      its noise, further steps are averaged in (stochastic approximation,
      `x += Δ / (m + 1)` after `m` estimates: the standard error falls as `1 / sqrt(m)`)
      until every parameter's is at most `atol + rtol |x|`. Fixed-key methods and BFGS:
      optimistix's Cauchy termination (both the step in `u` and the change of the
      residuals, or of the loss for BFGS, below `atol + rtol |·|`; default `1e-5`,
      `1e-7`).
    - `learning_rate`: Adam's step size, a float or a function of the step index.
    - `jac`: `"fwd"` or `"bwd"` Jacobians for the fixed-key least-squares methods.
    - `decorrelate`: `"bfgs"` only: minimize the two-render product above.
    - `damping`: the decorrelated methods' Marquardt `λ` (Gauss-Newton: fixed, default
      0; Levenberg-Marquardt: its start, default `1e-2`).
    - `callback`: `callback(step, params, loss)` after every step (host values: the
      iterate the step started from and its loss).

    **Returns:**

    A `FitResult` (fitted parameters, loss and parameter history, steps, seconds).

    **Raises:**

    `ValueError` for an unknown `method` or `loss`, a non-finite or out-of-domain
    `params0`, non-finite `target`, a `target` whose shape differs from the image's,
    `constraints` that do not match `params0`, `decorrelate` with another method than
    `"bfgs"`, `damping` outside the decorrelated methods or negative,
    `"inverse_variance"` with other methods; `TypeError` if `image_fn` returns neither
    an array nor a `RenderResult` (or no `RenderResult` where the variance is needed).
    """
    start, compiled_before = time.perf_counter(), compile_seconds()
    target = _check_inputs(image_fn, params0, target, key, method, loss)
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"`max_steps` must be a positive int, got {max_steps!r}.")
    if jac not in ("fwd", "bwd"):
        raise ValueError(f"`jac` must be 'fwd' or 'bwd', got {jac!r}.")
    if decorrelate and method != "bfgs":
        raise ValueError(
            "`decorrelate=True` needs `method='bfgs'`: the least-squares methods cannot take "
            "the two-render product (not a sum of squares; 'gauss_newton' and "
            "'levenberg_marquardt' decorrelate by construction), and 'adam' always does."
        )
    decorrelated = method in DECORRELATED_METHODS
    if damping is not None and not (decorrelated and damping >= 0):
        raise ValueError(
            f"`damping` (Marquardt's λ) must be a number >= 0 and is for 'gauss_newton' and "
            f"'levenberg_marquardt' only; got {damping!r} with method {method!r}."
        )
    inverse_variance = isinstance(pixel_weight, str)
    if inverse_variance and not (pixel_weight == "inverse_variance" and decorrelated):
        raise ValueError(
            "`pixel_weight` must be an array, None, or 'inverse_variance' (for 'gauss_newton' "
            f"and 'levenberg_marquardt'); got {pixel_weight!r} with method {method!r}."
        )
    parametrization, start_params = _parametrize(params0, constraints)
    weight = _loss_weight(loss, np.asarray(target), eps)
    if pixel_weight is not None and not inverse_variance:
        pixel_weight = np.broadcast_to(np.asarray(pixel_weight, np.float32), target.shape)
        if not np.all(pixel_weight >= 0):
            raise ValueError("`pixel_weight` must be nonnegative (and finite).")
        weight = pixel_weight if weight is None else weight * pixel_weight
    weight = None if weight is None else jnp.asarray(weight)
    tolerance = None
    if rtol is not None or atol is not None:
        r, a = (0.0 if v is None else float(v) for v in (rtol, atol))
        tolerance = lambda x: a + r * np.abs(x)  # noqa: E731
    options = dict(
        max_steps=max_steps,
        rtol=1e-5 if rtol is None else rtol,
        atol=1e-7 if atol is None else atol,
        tolerance=tolerance,
        lr=learning_rate,
        jac=jac,
        decorrelate=decorrelate,
        damping=damping,
        inverse_variance=inverse_variance,
    )
    run = {"adam": _run_adam, "bfgs": _run_optimistix}.get(method)
    if run is None:
        run = _run_decorrelated if decorrelated else _run_optimistix
    if run is not _run_decorrelated:
        start_params = parametrization.to_unconstrained(start_params)
    params, losses, history, converged, message, stderr = run(
        image_fn, parametrization, start_params, target, weight, key, method, options, callback
    )
    return FitResult(
        params=params,
        loss=np.asarray(losses, np.float64),
        history=_stack(history),
        num_steps=len(history) - 1,
        seconds=time.perf_counter() - start,
        method=method,
        converged=converged,
        message=message,
        compile_seconds=compile_seconds() - compiled_before,
        stderr=stderr,
    )


# --------------------------------------------------------------------------- decorrelated


_VARIANCE_FLOOR = 1e-2
"""Inverse-variance weights are `1 / (σ² + 0.01 median σ²)`: finite for noiseless pixels
(the mean instead of the median where most pixels are noiseless)."""

_LM_DAMPING = 1e-2
"""The decorrelated Levenberg-Marquardt's starting `λ`."""


class _Linearization(eqx.Module):
    """What a decorrelated step needs from the two renders `k = a, b` at one point.

    `normal[k] = J_kᵀ W_k J_k`, `gradient[k] = J_kᵀ W_k r_other` (`½∇` of the loss),
    `noise[k] = Σ_p c_p c_pᵀ` over the per-pixel terms `c_p` of `gradient[k]`; `loss`
    the two-render estimate with the fixed weights, `loss_variance` its variance
    estimated from its per-pixel terms.
    """

    normal: Float[Array, "2 p p"]
    gradient: Float[Array, "2 p"]
    noise: Float[Array, "2 p p"]
    loss: Scalar
    loss_variance: Scalar


def _unravel(z: Array, shapes: tuple[tuple[int, ...], ...]) -> list[Array]:
    """The flat vector `z` cut into arrays of `shapes`."""
    sizes = [math.prod(s) for s in shapes]
    cuts = np.cumsum(sizes)[:-1].tolist()
    return [part.reshape(s) for part, s in zip(jnp.split(z, cuts), shapes, strict=True)]


def _renders_with_jacobians(image_fn, treedef, static, leaves, keys, target, inverse_variance):
    """Per key: the image `(H, W, 3)`, its Jacobian `(P, H, W, 3)` and its mean's variance.

    One forward-mode pass per key with the `P` unit tangents batched (`jax.jvp` under
    `vmap`, as `jax.jacfwd`), the keys one after another in a `lax.map`: one compiled
    render program. (Batching the keys too traced the render 0.8 s longer, a third of
    the trace, for no faster run: one key's render is already a batch of every sample.)
    """
    shapes = tuple(leaf.shape for leaf in leaves)
    z0 = jnp.concatenate([jnp.ravel(leaf) for leaf in leaves])

    def render(z, key):
        params = eqx.combine(jtu.tree_unflatten(treedef, _unravel(z, shapes)), static)
        out = image_fn(params, key)
        _check_image(out, target, need_variance=inverse_variance)
        variance = out.variance / out.spp if inverse_variance else jnp.zeros(())
        return _image_of(out), jax.lax.stop_gradient(variance)

    def linearize(key):
        def tangent(t):
            return jax.jvp(lambda z: render(z, key), (z0,), (t,), has_aux=True)

        basis = jnp.eye(z0.size, dtype=z0.dtype)
        image, jacobian, variance = jax.vmap(tangent, out_axes=(None, 0, None))(basis)
        return image, jacobian, variance

    return jax.lax.map(linearize, keys)


def _linearization(image_fn, treedef, static, leaves, key, step, target, weight, inverse_variance):
    """`_Linearization` of the renders with `split(fold_in(key, step))` at `leaves` (jitted)."""
    keys = jax.random.split(jax.random.fold_in(key, step))
    images, jacobians, variances = _renders_with_jacobians(
        image_fn, treedef, static, leaves, keys, target, inverse_variance
    )
    n = target.size
    base = jnp.ones_like(target) if weight is None else weight
    residuals = images - target[None]  # (2, H, W, 3)
    # The last axis holds a pixel's channels (one sample's RGB: correlated), if any.
    channels = target.shape[-1] if target.ndim >= 2 else 1

    def weights(variance):
        if not inverse_variance:
            return base
        typical = jnp.median(variance)
        typical = jnp.where(typical > 0, typical, jnp.mean(variance))  # mostly noiseless
        return base / (variance + jnp.maximum(_VARIANCE_FLOOR * typical, 1e-30))

    def half(k):
        w = weights(variances[k]) / n
        J = jacobians[k].reshape(jacobians.shape[1], -1)  # (P, m)
        wr = (w * residuals[1 - k]).reshape(1, -1)
        terms = (J * wr).reshape(J.shape[0], -1, channels)
        per_pixel = jnp.sum(terms, axis=-1)  # (P, pixels): a pixel's channels share paths
        normal = (J * w.reshape(1, -1)) @ J.T
        return normal, jnp.sum(per_pixel, axis=1), per_pixel @ per_pixel.T

    normal, gradient, noise = (jnp.stack(x) for x in zip(half(0), half(1), strict=True))
    products = jnp.sum((base / n) * residuals[0] * residuals[1], axis=-1)  # per pixel
    return _Linearization(
        normal=normal,
        gradient=gradient,
        noise=noise,
        loss=jnp.sum(products),
        loss_variance=jnp.sum(products * products),
    )


_linearize = filter_jit(_linearization)
"""One compiled program per `image_fn` and parameter structure, shared by every fit."""


def _damped_step(lin: _Linearization, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """`Δ = (Δ_a + Δ_b) / 2` with `Δ_k = -(H_k + λ D_k)⁻¹ g_k`, and its covariance `C`."""
    steps, covariances = [], []
    for k in range(2):
        H = np.asarray(lin.normal[k], np.float64)
        A = H + damping * np.diag(np.diag(H))
        A_inv = np.linalg.pinv(A)
        steps.append(-A_inv @ np.asarray(lin.gradient[k], np.float64))
        covariances.append(A_inv @ np.asarray(lin.noise[k], np.float64) @ A_inv)
    return 0.5 * (steps[0] + steps[1]), 0.25 * (covariances[0] + covariances[1])


def _predicted_decrease(lin: _Linearization, step: np.ndarray) -> float:
    """`-(2 gᵀΔ + ΔᵀHΔ)`: the decrease of the loss the linearization predicts for `Δ`."""
    g = np.mean(np.asarray(lin.gradient, np.float64), axis=0)
    H = np.mean(np.asarray(lin.normal, np.float64), axis=0)
    return float(-(2.0 * g @ step + step @ H @ step))


def _noise_statistic(step: np.ndarray, covariance: np.ndarray) -> float:
    """`Δᵀ C⁻¹ Δ`: `P` on average where the step is pure noise."""
    return float(step @ np.linalg.pinv(covariance) @ step)


def _feasible_step(x: np.ndarray, step: np.ndarray, constraints, shapes) -> np.ndarray:
    """`x + Δ` where it stays in the domain; elsewhere the step linearized in `u`.

    A component whose step would leave its constraint's domain takes
    `u + Δ / x'(u)` instead (`x = forward(u)`): the step Gauss-Newton takes in `u`, which
    agrees with `Δ` to first order and cannot leave (an albedo heading below 0 goes to
    `sigmoid(logit x + Δ / (x (1 - x)))`).
    """
    trial = (x + step).astype(np.float32)
    out, start = trial.astype(np.float64), 0
    for c, shape in zip(constraints, shapes, strict=True):
        part = slice(start, start + math.prod(shape))
        start = part.stop
        outside = ~np.asarray(c.contains(trial[part]), bool)
        if not np.any(outside):
            continue
        u = c.inverse(jnp.asarray(x[part], jnp.float32))
        slope = jax.jvp(c.forward, (u,), (jnp.ones_like(u),))[1]
        linearized = np.asarray(c.forward(u + jnp.asarray(step[part], jnp.float32) / slope))
        out[part] = np.where(outside, linearized, out[part])
    return out


def _run_decorrelated(image_fn, parametrization, x0, target, weight, key, method, opts, callback):
    """Decorrelated Gauss-Newton / Levenberg-Marquardt (`fit`'s docstring), driven on the host.

    The state is the flat vector `x` of the constrained parameters (float64). Every
    evaluation is one call of one compiled program (`_linearize`: both renders and their
    Jacobians at `x`, with the keys of call `t`), and the `P x P` systems are solved in
    numpy. The history holds the evaluated, accepted iterates; at most `max_steps` moves.
    """
    adaptive = method == "levenberg_marquardt"
    damping = opts["damping"]
    damping = (_LM_DAMPING if adaptive else 0.0) if damping is None else float(damping)
    leaves0 = jtu.tree_leaves(x0)
    shapes = tuple(leaf.shape for leaf in leaves0)
    x = np.concatenate([np.ravel(np.asarray(leaf, np.float64)) for leaf in leaves0])
    constraints = parametrization.constraints

    def linearize(x, t):
        leaves = jtu.tree_leaves(parametrization.from_flat(x, shapes))
        static = (image_fn, parametrization.treedef, parametrization.static)
        step = np.int32(t)
        lin = _linearize(*static, leaves, key, step, target, weight, opts["inverse_variance"])
        return jax.tree.map(np.asarray, lin)  # host arrays: no eager device ops below

    tolerance = opts["tolerance"]  # None: stop at the first step within its noise
    history, losses, previous = [], [], None  # previous: (linearization, predicted decrease)
    converged, message, sd = False, f"max_steps ({opts['max_steps']}) reached", None
    averaged = 0  # estimates averaged into x since the Gauss-Newton phase ended (0: in it)
    for t in range(opts["max_steps"] + 1):
        lin = linearize(x, t)
        loss = float(lin.loss)
        if not (np.isfinite(loss) and np.all(np.isfinite(lin.normal))):
            message = "diverged: the renders or their Jacobians are not finite"
            break
        if adaptive and previous is not None and not averaged:
            verdict, damping = _levenberg_marquardt_verdict(previous, lin, damping)
            if verdict == "reject":  # step again from the last accepted point, more damped
                step, _ = _damped_step(previous[0], damping)
                x = _feasible_step(history[-1], step, constraints, shapes)
                previous = (previous[0], _predicted_decrease(previous[0], step))
                continue
        history.append(x)
        losses.append(loss)
        if callback is not None:
            callback(len(history) - 1, parametrization.from_flat(x, shapes), loss)
        step, covariance = _damped_step(lin, damping)
        if not averaged and _noise_statistic(step, covariance) <= 2.0 * step.size:
            averaged = 1  # x is one estimate of the answer (the last full step's)
            message = "converged: the step is within its noise (Δᵀ C⁻¹ Δ <= 2P)"
        sd = np.sqrt(np.maximum(np.diag(covariance), 0.0) / max(averaged, 1))
        if averaged and (tolerance is None or np.all(sd <= tolerance(x))):
            converged = True
            if tolerance is not None:
                message += f", then {averaged} estimates averaged to the standard error asked"
            break
        if t == opts["max_steps"]:
            if averaged:
                message = (
                    f"max_steps ({opts['max_steps']}) reached while averaging ({averaged} "
                    "estimates; the standard error asked is not reached)"
                )
            break
        previous = (lin, _predicted_decrease(lin, step))
        if averaged:  # x + Δ is one more estimate: x becomes the mean of averaged + 1
            averaged += 1
            x = _feasible_step(x, step / averaged, constraints, shapes)
        else:
            x = _feasible_step(x, step, constraints, shapes)
    if not history:  # diverged at the start
        history, losses = [x], [loss]
    params = [parametrization.from_flat(h, shapes) for h in history]
    stderr = None if sd is None else parametrization.from_flat(sd, shapes)
    return params[-1], losses, params, converged, message, stderr


def _levenberg_marquardt_verdict(previous, lin: _Linearization, damping: float):
    """`("reject" | "accept", new λ)` for the step into the point `lin` was rendered at.

    The actual decrease of the loss estimate against the predicted one, judged only
    beyond twice the noise of the two independent estimates.
    """
    lin_prev, predicted = previous
    actual = float(lin_prev.loss) - float(lin.loss)
    noise = math.sqrt(float(lin_prev.loss_variance) + float(lin.loss_variance))
    if actual < -2.0 * noise:
        return "reject", max(4.0 * damping, 1e-3)
    if abs(predicted) > 2.0 * noise:
        ratio = actual / predicted
        if ratio > 0.75:
            damping = damping / 3.0
        elif ratio < 0.25:
            damping = damping * 2.0
    return "accept", damping


# --------------------------------------------------------------------------- fixed key


def _solver(method: str, rtol: float, atol: float):
    if method == "fixed_key_levenberg_marquardt":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if method == "fixed_key_gauss_newton":
        return optx.GaussNewton(rtol=rtol, atol=atol)
    return optx.BFGS(rtol=rtol, atol=atol)


def _run_optimistix(image_fn, parametrization, u0, target, weight, key, method, opts, callback):
    """Drive an optimistix solver step by step (`init`, jitted `step` and `terminate`).

    `fn(u, args) -> (out, loss)`: `out` the residuals (least squares) or the loss
    (BFGS); the loss rides along as aux. An optimistix `step` evaluates the objective at
    its trial point and returns the accepted point with the aux of the point it was
    given, so its first call only evaluates the start (it returns the start): that call
    is the initialization here, not a step, and `history[k]` is the point after `k`
    steps. A rejected trial step repeats the previous point.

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
                _weighted_residuals(_checked_image(image_fn(params, k), target), target, weight)
                for k in jax.random.split(key)
            )
            value = jnp.sum(r_a * r_b)
            return scale * value, value
        r = _weighted_residuals(_checked_image(image_fn(params, key), target), target, weight)
        value = jnp.sum(r * r)
        return (jnp.sqrt(scale) * r if least_squares else scale * value), value

    options = {"jac": opts["jac"]} if least_squares else {}
    tags = frozenset()
    step = filter_jit(lambda u, s, a: solver.step(fn, u, a, options, s, tags))
    terminate = filter_jit(lambda u, s, a: solver.terminate(fn, u, a, options, s, tags))

    args = (target, key, jnp.float32(1.0))
    f_struct, aux_struct = jax.eval_shape(fn, u0, args)
    # One state from one `init`: its jaxprs are static parts of `step`'s arguments, and a
    # second `init` would make new ones and compile `step` again.
    state0 = solver.init(fn, u0, args, options, f_struct, aux_struct, tags)
    _, _, loss0 = step(u0, state0, args)  # the start's loss sets the scale
    loss0 = float(loss0)
    args = (target, key, jnp.float32(1.0 / abs(loss0) if 0 < abs(loss0) < np.inf else 1.0))
    u, state, _ = step(u0, state0, args)  # evaluates the start; does not move
    history, losses = [], []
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
    u_final, state, final = step(u, state, args)  # the last point's loss (its aux)
    history.append(u)
    losses.append(float(final))
    successful = result == optx.RESULTS.successful
    converged = bool(done) and bool(successful)
    if converged:
        message = "converged (optimistix Cauchy termination)"
    elif not bool(successful):
        message = f"stopped: {optx.RESULTS[result]}"
    else:
        message = f"max_steps ({opts['max_steps']}) reached"
    if not (np.isfinite(losses[-1]) and _all_finite(u)):
        converged, message = False, "diverged: the parameters or the loss are not finite"
    params = [parametrization.to_params(h) for h in history]
    return params[-1], losses, params, converged, message, None


def _all_finite(tree) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jtu.tree_leaves(tree))


# --------------------------------------------------------------------------- Adam


def _run_adam(image_fn, parametrization, u0, target, weight, key, method, opts, callback):
    """Adam on `decorrelated_l2` with the key `fold_in(key, t)` at step `t`."""
    b1, b2, tiny = 0.9, 0.999, 1e-8
    lr = opts["lr"] if callable(opts["lr"]) else (lambda _, lr=opts["lr"]: lr)

    def surrogate(u, step_key):
        render = lambda v, k: _checked_image(image_fn(parametrization.to_params(v), k), target)  # noqa: E731
        return decorrelated_l2(render, u, target, step_key, weight=weight)

    @filter_jit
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
    # The last point's loss: one more step's value (the same program; its update is unused).
    t = opts["max_steps"]
    step_key = jax.random.fold_in(key, t)
    final = adam_step(u, m, v, jnp.float32(t + 1), step_key, jnp.float32(lr(t)))[-1]
    history.append(u)
    losses.append(float(final))
    finite = _all_finite(u) and np.isfinite(losses[-1])
    message = f"ran max_steps ({opts['max_steps']}) Adam steps" if finite else "diverged"
    params = [parametrization.to_params(h) for h in history]
    return params[-1], losses, params, False, message, None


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

    target = jit(values)(measured)
    return fit(
        values,
        model,
        target,
        key=jax.random.key(0),  # unused: BRDF values are deterministic
        method="fixed_key_levenberg_marquardt",
        constraints=bsdf_constraints(model) if constraints is None else constraints,
        max_steps=max_steps,
        rtol=rtol,
        atol=atol,
    )

r"""The generic Monte Carlo kit: estimators, their error, stratification, importance
sampling and Russian roulette.

An *estimator* here is a function `estimator(key, n) -> samples` returning `n`
independent samples of `f(X) / p(X)` with `X ~ p`; its mean estimates
`I = ∫ f(x) dx` without bias, and its error is `σ / √n` with
`σ² = Var[f(X)/p(X)]`. Everything below builds such functions or measures them.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from mcrender import rng
from mcrender._typing import Array, Float, PRNGKey
from mcrender._xla import jit

Estimator = Callable[[PRNGKey, int], Float[Array, "n ..."]]

__all__ = [
    "Estimate",
    "Estimator",
    "RunningStats",
    "convergence",
    "estimate",
    "importance_estimator",
    "russian_roulette",
    "stratified_1d",
    "stratified_2d",
    "stratified_estimator",
    "uniform_estimator",
    "with_russian_roulette",
]


# --- mean, variance, standard error ------------------------------------------------------------


class Estimate(eqx.Module):
    """The sample mean of an estimator with its sample variance and standard error.

    `mean = (1/n) Σ Y_i`, `variance = (1/(n-1)) Σ (Y_i - mean)²` (unbiased for
    `Var[Y]`), `stderr = √(variance / n)`.
    """

    mean: Float[Array, "..."]
    variance: Float[Array, "..."]
    count: int = eqx.field(static=True)

    @property
    def stderr(self) -> Float[Array, "..."]:
        return jnp.sqrt(self.variance / self.count)


def estimate(estimator: Estimator, key: PRNGKey, n: int) -> Estimate:
    """Draw `n` samples of `estimator` and summarize them (mean, variance, stderr)."""
    if n < 2:
        raise ValueError(f"`n` must be at least 2 to estimate a variance, got {n}.")
    y = estimator(key, n)
    return Estimate(mean=jnp.mean(y, axis=0), variance=jnp.var(y, axis=0, ddof=1), count=n)


class RunningStats(eqx.Module):
    """Welford's running mean and variance, mergeable across chunks and devices.

    `update` folds in a batch; `merge` combines two summaries with Chan et al.'s
    parallel formula `M2 = M2_a + M2_b + δ² n_a n_b / n`, so a sum over chunks
    equals the sum over the whole (up to rounding). Immutable: both return a new
    summary. Use float64 on the host (numpy arrays) when sample counts are high.
    """

    count: Float[Array, ""]
    mean: Float[Array, "..."]
    m2: Float[Array, "..."]

    @staticmethod
    def init(shape=(), dtype=jnp.float32) -> "RunningStats":
        """The empty summary for samples of `shape`."""
        zero = jnp.zeros(shape, dtype)
        return RunningStats(count=jnp.zeros((), dtype), mean=zero, m2=zero)

    @staticmethod
    def of(samples: Float[Array, "n ..."]) -> "RunningStats":
        """The summary of one batch (samples along axis 0)."""
        n = samples.shape[0]
        mean = jnp.mean(samples, axis=0)
        m2 = jnp.sum((samples - mean[None]) ** 2, axis=0)
        return RunningStats(count=jnp.asarray(n, mean.dtype), mean=mean, m2=m2)

    def merge(self, other: "RunningStats") -> "RunningStats":
        """Combine two summaries exactly (Chan, Golub and LeVeque 1979)."""
        n = self.count + other.count
        safe_n = jnp.where(n > 0, n, 1)
        delta = other.mean - self.mean
        mean = self.mean + delta * (other.count / safe_n)
        m2 = self.m2 + other.m2 + delta**2 * (self.count * other.count / safe_n)
        return RunningStats(count=n, mean=mean, m2=m2)

    def update(self, samples: Float[Array, "n ..."]) -> "RunningStats":
        """Fold a batch of samples (along axis 0) into the summary."""
        return self.merge(RunningStats.of(samples))

    @property
    def variance(self) -> Float[Array, "..."]:
        """The unbiased sample variance `M2 / (n - 1)` (NaN for fewer than two samples)."""
        return jnp.where(self.count > 1, self.m2 / jnp.maximum(self.count - 1, 1), jnp.nan)

    @property
    def stderr(self) -> Float[Array, "..."]:
        """The standard error of the mean, `√(variance / n)`."""
        return jnp.sqrt(self.variance / jnp.maximum(self.count, 1))


# --- building estimators ------------------------------------------------------------------------


def uniform_estimator(f: Callable, a: float = 0.0, b: float = 1.0) -> Estimator:
    r"""The crude estimator of `∫_a^b f(x) dx`: `X ~ U[a, b)`, `p = 1/(b-a)`, samples `(b-a) f(X)`.

    Unbiased; variance `(b-a) ∫ f² - I²`.
    """

    def estimator(key, n):
        u = rng.sample_uniforms(key, n, 1)[:, 0]
        return (b - a) * f(a + (b - a) * u)

    return estimator


def importance_estimator(
    f: Callable, sample: Callable, pdf: Callable, num_dims: int = 1
) -> Estimator:
    r"""The importance-sampling estimator `f(X) / p(X)` with `X = sample(u)`, `u ~ U[0,1)^d`.

    Unbiased wherever `p > 0` on the support of `f`; the variance
    `∫ f²/p - I²` vanishes when `p ∝ |f|`. Points with `p = 0` contribute 0.

    **Arguments:**

    - `f`: the integrand, batched over a leading axis.
    - `sample`: the warp `u -> x` from uniforms of shape `(n, num_dims)`
      (for `num_dims == 1`, of shape `(n,)`).
    - `pdf`: the density of `sample`'s output, batched.
    - `num_dims`: how many uniforms one sample consumes.
    """

    def estimator(key, n):
        u = rng.sample_uniforms(key, n, num_dims)
        x = sample(u[:, 0] if num_dims == 1 else u)
        p = pdf(x)
        return jnp.where(p > 0, f(x) / jnp.where(p > 0, p, 1.0), 0.0)

    return estimator


def stratified_1d(u: Float[Array, " n"]) -> Float[Array, " n"]:
    """Jittered 1D stratification: `x_i = (i + u_i) / n`, one point per stratum.

    Each `x_i` is uniform on `[i/n, (i+1)/n)`, so the mean of `f(x_i)` estimates
    `∫_0^1 f` without bias, with variance `O(n^-3)` for smooth `f` (vs `O(n^-1)`).
    """
    n = u.shape[0]
    return (jnp.arange(n, dtype=u.dtype) + u) / n


def stratified_2d(u: Float[Array, "nx*ny 2"], nx: int, ny: int) -> Float[Array, "nx*ny 2"]:
    """Jittered 2D stratification on an `nx × ny` grid: cell `(i, j)` gets `((i,j) + u)/(nx,ny)`.

    Cells are ordered row-major with `i` fastest; each point is uniform in its cell.
    """
    if u.shape != (nx * ny, 2):
        raise ValueError(f"`u` must have shape ({nx * ny}, 2) for a {nx}x{ny} grid, got {u.shape}.")
    i = jnp.arange(nx * ny) % nx
    j = jnp.arange(nx * ny) // nx
    x = (i.astype(u.dtype) + u[:, 0]) / nx
    y = (j.astype(u.dtype) + u[:, 1]) / ny
    return jnp.stack([x, y], axis=-1)


def stratified_estimator(f: Callable, a: float = 0.0, b: float = 1.0) -> Estimator:
    r"""Jittered-stratified estimator of `∫_a^b f`: the n samples are `(b-a) f(a + (b-a) x_i)`.

    The samples are *not* independent (one per stratum), so their sample
    variance does not measure the error of their mean; measure it over
    independent keys with `convergence`.
    """

    def estimator(key, n):
        x = stratified_1d(rng.sample_uniforms(key, n, 1)[:, 0])
        return (b - a) * f(a + (b - a) * x)

    return estimator


# --- Russian roulette ---------------------------------------------------------------------------


def russian_roulette(
    value: Float[Array, "..."], survival: Float[Array, "..."], u: Float[Array, "..."]
) -> Float[Array, "..."]:
    r"""Russian roulette: `value / q` with probability `q` (when `u < q`), else 0.

    `E = q · value/q + (1-q) · 0 = value`: unbiased for any `0 < q ≤ 1`, at the
    price of variance `value² (1-q)/q`. Where `q = 0` the result is 0.
    """
    live = u < survival
    return jnp.where(live, value / jnp.where(live, survival, 1.0), jnp.zeros_like(value))


def with_russian_roulette(estimator: Estimator, survival: float) -> Estimator:
    """Wrap an estimator: each sample survives with probability `survival` and is
    reweighted by `1/survival`, or is terminated to 0. Uses its own stream "roulette"."""
    if not 0.0 < survival <= 1.0:
        raise ValueError(f"`survival` must lie in (0, 1], got {survival}.")

    def wrapped(key, n):
        y = estimator(key, n)
        u = rng.sample_uniforms(rng.stream(key, "roulette"), n, 1)[:, 0]
        return russian_roulette(y, survival, u.reshape((n,) + (1,) * (y.ndim - 1)))

    return wrapped


# --- convergence ---------------------------------------------------------------------------------


def convergence(
    estimator: Estimator, key: PRNGKey, sample_counts, num_trials: int = 256
) -> dict[str, np.ndarray]:
    """The empirical error of an estimator's mean as a function of the sample count.

    For each `N` in `sample_counts`, `num_trials` estimates `Î_N = mean of N samples`
    are computed with independent keys (`fold_in(key, trial)`), and their
    empirical mean and variance across trials returned. For independent samples
    `Var[Î_N] = σ²/N`, a line of slope -1 on log-log axes; stratification does
    better. This works for estimators whose samples are correlated (stratified)
    because the variance is taken across independent trials.

    **Returns:**

    A dict of float64 numpy arrays: `N`, `mean`, `variance` (of `Î_N` over trials),
    `stderr` (of the trials' mean, `√(variance / num_trials)`).
    """
    keys = jax.random.split(key, num_trials)
    out = {"N": [], "mean": [], "variance": [], "stderr": []}
    for n in sample_counts:
        n = int(n)
        trial = jit(jax.vmap(lambda k, n=n: jnp.mean(estimator(k, n), axis=0)))
        values = np.asarray(trial(keys), dtype=np.float64)
        out["N"].append(n)
        out["mean"].append(values.mean(axis=0))
        out["variance"].append(values.var(axis=0, ddof=1))
        out["stderr"].append(np.sqrt(values.var(axis=0, ddof=1) / num_trials))
    return {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}

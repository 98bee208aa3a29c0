"""Statistical tests for samplers and estimators, and quadrature for normalization checks.

- `chi2_test`: Pearson's chi-square goodness of fit between a sampler's histogram and
  its pdf integrated over each cell (pbrt / Mitsuba style: low expected counts pooled,
  a failure cell for samples that failed, a Sidak-corrected significance level).
- `mean_test`: a z-test of a Monte Carlo estimate against a known mean, with the
  variance estimated from the samples themselves.
- `integrate_square`, `integrate_sphere`, `integrate_hemisphere`: composite
  Gauss-Legendre quadrature, e.g. to check that a pdf integrates to 1.

These functions run on the host: samples and pdf values come back as numpy arrays and
everything is accumulated in float64. The sampler and the pdf are JAX functions; pass
jitted ones for speed (the pdf is called on float32 chunks of at most 65536 points, the
last one padded, so a jitted pdf compiles once per grid).

Domains and their measures:

- `"square"`: points `(x, y)` of [0, 1)^2, area measure; cells of the grid in `(x, y)`.
- `"sphere"`: unit vectors, solid angle; cells equal-area in `(cos theta, phi)`, with
  `cos theta = w_z` in [-1, 1] and `phi = atan2(w_y, w_x)` in [0, 2 pi).
- `"hemisphere"`: unit vectors with `w_z >= 0`, solid angle; `cos theta` in [0, 1].

Since `d omega = d(cos theta) d phi`, the sphere grids are uniform in the quadrature
coordinates and every cell of a uniform grid has the same solid angle.
"""

import dataclasses
import math
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np
import scipy.stats

from mcrender._typing import Array, Float, PRNGKey

__all__ = [
    "Chi2Result",
    "MeanTestResult",
    "chi2_test",
    "integrate_hemisphere",
    "integrate_sphere",
    "integrate_square",
    "mean_test",
    "sidak_significance",
]

_DOMAINS = ("square", "sphere", "hemisphere")
# Samples within this distance of the domain count as inside it (float32 rounding).
_DOMAIN_TOLERANCE = 1e-4
# pbrt's rule: up to this fraction of the samples may fall in cells whose integrated pdf
# is exactly zero (quadrature nodes can miss a sliver of the support) before the test
# rejects outright.
_ZERO_CELL_FRACTION = 1e-5
_CHUNK = 1 << 16


# --------------------------------------------------------------------------- quadrature


def _check_domain(domain: str) -> None:
    if domain not in _DOMAINS:
        raise ValueError(
            f"domain must be one of 'square', 'sphere' or 'hemisphere'; got {domain!r}."
        )


def _check_resolution(resolution, name: str = "resolution") -> tuple[int, int]:
    try:
        n0, n1 = (int(n) for n in resolution)
    except (TypeError, ValueError):
        raise ValueError(
            f"{name} must be a pair of positive integers; got {resolution!r}."
        ) from None
    if n0 < 1 or n1 < 1:
        raise ValueError(f"{name} must be a pair of positive integers; got {resolution!r}.")
    return n0, n1


def _check_quadrature_points(quadrature_points: int) -> int:
    if int(quadrature_points) != quadrature_points or quadrature_points < 1:
        raise ValueError(
            f"quadrature_points must be a positive integer; got {quadrature_points!r}."
        )
    return int(quadrature_points)


def _parameter_ranges(domain: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """The rectangle of quadrature coordinates: `(x, y)` or `(cos theta, phi)`."""
    if domain == "square":
        return (0.0, 1.0), (0.0, 1.0)
    if domain == "sphere":
        return (-1.0, 1.0), (0.0, 2.0 * math.pi)
    return (0.0, 1.0), (0.0, 2.0 * math.pi)


def _gauss_legendre(q: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1] (exact for polynomials of degree 2q - 1)."""
    x, w = np.polynomial.legendre.leggauss(q)
    return 0.5 * (x + 1.0), 0.5 * w


def _to_domain(domain: str, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    """Points of the domain from quadrature coordinates (`(x, y)` or `(cos theta, phi)`)."""
    if domain == "square":
        return np.stack([c0, c1], axis=-1)
    sin_theta = np.sqrt(np.maximum(0.0, 1.0 - c0 * c0))
    return np.stack([sin_theta * np.cos(c1), sin_theta * np.sin(c1), c0], axis=-1)


def _quadrature_nodes(domain: str, resolution: tuple[int, int], q: int):
    """Nodes `(n0, n1, q, q, d)` and weights `(q, q)` of the composite Gauss rule.

    The weights include the cell size, so summing `weight * f(node)` over a cell
    integrates `f` over it in the domain's measure (`d omega = d(cos theta) d phi`).
    """
    (lo0, hi0), (lo1, hi1) = _parameter_ranges(domain)
    n0, n1 = resolution
    h0, h1 = (hi0 - lo0) / n0, (hi1 - lo1) / n1
    x, w = _gauss_legendre(q)
    c0 = lo0 + (np.arange(n0)[:, None] + x[None, :]) * h0  # (n0, q)
    c1 = lo1 + (np.arange(n1)[:, None] + x[None, :]) * h1  # (n1, q)
    c0 = np.broadcast_to(c0[:, None, :, None], (n0, n1, q, q))
    c1 = np.broadcast_to(c1[None, :, None, :], (n0, n1, q, q))
    weights = np.outer(w, w) * (h0 * h1)
    return _to_domain(domain, c0, c1), weights


def _evaluate(fn: Callable, points: np.ndarray) -> np.ndarray:
    """`fn` on the `(m, d)` points, in float32 chunks of a fixed size, returned in float64."""
    m = points.shape[0]
    chunk = min(m, _CHUNK)
    blocks = []
    for start in range(0, m, chunk):
        block = points[start : start + chunk]
        valid = block.shape[0]
        if valid < chunk:
            block = np.concatenate([block, np.repeat(block[:1], chunk - valid, axis=0)])
        values = np.asarray(fn(jnp.asarray(block, dtype=jnp.float32)), dtype=np.float64)
        if values.ndim < 1 or values.shape[0] != chunk:
            raise ValueError(
                f"The function must map a batch of shape {block.shape} to values with leading "
                f"axis {chunk}; got shape {values.shape}."
            )
        blocks.append(values[:valid])
    return np.concatenate(blocks, axis=0)


def _cell_integrals(fn: Callable, domain: str, resolution, quadrature_points: int):
    """The integral of `fn` over every cell of the grid, and `fn`'s values at the nodes."""
    nodes, weights = _quadrature_nodes(domain, resolution, quadrature_points)
    n0, n1, q = nodes.shape[0], nodes.shape[1], nodes.shape[2]
    values = _evaluate(fn, nodes.reshape(-1, nodes.shape[-1]))
    grid = values.reshape((n0, n1, q, q) + values.shape[1:])
    return np.tensordot(grid, weights, axes=([2, 3], [0, 1])), values


def _integrate(fn, domain, resolution, quadrature_points):
    _check_domain(domain)
    resolution = _check_resolution(resolution)
    q = _check_quadrature_points(quadrature_points)
    cells, _ = _cell_integrals(fn, domain, resolution, q)
    total = cells.sum(axis=(0, 1))
    return float(total) if np.ndim(total) == 0 else total


def integrate_square(
    fn: Callable[[Float[Array, "m 2"]], Float[Array, "m ..."]],
    resolution: tuple[int, int] = (64, 64),
    *,
    quadrature_points: int = 4,
) -> float | np.ndarray:
    """Integrate a batched function over the unit square by composite Gauss-Legendre quadrature.

    `integral_[0,1]^2 fn(x, y) dx dy`, with `resolution` cells and
    `quadrature_points^2` Gauss nodes per cell (exact for polynomials of degree
    `2 quadrature_points - 1` in each coordinate). Align the cells with any
    discontinuity of `fn` for an accurate result.

    **Arguments:**

    - `fn`: maps points `(m, 2)` (float32) to values `(m,)` or `(m, ...)`.
    - `resolution`: the number of cells along `x` and `y`.
    - `quadrature_points`: Gauss nodes per cell and axis.

    **Returns:**

    The integral, a float (or a float64 array of `fn`'s trailing shape).
    """
    return _integrate(fn, "square", resolution, quadrature_points)


def integrate_sphere(
    fn: Callable[[Float[Array, "m 3"]], Float[Array, "m ..."]],
    resolution: tuple[int, int] = (64, 128),
    *,
    quadrature_points: int = 4,
) -> float | np.ndarray:
    """Integrate a batched function of directions over the unit sphere.

    `integral_S2 fn(w) d omega = integral_-1^1 integral_0^2pi fn(w(z, phi)) d phi dz`,
    by composite Gauss-Legendre quadrature on a `resolution` grid in
    `(cos theta, phi)`.

    **Arguments:**

    - `fn`: maps unit vectors `(m, 3)` (float32) to values `(m,)` or `(m, ...)`.
    - `resolution`: the number of cells in `cos theta` and in `phi`.
    - `quadrature_points`: Gauss nodes per cell and axis.

    **Returns:**

    The integral, a float (or a float64 array of `fn`'s trailing shape).
    """
    return _integrate(fn, "sphere", resolution, quadrature_points)


def integrate_hemisphere(
    fn: Callable[[Float[Array, "m 3"]], Float[Array, "m ..."]],
    resolution: tuple[int, int] = (64, 128),
    *,
    quadrature_points: int = 4,
) -> float | np.ndarray:
    """Integrate a batched function of directions over the hemisphere `z >= 0`.

    `integral_H2 fn(w) d omega = integral_0^1 integral_0^2pi fn(w(z, phi)) d phi dz`,
    by composite Gauss-Legendre quadrature on a `resolution` grid in
    `(cos theta, phi)`.

    **Arguments:**

    - `fn`: maps unit vectors `(m, 3)` (float32) to values `(m,)` or `(m, ...)`.
    - `resolution`: the number of cells in `cos theta` and in `phi`.
    - `quadrature_points`: Gauss nodes per cell and axis.

    **Returns:**

    The integral, a float (or a float64 array of `fn`'s trailing shape).
    """
    return _integrate(fn, "hemisphere", resolution, quadrature_points)


# --------------------------------------------------------------------------- chi-square


@dataclasses.dataclass(frozen=True, eq=False)
class Chi2Result:
    """The outcome of `chi2_test`, with the histograms for plotting.

    **Fields:**

    - `statistic`: Pearson's `sum (O - E)^2 / E` over the cells after pooling (`inf`
      when samples fell outside the domain or where the pdf is zero).
    - `dof`: degrees of freedom, the number of cells after pooling minus 1.
    - `p_value`: `P(chi2_dof >= statistic)`.
    - `passed`: `p_value >= significance` (the null hypothesis is not rejected).
    - `significance`: the per-test level after Sidak correction.
    - `observed`, `expected`: the grid histograms, shape `resolution` (axis 0: `x` or
      `cos theta`, axis 1: `y` or `phi`), as float64 numpy arrays.
    - `failure_observed`, `failure_expected`: counts of the failure cell (non-finite
      samples; expected `N (1 - integral)`).
    - `integral`: the pdf's integral over the domain, by quadrature.
    - `num_pooled`: how many cells were merged into the pooled cell.
    - `num_outside`: finite samples outside the domain.
    - `num_in_zero_cells`: samples in cells whose integrated pdf is zero.
    - `message`: why the test failed outright, or `""`.
    """

    statistic: float
    dof: int
    p_value: float
    passed: bool
    significance: float
    observed: np.ndarray
    expected: np.ndarray
    failure_observed: int
    failure_expected: float
    integral: float
    num_pooled: int
    num_outside: int
    num_in_zero_cells: int
    message: str

    def __str__(self) -> str:
        verdict = "passed" if self.passed else "FAILED"
        text = (
            f"chi2 test {verdict}: statistic {self.statistic:.6g}, dof {self.dof}, "
            f"p-value {self.p_value:.4g} (significance {self.significance:.4g}); "
            f"pdf integral {self.integral:.6g}, failures {self.failure_observed} observed / "
            f"{self.failure_expected:.4g} expected, {self.num_pooled} cells pooled"
        )
        return f"{text}. {self.message}" if self.message else text


def sidak_significance(significance: float, num_tests: int = 1) -> float:
    """The per-test level that keeps the family-wise false-alarm rate at `significance`.

    Sidak's correction for `num_tests` independent tests:
    `alpha_1 = 1 - (1 - significance)^(1 / num_tests)`.

    **Arguments:**

    - `significance`: the family-wise false-alarm rate, in (0, 1).
    - `num_tests`: the number of tests in the family, `>= 1`.

    **Returns:**

    The per-test significance level `alpha_1`.
    """
    if not 0.0 < significance < 1.0:
        raise ValueError(f"significance must lie in (0, 1); got {significance!r}.")
    if int(num_tests) != num_tests or num_tests < 1:
        raise ValueError(f"num_tests must be a positive integer; got {num_tests!r}.")
    return float(-np.expm1(np.log1p(-significance) / num_tests))


def _grid_coordinates(domain: str, x: np.ndarray):
    """Quadrature coordinates of finite samples, and whether each lies in the domain."""
    if domain == "square":
        c0, c1 = x[:, 0], x[:, 1]
        inside = (c0 >= -_DOMAIN_TOLERANCE) & (c0 <= 1.0 + _DOMAIN_TOLERANCE)
        inside &= (c1 >= -_DOMAIN_TOLERANCE) & (c1 <= 1.0 + _DOMAIN_TOLERANCE)
        return c0, c1, inside
    norm = np.linalg.norm(x, axis=1)
    inside = np.abs(norm - 1.0) <= _DOMAIN_TOLERANCE
    c0 = np.clip(x[:, 2], -1.0, 1.0)
    if domain == "hemisphere":
        inside &= c0 >= -_DOMAIN_TOLERANCE
    c1 = np.mod(np.arctan2(x[:, 1], x[:, 0]), 2.0 * math.pi)
    return c0, c1, inside


def _histogram(domain: str, samples: np.ndarray, resolution: tuple[int, int]):
    """Grid histogram of the samples, the number of non-finite rows and of outside samples."""
    finite = np.all(np.isfinite(samples), axis=1)
    c0, c1, inside = _grid_coordinates(domain, samples[finite])
    (lo0, hi0), (lo1, hi1) = _parameter_ranges(domain)
    n0, n1 = resolution
    i0 = np.clip(np.floor((c0[inside] - lo0) / (hi0 - lo0) * n0).astype(np.int64), 0, n0 - 1)
    i1 = np.clip(np.floor((c1[inside] - lo1) / (hi1 - lo1) * n1).astype(np.int64), 0, n1 - 1)
    counts = np.bincount(i0 * n1 + i1, minlength=n0 * n1).astype(np.float64)
    return counts.reshape(n0, n1), int(np.sum(~finite)), int(np.sum(~inside))


def _pooled_statistic(observed: np.ndarray, expected: np.ndarray, min_expected: float):
    """Pearson's statistic with low-expectation cells pooled into one cell.

    Cells with `E = 0` and `O = 0` carry no information and are dropped. The cells with
    `E < min_expected` are merged into one pooled cell; if its expected count is still
    below `min_expected`, the next-smallest cells join it until it is not. Returns
    `(statistic, number of cells after pooling, number of cells pooled)`.
    """
    keep = (expected > 0) | (observed > 0)
    o, e = observed[keep], expected[keep]
    order = np.argsort(e, kind="stable")
    o, e = o[order], e[order]
    num_low = int(np.sum(e < min_expected))
    num_pooled = 0
    if num_low > 0:
        cumulative = np.cumsum(e)
        enough = int(np.searchsorted(cumulative, min_expected, side="left")) + 1
        num_pooled = min(max(num_low, enough), e.size)
    statistic = float(np.sum((o[num_pooled:] - e[num_pooled:]) ** 2 / e[num_pooled:]))
    num_cells = e.size - num_pooled
    if num_pooled > 0:
        pooled_o, pooled_e = np.sum(o[:num_pooled]), np.sum(e[:num_pooled])
        statistic += float((pooled_o - pooled_e) ** 2 / pooled_e) if pooled_e > 0 else math.inf
        num_cells += 1
    return statistic, num_cells, num_pooled


def _sample_array(sample_fn, key, num_samples: int, domain: str) -> np.ndarray:
    dim = 2 if domain == "square" else 3
    samples = np.asarray(sample_fn(key, num_samples), dtype=np.float64)
    if samples.shape != (num_samples, dim):
        raise ValueError(
            f"sample_fn(key, num_samples) must return an array of shape ({num_samples}, {dim}) "
            f"for the {domain!r} domain; got shape {samples.shape}."
        )
    return samples


def _check_pdf_values(values: np.ndarray, domain: str) -> None:
    if values.ndim != 1:
        raise ValueError(
            f"pdf_fn must map a batch of points (m, d) to densities of shape (m,); got values "
            f"of shape {values.shape[1:]} per point."
        )
    bad = ~(np.isfinite(values) & (values >= 0))
    if np.any(bad):
        raise ValueError(
            f"pdf_fn returned negative or non-finite values at {int(np.sum(bad))} of "
            f"{values.size} quadrature points on the {domain!r} domain; a density must be "
            "finite and nonnegative."
        )


def chi2_test(
    sample_fn: Callable[[PRNGKey, int], Float[Array, "n d"]],
    pdf_fn: Callable[[Float[Array, "m d"]], Float[Array, " m"]],
    domain: str,
    *,
    key: PRNGKey,
    num_samples: int = 100_000,
    resolution: tuple[int, int] = (10, 20),
    significance: float = 0.01,
    num_tests: int = 1,
    min_expected: float = 5.0,
    quadrature_points: int = 4,
    pdf_tolerance: float = 1e-3,
) -> Chi2Result:
    """Chi-square goodness-of-fit test of a sampler against its pdf.

    Draws `N = num_samples` samples, histograms them on a `resolution` grid over the
    domain (`(x, y)` on the square; `(cos theta, phi)` on the sphere and hemisphere,
    whose cells have equal solid angle) and compares the counts `O_k` with the
    expected counts `E_k = N integral_cell_k pdf`, integrated by composite
    Gauss-Legendre quadrature (`quadrature_points^2` nodes per cell, float64
    accumulation). Non-finite sample rows mean "sampling failed" and fill a failure
    cell with `E = N (1 - integral_domain pdf)`. Cells with `E < min_expected` are
    pooled into one; Pearson's statistic `sum_k (O_k - E_k)^2 / E_k` is compared with
    the chi-square distribution with `cells - 1` degrees of freedom, and the test
    passes when the p-value is at least the Sidak-corrected level
    `1 - (1 - significance)^(1 / num_tests)`.

    The test fails outright (statistic `inf`, p-value 0) when finite samples lie
    outside the domain, or when more than `1e-5 N` samples fall in cells where the
    pdf integrates to zero.

    !!! warning "Quadrature error"

        The failure cell absorbs `1 - integral`, so the quadrature must be accurate:
        align the grid with any discontinuity of the pdf (a cone's rim, a table's
        cells) and use enough cells for sharp lobes. Any quadrature deficit shows up
        as missing failures.

    **Arguments:**

    - `sample_fn`: `sample_fn(key, n)` returns `(n, 2)` points of the square or `(n, 3)`
      unit vectors; rows with a non-finite entry count as failed samples.
    - `pdf_fn`: the batched density, `(m, d)` float32 points to `(m,)` values (area on
      the square, solid angle on the sphere and hemisphere).
    - `domain`: `"square"`, `"sphere"` or `"hemisphere"`.
    - `key`: the `jax.random` key passed to `sample_fn`.
    - `num_samples`: `N`.
    - `resolution`: cells along the two grid coordinates.
    - `significance`: the family-wise false-alarm rate.
    - `num_tests`: the number of tests in the family (Sidak correction).
    - `min_expected`: cells expecting fewer samples are pooled.
    - `quadrature_points`: Gauss nodes per cell and axis.
    - `pdf_tolerance`: a pdf integrating to more than `1 + pdf_tolerance` is an error.

    **Returns:**

    A `Chi2Result` with the verdict, the statistic and the histograms.

    **Raises:**

    `ValueError` for an unknown domain, a sample array of the wrong shape, a pdf with
    negative or non-finite values, or one integrating to more than `1 + pdf_tolerance`.
    """
    _check_domain(domain)
    resolution = _check_resolution(resolution)
    q = _check_quadrature_points(quadrature_points)
    if int(num_samples) != num_samples or num_samples < 1:
        raise ValueError(f"num_samples must be a positive integer; got {num_samples!r}.")
    if not min_expected > 0:
        raise ValueError(f"min_expected must be positive; got {min_expected!r}.")
    alpha = sidak_significance(significance, num_tests)
    num_samples = int(num_samples)

    cells, values = _cell_integrals(pdf_fn, domain, resolution, q)
    _check_pdf_values(values, domain)
    integral = float(np.sum(cells))
    if integral > 1.0 + pdf_tolerance:
        raise ValueError(
            f"pdf_fn integrates to {integral:.6g} over the {domain!r} domain, more than "
            f"1 + pdf_tolerance = {1.0 + pdf_tolerance:.6g}; a sampler's pdf integrates to at "
            "most 1 (less where sampling can fail)."
        )
    expected = num_samples * cells / max(integral, 1.0)
    failure_expected = num_samples * max(0.0, 1.0 - integral)

    samples = _sample_array(sample_fn, key, num_samples, domain)
    observed, failure_observed, num_outside = _histogram(domain, samples, resolution)
    num_in_zero_cells = int(np.sum(observed[expected == 0]))

    statistic, num_cells, num_pooled = _pooled_statistic(
        np.append(observed.ravel(), failure_observed),
        np.append(expected.ravel(), failure_expected),
        min_expected,
    )
    dof = num_cells - 1
    if dof < 1:
        raise ValueError(
            f"Fewer than two cells remain after pooling cells expecting fewer than "
            f"min_expected = {min_expected} samples; raise num_samples or refine resolution."
        )
    message = ""
    if num_outside > 0:
        message = f"{num_outside} finite samples lie outside the {domain!r} domain."
    elif num_in_zero_cells > _ZERO_CELL_FRACTION * num_samples:
        message = f"{num_in_zero_cells} samples fall in cells where the pdf integrates to zero."
    if message:
        statistic = math.inf
    p_value = float(scipy.stats.chi2.sf(statistic, dof))
    return Chi2Result(
        statistic=statistic,
        dof=dof,
        p_value=p_value,
        passed=bool(p_value >= alpha),
        significance=alpha,
        observed=observed,
        expected=expected,
        failure_observed=failure_observed,
        failure_expected=failure_expected,
        integral=integral,
        num_pooled=num_pooled,
        num_outside=num_outside,
        num_in_zero_cells=num_in_zero_cells,
        message=message,
    )


# --------------------------------------------------------------------------- mean test


@dataclasses.dataclass(frozen=True, eq=False)
class MeanTestResult:
    """The outcome of `mean_test` (floats, or float64 arrays for vector-valued samples).

    **Fields:**

    - `z`: the z-score `(mean - expected) / stderr`.
    - `p_value`: the two-sided normal tail probability `2 (1 - Phi(|z|))`.
    - `mean`: the sample mean.
    - `stderr`: the standard error of the mean, `s / sqrt(n)`.
    """

    z: float | np.ndarray
    p_value: float | np.ndarray
    mean: float | np.ndarray
    stderr: float | np.ndarray


def _as_output(x: np.ndarray) -> float | np.ndarray:
    return float(x) if np.ndim(x) == 0 else x


def mean_test(
    samples: Float[Array, "n ..."] | np.ndarray,
    expected: float | Float[Array, "..."] | np.ndarray,
    *,
    axis: int = 0,
) -> MeanTestResult:
    """A z-test of the samples' mean against a known expected value.

    `z = (mean - expected) / (s / sqrt(n))` with the unbiased sample variance `s^2`
    (`ddof = 1`) and `n` samples along `axis`; the two-sided p-value is
    `2 (1 - Phi(|z|))`. If `s = 0` exactly, `z = 0` when the mean equals `expected`
    and `+-inf` otherwise. Computed in float64 on the host. Valid for large `n`
    (central limit theorem); heavy-tailed estimators need more samples.

    **Arguments:**

    - `samples`: the Monte Carlo samples (e.g. per-sample estimates), `n >= 2` along
      `axis`; other axes (e.g. RGB) are tested separately.
    - `expected`: the reference mean, broadcastable against the mean.
    - `axis`: the sample axis.

    **Returns:**

    A `MeanTestResult(z, p_value, mean, stderr)`.

    **Raises:**

    `ValueError` if fewer than two samples are given or any sample is non-finite.
    """
    x = np.asarray(samples, dtype=np.float64)
    if x.ndim == 0 or x.shape[axis] < 2:
        raise ValueError(
            f"mean_test needs at least two samples along axis {axis}; got samples of shape "
            f"{x.shape}."
        )
    num_bad = int(np.sum(~np.isfinite(x)))
    if num_bad:
        raise ValueError(
            f"samples contains {num_bad} non-finite values; mean_test needs finite ones."
        )
    n = x.shape[axis]
    mean = np.mean(x, axis=axis)
    stderr = np.sqrt(np.var(x, axis=axis, ddof=1) / n)
    difference = mean - np.asarray(expected, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.where(
            stderr > 0,
            difference / np.where(stderr > 0, stderr, 1.0),
            np.where(difference == 0, 0.0, np.copysign(np.inf, difference)),
        )
    p_value = 2.0 * scipy.stats.norm.sf(np.abs(z))
    return MeanTestResult(
        z=_as_output(z),
        p_value=_as_output(p_value),
        mean=_as_output(mean),
        stderr=_as_output(stderr),
    )

"""Tests of mcrender.warp: every warp against its pdf, inverses, frames, tabulated distributions.

The warps are registered in `WARPS`; a new warp is tested by adding a `WarpCase`.
"""

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcrender import frame, stats, warp

SEED = 20240611
NUM_SAMPLES = 100_000


def _uniforms(key, n):
    return jax.random.uniform(key, (n, 2))


# The disk and the triangle are tested on the unit square through a change of variables
# that is independent of the warp under test: polar coordinates (r^2, phi / 2 pi) for the
# disk (d area = pi d(r^2) d(phi / 2 pi)) and (s, t) = (b0 + b1, b1 / (b0 + b1)) for the
# triangle (b0 = s (1 - t), b1 = s t, d b0 d b1 = s ds dt). Both keep the pdf smooth or
# aligned with the grid, so the cell integrals are accurate.


def _disk_to_polar(p):
    r2 = p[..., 0] * p[..., 0] + p[..., 1] * p[..., 1]
    t = jnp.arctan2(p[..., 1], p[..., 0]) / (2 * jnp.pi)
    return jnp.stack([r2, jnp.where(t < 0, t + 1.0, t)], axis=-1)


def _polar_to_disk(st):
    r = jnp.sqrt(st[..., 0])
    phi = 2 * jnp.pi * st[..., 1]
    return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi)], axis=-1)


def _triangle_to_st(b):
    s = b[..., 0] + b[..., 1]
    return jnp.stack([s, b[..., 1] / jnp.where(s > 0, s, 1.0)], axis=-1)


def _st_to_triangle(st):
    s, t = st[..., 0], st[..., 1]
    return jnp.stack([s * (1.0 - t), s * t], axis=-1)


@dataclasses.dataclass(frozen=True)
class WarpCase:
    """A warp, its pdf and the grid to test them on (per parameter value)."""

    name: str
    sample: Callable  # (u (n, 2), parameter) -> point of `domain`
    pdf: Callable  # (point (m, d), parameter) -> density in `domain`'s measure
    domain: str
    parameters: tuple = (None,)
    resolution: Callable = lambda parameter: (10, 20)  # grid for chi2 and quadrature


WARPS = (
    WarpCase(
        "uniform_sphere",
        lambda u, _: warp.square_to_uniform_sphere(u),
        lambda w, _: warp.square_to_uniform_sphere_pdf(w),
        "sphere",
    ),
    WarpCase(
        "uniform_hemisphere",
        lambda u, _: warp.square_to_uniform_hemisphere(u),
        lambda w, _: warp.square_to_uniform_hemisphere_pdf(w),
        "hemisphere",
    ),
    WarpCase(
        "cosine_hemisphere",
        lambda u, _: warp.square_to_cosine_hemisphere(u),
        lambda w, _: warp.square_to_cosine_hemisphere_pdf(w),
        "hemisphere",
    ),
    # Sharp lobes get more cos-theta cells, so that several rows hold the mass.
    WarpCase(
        "phong_lobe",
        warp.square_to_phong_lobe,
        warp.square_to_phong_lobe_pdf,
        "hemisphere",
        (1.0, 10.0, 100.0),
        lambda r: (10 if r < 10 else 40 if r < 100 else 200, 20),
    ),
    WarpCase(
        "blinn_phong_half",
        warp.square_to_blinn_phong_half,
        warp.square_to_blinn_phong_half_pdf,
        "hemisphere",
        (1.0, 10.0, 100.0),
        lambda r: (10 if r < 10 else 40 if r < 100 else 200, 20),
    ),
    # 400 cos-theta cells of width 0.005 put every cone's rim on a cell boundary.
    WarpCase(
        "uniform_cone",
        warp.square_to_uniform_cone,
        warp.square_to_uniform_cone_pdf,
        "sphere",
        (0.99, 0.5, -0.5),
        lambda c: (400, 20),
    ),
    WarpCase(
        "uniform_disk_concentric (polar r^2, phi)",
        lambda u, _: _disk_to_polar(warp.square_to_uniform_disk_concentric(u)),
        lambda st, _: jnp.pi * warp.square_to_uniform_disk_concentric_pdf(_polar_to_disk(st)),
        "square",
    ),
    WarpCase(
        "uniform_triangle (s = b0 + b1, t = b1 / s)",
        lambda u, _: _triangle_to_st(warp.square_to_uniform_triangle(u)),
        lambda st, _: st[..., 0] * warp.square_to_uniform_triangle_pdf(_st_to_triangle(st)),
        "square",
    ),
)

CHI2_CASES = [
    pytest.param(case, parameter, id=f"{case.name}-{parameter}")
    for case in WARPS
    for parameter in case.parameters
]
# One fixed seed per chi-square case.
_CASE_SEEDS = {
    (case.name, parameter): i
    for i, (case, parameter) in enumerate((c, p) for c in WARPS for p in c.parameters)
}
# Jit every sampler and pdf once; parameters are traced, so all values share one compile.
_SAMPLE = {case.name: jax.jit(case.sample) for case in WARPS}
_PDF = {case.name: jax.jit(case.pdf) for case in WARPS}

# The tabulated distributions of the piecewise-constant tests (zeros at both ends and
# inside, to exercise the empty segments).
TABLE_1D = np.array([0.0, 1.0, 3.0, 0.0, 2.0, 5.0, 0.5, 0.0], dtype=np.float32)
TABLE_2D = np.array(
    [
        [1.0, 0.0, 2.0, 4.0, 0.5, 1.0],
        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        [3.0, 1.0, 0.0, 0.2, 2.0, 6.0],
        [0.0, 0.5, 1.0, 1.5, 0.0, 8.0],
    ],
    dtype=np.float32,
)
NUM_PIECEWISE_CHI2 = 3

# Every chi-square test in this file uses the Sidak-corrected level for the whole family,
# so the probability that any of them fails although every sampler is correct is
# 1 - (1 - alpha_1)^m = SIGNIFICANCE = 1% (exact for independent tests; the seeds are
# fixed, so CI either always or never sees such a false alarm).
NUM_CHI2_TESTS = len(CHI2_CASES) + NUM_PIECEWISE_CHI2
SIGNIFICANCE = 0.01


def _key(*data):
    key = jax.random.key(SEED)
    for d in data:
        key = jax.random.fold_in(key, d)
    return key


def _report(name, result):
    print(f"\nchi2 p-value {name}: {result.p_value:.6g} ({result})")


def _integrate(domain, fn, resolution):
    integrate = {
        "sphere": stats.integrate_sphere,
        "hemisphere": stats.integrate_hemisphere,
        "square": stats.integrate_square,
    }[domain]
    return integrate(fn, resolution)


# --------------------------------------------------------------------------- registry tests


@pytest.mark.parametrize(("case", "parameter"), CHI2_CASES)
def test_pdf_integrates_to_one(case, parameter):
    # Composite 4-point Gauss-Legendre per cell is exact for degree-7 polynomials, and every
    # discontinuity (horizon, cone rim) lies on a cell boundary, so the quadrature error is
    # negligible (< 1e-9 for cos^101 on 200 cells); what remains is float32 rounding of the
    # pdf's constants, e.g. 1 - cos_theta_max, up to about 1e-6 relative. A wrong
    # normalization constant is off by far more than the 1e-4 allowed.
    pdf = _PDF[case.name]
    integral = _integrate(case.domain, lambda x: pdf(x, parameter), case.resolution(parameter))
    assert integral == pytest.approx(1.0, rel=1e-4)


@pytest.mark.parametrize(("case", "parameter"), CHI2_CASES)
def test_chi2(case, parameter):
    sample, pdf = _SAMPLE[case.name], _PDF[case.name]
    result = stats.chi2_test(
        lambda key, n: sample(_uniforms(key, n), parameter),
        lambda x: pdf(x, parameter),
        case.domain,
        key=_key(100 + _CASE_SEEDS[case.name, parameter]),
        num_samples=NUM_SAMPLES,
        resolution=case.resolution(parameter),
        significance=SIGNIFICANCE,
        num_tests=NUM_CHI2_TESTS,
    )
    _report(f"{case.name}-{parameter}", result)
    assert result.passed, str(result)
    assert result.failure_observed == 0


def test_chi2_has_power():
    # Negative control: uniform-hemisphere samples against the cosine pdf must be rejected
    # at the same corrected level, or the tests above could not tell a wrong pdf apart.
    sample = jax.jit(warp.square_to_uniform_hemisphere)
    result = stats.chi2_test(
        lambda key, n: sample(_uniforms(key, n)),
        jax.jit(warp.square_to_cosine_hemisphere_pdf),
        "hemisphere",
        key=_key(1),
        num_samples=NUM_SAMPLES,
        significance=SIGNIFICANCE,
        num_tests=NUM_CHI2_TESTS,
    )
    print(f"\nnegative control p-value: {result.p_value:.3g}")
    assert not result.passed


def test_chi2_detects_a_small_exponent_error():
    # Power at a finer scale: Phong samples of exponent 10 against the pdf of exponent 11.
    sample, pdf = _SAMPLE["phong_lobe"], _PDF["phong_lobe"]
    result = stats.chi2_test(
        lambda key, n: sample(_uniforms(key, n), 10.0),
        lambda w: pdf(w, 11.0),
        "hemisphere",
        key=_key(2),
        num_samples=NUM_SAMPLES,
        resolution=(40, 20),
        significance=SIGNIFICANCE,
        num_tests=NUM_CHI2_TESTS,
    )
    print(f"\nexponent 10 vs 11 p-value: {result.p_value:.3g}")
    assert not result.passed


_U_EDGES = jnp.array(
    [[0.0, 0.0], [0.0, 0.5], [0.5, 0.5], [0.5, 0.0], [1 - 2**-24, 1 - 2**-24], [0.25, 0.75]],
    dtype=jnp.float32,
)


@pytest.mark.parametrize(("case", "parameter"), CHI2_CASES)
def test_samples_lie_in_the_domain(case, parameter):
    u = jnp.concatenate([_uniforms(_key(3), 10_000), _U_EDGES])
    x = np.asarray(_SAMPLE[case.name](u, parameter))
    assert np.all(np.isfinite(x))
    if case.domain == "square":
        assert np.all((x >= 0) & (x <= 1))
    else:
        np.testing.assert_allclose(np.linalg.norm(x, axis=-1), 1.0, atol=1e-6)
        if case.domain == "hemisphere":
            assert np.all(x[:, 2] >= 0)
    assert np.all(np.asarray(_PDF[case.name](x, parameter))[: -len(_U_EDGES)] > 0)


def test_disk_and_triangle_samples_are_valid():
    u = jnp.concatenate([_uniforms(_key(4), 10_000), _U_EDGES])
    p = np.asarray(jax.jit(warp.square_to_uniform_disk_concentric)(u))
    assert np.all(np.sum(p * p, axis=-1) <= 1.0 + 1e-6)
    b = np.asarray(jax.jit(warp.square_to_uniform_triangle)(u))
    assert np.all(b >= 0) and np.all(b.sum(axis=-1) <= 1.0 + 1e-7)
    assert np.all(np.asarray(warp.square_to_uniform_triangle_pdf(b)) == 2.0)


def test_cone_stays_inside_its_rim():
    u = jnp.concatenate([_uniforms(_key(5), 10_000), _U_EDGES])
    cone = jax.jit(warp.square_to_uniform_cone)
    for cos_max in (0.99, 0.7, 0.5, -0.5, -0.99):
        w = cone(u, cos_max)
        assert np.all(np.asarray(w[:, 2]) >= np.asarray(cos_max, dtype=w.dtype))


# --------------------------------------------------------------------------- inverses

_INVERSES = (
    ("uniform_sphere", warp.square_to_uniform_sphere, warp.uniform_sphere_to_square, None),
    (
        "uniform_hemisphere",
        warp.square_to_uniform_hemisphere,
        warp.uniform_hemisphere_to_square,
        None,
    ),
    (
        "cosine_hemisphere",
        warp.square_to_cosine_hemisphere,
        warp.cosine_hemisphere_to_square,
        None,
    ),
    (
        "disk_concentric",
        warp.square_to_uniform_disk_concentric,
        warp.uniform_disk_concentric_to_square,
        None,
    ),
    ("phong_lobe", warp.square_to_phong_lobe, warp.phong_lobe_to_square, 10.0),
    ("blinn_phong_half", warp.square_to_blinn_phong_half, warp.blinn_phong_half_to_square, 10.0),
    ("uniform_cone", warp.square_to_uniform_cone, warp.uniform_cone_to_square, 0.5),
    ("uniform_triangle", warp.square_to_uniform_triangle, warp.uniform_triangle_to_square, None),
)


@pytest.mark.parametrize(
    ("forward", "inverse", "parameter"),
    [pytest.param(f, i, p, id=name) for name, f, i, p in _INVERSES],
)
def test_inverse_round_trips(forward, inverse, parameter):
    # Stay off the poles and the azimuth seam, where phi is ill-conditioned in float32.
    u = 0.001 + 0.998 * _uniforms(_key(6), 10_000)
    args = () if parameter is None else (parameter,)
    forward, inverse = jax.jit(forward), jax.jit(inverse)
    x = forward(u, *args)
    np.testing.assert_allclose(np.asarray(inverse(x, *args)), np.asarray(u), atol=2e-4)
    np.testing.assert_allclose(np.asarray(forward(inverse(x, *args), *args)), x, atol=2e-5)


# --------------------------------------------------------------------------- batching, grads


@pytest.mark.parametrize(
    ("name", "fn"),
    [
        ("sphere", warp.square_to_uniform_sphere),
        ("cosine", warp.square_to_cosine_hemisphere),
        ("disk", warp.square_to_uniform_disk_concentric),
        ("triangle", warp.square_to_uniform_triangle),
        ("phong", lambda u: warp.square_to_phong_lobe(u, jnp.full(u.shape[:-1], 7.0))),
        ("cone", lambda u: warp.square_to_uniform_cone(u, jnp.full(u.shape[:-1], 0.3))),
    ],
)
def test_leading_axes_broadcast_like_vmap(name, fn):
    u = _uniforms(_key(7), 24).reshape(2, 3, 4, 2)
    batched = jax.jit(fn)(u)
    mapped = jax.jit(jax.vmap(jax.vmap(jax.vmap(fn))))(u)
    flat = jax.jit(fn)(u.reshape(-1, 2)).reshape(batched.shape)
    np.testing.assert_allclose(batched, mapped, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(batched, flat, rtol=1e-6, atol=1e-7)


def test_gradients_are_finite_at_the_edges():
    def total(u, r, c):
        return (
            jnp.sum(warp.square_to_uniform_sphere(u))
            + jnp.sum(warp.square_to_uniform_hemisphere(u))
            + jnp.sum(warp.square_to_cosine_hemisphere(u))
            + jnp.sum(warp.square_to_phong_lobe(u, r))
            + jnp.sum(warp.square_to_uniform_cone(u, c))
            + jnp.sum(warp.square_to_uniform_triangle(u))
        )

    grads = jax.jit(jax.grad(total, argnums=(0, 1, 2)))(_U_EDGES, 5.0, 0.8)
    for g in grads:
        assert np.all(np.isfinite(np.asarray(g)))
    # The pdfs' gradients in their parameters, also on the horizon where cos^r meets 0.
    w = jnp.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.6, 0.8]])
    for pdf in (warp.square_to_phong_lobe_pdf, warp.square_to_blinn_phong_half_pdf):
        g = jax.jit(jax.grad(lambda r, pdf=pdf: jnp.sum(pdf(w, r))))(3.0)
        assert np.isfinite(float(g))


def test_phong_pdf_gradient_matches_finite_differences():
    # d/dr [(r + 1) / (2 pi) z^r] = z^r (1 + (r + 1) log z) / (2 pi), checked at z = 0.8.
    w = jnp.array([0.0, 0.6, 0.8])
    g = float(jax.grad(lambda r: warp.square_to_phong_lobe_pdf(w, r))(3.0))
    exact = 0.8**3 * (1 + 4 * math.log(0.8)) / (2 * math.pi)
    assert g == pytest.approx(exact, rel=1e-5)


# --------------------------------------------------------------------------- frames


def test_coordinate_system_is_orthonormal_and_right_handed():
    normals = jax.random.normal(_key(8), (2000, 3))
    normals = normals / jnp.linalg.norm(normals, axis=-1, keepdims=True)
    special = jnp.array(
        [
            [0.0, 0.0, -1.0],
            [0.0, 0.0, 1.0],
            [1e-4, 0.0, -1.0],
            [0.0, 1e-7, -1.0],
            [3e-4, -2e-4, -1.0],
            [1e-6, 1e-6, -1.0],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, -0.0],
        ]
    )
    special = special / jnp.linalg.norm(special, axis=-1, keepdims=True)
    n = jnp.concatenate([normals, special])
    s, t = jax.jit(frame.coordinate_system)(n)
    s, t, n = np.asarray(s, np.float64), np.asarray(t, np.float64), np.asarray(n, np.float64)
    for a, b in ((s, t), (s, n), (t, n)):
        np.testing.assert_allclose(np.sum(a * b, axis=-1), 0.0, atol=1e-6)
    for a in (s, t):
        np.testing.assert_allclose(np.linalg.norm(a, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(np.cross(s, t), n, atol=1e-6)


# --------------------------------------------------------------------------- piecewise constant

_DIST_1D = warp.PiecewiseConstant1D.build(jnp.asarray(TABLE_1D))
_DIST_2D = warp.PiecewiseConstant2D.build(jnp.asarray(TABLE_2D))


def _square_sample_1d(dist, discrete):
    """Samples (x, v) of the square with x from `dist` and v an independent uniform."""

    @jax.jit
    def sample(u):
        if discrete:
            index, _, u_remapped = dist.sample_discrete(u[:, 0])
            x = (index.astype(u_remapped.dtype) + u_remapped) / dist.size
        else:
            x, _, _ = dist.sample(u[:, 0])
        return jnp.stack([x, u[:, 1]], axis=-1)

    return lambda key, n: sample(_uniforms(key, n))


@pytest.mark.parametrize("discrete", [False, True], ids=["continuous", "discrete"])
def test_piecewise_1d_chi2(discrete):
    # The discrete variant checks that index + remapped uniform reproduces the density,
    # i.e. that the remapped uniform is uniform within the chosen segment.
    pdf = jax.jit(lambda x: _DIST_1D.pdf(x[:, 0]))
    result = stats.chi2_test(
        _square_sample_1d(_DIST_1D, discrete),
        pdf,
        "square",
        key=_key(9, int(discrete)),
        num_samples=NUM_SAMPLES,
        resolution=(4 * TABLE_1D.size, 5),
        significance=SIGNIFICANCE,
        num_tests=NUM_CHI2_TESTS,
    )
    _report(f"piecewise_1d-{'discrete' if discrete else 'continuous'}", result)
    assert result.passed, str(result)
    # The expected histogram is the table itself: each segment's share f_i / sum f, split
    # over its 4 cells.
    rows = np.repeat(NUM_SAMPLES * TABLE_1D / TABLE_1D.sum() / 4, 4)
    np.testing.assert_allclose(result.expected.sum(axis=1), rows, rtol=1e-5)


def test_piecewise_2d_chi2():
    sample = jax.jit(lambda u: _DIST_2D.sample(u)[0])
    result = stats.chi2_test(
        lambda key, n: sample(_uniforms(key, n)),
        jax.jit(lambda p: _DIST_2D.pdf(p)),
        "square",
        key=_key(10),
        num_samples=NUM_SAMPLES,
        resolution=(2 * TABLE_2D.shape[1], 3 * TABLE_2D.shape[0]),
        significance=SIGNIFICANCE,
        num_tests=NUM_CHI2_TESTS,
    )
    _report("piecewise_2d", result)
    assert result.passed, str(result)
    # The expected histogram is the table itself (x along columns, y along rows).
    cells = result.expected.reshape(TABLE_2D.shape[1], 2, TABLE_2D.shape[0], 3).sum(axis=(1, 3))
    np.testing.assert_allclose(cells.T, NUM_SAMPLES * TABLE_2D / TABLE_2D.sum(), rtol=1e-5)


@jax.jit
def _piecewise_1d(func, u):
    """Everything the tests read from a 1D distribution, in one compiled call."""
    dist = warp.PiecewiseConstant1D.build(func)
    x, pdf, index = dist.sample(u)
    discrete_index, pmf, u_remapped = dist.sample_discrete(u)
    return dict(
        x=x,
        pdf=pdf,
        index=index,
        pdf_at_x=dist.pdf(x),
        discrete_index=discrete_index,
        pmf=pmf,
        u_remapped=u_remapped,
        pmf_table=dist.pmf(jnp.arange(func.shape[0])),
        integral=dist.integral,
        # No NaN in the pdf's gradient with respect to the table, also for a zero table.
        grad=jax.grad(lambda f: jnp.sum(warp.PiecewiseConstant1D(f).sample(u)[1]))(func),
    )


@jax.jit
def _piecewise_2d(func, u):
    dist = warp.PiecewiseConstant2D.build(func)
    p, pdf = dist.sample(u)
    return dict(p=p, pdf=pdf, pdf_at_p=dist.pdf(p), integral=dist.integral)


_U_TABLE = jnp.concatenate([_uniforms(_key(11), 5000), _U_EDGES])


def test_piecewise_sample_pdf_agrees_with_pdf():
    out = _piecewise_1d(jnp.asarray(TABLE_1D), _U_TABLE[:, 0])
    x, index = np.asarray(out["x"]), np.asarray(out["index"])
    assert np.all((x >= 0) & (x < 1))
    np.testing.assert_array_equal(np.floor(x * TABLE_1D.size), index)
    np.testing.assert_allclose(out["pdf"], out["pdf_at_x"], rtol=1e-6)
    np.testing.assert_allclose(out["pdf"], (TABLE_1D / TABLE_1D.mean())[index], rtol=1e-6)
    assert np.all(TABLE_1D[index] > 0)  # empty segments are never chosen
    assert np.all(np.isfinite(np.asarray(out["grad"])))
    out = _piecewise_2d(jnp.asarray(TABLE_2D), _U_TABLE)
    p = np.asarray(out["p"])
    assert np.all((p >= 0) & (p < 1))
    np.testing.assert_allclose(out["pdf"], out["pdf_at_p"], rtol=1e-6)
    column = np.floor(p[:, 0] * TABLE_2D.shape[1]).astype(int)
    row = np.floor(p[:, 1] * TABLE_2D.shape[0]).astype(int)
    np.testing.assert_allclose(out["pdf"], (TABLE_2D / TABLE_2D.mean())[row, column], rtol=1e-6)
    assert np.all(TABLE_2D[row, column] > 0)
    assert float(out["integral"]) == pytest.approx(TABLE_2D.mean(), rel=1e-6)


def test_piecewise_discrete_pmf_matches_values():
    out = _piecewise_1d(jnp.asarray(TABLE_1D), _U_TABLE[:, 0])
    pmf_table = TABLE_1D / TABLE_1D.sum()
    np.testing.assert_allclose(out["pmf"], pmf_table[np.asarray(out["discrete_index"])], rtol=1e-6)
    np.testing.assert_allclose(out["pmf_table"], pmf_table, rtol=1e-6)
    u_remapped = np.asarray(out["u_remapped"])
    assert np.all((u_remapped >= 0) & (u_remapped < 1))
    np.testing.assert_array_equal(out["discrete_index"], out["index"])
    assert float(out["integral"]) == pytest.approx(TABLE_1D.mean(), rel=1e-6)


def test_piecewise_zero_tables_fall_back_to_uniform():
    out = _piecewise_1d(jnp.zeros(5), _U_TABLE[:, 0])
    np.testing.assert_allclose(out["x"], _U_TABLE[:, 0], atol=1e-6)
    np.testing.assert_array_equal(out["pdf"], 1.0)
    np.testing.assert_array_equal(out["pdf_at_x"], 1.0)
    np.testing.assert_allclose(out["pmf"], 0.2, rtol=1e-6)
    assert float(out["integral"]) == 0.0
    assert np.all(np.isfinite(np.asarray(out["grad"])))
    out = _piecewise_2d(jnp.zeros((3, 4)), _U_TABLE)
    np.testing.assert_allclose(out["p"], _U_TABLE, atol=1e-6)
    np.testing.assert_array_equal(out["pdf"], 1.0)
    np.testing.assert_array_equal(out["pdf_at_p"], 1.0)
    assert float(out["integral"]) == 0.0


def test_piecewise_single_segment():
    u = jnp.array([0.0, 0.3, 0.999])
    out = _piecewise_1d(jnp.array([3.0]), u)
    np.testing.assert_allclose(out["x"], u, atol=1e-6)
    np.testing.assert_array_equal(out["pdf"], 1.0)
    np.testing.assert_array_equal(out["index"], 0)


def test_piecewise_rejects_negative_values():
    with pytest.raises(Exception, match="finite, nonnegative"):
        _piecewise_1d(jnp.array([1.0, -1.0, 2.0]), jnp.array([0.5]))

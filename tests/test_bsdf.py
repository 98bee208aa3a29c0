"""Tests of mcrender.bsdf: every BRDF against its pdf, its sampler and physics; delta BSDFs; MERL.

The non-delta models are registered in `BSDFS` as `(name, constructor)` pairs, where the
constructor draws a random-parameter instance from a numpy Generator; a new model is
tested by adding it to the tuple. Every registry test runs on `NUM_PARAMETER_SETS`
instances per model. float64 references are computed in numpy, independently of the
library's code.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from mcrender import stats, warp
from mcrender.bsdf import (
    MERL_SCALE,
    BlinnPhong,
    Dielectric,
    Lambert,
    Measured,
    Mirror,
    ModifiedPhong,
    Phong,
    read_merl,
    tabulate_merl,
    write_merl,
)

SEED = 20241213
NUM_PARAMETER_SETS = 2
NUM_CHI2_SAMPLES = 100_000


# --------------------------------------------------------------------------- registry


def _kd_ks(rng: np.random.Generator, max_total: float = 1.0):
    """Diffuse and specular RGB reflectances with `kd + ks <= max_total` per channel."""
    total = rng.uniform(0.3, max_total, 3)
    kd = total * rng.uniform(0.1, 0.9, 3)
    return kd, total - kd


def _lambert(rng):
    return Lambert(rng.uniform(0.05, 1.0, 3))


def _phong(rng):
    return Phong(*_kd_ks(rng), rng.uniform(2.0, 40.0))


def _modified_phong(rng):
    return ModifiedPhong(*_kd_ks(rng), rng.uniform(2.0, 40.0))


def _blinn_phong(rng):
    return BlinnPhong(*_kd_ks(rng), rng.uniform(4.0, 100.0))


# The tabulated model: a modified Phong BRDF (reciprocal, as the half/difference table
# requires) tabulated at 32 x 32 x 64 nodes. kd + ks <= 0.9 leaves room for the
# interpolation error in the energy test (linear interpolation can overshoot a convex
# tail by a few parts in a thousand).
MEASURED_SAMPLING = (8, 32, 32)


def _measured(rng):
    analytic = ModifiedPhong(*_kd_ks(rng, max_total=0.9), rng.uniform(2.0, 10.0))
    table = tabulate_merl(analytic, (32, 32, 64))
    return Measured(table, sampling_resolution=MEASURED_SAMPLING)


class BSDFCase(NamedTuple):
    """A registry entry: `(name, constructor)`; `chart` marks a piecewise-constant pdf.

    `chart = "measured"`: the pdf is piecewise constant on `Measured`'s equal-area
    sampling grid, whose cells no `(cos theta, phi)` quadrature resolves; the chi-square
    test then runs on the sampling square, where the cells are aligned (see below).
    """

    name: str
    make: object
    chart: str | None = None


BSDFS = (
    BSDFCase("lambert", _lambert),
    BSDFCase("phong", _phong),
    BSDFCase("modified_phong", _modified_phong),
    BSDFCase("blinn_phong", _blinn_phong),
    BSDFCase("measured", _measured, chart="measured"),
)
_CASES = {case.name: (i, case) for i, case in enumerate(BSDFS)}


@functools.cache
def _bsdf(name: str, index: int):
    """The `index`-th random instance of model `name` (built once per test session)."""
    model_index, case = _CASES[name]
    return case.make(np.random.default_rng([SEED, model_index, index]))


INSTANCES = [
    pytest.param(case.name, index, id=f"{case.name}-{index}")
    for case in BSDFS
    for index in range(NUM_PARAMETER_SETS)
]


def _key(*data):
    key = jax.random.key(SEED)
    for d in data:
        key = jax.random.fold_in(key, d)
    return key


# --------------------------------------------------------------------------- batched kernels
# Jitted once per BSDF class (the instance is a traced argument, so every random parameter
# set of a model shares one compile).


@jax.jit
def _eval_pairs(bsdf, wi, wo):
    return jax.vmap(bsdf.eval)(wi, wo)


@jax.jit
def _pdf_pairs(bsdf, wi, wo):
    return jax.vmap(bsdf.pdf)(wi, wo)


@jax.jit
def _sample_batch(bsdf, u, wo):
    """`(wi, weight, pdf)` of the `BSDFSample`s of a batch of uniforms."""
    s = jax.vmap(bsdf.sample, in_axes=(0, None))(u, wo)
    return s.wi, s.weight, s.pdf


@jax.jit
def _fcos_and_pdf_grid(bsdf, wi, wos):
    """`f(wi, wo_k) cos theta_i` of shape (m, k, 3) and `pdf(wi, wo_k)` of shape (m, k)."""

    def fcos_and_pdf(w, o):
        return bsdf.eval(w, o) * jnp.maximum(w[2], 0.0), bsdf.pdf(w, o)

    return jax.vmap(jax.vmap(fcos_and_pdf, in_axes=(None, 0)), in_axes=(0, None))(wi, wos)


@jax.jit
def _parameter_gradients(bsdf, wi, wo, u):
    """Gradients of sum(eval), sum(pdf) and sum(sample weight) with respect to every field."""

    def total(b):
        f = jax.vmap(b.eval)(wi, wo)
        pdf = jax.vmap(b.pdf)(wi, wo)
        weight = jax.vmap(b.sample)(u, wo).weight
        return jnp.sum(f) + jnp.sum(pdf) + jnp.sum(weight)

    return jax.grad(total)(bsdf)


def _direction(theta_deg: float, phi: float) -> np.ndarray:
    t = math.radians(theta_deg)
    return np.array([math.sin(t) * math.cos(phi), math.sin(t) * math.sin(phi), math.cos(t)])


def _random_directions(rng, n, upper=False):
    w = rng.normal(size=(n, 3))
    w /= np.linalg.norm(w, axis=1, keepdims=True)
    if upper:
        w[:, 2] = np.abs(w[:, 2])
    return w


def _f32(x):
    return jnp.asarray(x, dtype=jnp.float32)


# Outgoing directions of the chi-square and consistency tests: the pole, an oblique and a
# grazing direction, at azimuths off the axes (isotropic models must rotate their lobes).
CHI2_WOS = (_direction(0.0, 0.0), _direction(40.0, 1.0), _direction(75.0, 4.0))
# Outgoing directions of the quadrature tests (energy, pdf normalization).
QUADRATURE_WOS = np.stack([_direction(t, 0.7) for t in (0.0, 15.0, 30.0, 45.0, 60.0, 70.0, 80.0)])


# --------------------------------------------------------------------------- support, positivity


@pytest.mark.parametrize(("name", "index"), INSTANCES)
def test_eval_and_pdf_are_finite_nonnegative_and_zero_below_the_horizon(name, index):
    bsdf = _bsdf(name, index)
    rng = np.random.default_rng([SEED, 1, index])
    wi, wo = _random_directions(rng, 20_000), _random_directions(rng, 20_000)
    # Include the exact horizon and the poles.
    special = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.6, 0.0, 0.8]])
    wi = np.concatenate([wi, special, special[[1, 1, 3, 0]]])
    wo = np.concatenate([wo, special[[1, 3, 1, 1]], special])
    f = np.asarray(_eval_pairs(bsdf, _f32(wi), _f32(wo)))
    pdf = np.asarray(_pdf_pairs(bsdf, _f32(wi), _f32(wo)))
    assert f.shape == (wi.shape[0], 3) and pdf.shape == (wi.shape[0],)
    assert np.all(np.isfinite(f)) and np.all(np.isfinite(pdf))
    assert np.all(f >= 0) and np.all(pdf >= 0)
    below = (wi[:, 2] <= 0) | (wo[:, 2] <= 0)
    assert np.all(f[below] == 0) and np.all(pdf[below] == 0)
    # Every model here has a diffuse part or a positive table: f > 0 inside the support.
    inside = (wi[:, 2] > 1e-3) & (wo[:, 2] > 1e-3)
    assert np.all(f[inside].max(axis=1) > 0) and np.all(pdf[inside] > 0)


@pytest.mark.parametrize(("name", "index"), INSTANCES)
def test_sample_outputs_are_finite_and_failures_have_zero_weight(name, index):
    bsdf = _bsdf(name, index)
    u = jax.random.uniform(_key(2, index), (4096, 3))
    edges = jnp.array(
        [[0.0, 0.0, 0.0], [1 - 2**-24] * 3, [0.5, 0.0, 1 - 2**-24], [0.99, 0.5, 0.5]], jnp.float32
    )
    u = jnp.concatenate([u, edges])
    for wo in (*CHI2_WOS, _direction(89.9, 2.0), _direction(120.0, 0.5)):
        wi, weight, pdf = (np.asarray(a) for a in _sample_batch(bsdf, u, _f32(wo)))
        assert np.all(np.isfinite(wi)) and np.all(np.isfinite(weight))
        assert np.all(np.isfinite(pdf)) and np.all(pdf >= 0) and np.all(weight >= 0)
        failed = pdf == 0
        assert np.all(weight[failed] == 0)
        np.testing.assert_allclose(np.linalg.norm(wi[~failed], axis=1), 1.0, atol=1e-5)
        assert np.all(wi[~failed, 2] > 0)
        if wo[2] <= 0:
            assert np.all(failed)


@pytest.mark.parametrize(("name", "index"), INSTANCES)
def test_parameter_gradients_are_finite(name, index):
    # Fitting materials differentiates through eval, pdf and sample: the gradients must be
    # finite everywhere, also on the horizon, at the poles and where a lobe is exactly 0
    # (cos^r at cos = 0 has an infinite d/dr without the double-where guard).
    bsdf = _bsdf(name, index)
    rng = np.random.default_rng([SEED, 14, index])
    wi, wo = _random_directions(rng, 2000), _random_directions(rng, 2000, upper=True)
    special = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [-0.6, 0.0, 0.8], [0.0, 1.0, 0.0]])
    wi = np.concatenate([wi, special, special[[1, 0, 0, 2]]])
    wo = np.concatenate([wo, special[[1, 1, 2, 1]], special])
    u = jax.random.uniform(_key(14, index), (wi.shape[0], 3))
    grads = _parameter_gradients(bsdf, _f32(wi), _f32(wo), u)
    leaves = jax.tree.leaves(grads)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in leaves)
    assert any(np.any(np.asarray(g) != 0) for g in leaves)


# --------------------------------------------------------------------------- reciprocity


@pytest.mark.parametrize(("name", "index"), INSTANCES)
def test_reciprocity(name, index):
    # f(wi, wo) = f(wo, wi) up to float32 rounding: both orders compute the same
    # quantities (cos alpha, the half vector, phi_d mod pi) from permuted inputs.
    bsdf = _bsdf(name, index)
    if not bsdf.is_reciprocal:
        pytest.skip(f"{name} declares is_reciprocal = False (see the non-reciprocity test)")
    rng = np.random.default_rng([SEED, 3, index])
    wi, wo = (
        _f32(_random_directions(rng, 20_000, upper=True)),
        _f32(_random_directions(rng, 20_000, upper=True)),
    )
    forward = np.asarray(_eval_pairs(bsdf, wi, wo))
    backward = np.asarray(_eval_pairs(bsdf, wo, wi))
    np.testing.assert_allclose(forward, backward, rtol=1e-3, atol=1e-6 * forward.max())


def _np_to_world(w, n):
    """`w` given in a frame around the unit vectors `n` (numpy, Duff et al.'s basis)."""
    sign = np.where(n[:, 2] >= 0, 1.0, -1.0)
    a = -1.0 / (sign + n[:, 2])
    b = n[:, 0] * n[:, 1] * a
    s = np.stack([1 + sign * n[:, 0] ** 2 * a, sign * b, -sign * n[:, 0]], -1)
    t = np.stack([b, sign + n[:, 1] ** 2 * a, -n[:, 1]], -1)
    return w[:, :1] * s + w[:, 1:2] * t + w[:, 2:] * n


def test_lecture_phong_is_not_reciprocal():
    # Recorded asymmetry: for the specular part alone, f(wi, wo) / f(wo, wi) =
    # cos theta_o / cos theta_i exactly, which is far from 1 for unequal elevations.
    bsdf = Phong(kd=0.0, ks=1.0, exponent=8.0)
    assert not Phong.is_reciprocal
    rng = np.random.default_rng([SEED, 4])
    wo = _random_directions(rng, 5000, upper=True)
    u = rng.uniform(size=(5000, 2))
    cos, phi = u[:, 0] ** (1 / 9), 2 * np.pi * u[:, 1]  # a cos^8 lobe
    sin = np.sqrt(1 - cos**2)
    lobe = np.stack([sin * np.cos(phi), sin * np.sin(phi), cos], -1)
    wi = _np_to_world(lobe, wo * [-1, -1, 1])  # around the mirror direction of wo
    keep = (wi[:, 2] > 0.05) & (np.abs(wi[:, 2] - wo[:, 2]) > 0.2)
    wi, wo = wi[keep], wo[keep]
    forward = np.asarray(_eval_pairs(bsdf, _f32(wi), _f32(wo)))[:, 0]
    backward = np.asarray(_eval_pairs(bsdf, _f32(wo), _f32(wi)))[:, 0]
    np.testing.assert_allclose(forward / backward, wo[:, 2] / wi[:, 2], rtol=1e-3)
    assert np.min(np.abs(forward / backward - 1.0)) > 0.05
    assert keep.sum() > 1000


# --------------------------------------------------------------------------- quadrature tests


def _quadrature(bsdf, resolution):
    """`(int f cos dw_i (k, 3), int pdf dw_i (k,))` over the hemisphere for QUADRATURE_WOS."""
    wos = _f32(QUADRATURE_WOS)

    def integrand(wi):
        fcos, pdf = _fcos_and_pdf_grid(bsdf, wi, wos)
        return jnp.concatenate([fcos.reshape(wi.shape[0], -1), pdf], axis=1)

    total = stats.integrate_hemisphere(integrand, resolution)
    k = wos.shape[0]
    return total[: 3 * k].reshape(k, 3), total[3 * k :]


@functools.cache
def _quadratures(name, index):
    """The integrals at two resolutions and their error estimate.

    Composite 4-point Gauss-Legendre in (cos theta, phi) converges at least linearly
    even where an integrand has kinks (lobe edges, the Phong lobe cut by the horizon),
    so the error of the finer result is below the difference between the two
    resolutions (Richardson); we allow twice that plus 1e-4 for the float32 integrand.
    """
    bsdf = _bsdf(name, index)
    coarse = _quadrature(bsdf, (48, 96))
    fine = _quadrature(bsdf, (96, 192))
    tol = tuple(2.0 * np.abs(f - c) + 1e-4 for f, c in zip(fine, coarse, strict=True))
    return fine, tol


# The models whose docstrings state that directional_albedo is exact at normal incidence
# (Lambert everywhere; for the Phong variants the lobe then lies entirely above the
# horizon and integrates to ks).
EXACT_ALBEDO_AT_NORMAL_INCIDENCE = (Lambert, Phong, ModifiedPhong)


@pytest.mark.parametrize(("name", "index"), INSTANCES)
def test_energy_conservation(name, index):
    # rho(wo) = int f cos dw_i <= 1 for all the wo (kd + ks <= 1 per channel), and
    # rho(wo) <= directional_albedo(wo) where the model states an upper bound (the
    # analytic models) or ~= it where the model tabulates an estimate (Measured, whose
    # midpoint rule on a 32 x 32 equal-area grid of a smooth lobe is good to ~1e-2).
    bsdf = _bsdf(name, index)
    (rho, _), (tol, _) = _quadratures(name, index)
    print(f"\nalbedo {name}-{index}: {rho.max(axis=1)} (tolerance {tol.max():.2g})")
    assert np.all(rho <= 1.0 + tol)
    stated = np.asarray(jax.vmap(bsdf.directional_albedo)(_f32(QUADRATURE_WOS)))
    if isinstance(bsdf, Measured):
        np.testing.assert_allclose(rho, stated, rtol=2e-2, atol=tol.max())
    else:
        assert np.all(rho <= stated + tol)
    if isinstance(bsdf, EXACT_ALBEDO_AT_NORMAL_INCIDENCE):  # QUADRATURE_WOS[0] is the pole
        np.testing.assert_allclose(rho[0], stated[0], atol=tol[0].max())


@pytest.mark.parametrize(("name", "index"), INSTANCES)
def test_pdf_integrates_to_one_minus_the_failure_rate(name, index):
    # int_H pdf dw = 1 - P(sample fails) (a lobe sample below the horizon), and <= 1.
    # P(fail) is estimated from N samples (binomial standard error); the threshold is
    # the Sidak-corrected two-sided normal quantile for all the (instance, wo) checks
    # of this test, so its family-wise false-alarm rate is 1%.
    bsdf = _bsdf(name, index)
    (_, integral), (_, tol) = _quadratures(name, index)
    assert np.all(integral <= 1.0 + tol)
    n = NUM_CHI2_SAMPLES
    alpha = stats.sidak_significance(0.01, len(INSTANCES) * len(QUADRATURE_WOS))
    z = scipy.stats.norm.isf(alpha / 2)
    for k, wo in enumerate(QUADRATURE_WOS):
        u = jax.random.uniform(_key(5, _CASES[name][0], index, k), (n, 3))
        _, _, pdf = _sample_batch(bsdf, u, _f32(wo))
        p_fail = float(np.mean(np.asarray(pdf) == 0))
        stderr = math.sqrt(max(p_fail * (1 - p_fail), 1.0 / n) / n)
        assert abs(integral[k] - (1.0 - p_fail)) <= tol[k] + z * stderr, (k, p_fail)


# --------------------------------------------------------------------------- chi-square

# Every chi-square test of the registry uses the Sidak-corrected level for the whole
# family, so the probability that any of them fails although every sampler is correct is
# 1 - (1 - alpha_1)^m = 1% (exact for independent tests; seeds are fixed, so CI either
# always or never sees such a false alarm).
CHI2_CASES = [
    pytest.param(p.values[0], p.values[1], k, id=f"{p.id}-wo{k}")
    for p in INSTANCES
    for k in range(len(CHI2_WOS))
]
NUM_CHI2_TESTS = len(CHI2_CASES)
SIGNIFICANCE = 0.01


def _sample_fn(bsdf, wo):
    """`sample_fn(key, n)` for `stats.chi2_test`: the sampled `wi`, NaN rows where it failed."""

    def sample(key, n):
        wi, _, pdf = _sample_batch(bsdf, jax.random.uniform(key, (n, 3)), _f32(wo))
        wi, pdf = np.asarray(wi), np.asarray(pdf)
        return np.where((pdf > 0)[:, None], wi, np.nan)

    return sample


def _pdf_fn(bsdf, wo):
    wo = _f32(wo)
    return lambda wi: _pdf_pairs(bsdf, wi, jnp.broadcast_to(wo, wi.shape))


# `Measured`'s pdf is piecewise constant on the cells of its equal-area sampling square
# (concentric disk map, then the Lambert lift `(d sqrt(2 - |d|^2), 1 - |d|^2)`, rotated by
# phi_o), so the test maps the samples to that square, where the chi-square cells align
# with the table's and the cell integrals are exact; the density there is 2 pi pdf(wi)
# (d omega = 2 pi dx dy). The chart is written here from the warp's concentric maps.
def _chart_from_square(p, wo):
    d = warp.square_to_uniform_disk_concentric(p)
    r2 = jnp.sum(d * d, axis=-1, keepdims=True)
    w = jnp.concatenate([d * jnp.sqrt(jnp.maximum(2.0 - r2, 0.0)), 1.0 - r2], axis=-1)
    phi = jnp.arctan2(wo[1], wo[0])
    c, s = jnp.cos(phi), jnp.sin(phi)
    return jnp.stack(
        [w[..., 0] * c - w[..., 1] * s, w[..., 0] * s + w[..., 1] * c, w[..., 2]], axis=-1
    )


def _chart_to_square(w, wo):
    phi = math.atan2(wo[1], wo[0])
    c, s = math.cos(phi), math.sin(phi)
    x, y = w[..., 0] * c + w[..., 1] * s, w[..., 1] * c - w[..., 0] * s
    scale = 1.0 / np.sqrt(1.0 + np.clip(w[..., 2], 0.0, 1.0))
    return np.asarray(
        warp.uniform_disk_concentric_to_square(_f32(np.stack([x * scale, y * scale], -1)))
    )


def _chi2(bsdf, case, wo, key, **kwargs):
    if case.chart == "measured":
        sample = _sample_fn(bsdf, wo)
        pdf = _pdf_fn(bsdf, wo)
        return stats.chi2_test(
            lambda key, n: _chart_to_square(sample(key, n), wo),
            lambda p: 2.0 * jnp.pi * pdf(_chart_from_square(p, _f32(wo))),
            "square",
            key=key,
            resolution=MEASURED_SAMPLING[1:],
            **kwargs,
        )
    return stats.chi2_test(
        _sample_fn(bsdf, wo),
        _pdf_fn(bsdf, wo),
        "hemisphere",
        key=key,
        resolution=(20, 40),
        **kwargs,
    )


CHI2_P_VALUES = []


@pytest.mark.parametrize(("name", "index", "k"), CHI2_CASES)
def test_chi2_sample_matches_pdf(name, index, k):
    model_index, case = _CASES[name]
    result = _chi2(
        _bsdf(name, index),
        case,
        CHI2_WOS[k],
        _key(6, model_index, index, k),
        num_samples=NUM_CHI2_SAMPLES,
        significance=SIGNIFICANCE,
        num_tests=NUM_CHI2_TESTS,
    )
    print(f"\nchi2 p-value {name}-{index}-wo{k}: {result.p_value:.4g} ({result})")
    assert result.passed, str(result)


def test_chi2_detects_a_missing_jacobian():
    # Negative control: Blinn-Phong samples against the mixture pdf *without* the
    # 1 / (4 wo.h) Jacobian of the half-vector reflection (a classic bug), rescaled to
    # the true pdf's integral so that only its shape is wrong. Must be rejected at the
    # same corrected level, or the tests above could not tell such a pdf apart.
    bsdf = BlinnPhong(kd=0.2, ks=0.7, exponent=30.0)
    wo = _direction(60.0, 0.5)
    p_s = 0.7 / 0.9

    def wrong(wi):
        h = wi + _f32(wo)[None, :]
        h = h / jnp.linalg.norm(h, axis=-1, keepdims=True)
        lobe = warp.square_to_blinn_phong_half_pdf(h, 30.0)
        return jnp.where(wi[:, 2] > 0, p_s * lobe + (1 - p_s) * wi[:, 2] / jnp.pi, 0.0)

    scale = stats.integrate_hemisphere(_pdf_fn(bsdf, wo), (40, 80)) / stats.integrate_hemisphere(
        wrong, (40, 80)
    )
    result = stats.chi2_test(
        _sample_fn(bsdf, wo),
        lambda wi: scale * wrong(wi),
        "hemisphere",
        key=_key(7),
        num_samples=NUM_CHI2_SAMPLES,
        resolution=(20, 40),
        significance=SIGNIFICANCE,
        num_tests=NUM_CHI2_TESTS,
    )
    print(f"\nmissing-Jacobian control p-value: {result.p_value:.3g}")
    assert not result.passed


# --------------------------------------------------------------------------- sample consistency


@pytest.mark.parametrize(("name", "index"), INSTANCES)
def test_sample_weight_and_pdf_agree_with_eval_and_pdf(name, index):
    # weight = f cos / pdf and the returned pdf = pdf(wi, wo), wherever sampling succeeded;
    # float32 rounding only (the same formulas on the same inputs).
    bsdf = _bsdf(name, index)
    u = jax.random.uniform(_key(8, index), (8192, 3))
    for wo in CHI2_WOS:
        wi, weight, pdf = _sample_batch(bsdf, u, _f32(wo))
        wo_b = jnp.broadcast_to(_f32(wo), wi.shape)
        f = np.asarray(_eval_pairs(bsdf, wi, wo_b))
        pdf_again = np.asarray(_pdf_pairs(bsdf, wi, wo_b))
        wi, weight, pdf = np.asarray(wi), np.asarray(weight), np.asarray(pdf)
        ok = pdf > 0
        assert ok.mean() > 0.5
        np.testing.assert_allclose(pdf[ok], pdf_again[ok], rtol=1e-5)
        expected = f[ok] * wi[ok, 2:3] / pdf[ok, None]
        np.testing.assert_allclose(weight[ok], expected, rtol=1e-4, atol=1e-7)


# --------------------------------------------------------------------------- delta BSDFs


def test_mirror_reflects_exactly():
    bsdf = Mirror(reflectance=jnp.array([0.9, 0.5, 0.2]))
    assert Mirror.is_delta and Mirror().reflectance.shape == (3,)
    rng = np.random.default_rng([SEED, 9])
    wo = _random_directions(rng, 1000)
    u = jax.random.uniform(_key(9), (1000, 3))
    s = jax.vmap(bsdf.sample)(u, _f32(wo))
    wi, weight, pdf = (np.asarray(a) for a in (s.wi, s.weight, s.pdf))
    above = wo[:, 2] > 0
    np.testing.assert_array_equal(wi, np.asarray(_f32(wo)) * np.array([-1, -1, 1], np.float32))
    np.testing.assert_array_equal(
        weight[above], np.broadcast_to(np.float32([0.9, 0.5, 0.2]), (above.sum(), 3))
    )
    np.testing.assert_array_equal(pdf, np.where(above, 1.0, 0.0))
    np.testing.assert_array_equal(weight[~above], 0.0)
    assert np.all(np.asarray(_eval_pairs(bsdf, _f32(wi), _f32(wo))) == 0)
    assert np.all(np.asarray(_pdf_pairs(bsdf, _f32(wi), _f32(wo))) == 0)


def _fresnel_reference(cos_o: float, eta_o: float, eta_t: float) -> float:
    """Fresnel's sine and tangent laws in float64 (independent of the library's form)."""
    theta_o = math.acos(cos_o)
    sin_t = eta_o / eta_t * math.sin(theta_o)
    if sin_t >= 1.0:
        return 1.0
    theta_t = math.asin(sin_t)
    if theta_o == 0.0:
        return ((eta_t - eta_o) / (eta_t + eta_o)) ** 2
    r_s = -math.sin(theta_o - theta_t) / math.sin(theta_o + theta_t)
    r_p = math.tan(theta_o - theta_t) / math.tan(theta_o + theta_t)
    return 0.5 * (r_s * r_s + r_p * r_p)


# (eta, theta_o in degrees, wo outside?) with sin theta_o < critical when inside.
DIELECTRIC_CASES = [
    (1.5, 0.0, True),
    (1.5, 30.0, True),
    (1.5, 60.0, True),
    (1.5, 85.0, True),
    (1.33, 70.0, True),
    (2.4, 45.0, True),
    (1.5, 20.0, False),
    (1.5, 40.0, False),
    (2.4, 20.0, False),
]
NUM_DIELECTRIC_SAMPLES = 20_000


def _dielectric_samples(eta, theta, outside, seed):
    wo = _direction(theta, 0.8)
    if not outside:
        wo[2] = -wo[2]
    bsdf = Dielectric(eta)
    u = jax.random.uniform(_key(10, seed), (NUM_DIELECTRIC_SAMPLES, 3))
    wi, weight, pdf = (np.asarray(a, np.float64) for a in _sample_batch(bsdf, u, _f32(wo)))
    eta_o, eta_t = (1.0, eta) if outside else (eta, 1.0)
    return bsdf, wo, wi, weight, pdf, eta_o, eta_t


@pytest.mark.parametrize(("eta", "theta", "outside"), DIELECTRIC_CASES)
def test_dielectric_fresnel_snell_and_weights(eta, theta, outside):
    seed = DIELECTRIC_CASES.index((eta, theta, outside))
    bsdf, wo, wi, weight, pdf, eta_o, eta_t = _dielectric_samples(eta, theta, outside, seed)
    F = _fresnel_reference(abs(wo[2]), eta_o, eta_t)
    reflected = wi[:, 2] * wo[2] > 0
    # Binomial test of the reflected fraction against F; Sidak-corrected two-sided normal
    # quantile over the cases of this test (family-wise false-alarm rate 1%).
    n = NUM_DIELECTRIC_SAMPLES
    z = scipy.stats.norm.isf(stats.sidak_significance(0.01, len(DIELECTRIC_CASES)) / 2)
    assert abs(reflected.sum() - n * F) <= z * math.sqrt(n * F * (1 - F)), (reflected.mean(), F)
    # The pdf is the discrete probability of the chosen event.
    np.testing.assert_allclose(pdf[reflected], F, rtol=1e-5)
    np.testing.assert_allclose(pdf[~reflected], 1 - F, rtol=1e-5)
    # Reflection: the mirror direction, weight 1.
    np.testing.assert_allclose(
        wi[reflected], np.broadcast_to(wo * [-1, -1, 1], wi[reflected].shape), atol=1e-6
    )
    np.testing.assert_allclose(weight[reflected], 1.0, rtol=1e-6)
    # Refraction: opposite side, Snell's law eta_o sin_o = eta_t sin_t, opposite azimuth,
    # unit length, radiance weight (eta_o / eta_t)^2.
    t = wi[~reflected]
    assert np.all(t[:, 2] * wo[2] < 0)
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-6)
    sin_o = math.hypot(wo[0], wo[1])
    np.testing.assert_allclose(eta_t * np.hypot(t[:, 0], t[:, 1]), eta_o * sin_o, atol=1e-6)
    if sin_o > 0:
        np.testing.assert_allclose(
            t[:, :2] / np.hypot(t[:, 0], t[:, 1])[:, None],
            np.broadcast_to(-wo[:2] / sin_o, (t.shape[0], 2)),
            atol=1e-5,
        )
    np.testing.assert_allclose(weight[~reflected], (eta_o / eta_t) ** 2, rtol=1e-5)
    # Energy: undoing the radiance scaling, every sample carries exactly the power it
    # should (E = 1 for clear glass); the radiance weights average to
    # F + (1 - F) (eta_o / eta_t)^2, which is also the stated directional albedo.
    power = np.where(reflected, 1.0, (eta_t / eta_o) ** 2)[:, None] * weight
    np.testing.assert_allclose(power, 1.0, rtol=1e-5)
    expected = F + (1 - F) * (eta_o / eta_t) ** 2
    result = stats.mean_test(weight[:, 0], expected)
    assert result.p_value > stats.sidak_significance(0.01, len(DIELECTRIC_CASES)), result
    albedo = np.asarray(bsdf.directional_albedo(_f32(wo)))
    np.testing.assert_allclose(albedo, expected, rtol=1e-5)
    wo_b = _f32(np.broadcast_to(wo, wi.shape))
    assert np.all(np.asarray(_eval_pairs(bsdf, _f32(wi), wo_b)) == 0)
    assert np.all(np.asarray(_pdf_pairs(bsdf, _f32(wi), wo_b)) == 0)


def test_dielectric_gradients_are_finite():
    # d/d eta of the sampled weight and event probability, across normal incidence,
    # grazing angles, the critical angle and total internal reflection.
    wo = np.stack([_direction(t, 0.3) for t in (0.0, 30.0, 89.9, 90.0)])
    wo = np.concatenate([wo, wo * [1, 1, -1], [_direction(41.81, 0.0) * [1, 1, -1]]])
    u = jax.random.uniform(_key(15), (wo.shape[0], 3))

    def total(eta):
        s = jax.vmap(Dielectric(eta).sample)(u, _f32(wo))
        return jnp.sum(s.weight) + jnp.sum(s.pdf)

    for eta in (1.0, 1.5, 2.4):
        assert np.isfinite(float(jax.grad(total)(eta)))


@pytest.mark.parametrize("theta", [42.0, 60.0, 89.0])
def test_dielectric_total_internal_reflection(theta):
    # Inside glass of index 1.5 the critical angle is asin(1 / 1.5) = 41.81 degrees: past
    # it, every sample reflects (probability 1, weight 1).
    _, wo, wi, weight, pdf, _, _ = _dielectric_samples(1.5, theta, False, 100 + int(theta))
    assert np.all(wi[:, 2] < 0)
    np.testing.assert_allclose(wi, np.broadcast_to(wo * [-1, -1, 1], wi.shape), atol=1e-6)
    np.testing.assert_array_equal(pdf, 1.0)
    np.testing.assert_array_equal(weight, 1.0)


# --------------------------------------------------------------------------- MERL files
# A reference of the MERL conventions written from the database's own C++ reader
# (BRDFRead.cpp): half/difference angles with acos/atan2 and Rodrigues rotations, float64.


def _np_rotate(v, axis, angle):
    c, s = np.cos(angle)[..., None], np.sin(angle)[..., None]
    axis = np.broadcast_to(axis, v.shape)
    return v * c + axis * np.sum(axis * v, -1, keepdims=True) * (1 - c) + np.cross(axis, v) * s


_NORMAL, _BINORMAL = np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])


def _np_half_diff(wi, wo):
    h = wi + wo
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    theta_h = np.arccos(np.clip(h[..., 2], -1, 1))
    phi_h = np.arctan2(h[..., 1], h[..., 0])
    d = _np_rotate(_np_rotate(wi, _NORMAL, -phi_h), _BINORMAL, -theta_h)
    return theta_h, np.arccos(np.clip(d[..., 2], -1, 1)), np.arctan2(d[..., 1], d[..., 0])


def _np_node_directions(theta_h, theta_d, phi_d):
    d = np.stack(
        [np.sin(theta_d) * np.cos(phi_d), np.sin(theta_d) * np.sin(phi_d), np.cos(theta_d)], -1
    )
    wi = _np_rotate(d, _BINORMAL, theta_h)
    h = np.stack([np.sin(theta_h), np.zeros_like(theta_h), np.cos(theta_h)], -1)
    return wi, 2 * np.sum(wi * h, -1, keepdims=True) * h - wi


def _np_modified_phong(kd, ks, r, wi, wo):
    cos_alpha = np.maximum(np.sum(wi * wo * [-1, -1, 1], -1), 0.0)
    f = kd / np.pi + ks * (r + 2) / (2 * np.pi) * cos_alpha[..., None] ** r
    return np.where(((wi[..., 2] > 0) & (wo[..., 2] > 0))[..., None], f, 0.0)


MERL_MODEL = dict(kd=np.array([0.2, 0.3, 0.4]), ks=np.array([0.6, 0.5, 0.3]), r=12.0)


@pytest.fixture(scope="module")
def merl_file(tmp_path_factory):
    """A full-size MERL file written from a modified Phong BRDF."""
    path = tmp_path_factory.mktemp("merl") / "modified_phong.binary"
    model = ModifiedPhong(MERL_MODEL["kd"], MERL_MODEL["ks"], MERL_MODEL["r"])
    write_merl(path, tabulate_merl(model))
    return path


def test_merl_file_follows_the_reference_layout(merl_file):
    dims = np.fromfile(merl_file, dtype="<i4", count=3)
    assert tuple(dims) == (90, 90, 180)
    raw = np.fromfile(merl_file, dtype="<f8", offset=12)
    n = 90 * 90 * 180
    assert raw.size == 3 * n
    rng = np.random.default_rng([SEED, 11])
    i, j, k = rng.integers(0, 90, 5000), rng.integers(0, 90, 5000), rng.integers(0, 180, 5000)
    wi, wo = _np_node_directions((i / 90) ** 2 * np.pi / 2, j / 90 * np.pi / 2, k / 180 * np.pi)
    index = k + j * 180 + i * 180 * 90  # lookup_brdf_val's index
    stored = np.stack([raw[index + c * n] * MERL_SCALE[c] for c in range(3)], -1)
    valid = (wi[:, 2] > 1e-6) & (wo[:, 2] > 1e-6)
    expected = _np_modified_phong(**MERL_MODEL, wi=wi[valid], wo=wo[valid])
    np.testing.assert_allclose(stored[valid], expected, rtol=2e-4, atol=1e-6)
    invalid = (wi[:, 2] < -1e-6) | (wo[:, 2] < -1e-6)
    assert invalid.sum() > 100 and np.all(stored[invalid] < 0)  # unmeasured


def _second_difference_bound(table, x):
    """A bound on the trilinear interpolation error at the continuous table coordinates `x`.

    On a cell of unit width, linear interpolation errs by at most max|g''| / 8 along each
    axis, and the multilinear error is at most the sum over the axes. max|g''| on the cell
    is estimated by the largest second difference of the nodes at its corners, times a
    safety factor of 2 (a second difference is g'' at some point within two cells).
    """
    shape = table.shape[:3]
    lower = [np.clip(np.floor(x[:, a]).astype(int), 0, shape[a] - 2) for a in range(3)]
    lower[2] = np.floor(x[:, 2]).astype(int) % shape[2]
    bound = 0.0
    for axis in range(3):
        if axis == 2:
            second = np.roll(table, 1, 2) - 2 * table + np.roll(table, -1, 2)
        else:
            t = np.moveaxis(table, axis, 0)
            inner = t[:-2] - 2 * t[1:-1] + t[2:]
            second = np.moveaxis(np.concatenate([inner[:1], inner, inner[-1:]]), 0, axis)
        corner_max = 0.0
        for dh in (0, 1):
            for dd in (0, 1):
                for dp in (0, 1):
                    ih = np.minimum(lower[0] + dh, shape[0] - 1)
                    jd = np.minimum(lower[1] + dd, shape[1] - 1)
                    kp = (lower[2] + dp) % shape[2]
                    corner_max = np.maximum(corner_max, np.abs(second[ih, jd, kp]))
        bound = bound + corner_max / 8
    return 2.0 * bound


def test_merl_round_trip_reproduces_the_model(merl_file):
    table = read_merl(merl_file)
    assert table.shape == (90, 90, 180, 3) and np.all(table >= 0)
    bsdf = Measured.from_merl(merl_file, sampling_resolution=(4, 16, 16))
    rng = np.random.default_rng([SEED, 12])
    # At the nodes the interpolant is the stored value: the library's half/difference
    # coordinates and node mapping agree with the MERL reference up to float32 rounding.
    i, j, k = rng.integers(0, 90, 3000), rng.integers(0, 90, 3000), rng.integers(0, 180, 3000)
    wi, wo = _np_node_directions((i / 90) ** 2 * np.pi / 2, j / 90 * np.pi / 2, k / 180 * np.pi)
    valid = (wi[:, 2] > 0.05) & (wo[:, 2] > 0.05)
    got = np.asarray(_eval_pairs(bsdf, _f32(wi[valid]), _f32(wo[valid])))
    np.testing.assert_allclose(got, table[i[valid], j[valid], k[valid]], rtol=2e-3, atol=1e-5)
    # Between the nodes: the analytic model within the interpolation error bound, for
    # directions up to 60 degrees (whose cells hold no unmeasured node).
    wi = _random_directions(rng, 20_000, upper=True)
    wo = _random_directions(rng, 20_000, upper=True)
    keep = (wi[:, 2] > 0.5) & (wo[:, 2] > 0.5)
    wi, wo = wi[keep], wo[keep]
    theta_h, theta_d, phi_d = _np_half_diff(wi, wo)
    x = np.stack(
        [
            90 * np.sqrt(theta_h / (np.pi / 2)),
            90 * theta_d / (np.pi / 2),
            180 * np.mod(phi_d, np.pi) / np.pi,
        ],
        -1,
    )
    bound = _second_difference_bound(table, x) + 1e-4 * table.max()
    got = np.asarray(_eval_pairs(bsdf, _f32(wi), _f32(wo)))
    expected = _np_modified_phong(**MERL_MODEL, wi=wi, wo=wo)
    error = np.abs(got - expected)
    print(f"\nMERL round trip: max error {error.max():.3g}, max bound {bound.max():.3g}")
    assert np.all(error <= bound)
    assert np.median(bound / expected) < 0.02  # the bound is informative, not vacuous


def test_merl_writer_and_reader_round_trip_small_tables(tmp_path):
    rng = np.random.default_rng([SEED, 13])
    table = rng.uniform(0.0, 3.0, (6, 5, 8, 3))
    table[0, 0, 0] = -1.0  # unmeasured
    path = tmp_path / "small.binary"
    write_merl(path, table)
    back = read_merl(path)
    expected = np.where(table >= 0, table, 0.0)
    np.testing.assert_allclose(back, expected, rtol=1e-14)


@pytest.mark.parametrize("corruption", ["truncated", "too_short", "bad_header", "extra_bytes"])
def test_read_merl_rejects_corrupt_files(tmp_path, corruption):
    path = tmp_path / f"{corruption}.binary"
    write_merl(path, np.ones((4, 4, 8, 3)))
    data = path.read_bytes()
    data = {
        "truncated": data[:-100],
        "too_short": data[:7],
        "bad_header": np.array([4, -4, 8], "<i4").tobytes() + data[12:],
        "extra_bytes": data + b"\0" * 8,
    }[corruption]
    path.write_bytes(data)
    with pytest.raises(ValueError, match=str(path.name)):
        read_merl(path)

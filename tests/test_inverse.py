"""Tests of mcrender.inverse: losses, constraints, the decorrelated gradient, fit, fit_brdf.

Statistical tests use fixed keys and z-tests at a two-sided false-alarm rate of 1e-6
(|z| < 4.89); deterministic fits are checked against the accuracy their own noise
allows (the linearized covariance of the fixed-key optimum).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mcrender
from mcrender import inverse, parameters, scenes
from mcrender.bsdf import BlinnPhong, Dielectric, Lambert, Measured, Mirror, Phong, tabulate_merl
from mcrender.integrators import DirectLighting
from mcrender.inverse import (
    FitResult,
    bsdf_constraints,
    decorrelated_l2,
    fit,
    fit_brdf,
    l2,
    log_positive,
    positive,
    relative_l2,
    unconstrained,
    unit_interval,
)

Z_CRIT = 4.89  # two-sided normal quantile for a false-alarm rate of 1e-6


# --------------------------------------------------------------------------- losses


def test_losses_on_small_arrays():
    image = jnp.array([[1.0, 2.0], [3.0, 0.5]])
    target = jnp.array([[0.0, 2.0], [1.0, 1.0]])
    assert float(l2(image, target)) == pytest.approx((1 + 0 + 4 + 0.25) / 4)
    expected = (1 / 0.01 + 0 + 4 / 1.01 + 0.25 / 1.01) / 4
    assert float(relative_l2(image, target)) == pytest.approx(expected, rel=1e-6)
    assert float(relative_l2(image, target, eps=1.0)) == pytest.approx(
        (1 / 1 + 0 + 4 / 2 + 0.25 / 2) / 4, rel=1e-6
    )


# --------------------------------------------------------------------------- constraints

CONSTRAINTS = [unconstrained, unit_interval, positive, log_positive]
DOMAIN_POINTS = {
    "Unconstrained": [-30.0, -1.0, 0.0, 2.5, 40.0],
    "UnitInterval": [1e-4, 0.05, 0.5, 0.9, 0.9999],
    "Positive": [1e-4, 0.3, 1.0, 20.0, 80.0],
    "LogPositive": [1e-4, 0.3, 1.0, 20.0, 1e4],
}


@pytest.mark.parametrize("c", CONSTRAINTS, ids=lambda c: type(c).__name__)
def test_constraints_round_trip(c):
    x = jnp.asarray(DOMAIN_POINTS[type(c).__name__], jnp.float32)
    np.testing.assert_allclose(c.forward(c.inverse(x)), x, rtol=2e-5, atol=1e-6)
    u = jnp.linspace(-6.0, 6.0, 13)
    np.testing.assert_allclose(c.inverse(c.forward(u)), u, rtol=1e-4, atol=3e-4)
    assert np.all(c.contains(np.asarray(c.forward(u))))
    # The derivative of forward is finite and positive (a usable reparametrization).
    slopes = jax.vmap(jax.grad(c.forward))(u)
    assert np.all(np.isfinite(slopes)) and np.all(slopes > 0)


def test_constraints_reject_points_outside_their_domain():
    assert not unit_interval.contains(np.array(1.0))
    assert not unit_interval.contains(np.array(0.0))
    assert not positive.contains(np.array(0.0))
    assert not log_positive.contains(np.array(-1.0))


def test_bsdf_constraints_name_the_natural_domains():
    phong = bsdf_constraints(Phong(0.5, 0.3, 20.0))
    assert isinstance(phong.kd, inverse.UnitInterval)
    assert isinstance(phong.ks, inverse.UnitInterval)
    assert isinstance(phong.exponent, inverse.LogPositive)
    assert isinstance(bsdf_constraints(Lambert(0.5)).albedo, inverse.UnitInterval)
    # Read from each model's parameter_domains: a mirror's reflectance, a glass's eta.
    assert isinstance(bsdf_constraints(Mirror(0.9)).reflectance, inverse.UnitInterval)
    assert isinstance(bsdf_constraints(Dielectric(1.5)).eta, inverse.Positive)
    for model in (Phong(0.5, 0.3, 20.0), Lambert(0.5), Mirror(0.9), Dielectric(1.5)):
        leaves = jax.tree.leaves(
            bsdf_constraints(model), is_leaf=lambda x: isinstance(x, inverse.AbstractConstraint)
        )
        assert len(leaves) == len(type(model).parameter_domains)


# --------------------------------------------------------------------------- a toy "render"
# A 16x16 RGB image: a diffuse term `albedo * S(x)` and a highlight `ks (r/8)
# exp(-r d²)` whose width is set by the exponent `r`, plus Gaussian pixel noise of
# standard deviation SIGMA drawn from the key (additive: independent of the parameters).

SIGMA = 0.01
TRUTH = {"albedo": jnp.array([0.6, 0.3, 0.1]), "ks": jnp.array(0.5), "exponent": jnp.array(8.0)}
TOY_CONSTRAINTS = {"albedo": unit_interval, "ks": unit_interval, "exponent": log_positive}
_Y, _X = jnp.meshgrid(jnp.linspace(-1, 1, 16), jnp.linspace(-1, 1, 16), indexing="ij")


def clean_image(p):
    shading = 0.5 * (1.0 + _X) + 0.2
    d2 = (_X - 0.3) ** 2 + (_Y + 0.2) ** 2
    highlight = p["ks"] * p["exponent"] / 8.0 * jnp.exp(-p["exponent"] * d2)
    return shading[..., None] * p["albedo"][None, None, :] + highlight[..., None]


def noisy_image(p, key):
    return clean_image(p) + SIGMA * jax.random.normal(key, (16, 16, 3))


def _flat(p):
    return np.concatenate([np.ravel(np.asarray(p[k], np.float64)) for k in TRUTH])


@pytest.fixture(scope="module")
def toy_floor():
    """The standard deviations of the fixed-key least-squares optimum: `σ sqrt(diag (JᵀJ)⁻¹)`."""
    jac = jax.jacfwd(clean_image)(TRUTH)
    J = np.concatenate([np.asarray(jac[k]).reshape(16 * 16 * 3, -1) for k in TRUTH], axis=1)
    return SIGMA * np.sqrt(np.diag(np.linalg.inv(J.T @ J)))


START = {"albedo": np.array([0.5, 0.5, 0.5]), "ks": 0.2, "exponent": 3.0}
NEAR_START = {"albedo": np.array([0.55, 0.35, 0.12]), "ks": 0.45, "exponent": 7.0}


@pytest.mark.parametrize(
    "method, start",
    [
        ("fixed_key_levenberg_marquardt", START),
        ("bfgs", START),
        ("fixed_key_gauss_newton", NEAR_START),
    ],
)
def test_fit_converges_on_a_fixed_key(method, start, toy_floor):
    key = jax.random.key(1)
    target = clean_image(TRUTH)
    result = fit(noisy_image, start, target, key=key, method=method, constraints=TOY_CONSTRAINTS)
    assert isinstance(result, FitResult) and result.converged, result.message
    error = _flat(result.params) - _flat(TRUTH)
    print(f"{method}: {result.num_steps} steps, z = {np.round(error / toy_floor, 2)}")
    # The fixed-key optimum differs from the truth by the noise of one render only.
    assert np.all(np.abs(error) < Z_CRIT * toy_floor)
    # The history: one entry per step plus the final point, the loss never increases
    # for the least-squares methods (only accepted points are recorded).
    assert result.loss.shape == (result.num_steps + 1,)
    assert result.history["albedo"].shape == (result.num_steps + 1, 3)
    np.testing.assert_allclose(result.history["ks"][-1], result.params["ks"])
    # history[k] is the point after k steps: the first step moves.
    assert not np.allclose(result.history["albedo"][1], result.history["albedo"][0])
    if method != "bfgs":
        assert np.all(np.diff(result.loss) <= 1e-7 * result.loss[0])
    # ... and it is the minimum of the fixed-key objective: the final loss is
    # σ² (n - 7) / n to within its own scatter (a chi-square with n - 7 degrees).
    n = 16 * 16 * 3
    assert abs(result.loss[-1] / SIGMA**2 - (n - 7) / n) < Z_CRIT * np.sqrt(2 / n)


def test_adam_with_fresh_keys_converges(toy_floor):
    target = clean_image(TRUTH)
    result = fit(
        noisy_image,
        START,
        target,
        key=jax.random.key(2),
        method="adam",
        constraints=TOY_CONSTRAINTS,
        max_steps=600,
        learning_rate=lambda t: 0.1 / (1.0 + t / 50.0),
    )
    error = np.abs(_flat(result.params) / _flat(TRUTH) - 1.0)
    print(f"adam: relative errors {np.round(error, 4)}; {result.seconds:.1f} s")
    # A convergence check (fixed seed): every parameter within 2 %.
    assert np.all(error < 0.02)
    assert result.num_steps == 600 and not result.converged


# --------------------------------------------------------------------------- decorrelated


@pytest.mark.parametrize("method", ["gauss_newton", "levenberg_marquardt"])
def test_decorrelated_least_squares_converge_within_their_noise(method, toy_floor):
    """On the toy (additive noise), each step's estimate has the fixed-key optimum's spread.

    A half-step `-(JᵀJ)⁻¹ Jᵀ r_b` carries one render's noise (`toy_floor`); the step
    averages two independent halves, so the iterate after it is off by `toy_floor / √2`.
    """
    target = clean_image(TRUTH)
    result = fit(
        noisy_image,
        START,
        target,
        key=jax.random.key(3),
        method=method,
        constraints=TOY_CONSTRAINTS,
    )
    assert result.converged, result.message
    sigma = toy_floor / np.sqrt(2.0)
    error = _flat(result.params) - _flat(TRUTH)
    print(f"{method}: {result.num_steps} steps, z = {np.round(error / sigma, 2)}")
    assert np.all(np.abs(error) < Z_CRIT * sigma)
    # The step's own standard errors (from its per-pixel terms) are that spread.
    np.testing.assert_allclose(_flat(result.stderr), sigma, rtol=0.25)
    assert result.num_steps <= 10
    assert not np.allclose(result.history["albedo"][1], result.history["albedo"][0])


# A toy with regression dilution: P pixels `ρ_c S_p (1 + s z)`, z ~ N(0, 1) from the key, so
# E I = ρ S and the noise scales with ρ. Against the noiseless target `ρ* S`, the fixed-key
# least-squares optimum is `ρ* Σ S² X / Σ S² X²`, `X = 1 + s z`: about `ρ* / (1 + s²)`.

DILUTION_S, DILUTION_TRUTH = 0.5, np.array([0.6, 0.3, 0.1])
_SHADING = jnp.linspace(0.2, 1.0, 1024)[:, None]


def diluted_image(albedo, key):
    return albedo[None, :] * _SHADING * (1.0 + DILUTION_S * jax.random.normal(key, (1024, 3)))


def test_decorrelated_gauss_newton_has_no_regression_dilution():
    """Decorrelated: the truth within its noise; fixed key: `ρ* / (1 + s²)`, 20 % low.

    The noise of one half-step at the answer: `ρ* s sqrt(Σ S⁴ / (1 + s²)) / Σ S²` (the
    residual `ρ* S s z_b` against the Jacobian `S (1 + s z_a)`); two independent halves
    average, and with `rtol` the fit averages further steps in: the returned standard
    error must be below `rtol ρ*`, and the truth within `Z_CRIT` of them; the fixed-key
    answer must be more than ten half-step noises off.
    """
    target = DILUTION_TRUTH[None, :] * np.asarray(_SHADING)
    S2, S4 = float(jnp.sum(_SHADING**2)), float(jnp.sum(_SHADING**4))
    s = DILUTION_S
    half = DILUTION_TRUTH * s * np.sqrt(S4 / (1 + s * s)) / S2
    fixed = fit(
        diluted_image,
        np.full(3, 0.5),
        target,
        key=jax.random.key(4),
        method="fixed_key_gauss_newton",
        constraints=unit_interval,
    )
    dilution = 1.0 / (1.0 + s * s)
    print(f"fixed key: {np.asarray(fixed.params) / DILUTION_TRUTH} (dilution {dilution})")
    np.testing.assert_allclose(np.asarray(fixed.params) / DILUTION_TRUTH, dilution, rtol=0.03)
    result = fit(
        diluted_image,
        np.full(3, 0.5),
        target,
        key=jax.random.key(5),
        constraints=unit_interval,
        rtol=0.004,
    )
    assert result.converged, result.message
    stderr = np.asarray(result.stderr)
    z = (np.asarray(result.params) - DILUTION_TRUTH) / stderr
    print(f"decorrelated: {result.num_steps} steps, stderr {stderr / DILUTION_TRUTH}, z {z}")
    assert np.all(stderr <= 0.004 * DILUTION_TRUTH * 1.0001) and "averaged" in result.message
    assert np.all(np.abs(z) < Z_CRIT)
    # ... while the fixed-key answer is far outside that noise.
    assert np.all(np.abs(np.asarray(fixed.params) - DILUTION_TRUTH) > 10 * half)


def test_decorrelated_gauss_newton_recovers_a_cornell_wall_albedo():
    """The red wall's albedo from a 16x16 render, within the noise of the fit.

    Target: 4096 spp at the truth (another key); fit: 16-spp renders, inverse-variance
    weights, from 0.5 gray. The error allowed: `Z_CRIT` times the fit's standard error
    (its last step's, from the per-pixel terms), inflated for the target's noise, which
    moves the answer by about `sqrt(2 fit_spp / target_spp)` of one step's noise (a
    step's two halves see `fit_spp`-sample renders, the target `target_spp` samples).
    Twelve such fits (other keys) scattered by 1.38/0.90/0.93 % around the truth (mean
    -0.09/+0.07/+0.18 %) for a mean standard error of 1.29/0.91/0.93 %.
    """
    box = scenes.cornell_box((16, 16))
    red = box.materials.names.index("left_wall")
    truth = np.asarray(box.materials.bsdfs[red].albedo)
    integrator = DirectLighting(strategy="light")
    fit_spp, target_spp = 16, 4096
    target = mcrender.render(box, integrator, spp=target_spp, key=jax.random.key(6)).image

    def image_fn(p, k):
        return mcrender.render(parameters.set(box, p), integrator, spp=fit_spp, key=k)

    result = fit(
        image_fn,
        {"left_wall.albedo": np.full(3, 0.5)},
        target,
        key=jax.random.key(7),
        constraints=unit_interval,
        pixel_weight="inverse_variance",
    )
    assert result.converged, result.message
    value = np.asarray(result.params["left_wall.albedo"])
    sigma = np.asarray(result.stderr["left_wall.albedo"]) * np.sqrt(1 + 2 * fit_spp / target_spp)
    print(f"red wall {value} vs {truth}: z {(value - truth) / sigma}, {result.num_steps} steps")
    assert np.all(np.abs(value - truth) < Z_CRIT * sigma)
    assert np.all(sigma < 0.03 * truth)  # a meaningful check: the noise is about 1 %


# --------------------------------------------------------------------------- unbiasedness
# A toy estimator with known covariance: each of P pixels is `θ (1 + s z)`, z ~ N(0, 1),
# so E I = θ, ∂I/∂θ = 1 + s z and Cov(I, ∂I) = θ s². With target T, the loss
# L(θ) = (E I - T)² has the gradient 2 (θ - T); reusing one render for the residual
# and the derivative gives, in expectation, 2 (θ - T) + 2 θ s².

P, S_NOISE, THETA, T_VALUE, KEYS = 16, 0.5, 1.2, 1.0, 4096


def toy_estimator(theta, key):
    return theta * (1.0 + S_NOISE * jax.random.normal(key, (P,)))


def _z(samples, expected):
    return (np.mean(samples) - expected) / (np.std(samples, ddof=1) / np.sqrt(samples.size))


def test_decorrelated_gradient_is_unbiased_and_reused_render_is_not():
    target = jnp.full((P,), T_VALUE)
    keys = jax.random.split(jax.random.key(3), KEYS)

    def decorrelated(key):
        return jax.value_and_grad(lambda t: decorrelated_l2(toy_estimator, t, target, key))(
            jnp.float32(THETA)
        )

    def reused(key):
        return jax.grad(lambda t: l2(toy_estimator(t, key), target))(jnp.float32(THETA))

    values, grads = (np.asarray(a, np.float64) for a in jax.jit(jax.vmap(decorrelated))(keys))
    reused_grads = np.asarray(jax.jit(jax.vmap(reused))(keys), np.float64)
    true_grad, true_loss = 2 * (THETA - T_VALUE), (THETA - T_VALUE) ** 2
    z_grad, z_value = _z(grads, true_grad), _z(values, true_loss)
    z_reused = _z(reused_grads, true_grad)
    bias = np.mean(reused_grads) - true_grad
    print(f"z: decorrelated gradient {z_grad:.2f}, value {z_value:.2f}; reused {z_reused:.1f}")
    assert abs(z_grad) < Z_CRIT and abs(z_value) < Z_CRIT
    # The reused-render gradient is biased by 2 θ s² = 0.6: detected, and of that size.
    assert z_reused > Z_CRIT
    assert abs(_z(reused_grads, true_grad + 2 * THETA * S_NOISE**2)) < Z_CRIT
    print(f"reused-render bias {bias:.3f} (theory {2 * THETA * S_NOISE**2:.3f})")


def test_decorrelated_l2_weights_give_the_relative_loss():
    key = jax.random.key(4)
    target = jnp.linspace(0.1, 2.0, P)
    w = 1.0 / (target**2 + 1e-2)

    def fixed(theta, k):  # deterministic: the surrogate's value is then the loss itself
        return theta * target

    value = decorrelated_l2(fixed, jnp.float32(1.3), target, key, weight=w)
    assert float(value) == pytest.approx(float(relative_l2(1.3 * target, target)), rel=1e-5)
    grad = jax.grad(lambda t: decorrelated_l2(fixed, t, target, key, weight=w))(1.3)
    expected = jax.grad(lambda t: relative_l2(t * target, target))(1.3)
    assert float(grad) == pytest.approx(float(expected), rel=1e-5)


# --------------------------------------------------------------------------- BRDF space

BRDF_TRUTH = dict(kd=np.array([0.2, 0.3, 0.4]), ks=np.array([0.5, 0.4, 0.3]))
EXPONENTS = {Phong: 30.0, BlinnPhong: 60.0}


@pytest.mark.parametrize("cls", [Phong, BlinnPhong], ids=lambda c: c.__name__)
def test_fit_brdf_recovers_a_model_from_its_merl_table(cls):
    true = cls(**BRDF_TRUTH, exponent=EXPONENTS[cls])
    # Exactly: the model itself as the data.
    exact = fit_brdf(cls, true)
    assert exact.converged
    for name in ("kd", "ks", "exponent"):
        np.testing.assert_allclose(getattr(exact.params, name), getattr(true, name), rtol=1e-3)
    # Through a MERL-resolution table: limited by the table's interpolation error.
    measured = Measured(tabulate_merl(true), sampling_resolution=(2, 4, 4))
    wi, wo, q = inverse.brdf_directions()
    f_true = jax.vmap(true.eval)(wi, wo) * wi[:, 2:3]
    f_table = jax.vmap(measured.eval)(wi, wo) * wi[:, 2:3]
    interpolation = float(
        jnp.sqrt(jnp.sum(q[:, None] * (f_table - f_true) ** 2) / jnp.sum(q[:, None] * f_true**2))
    )
    result = fit_brdf(cls, measured)
    errors = {
        name: float(
            np.max(np.abs(np.asarray(getattr(result.params, name)) / getattr(true, name) - 1))
        )
        for name in ("kd", "ks", "exponent")
    }
    print(f"{cls.__name__}: table interpolation error (relative RMS of f cos) {interpolation:.4f}")
    print(f"  fitted from the table in {result.num_steps} steps: relative errors {errors}")
    assert interpolation < 0.01
    assert all(e < 0.02 for e in errors.values())


def test_fit_brdf_rejects_bad_arguments():
    with pytest.raises(ValueError, match="compression"):
        fit_brdf(Phong, Phong(0.5, 0.3, 10.0), compression="sqrt")
    with pytest.raises(TypeError, match="BSDF"):
        fit_brdf(Phong, "not a bsdf")


# --------------------------------------------------------------------------- errors


def test_fit_error_messages():
    target = clean_image(TRUTH)
    key = jax.random.key(0)
    bad = dict(START, ks=float("nan"))
    with pytest.raises(ValueError, match=r"params0.*\['ks'\].*not finite"):
        fit(noisy_image, bad, target, key=key)
    with pytest.raises(ValueError, match=r"shape \(8, 8, 3\).*\(16, 16, 3\)"):
        fit(noisy_image, START, target[:8, :8], key=key)
    with pytest.raises(ValueError, match="`method` must be one of"):
        fit(noisy_image, START, target, key=key, method="newton")
    with pytest.raises(ValueError, match="`loss` must be one of"):
        fit(noisy_image, START, target, key=key, loss="l1")
    with pytest.raises(ValueError, match="outside the open interval"):
        fit(noisy_image, dict(START, ks=1.5), target, key=key, constraints=TOY_CONSTRAINTS)
    with pytest.raises(ValueError, match="pytree prefix"):
        fit(noisy_image, START, target, key=key, constraints={"albedo": unit_interval})
    with pytest.raises(ValueError, match="decorrelate"):
        fit(noisy_image, START, target, key=key, decorrelate=True)
    with pytest.raises(ValueError, match="damping"):
        fit(noisy_image, START, target, key=key, method="bfgs", damping=0.1)
    with pytest.raises(ValueError, match="inverse_variance"):
        fit(noisy_image, START, target, key=key, method="adam", pixel_weight="inverse_variance")
    with pytest.raises(TypeError, match="RenderResult"):
        fit(noisy_image, START, target, key=key, pixel_weight="inverse_variance")
    with pytest.raises(TypeError, match="one array"):
        fit(lambda p, k: (noisy_image(p, k), 0.0), START, target, key=key)
    with pytest.raises(ValueError, match="finite"):
        fit(noisy_image, START, target.at[0, 0, 0].set(jnp.inf), key=key)

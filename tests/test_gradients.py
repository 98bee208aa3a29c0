"""Gradients of renders: finite-difference checks, unbiasedness, the L2 loss, the replay adjoint.

**Finite differences with common random numbers.** With the BSDF sampling frozen
(`Scene.with_frozen_sampling`) and a fixed key, a render is a smooth function of the
material and emitter parameters (the paths' geometry does not move), and its
derivative is exactly what `jax.grad` computes. So a central difference
`(F(θ + h v) - F(θ - h v)) / 2h` of the loss `F = mean(W ⊙ image)` (fixed random
weights `W`) must match `∇F · v` up to the difference's truncation error `O(h²)` and
float32 rounding, amplified by `1/h`. The bound used: `|∇F·v - FD| <= 2e-3 |∇F·v| +
64 ε |F| / h` with `ε = 2^-23` — 64 ulps of the loss for the rounding of two renders.
Roulette uses `rr="albedo"`, whose survival probability comes from the (frozen)
sampling BSDF: `rr="throughput"` decides from the throughput, which moves with θ, so
its decisions flip between `θ ± h` and the difference is not smooth (its gradient is
still unbiased: `q` is detached). Light selection is left as built (radiances are set
with `eqx.tree_at`, which does not rebuild the selection probabilities), so it is frozen
too.

**Unbiasedness.** Without freezing, the gradient of one render is a random variable
whose mean must be the derivative of the expected image. Per key, the gradient
`g_k` and the same-key central difference `d_k` of the loss are paired; `d_k` is
unbiased for the difference quotient of the expected loss (the expectation of a
difference is the difference of expectations, whatever the coupling), so the mean
over keys of `d_k` is the finite difference of the converged image (the K renders
together) and `mean(g_k - d_k)` must vanish up to `O(h²)`: a paired t-test.

**The L2 loss.** `∇ ||E[I] - T||² = 2 (E[I] - T) · E[∂I]` is estimated without bias by
two independent renders, `2 (I_a - T) · ∂I_b`; reusing one render gives
`2 (I_a - T) · ∂I_a`, whose mean is off by `2 Σ_p Cov(I_p, ∂I_p)`.

Statistical tests: fixed keys, |t| thresholds with the stated false-alarm rates.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mcrender
from mcrender import bsdf, scenes
from mcrender.emitters import ConstantSky, PointLights
from mcrender.integrators import (
    AmbientOcclusion,
    BidirectionalPathTracer,
    DirectLighting,
    LightTracer,
    PathTracer,
    radiosity,
)

RESOLUTION = (10, 10)
EPS32 = 2.0**-23

# ----------------------------------------------------------------------------------
# The scenes and their parameters
# ----------------------------------------------------------------------------------


def _measured_table():
    """A small measured table (a modified Phong lobe tabulated at 8 x 8 x 16 nodes)."""
    return bsdf.tabulate_merl(bsdf.ModifiedPhong(0.3, 0.3, 6.0), (8, 8, 16))


def _scene(tall, short):
    """The Cornell box with the given blocks, a point light and a faint sky."""
    lights = (PointLights([[0.28, 0.45, 0.28]], [[0.3, 0.25, 0.2]]), ConstantSky(0.4))
    return scenes.cornell_box(RESOLUTION, tall_block=tall, short_block=short, emitters=lights)


def _ids(scene):
    names = scene.materials.names
    return {name: names.index(name) for name in names}


# Where each parameter lives in the scene pytree: (material name or None, field path).
PARAMETERS = {
    "white": ("floor", "albedo"),
    "red": ("left_wall", "albedo"),
    "tall_kd": ("tall_block", "kd"),
    "tall_ks": ("tall_block", "ks"),
    "tall_exponent": ("tall_block", "exponent"),
    "short_scale": ("short_block", "scale"),
    "short_reflectance": ("short_block", "reflectance"),
    "area_radiance": (None, "area.radiance"),
    "point_intensity": (None, "point.intensities"),
    "sky_radiance": (None, "sky.radiance"),
}


def _where(scene, name):
    """The function `scene -> leaf` of parameter `name` (for `eqx.tree_at`)."""
    material, path = PARAMETERS[name]
    k = None if material is None else _ids(scene)[material]

    def leaf(s):
        node = s.emitters if k is None else s.materials.bsdfs[k]
        for attribute in path.split("."):
            node = getattr(node, attribute)
        return node

    return leaf


def _with(scene, theta):
    """`scene` with the parameters of `theta` (a dict) written into its pytree."""
    for name, value in theta.items():
        scene = eqx.tree_at(_where(scene, name), scene, value)
    return scene


def _theta(scene, names):
    """The current values of the named parameters."""
    return {name: jnp.asarray(_where(scene, name)(scene)) for name in names}


# A step per parameter kind, about 1 % of its scale; powers of two, so that `θ ± h` (and
# `θ ± 2h`) are exact in float32 for these values (else the step itself is off by up to
# an ulp of θ over h, ~1e-5 relative: visible to the paired test).
STEP = {"tall_exponent": 2.0**-4, "area_radiance": 2.0**-3, "point_intensity": 2.0**-8}
DEFAULT_STEP = 2.0**-7
FD_STEP = {**STEP, "tall_exponent": 2.0**-1}  # frozen sampling: smooth, larger steps are fine


def _directions(theta, seed=1):
    """A random unit-scale direction for each parameter."""
    rng = np.random.default_rng(seed)
    return {
        k: jnp.asarray(rng.uniform(0.5, 1.0, np.shape(v)), jnp.float32) for k, v in theta.items()
    }


def _weights(seed=2):
    return jnp.asarray(
        np.random.default_rng(seed).uniform(0, 1, RESOLUTION[::-1] + (3,)), jnp.float32
    )


def _fd_check(value_and_grad, theta, names, key):
    """Per parameter, `∇F · v` against the central difference of `F` (module docstring).

    Also checks that the effect is well above the tolerance (else the check is void).
    `value_and_grad` is one compiled function (the values at `θ ± h v` come from it too:
    one compilation instead of two).
    """
    _, grad = value_and_grad(theta, key)
    value_fn = lambda t, k: value_and_grad(t, k)[0]  # noqa: E731
    directions = _directions(theta)
    for name in names:
        h = FD_STEP.get(name, DEFAULT_STEP)
        v = directions[name]
        plus = {**theta, name: theta[name] + h * v}
        minus = {**theta, name: theta[name] - h * v}
        f_plus, f_minus = float(value_fn(plus, key)), float(value_fn(minus, key))
        fd = (np.float64(f_plus) - np.float64(f_minus)) / (2 * h)
        # The float32 step actually taken (θ ± h v rounds), over 2h.
        taken = (np.asarray(plus[name], np.float64) - np.asarray(minus[name], np.float64)) / (2 * h)
        exact = float(np.sum(np.asarray(grad[name], np.float64) * taken))
        tol = 2e-3 * abs(exact) + 64 * EPS32 * max(abs(f_plus), abs(f_minus)) / h
        assert abs(exact - fd) <= tol, (name, exact, fd, tol)
        assert abs(fd) > 3 * tol, (name, "too weak an effect for the check to mean much")
    return grad


# ----------------------------------------------------------------------------------
# Finite-difference checks, one per integrator
# ----------------------------------------------------------------------------------

PATH_PARAMS = (
    "white",
    "red",
    "tall_kd",
    "tall_ks",
    "tall_exponent",
    "short_scale",
    "area_radiance",
    "point_intensity",
    "sky_radiance",
)


PATH_SETTINGS = dict(max_depth=4, rr="albedo", rr_depth=2)


@pytest.fixture(scope="module")
def path_case():
    """The path-tracer scene (Phong and measured blocks, frozen sampling): loss, compiled."""
    measured = bsdf.Measured(_measured_table(), sampling_resolution=(4, 8, 8))
    frozen = _scene(bsdf.Phong(0.35, 0.4, 20.0), measured).with_frozen_sampling()
    weights = _weights()

    def loss(theta, key, adjoint="autodiff"):
        integrator = PathTracer(adjoint=adjoint, **PATH_SETTINGS)
        image = mcrender.render(_with(frozen, theta), integrator, spp=2, key=key).image
        return jnp.mean(weights * image)

    value_and_grad = jax.jit(jax.value_and_grad(loss), static_argnames="adjoint")
    return value_and_grad, _theta(frozen, PATH_PARAMS)


def test_path_tracer_gradient_matches_finite_differences(path_case):
    value_and_grad, theta = path_case
    _fd_check(value_and_grad, theta, PATH_PARAMS, jax.random.key(3))


def test_replay_adjoint_equals_autodiff(path_case):
    """`adjoint="replay"` (O(1) memory in depth) gives autodiff's gradient to float rounding."""
    value_and_grad, theta = path_case
    key = jax.random.key(3)
    _, autodiff = value_and_grad(theta, key)
    _, replay = value_and_grad(theta, key, adjoint="replay")
    for name in theta:
        np.testing.assert_allclose(replay[name], autodiff[name], rtol=1e-4, atol=1e-7, err_msg=name)


LIGHT_PARAMS = (
    "white",
    "red",
    "tall_kd",
    "tall_ks",
    "tall_exponent",
    "area_radiance",
    "point_intensity",
)


def test_light_tracer_gradient_matches_finite_differences():
    """A splatting render: light paths through a (non-reciprocal) Phong block, adjoint BSDF."""
    frozen = _scene(bsdf.Phong(0.35, 0.4, 20.0), None).with_frozen_sampling()
    weights = _weights()

    def loss(theta, key):
        integrator = LightTracer(max_depth=3)
        image = mcrender.render(_with(frozen, theta), integrator, spp=4, key=key).image
        return jnp.mean(weights * image)

    theta = _theta(frozen, LIGHT_PARAMS)
    _fd_check(jax.jit(jax.value_and_grad(loss)), theta, LIGHT_PARAMS, jax.random.key(5))


BDPT_PARAMS = ("white", "red", "area_radiance", "point_intensity")


def test_bdpt_gradient_matches_finite_differences():
    """Every strategy of a BDPT render, MIS weights included (their pdfs are detached)."""
    lights = (PointLights([[0.28, 0.45, 0.28]], [[0.3, 0.25, 0.2]]),)  # BDPT takes no sky
    frozen = scenes.cornell_box(RESOLUTION, emitters=lights).with_frozen_sampling()
    weights = _weights()

    def loss(theta, key):
        integrator = BidirectionalPathTracer(max_depth=3)
        image = mcrender.render(_with(frozen, theta), integrator, spp=2, key=key).image
        return jnp.mean(weights * image)

    theta = _theta(frozen, BDPT_PARAMS)
    _fd_check(jax.jit(jax.value_and_grad(loss)), theta, BDPT_PARAMS, jax.random.key(4))


DIRECT_PARAMS = (
    "white",
    "tall_kd",
    "tall_ks",
    "tall_exponent",
    "short_reflectance",
    "area_radiance",
    "point_intensity",
)


def test_direct_lighting_gradient_matches_finite_differences():
    """MIS direct lighting, a Blinn-Phong block and a mirror block (its reflectance)."""
    frozen = _scene(bsdf.BlinnPhong(0.3, 0.4, 30.0), bsdf.Mirror(0.8)).with_frozen_sampling()
    weights = _weights()

    def loss(theta, key):
        image = mcrender.render(_with(frozen, theta), DirectLighting(), spp=2, key=key).image
        return jnp.mean(weights * image)

    theta = _theta(frozen, DIRECT_PARAMS)
    _fd_check(jax.jit(jax.value_and_grad(loss)), theta, DIRECT_PARAMS, jax.random.key(6))


def test_ambient_occlusion_gradient_is_zero():
    """AO does not depend on materials or emission: its gradient is exactly 0, like its FD."""
    scene = _scene(bsdf.Phong(0.35, 0.4, 20.0), bsdf.Lambert(0.5))
    theta = _theta(scene, ("white", "tall_exponent"))
    grad = jax.jit(
        jax.grad(
            lambda t, k: jnp.mean(
                mcrender.render(_with(scene, t), AmbientOcclusion(), spp=1, key=k).image
            )
        )
    )(theta, jax.random.key(7))
    for name in theta:
        np.testing.assert_array_equal(grad[name], 0.0)


def test_radiosity_gradient_matches_finite_differences():
    """d/dρ of a radiosity image: through the linear solve and the display (fixed form factors)."""
    scene = scenes.cornell_box((8, 8))
    patches = radiosity.mesh_scene(scene, max_edge=0.3)
    F = radiosity.form_factors(
        patches, key=jax.random.key(8), method="hemisphere", rays_per_patch=64
    )
    weights = jnp.asarray(np.random.default_rng(3).uniform(0, 1, (8, 8, 3)), jnp.float32)
    material = np.asarray(scene.material_ids)[np.asarray(patches.triangle)]
    red = jnp.asarray(material == scene.materials.names.index("left_wall"))

    def loss(scale):
        albedo = patches.albedo * jnp.where(red[:, None], scale, 1.0)
        solution = radiosity.solve(F, albedo, patches.emission, method="direct")
        integrator = radiosity.RadiosityIntegrator(patches, solution)
        image = mcrender.render(scene, integrator, spp=1, key=jax.random.key(0)).image
        return jnp.mean(weights * image)

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    scale, h = jnp.float32(1.0), 2.0**-7
    value, exact = (float(x) for x in value_and_grad(scale))
    fd = (np.float64(value_and_grad(scale + h)[0]) - np.float64(value_and_grad(scale - h)[0])) / (
        2 * h
    )
    tol = 2e-3 * abs(exact) + 64 * EPS32 * value / h
    assert abs(exact - fd) <= tol, (exact, fd, tol)
    assert abs(fd) > 3 * tol


# ----------------------------------------------------------------------------------
# Unbiasedness and the L2 loss (unfrozen sampling, many keys)
# ----------------------------------------------------------------------------------

UNBIASED_PARAMS = ("white", "tall_kd", "tall_ks", "tall_exponent")
KEYS = 64


@pytest.fixture(scope="module")
def unfrozen():
    """Image and its directional derivative per key, `(I_k, ∂I_k · v)`, at θ and θ ± h v."""
    scene = _scene(bsdf.Phong(0.25, 0.6, 4.0), bsdf.Lambert(0.5))
    theta = _theta(scene, UNBIASED_PARAMS)
    integrator = PathTracer(max_depth=3)

    @functools.partial(jax.jit, static_argnames="spp")
    def images(theta, direction, keys, spp):
        def one(key):
            def image(t):
                return mcrender.render(_with(scene, t), integrator, spp=spp, key=key).image

            return jax.jvp(image, (theta,), (direction,))

        return jax.lax.map(one, keys)

    return theta, images


def _paired_t(x):
    x = np.asarray(x, np.float64)
    return x.mean() / (x.std(ddof=1) / np.sqrt(x.size))


def _richardson_difference(images, theta, v, keys, name, h, weights):
    """Per key, `(4 D_h - D_2h) / 3` of the loss: central differences with `O(h²)` removed.

    A paired test is so sharp (same key, nearly the same paths) that the plain central
    difference's truncation error `h² F'''/6` would show; Richardson's combination of the
    steps `h` and `2h` leaves `O(h⁴)`.
    """

    def central(step):
        exact = np.float32(theta[name] + step) - np.float32(theta[name]) == np.float32(step)
        assert np.all(exact), "the step must be exact in float32"
        plus, _ = images({**theta, name: theta[name] + step}, v, keys, spp=2)
        minus, _ = images({**theta, name: theta[name] - step}, v, keys, spp=2)
        difference = np.asarray(plus, np.float64) - np.asarray(minus, np.float64)
        return np.mean(weights * difference, axis=(1, 2, 3)) / (2 * step)

    return (4 * central(h) - central(2 * h)) / 3


def test_gradient_is_unbiased(unfrozen):
    """Mean of per-key gradients = finite difference of the converged image (paired t-test).

    The loss is `mean(W ⊙ I)` with `W` fixed before the test (from other keys).

    4 parameters at |t| < 4.5 with 63 degrees of freedom: false-alarm rate about
    4 x 3e-5 = 1.2e-4. Where the sampling does not depend on the parameter (a Lambert
    albedo) `g_k` and `d_k` agree to float32 rounding, which the paired test would
    resolve: the mean difference is tested beyond the rounding allowance `16 ε |F| / h`
    (about 1e-5 of the gradient; the biased sampler-gradient was 46 % off).
    """
    theta, images = unfrozen
    keys = jax.random.split(jax.random.key(9), KEYS)
    pilot_keys = jax.random.split(jax.random.key(13), KEYS)
    for name in UNBIASED_PARAMS:
        h = STEP.get(name, DEFAULT_STEP)
        v = {k: jnp.zeros_like(x) for k, x in theta.items()}
        v[name] = jnp.ones_like(theta[name])
        # The loss weights: the sign of the derivative image from independent pilot keys,
        # so that the loss responds to the parameter (a Phong exponent moves light around
        # more than it changes the total).
        _, pilot = images(theta, v, pilot_keys, spp=2)
        weights = np.sign(np.mean(np.asarray(pilot, np.float64), axis=0))
        images_at_theta, tangents = images(theta, v, keys, spp=2)
        g = np.mean(weights * np.asarray(tangents, np.float64), axis=(1, 2, 3))
        d = _richardson_difference(images, theta, v, keys, name, h, weights)
        # What float32 renders can resolve: a few ulps of the loss over the step.
        rounding = 16 * EPS32 * float(np.mean(np.abs(weights * np.asarray(images_at_theta)))) / h
        excess = max(abs(np.mean(g - d)) - rounding, 0.0)
        t = excess / (np.std(g - d, ddof=1) / np.sqrt(KEYS))
        assert t < 4.5, (name, g.mean(), d.mean(), rounding, t)
        assert abs(g.mean()) > 4 * g.std(ddof=1) / np.sqrt(KEYS), (name, "no signal")


def test_l2_gradient_needs_two_independent_renders(unfrozen):
    """`2 (I_a - T) ∂I_b` is unbiased (mean at 2 spp = mean at 8 spp); reusing I_a is not.

    The target `T` is a converged render at the parameters themselves (128 spp, other
    keys), so the true gradient is nearly 0 and the reused-render estimator's bias
    `2 mean_p Cov(I_p, ∂I_p)` (it pushes away from the solution) stands out. The
    two-render estimator at 2 and at 8 spp agree (|t| < 4.5, false alarm < 1e-4); the
    reused one at 2 spp is off by more than 6 standard errors, and at 8 spp by less than
    half as much (expected: a quarter; the covariance of a mean of N samples falls as
    1/N).
    """
    theta, images = unfrozen
    v = {k: jnp.zeros_like(x) for k, x in theta.items()}
    v["white"] = jnp.ones(3)
    target_keys = jax.random.split(jax.random.key(10), 16)
    target = np.mean(np.asarray(images(theta, v, target_keys, spp=8)[0], np.float64), axis=0)

    def estimates(spp, count, seed):
        keys = jax.random.split(jax.random.key(seed), 2 * count)
        image, tangent = (np.asarray(x, np.float64) for x in images(theta, v, keys, spp=spp))
        residual = image - target
        two = 2 * np.mean(residual[0::2] * tangent[1::2], axis=(1, 2, 3))
        reused = 2 * np.mean(residual[0::2] * tangent[0::2], axis=(1, 2, 3))
        return two, reused

    def standard_error(*samples):
        return np.sqrt(sum(x.var(ddof=1) / x.size for x in samples))

    two_low, reused_low = estimates(2, 512, 11)
    two_high, reused_high = estimates(8, 128, 12)
    se = standard_error(two_low, two_high)
    assert abs(two_low.mean() - two_high.mean()) < 4.5 * se, (two_low.mean(), two_high.mean(), se)
    bias_low = reused_low.mean() - two_high.mean()
    assert bias_low > 6 * standard_error(reused_low, two_high), (bias_low, two_high.mean())
    bias_high = reused_high.mean() - two_high.mean()
    assert bias_high < 0.5 * bias_low, (bias_high, bias_low)  # expected: a quarter


def test_forward_mode_through_the_replay_adjoint_says_what_to_do():
    """`jax.jvp`/`jax.jacfwd` through `adjoint="replay"` name the adjoint and `"autodiff"`."""
    scene = scenes.cornell_box((4, 4))
    red = scene.materials.names.index("left_wall")

    def image(albedo, adjoint):
        s = eqx.tree_at(lambda s: s.materials.bsdfs[red].albedo, scene, albedo)
        integrator = PathTracer(max_depth=2, adjoint=adjoint)
        return mcrender.render(s, integrator, spp=1, key=jax.random.key(0)).image

    a = jnp.array([0.6, 0.1, 0.1])
    for forward in (jax.jacfwd, lambda f: lambda a: jax.jvp(f, (a,), (a,))):
        with pytest.raises(TypeError, match=r"adjoint='replay'.*adjoint='autodiff'"):
            jax.eval_shape(forward(lambda a: image(a, "replay")), a)
    # The same trace with the autodiff adjoint goes through.
    assert jax.eval_shape(jax.jacfwd(lambda a: image(a, "autodiff")), a).shape == (4, 4, 3, 3)

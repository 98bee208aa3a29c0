r"""Direct illumination: closed forms, agreement of the strategies, MIS, delta BSDFs, images.

One test scene serves every point query (z up):

- a floor, the square `[-4, 4]^2` at `z = 0`;
- a rectangular area light `E = [-0.3, 0.5] x [-0.2, 0.4]` at `z = 1`, facing down,
  radiance `L_e`;
- a black blocker `[0, 0.1]^2` at `z = 0.5`; seen from the origin it hides exactly the
  part `S = [0, 0.2]^2` (`z = 1`) of the light (central projection, scale 2);
- two point lights (unoccluded from the origin) and a constant sky `L_sky`.

Lights are switched off by setting their radiance to 0 (and rebuilding the selection),
which keeps the scene's structure, so each compiled estimator is reused.

**Closed forms** (numpy float64). At the origin, normal `+z`, for a Lambertian BRDF
`rho / pi`:

    L_r = sum_l (rho / pi) I_l cos(theta_l) / d_l^2            (point lights)
        + rho L_e (F_E - F_S)                                   (area light, minus shadow)
        + rho L_sky (1 - F_E)                                   (sky outside the light)

with `F_R = (1/pi) ∫_R cos θ cos θ' / d^2 dA` the point-to-parallel-rectangle form
factor: for a rectangle `[0, a] x [0, b]` at height `h` above the point (a corner over
it), `F = (1/2 pi) [X/√(1+X²) atan(Y/√(1+X²)) + Y/√(1+Y²) atan(X/√(1+Y²))]`, `X = a/h`,
`Y = b/h`, odd in `X` and `Y`, so any rectangle follows by inclusion-exclusion over its
corners; it is checked against Lambert's polygon formula
`F = (1/2 pi) |Σ_i γ_i n·(R_i × R_{i+1}) / |R_i × R_{i+1}||`. Below the floor, facing
down, the whole hemisphere is sky: `L_r = rho L_sky`. For glossy BRDFs the reference is
a Gauss-Legendre quadrature of `∫_{E \ S} f(w_i, w_o) L_e h^2 / d^4 dA` (the BRDFs
re-implemented here in numpy from their documented formulas, checked against `eval`).

**Statistics.** Unbiasedness is tested with z-tests (`stats.mean_test`, the standard
error from the samples' own variance). There are `NUM_Z_TESTS` of them in this file;
with Šidák's correction the family-wise false-alarm rate is `FAMILY_ALPHA` (valid for
correlated two-sided normal statistics too, by Šidák's inequality). Zero-variance
estimators are checked exactly, up to float32 rounding.
"""

import importlib.util
import pathlib
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from mcrender import stats
from mcrender.bsdf import AbstractBSDF, BlinnPhong, Lambert, Mirror, ModifiedPhong
from mcrender.camera import Camera
from mcrender.emitters import ConstantSky, PointLights
from mcrender.integrators.direct import (
    HEURISTICS,
    STRATEGIES,
    DirectLighting,
    estimate_point,
    estimate_point_strategies,
)
from mcrender.integrators.mis import balance_heuristic, power_heuristic
from mcrender.render import render
from mcrender.scene import Mesh, Scene

# ----------------------------------------------------------------------------------
# The scene and its closed forms
# ----------------------------------------------------------------------------------

RHO = 0.5
L_E = 2.0
L_SKY = 0.7
H = 1.0  # height of the area light
EMITTER = (-0.3, 0.5, -0.2, 0.4)  # x0, x1, y0, y1 at z = H
BLOCKER = (0.0, 0.1, 0.0, 0.1)  # at z = H / 2
SHADOW = (0.0, 0.2, 0.0, 0.2)  # the blocker projected from the origin onto z = H
POINT_POSITIONS = np.array([[1.5, -1.0, 0.8], [-1.2, 0.9, 0.6]])
POINT_INTENSITIES = np.array([1.5, 0.8])
NUM_SAMPLES = 1 << 16

FAMILY_ALPHA = 1e-3
NUM_Z_TESTS = 22  # 2 sky + 5 Lambert + 2 x 5 glossy + 4 gradients + 1 image
Z_CRIT = float(scipy.stats.norm.isf(stats.sidak_significance(FAMILY_ALPHA, NUM_Z_TESTS) / 2))

ORIGIN = np.zeros(3)
UP = np.array([0.0, 0.0, 1.0])


def _quad(x0, x1, y0, y1, z, *, facing_up: bool):
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]]) if facing_up else np.array([[0, 2, 1], [0, 3, 2]])
    return v, f


def _build_scene() -> Scene:
    camera = Camera.look_at(
        eye=(0.2, 0.1, -1.0),
        target=(0.2, 0.1, 0.0),
        up=(0.0, 1.0, 0.0),
        fov=30.0,
        resolution=(16, 16),
    )  # below the floor, looking up at its underside
    meshes = [
        Mesh(*_quad(-4, 4, -4, 4, 0.0, facing_up=True), material=Lambert(RHO), name="floor"),
        Mesh(
            *_quad(*EMITTER, H, facing_up=False),
            material=Lambert(0.0),
            emission=L_E,
            name="light",
        ),
        Mesh(*_quad(*BLOCKER, H / 2, facing_up=False), material=Lambert(0.0), name="blocker"),
    ]
    lights = PointLights(POINT_POSITIONS, np.repeat(POINT_INTENSITIES[:, None], 3, axis=1))
    return Scene.from_meshes(
        meshes, emitters=[lights, ConstantSky(L_SKY)], camera=camera, name="test_direct"
    )


def _switch_lights(scene: Scene, *, area=1.0, points=(1.0, 1.0), sky=1.0) -> Scene:
    """Scale the lights' radiances (0 switches one off); same structure, no recompile."""
    em = scene.emitters
    scene = eqx.tree_at(
        lambda s: (s.emitters.area.radiance, s.emitters.point.intensities, s.emitters.sky.radiance),
        scene,
        (
            area * em.area.radiance,
            jnp.asarray(points, jnp.float32)[:, None] * em.point.intensities,
            sky * em.sky.radiance,
        ),
    )
    return eqx.tree_at(lambda s: s.emitters, scene, scene.emitters.rebuild_selection())


@pytest.fixture(scope="module")
def scene():
    return _build_scene()


def rectangle_form_factor(x0, x1, y0, y1, h) -> float:
    """Point-to-parallel-rectangle form factor, the rectangle `[x0,x1] x [y0,y1]` at height h."""

    def corner(x, y):
        a, b = x / h, y / h
        sa, sb = np.sqrt(1 + a * a), np.sqrt(1 + b * b)
        return (a / sa * np.arctan(b / sa) + b / sb * np.arctan(a / sb)) / (2 * np.pi)

    return corner(x1, y1) - corner(x0, y1) - corner(x1, y0) + corner(x0, y0)


def polygon_form_factor(vertices, x, n) -> float:
    """Lambert's formula: `(1/2 pi) |Σ γ_i n · (R_i × R_{i+1}) / |R_i × R_{i+1}||`."""
    r = np.asarray(vertices, np.float64) - x
    total = 0.0
    for i in range(len(r)):
        a, b = r[i], r[(i + 1) % len(r)]
        c = np.cross(a, b)
        gamma = np.arctan2(np.linalg.norm(c), np.dot(a, b))
        total += gamma * np.dot(n, c) / np.linalg.norm(c)
    return abs(total) / (2 * np.pi)


F_E = rectangle_form_factor(*EMITTER, H)
F_S = rectangle_form_factor(*SHADOW, H)


def _point_light_terms(brdf, w_o) -> float:
    """`Σ_l f(w_l, w_o) I_l cos θ_l / d_l^2` at the origin (numpy)."""
    total = 0.0
    for p, intensity in zip(POINT_POSITIONS, POINT_INTENSITIES, strict=True):
        d2 = p @ p
        w = p / np.sqrt(d2)
        total += brdf(w[None], w_o)[0] * intensity * w[2] / d2
    return total


# numpy BRDFs from the models' documented formulas (z-up local frame = world here).


def np_lambert(wi, wo, rho=RHO):
    return np.where((wi[:, 2] > 0) & (wo[2] > 0), rho / np.pi, 0.0)


def np_modified_phong(wi, wo, kd, ks, r):
    m = np.array([-wo[0], -wo[1], wo[2]])
    c = np.maximum(wi @ m, 0.0)
    f = kd / np.pi + ks * (r + 2) / (2 * np.pi) * c**r
    return np.where((wi[:, 2] > 0) & (wo[2] > 0), f, 0.0)


def np_blinn_phong(wi, wo, kd, ks, r):
    h = wi + wo[None]
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    wo_h = h @ wo
    cos_max = np.maximum(wi[:, 2], wo[2])
    f = kd / np.pi + ks * (r + 2) / (8 * np.pi) * np.maximum(h[:, 2], 0) ** (r + 1) / (
        wo_h * cos_max
    )
    return np.where((wi[:, 2] > 0) & (wo[2] > 0), f, 0.0)


def _gauss_rectangle(x0, x1, y0, y1, n):
    """Gauss-Legendre nodes `(n^2, 2)` and weights `(n^2,)` on a rectangle."""
    t, w = np.polynomial.legendre.leggauss(n)
    xs, wx = x0 + (x1 - x0) * (t + 1) / 2, (x1 - x0) / 2 * w
    ys, wy = y0 + (y1 - y0) * (t + 1) / 2, (y1 - y0) / 2 * w
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1), np.outer(wx, wy).ravel()


def area_light_quadrature(brdf, w_o, n=160) -> float:
    """`L_e ∫_{E \\ S} f(w_i, w_o) h^2 / d^4 dA` at the origin, by Gauss-Legendre."""

    def over(rect):
        p, w = _gauss_rectangle(*rect, n)
        y = np.concatenate([p, np.full((len(p), 1), H)], axis=1)
        d2 = np.sum(y * y, axis=1)
        wi = y / np.sqrt(d2)[:, None]
        return np.sum(w * brdf(wi, w_o) * H * H / d2**2)

    return L_E * (over(EMITTER) - over(SHADOW))


# ----------------------------------------------------------------------------------
# One compiled estimator for several BSDF types
# ----------------------------------------------------------------------------------


class OneOf(AbstractBSDF):
    """Test helper: the BSDF `models[index]` (traced index, `lax.switch`).

    Lambert, ModifiedPhong and BlinnPhong then share one compiled estimator.
    """

    models: tuple
    index: jax.Array

    is_delta: ClassVar[bool] = False
    is_reciprocal: ClassVar[bool] = True
    two_sided: ClassVar[bool] = True
    parameter_domains: ClassVar[dict] = {}

    def _switch(self, fn):
        return jax.lax.switch(self.index, [lambda m=m: fn(m) for m in self.models])

    def eval(self, wi, wo):
        return self._switch(lambda m: m.eval(wi, wo))

    def pdf(self, wi, wo):
        return self._switch(lambda m: m.pdf(wi, wo))

    def sample(self, u, wo, mode="radiance"):
        return self._switch(lambda m: m.sample(u, wo, mode))

    def directional_albedo(self, wo):
        return self._switch(lambda m: m.directional_albedo(wo))


MODELS = (
    Lambert(RHO),
    ModifiedPhong(kd=0.2, ks=0.6, exponent=25.0),
    BlinnPhong(kd=0.2, ks=0.6, exponent=60.0),
)
NP_MODELS = {
    "lambert": np_lambert,
    "modified_phong": lambda wi, wo: np_modified_phong(wi, wo, 0.2, 0.6, 25.0),
    "blinn_phong": lambda wi, wo: np_blinn_phong(wi, wo, 0.2, 0.6, 60.0),
}
INDEX = {"lambert": 0, "modified_phong": 1, "blinn_phong": 2}


def _one_of(name: str) -> OneOf:
    return OneOf(models=MODELS, index=jnp.asarray(INDEX[name], jnp.int32))


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


# The view direction whose mirror direction points at (0.3, 0.25, H) on the light.
W_O_GLOSSY = _unit([-0.3, -0.25, H])


def _run(scene, name, w_o, *, x=ORIGIN, n=UP, heuristic="power", seed=0):
    out = estimate_point_strategies(
        scene,
        x,
        n,
        w_o,
        _one_of(name),
        key=jax.random.key(seed),
        num_samples=NUM_SAMPLES,
        heuristic=heuristic,
    )
    return {k: np.asarray(v, np.float64)[:, 0] for k, v in out.items()}  # gray: channel 0


def assert_unbiased(samples, expected, label):
    r = stats.mean_test(samples, expected)
    print(f"{label}: mean {r.mean:.6g} ± {r.stderr:.2g} vs {expected:.6g}, z = {r.z:+.2f}")
    assert abs(r.z) < Z_CRIT, f"{label}: z = {r.z:.2f} (threshold {Z_CRIT:.2f})"


def assert_exact(samples, expected, label, rtol=2e-6):
    samples = np.asarray(samples)
    print(f"{label}: [{samples.min():.7g}, {samples.max():.7g}] vs {expected:.7g}")
    np.testing.assert_allclose(samples, expected, rtol=rtol, atol=1e-7, err_msg=label)


# ----------------------------------------------------------------------------------
# Closed forms
# ----------------------------------------------------------------------------------


def test_form_factors_two_derivations_agree():
    for rect in (EMITTER, SHADOW, (-1.0, 2.0, 0.5, 0.7)):
        x0, x1, y0, y1 = rect
        corners = [(x0, y0, H), (x1, y0, H), (x1, y1, H), (x0, y1, H)]
        assert rectangle_form_factor(*rect, H) == pytest.approx(
            polygon_form_factor(corners, ORIGIN, UP), rel=1e-12
        )
    # A tiny patch: F ≈ A cos θ cos θ' / (π d^2) = A / (π h^2) straight overhead.
    assert rectangle_form_factor(-1e-3, 1e-3, -1e-3, 1e-3, 2.0) == pytest.approx(
        4e-6 / (np.pi * 4.0), rel=1e-5
    )


def test_point_lights_exact_with_light_sampling(scene):
    """One point light, light selection probability 1: every sample is the exact value."""
    only_first = _switch_lights(scene, area=0.0, points=(1.0, 0.0), sky=0.0)
    p, intensity = POINT_POSITIONS[0], POINT_INTENSITIES[0]
    expected = RHO / np.pi * intensity * p[2] / np.sqrt(p @ p) / (p @ p)
    w_o = _unit([0.2, -0.1, 1.0])
    values = estimate_point(
        only_first,
        ORIGIN,
        UP,
        w_o,
        Lambert(RHO),
        key=jax.random.key(1),
        num_samples=4096,
        strategy="light",
    )
    assert values.shape == (4096, 3)
    assert_exact(values, expected, "point light, light sampling")
    # BSDF and cosine sampling cannot find a delta light; MIS gives its light samples weight 1.
    runs = _run(only_first, "lambert", w_o)
    assert_exact(runs["light"], expected, "point light (strategies), light")
    assert_exact(runs["mis"], expected, "point light, mis")
    assert np.all(runs["bsdf"] == 0) and np.all(runs["cosine"] == 0)


def test_estimate_point_equals_its_column_of_the_strategies(scene):
    """Same key, same samples: `estimate_point` is a column of `estimate_point_strategies`.

    Samples are counter-based, so the first 4096 rows of a 2^16-sample run are the rows
    of a 4096-sample run (and the sample count of the other test is reused: no compile).
    """
    w_o = _unit([0.2, -0.1, 1.0])
    kwargs = dict(key=jax.random.key(3), num_samples=4096, strategy="light")
    single = np.asarray(estimate_point(scene, ORIGIN, UP, w_o, Lambert(RHO), **kwargs))
    both = _run(scene, "lambert", w_o, seed=3)["light"][:4096]
    assert np.var(both) > 0
    np.testing.assert_allclose(single[:, 0], both, rtol=1e-6, atol=1e-7)


def test_uniform_sky_over_lambert(scene):
    """Below the floor facing down, the hemisphere is all sky: `L_r = rho L_sky`."""
    x, n = np.array([0.3, -0.2, -0.5]), -UP
    w_o = _unit([0.2, 0.1, -1.0])
    runs = _run(scene, "lambert", w_o, x=x, n=n)
    expected = RHO * L_SKY
    # Cosine-weighted sampling is the Lambertian BSDF's own: weight rho, every ray escapes.
    assert_exact(runs["bsdf"], expected, "sky, bsdf")
    assert_exact(runs["cosine"], expected, "sky, cosine")
    # Light sampling picks among all the lights (only the sky reaches x): unbiased, noisy.
    assert_unbiased(runs["light"], expected, "sky, light")
    assert_unbiased(runs["mis"], expected, "sky, mis")
    assert np.var(runs["light"]) > 0.01 * expected**2


def test_area_light_point_lights_and_sky_lambert(scene):
    """Every light at once, a Lambertian point at the origin: the full closed form."""
    w_o = _unit([0.2, -0.1, 1.0])
    points = _point_light_terms(np_lambert, w_o)
    area = RHO * L_E * (F_E - F_S)
    sky = RHO * L_SKY * (1.0 - F_E)
    # Independent check of the area term: quadrature of the same integral.
    assert area_light_quadrature(np_lambert, w_o) == pytest.approx(area, rel=1e-9)
    runs = _run(scene, "lambert", w_o)
    assert_unbiased(runs["light"], points + area + sky, "lambert, light")
    assert_unbiased(runs["mis"], points + area + sky, "lambert, mis (power)")
    # BSDF and cosine sampling see the area light and the sky only.
    assert_unbiased(runs["bsdf"], area + sky, "lambert, bsdf")
    assert_unbiased(runs["cosine"], area + sky, "lambert, cosine")
    balance = _run(scene, "lambert", w_o, heuristic="balance", seed=1)
    assert_unbiased(balance["mis"], points + area + sky, "lambert, mis (balance)")


@pytest.mark.parametrize("name", ["modified_phong", "blinn_phong"])
def test_glossy_strategies_agree_with_quadrature(scene, name):
    """Glossy BRDFs, the highlight on the partly shadowed light, point lights on, no sky."""
    brdf = NP_MODELS[name]
    # The numpy BRDF is the model's documented formula: check it against `eval`.
    dirs = np.stack([_unit([a, b, 1.0]) for a in (-0.4, 0.0, 0.3) for b in (-0.25, 0.1, 0.5)])
    model = MODELS[INDEX[name]]
    f32 = jax.vmap(lambda wi: model.eval(wi, jnp.asarray(W_O_GLOSSY, jnp.float32)))(
        jnp.asarray(dirs, jnp.float32)
    )
    np.testing.assert_allclose(np.asarray(f32)[:, 0], brdf(dirs, W_O_GLOSSY), rtol=2e-4)

    area = area_light_quadrature(brdf, W_O_GLOSSY)
    assert area_light_quadrature(brdf, W_O_GLOSSY, n=320) == pytest.approx(area, rel=1e-7)
    points = _point_light_terms(brdf, W_O_GLOSSY)
    lit = _switch_lights(scene, sky=0.0)
    runs = _run(lit, name, W_O_GLOSSY)
    balance = _run(lit, name, W_O_GLOSSY, heuristic="balance", seed=1)
    assert_unbiased(runs["light"], points + area, f"{name}, light")
    assert_unbiased(runs["mis"], points + area, f"{name}, mis (power)")
    assert_unbiased(balance["mis"], points + area, f"{name}, mis (balance)")
    assert_unbiased(runs["bsdf"], area, f"{name}, bsdf")
    assert_unbiased(runs["cosine"], area, f"{name}, cosine")


def test_gradients_with_respect_to_the_brdf_are_unbiased(scene):
    """`d L_r / d kd` of a modified Phong BRDF, by forward mode through every strategy.

    `L_r` is linear in `kd`: `dL_r/dkd = (1/pi) Σ_l I_l cos θ_l / d_l^2 + L_e (F_E - F_S)
    + L_sky (1 - F_E)` (for BSDF and cosine sampling without the point lights). BSDF
    sampling depends on `kd` (the lobe is chosen with probability `ks / (kd + ks)`);
    differentiating through the sampler would be biased (measured here: 1.46x too large), so the
    estimators hold the sampled directions fixed (`mcrender.bsdf.detached_sample`).
    """
    w_o = _unit([0.2, -0.1, 1.0])
    material = _one_of("modified_phong")

    def estimates(kd):
        m = eqx.tree_at(lambda b: b.models[1].kd, material, jnp.broadcast_to(kd, (3,)))
        out = estimate_point_strategies(
            scene, ORIGIN, UP, w_o, m, key=jax.random.key(4), num_samples=NUM_SAMPLES
        )
        return {k: v[:, 0] for k, v in out.items()}

    _, tangents = jax.jvp(estimates, (jnp.float32(0.2),), (jnp.float32(1.0),))
    points = _point_light_terms(lambda wi, wo: np_lambert(wi, wo, rho=1.0), w_o)
    rest = L_E * (F_E - F_S) + L_SKY * (1.0 - F_E)
    for strategy in STRATEGIES:
        expected = rest + (points if strategy in ("light", "mis") else 0.0)
        assert_unbiased(np.asarray(tangents[strategy]), expected, f"d/dkd, {strategy}")


# ----------------------------------------------------------------------------------
# Multiple importance sampling
# ----------------------------------------------------------------------------------


@pytest.mark.parametrize("heuristic", [balance_heuristic, power_heuristic])
def test_mis_weights_sum_to_one(heuristic):
    rng = np.random.default_rng(0)
    p = np.exp(rng.uniform(-30, 30, size=(2, 1000)))
    p[0, :50] = 0.0  # one density zero: the other technique takes weight 1
    p[1, 50:100] = 0.0
    p[0, 100:110] = np.inf
    pf, pg = jnp.asarray(p[0], jnp.float32), jnp.asarray(p[1], jnp.float32)
    for nf, ng in ((1, 1), (2, 3), (4, 1)):
        wf = np.asarray(heuristic(nf, pf, ng, pg))
        wg = np.asarray(heuristic(ng, pg, nf, pf))
        assert np.all(np.isfinite(wf)) and np.all((wf >= 0) & (wf <= 1))
        np.testing.assert_allclose(wf + wg, 1.0, atol=1e-6)
    assert np.all(np.asarray(heuristic(1, pf, 1, pg))[:50] == 0.0)
    assert np.all(np.asarray(heuristic(1, pf, 1, pg))[100:110] == 1.0)
    both_zero = heuristic(1, jnp.zeros(3), 1, jnp.zeros(3))
    assert np.all(np.asarray(both_zero) == 0.0)


def test_mis_heuristic_formulas():
    pf, pg = jnp.asarray([0.3, 2.0, 5.0]), jnp.asarray([1.2, 0.5, 5.0])
    np.testing.assert_allclose(
        balance_heuristic(2, pf, 3, pg), 2 * pf / (2 * pf + 3 * pg), rtol=1e-6
    )
    np.testing.assert_allclose(
        power_heuristic(2, pf, 3, pg), (2 * pf) ** 2 / ((2 * pf) ** 2 + (3 * pg) ** 2), rtol=1e-6
    )
    np.testing.assert_allclose(
        power_heuristic(2, pf, 3, pg, exponent=1.0), balance_heuristic(2, pf, 3, pg), rtol=1e-6
    )


def test_mis_variance_near_the_better_strategy(scene):
    """Veach's Theorem 9.2 on a glossy point: balance MIS is at most `μ²/2` worse than either.

    With one sample per technique, `Var[F_balance] <= Var[F_any] + (1 - 1/2) μ²` for
    every other unbiased weighting, light-only and BSDF-only among them (only the area
    light is on, which both techniques reach). The variances are estimated from 2^16
    samples (relative error a few percent), so the bound is asserted with a 10 % margin.
    """
    area_only = _switch_lights(scene, points=(0.0, 0.0), sky=0.0)
    power = _run(area_only, "modified_phong", W_O_GLOSSY)
    balance = _run(area_only, "modified_phong", W_O_GLOSSY, heuristic="balance")
    mu = np.mean(power["mis"])
    var = {k: np.var(v, ddof=1) for k, v in power.items()}
    var["mis (balance)"] = np.var(balance["mis"], ddof=1)
    print({k: f"{v / mu**2:.4f} mu^2" for k, v in var.items()})
    best = min(var["light"], var["bsdf"])
    assert var["mis (balance)"] <= 1.1 * (best + 0.5 * mu**2)
    assert var["mis"] <= 1.1 * (best + 0.5 * mu**2)


# ----------------------------------------------------------------------------------
# Delta BSDFs
# ----------------------------------------------------------------------------------


def test_mirror_only_bsdf_sampling_contributes(scene):
    """A mirror sees exactly what its mirror direction sees, under every strategy."""
    cases = {
        "light": ([0.4, 0.3, H], 0.8 * L_E),  # the lit part of the area light
        "sky": ([1.0, 0.0, 1.0], 0.8 * L_SKY),  # misses light and blocker
        "blocker": ([0.05, 0.05, H / 2], 0.0),  # the black blocker
    }
    for label, (target, expected) in cases.items():
        m = _unit(target)
        w_o = np.array([-m[0], -m[1], m[2]])
        out = estimate_point_strategies(
            scene, ORIGIN, UP, w_o, Mirror(0.8), key=jax.random.key(2), num_samples=256
        )
        for strategy in STRATEGIES:
            assert_exact(np.asarray(out[strategy]), expected, f"mirror -> {label}, {strategy}")


# ----------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------


def test_names_are_validated(scene):
    with pytest.raises(ValueError, match="'light', 'bsdf', 'cosine', 'mis'"):
        DirectLighting(strategy="area")
    with pytest.raises(ValueError, match="'balance', 'power'"):
        DirectLighting(heuristic="max")
    with pytest.raises(ValueError, match="num_bsdf_samples"):
        DirectLighting(num_bsdf_samples=0)
    with pytest.raises(ValueError, match="strategy"):
        estimate_point(
            scene,
            ORIGIN,
            UP,
            UP,
            Lambert(RHO),
            key=jax.random.key(0),
            num_samples=4,
            strategy="nee",
        )
    with pytest.raises(TypeError, match="material"):
        estimate_point(
            scene,
            ORIGIN,
            UP,
            UP,
            "lambert",
            key=jax.random.key(0),
            num_samples=4,
            strategy="mis",
        )
    assert set(HEURISTICS) == {"balance", "power"}


# ----------------------------------------------------------------------------------
# Images
# ----------------------------------------------------------------------------------


def test_image_closed_form_and_chunk_invariance(scene):
    """Through `render`: the floor's underside under the sky, and the light seen directly."""
    integrator = DirectLighting(strategy="mis")
    spp = 4
    one = render(scene, integrator, spp=spp, key=jax.random.key(5), chunk_spp=1)
    four = render(scene, integrator, spp=spp, key=jax.random.key(5), chunk_spp=spp)
    assert np.array_equal(one.image, four.image) and np.array_equal(one.variance, four.variance)
    assert np.all(np.isfinite(four.image)) and np.all(four.image >= 0)
    assert int(four.nonfinite.sum()) == 0
    # Every pixel sees the floor from below, open to the sky only: rho L_sky. The samples
    # are i.i.d. across pixels, so the pixels' mean variance estimates the per-sample one.
    r = four.image[..., 0]
    mean, count = float(r.mean()), r.size * spp
    stderr = float(np.sqrt(four.variance[..., 0].mean() / count))
    z = (mean - RHO * L_SKY) / stderr
    print(f"image mean {mean:.5f} ± {stderr:.2g} vs {RHO * L_SKY}, z = {z:+.2f}")
    assert abs(z) < Z_CRIT
    # A camera looking up into the light (a black emitter): L = L_e exactly.
    camera = Camera.look_at(
        eye=(0.3, 0.2, 0.2),
        target=(0.3, 0.2, 1.0),
        up=(0.0, 1.0, 0.0),
        fov=10.0,
        resolution=(16, 16),
    )
    lamp = render(
        eqx.tree_at(lambda s: s.camera, scene, camera),
        integrator,
        spp=spp,
        key=jax.random.key(6),
        chunk_spp=spp,
    )
    np.testing.assert_allclose(lamp.image, L_E, rtol=1e-6)


# ----------------------------------------------------------------------------------
# The experiment
# ----------------------------------------------------------------------------------


def test_direct_sampling_experiment(tmp_path):
    path = pathlib.Path(__file__).parent.parent / "experiments" / "direct_sampling.py"
    spec = importlib.util.spec_from_file_location("direct_sampling", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result = module.main(["--quick", "--out", str(tmp_path)])
    for name in ("direct_sampling.csv", "direct_sampling.png", "direct_sampling_images.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    var = result["variance"]  # per-sample variance at the chosen points, 2^16 samples each
    # Veach's classic claims, each true by two orders of magnitude or more (measured in
    # --quick: 600x, 3e6x, 300x; see the experiment's docstring):
    # the sharpest plate reflecting the large light: BSDF sampling beats light sampling
    # (most light samples land outside the narrow lobe);
    assert var["sharp/large"]["bsdf"] < 0.01 * var["sharp/large"]["light"]
    # the diffuse plate: light sampling beats BSDF (= cosine) sampling, which rarely hits
    # a light (even without the rare small-light hits, by more than 100x);
    assert var["diffuse/large"]["light"] < 0.01 * var["diffuse/large"]["bsdf"]
    # MIS is never far from the better technique (measured at most 2.1x, at sharp/large),
    # while each single technique is more than 100x worse than MIS somewhere.
    for point, v in var.items():
        assert v["mis"] < 4.0 * min(v["light"], v["bsdf"]), point
    assert max(v["light"] / v["mis"] for v in var.values()) > 100
    assert max(v["bsdf"] / v["mis"] for v in var.values()) > 100

r"""Tests of mcrender.integrators.ao: the three AO estimators against closed forms.

L_ao(x) = (1/π) ∫ max(n·ω, 0) V(x, ω) dω. With a single convex polygonal occluder P
seen entirely above the tangent plane, L_ao = 1 - F(x -> P), where F is the
differential-area-to-polygon form factor, given exactly by Lambert's (1760) contour
formula (`_polygon_form_factor`). A parallel square also has the classical corner
formula (`_corner_form_factor`), which cross-checks the first.

Statistical thresholds: every mean is z-tested with `mean_test` (variance estimated
from the samples) at |z| < Z_MAX = 4.5, a two-sided false-alarm rate of 6.8e-6 per
test; with about 25 such tests the file's false-alarm rate is below 2e-4. Seeds are
fixed, so the outcome is deterministic.

Compilation dominates the run time: `estimate_point` compiles once per scene shape
and sample count (the estimator is a traced index), so every point query here uses
NUM_SAMPLES samples.
"""

import csv
import importlib.util
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcrender.bsdf import Lambert
from mcrender.camera import Camera
from mcrender.emitters import ConstantSky
from mcrender.integrators.ao import ESTIMATORS, AmbientOcclusion, estimate_point
from mcrender.render import render
from mcrender.scene import Scene
from mcrender.scenes import ao_scene
from mcrender.stats import mean_test

Z_MAX = 4.5  # two-sided normal tail 6.8e-6 per test
NUM_SAMPLES = 4096  # one compile per scene; the experiment's --quick uses the same count
EXPERIMENTS = pathlib.Path(__file__).parent.parent / "experiments"


# ----------------------------------------------------------------------------------
# Scenes (quads of two triangles each) and closed forms
# ----------------------------------------------------------------------------------


def _quads_scene(quads, **kwargs) -> Scene:
    """A scene of quads `(Q, 4, 3)`, each split into two triangles, all `Lambert(0.5)`."""
    quads = np.asarray(quads, np.float64)
    base = 4 * np.arange(quads.shape[0])[:, None]
    faces = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
    return Scene.from_arrays(
        quads.reshape(-1, 3), faces, 0, [Lambert(0.5)], name="test_ao", **kwargs
    )


def _floor(half: float, z: float = 0.0):
    """The square `[-half, half]^2` in the plane `z` (normal +z by its winding)."""
    return [(-half, -half, z), (half, -half, z), (half, half, z), (-half, half, z)]


def _estimate(scene, x, n, estimator, seed, max_distance=math.inf):
    """NUM_SAMPLES float64 samples of `estimate_point` with key `seed`."""
    samples = estimate_point(
        scene,
        jnp.asarray(x, jnp.float32),
        jnp.asarray(n, jnp.float32),
        key=jax.random.key(seed),
        num_samples=NUM_SAMPLES,
        estimator=estimator,
        max_distance=max_distance,
    )
    return np.asarray(samples, np.float64)


def _polygon_form_factor(x, n, polygon) -> float:
    """Lambert's formula: the form factor from a point `x` (normal `n`) to a polygon.

    `F = (1/2π) |Σ_i γ_i n·(r_i × r_{i+1}) / |r_i × r_{i+1}||`, with `r_i` the unit
    vectors from `x` to the vertices and `γ_i` the angle between consecutive ones
    (Stokes' theorem turns the cosine-weighted solid angle of the polygon,
    `(1/π) ∫_P cos θ dω`, into a contour integral). Exact for a polygon lying in
    the half-space `n·(p - x) >= 0` (float64).
    """
    r = np.asarray(polygon, np.float64) - np.asarray(x, np.float64)
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    total = 0.0
    for a, b in zip(r, np.roll(r, -1, axis=0), strict=True):
        c = np.cross(a, b)
        gamma = math.atan2(np.linalg.norm(c), float(np.dot(a, b)))
        total += gamma * float(np.dot(n, c)) / np.linalg.norm(c)
    return abs(total) / (2.0 * math.pi)


def _corner_form_factor(a: float, b: float, h: float) -> float:
    """The form factor from a point to an `a x b` parallel rectangle at height `h` above it,
    with one corner straight above the point (in Howell's catalog of configuration factors):

    `F = (1/2π) [X/√(1+X²) atan(Y/√(1+X²)) + Y/√(1+Y²) atan(X/√(1+Y²))]`, `X = a/h`,
    `Y = b/h`. (Lambert's formula with the two edges through the corner contributing
    0, their planes containing the normal.)
    """
    x, y = a / h, b / h
    sx, sy = math.sqrt(1 + x * x), math.sqrt(1 + y * y)
    return (x / sx * math.atan(y / sx) + y / sy * math.atan(x / sy)) / (2.0 * math.pi)


# Configurations (point at the origin on the floor z = 0, normal +z):
# - a vertical wall, the rectangle x = D_WALL, |y| <= W_WALL, 0 <= z <= H_WALL;
# - a parallel square of half-side S at height H above the point.
# Both scenes span the same bounding box, so they share one compilation (a scene's
# radius is a static field of its Emitters: another extent would recompile).
D_WALL, W_WALL, H_WALL = 1.0, 3.0, 1.0
S, H = 1.0, 1.0
WALL = [(D_WALL, -W_WALL, 0.0), (D_WALL, W_WALL, 0.0), (D_WALL, W_WALL, H_WALL),
        (D_WALL, -W_WALL, H_WALL)]  # fmt: skip
SQUARE = _floor(S, H)
ORIGIN, UP = (0.0, 0.0, 0.0), (0.0, 0.0, 1.0)


@pytest.fixture(scope="module")
def plane():
    """An open plane: a single large quad, nothing else."""
    return _quads_scene([_floor(100.0)])


@pytest.fixture(scope="module")
def wall_scene():
    return _quads_scene([_floor(10.0), WALL])


@pytest.fixture(scope="module")
def square_scene():
    return _quads_scene([_floor(10.0), SQUARE])


@pytest.fixture(scope="module")
def closed_box():
    """The closed cube `[-1, 1]^3`: 8 shared vertices, 12 triangles (watertight)."""
    v = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], np.float64)
    quads = [(0, 1, 3, 2), (4, 5, 7, 6), (0, 1, 5, 4), (2, 3, 7, 6), (0, 2, 6, 4), (1, 3, 7, 5)]
    faces = [f for a, b, c, d in quads for f in ((a, b, c), (a, c, d))]
    return Scene.from_arrays(v, faces, 0, [Lambert(0.5)], name="test_ao")


def test_closed_forms_agree():
    """The references check each other: Lambert's formula vs the corner formula, and the
    infinite wall's limit 1/2 (the wall blocks exactly the half-space x > 0 of directions,
    half of the cosine-weighted hemisphere by symmetry about the plane x = 0)."""
    square = _polygon_form_factor(ORIGIN, UP, SQUARE)
    assert square == pytest.approx(4 * _corner_form_factor(S, S, H), rel=1e-12)
    big = 1e7
    infinite = [(1.0, -big, 0.0), (1.0, big, 0.0), (1.0, big, big), (1.0, -big, big)]
    assert _polygon_form_factor(ORIGIN, UP, infinite) == pytest.approx(0.5, abs=1e-6)


# ----------------------------------------------------------------------------------
# The open plane: L_ao = 1
# ----------------------------------------------------------------------------------

# Per-sample variance on the open plane (V = 1), with Y's fourth central moment μ4 for
# the test of the sample variance (Var[s²] ≈ (μ4 - σ⁴)/n):
# - hemisphere: Y = 2 cos θ, cos θ ~ U[0, 1] (uniform hemisphere): σ² = 4/12 = 1/3,
#   μ4 = 16 E[(U - 1/2)^4] = 16/80 = 1/5.
# - sphere: Y = 4 max(c, 0), c = cos θ ~ U[-1, 1]: E[Y] = 1, E[Y²] = 16/6 = 8/3,
#   E[Y³] = 8, E[Y⁴] = 128/5, so σ² = 5/3 and μ4 = 128/5 - 32 + 16 - 4 + 1 = 33/5.
# - cosine: Y = V = 1 for every sample: σ² = 0.
OPEN_PLANE_MOMENTS = {"sphere": (5 / 3, 33 / 5), "hemisphere": (1 / 3, 1 / 5)}


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_open_plane_is_one(plane, estimator):
    y = _estimate(plane, (0.3, -0.2, 0.0), UP, estimator, seed=1)
    if estimator == "cosine":
        # Zero variance: the sample value is V itself, and V = 1 for every direction.
        assert np.all(y == 1.0)
        return
    assert abs(mean_test(y, 1.0).z) < Z_MAX
    variance, mu4 = OPEN_PLANE_MOMENTS[estimator]
    stderr = math.sqrt((mu4 - variance**2) / y.size)
    assert abs(y.var(ddof=1) - variance) < Z_MAX * stderr


def test_sphere_samples_below_the_horizon_are_zero(plane):
    """Half the sphere's directions lie below the surface and contribute exactly 0."""
    y = _estimate(plane, ORIGIN, UP, "sphere", seed=2)
    zero = np.mean(y == 0.0)
    # Binomial(n, 1/2): standard deviation 1/(2 √n).
    assert abs(zero - 0.5) < Z_MAX * 0.5 / math.sqrt(y.size)


# ----------------------------------------------------------------------------------
# Occluded points with closed forms
# ----------------------------------------------------------------------------------


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_wall(wall_scene, estimator):
    """A point on the floor at distance D_WALL from a vertical rectangular wall standing
    on the floor: L_ao = 1 - F(point -> wall), by Lambert's formula (0.5 for an
    infinite wall)."""
    expected = 1.0 - _polygon_form_factor(ORIGIN, UP, WALL)
    y = _estimate(wall_scene, ORIGIN, UP, estimator, seed=3)
    assert abs(mean_test(y, expected).z) < Z_MAX


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_parallel_square(square_scene, estimator):
    """A point under a parallel square of half-side S at height H, centered above it:
    L_ao = 1 - 4 F_corner(S, S, H) (four corner rectangles), about 0.446 here; and a
    point on the square's underside, looking down at the floor."""
    expected = 1.0 - 4.0 * _corner_form_factor(S, S, H)
    y = _estimate(square_scene, ORIGIN, UP, estimator, seed=4)
    assert abs(mean_test(y, expected).z) < Z_MAX
    # From the square's underside (normal -z) the floor below is a parallel square of
    # half-side 10 at distance H: L_ao = 1 - 4 F_corner(10, 10, H), about 0.008. (The
    # directions must be drawn about n, not about +z, for this to hold.)
    expected = 1.0 - 4.0 * _corner_form_factor(10.0, 10.0, H)
    y = _estimate(square_scene, (0.0, 0.0, H), (0.0, 0.0, -1.0), estimator, seed=14)
    assert abs(mean_test(y, expected).z) < Z_MAX


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_max_distance_under_square_is_a_disk(square_scene, estimator):
    """The same square with max_distance D (H < D, r = √(D² - H²) <= S): a direction
    hits the square's plane at distance H / cos θ, which is < D exactly inside the
    disk of radius r about the point's projection, and that disk lies in the square.
    So the occluded set is the cone of half-angle α, tan α = r / H, whose cosine-
    weighted fraction is sin² α = r²/(r² + H²): L_ao,D = 1 - (D² - H²)/D² = H²/D²."""
    d = 1.25
    assert math.sqrt(d * d - H * H) <= S
    y = _estimate(square_scene, ORIGIN, UP, estimator, seed=5, max_distance=jnp.float32(d))
    assert abs(mean_test(y, H * H / (d * d)).z) < Z_MAX


@pytest.mark.parametrize("estimator", ESTIMATORS)
def test_closed_box(closed_box, estimator):
    """At the center of a closed cube every ray hits a wall (watertight: none slips
    through an edge), so L_ao = 0 exactly, every sample 0. With max_distance 0.5 below
    the distance to every wall (>= 1), nothing occludes: L_ao,D = 1, the cosine
    estimator's every sample exactly 1, the others unbiased."""
    y = _estimate(closed_box, ORIGIN, UP, estimator, seed=6)
    assert np.all(y == 0.0)
    y = _estimate(closed_box, ORIGIN, UP, estimator, seed=7, max_distance=jnp.float32(0.5))
    if estimator == "cosine":
        assert np.all(y == 1.0)
    else:
        assert abs(mean_test(y, 1.0).z) < Z_MAX


# ----------------------------------------------------------------------------------
# Consistency on ao_scene(), argument checks
# ----------------------------------------------------------------------------------

SLOT = (0.85, 0.0, -0.5)  # on the ground between the cube and the pillar: L_ao ≈ 0.63
SCENE_UP = (0.0, 1.0, 0.0)


@pytest.fixture(scope="module")
def scene():
    return ao_scene()


def test_estimators_agree_on_ao_scene(scene):
    """At an occluded point the three means agree within their combined standard errors
    (independent keys, so the difference's variance is the sum of the variances)."""
    results = {
        e: mean_test(_estimate(scene, SLOT, SCENE_UP, e, seed=10 + i), 0.0)
        for i, e in enumerate(ESTIMATORS)
    }
    assert 0.4 < results["cosine"].mean < 0.8  # occluded, not open (V != 1)
    for a, b in [("sphere", "hemisphere"), ("sphere", "cosine"), ("hemisphere", "cosine")]:
        ra, rb = results[a], results[b]
        z = (ra.mean - rb.mean) / math.hypot(ra.stderr, rb.stderr)
        assert abs(z) < Z_MAX, (a, b, ra, rb)


def test_estimator_validation(plane):
    with pytest.raises(ValueError, match="'sphere', 'hemisphere', 'cosine'"):
        AmbientOcclusion("uniform")
    with pytest.raises(ValueError, match="'sphere', 'hemisphere', 'cosine'"):
        estimate_point(plane, ORIGIN, UP, key=jax.random.key(0), num_samples=4, estimator="cos")
    with pytest.raises(ValueError, match="num_samples"):
        AmbientOcclusion("cosine", num_samples=0)
    with pytest.raises(ValueError, match="max_distance"):
        AmbientOcclusion("cosine", max_distance=-1.0)


# ----------------------------------------------------------------------------------
# Images through render()
# ----------------------------------------------------------------------------------


TOP = 1.0  # half-side of the occluder in the image test


@pytest.fixture(scope="module")
def tiny_scene():
    """The square over a small floor, seen from above at 16 x 16, under a unit sky.

    The square is wound facing down (-z): the camera sees its back, so the image is 1
    on its top only if the integrator flips the normal towards the viewer."""
    camera = Camera.look_at(
        eye=(0.0, 0.0, 6.0), target=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), fov=50.0,
        resolution=(16, 16),
    )  # fmt: skip
    return _quads_scene(
        [_floor(1.6), _floor(TOP, H)[::-1]], camera=camera, emitters=[ConstantSky(1.0)]
    )


def _pixel_footprints(camera):
    """`(H, W, 4, 2)` points where rays through each pixel's corners meet the plane z=0."""
    width, height = camera.resolution
    j, i = np.meshgrid(np.arange(height + 1), np.arange(width + 1), indexing="ij")
    corners = jnp.asarray(np.stack([i, j], axis=-1).reshape(-1, 2), jnp.float32)
    origins, directions, _ = jax.vmap(camera.generate_ray)(corners)
    o, d = np.asarray(origins, np.float64), np.asarray(directions, np.float64)
    ground = (o - (o[:, 2:3] / d[:, 2:3]) * d)[:, :2].reshape(height + 1, width + 1, 2)
    return np.stack([ground[:-1, :-1], ground[:-1, 1:], ground[1:, :-1], ground[1:, 1:]], axis=2)


def test_render_image(tiny_scene):
    """Finite, in [0, 1] for the cosine estimator (an average of V in {0, 1}); pixels
    that see only the sky are 0 (a miss returns 0); pixels that see only the top of
    the occluder (nothing above it, V = 1) are exactly 1; bitwise the same image for
    chunk_spp = 1 and chunk_spp = spp."""
    integrator = AmbientOcclusion("cosine", num_samples=2)
    key = jax.random.key(5)
    full = render(tiny_scene, integrator, spp=4, key=key, chunk_spp=4)
    one = render(tiny_scene, integrator, spp=4, key=key, chunk_spp=1)
    image = full.image
    assert image.shape == (16, 16, 3) and np.all(np.isfinite(image))
    assert np.all((image >= 0.0) & (image <= 1.0))
    assert np.array_equal(image, one.image) and np.array_equal(full.variance, one.variance)
    # The footprint of a pixel on the floor's plane (its rays are a convex cone, so the
    # footprint is the quad of its corner rays' hits); the occluder's top at height H
    # projects through the eye (height 6) to the square of half-side TOP * 6 / (6 - H).
    feet = _pixel_footprints(tiny_scene.camera)
    outside = np.any(
        np.all(feet > 1.6, axis=2) | np.all(feet < -1.6, axis=2), axis=-1
    )  # every corner beyond the same edge of the floor
    top = np.all(np.abs(feet) < TOP * 6.0 / (6.0 - H), axis=(2, 3))
    assert outside.sum() >= 8 and top.sum() >= 8
    assert np.all(image[outside] == 0.0)
    assert np.all(image[top] == 1.0)
    floor_only = ~outside & ~top
    assert 0.0 < image[floor_only].mean() < 1.0  # the occluder shades the floor


# ----------------------------------------------------------------------------------
# The experiment
# ----------------------------------------------------------------------------------


def _run_experiment(out):
    spec = importlib.util.spec_from_file_location("ao_estimators", EXPERIMENTS / "ao_estimators.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.main(["--quick", "--out", str(out)])
    return module


def test_experiment(tmp_path):
    module = _run_experiment(tmp_path)
    assert (tmp_path / "ao_estimators.png").stat().st_size > 10_000
    assert (tmp_path / "ao_images.png").stat().st_size > 10_000
    with open(tmp_path / "ao_estimators.csv") as f:
        rows = list(csv.DictReader(f))
    assert set(rows[0]) == {"point", "estimator", "N", "mean", "variance"}
    table = {(r["point"], r["estimator"], int(r["N"])): r for r in rows}
    assert {p for p, _, _ in table} == set(module.POINTS)
    # Unoccluded (the pillar's top, nothing above y = 2): every cosine sample is V = 1.
    for (point, estimator, _), r in table.items():
        if point == "open" and estimator == "cosine":
            assert float(r["variance"]) == 0.0 and float(r["mean"]) == 1.0
    # The per-sample variances (N = 1: the variance over M = QUICK_SAMPLES independent
    # trials of one sample) at the "ground" point. With A = L_ao, B = (2/π) ∫ cos²θ V dω:
    #   Var_s = 2B - A²,  Var_h = B - A²,  Var_c = A(1 - A),
    #   Var_h - Var_c = B - A = (1/π) ∫ (2 cos²θ - cos θ) V dω
    #                 = 1/3 - (1/π) ∫_blocked (2 cos²θ - cos θ) dω > 1/3,
    # since every object seen from this point lies below 30° of elevation (the
    # experiment's docstring), where 2 cos²θ - cos θ < 0. The cosine-weighted measure of
    # elevations < 30° is cos²60° = 1/4, so A >= 3/4 and Var_c <= 3/16: the true ratios
    # are Var_h/Var_c > 1 + (1/3)/(3/16) = 25/9 and Var_s/Var_h = 1 + B/(B - A²) > 2.
    # Margin: the log of a sample variance of M samples has standard deviation
    # √((κ - 1)/M), κ the kurtosis: κ_c - 1 = 1/Var_c - 4 for the Bernoulli cosine
    # samples (≈ 59 here, from the measured mean); κ_h - 1 < 1 and κ_s - 1 < 4 for the
    # hemisphere and the sphere (0.80, 1.39 at this point and 0.89, 3.35 at the slot,
    # measured with 2^20 samples). Each observed ratio must exceed its bound times
    # exp(-Z_MAX sd): a false alarm rate below 6.8e-6 each.
    m = module.QUICK_SAMPLES
    var = {e: float(table[("ground", e, 1)]["variance"]) for e in ESTIMATORS}
    a_hat = float(table[("ground", "cosine", 1)]["mean"])
    q = a_hat * (1.0 - a_hat)
    sd_hc = math.sqrt((1.0 / q - 4.0 + 1.0) / m)
    sd_sh = math.sqrt((1.0 + 4.0) / m)
    assert var["hemisphere"] / var["cosine"] > 25 / 9 * math.exp(-Z_MAX * sd_hc)
    assert var["sphere"] / var["hemisphere"] > 2.0 * math.exp(-Z_MAX * sd_sh)
    assert var["cosine"] < var["hemisphere"] < var["sphere"]
    # Var_s/Var_h > 2 holds at every occluded point, the slot too (same margin).
    slot = {e: float(table[("slot", e, 1)]["variance"]) for e in ESTIMATORS}
    assert slot["sphere"] / slot["hemisphere"] > 2.0 * math.exp(-Z_MAX * sd_sh)

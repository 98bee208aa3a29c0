r"""Tests of photon mapping (`PhotonMapper`) and stochastic progressive photon mapping.

**The closed form.** In `scenes.furnace_box` every face is diffuse with albedo `ρ` and
emits `L_e`, so the radiance is the same everywhere inside: after at most `D` segments
`L = L_e Σ_{j<D} ρ^j`. With `D = 3` every part of the photon mapper is exercised: the
emission it sees (`L_e`), next-event estimation (`ρ L_e`) and the final gather's lookups
of the global map's depth-1 photons (`ρ² L_e`); SPPM's photons of depth 2 carry its
`ρ² L_e`. The incident flux density is uniform on every face, so the density estimate
is unbiased in a face's interior (`density`: the `k - 1` interior neighbours); its one
bias is at the edges, where the disc runs off the face (the other face's photons fail
the normal test) and the estimate is low by up to a half there.

**Error bars.** A photon mapper's pixels share their photon maps, so the spread of the
camera samples is not the error: the photon-mapper test repeats the whole estimate
(maps and camera samples) with `R` independent keys and tests the mean of the `R`
region means with their own spread (Student's `t` with `R - 1` degrees of freedom).
SPPM's passes are not independent either (the radius of a pass depends on the earlier
ones): it is repeated the same way, and a statistic of the whole curve (the log-log
slope of its error) gets the leave-one-out jackknife's standard error over the runs.
Each test states its false-alarm rate. Keys are fixed literals, so a run is
deterministic.

**Against the path tracer.** On `scenes.cornell_box` there is no closed form: SPPM's
error per region is measured against `PathTracer` at the same depth, its rate against
SPPM's theory and its final difference against SPPM's edge bias.

**Compile time.** The furnace tests share one scene shape, one photon budget (so one
compiled photon-tracing batch) and, where they can, one compiled camera pass (module
fixtures); the Cornell box adds one set of SPPM programs and a path tracer that
`tests/test_bdpt.py` compiles too (its test: 23-26 s alone, about 7 s less after
`test_bdpt.py`). The file runs in about a minute on two cores.
"""

import dataclasses

import jax
import numpy as np
import pytest
from scipy import stats

import mcrender
from mcrender import scenes
from mcrender.bsdf import Mirror
from mcrender.camera import Camera
from mcrender.emitters import PointLights
from mcrender.integrators import (
    PathTracer,
    PhotonMapper,
    StochasticPPM,
    render_progressive_photons,
)
from mcrender.scene import Scene

RHO = 0.5
LE = 1.0
DEPTH = 3
EXACT = LE * sum(RHO**j for j in range(DEPTH))  # 1.75
SIZE = 8
PHOTONS = 4000  # light paths per map and per SPPM pass: one compiled tracing batch
CAPACITY = 1 << 13
CENTER = (slice(2, -2), slice(2, -2))  # pixels at least 0.5 from the viewed face's edges


def _key(index: int):
    return jax.random.fold_in(jax.random.key(14), index)


def _t_quantile(alpha: float, dof: int) -> float:
    """The two-sided Student-`t` quantile at false-alarm rate `alpha`."""
    return float(stats.t.isf(0.5 * alpha, dof))


@pytest.fixture(scope="module")
def furnace():
    return scenes.furnace_box(albedo=RHO, emission=LE, resolution=(SIZE, SIZE))


@pytest.fixture(scope="module")
def mapper():
    # A fixed capacity: every map of this budget has the same shapes, so the camera pass
    # compiles once for all the keys below.
    return PhotonMapper(photons=PHOTONS, k=16, gather_rays=4, max_depth=DEPTH, capacity=CAPACITY)


@pytest.fixture(scope="module")
def furnace_renders(furnace, mapper):
    """`R` independent photon-mapper estimates (maps and camera samples): `(R, H, W)`."""
    images = []
    for r in range(12):
        prepared = mapper.prepare(furnace, _key(100 + r))
        result = mcrender.render(furnace, prepared, spp=8, key=_key(200 + r), chunk_spp=4)
        assert result.nonfinite.sum() == 0
        images.append(result.image[..., 0].astype(np.float64))
    return np.stack(images)


# ----------------------------------------------------------------------------------
# Closed forms
# ----------------------------------------------------------------------------------


def test_photon_mapper_furnace(furnace_renders):
    # NEE in the furnace is heavy-tailed (light samples on a neighbouring face close to
    # the point): the test region keeps 0.5 from the viewed face's edges.
    means = furnace_renders[:, CENTER[0], CENTER[1]].mean(axis=(1, 2))  # (R,)
    se = means.std(ddof=1) / np.sqrt(len(means))
    t = (means.mean() - EXACT) / se
    # One test at a false-alarm rate of 1e-3 (|t| < 4.4 for 11 degrees of freedom; seen:
    # +0.6 % ± 0.47 %). The final gather's lookups near the box's edges are biased low
    # (module docstring): with r_k ≈ 0.12 (8,000 photons, k = 16) that is a fraction of a
    # percent of L, within the error. Single pixels are not tested: at the edges NEE's
    # tail makes a pixel's mean over 12 runs wander by tens of percent.
    assert abs(t) < _t_quantile(1e-3, len(means) - 1), (means.mean(), se)
    assert se < 0.01 * EXACT  # power: the mean is known to 1 %


@pytest.fixture(scope="module")
def sppm_runs(furnace):
    """SPPM on the furnace from `R` keys: the image after every pass, `(R, passes, H, W)`."""
    sppm = StochasticPPM(photons_per_pass=PHOTONS, max_depth=DEPTH, initial_radius=0.4)
    runs = []
    for r in range(4):
        images = []

        def record(result, images=images):
            images.append(result.image[..., 0].astype(np.float64))

        render_progressive_photons(furnace, sppm, passes=32, key=_key(300 + r), callback=record)
        runs.append(np.stack(images))
    return np.stack(runs)


def test_sppm_furnace(sppm_runs):
    final = sppm_runs[:, -1]
    means = final[:, CENTER[0], CENTER[1]].mean(axis=(1, 2))
    se = means.std(ddof=1) / np.sqrt(len(means))
    # One test at a false-alarm rate of 1e-3 (|t| < 12.9 for 3 degrees of freedom; seen:
    # -0.7 % ± 0.54 %), and power: the runs' mean is known to 2 %.
    assert abs(means.mean() - EXACT) < _t_quantile(1e-3, len(means) - 1) * se, (means, se)
    assert se < 0.02 * EXACT


def test_sppm_is_consistent(sppm_runs):
    # The error against the exact image, edges included, falls with the passes: NEE's
    # noise as n^(-1/2), the photons' noise as n^(-α/2) and their edge bias as R_n, which
    # falls as n^(-(1-α)/2) while photons keep landing in the disc. Fitted over passes
    # 4 ... 32 the log-log slope of the RMSE is clearly negative (seen: -0.41, RMSE 0.87
    # at pass 4 and 0.30 at pass 32; -1/3 is SPPM's rate where the bias dominates). The
    # closed form is the converged reference here; `experiments/photon_mapping.py`
    # measures the same against a path tracer on `scenes.caustic`.
    rmse = np.sqrt(((sppm_runs - EXACT) ** 2).mean(axis=(0, 2, 3)))  # (passes,)
    n = np.arange(1, len(rmse) + 1)
    slope = np.polyfit(np.log(n[3:]), np.log(rmse[3:]), 1)[0]
    assert slope < -0.2, (slope, rmse)
    assert rmse[-1] < 0.6 * rmse[3], rmse


# ----------------------------------------------------------------------------------
# Against the path tracer on the Cornell box
# ----------------------------------------------------------------------------------

CORNELL_RUNS = 12
CORNELL_PASSES = 32  # not a square: unstratified camera samples, i.i.d. across passes
# Below the smallest pixel footprint (0.071 m: the box's front edges, 0.8 m from the
# camera, at 8x8), so a disc running off a face near an edge biases a pixel by O(R).
CORNELL_RADIUS = 0.05
REFERENCE_SPP = 2048


@pytest.fixture(scope="module")
def cornell():
    return scenes.cornell_box((SIZE, SIZE))


@pytest.fixture(scope="module")
def cornell_reference(cornell):
    """`PathTracer(max_depth=DEPTH)`: the image and each pixel's variance of one sample.

    Both estimate the same truncated series: SPPM's emission (`c = 1` segment), NEE
    (`c + 1 = 2`) and photons of depth `k = 2` (`c + k = 3`) are the path tracer's paths
    of 1, 2 and 3 segments (`sppm`'s depth test `c + k <= max_depth`). The settings and
    chunk are `tests/test_bdpt.py`'s, one compiled program for both.
    """
    result = mcrender.render(
        cornell, PathTracer(max_depth=DEPTH), spp=REFERENCE_SPP, key=_key(400), chunk_spp=16
    )
    return result.image.astype(np.float64), result.variance.astype(np.float64)


@pytest.fixture(scope="module")
def cornell_sppm(cornell):
    """SPPM on the Cornell box from `R` keys: the image after every pass, `(R, passes, H, W, 3)`."""
    sppm = StochasticPPM(photons_per_pass=PHOTONS, max_depth=DEPTH, initial_radius=CORNELL_RADIUS)
    runs = []
    for r in range(CORNELL_RUNS):
        images = []

        def record(result, images=images):
            images.append(result.image.astype(np.float64))

        render_progressive_photons(
            cornell, sppm, passes=CORNELL_PASSES, key=_key(500 + r), callback=record
        )
        runs.append(np.stack(images))
    return np.stack(runs)


def _regions(keep):
    """The pixels of `keep`, and those of each quadrant of the image."""
    h, w = keep.shape
    masks = [keep]
    for i in range(2):
        for j in range(2):
            m = np.zeros_like(keep)
            m[i * h // 2 : (i + 1) * h // 2, j * w // 2 : (j + 1) * w // 2] = True
            masks.append(m & keep)
    return masks


def _squared_errors(runs, reference, reference_noise2, mask):
    """`(R, passes)`: each run's mean squared error over `mask` against the reference,
    less the reference's own noise (`E[(I - ref)²] = MSE(I) + Var(ref)`, independent)."""
    return ((runs[:, :, mask] - reference[mask]) ** 2).mean(axis=(2, 3)) - reference_noise2


def _rmse_slope(squared_errors):
    """The least-squares slope of `log RMSE(n)` on `log n`, `RMSE² = mean over runs`."""
    n = np.arange(1, squared_errors.shape[1] + 1)
    return np.polyfit(np.log(n), 0.5 * np.log(squared_errors.mean(axis=0)), 1)[0]


def _jackknife(statistic, samples):
    """`statistic(samples)` and its leave-one-out jackknife standard error (axis 0)."""
    r = len(samples)
    left_out = np.array([statistic(np.delete(samples, i, axis=0)) for i in range(r)])
    se = np.sqrt((r - 1) / r * np.sum((left_out - left_out.mean()) ** 2))
    return statistic(samples), se


def test_sppm_converges_to_the_path_tracer_on_the_cornell_box(
    cornell, cornell_sppm, cornell_reference
):
    # The rate. After n passes (n x 4,000 photon paths) SPPM's squared error per pixel is
    # a sum of terms, each ∝ n^(-e): the direct part's noise (NEE at the visible point:
    # i.i.d. passes, e = 1), the photons' noise (e = α = 2/3), their bias in a face's
    # interior (∝ R_n² ∝ n^(α-1), squared: e = 2/3) and near its edges (∝ R_n while R_n
    # is below the pixel footprint, squared: e = 1/3). The log-log slope of such a sum is
    # a positive average of the -e/2, and so is a least-squares fit of it: the fitted
    # RMSE slope lies in [-1/2, -1/6], -1/2 while the noise dominates, -1/6 once the edge
    # bias does (-1/3 on interiors alone). The radius follows n^(α-1) from the first pass
    # on (its recursion for a uniform photon density fits -0.32 over passes 1 ... 32).
    # The reference's noise (1-3 % of the last pass's squared error) is subtracted; the
    # error of that estimate is a constant well below 1 % of it.
    #
    # The final error. After 32 passes R ≈ 0.48 R_0 = 0.024 m, and the bias is the
    # edges': within R of an edge a disc runs off its face, low by the fraction off it,
    # which averages 2/(3π) over the band, so a region is low by about
    # 0.21 R (edge length / area) ≈ 3 % for the box's ≈ 5 m of edges per m² of surface.
    # Each region's mean is allowed 5 % beyond its noise: a depth convention off by one
    # segment moves it by 11 ... 14 % (seen with SPPM at max_depth = 4).
    reference, variance = cornell_reference
    masks = _regions(scenes.cornell_light_free_pixels(cornell.camera))
    # 5 regions x 3 one-sided tests at a family-wise false-alarm rate of 1e-3, Student's
    # t with R - 1 degrees of freedom (|t| < 5.7).
    tests = 3 * len(masks)
    q = float(stats.t.isf(1.0 - (1.0 - 1e-3) ** (1.0 / tests), CORNELL_RUNS - 1))
    for region, mask in enumerate(masks):
        reference_noise2 = variance[mask].mean() / REFERENCE_SPP
        errors = _squared_errors(cornell_sppm, reference, reference_noise2, mask)
        slope, se = _jackknife(_rmse_slope, errors)
        # Seen: -0.42 ... -0.52 (± 0.02 ... 0.05): at 32 passes the noise dominates.
        assert -0.5 - q * se < slope < -1.0 / 6.0 + q * se, (region, slope, se)
        assert se < 0.1, (region, se)  # power: the slope is known to ± 0.1
        # Seen: -2.1 % ± 0.6 % over the image, -0.1 ... -3.8 % per quadrant.
        mean = reference[mask].mean()
        difference = cornell_sppm[:, -1][:, mask].mean(axis=(1, 2)) - mean  # (R,)
        se = difference.std(ddof=1) / np.sqrt(len(difference))
        assert abs(difference.mean()) < 0.05 * mean + q * se, (region, difference.mean() / mean)
        assert se < 0.02 * mean, (region, se / mean)  # power: the mean is known to 2 %


# ----------------------------------------------------------------------------------
# Determinism
# ----------------------------------------------------------------------------------


def test_photon_mapper_image_is_bitwise_independent_of_the_chunking(furnace, mapper):
    prepared = mapper.prepare(furnace, _key(100))
    four = mcrender.render(furnace, prepared, spp=8, key=_key(200), chunk_spp=4)
    two = mcrender.render(furnace, prepared, spp=8, key=_key(200), chunk_spp=2)
    np.testing.assert_array_equal(four.image, two.image)
    np.testing.assert_array_equal(four.variance, two.variance)


def test_sppm_image_is_a_function_of_the_key(furnace, sppm_runs):
    sppm = StochasticPPM(photons_per_pass=PHOTONS, max_depth=DEPTH, initial_radius=0.4)
    # Neither 3 nor 32 passes is a square, so both runs' camera samples are unstratified
    # (`Strata.for_spp`) and pass 3 of the long run is the short run.
    again = render_progressive_photons(furnace, sppm, passes=3, key=_key(300))
    np.testing.assert_array_equal(again.image[..., 0], sppm_runs[0, 2].astype(np.float32))


# ----------------------------------------------------------------------------------
# Configuration errors: a sentence naming the setting, never a NaN image
# ----------------------------------------------------------------------------------


def _mirror_only_scene():
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    camera = Camera.look_at((0.0, 0.0, 2.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), resolution=(4, 4))
    return Scene.from_arrays(
        v, np.array([[0, 1, 2], [0, 2, 3]]), 0, [Mirror(1.0)],
        emitters=[PointLights(np.array([0.0, 0.0, 1.0]), np.array([1.0, 1.0, 1.0]))],
        camera=camera,
    )  # fmt: skip


def test_configuration_errors(furnace, mapper):
    with pytest.raises(ValueError, match="`k` = 1 is too small"):
        PhotonMapper(k=1)
    with pytest.raises(ValueError, match="`gather_rays` must be an int >= 1"):
        PhotonMapper(gather_rays=0)
    with pytest.raises(ValueError, match="`kernel` must be one of"):
        PhotonMapper(kernel="gaussian")
    with pytest.raises(ValueError, match="`max_depth` .* must be an int >= 2"):
        PhotonMapper(max_depth=1)
    with pytest.raises(ValueError, match="needs Russian roulette"):
        StochasticPPM(max_depth=None)
    for alpha in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match=r"`alpha` .* must lie in \(0, 1\)"):
            StochasticPPM(alpha=alpha)
    for radius in (0.0, -1.0, float("inf")):
        with pytest.raises(ValueError, match="`initial_radius` must be a positive finite"):
            StochasticPPM(initial_radius=radius)
    with pytest.raises(ValueError, match="`passes` must be a positive int"):
        render_progressive_photons(furnace, StochasticPPM(), passes=0, key=_key(0))
    # Rendering before `prepare`.
    with pytest.raises(ValueError, match="call `mapper = mapper.prepare"):
        mcrender.render(furnace, mapper, spp=1, key=_key(0))
    # No surface for a photon to land on.
    with pytest.raises(ValueError, match="every material is a Dirac delta"):
        PhotonMapper(photons=16, k=2).prepare(_mirror_only_scene(), _key(0))
    # `k` above the photons stored (the budget's compiled batch: no new compile).
    with pytest.raises(ValueError, match=r"`k` = 100000 exceeds the [\d,]+ photons stored"):
        dataclasses.replace(mapper, k=100_000).prepare(furnace, _key(0))
    # A budget that does not fit in memory says how much it needs.
    with pytest.raises(ValueError, match=r"needing about [\d.]+ GiB .* more than the"):
        mapper.prepare(furnace, _key(0), memory_limit=1 << 10)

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
ones): it is repeated the same way. Each test states its false-alarm rate. Keys are
fixed literals, so a run is deterministic.

**Compile time.** Every test shares one scene shape, one photon budget (so one compiled
photon-tracing batch) and, where it can, one compiled camera pass (module fixtures); the
whole file runs in about a minute on two cores.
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

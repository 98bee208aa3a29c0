"""Tests of mcrender.parameters: names, get and set, tied materials, the light selection, the split.

Renders here are tiny (8x8, direct lighting: the cheapest kernel to compile); gradients
of tied parameters are compared with the sum over their members at the same key, which
is exact up to float32 summation order.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mcrender
from mcrender import parameters, scenes
from mcrender.bsdf import Lambert, Measured, Phong, tabulate_merl
from mcrender.emitters import ConstantSky, PointLights
from mcrender.materials import MaterialTable


@pytest.fixture(scope="module")
def box():
    return scenes.cornell_box((8, 8))


def _panel_scene(shared: bool):
    """A floor and an emissive ceiling panel facing it, built with one Lambert or two.

    `Scene.from_meshes` gives the panel a material of its own (its emission differs), so
    with one shared BSDF object the two materials are tied.
    """
    wall = Lambert((0.7, 0.6, 0.5))
    panel = wall if shared else Lambert((0.7, 0.6, 0.5))
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    floor = np.array([[-1, 0, -1], [-1, 0, 1], [1, 0, 1], [1, 0, -1]], float)
    ceiling = np.array([[-1, 1, -1], [1, 1, -1], [1, 1, 1], [-1, 1, 1]], float)
    camera = mcrender.Camera.look_at((0, 0.5, 3), (0, 0.5, 0), fov=60.0, resolution=(8, 8))
    meshes = [
        mcrender.Mesh(floor, quad, material=wall, name="floor"),
        mcrender.Mesh(ceiling, quad, material=panel, emission=(4.0, 4.0, 4.0), name="panel"),
    ]
    return mcrender.Scene.from_meshes(meshes, camera=camera, emitters=[ConstantSky(0.2)])


# --------------------------------------------------------------------------- names, get, set


def test_names_cover_materials_and_emitters(box):
    assert parameters.names(box) == (
        "floor.albedo",
        "right_wall.albedo",
        "left_wall.albedo",
        "light.albedo",
        "light.emission",
    )
    lit = scenes.cornell_box((8, 8), emitters=[PointLights((0.2, 0.4, 0.3), 1.0), ConstantSky(0.1)])
    assert parameters.names(lit)[-2:] == ("point_lights.intensities", "sky.radiance")
    np.testing.assert_array_equal(parameters.get(lit, "sky.radiance"), np.full(3, 0.1, np.float32))


def test_get_and_set_round_trip(box):
    red = box.materials.names.index("left_wall")
    np.testing.assert_array_equal(
        parameters.get(box, "left_wall.albedo"), box.materials.bsdfs[red].albedo
    )
    np.testing.assert_array_equal(parameters.get(box, "light.emission"), box.emission[-1])
    new = parameters.set(box, {"left_wall.albedo": 0.25, "light.emission": [1.0, 2.0, 3.0]})
    np.testing.assert_array_equal(
        parameters.get(new, "left_wall.albedo"), np.full(3, 0.25, np.float32)
    )
    np.testing.assert_array_equal(new.emission[-1], [1.0, 2.0, 3.0])
    # Everything else is untouched, and the scene's structure is the same (same programs).
    np.testing.assert_array_equal(
        parameters.get(new, "floor.albedo"), parameters.get(box, "floor.albedo")
    )
    assert jax.tree.structure(new) == jax.tree.structure(box)
    assert set(parameters.values(box)) == set(parameters.names(box))


def _reflected(scene, weights):
    """A cheap differentiable function of the materials: `Σ_i w_i f(id_i)` over hits of
    every material (`MaterialTable.eval`, the per-hit dispatch a render runs)."""
    ids = jnp.arange(scene.num_materials).repeat(3)
    w = jnp.array([0.0, 0.6, 0.8])
    values = jax.vmap(lambda k: scene.materials.eval(k, w, w))(ids)
    return jnp.sum(weights[: values.shape[0]] * values)


WEIGHTS = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.0, (12, 3)), jnp.float32)


def test_set_is_traceable_and_differentiable(box):
    """The gradient through `set` is the one through `eqx.tree_at` at the same leaf."""
    red = box.materials.names.index("left_wall")

    def by_name(a):
        return _reflected(parameters.set(box, {"left_wall.albedo": a}), WEIGHTS)

    def by_path(a):
        return _reflected(eqx.tree_at(lambda s: s.materials.bsdfs[red].albedo, box, a), WEIGHTS)

    a = jnp.array([0.5, 0.2, 0.1])
    g = jax.jit(jax.grad(by_name))(a)
    np.testing.assert_array_equal(g, jax.jit(jax.grad(by_path))(a))
    assert np.all(np.asarray(g) > 0)


def test_errors_name_the_parameter_and_the_choices(box):
    with pytest.raises(ValueError, match=r"no parameter 'left_wall\.kd'.*left_wall\.albedo"):
        parameters.get(box, "left_wall.kd")
    with pytest.raises(ValueError, match=r"'floor\.albedo' has shape \(3,\).*\(2,\)"):
        parameters.set(box, {"floor.albedo": [0.1, 0.2]})
    with pytest.raises(TypeError, match="mapping"):
        parameters.set(box, [("floor.albedo", 0.5)])


def test_duplicate_material_names_get_their_index():
    scene = mcrender.Scene.from_arrays(
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float),
        np.array([[0, 1, 2], [0, 1, 3]]),
        np.array([0, 1]),
        [Lambert(0.2), Lambert(0.4)],
        material_names=["wall", "wall"],
    )
    assert parameters.names(scene) == ("wall#0.albedo", "wall#1.albedo")
    np.testing.assert_array_equal(
        parameters.get(scene, "wall#1.albedo"), np.full(3, 0.4, np.float32)
    )


# --------------------------------------------------------------------------- light selection


def test_set_rebuilds_the_light_selection_unless_sampling_is_frozen():
    """Powers `π A L_e` (area) against `4π I` (point): the selection follows `set`'s radiance."""
    lit = scenes.cornell_box((4, 4), emitters=[PointLights((0.28, 0.4, 0.28), 0.05)])
    area = lit.emitters.num_point  # the first area light's global index

    def area_share(scene):
        pmf = jax.vmap(scene.emitters.selection_pmf)(jnp.arange(scene.emitters.num_lights))
        return float(jnp.sum(pmf[area:]))

    brighter = {"light.emission": 10.0 * parameters.get(lit, "light.emission")}
    before = area_share(lit)
    rebuilt = area_share(parameters.set(lit, brighter))
    assert rebuilt > before + 0.01  # the light got brighter: it is picked more often
    # ... as the scene built with that radiance would pick it:
    built = scenes.cornell_box(
        (4, 4),
        light_radiance=brighter["light.emission"],
        emitters=[PointLights((0.28, 0.4, 0.28), 0.05)],
    )
    assert rebuilt == pytest.approx(area_share(built), rel=1e-6)
    frozen = lit.with_frozen_sampling()
    assert area_share(parameters.set(frozen, brighter)) == before
    assert area_share(parameters.set(frozen, brighter, rebuild_selection=True)) == rebuilt
    assert area_share(parameters.set(lit, brighter, rebuild_selection=False)) == before


# --------------------------------------------------------------------------- ties


def test_materials_sharing_a_bsdf_object_are_one_parameter():
    tied, untied = _panel_scene(shared=True), _panel_scene(shared=False)
    assert tied.materials.names == ("floor", "panel") and tied.materials.ties == (0, 0)
    assert untied.materials.ties == (0, 1)
    assert parameters.names(tied) == ("floor.albedo", "panel.emission", "sky.radiance")
    assert "panel.albedo" in parameters.names(untied)
    # Either member's name reads and writes the group.
    new = parameters.set(tied, {"panel.albedo": 0.3})
    for k in range(2):
        np.testing.assert_array_equal(new.materials.bsdfs[k].albedo, np.full(3, 0.3, np.float32))
    np.testing.assert_array_equal(parameters.get(new, "floor.albedo"), np.full(3, 0.3, np.float32))


def test_a_tied_gradient_is_the_sum_over_the_members():
    tied, untied = _panel_scene(shared=True), _panel_scene(shared=False)
    a = jnp.array([0.5, 0.4, 0.3])
    shared = jax.grad(lambda a: _reflected(parameters.set(tied, {"floor.albedo": a}), WEIGHTS))(a)
    floor, panel = jax.grad(
        lambda a, b: _reflected(
            parameters.set(untied, {"floor.albedo": a, "panel.albedo": b}), WEIGHTS
        ),
        argnums=(0, 1),
    )(a, a)
    assert float(jnp.min(panel)) > 0 and float(jnp.min(floor)) > 0
    np.testing.assert_allclose(shared, floor + panel, rtol=1e-6)


def test_tie_ties_named_materials(box):
    tied = parameters.tie(box, "floor", "left_wall")
    assert tied.materials.ties == (0, 1, 0, 3)
    assert "left_wall.albedo" not in parameters.names(tied)
    np.testing.assert_array_equal(
        parameters.get(tied, "left_wall.albedo"), parameters.get(box, "floor.albedo")
    )
    new = parameters.set(tied, {"left_wall.albedo": 0.4})
    np.testing.assert_array_equal(parameters.get(new, "floor.albedo"), np.full(3, 0.4, np.float32))
    with pytest.raises(ValueError, match="at least two material names"):
        parameters.tie(box, "floor", "ceiling")
    phong = scenes.cornell_box((4, 4), tall_block=Phong(0.3, 0.4, 10.0))
    with pytest.raises(ValueError, match="differ in structure"):
        parameters.tie(phong, "floor", "tall_block")


def test_material_table_checks_its_ties():
    with pytest.raises(ValueError, match="first material of its group"):
        MaterialTable([Lambert(0.2), Lambert(0.4)], ties=(1, 1))
    with pytest.raises(ValueError, match="one int per material"):
        MaterialTable([Lambert(0.2)], ties=(0, 0))


# --------------------------------------------------------------------------- the split


def test_differentiable_parameters_are_the_named_ones_without_frozen_copies():
    measured = Measured(
        tabulate_merl(Phong(0.3, 0.3, 6.0), (8, 8, 16)), sampling_resolution=(2, 4, 4)
    )
    scene = scenes.cornell_box(
        (4, 4), tall_block=Phong(0.3, 0.4, 10.0), short_block=measured, emitters=[ConstantSky(0.1)]
    ).with_frozen_sampling()
    params, rest = parameters.differentiable_parameters(scene)
    assert jax.tree.structure(eqx.combine(params, rest)) == jax.tree.structure(scene)
    # One leaf per name (one area-light group: its radiance row is `light.emission`); the
    # frozen `sampling` copies and the measured BSDF's sampling tables are in `rest`.
    assert len(jax.tree.leaves(params)) == len(parameters.names(scene))
    tall = scene.materials.names.index("tall_block")
    assert params.materials.bsdfs[tall].kd is scene.materials.bsdfs[tall].kd
    assert jax.tree.leaves(params.materials.sampling) == []
    short = scene.materials.names.index("short_block")
    assert jax.tree.leaves(params.materials.bsdfs[short].sampler) == []
    assert params.emitters.sky.radiance is scene.emitters.sky.radiance

"""Mitsuba 3 scene files: the files in tests/data/mitsuba/ (written by hand) as mcrender scenes.

Each supported element is compared with what the XML says (geometry, transforms,
materials, lights, camera, settings); each file in errors/ must fail with the message,
line and file its first comment states. No rendering: these are host-side tests.
(`benchmarks/validate_mitsuba.py --xml` renders the Cornell box and the glass-and-mirror
box with Mitsuba and mcrender and compares them region by region.)
"""

import math
import pathlib
import re
import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from mcrender.bsdf import Dielectric, Lambert, Mirror, ModifiedPhong
from mcrender.io import MitsubaXMLError, RenderSettings, read_mitsuba_settings
from mcrender.io.mitsuba_xml import IOR_PRESETS
from mcrender.io.tessellation import angle_weighted_normals
from mcrender.scene import SceneError, load

DATA = pathlib.Path(__file__).parent / "data" / "mitsuba"
ELEMENTS = DATA / "elements"


def _by_name(scene, name):
    """`(vertices (n, 3, 3), geometric normals (n, 3))` of material `name`'s triangles."""
    k = scene.materials.names.index(name)
    tri = np.flatnonzero(np.asarray(scene.material_ids) == k)
    v = np.asarray(scene.vertices, np.float64)[np.asarray(scene.faces)[tri]]
    return v, np.asarray(scene.geometric_normals, np.float64)[tri]


def _bsdf(scene, name):
    k = scene.materials.names.index(name)
    return scene.materials.bsdfs[k], scene.materials.two_sided[k]


def _corners(m):
    """The rectangle `[-1, 1]^2 x {0}` under the 4x4 matrix `m`, as a set of points."""
    c = np.array([[-1, -1, 0, 1], [1, -1, 0, 1], [1, 1, 0, 1], [-1, 1, 0, 1]], float)
    return {tuple(np.round(p, 6)) for p in (c @ m.T)[:, :3]}


# ----- the two scenes of the validation ---------------------------------------------------


@pytest.fixture(scope="module")
def cornell():
    return load(DATA / "cornell_box.xml", with_settings=True)


def test_cornell_box_geometry_materials_and_light(cornell):
    scene, _ = cornell
    assert scene.num_triangles == 36  # 6 rectangles, a cube, an OBJ cube
    assert scene.materials.names == ("white", "red", "green", "light")
    assert scene.materials.two_sided == (False, True, True, False)  # diffuse is one-sided
    white, red, green, light = scene.materials.bsdfs
    np.testing.assert_allclose(white.albedo, [0.725, 0.71, 0.68], rtol=1e-6)
    np.testing.assert_allclose(red.albedo, [0.63, 0.065, 0.05], rtol=1e-6)
    np.testing.assert_allclose(green.albedo, [0.14, 0.45, 0.091], rtol=1e-6)
    np.testing.assert_allclose(light.albedo, 0.0)  # Mitsuba: an emitter's default BSDF
    np.testing.assert_allclose(scene.emission[3], [17, 12, 4])
    lo, hi = scene.bounds()
    np.testing.assert_allclose(lo, -1.0, atol=1e-6)
    np.testing.assert_allclose(hi, 1.0, atol=1e-6)
    lamp, normal = _by_name(scene, "light")
    np.testing.assert_allclose(normal, [[0, -1, 0]] * 2, atol=1e-6)  # facing down
    np.testing.assert_allclose(lamp[..., 1], 0.99, atol=1e-6)
    assert float(np.sum(scene.areas[np.asarray(scene.emitters.area.triangle_ids)])) == (
        pytest.approx(0.5 * 0.4, rel=1e-5)
    )
    # The white walls face the inside of the box (floor up, ceiling down, back wall +z).
    v, n = _by_name(scene, "white")
    for axis, side, normal in ((1, -1, [0, 1, 0]), (1, 1, [0, -1, 0]), (2, -1, [0, 0, 1])):
        big = np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1) > 3
        wall = np.all(np.abs(v[..., axis] - side) < 1e-6, axis=1) & big  # not a block's base
        assert wall.sum() == 2
        np.testing.assert_allclose(n[wall], [normal] * 2, atol=1e-6)
    red_v, red_n = _by_name(scene, "red")
    np.testing.assert_allclose(red_v[..., 0], -1.0, atol=1e-6)
    np.testing.assert_allclose(red_n, [[1, 0, 0]] * 2, atol=1e-6)
    green_v, green_n = _by_name(scene, "green")
    np.testing.assert_allclose(green_n, [[-1, 0, 0]] * 2, atol=1e-6)


def test_cornell_box_blocks_follow_their_transforms(cornell):
    scene, _ = cornell
    v, _ = _by_name(scene, "white")
    points = v.reshape(-1, 3)
    # The tall block: scale (0.3, 0.6, 0.3), rotate 25 degrees about y, translate.
    a = math.radians(25)
    rot = np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    corner = rot @ np.array([0.3, 0.6, 0.3]) + [-0.33, -0.4, -0.28]
    assert np.min(np.linalg.norm(points - corner, axis=1)) < 1e-6
    # The short block (OBJ): scale 0.3, rotate -18 degrees about y, translate.
    b = math.radians(-18)
    rot = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    corner = rot @ np.array([-0.3, -0.3, 0.3]) + [0.33, -0.7, 0.3]
    assert np.min(np.linalg.norm(points - corner, axis=1)) < 1e-6
    # The floor (a PLY without normals) gets computed normals, straight up; the blocks
    # are flat (the cube, and the OBJ with face_normals=true: split, face normals).
    normals = np.asarray(scene.vertex_normals)[np.asarray(scene.faces)]
    np.testing.assert_allclose(
        normals, np.repeat(scene.geometric_normals[:, None], 3, 1), atol=1e-6
    )


def test_cornell_box_camera_and_settings(cornell):
    scene, settings = cornell
    cam = scene.camera
    np.testing.assert_allclose(cam.eye, [0, 0, 3.9], atol=1e-6)
    np.testing.assert_allclose(cam.forward, [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(cam.right, [1, 0, 0], atol=1e-6)  # the red wall is on the left
    assert cam.resolution == (64, 64)
    assert float(cam.fov) == pytest.approx(39.3077, abs=1e-4)  # square film: x = y
    assert settings == RenderSettings(
        integrator="path",
        max_depth=8,
        rr_depth=5,
        spp=64,
        seed=0,
        resolution=(64, 64),
        pixel_filter="box",
        source=str(DATA / "cornell_box.xml"),
    )
    tracer = settings.path_tracer()
    assert (tracer.strategy, tracer.max_depth, tracer.rr, tracer.rr_depth) == (
        "mis",
        8,
        "throughput",
        5,
    )
    small, small_settings = load(
        DATA / "cornell_box.xml", parameters={"res": 16, "spp": 4}, with_settings=True
    )
    assert small.camera.resolution == (16, 16) and small_settings.spp == 4
    assert read_mitsuba_settings(DATA / "cornell_box.xml", resolution=(8, 6)).resolution == (8, 6)


def test_glass_and_mirror_spheres_are_tessellated_exactly_enough():
    scene = load(DATA / "glass_mirror_box.xml")
    glass, glass_sided = _bsdf(scene, "glass_sphere")
    mirror, _ = _bsdf(scene, "mirror_sphere")
    assert isinstance(glass, Dielectric) and not glass_sided
    assert float(glass.eta) == pytest.approx(1.5 / IOR_PRESETS["air"], rel=1e-6)
    assert isinstance(mirror, Mirror)
    np.testing.assert_allclose(mirror.reflectance, 0.9, rtol=1e-6)
    for name, center, radius in (
        ("glass_sphere", [-0.42, -0.59, -0.1], 0.4),
        ("mirror_sphere", [0.45, -0.65, 0.3], 0.35),
    ):
        v, _ = _by_name(scene, name)
        assert v.shape[0] == 5120  # icosphere, 4 subdivisions
        r = np.linalg.norm(v - center, axis=-1)
        assert np.all(np.abs(r / radius - 1) < 6.1e-4)  # vertices just outside the sphere
        area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
        assert area.sum() == pytest.approx(4 * math.pi * radius**2, rel=1e-5)
    k = scene.materials.names.index("mirror_sphere")
    faces = np.asarray(scene.faces)[np.asarray(scene.material_ids) == k]
    n = np.asarray(scene.vertex_normals)[faces.reshape(-1)]
    p = np.asarray(scene.vertices)[faces.reshape(-1)]
    np.testing.assert_allclose(n, (p - [0.45, -0.65, 0.3]) / 0.35, atol=1e-3)  # outward
    coarse = load(DATA / "glass_mirror_box.xml", sphere_subdivisions=2)
    assert _by_name(coarse, "glass_sphere")[0].shape[0] == 320


# ----- one file per family of elements ------------------------------------------------------


@pytest.fixture(scope="module")
def shapes():
    return load(ELEMENTS / "shapes.xml")


def test_rectangle_cube_and_flip_normals(shapes):
    v, n = _by_name(shapes, "rectangle")
    assert _corners(np.eye(4)) == {tuple(p) for p in np.round(v.reshape(-1, 3), 6)}
    np.testing.assert_allclose(n, [[0, 0, 1]] * 2)
    _, n = _by_name(shapes, "flipped_rectangle")
    np.testing.assert_allclose(n, [[0, 0, -1]] * 2)
    v, n = _by_name(shapes, "cube")
    assert v.shape[0] == 12
    np.testing.assert_allclose(v.reshape(-1, 3).min(0), [8, -3, -4])
    np.testing.assert_allclose(v.reshape(-1, 3).max(0), [12, 3, 4])
    assert np.all(np.einsum("ij,ij->i", n, v.mean(axis=1) - [10, 0, 0]) > 0)  # outwards
    # A mirroring transform keeps the front side: the rectangle still faces +z.
    v, n = _by_name(shapes, "mirrored_rectangle")
    np.testing.assert_allclose(n, [[0, 0, 1]] * 2)
    np.testing.assert_allclose(v[..., 2], -5)


def test_disk_and_spheres_have_their_exact_areas(shapes):
    def area(v):
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1).sum()

    v, n = _by_name(shapes, "disk")
    assert v.shape[0] == 128
    assert area(v) == pytest.approx(math.pi * 0.25, rel=1e-6)
    np.testing.assert_allclose(n, np.tile([0, 0, 1], (128, 1)), atol=1e-9)
    np.testing.assert_allclose(v[..., 2], 0.0, atol=1e-6)
    np.testing.assert_allclose(v[:, 0], [[0, -10, 0]] * 128, atol=1e-6)  # the fan's center
    v, _ = _by_name(shapes, "sphere")
    assert area(v) == pytest.approx(4 * math.pi * 4, rel=1e-6)
    np.testing.assert_allclose(v.reshape(-1, 3).mean(0), [0, 20, 0], atol=1e-3)
    v, _ = _by_name(shapes, "moved_sphere")
    np.testing.assert_allclose(v.reshape(-1, 3).mean(0), [1, 0, -20], atol=1e-3)
    assert area(v) == pytest.approx(4 * math.pi * 0.25, rel=1e-6)


def test_mesh_files_normals_follow_face_normals(shapes):
    """The OBJ without normals gets angle-weighted vertex normals (Mitsuba's rule): at a
    cube's corner, the diagonal. The PLY with `face_normals=true` is flat."""
    k = shapes.materials.names.index("smooth_obj")
    faces = np.asarray(shapes.faces)[np.asarray(shapes.material_ids) == k]
    p = np.asarray(shapes.vertices)[faces.reshape(-1)] - [0, 30, 0]
    n = np.asarray(shapes.vertex_normals)[faces.reshape(-1)]
    np.testing.assert_allclose(n, p / np.linalg.norm(p, axis=1, keepdims=True), atol=1e-6)
    k = shapes.materials.names.index("ply")
    faces = np.asarray(shapes.faces)[np.asarray(shapes.material_ids) == k]
    n = np.asarray(shapes.vertex_normals)[faces.reshape(-1)]
    np.testing.assert_allclose(n, np.tile([0, 1, 0], (6, 1)), atol=1e-6)  # split, flat


def test_angle_weighted_normals_weigh_by_the_corner_angle():
    """At vertex 0: a triangle with normal +z and a 90 degree corner, one with normal +y
    and a 45 degree corner; the normal is `normalize(pi/2 z + pi/4 y)`."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 0, 1]], float)
    f = np.array([[0, 1, 2], [0, 3, 1]])
    expected = np.array([0, math.pi / 4, math.pi / 2]) / math.hypot(math.pi / 4, math.pi / 2)
    np.testing.assert_allclose(angle_weighted_normals(v, f)[0], expected, atol=1e-12)
    np.testing.assert_allclose(angle_weighted_normals(v, f)[2], [0, 0, 1], atol=1e-12)


def test_transform_steps_compose_in_mitsubas_order():
    scene = load(ELEMENTS / "transforms.xml")

    def matrix(linear=np.eye(3), shift=(0, 0, 0)):
        m = np.eye(4)
        m[:3, :3], m[:3, 3] = linear, shift
        return m

    rot_x = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # +90 degrees about x
    rot_z = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]], float)  # +90 degrees about z
    expected = {
        "translate": matrix(shift=(1, 2, 3)),
        "rotate": matrix(rot_x),
        "scale": matrix(np.diag([2, 0.5, 1])),
        "matrix": matrix(rot_z, (4, 5, 6)),
        # lookat: columns (up x dir, up, dir, origin) with dir = +z, up = +y.
        "lookat": matrix(np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), (1, 1, 1)),
        "composed": matrix(rot_z @ np.diag([2, 1, 1]), (-7, 0, 0)),
    }
    for name, m in expected.items():
        v, n = _by_name(scene, name)
        assert {tuple(p) for p in np.round(v.reshape(-1, 3), 6)} == _corners(m), name
        normal = np.linalg.inv(m[:3, :3]).T @ [0, 0, 1]
        np.testing.assert_allclose(n[0], normal / np.linalg.norm(normal), atol=1e-9)


def test_every_supported_bsdf():
    scene = load(ELEMENTS / "materials.xml")

    def check(name, kind, two_sided, **fields):
        bsdf, sided = _bsdf(scene, name)
        assert type(bsdf) is kind and sided is two_sided, name
        for field, value in fields.items():
            np.testing.assert_allclose(getattr(bsdf, field), value, rtol=1e-6, err_msg=name)

    check("diffuse_rgb", Lambert, False, albedo=[0.2, 0.4, 0.6])
    check("diffuse_spectrum", Lambert, False, albedo=0.3)
    check("diffuse_float", Lambert, False, albedo=0.7)
    check("diffuse_default", Lambert, False, albedo=0.5)
    check("twosided", Lambert, True, albedo=0.1)
    check("mirror", Mirror, False, reflectance=1.0)
    check("tinted_mirror", Mirror, False, reflectance=[0.9, 0.8, 0.7])
    check("twosided_mirror", Mirror, True, reflectance=1.0)
    check("glass_default", Dielectric, False, eta=1.5046 / 1.000277)
    check("water_in_air", Dielectric, False, eta=1.333 / 1.000277)
    check("glass_in_water", Dielectric, False, eta=1.5 / 1.333)
    check("phong", ModifiedPhong, False, kd=0.4, ks=0.3, exponent=12.0)
    check("phong_default", ModifiedPhong, False, kd=0.5, ks=0.2, exponent=30.0)
    check("default diffuse", Lambert, False, albedo=0.5)
    lamp = scene.materials.names.index("lamp")
    assert isinstance(scene.materials.bsdfs[lamp], Lambert)
    np.testing.assert_allclose(scene.materials.bsdfs[lamp].albedo, 0.0)
    np.testing.assert_allclose(scene.emission[lamp], 1.0)  # the area emitter's default
    # Overriding the sidedness of every opaque material (the glass keeps its own).
    forced = load(ELEMENTS / "materials.xml", two_sided=True)
    for bsdf, sided in zip(forced.materials.bsdfs, forced.materials.two_sided, strict=True):
        assert sided is not isinstance(bsdf, Dielectric)


def test_conductors_with_eta_and_k_can_be_approximated_with_a_warning():
    path = DATA / "errors" / "conductor_eta_k.xml"
    with pytest.warns(UserWarning, match=r"approximated by a mirror of its normal-incidence"):
        scene = load(path, approximate_conductors=True)
    eta, k = np.array([0.2, 0.9, 1.1]), np.array([3.9, 2.4, 2.2])
    r0 = ((eta - 1) ** 2 + k**2) / ((eta + 1) ** 2 + k**2)
    np.testing.assert_allclose(scene.materials.bsdfs[0].reflectance, r0, rtol=1e-6)


def test_point_constant_and_area_emitters():
    scene = load(ELEMENTS / "emitters.xml")
    np.testing.assert_allclose(scene.emitters.point.positions, [[1, 2, 3], [-4, 0, 0]])
    np.testing.assert_allclose(scene.emitters.point.intensities, [[10, 20, 30], [1, 1, 1]])
    np.testing.assert_allclose(scene.emitters.sky.radiance, 0.25)
    np.testing.assert_allclose(scene.emission[scene.materials.names.index("panel")], 5.0)


def _warned(path, **options) -> tuple[object, list[str]]:
    """`load(path, **options)` and the messages of the warnings it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = load(path, **options)
    return out, [str(w.message) for w in caught]


def _sensor(**parameters):
    """sensors.xml with `parameters`; it sets near_clip 0.1 and far_clip 100, warned about."""
    out, messages = _warned(ELEMENTS / "sensors.xml", parameters=parameters, with_settings=True)
    assert any("near_clip 0.1 and far_clip 100.0 are ignored" in m for m in messages)
    return out, messages


def test_perspective_sensor_fov_axis_film_sampler_and_shutter():
    (scene, settings), _ = _sensor()
    cam = scene.camera
    assert cam.resolution == (40, 30)
    # fov 50 along x on a 4:3 film: tan(fov_y / 2) = tan(25 deg) * 3 / 4.
    assert float(cam.tan_half_fov) == pytest.approx(math.tan(math.radians(25)) * 0.75, rel=1e-6)
    np.testing.assert_allclose(cam.eye, [0, 1, 5], atol=1e-6)
    np.testing.assert_allclose(cam.forward, [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose([cam.t_open, cam.t_close], [0.25, 0.75])
    assert (settings.spp, settings.seed, settings.pixel_filter) == (16, 7, "box")
    assert settings.integrator is None
    with pytest.raises(ValueError, match="names no path integrator"):
        settings.path_tracer()
    (y_axis, _), _ = _sensor(fov_axis="y")
    assert float(y_axis.camera.tan_half_fov) == pytest.approx(math.tan(math.radians(25)), 1e-6)
    (wide, _), _ = _warned(ELEMENTS / "sensors.xml", resolution=(80, 30), with_settings=True)
    assert wide.camera.resolution == (80, 30)  # fov still along x: tan_y = tan(25) 30 / 80
    assert float(wide.camera.tan_half_fov) == pytest.approx(
        math.tan(math.radians(25)) * 30 / 80, rel=1e-6
    )


def test_a_mirrored_sensor_flips_the_image_as_mitsuba_does():
    """With `<scale x="-1"/>` in its to_world, Mitsuba 3.9 shows a point at +x on the left
    (checked with `mi.render`): film +x is `-to_world x`, mirrored or not."""
    (plain, _), _ = _sensor()
    (mirrored, _), _ = _sensor(scale_x=-1)
    point = jnp.array([1.2, 1.8, 0.0])
    x_plain = float(plain.camera.project(point)[0][0])
    x_mirrored = float(mirrored.camera.project(point)[0][0])
    assert x_plain > 20 and x_mirrored == pytest.approx(40 - x_plain, abs=1e-4)
    np.testing.assert_allclose(mirrored.camera.right, [-1, 0, 0], atol=1e-6)


def test_filters_other_than_box_are_warned_about():
    (_, settings), messages = _sensor(filter="tent")
    assert any("sample_border=false Mitsuba cuts the tent filter" in m for m in messages)
    assert settings.pixel_filter == "tent"
    (_, settings), messages = _sensor(filter="gaussian")
    assert any("windowed at 2 px" in m and "truncated at 1.5 px" in m for m in messages)
    assert settings.pixel_filter == "gaussian"
    (_, settings), messages = _sensor()
    assert len(messages) == 1  # the box filter is not warned about, only the clip planes


def test_mitsubas_defaults_without_fov_film_sampler_or_integrator():
    with warnings.catch_warnings(record=True):  # the default gaussian filter is warned about
        warnings.simplefilter("always")
        scene, settings = load(ELEMENTS / "focal_length.xml", with_settings=True)
    assert scene.camera.resolution == (768, 576)
    # 50 mm on 35 mm film: Mitsuba 3.9 reports x_fov 38.1848 (mi.traverse(sensor)['x_fov']).
    tan_x = float(scene.camera.tan_half_fov) * 768 / 576
    assert math.degrees(2 * math.atan(tan_x)) == pytest.approx(38.1848, abs=1e-3)
    assert (settings.spp, settings.pixel_filter, settings.integrator) == (4, "gaussian", None)


def test_thinlens_sensor_and_focal_length():
    scene, settings = load(ELEMENTS / "thinlens.xml", with_settings=True)  # no warning
    cam = scene.camera
    assert float(cam.aperture_radius) == pytest.approx(0.1)
    assert float(cam.focus_distance) == pytest.approx(4.0)
    # 35 mm: Mitsuba 3.9 reports x_fov 52.6225 on a 4:3 film; on this square film the
    # diagonal is the same angle, so tan(x_fov / 2) = tan(diagonal / 2) / sqrt(2).
    diagonal = 2 * math.atan(math.hypot(36, 24) / 70)
    assert float(cam.tan_half_fov) == pytest.approx(math.tan(diagonal / 2) / math.sqrt(2), 1e-6)
    assert settings.max_depth is None and settings.rr_depth == 5  # Mitsuba's defaults
    tracer = settings.path_tracer()
    assert tracer.max_depth is None and tracer.rr == "throughput"


def test_defaults_parameters_includes_paths_aliases_and_refs():
    scene = load(ELEMENTS / "syntax.xml")
    gray, _ = _bsdf(scene, "gray")
    np.testing.assert_allclose(gray.albedo, 0.25)
    assert scene.num_materials == 1  # the alias and the include's ref share the BSDF
    corners = np.asarray(scene.vertices)[np.asarray(scene.faces)].reshape(-1, 3)
    cube = np.all(np.isclose(np.abs(corners), 0.25), axis=1)  # <scale value="$albedo"/>
    assert cube.sum() == 36
    brighter = load(ELEMENTS / "syntax.xml", parameters={"albedo": 0.5})
    np.testing.assert_allclose(brighter.materials.bsdfs[0].albedo, 0.5)


def test_mitsuba_06_files_are_upgraded():
    scene, settings = load(ELEMENTS / "legacy.xml", with_settings=True)
    assert (settings.max_depth, settings.rr_depth, settings.spp) == (5, 2, 32)
    assert scene.camera.resolution == (20, 10)
    assert float(scene.camera.fov) == pytest.approx(30.0, rel=1e-5)  # fovAxis="y"
    glass = next(b for b in scene.materials.bsdfs if isinstance(b, Dielectric))
    assert float(glass.eta) == pytest.approx(1.6, rel=1e-6)
    phong, _ = _bsdf(scene, "floor")
    assert isinstance(phong, ModifiedPhong)
    np.testing.assert_allclose([phong.kd[0], phong.ks[0], phong.exponent], [0.5, 0.25, 40.0])


def test_settings_roulette_follows_mitsubas_rr_depth():
    assert RenderSettings(integrator="path", max_depth=8, rr_depth=5).roulette
    assert not RenderSettings(integrator="path", max_depth=5, rr_depth=5).roulette
    assert RenderSettings(integrator="path", max_depth=None, rr_depth=5).roulette
    tracer = RenderSettings(integrator="path", max_depth=4, rr_depth=5).path_tracer()
    assert tracer.rr is None and tracer.max_depth == 4


def test_options_of_the_other_format_are_refused(tmp_path):
    with pytest.raises(ValueError, match="`shading_normals` does not apply to Mitsuba"):
        load(DATA / "cornell_box.xml", shading_normals="flat")
    obj = tmp_path / "t.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(ValueError, match="`parameters` does not apply to mesh files"):
        load(obj, parameters={"a": 1})
    scene, settings = load(obj, with_settings=True)
    assert settings == RenderSettings()


# ----- errors: one file each, its first comment says the message and line ---------------------

_ERRORS = sorted((DATA / "errors").glob("*.xml"))
_EXPECTED = re.compile(r"<!-- error(?: \(line (\d+)\))?: (.*) -->")


@pytest.mark.parametrize("path", _ERRORS, ids=[p.stem for p in _ERRORS])
def test_each_unsupported_or_invalid_element_is_an_error_naming_its_line(path):
    line, pattern = _EXPECTED.match(path.read_text().splitlines()[0]).groups()
    with pytest.raises(MitsubaXMLError) as error, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the default gaussian filter's warning
        load(path)
    message = str(error.value)
    assert re.search(pattern, message), message
    assert path.name in message
    if line is not None:
        assert f"line {line}" in message, message
    assert isinstance(error.value, SceneError)


def test_every_error_file_is_listed():
    assert len(_ERRORS) >= 40


def test_a_second_sensor_is_ignored_with_a_warning(tmp_path):
    text = (ELEMENTS / "sensors.xml").read_text()
    sensor = text[text.index("    <sensor") : text.index("</sensor>") + len("</sensor>")]
    two = tmp_path / "two.xml"
    two.write_text(text.replace("</sensor>", "</sensor>\n" + sensor, 1))
    _, messages = _warned(two)
    assert any("has 2 sensors; mcrender uses the first" in m for m in messages)

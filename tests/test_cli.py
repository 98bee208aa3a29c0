"""The command line: help, errors for bad input, a tiny render, the experiment runner.

Also: Mitsuba files rendered with their own settings, cameras framed automatically,
lights added to a mesh without any, and the output's format checked before rendering.
"""

import math
import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

from mcrender import cli, image
from mcrender.io import RenderSettings

DATA = pathlib.Path(__file__).parent / "data" / "mitsuba"


def test_help_documents_every_render_option(capsys):
    with pytest.raises(SystemExit) as done:
        cli.main(["render", "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    for option in ("--integrator", "--spp", "--resolution", "--max-depth", "--seed", "--out"):
        assert option in out


def test_bad_arguments_are_refused_with_a_message(capsys, tmp_path):
    with pytest.raises(SystemExit):
        cli.main(["render", "--resolution", "12by7"])
    assert "256x256" in capsys.readouterr().err
    assert cli.main(["render", str(tmp_path / "missing.obj")]) == 2
    assert "no such scene file" in capsys.readouterr().err
    assert cli.main(["experiment", "no-such-study"]) == 2
    for option, value in (("--max-depth", "0"), ("--view", "up"), ("--sky", "-1"), ("-D", "x")):
        with pytest.raises(SystemExit):
            cli.main(["render", option, value])
        assert "must" in capsys.readouterr().err


def test_tiny_render_writes_png_and_exr_with_a_mitsuba_files_settings(tmp_path, capsys):
    """The Cornell box file renders at its own resolution ($res = 8, set with -D) and
    filter, spp from the command line, in a crop window; the EXR beside the PNG carries
    the metadata, the standard error layer and the AOVs asked for."""
    out = tmp_path / "ao.png"
    argv = ["render", str(DATA / "cornell_box.xml"), "-D", "res=8", "--spp", "2"]
    argv += ["--aov", "albedo,depth", "--crop", "1,2,7,8"]
    code = cli.main([*argv, "--integrator", "ao", "--quiet", "--stderr", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    layers, metadata = image.read_exr_layers(tmp_path / "ao.exr")
    exr = layers[""]
    assert exr.shape == (6, 6, 3) and np.all(np.isfinite(exr))
    assert np.all((exr >= 0) & (exr <= 1)) and exr.max() > 0  # cosine AO lies in [0, 1]
    assert layers["stderr"].shape == (6, 6, 3) and np.all(layers["stderr"] >= 0)
    assert layers["albedo"].shape == (6, 6, 3) and layers["depth"].shape[:2] == (6, 6)
    assert np.all(layers["depth"] > 0) and np.all((layers["albedo"] >= 0) & (layers["albedo"] <= 1))
    assert metadata["spp"] == "2" and metadata["seed"] == "0"
    assert metadata["pixel_filter"] == "box" and "AmbientOcclusion" in metadata["integrator"]
    assert "cornell_box.xml" in metadata["scene"] and float(metadata["render_seconds"]) >= 0
    assert out.stat().st_size > 0
    assert "6x6, 2 spp, ao" in capsys.readouterr().out


def test_experiment_list_names_the_studies(capsys):
    assert cli.main(["experiment", "list"]) == 0
    names = capsys.readouterr().out.split()
    assert "mc_1d" in names and "ao_estimators" in names


def _args(*argv):
    return cli.build_parser().parse_args(["render", *argv])


def test_the_output_format_is_checked_before_anything_else(tmp_path, capsys):
    """A bad --out fails at once: before the (missing) scene is even looked at."""
    assert cli.main(["render", str(tmp_path / "missing.obj"), "--out", "x.jpg"]) == 2
    err = capsys.readouterr().err
    assert "extension must be .exr" in err and "not '.jpg'" in err and "no such" not in err


def test_max_depth_accepts_inf_and_minus_one():
    assert _args("--max-depth", "inf").max_depth == math.inf
    assert _args("--max-depth", "-1").max_depth == math.inf
    plan = cli._render_plan(_args("--max-depth", "inf"), RenderSettings())
    assert plan["max_depth"] is None and plan["roulette"]  # unbounded needs roulette
    plan = cli._render_plan(_args(), RenderSettings())
    assert (plan["spp"], plan["max_depth"], plan["roulette"], plan["seed"]) == (64, 8, False, 0)


def test_a_mitsuba_files_settings_are_used_unless_overridden():
    settings = RenderSettings(
        integrator="path", max_depth=6, rr_depth=2, spp=32, seed=5, pixel_filter="tent"
    )
    plan = cli._render_plan(_args(), settings)
    assert plan == dict(spp=32, seed=5, pixel_filter="tent", max_depth=6, rr_depth=2, roulette=True)
    plan = cli._render_plan(_args("--spp", "4", "--max-depth", "3", "--seed", "0"), settings)
    assert (plan["spp"], plan["max_depth"], plan["seed"]) == (4, 3, 0)
    assert not cli._render_plan(
        _args(), RenderSettings(integrator="path", max_depth=5, rr_depth=5)
    )["roulette"]


def test_auto_camera_frames_the_bounding_box_from_each_view():
    lo, hi = np.array([-1.0, 0.0, -2.0]), np.array([3.0, 1.0, 0.5])
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    for view in [*cli.VIEWS.values(), (1.0, 1.0, 1.0)]:
        cam = cli.frame_bounding_box(lo, hi, view=view, fov=40.0, fov_axis="y", resolution=(40, 30))
        direction = np.asarray(cam.eye) - 0.5 * (lo + hi)
        np.testing.assert_allclose(
            direction / np.linalg.norm(direction), np.array(view) / np.linalg.norm(view), atol=1e-6
        )
        _, visible = jax_project(cam, corners)
        assert visible.all(), view


def jax_project(cam, points):
    xy, visible = zip(*(cam.project(jnp.asarray(p, jnp.float32)) for p in points), strict=True)
    return np.asarray(xy), np.asarray(visible)


def test_a_mesh_without_lights_gets_a_sky_or_a_headlight(tmp_path, capsys):
    obj = tmp_path / "tri.obj"
    obj.write_text("v -1 -1 0\nv 1 -1 0\nv 0 1 0\nf 1 2 3\n")
    assert cli.main(["render", str(obj), "--quiet", "--out", str(tmp_path / "a.png")]) == 2
    err = capsys.readouterr().err
    assert "the scene has no light" in err and "--sky 1" in err and "--headlight" in err
    args = _args(str(obj), "--headlight", "2", "--sky", "0.1,0.2,0.3", "--view", "front")
    scene, settings = cli._load_scene(args)
    scene = cli._add_lights(args, cli._place_camera(args, scene, settings))
    np.testing.assert_allclose(scene.emitters.sky.radiance, [0.1, 0.2, 0.3])
    light = np.asarray(scene.emitters.point.positions[0])
    eye = np.asarray(scene.camera.eye)
    assert light[1] > eye[1] and abs(light[2] - eye[2]) < 1e-6  # just above the camera
    # A white diffuse surface at the look-at point facing it: L = I / d^2 / pi = 2.
    intensity = float(scene.emitters.point.intensities[0, 0])
    assert intensity / np.sum(light**2) / np.pi == pytest.approx(2.0, rel=1e-5)
    placed = cli._place_camera(
        _args(str(obj), "--look-from", "0,0,5", "--fov", "30"), *cli._load_scene(_args(str(obj)))
    )
    np.testing.assert_allclose(placed.camera.eye, [0, 0, 5])
    assert float(placed.camera.fov) == pytest.approx(30.0, rel=1e-5)

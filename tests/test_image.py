"""Image output: the EXR writer against the reference OpenEXR reader; sRGB and tone mapping."""

import numpy as np
import pytest

from mcrender import image


def test_exr_round_trip_and_reference_reader(tmp_path):
    OpenEXR = pytest.importorskip("OpenEXR")
    img = (np.random.default_rng(0).random((5, 7, 3)) * 10).astype(np.float32)
    img[0, 0] = (1e-30, 3e5, 0.0)  # tiny and huge values survive: float32, no compression
    path = image.save(tmp_path / "a.exr", img)
    np.testing.assert_array_equal(image.read_exr(path), img)
    with OpenEXR.File(str(path)) as f:
        np.testing.assert_array_equal(f.channels()["RGB"].pixels, img)


def test_srgb_curve_endpoints_and_continuity():
    x = np.array([0.0, 0.0031308, 1.0, 2.0])
    y = image.linear_to_srgb(x)
    assert y[0] == 0 and y[2] == pytest.approx(1.0) and y[3] == pytest.approx(1.0)
    # The two pieces meet at the threshold.
    assert 12.92 * 0.0031308 == pytest.approx(1.055 * 0.0031308 ** (1 / 2.4) - 0.055, rel=1e-3)


def test_tonemap_marks_non_finite_pixels_and_writes_png(tmp_path):
    img = np.full((2, 2, 3), 0.5)
    img[1, 1, 0] = np.nan
    out = image.tonemap(img)
    assert out.dtype == np.uint8
    assert tuple(out[1, 1]) == (255, 0, 255)
    assert tuple(out[0, 0]) == (188, 188, 188)  # sRGB(0.5) = 0.7354 -> 188
    image.save(tmp_path / "a.png", img)
    assert (tmp_path / "a.png").stat().st_size > 0
    with pytest.raises(ValueError, match="extension"):
        image.save(tmp_path / "a.jpg", img)


def test_layers_and_metadata_against_the_reference_reader(tmp_path):
    """`save_exr` names channels as OpenEXR layers (`stderr.R`, `depth.Y`) and writes the
    metadata as string attributes; the reference reader sees both."""
    OpenEXR = pytest.importorskip("OpenEXR")
    rng = np.random.default_rng(1)
    rgb, se, albedo = (rng.random((3, 4, 3)).astype(np.float32) for _ in range(3))
    depth = rng.random((3, 4)).astype(np.float32)
    meta = {"integrator": "PathTracer(max_depth=8)", "spp": 64, "seed": 0, "render_seconds": 1.5}
    layers = {"": rgb, "stderr": se, "albedo": albedo, "depth": depth}
    path = image.save_exr(tmp_path / "l.exr", layers, meta)
    with OpenEXR.File(str(path)) as f:
        channels, header = f.channels(), f.header()
        np.testing.assert_array_equal(channels["RGB"].pixels, rgb)
        np.testing.assert_array_equal(channels["stderr"].pixels, se)
        np.testing.assert_array_equal(channels["albedo"].pixels, albedo)
        np.testing.assert_array_equal(channels["depth.Y"].pixels, depth)
        assert {k: header[k] for k in meta} == {k: str(v) for k, v in meta.items()}
    read, read_meta = image.read_exr_layers(path)
    assert sorted(read) == ["", "albedo", "depth", "stderr"]
    np.testing.assert_array_equal(read["stderr"], se)
    np.testing.assert_array_equal(read["depth"][..., 0], depth)
    assert read_meta == {k: str(v) for k, v in meta.items()}
    np.testing.assert_array_equal(image.read_exr(path), rgb)
    # save() takes the extra layers and metadata too; a long key sets OpenEXR's flag.
    long_key = "mcrender.render_settings.of_this_image"
    path = image.save(tmp_path / "s.exr", rgb, layers={"stderr": se}, metadata={long_key: "x"})
    with OpenEXR.File(str(path)) as f:
        assert f.header()[long_key] == "x"
        np.testing.assert_array_equal(f.channels()["stderr"].pixels, se)


def test_bad_layers_metadata_and_formats_are_refused(tmp_path):
    rgb = np.zeros((2, 3, 3), np.float32)
    with pytest.raises(ValueError, match=r"layer 'uv' must have shape .* got \(2, 3, 2\)"):
        image.save_exr(tmp_path / "a.exr", {"": rgb, "uv": np.zeros((2, 3, 2))})
    with pytest.raises(ValueError, match="same height and width"):
        image.save_exr(tmp_path / "a.exr", {"": rgb, "depth": np.zeros((3, 3))})
    with pytest.raises(ValueError, match="metadata key 'channels' is not usable"):
        image.save_exr(tmp_path / "a.exr", {"": rgb}, {"channels": "RGB"})
    with pytest.raises(ValueError, match="a PNG has none"):
        image.save(tmp_path / "a.png", rgb, layers={"stderr": rgb})
    with pytest.raises(ValueError, match=r"must be \.exr .* or \.png .*, not '\.jpg'"):
        image.check_output_path(tmp_path / "a.jpg")
    assert image.check_output_path(tmp_path / "a.PNG").name == "a.PNG"


def test_png_metadata_are_text_chunks(tmp_path):
    from PIL import Image

    path = image.save(tmp_path / "m.png", np.full((2, 2, 3), 0.5), metadata={"spp": 16})
    assert Image.open(path).text["spp"] == "16"

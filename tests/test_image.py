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

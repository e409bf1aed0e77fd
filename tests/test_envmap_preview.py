"""ar_relight.envmap.preview: 8-bit sRGB previews (Reinhard on luminance, sRGB encoding)."""

import numpy as np
import pytest

from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.errors import InputError
from ar_relight.core.imageio import read_image8
from ar_relight.envmap import read_envmap, tonemap, write_preview

from conftest import RECORDING


def _srgb8(x):
    """Reference: IEC 61966-2-1 encoding of linear x in [0, 1], to 8 bits."""
    x = np.asarray(x, np.float64)
    enc = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
    return np.round(enc * 255).astype(int)


def test_shape_dtype_on_truth_map():
    env = read_envmap(RECORDING / "truth" / "env_lamp_left.exr")
    img = tonemap(env)
    assert img.shape == (256, 512, 3) and img.dtype == np.uint8
    assert img.max() == 255 and 60 < np.median(img) < 160  # lamp white, median near mid-grey


def test_monotonic_in_radiance():
    ramp = np.logspace(-4, 4, 64)  # 8 decades of grey, along the columns
    env = np.repeat(np.broadcast_to(ramp, (32, 64))[..., None], 3, axis=2).astype(np.float32)
    for exposure in (None, 1.0, 1e-3):
        row = tonemap(env, exposure)[0, :, 1].astype(int)
        assert np.all(np.diff(row) >= 0) and row[-1] > row[0]


def test_median_maps_to_middle_grey_and_sun_stays_finite():
    env = np.ones((32, 64, 3), np.float32)
    sun = np.array([1e6, 0.9e6, 0.8e6])  # 10^6 x the median
    env[4, 10] = sun
    img = tonemap(env).astype(int)
    # Background: exposure 0.18 / 1, Reinhard 0.18 / 1.18, then sRGB; one code value of
    # slack for rounding in a different order.
    assert np.abs(img[0, 0] - _srgb8(0.18 / 1.18)).max() <= 1
    # The sun: one scale 1 / (1 + 0.18 Y) on every channel keeps the ratios (before the red
    # channel, 1.09, is clipped): about sun / Y(sun), finite and not white.
    scaled = 0.18 * sun / (1 + 0.18 * (REC709_LUMINANCE @ sun))
    assert scaled[0] > 1
    assert np.abs(img[4, 10] - _srgb8(np.clip(scaled, 0, 1))).max() <= 1


def test_hue_kept_for_unclipped_colours():
    env = np.full((8, 16, 3), [0.4, 0.2, 0.1], np.float32)
    img = tonemap(env, exposure=1.0).astype(int)
    y = REC709_LUMINANCE @ [0.4, 0.2, 0.1]
    expect = _srgb8(np.array([0.4, 0.2, 0.1]) / (1 + y))
    assert np.abs(img[0, 0] - expect).max() <= 1  # rounding order only


def test_zeros_give_black_without_warnings():
    img = tonemap(np.zeros((16, 32, 3), np.float32))  # pytest turns warnings into errors
    assert img.dtype == np.uint8 and not img.any()


def test_write_preview_png(tmp_path):
    env = read_envmap(RECORDING / "truth" / "env_lamp_right.exr")
    write_preview(tmp_path / "p.png", env, exposure=0.5)
    np.testing.assert_array_equal(read_image8(tmp_path / "p.png"), tonemap(env, 0.5))
    with pytest.raises(InputError, match=r"p\.jpg: previews are written as PNG"):
        write_preview(tmp_path / "p.jpg", env)


@pytest.mark.parametrize("exposure", [0, -1.0, float("nan"), float("inf"), "1"])
def test_bad_exposure_refused(exposure):
    with pytest.raises(InputError, match=r"^exposure: must be a finite number > 0, got "):
        tonemap(np.ones((4, 8, 3), np.float32), exposure)

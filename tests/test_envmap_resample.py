"""ar_relight.envmap.resample: area-weighted downsampling conserves power at any ratio.

Power tolerance, used throughout: the weights are applied in float64 and only the output is
rounded to float32, at most 2^-24 = 6e-8 relative per pixel; a sum of non-negative terms keeps
that bound, so 1e-7 is a bound, not a guess.
"""

import numpy as np
import pytest

from ar_relight.core.equirect import REC709_LUMINANCE, pixel_solid_angles
from ar_relight.core.errors import InputError
from ar_relight.envmap import downsample_area, read_envmap

from conftest import RECORDING

POWER_RTOL = 1e-7
SHARED_MAPS = ("empty_warehouse_01_1k.hdr", "ict_grace_256x128.hdr", "ict_pisa_256x128.hdr",
               "rooitou_park_1k.hdr", "st_fagans_interior_1k.hdr", "studio_small_03_1k.hdr")


def power(env):
    """sum L * Omega per channel, (3,) float64."""
    return (env.astype(np.float64) * pixel_solid_angles(env.shape[0])[..., None]).sum((0, 1))


def _random_map(h, seed):
    # Heavy-tailed, like real light: most pixels dim, a few 1e3 x brighter.
    rng = np.random.default_rng(seed)
    return (rng.random((h, 2 * h, 3)) ** 8 * 1e3).astype(np.float32)


@pytest.mark.parametrize("height", [48, 24, 40, 7, 1])  # ratios 2, 4, 2.4, 13.7, 96
def test_power_conserved_on_random_maps(height):
    env = _random_map(96, seed=height)
    out = downsample_area(env, height)
    assert out.shape == (height, 2 * height, 3) and out.dtype == np.float32
    np.testing.assert_allclose(power(out), power(env), rtol=POWER_RTOL)


@pytest.mark.parametrize("height", [128, 64, 100, 37])
def test_power_conserved_on_truth_maps(height):
    for name in ("env_lamp_left.exr", "env_lamp_right.exr"):
        env = read_envmap(RECORDING / "truth" / name)
        np.testing.assert_allclose(power(downsample_area(env, height)), power(env),
                                   rtol=POWER_RTOL)


def test_constant_map_stays_constant():
    out = downsample_area(np.full((96, 192, 3), 2.5, np.float32), 40)
    # Row and column weights each sum to 1 in float64; float32 output rounding only.
    np.testing.assert_allclose(out, 2.5, rtol=POWER_RTOL)


def test_subpixel_lamp_keeps_power_where_point_sampling_does_not():
    env = np.zeros((64, 128, 3), np.float32)
    # A lamp of radiance 5e4 covering a tenth of one pixel: the pixel's mean is 5e3.
    env[21, 45] = [5e3, 4e3, 3e3]
    lamp = power(env)
    for height in (16, 24):  # ratio 4 and the non-integer 64 / 24
        np.testing.assert_allclose(power(downsample_area(env, height)), lamp, rtol=POWER_RTOL)
    # Point sampling (every 4th pixel) misses the lamp at row 21, column 45 entirely ...
    assert power(env[::4, ::4]).max() == 0.0
    # ... and, for a lamp on a sampled pixel, credits it with the whole coarse pixel's
    # solid angle: about 16 x its power.
    moved = np.roll(env, (-1, -1), axis=(0, 1))  # now at (20, 44), both multiples of 4
    strided = power(moved[::4, ::4]) / power(moved)
    assert np.all(strided > 12), strided
    np.testing.assert_allclose(power(downsample_area(moved, 16)), power(moved), rtol=POWER_RTOL)


def test_same_height_is_identity():
    env = _random_map(32, seed=5)
    out = downsample_area(env, 32)
    np.testing.assert_array_equal(out, env)  # weights exactly 1 and 0: bitwise
    assert out is not env


@pytest.mark.parametrize("height", [0, 97, 2.5, True, "8"])
def test_bad_height_refused(height):
    with pytest.raises(InputError, match=r"^height: must be an integer from 1 to the source "
                                         r"height 96, got "):
        downsample_area(np.ones((96, 192, 3), np.float32), height)


@pytest.mark.parametrize("name", SHARED_MAPS)
def test_real_maps_downsample_to_128_conserving_power(shared_data, name):
    path = shared_data / "envmaps" / name
    if not path.is_file():
        pytest.skip(f"{path} not present")
    env = read_envmap(path)
    out = downsample_area(env, 128)
    assert out.shape == (128, 256, 3)
    np.testing.assert_allclose(power(out), power(env), rtol=POWER_RTOL)
    if name == "rooitou_park_1k.hdr":
        # The extreme case: a sun ~5.7e5 x the median luminance (SOURCES.md), whose power is
        # most of the map's; the total above is kept all the same.
        y = env @ REC709_LUMINANCE
        assert y.max() / np.median(y) > 1e5

"""ar_relight.envmap.monitor: irradiance, Fibonacci normals and the light monitor."""

import math

import numpy as np
import pytest

from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.envmap import (
    LightMonitor,
    downsample_area,
    fibonacci_normals,
    irradiance,
    read_envmap,
)
from ar_relight.envmap.monitor import MONITOR_HEIGHT

from conftest import RECORDING

TRUTH = RECORDING / "truth"


@pytest.fixture(scope="module")
def lamp_left():
    return read_envmap(TRUTH / "env_lamp_left.exr")


@pytest.fixture(scope="module")
def lamp_right():
    return read_envmap(TRUTH / "env_lamp_right.exr")


def test_fibonacci_normals_cover_the_sphere():
    n = fibonacci_normals(256)
    assert n.shape == (256, 3) and n.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-6)  # float32 rounding
    # Equal-area spiral: the centroid is ~0 (1/k-ish) and no direction is far from a normal.
    assert np.linalg.norm(n.mean(axis=0)) < 1e-3
    rng = np.random.default_rng(0)
    d = rng.standard_normal((5000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # Each normal stands for 4 pi / 256 sr, a cap of radius ~7.2 deg; the measured covering
    # radius is 9.3 deg, a hexagonal-ish cell's corner.
    assert np.degrees(np.arccos((d @ n.T).max(axis=1).clip(-1, 1))).max() < 11


@pytest.mark.parametrize("h", [16, 64])
def test_white_furnace(h):
    e = irradiance(np.ones((h, 2 * h, 3), np.float32), fibonacci_normals(256))
    assert e.shape == (256, 3) and e.dtype == np.float32
    # Only pixels straddling a normal's horizon err (a kink inside the pixel): O((pi/h)^2)
    # relative; measured 3.4e-3 at h = 16 and 2.1e-4 at 64, so (pi/h)^2 / 2 bounds both.
    np.testing.assert_allclose(e, np.pi, rtol=(np.pi / h) ** 2 / 2)


def test_default_height_keeps_irradiance_within_0_3_percent(lamp_left, lamp_right):
    n = fibonacci_normals(256)
    for env in (lamp_left, lamp_right):
        full = irradiance(env, n) @ REC709_LUMINANCE
        small = irradiance(downsample_area(env, MONITOR_HEIGHT), n) @ REC709_LUMINANCE
        # The claim in LightMonitor's docstring, in the monitor's own units: measured 0.25 %
        # and 0.12 % (0.08 % and 0.01 % of max E).
        scale = np.maximum(full, 0.1 * full.mean())
        assert np.max(np.abs(small - full) / scale) < 3e-3


def test_lamp_switch_is_a_change(lamp_left, lamp_right):
    c = LightMonitor().change(lamp_left, lamp_right)
    # Measured 3.36: one lamp off, two others on, several x the irradiance at normals facing
    # them; anything above the 2 % threshold would pass, 1 leaves no doubt.
    assert c.changed and c.relative_change > 1.0 and c.threshold == 0.02
    assert c.worst_normal.shape == (3,) and abs(np.linalg.norm(c.worst_normal) - 1) < 1e-6


def test_pixel_noise_is_not_a_change(lamp_left):
    rng = np.random.default_rng(11)
    noisy = (lamp_left * (1 + 0.03 * rng.standard_normal(lamp_left.shape))).astype(np.float32)
    c = LightMonitor().change(lamp_left, noisy)
    # Measured 0.0025: irradiance averages the noise of the ~13 lamp pixels and of the rest;
    # half the threshold leaves room for another seed.
    assert not c.changed and c.relative_change < 0.02 / 2


def test_lamp_moved_8_degrees_is_a_change(lamp_left):
    cols = round(8 / 360 * lamp_left.shape[1])  # 11 columns = 7.7 deg about +Z
    c = LightMonitor().change(lamp_left, np.roll(lamp_left, cols, axis=1))
    # Measured 0.36; the lamp's cosine lobe turns by 7.7 deg, 18 x the threshold.
    assert c.changed and c.relative_change > 0.1


def test_maps_of_different_sizes_compare(lamp_left):
    m = LightMonitor()
    c = m.change(lamp_left, downsample_area(lamp_left, 160))  # 160 -> 128 is not nested
    # The same light through two resampling paths: the lamp lands up to half a 128-row pixel
    # apart; measured 0.0052 (0.020 at height 64: why the default is 128).
    assert not c.changed and c.relative_change < 0.02 / 2


def test_black_previous():
    m = LightMonitor()
    black = np.zeros((8, 16, 3), np.float32)
    assert m.change(black, black).relative_change == 0.0
    c = m.change(black, np.ones((8, 16, 3), np.float32))
    assert c.relative_change == math.inf and c.changed


def test_update_keeps_the_last_relit_map(lamp_left, lamp_right):
    m = LightMonitor()
    first = m.update(lamp_left)
    assert first.changed and first.relative_change == math.inf
    assert np.isnan(first.worst_normal).all()
    same = m.update(lamp_left)
    assert not same.changed and same.relative_change == 0.0  # the same map, bit for bit
    assert m.update(lamp_right).changed
    assert not m.update(lamp_right).changed  # lamp_right is now the reference
    m.reset()
    assert m.update(lamp_right).relative_change == math.inf


def test_drift_is_caught_once_it_adds_up(lamp_left):
    m = LightMonitor()
    m.update(lamp_left)
    verdicts = [m.update(lamp_left * np.float32(1 + 0.006 * k)).changed for k in range(1, 7)]
    # 0.6 % steps: never 2 % from one map to the next, but 2.4 % from the reference at the
    # fourth (a uniform scale changes every normal by the same factor), which then becomes
    # the reference: steps 5 and 6 are 0.6 % and 1.2 % from it.
    assert verdicts == [False, False, False, True, False, False]


@pytest.mark.parametrize("kw", [{"threshold": -1}, {"floor": float("nan")}, {"height": 0}])
def test_bad_parameters_refused(kw):
    from ar_relight.core.errors import InputError

    with pytest.raises(InputError, match=next(iter(kw))):
        LightMonitor(**kw)


def test_update_caches_the_reference_without_changing_verdicts():
    """update() reuses the reference's irradiance; its verdicts equal change()'s."""
    rng = np.random.default_rng(3)
    maps = [rng.uniform(0.5, 1.5, (64, 128, 3)).astype(np.float32) for _ in range(2)]
    maps += [maps[1] * np.float32(s) for s in (1.001, 1.05, 1.06, 0.9)]
    m, plain = LightMonitor(), LightMonitor()
    reference = None
    for env in maps:
        got = m.update(env)
        if reference is None:
            assert got.changed and got.relative_change == float("inf")
            reference = env
            continue
        want = plain.change(reference, env)
        assert got.relative_change == pytest.approx(want.relative_change, rel=1e-12)
        assert got.changed == want.changed
        if want.changed:
            reference = env

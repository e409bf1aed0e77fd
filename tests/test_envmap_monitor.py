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


def test_default_height_keeps_irradiance_within_0_3_percent_of_max(lamp_left, lamp_right):
    """The resampling target of LightMonitor's docstring, 0.3 % of the largest irradiance.
    In the monitor's own units (a normal's own irradiance, floored) the error depends on
    where the lamps fall on the pixel grid, not monotonically with height; what it must not
    do there, read the same light at two sizes as a change, is the test below."""
    n = fibonacci_normals(256)
    for env in (lamp_left, lamp_right):
        full = irradiance(env, n) @ REC709_LUMINANCE
        small = irradiance(downsample_area(env, MONITOR_HEIGHT), n) @ REC709_LUMINANCE
        assert np.max(np.abs(small - full)) / full.max() < 3e-3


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


# -- the precomputed sum (IrradianceTable) against the reference sum (irradiance) -------------

def table_bound(h, floor=0.1):
    """Bound on |table - reference| in the monitor's units, argued in IrradianceTable's
    docstring: 12 C u / floor for the block moments' signed sums, plus P u for each side's
    sums of non-negative terms (C blocks, P pixels, u = 2^-53)."""
    from ar_relight.envmap.monitor import _BLOCK

    u = 2.0 ** -53
    pixels = 2 * h * h
    blocks = -(-h // _BLOCK) * -(-2 * h // _BLOCK)
    return 12 * blocks * u / floor + 2 * pixels * u


def reference_luminance(env, h, normals=None):
    """Y(E) the monitor measured before the table: the sum over every pixel, float64."""
    normals = fibonacci_normals(256) if normals is None else normals
    return irradiance(downsample_area(env, h), normals, np.float64) @ REC709_LUMINANCE


def reference_change(previous, current, h=MONITOR_HEIGHT, floor=0.1):
    """The monitor's measure of change, on the reference sums."""
    h = min(h, previous.shape[0], current.shape[0])
    y_prev, y_cur = reference_luminance(previous, h), reference_luminance(current, h)
    scale = np.maximum(y_prev, floor * y_prev.mean())
    diff = np.abs(y_cur - y_prev)
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.max(np.where(scale > 0, diff / scale, np.where(diff > 0, np.inf, 0))))


def in_monitor_units(got, want, floor=0.1):
    return np.max(np.abs(got - want) / np.maximum(want, floor * want.mean()))


def with_sun(env):
    """``env`` with one pixel 1e6 x its mean radiance (a sun of 0.02 % of the sphere)."""
    sun = env.copy()
    sun[40, 100] = 1e6 * env.mean(axis=(0, 1))
    return sun


@pytest.fixture(scope="module")
def test_maps(lamp_left, lamp_right):
    left = downsample_area(lamp_left, MONITOR_HEIGHT)
    rng = np.random.default_rng(5)
    return {"lamp_left": left, "lamp_right": downsample_area(lamp_right, MONITOR_HEIGHT),
            "sun": with_sun(left), "noise": rng.uniform(0, 1, left.shape).astype(np.float32),
            "near_float32_max": np.full(left.shape, 3e38, np.float32)}


@pytest.mark.parametrize("name", ["lamp_left", "lamp_right", "sun", "noise",
                                  "near_float32_max"])
def test_table_is_the_reference_sum(test_maps, name):
    from ar_relight.envmap.monitor import IrradianceTable

    env = test_maps[name]
    got = IrradianceTable(MONITOR_HEIGHT, fibonacci_normals(256)).luminance(env)
    want = reference_luminance(env, MONITOR_HEIGHT)
    assert got.dtype == np.float64 and np.all(np.isfinite(got))
    # Measured ~1e-15 on the maps (the bound is 3e-11).
    assert in_monitor_units(got, want) <= table_bound(MONITOR_HEIGHT)


def test_table_of_a_black_map_is_exactly_zero():
    from ar_relight.envmap.monitor import IrradianceTable

    y = IrradianceTable(32, fibonacci_normals(256)).luminance(np.zeros((32, 64, 3), np.float32))
    assert np.all(y == 0)


@pytest.mark.parametrize("h", [1, 3, 8, 17, 50])
@pytest.mark.parametrize("k", [1, 7, 256])
def test_table_at_heights_that_cut_blocks_and_any_normals(h, k):
    """Heights not a multiple of the block (the last blocks cut) and normals not the default."""
    from ar_relight.envmap.monitor import IrradianceTable

    rng = np.random.default_rng(h * 1000 + k)
    n = rng.standard_normal((k, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    env = rng.uniform(0, 1, (h, 2 * h, 3)).astype(np.float32)
    got = IrradianceTable(h, n).luminance(env)
    want = reference_luminance(env, h, n)
    # Random normals need not spread evenly, but on U(0, 1) radiance every normal's
    # irradiance is near pi / 2, a quarter of sum_p y_p as for evenly spread ones: the same
    # bound holds.
    assert got.shape == (k,) and in_monitor_units(got, want) <= table_bound(h)


def test_shared_maps_are_the_reference_sum(shared_data):
    from ar_relight.envmap.monitor import IrradianceTable

    files = sorted((shared_data / "envmaps").iterdir())
    assert files
    tables = {}
    for f in files:
        env = read_envmap(f)
        h = min(MONITOR_HEIGHT, env.shape[0])
        table = tables.setdefault(h, IrradianceTable(h, fibonacci_normals(256)))
        got = table.luminance(downsample_area(env, h))
        # Measured ~1e-15, the outdoor sun of rooitou_park included.
        assert in_monitor_units(got, reference_luminance(env, h)) <= table_bound(h), f.name


def verdict_pairs(test_maps, lamp_left):
    left, sun = test_maps["lamp_left"], test_maps["sun"]
    cols = round(8 / 360 * left.shape[1])
    black = np.zeros_like(left)
    rng = np.random.default_rng(11)
    return {
        "switch": (lamp_left, test_maps["lamp_right"]),
        "noise": (left, (left * (1 + 0.03 * rng.standard_normal(left.shape)))
                  .astype(np.float32)),
        "moved": (left, np.roll(left, cols, axis=1)),
        # Uniform scales 0.1 % either side of the threshold.
        "below_threshold": (left, left * np.float32(1.019)),
        "above_threshold": (left, left * np.float32(1.021)),
        "sun_dims_1_percent": (sun, with_sun(left * np.float32(0.99))),
        "sun_appears": (left, sun),
        "black_black": (black, black),
        "black_to_light": (black, left),
        "light_to_black": (left, black),
        "sizes_differ": (lamp_left, downsample_area(lamp_left, 160)),
    }


@pytest.mark.parametrize("case", ["switch", "noise", "moved", "below_threshold",
                                  "above_threshold", "sun_dims_1_percent", "sun_appears",
                                  "black_black", "black_to_light", "light_to_black",
                                  "sizes_differ"])
def test_verdicts_are_the_reference_verdicts(test_maps, lamp_left, case):
    """The relative change the monitor reports is the reference sums' one, to the tables'
    rounding: with errors e_prev, e_cur in the previous map's scale, the change moves by at
    most (2 + change) x the bound (the scale itself moves by e_prev): near the threshold
    6e-11, 3e8 x below 0.02, so no verdict changes unless the reference lies that close to
    it."""
    previous, current = verdict_pairs(test_maps, lamp_left)[case]
    want = reference_change(previous, current)
    for got in (LightMonitor().change(previous, current),
                _updated(LightMonitor(), previous, current)):
        if math.isinf(want) or want == 0:
            assert got.relative_change == want
        else:
            bound = (2 + want) * table_bound(MONITOR_HEIGHT)
            assert abs(got.relative_change - want) <= bound, (got, want)
        assert got.changed == (want > 0.02)


def _updated(monitor, previous, current):
    monitor.update(previous)
    return monitor.update(current)


def test_a_map_of_the_monitors_height_is_kept_as_a_copy(test_maps):
    """At the comparison height the map is copied, not resampled: the same values (the
    resampling weights are then exactly 1 and 0), and the caller may reuse its array."""
    left = test_maps["lamp_left"]
    np.testing.assert_array_equal(downsample_area(left, MONITOR_HEIGHT), left)
    env = left.copy()
    m = LightMonitor()
    m.update(env)
    env *= 2  # the caller's buffer, written again for the next map
    assert m.update(left).relative_change == 0.0

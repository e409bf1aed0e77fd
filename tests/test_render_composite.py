"""Radiometry and compositing: levels ↔ radiance through the AR camera's recovered response."""

import numpy as np
import pytest

from ar_relight.capture.response import ar_camera_response
from ar_relight.core.errors import InputError
from ar_relight.render.composite import Compositor
from ar_relight.render.radiometry import CameraRadiometry


def _truth_table(recording):
    rows = [ln for ln in (recording.truth / "response_ar.csv").read_text().splitlines()
            if ln[:1].isdigit()]
    return np.array([[float(v) for v in ln.split(",")[1:]] for ln in rows])


@pytest.fixture(scope="module")
def ar_table(recording):
    return ar_camera_response(recording)[0].table


def test_ar_response_recovered_near_truth(recording, ar_table):
    # Scaled at the clip point like the probe's, so both cameras' radiance share units. A
    # 5 % scale error is about 1 level at mid-grey, within the video coding's own shift of
    # channel means (up to 1.9 levels, RECORDING_FORMAT.md): tighter would test nothing the
    # composite can show.
    truth = _truth_table(recording)
    z = np.arange(16, 241)
    rel = np.abs(ar_table[z] / truth[z] - 1)
    assert np.all(np.median(rel, axis=0) < 0.05), np.median(rel, axis=0)
    assert ar_table[255].tolist() == [1.0, 1.0, 1.0]


def test_levels_radiance_round_trip(ar_table):
    r = CameraRadiometry(ar_table)
    z = np.random.default_rng(0).integers(0, 256, (64, 64, 3)).astype(np.uint8)
    for t in (1e-4, 0.1, 3.0):
        assert np.array_equal(r.to_levels(r.to_radiance(z, t), t), z)


def test_radiometry_rejects_bad_input(ar_table):
    r = CameraRadiometry(ar_table)
    with pytest.raises(InputError, match=r"exposure_s.*-1"):
        r.to_radiance(np.zeros((2, 2, 3), np.uint8), -1)
    with pytest.raises(InputError, match="uint8"):
        r.to_radiance(np.zeros((2, 2, 3), np.float32), 0.1)
    bad = ar_table.copy()
    bad[100] = bad[99]
    with pytest.raises(InputError, match="increase"):
        CameraRadiometry(bad)


def test_composite_rules(ar_table):
    rng = np.random.default_rng(1)
    h, w, t = 40, 50, 0.08
    frame = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
    rad = np.zeros((h, w, 3), np.float32)
    alpha = np.zeros((h, w), np.float32)
    shadow = np.ones((h, w), np.float32)
    rad[5:10, 5:10] = [1.0, 2.0, 3.0]
    alpha[5:10, 5:10] = 1.0
    shadow[20:30, 20:30] = 0.5
    c = Compositor(ar_table)
    out, changed = c.composite(frame, t, rad, alpha, shadow)
    r = c.radiometry
    assert changed == 25 + 100
    # Untouched pixels are the frame's own bytes.
    mask = np.ones((h, w), bool)
    mask[5:10, 5:10] = mask[20:30, 20:30] = False
    assert np.array_equal(out[mask], frame[mask])
    # Full coverage: the object's radiance through the camera's response.
    assert np.array_equal(out[5:10, 5:10], r.to_levels(rad[5:10, 5:10], t))
    # A shadow ratio halves linear radiance, not levels.
    expect = r.to_levels(0.5 * r.to_radiance(frame[20:30, 20:30], t), t)
    assert np.abs(out[20:30, 20:30].astype(int) - expect).max() <= 1
    # Outside the given box nothing changes.
    out2, n2 = c.composite(frame, t, rad, alpha, shadow, bbox=(0, 0, 15, 15))
    assert n2 == 25 and np.array_equal(out2[20:30, 20:30], frame[20:30, 20:30])


def test_composite_gain_scales_the_object_only(ar_table):
    """The camera scale multiplies the object's radiance per channel and nothing else: the
    object composited with gain g is the object of radiance g * L composited without, and
    the shadow on the frame is the same either way."""
    rng = np.random.default_rng(2)
    h, w, t = 30, 40, 0.05
    frame = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
    rad = rng.uniform(0, 4, (h, w, 3)).astype(np.float32)
    alpha = rng.uniform(0, 1, (h, w)).astype(np.float32)
    alpha[:, :10] = rad[:, :10] = 0.0  # premultiplied: no coverage, no radiance
    shadow = rng.uniform(0.3, 1, (h, w)).astype(np.float32)
    g = np.array([2.5, 1.0, 0.4], np.float32)
    c = Compositor(ar_table)
    a, na = c.composite(frame, t, rad, alpha, shadow, gain=g)
    b, nb = c.composite(frame, t, rad * g, alpha, shadow)
    assert na == nb and np.array_equal(a, b)
    ones, _ = c.composite(frame, t, rad, alpha, shadow, gain=np.ones(3))
    assert np.array_equal(ones, c.composite(frame, t, rad, alpha, shadow)[0])
    assert np.array_equal(a[:, :10], ones[:, :10])  # no object there: the shadow alone
    with pytest.raises(Exception, match="gain"):
        c.composite(frame, t, rad, alpha, shadow, gain=[1.0, np.nan, 1.0])


def _tables(ar_table):
    """Response tables of several shapes: the recovered one, linear, a 2.2 gamma, and a
    random increasing one; each scaled so level 255 is 1."""
    z = np.arange(256, dtype=np.float64)[:, None]
    rng = np.random.default_rng(7)
    steps = np.cumsum(rng.uniform(0.2, 3.0, (256, 3)), axis=0)
    return {"recovered": ar_table, "linear": np.repeat(z / 255 + 1e-4, 3, 1),
            "gamma 2.2": np.repeat((z / 255) ** 2.2 + 1e-6, 3, 1),
            "random": steps / steps[-1]}


def test_unchanged_darkening_is_exact_and_tight(ar_table):
    """Every level darkened by the camera's unchanged darkening encodes back to itself,
    computed as the compositor computes it (float32, through one exposure); a darkening a
    hair larger moves some level (so the bound is the camera's, not a loose guess)."""
    z = np.repeat(np.arange(256, dtype=np.uint8)[:, None], 3, 1)[None]
    for name, table in _tables(ar_table).items():
        r = CameraRadiometry(np.asarray(table, np.float32))
        d = r.unchanged_darkening
        assert 0.0 < d < 0.5, name
        for t in (1e-3, 1 / 30, 2.0):
            bg = r.to_radiance(z, t)
            kept = r.to_levels(np.float32(1.0 - d) * bg, t)
            assert np.array_equal(kept, z), (name, t)
            moved = r.to_levels(np.float32(1.0 - (d * 1.001 + 1e-6)) * bg, t)
            assert not np.array_equal(moved, z), (name, t)


def test_composite_kernel_equals_its_numpy_reference(ar_table):
    """The compiled compositor against the convention in NumPy, byte for byte: covered
    pixels, shadowed ones (some within the unchanged darkening, which it leaves alone), and
    both, for each table shape."""
    rng = np.random.default_rng(3)
    h, w, t = 48, 64, 1 / 30
    for name, table in _tables(ar_table).items():
        c = Compositor(np.asarray(table, np.float32))
        r, d = c.radiometry, c.radiometry.unchanged_darkening
        frame = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)
        alpha = np.where(rng.random((h, w)) < 0.5, 0.0, rng.uniform(0, 1, (h, w)))
        alpha = alpha.astype(np.float32)
        rad = (rng.uniform(0, 40, (h, w, 3)) * alpha[..., None]).astype(np.float32)
        ratio = rng.choice([1.0, 1.0 - d, 1.0 - d / 3, 0.97, 0.5, 0.02], (h, w))
        ratio = ratio.astype(np.float32)
        g = np.array([1.3, 1.0, 0.8], np.float32)
        out, n = c.composite(frame, t, rad, alpha, ratio, gain=g)
        bg = r.table[frame, np.arange(3)] / np.float32(t)
        v = (g * rad + (np.float32(1) - alpha)[..., None] * ratio[..., None] * bg)
        expect = r.to_levels(v, t)
        assert np.array_equal(out, expect), name
        assert n == int(np.sum((alpha > 0) | (ratio < np.float32(1.0 - d)))), name

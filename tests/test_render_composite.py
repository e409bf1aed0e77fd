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

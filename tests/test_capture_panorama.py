"""Panorama assembly: accuracy against the truth maps, energy, holes, the light monitor."""

import logging

import numpy as np
import pytest

from ar_relight.bench.capture import accuracy_against_truth
from ar_relight.capture import ProbeCapture, build_operator, make_bracket
from ar_relight.core.calibration import read_calibration
from ar_relight.core.errors import InputError
from ar_relight.core.imageio import read_exr
from ar_relight.envmap import LightMonitor, downsample_area


@pytest.fixture(scope="module")
def probe_calibration(recording):
    return read_calibration(recording.probe_calibration)


@pytest.fixture(scope="module")
def captured(probe_brackets, probe_response, probe_calibration):
    cap = ProbeCapture(probe_calibration, probe_response, height=128)
    return cap, {sid: cap.capture(b) for sid, b in probe_brackets.items()}


def test_captured_maps_match_the_truth(captured, recording, truth):
    _, results = captured
    for seq in truth["probe_sequences"]:
        res = results[seq["id"]]
        true_env = downsample_area(read_exr(recording.truth / f"env_{seq['state']}.exr"), 128)
        acc = accuracy_against_truth(res.env, true_env)
        # The limits; measured 0.43-0.48 %, -1.0 %, -3.8 / -0.7 % (BENCHMARKS.md).
        assert acc["median_rel_error"] <= 0.03, acc
        assert abs(acc["power_ratio"] - 1) <= 0.02, acc
        assert abs(acc["source_power_ratio"] - 1) <= 0.05, acc
        assert np.all(np.isfinite(res.env)) and res.env.min() >= 0
        assert res.stats["rejected_frames"] == []
        assert not res.filled.any()


def test_a_small_lamp_keeps_its_power_through_the_panorama(probe_calibration):
    """Noise-free views of a map with a lamp of a few hundredths of a map pixel."""
    from ar_relight.world.config import PROBE_CAMERA
    from ar_relight.world.probe import rig_angles, view_radiance

    hi = np.full((512, 1024, 3), 0.5, np.float32)
    hi[100, 300] = 2e5  # one 0.35 deg pixel: 1/16 of a 128-high map pixel
    rig = rig_angles(4, (-52.0, 0.0, 52.0))
    op = build_operator(probe_calibration.camera_matrix, probe_calibration.dist_coeffs,
                        (480, 640), rig, 128)
    views = [view_radiance(hi, PROBE_CAMERA, y, p, supersample=2) for y, p in rig]
    r = op.reduce
    reduced = [v.reshape(240, r, 320, r, 3).mean(axis=(1, 3)) for v in views]
    from ar_relight.capture import assemble

    env = assemble(op, reduced)
    acc = accuracy_against_truth(env, downsample_area(hi, 128))
    # The views sample the map bilinearly at 0.125 deg, the operator reads them bilinearly at
    # 0.35 deg: both spread the lamp, neither loses it; 5 % is the source limit,
    # and the lamp is ~40 % of the total, so the total stays within the 2 %.
    assert abs(acc["source_power_ratio"] - 1) <= 0.05, acc
    assert abs(acc["power_ratio"] - 1) <= 0.02, acc


def test_holes_are_filled_and_reported_or_refused(probe_calibration, caplog):
    K, d = probe_calibration.camera_matrix, probe_calibration.dist_coeffs
    rig = [(yaw, 0.0) for yaw in (0, 90, 180, 270)]  # no pitch rows: zenith and nadir unseen
    with pytest.raises(InputError, match=r"seq_x: the rig's 4 views leave \d+\.\d% of the "
                                         r"sphere unseen"):
        build_operator(K, d, (480, 640), rig, 32, where="seq_x")
    with caplog.at_level(logging.WARNING):
        op = build_operator(K, d, (480, 640), rig, 32, max_hole_fraction=1.0)
    assert "filled from neighbours" in caplog.text
    assert op.filled.any() and op.hole_fraction > 0.02
    sums = np.asarray(op.matrix.sum(axis=1)).ravel()
    np.testing.assert_allclose(sums, 1.0, rtol=1e-5)  # every pixel, filled or seen, a mean


def test_clipped_lamps_are_flagged_as_lower_bounds(probe_calibration, probe_response):
    f = np.full((480, 640, 3), 255, np.uint8)
    b = make_bracket([f, f], [0.001, 0.01])
    cap = ProbeCapture(probe_calibration, probe_response, height=16, max_hole_fraction=1.0)
    res = cap.capture([b])
    assert res.lower_bound.any() and np.all(np.isfinite(res.env))
    assert res.stats["lower_bound_sphere_fraction"] > 0


def test_monitor_ignores_new_noise_and_sees_the_lamps_switch(captured, probe_calibration,
                                                             recording, truth):
    """Re-capture the first lighting state with fresh sensor noise (as the recording was
    made: 2 x 2 sub-pixel rays, JPEG q95 4:4:4): no relight; the second state: relight."""
    import cv2

    from ar_relight.world.config import PROBE_CAMERA
    from ar_relight.world.probe import view_radiance

    def jpeg(img):
        _, buf = cv2.imencode(".jpg", img[..., ::-1], [
            cv2.IMWRITE_JPEG_QUALITY, 95, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
            cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
        return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1]

    cap, results = captured
    env_true = read_exr(recording.truth / "env_lamp_left.exr")
    rng = np.random.default_rng(12345)
    brackets = []
    for v in recording.probe_sequences[0].views:
        rad = view_radiance(env_true, PROBE_CAMERA, v.yaw_deg, v.pitch_deg, supersample=2)
        times = [f.exposure_s for f in v.frames]
        brackets.append(make_bracket([jpeg(PROBE_CAMERA.sensor.expose(rad, t, rng))
                                      for t in times],
                                     times, yaw_deg=v.yaw_deg, pitch_deg=v.pitch_deg))
    again = cap.capture(brackets).env
    monitor = LightMonitor()
    same = monitor.change(results["seq_000"].env, again)
    switched = monitor.change(results["seq_000"].env, results["seq_001"].env)
    assert not same.changed, same
    assert switched.changed, switched
    assert switched.relative_change > 10 * same.relative_change

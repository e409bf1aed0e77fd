"""Panorama assembly: accuracy against the truth maps, energy, holes, the light monitor."""

import logging
import re

import numpy as np
import pytest

from ar_relight.bench.capture import accuracy_against_truth
from ar_relight.capture import ProbeCapture, build_operator, make_bracket
from ar_relight.core.calibration import read_calibration
from ar_relight.core.errors import InputError
from ar_relight.envmap import LightMonitor, downsample_area
from ar_relight.evaluate import capture_truth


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
        # What the probe saw from where it stood (the table below it), in its own units.
        true_env = downsample_area(capture_truth(recording, truth, seq["state"]), 128)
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
    # What the probe saw, in its own units: the same sensor then gives the recorded signal.
    env_true = capture_truth(recording, truth, "lamp_left")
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


# -- what a capture refuses before its work, and what it reports ----------------------------

def test_memory_estimate_bounds_the_operator_build(probe_calibration, recording):
    """The estimate is made from the geometry alone; it must not fall below what building
    the operator takes (tracemalloc sees NumPy's and SciPy's arrays), nor be so far above
    that it refuses sizes that fit."""
    import tracemalloc

    from ar_relight.capture.panorama import operator_bytes

    K, d = probe_calibration.camera_matrix, probe_calibration.dist_coeffs
    rig = [(v.yaw_deg, v.pitch_deg) for v in recording.probe_sequences[0].views]
    tracemalloc.start()
    build_operator(K, d, (480, 640), rig, 64)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    estimate, _ = operator_bytes(K, d, (480, 640), rig, 64)
    assert peak <= estimate <= 1.5 * peak, (peak, estimate)  # measured 122 vs 138 MB


@pytest.mark.parametrize("size", [(8192, 4096), (100000, 50000)])
def test_a_map_that_cannot_fit_is_refused_before_any_frame_is_read(recording,
                                                                   probe_calibration, size):
    import time

    from ar_relight.capture.probe import check_capture
    from ar_relight.core.errors import ParameterError

    t0 = time.perf_counter()
    with pytest.raises(ParameterError, match=rf"^height: a {size[0]}x{size[1]} map from 12 "
                                             r"views of 640x480 frames needs about [\d,.]+ "
                                             r"GiB .*more than 80% of the [\d,.]+ GiB "
                                             r"available"):
        check_capture(probe_calibration, recording.probe_sequences[0], size[1])
    # Geometry only, on a coarse grid, and one frame decoded for its size.
    assert time.perf_counter() - t0 < 0.5
    assert check_capture(probe_calibration, recording.probe_sequences[0], 64) > 0


@pytest.mark.parametrize("value", [-1.0, 1.5, float("nan"), True, "0.1"])
def test_max_hole_fraction_outside_0_1_is_named(probe_calibration, probe_response, value):
    from ar_relight.core.errors import ParameterError

    with pytest.raises(ParameterError, match=rf"^max_hole_fraction: must be a finite number "
                                             rf">= 0.0 and <= 1.0, got {re.escape(repr(value))}"):
        ProbeCapture(probe_calibration, probe_response, 32, max_hole_fraction=value)
    with pytest.raises(ParameterError, match=r"^max_hole_fraction: "):
        build_operator(probe_calibration.camera_matrix, probe_calibration.dist_coeffs,
                       (480, 640), [(0.0, 0.0)], 16, max_hole_fraction=value)
    with pytest.raises(ParameterError, match=r"^height: must be an integer >= 8, got 4"):
        ProbeCapture(probe_calibration, probe_response, 4)


def test_frames_of_another_size_than_the_calibration_are_refused(probe_calibration,
                                                                 probe_response, recording):
    import dataclasses

    from ar_relight.capture.probe import check_capture

    small = dataclasses.replace(probe_calibration, width=320, height=240)
    f = np.full((480, 640, 3), 100, np.uint8)
    cap = ProbeCapture(small, probe_response, 16, max_hole_fraction=1.0)
    words = r"tabletop_default_probe\.yml: made for 320x240 images, but the frames of .* are " \
            r"640x480"
    with pytest.raises(InputError, match=words):
        cap.capture([make_bracket([f, f], [0.001, 0.01])])
    with pytest.raises(InputError, match=words):
        check_capture(small, recording.probe_sequences[0], 16)


def test_empty_views_are_reported_and_all_black_is_refused(probe_brackets, probe_response,
                                                           probe_calibration, caplog):
    import dataclasses

    views = list(probe_brackets["seq_000"])
    cap = ProbeCapture(probe_calibration, probe_response, 32)
    black = [dataclasses.replace(b, frames=np.zeros_like(b.frames)) for b in views]
    with caplog.at_level(logging.WARNING, logger="ar_relight.capture.probe"):
        res = cap.capture(views[:5] + [black[5]] + views[6:], "seq_b")
    assert res.stats["empty_views"] == [{"view": 5, "file": views[5].files[0],
                                         "kind": "black"}]
    assert "view 5" in caplog.text and "black in every exposure" in caplog.text
    assert cap.capture(views).stats["empty_views"] == []
    with pytest.raises(InputError, match=r"^seq_b: all 12 views are black \(levels <= 2\) in "
                                         r"every exposure"):
        cap.capture(black, "seq_b")
    # Every view clipped is a lower bound everywhere: made, flagged, not refused.
    white = [dataclasses.replace(b, frames=np.full_like(b.frames, 255)) for b in views]
    res = cap.capture(white)
    assert {e["kind"] for e in res.stats["empty_views"]} == {"clipped"}
    assert res.lower_bound.all() and res.stats["lower_bound_power_fraction"] == 1.0


def test_power_in_pixels_clipped_in_every_exposure_is_said(probe_brackets, probe_response,
                                                           probe_calibration, caplog):
    """A lamp clipped in every exposure: its pixels' share of the map's power (a lower
    bound) is in the stats and the log, equal to the share computed from the map."""
    import dataclasses

    from ar_relight.core.equirect import REC709_LUMINANCE, pixel_solid_angles

    views = list(probe_brackets["seq_000"])
    frames = views[4].frames.copy()
    frames[:, 200:216, 300:316] = 255  # a bare bulb: 255 from 1/8000 s to 1/2 s
    views[4] = dataclasses.replace(views[4], frames=frames)
    cap = ProbeCapture(probe_calibration, probe_response, 64)
    with caplog.at_level(logging.WARNING, logger="ar_relight.capture.probe"):
        res = cap.capture(views)
    power = (res.env @ REC709_LUMINANCE) * pixel_solid_angles(64)
    share = power[res.lower_bound].sum() / power.sum()
    assert res.lower_bound.any() and 0.05 < share < 1
    assert res.stats["lower_bound_power_fraction"] == pytest.approx(share, rel=1e-6)
    assert f"holds {100 * share:.1f}% of the map's power as a lower bound" in caplog.text


# -- the operator split by view (the map assembled ahead) -------------------------------------

@pytest.fixture(scope="module")
def holed_operator(probe_calibration):
    """Four views without pitch rows at 32 rows: the poles are filled from neighbours, so
    filled rows hold entries of several views."""
    return build_operator(probe_calibration.camera_matrix, probe_calibration.dist_coeffs,
                          (480, 640), [(yaw, 0.0) for yaw in (0, 90, 180, 270)], 32,
                          max_hole_fraction=1.0)


def test_view_shares_split_the_operator_exactly(holed_operator):
    import scipy.sparse as sp

    op = holed_operator
    assert op.filled.any()
    shares = op.view_shares
    assert len(shares) == op.n_views and op.view_shares is shares  # made once
    blocks = []
    for share in shares:
        assert np.all(np.diff(share.rows) > 0) and share.matrix.dtype == np.float32
        full = sp.csr_matrix((share.matrix.data, share.matrix.indices, share.matrix.indptr),
                             shape=share.matrix.shape)
        scatter = sp.csr_matrix((np.ones(share.rows.size, np.float32),
                                 (share.rows, np.arange(share.rows.size))),
                                shape=(op.matrix.shape[0], share.rows.size))
        blocks.append(scatter @ full)
    joined = sp.hstack(blocks).tocsr()
    # Every entry of the operator in exactly one share, bit for bit (x 1.0 is exact).
    assert joined.nnz == op.matrix.nnz
    assert (joined != op.matrix).nnz == 0
    from ar_relight.capture.panorama import view_shares_bytes

    held = sum(s.matrix.data.nbytes + s.matrix.indices.nbytes + s.matrix.indptr.nbytes
               + s.rows.nbytes for s in shares)
    assert held <= view_shares_bytes(op)


@pytest.mark.parametrize("channels", [3, 1])
def test_view_shares_sum_to_the_assembled_map(holed_operator, channels):
    from ar_relight.capture import assemble
    from ar_relight.capture.panorama import add_view

    op = holed_operator
    h, w = op.view_shape
    rng = np.random.default_rng(channels)
    # Radiance over 6 decades, as a lamp and a dark wall in one view.
    views = [np.exp(rng.uniform(-7, 7, (h, w, channels))).astype(np.float32)
             for _ in range(op.n_views)]
    today = assemble(op, views)
    out = np.zeros((op.height * 2 * op.height, channels), np.float32)
    for k in (2, 0, 3, 1):
        add_view(op, out, k, views[k])
    # The same non-negative float32 products, grouped per view: a float32 sum of m such
    # terms is within gamma_m = m u / (1 - m u) of the exact one (u = 2^-24, m at most the
    # row's entries plus the views), so the two differ by <= 2 gamma / (1 - gamma).
    k = np.diff(op.matrix.indptr) + op.n_views
    g = k * 2.0 ** -24 / (1 - k * 2.0 ** -24)
    bound = (2 * g / (1 - g))[:, None]
    flat = today.reshape(-1, channels)
    assert np.all(np.abs(out - flat) <= bound * flat)
    with pytest.raises(InputError, match=r"^views\[1\]: expected \d+x\d+ reduced radiance"):
        add_view(op, out, 1, views[1][:-1])

"""The probe → AR camera scale (pipeline.camera_scale) on synthetic cameras: a probe map whose
lower hemisphere is a table of known radiance, AR frames of that table made through a known
response at a known scale; what it recovers, follows, refuses and keeps."""

import logging

import numpy as np
import pytest

from ar_relight.capture.response import srgb_response
from ar_relight.core.board import DEFAULT_BOARD
from ar_relight.core.calibration import CameraCalibration
from ar_relight.core.equirect import pixel_directions
from ar_relight.core.errors import ParameterError
from ar_relight.pipeline.camera_scale import (
    MAX_JUMP,
    RING_M,
    WINDOW,
    CameraScale,
    ScaleMode,
    parse_mode,
    probe_radiance,
    shared_points,
    up_irradiance,
)
from ar_relight.render.radiometry import CameraRadiometry
from ar_relight.world.geometry import look_at

PROBE_M = (0.42, 0.06, 0.10)
TABLE = np.array([0.9, 1.1, 1.3])  # the table's radiance in the probe's units
SKY = np.array([3.0, 3.2, 3.5])
W, H, T_EXP = 320, 240, 0.05


def _map(table=TABLE, h=64):
    env = np.empty((h, 2 * h, 3), np.float32)
    up = pixel_directions(h)[..., 2] >= 0
    env[up], env[~up] = SKY, table
    return env


def _camera():
    K = np.array([[300.0, 0, (W - 1) / 2], [0, 300.0, (H - 1) / 2], [0, 0, 1]])
    return CameraCalibration(K, np.zeros(5), W, H)


def _pose():
    bw, bh = DEFAULT_BOARD.size_m
    return look_at((bw / 2 - 0.25, -bh / 2 - 0.25, 0.45), (bw / 2, -bh / 2, 0.0))


def _frame(radiometry, radiance, noise=0.0, rng=None):
    rad = np.broadcast_to(np.asarray(radiance, np.float32), (H, W, 3)).copy()
    if noise:
        rad *= 1 + noise * rng.standard_normal(rad.shape).astype(np.float32)
    return radiometry.to_levels(rad, T_EXP)


def _shown(radiometry, radiance, table=TABLE):
    """The scale a noise-free frame of ``radiance`` shows once quantised to levels."""
    return radiometry.to_radiance(_frame(radiometry, radiance)[:1, :1], T_EXP)[0, 0] / table


@pytest.fixture
def setup():
    radiometry = CameraRadiometry(srgb_response().table)
    cs = CameraScale("table", DEFAULT_BOARD, _camera(), radiometry, PROBE_M)
    cs.set_map(_map(), "seq_0")
    return cs, radiometry


def test_shared_points_ring_the_board_on_the_table():
    p = shared_points(DEFAULT_BOARD)
    bw, bh = DEFAULT_BOARD.size_m
    dx = np.maximum.reduce([-p[:, 0], np.zeros(len(p)), p[:, 0] - bw])
    dy = np.maximum.reduce([-bh - p[:, 1], np.zeros(len(p)), p[:, 1]])
    d = np.hypot(dx, dy)
    assert np.all(p[:, 2] == 0) and len(p) > 500
    assert d.min() >= RING_M[0] - 1e-9 and d.max() <= RING_M[1] + 1e-9


def test_probe_reads_the_table_in_its_lower_hemisphere():
    p = shared_points(DEFAULT_BOARD)
    got = probe_radiance(_map(), PROBE_M, p)
    seen = np.all(np.isfinite(got), axis=1)
    assert seen.sum() > 300
    np.testing.assert_allclose(got[seen], np.broadcast_to(TABLE, got[seen].shape), rtol=1e-5)
    # Points near the probe's horizon are not read: a texel there spans too much table.
    far = np.linalg.norm(p[:, :2] - PROBE_M[:2], axis=1) > PROBE_M[2] / np.tan(np.radians(9))
    assert not seen[far].any()


def test_recovers_a_known_per_channel_scale(setup):
    cs, rm = setup
    true = np.array([2.5, 1.1, 0.6])
    rng = np.random.default_rng(0)
    for _ in range(WINDOW):
        est = cs.update(_frame(rm, true * TABLE, 0.01, rng), T_EXP, _pose())
    assert est.status == "estimated" and est.points >= 20
    # 8-bit levels of 1 % noise, over hundreds of points: the median is within a few
    # tenths of a per cent; the stated uncertainty covers the error at 5 sigma.
    err = np.abs(est.scale / true - 1)
    assert np.all(err < 0.01), err
    assert np.all(np.isfinite(est.sigma)) and np.all(err <= 5 * est.sigma + 2e-3)


def test_follows_an_unannounced_exposure_step_and_not_one_odd_frame(setup, caplog):
    cs, rm = setup
    s0 = np.array([1.2, 1.0, 0.8])
    for _ in range(WINDOW):
        cs.update(_frame(rm, s0 * TABLE), T_EXP, _pose())
    before, after = _shown(rm, s0 * TABLE), _shown(rm, 2 * s0 * TABLE)
    # One frame twice as bright is outvoted by the window's median.
    np.testing.assert_allclose(cs.update(_frame(rm, 2 * s0 * TABLE), T_EXP, _pose()).scale,
                               before, rtol=1e-5)
    for _ in range(WINDOW // 2):
        est = cs.update(_frame(rm, 2 * s0 * TABLE), T_EXP, _pose())
    np.testing.assert_allclose(est.scale, after, rtol=1e-5)  # 3 of 5 frames: followed
    # A jump past MAX_JUMP under the same map is implausible: said once, the scale kept.
    with caplog.at_level(logging.WARNING, logger="ar_relight.pipeline.camera_scale"):
        for _ in range(3):
            est = cs.update(_frame(rm, 2 * s0 * TABLE / (MAX_JUMP * 1.5)), T_EXP, _pose())
    assert est.status == "kept"
    np.testing.assert_allclose(est.scale, after, rtol=1e-5)
    assert sum("implausible" in r.message for r in caplog.records) == 1


def test_a_new_map_starts_the_window_again(setup):
    cs, rm = setup
    for _ in range(WINDOW):
        cs.update(_frame(rm, 1.5 * TABLE), T_EXP, _pose())
    # The light changed: the probe's new map has the table twice as bright, and so has the
    # frame; the scale is the same, from the first frame under the new map.
    cs.set_map(_map(2 * TABLE), "seq_1")
    est = cs.update(_frame(rm, 3.0 * TABLE), T_EXP, _pose())
    assert est.status == "estimated"
    np.testing.assert_allclose(est.scale, _shown(rm, 3.0 * TABLE, 2 * TABLE), rtol=1e-5)


def test_nothing_shared_keeps_the_last_scale_and_says_why(setup):
    cs, rm = setup
    bw, bh = DEFAULT_BOARD.size_m
    closeup = look_at((bw / 2 - 0.02, -bh / 2 - 0.02, 0.08), (bw / 2, -bh / 2, 0.0))
    est = cs.update(_frame(rm, TABLE), T_EXP, closeup)  # the board fills the frame
    assert est.status == "waiting" and np.array_equal(est.scale, np.ones(3))
    assert "shared points" in est.note
    for _ in range(WINDOW):
        good = cs.update(_frame(rm, 1.3 * TABLE), T_EXP, _pose())
    for frame, why in ((np.full((H, W, 3), 255, np.uint8), "shared points"),
                       (np.zeros((H, W, 3), np.uint8), "shared points")):
        est = cs.update(frame, T_EXP, _pose())
        assert est.status == "kept" and why in est.note
        assert np.array_equal(est.scale, good.scale) and np.all(np.isfinite(est.scale))
    assert cs.update(_frame(rm, TABLE), T_EXP, None).note == "frame not tracked"


def test_each_kind_of_refusal_is_said_once_per_run(setup, caplog):
    cs, rm = setup
    with caplog.at_level(logging.WARNING, logger="ar_relight.pipeline.camera_scale"):
        for _ in range(4):  # a clipped table: said once
            cs.update(np.full((H, W, 3), 255, np.uint8), T_EXP, _pose())
        cs.update(_frame(rm, TABLE), T_EXP, _pose())  # found: a later refusal is said again
        cs.update(np.full((H, W, 3), 255, np.uint8), T_EXP, _pose())
    said = [r.message for r in caplog.records]
    assert len(said) == 2 and "stays 1" in said[0] and "is kept" in said[1], said
    assert all(len(m.splitlines()) == 1 for m in said)


def test_points_that_disagree_are_not_believed(setup):
    """A majority that agrees is believed (a hand over part of the ring is outvoted); points
    spread over a 2x range are not."""
    cs, rm = setup
    # The table's radiance varies across the frame by 2x (no one scale fits: the wrong map,
    # a lamp right above the table, a glossy table).
    ramp = np.linspace(0.7, 1.4, W, dtype=np.float32)[None, :, None]
    frame = rm.to_levels(np.broadcast_to(TABLE, (H, W, 3)) * ramp, T_EXP)
    est = cs.update(frame, T_EXP, _pose())
    assert est.status == "waiting" and "disagree" in est.note


def test_grey_reference_uses_the_maps_irradiance():
    rm = CameraRadiometry(srgb_response().table)
    rho, true = 0.18, np.array([2.0, 1.0, 0.5])
    cs = CameraScale("grey:0.18", DEFAULT_BOARD, _camera(), rm, None)
    env = _map()
    cs.set_map(env, "seq_0")
    radiance = true * rho / np.pi * up_irradiance(env)
    est = cs.update(_frame(rm, radiance), T_EXP, _pose())
    np.testing.assert_allclose(est.scale, _shown(rm, radiance, radiance / true), rtol=1e-5)
    np.testing.assert_allclose(up_irradiance(env), np.pi * SKY, rtol=2e-3)  # a uniform sky


def test_fixed_and_none_modes_and_bad_modes():
    rm = CameraRadiometry(srgb_response().table)
    fixed = CameraScale("1.5,1,0.5", DEFAULT_BOARD, _camera(), rm, PROBE_M)
    np.testing.assert_array_equal(fixed.update(_frame(rm, TABLE), T_EXP, _pose()).scale,
                                  np.float32([1.5, 1, 0.5]))
    none = CameraScale("none", DEFAULT_BOARD, _camera(), rm, PROBE_M)
    assert np.array_equal(none.update(_frame(rm, TABLE), T_EXP, _pose()).scale, np.ones(3))
    assert parse_mode("Grey:0.5") == ScaleMode("grey", 0.5) and str(parse_mode("table")) == \
        "table"
    for bad in ("grey:0", "grey:1.5", "1,2", "1,-1,1", "nan,1,1", "tabel", "grey:x"):
        with pytest.raises(ParameterError, match=r"^--camera-scale: .*got"):
            parse_mode(bad, "--camera-scale")

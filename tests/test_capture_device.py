"""Bracketing a live camera (capture.device) against the simulated device (world.device)."""

import subprocess
import sys
import time

import cv2
import numpy as np
import pytest

from ar_relight.capture.device import (
    MAX_SETTLE_FRAMES,
    Bracketer,
    DeviceError,
    backend_quirks,
    calibrate_response,
    flicker_frames,
    flicker_safe,
    is_flicker_safe,
    lock_exposure,
    lock_white_balance,
)
from ar_relight.capture.geometry import GEOMETRIES
from ar_relight.capture.merge import merge_bracket
from ar_relight.capture.response import WELL_EXPOSED
from ar_relight.core.camera import rig_rotation
from ar_relight.core.equirect import (
    REC709_LUMINANCE,
    pixel_directions,
    pixel_solid_angles,
    sample_bilinear,
)
from ar_relight.world import default_states, render_room
from ar_relight.world.config import PROBE_CAMERA
from ar_relight.world.device import FakeClock, SimulatedCamera, lens_rays

CAM = PROBE_CAMERA.scaled(0.25)  # 160 x 120, the probe's wide lens
WHERE = "camera 0"


@pytest.fixture(scope="module")
def room():
    return render_room(default_states()[0], 64, supersample=2)


@pytest.fixture(scope="module")
def rays():
    # Towards the lamp (azimuth ~ -43 deg, up 19 deg) so a bracket must reach short times.
    return lens_rays(CAM.K, CAM.dist, CAM.width, CAM.height, rig_rotation(300, 20), 2)


def camera(env, rays, **kw):
    clock = FakeClock()
    return SimulatedCamera(env, rays, clock=clock, **kw), clock


def true_table(sim):
    return sim.sensor.response.inverse_table().astype(np.float32)


# --- the simulated device itself -----------------------------------------------------------

def test_lens_taps_equal_the_bilinear_lookup(room, rays):
    sim, _ = camera(room, rays, flicker=0.0, noise=False)
    want = sample_bilinear(room, rays).mean(axis=2)
    np.testing.assert_allclose(sim.radiance(), want, rtol=1e-5, atol=1e-6)


def test_frames_are_paced_in_real_time_and_cheap(room):
    """320 x 240 at 30 fps on the real clock: read blocks until each frame is due, and a
    frame costs well under its period (measured 6-7 ms of 33 with noise), so none is dropped."""
    cam = PROBE_CAMERA.scaled(0.5)
    r = lens_rays(cam.K, cam.dist, cam.width, cam.height, rig_rotation(0, 0), 2)
    sim = SimulatedCamera(room, r, fps=30.0, seed=3)
    for _ in range(2):  # the first builds the lens cache, the second is the late one
        assert sim.read()[0]
    t0 = time.monotonic()
    for _ in range(8):
        ok, frame = sim.read()
    dt = time.monotonic() - t0
    assert ok and frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    recs = list(sim.records)[2:]
    # t0 follows a frame delivered when due, less its rendering: more than 7 periods.
    assert dt >= 7 / 30
    assert np.all(np.diff([q.t_end_s for q in recs]) >= 1 / 30 - 1e-9)
    # A frame the reader is late for is skipped (its index counted); allow one on a loaded
    # machine.
    assert recs[-1].index - recs[0].index <= len(recs)
    assert sim.get(cv2.CAP_PROP_FRAME_WIDTH) == 320 and sim.get(cv2.CAP_PROP_FPS) == 30


@pytest.mark.parametrize("electrons", [0.5, 6.0, 9.9, 12.0, 400.0])
def test_fast_noise_has_the_sensors_statistics(electrons):
    """The real-time noise (Poisson quantile table below 10 electrons, its normal limit above,
    the levels through a bin table) against ``Sensor.expose`` (exact Poisson, rounding the
    response): 230k samples each, so the means agree to ~4 sd / sqrt(230k) = 0.03 levels and
    the spreads to 1 %; measured <= 0.006 levels and 0.6 % (either side of the switch)."""
    s = PROBE_CAMERA.sensor
    x = electrons / s.full_well_e
    flat = np.tile(np.array([0.0, 0.0, 1.0]), (120, 160, 1))
    sim = SimulatedCamera(np.full((8, 16, 3), x, np.float32), flat, seed=1)
    a = np.concatenate([sim._expose(np.full((120, 160, 3), x, np.float32), 1.0)
                        for _ in range(4)]).astype(float)
    b = s.expose(np.full((480, 160, 3), x), 1.0, np.random.default_rng(2)).astype(float)
    assert a.mean() == pytest.approx(b.mean(), abs=0.03)
    assert a.std() == pytest.approx(b.std(), rel=0.02)


def test_switch_changes_the_light_at_once(room, rays):
    sim, _ = camera(room, rays, flicker=0.0, noise=False)
    lock_exposure(sim, 0.02, WHERE)
    for _ in range(5):
        sim.read()
    before = sim.read()[1].mean()
    sim.switch(room * 0.25)
    assert sim.read()[1].mean() < 0.8 * before


# --- units, quirks, flicker -----------------------------------------------------------------

@pytest.mark.parametrize("backend", ["V4L2", "DSHOW", "MSMF"])
def test_each_backends_units_round_trip(room, rays, backend):
    sim, _ = camera(room, rays, backend=backend)
    q = backend_quirks(sim)
    for t in (1.5e-4, 1e-3, 0.0123, 0.2):
        back = lock_exposure(sim, t, WHERE, q)
        raw = sim.get(cv2.CAP_PROP_EXPOSURE)
        assert raw == round(raw)  # both drivers speak whole units
        if backend == "V4L2":  # 100 us units
            assert raw == round(t / 1e-4) and back == pytest.approx(raw * 1e-4)
        else:  # log2 seconds, whole stops
            assert raw == round(np.log2(t)) and back == pytest.approx(2.0 ** raw)
        assert sim._exposure == pytest.approx(back)  # what the sensor will integrate
    manual = sim.get(cv2.CAP_PROP_AUTO_EXPOSURE)
    assert manual == {"V4L2": 1.0, "DSHOW": -1.0, "MSMF": 0.25}[backend]


def test_v4l2_refuses_opencv3_mode_values_and_avfoundation_has_no_exposure(room, rays):
    sim, _ = camera(room, rays)
    assert not sim.set(cv2.CAP_PROP_AUTO_EXPOSURE, 0.25)  # OpenCV 3's value, not V4L2's
    mac, _ = camera(room, rays, backend="AVFOUNDATION")
    with pytest.raises(DeviceError, match=r"^camera 0: OpenCV's AVFOUNDATION backend has no "
                                          r"manual exposure control") as e:
        Bracketer(mac, WHERE)
    assert "\n" not in str(e.value)


def test_flicker_safe_times():
    assert flicker_safe(0.023, 50) == pytest.approx(0.02)
    assert flicker_safe(0.023, 60) == pytest.approx(0.025)
    assert flicker_safe(0.012, 60) == pytest.approx(1 / 120)
    assert flicker_safe(0.004, 50) == 0.004  # below 10 ms: averaged instead
    assert is_flicker_safe(0.08, 50) and not is_flicker_safe(0.0625, 50)
    # 30 fps, 50 Hz: the phase steps 1/3 cycle per frame, 3 frames cancel; 60 Hz at 30 fps
    # is phase-locked (averaging cannot help); 25 fps at 60 Hz steps 0.8 cycle: 5 frames.
    assert flicker_frames(30, 50) == 3 and flicker_frames(30, 60) == 1
    assert flicker_frames(25, 60) == 5 and flicker_frames(120, 50) == 6


def test_flicker_safe_exposures_see_no_flicker_and_short_ones_average_it_out(room, rays):
    sim, clock = camera(room, rays, flicker=0.3, noise=False, seed=4)
    b = Bracketer(sim, WHERE, clock=clock)
    for t, k in ((0.02, 1), (0.04, 1), (0.002, 3)):
        _, info = b.take(t)
        assert info["averaged"] == k and info["settled"]
        gains = [r.flicker_gain for r in list(sim.records)[-k:]]
        # A whole number of half periods integrates whole cycles: gain 1 to rounding.
        # Three frames 1/30 s apart sample phases 1/3 cycle apart: their mean is 1.
        assert np.mean(gains) == pytest.approx(1.0, abs=1e-6)
        if k > 1:
            assert np.ptp(gains) > 0.1  # each of them does flicker


# --- settling -------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_settle_is_detected_and_no_stale_frame_is_returned(room, rays, seed):
    """Random 2-4 frame delays: every frame a take returns has the new exposure (the device's
    own record), and the frame just before it did not: waiting stops at the first new frame,
    not after a fixed count."""
    sim, clock = camera(room, rays, seed=seed)
    b = Bracketer(sim, WHERE, clock=clock)
    rng = np.random.default_rng(seed)
    settles = []
    t = 0.02
    for _ in range(10):
        choices = [c for c in np.clip(t * np.array([1 / 16, 1 / 4, 4.0, 16.0]), 2e-4, 0.2)
                   if abs(np.log(c / t)) > 1]  # a change of at least 2 stops
        t_new = float(rng.choice(choices))
        _, info = b.take(t_new)
        assert info["settled"], info
        recs = list(sim.records)
        k = info["averaged"]
        assert all(r.exposure_s == pytest.approx(info["t_s"]) and not r.auto
                   for r in recs[-k:])
        assert recs[-k - 1].exposure_s != pytest.approx(info["t_s"])
        settles.append(info["settle"])
        t = info["t_s"]
    assert set(settles) <= {2, 3, 4} and len(set(settles)) > 1


def test_auto_exposure_that_sticks_is_refused_on_one_line(room, rays):
    sim, clock = camera(room, rays, auto_exposure_sticks=True)
    b = Bracketer(sim, WHERE, clock=clock)  # the driver reads manual back: nothing to see yet
    with pytest.raises(DeviceError, match=r"^camera 0: auto exposure stays on") as e:
        b.bracket()
    assert "\n" not in str(e.value)


def test_white_balance_lock_is_read_back(room, rays):
    sim, _ = camera(room, rays)
    assert lock_white_balance(sim, WHERE) is None
    stuck, _ = camera(room, rays, wb_lockable=False)
    msg = lock_white_balance(stuck, WHERE)
    assert msg.startswith("camera 0: the driver did not lock white balance") and "\n" not in msg


# --- the adaptive bracket ---------------------------------------------------------------------

def test_bracket_covers_the_room_noise_free_to_quantisation(room, rays):
    sim, clock = camera(room, rays, flicker=0.0, noise=False, seed=5)
    db = Bracketer(sim, WHERE, clock=clock).bracket()
    f = db.bracket.frames
    assert not db.clipped and not db.dark
    assert f[0].max() < 251  # the lamp unclipped in the shortest frame
    y = f[-1].reshape(-1, 3) @ REC709_LUMINANCE
    assert np.percentile(y, 1) >= 16  # the darkest walls above the noise in the longest
    m = merge_bracket(f, db.bracket.times, true_table(sim))
    rel = np.abs(m.radiance / sim.radiance() - 1)
    # Quantisation only: half a level at z >= 16 is <= 1/32 of the level, <= 6 % of the
    # exposure through a gamma <= 1.9 (the merge tests' bound); measured max 3.1 %, median
    # 0.4 % (most pixels are well exposed in some frame).
    assert rel.max() <= 0.06 and np.median(rel) <= 0.01


def test_bracket_with_noise_and_flicker_matches_the_truth(room, rays):
    sim, clock = camera(room, rays, flicker=0.2, seed=6)
    b = Bracketer(sim, WHERE, clock=clock)
    first = b.bracket()
    db = b.bracket()  # the next one starts where the camera is and walks the other way
    assert db.bracket.times[-1] == first.bracket.times[-1] and db.settle_frames[-1] == 0
    assert not db.clipped and not db.dark and not any(db.unsettled)
    # 30 fps, ~5 exposures of 2-4 settle frames (+2 averaged below 10 ms): ~1 s of frames.
    assert db.elapsed_s <= 1.5
    m = merge_bracket(db.bracket.frames, db.bracket.times, true_table(sim))
    truth = sim.radiance()

    def blocks(a):
        return a.reshape(30, 4, 40, 4, 3).mean(axis=(1, 3))

    rel = np.abs(blocks(m.radiance) / blocks(truth) - 1)
    # The darkest walls reach level 16 (~50 electrons) in the longest frame: ~14 % shot
    # noise per pixel, ~3.5 % over a 4x4 block; the median block is far better exposed.
    # Measured median 0.5 %, max 7 % (of 1200 blocks).
    assert np.median(rel) <= 0.01 and rel.max() <= 0.12
    # Power: the lamp's flicker averaged over 3 frames in 8-bit levels leaves a second-order
    # residual (0.2^2 times the curve's curvature): measured -0.4 %.
    assert m.radiance.sum() / truth.sum() == pytest.approx(1.0, abs=0.01)


def test_a_light_switched_during_a_bracket_never_stops_capture(rays):
    """The room's lamp goes off (the walls it lit dim 2 stops) at several moments of a
    bracket: that bracket never raises (a change the settle test sees restarts it from the
    frame that showed it; one it cannot see, a uniform 2-stop dimming while a 2-stop
    exposure change settles, the merge's time check finds and the bracket is taken again),
    and the next bracket is the new light's."""
    on = render_room(default_states()[0], 64, supersample=2)
    lum = on @ REC709_LUMINANCE
    off = on * 0.25
    off[lum > 100 * np.median(lum)] = 0.1
    restarts = 0
    for k, offset in enumerate((0.03, 0.08, 0.15, 0.3)):
        clock = FakeClock()
        switch_at = [np.inf]
        sim = SimulatedCamera(lambda t, s=switch_at: on if t < s[0] else off, rays,
                              clock=clock, seed=20 + k)
        b = Bracketer(sim, WHERE, clock=clock, response=true_table(sim))
        b.bracket()
        switch_at[0] = clock() + offset
        during = b.bracket()
        restarts += any("scene changed" in n for n in during.log)
        after = b.bracket()
        assert clock() - switch_at[0] <= 2.0  # switch to the end of a bracket of it
        m = merge_bracket(after.bracket.frames, after.bracket.times, true_table(sim))
        # The new light's bracket: its power as in the noise-and-flicker test above.
        assert m.radiance.sum() / sim.radiance().sum() == pytest.approx(1.0, abs=0.01)
    assert restarts >= 1


def test_a_source_clipped_in_every_exposure_is_flagged_and_finite(room, rays):
    env = room.copy()
    lum = env @ REC709_LUMINANCE
    lamp = lum > 100 * np.median(lum)
    env[lamp] = 1e6 * np.median(lum)  # a lamp a million times the walls
    sim, clock = camera(env, rays, exposure_range_s=(5e-3, 0.5), seed=7)
    db = Bracketer(sim, WHERE, clock=clock).bracket()
    assert db.clipped and db.bracket.times[0] == pytest.approx(5e-3)
    m = merge_bracket(db.bracket.frames, db.bracket.times, true_table(sim))
    assert np.all(np.isfinite(m.radiance)) and m.clipped.any()
    hit = m.clipped.max(axis=2) == 1.0
    # A lower bound: f^-1(255) / t_min = 200, far below the lamp.
    assert np.all(m.radiance[hit] <= sim.radiance()[hit])
    assert np.allclose(m.radiance[hit], 1 / 5e-3)


# --- response calibration -------------------------------------------------------------------

def test_calibrate_response_matches_the_sensors_true_inverse(room):
    """A static 320 x 240 view with the window and the lamp: 11 exposures a stop apart, the
    longest clipping a fifth of the view."""
    cam = PROBE_CAMERA.scaled(0.5)
    r = lens_rays(cam.K, cam.dist, cam.width, cam.height, rig_rotation(30, 50), 2)
    sim, _ = camera(room, r, seed=0)
    resp = calibrate_response(sim, WHERE, samples=3000)  # half the default: 6 s, not 20
    z = np.arange(256)
    well = (z >= WELL_EXPOSED[0]) & (z <= WELL_EXPOSED[1])
    rel = np.abs(resp.table[well] / true_table(sim)[well] - 1)
    # capture.response's tolerances (median 2 %, max 3 %). Measured over seeds 0-3 with 3000
    # samples: median 0.4-1.5 %, max 0.9-2.4 % (6000: max 1.0-1.8 %; at 160 x 120, a
    # quarter of the flat patches, max 2.5-4.5 %).
    assert np.median(rel) <= 0.02 and rel.max() <= 0.03
    assert len(resp.info["times_s"]) == 11 and resp.info["camera"] == WHERE
    assert resp.info["backend"] == "V4L2"


def test_calibrate_response_refuses_a_view_that_never_clips(room, rays):
    sim, _ = camera(room * 1e-3, rays, seed=1)
    with pytest.raises(DeviceError, match=r"^camera 0: only 0 % of the view reaches full "
                                          r"scale at the longest exposure 500 ms"):
        calibrate_response(sim, WHERE)


def test_cli_calibrate_response_without_a_camera(tmp_path):
    from conftest import one_line_error

    out = tmp_path / "x.csv"
    r = subprocess.run([sys.executable, "-m", "ar_relight", "calibrate-response", "--camera",
                        "99", "--out", str(out)], capture_output=True, text=True, timeout=60)
    one_line_error(r, "camera 99")
    assert not out.exists() and list(tmp_path.iterdir()) == []


# --- settling where the mean level barely moves -----------------------------------------------

FISHEYE = (120, 160)  # the live probe's frames, rows x columns


def _lamp_room(walls, lamp, h=64):
    """A uniform room of radiance ``walls`` with one lamp 4 degrees in radius at 45 degrees
    elevation (azimuth 0) of radiance ``lamp``; the lamp's direction."""
    d = pixel_directions(h)
    env = np.full((h, 2 * h, 3), walls, np.float32)
    to = np.array([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4)])
    env[(d @ to) > np.cos(np.radians(4.0))] = lamp
    return env, to


# A grey room and a bulb 7500x its walls (the live probe's test room); the same bulb in a
# room 100x darker (the short exposures see only the lamp above black, the walls never leave
# the toe); a bright room whose walls clip at the first exposure (mostly clipped view).
SCENES = {"lamp": (0.4, 3000.0), "dark": (0.004, 3000.0), "clipped": (60.0, 3e4)}


def _fisheye_camera(scene, seed, backend="V4L2"):
    env, to = _lamp_room(*SCENES[scene])
    rays = GEOMETRIES["fisheye-up"].rays(FISHEYE)
    clock = FakeClock()
    sim = SimulatedCamera(env, rays, clock=clock, seed=seed, backend=backend)
    return sim, clock, np.isfinite(rays[..., 0]), to


def _checked_takes(b, sim):
    """Wrap ``b.take`` so every frame it returns is checked against the device's records:
    the list of (read-back time, the returned frames' true exposures, info)."""
    seen, take = [], b.take

    def checked(t, source=None):
        frame, info = take(t, source)
        recs = list(sim.records)[-info["averaged"]:]
        seen.append((info["t_s"], [r.exposure_s for r in recs], info))
        return frame, info

    b.take = checked
    return seen


@pytest.mark.parametrize("scene", sorted(SCENES))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_take_returns_a_frame_of_another_exposure(scene, seed):
    """Brackets, and 2-stop walks down to the shortest exposure and back, in scenes where a
    frame's mean level barely moves with its exposure: every frame a take calls settled was
    exposed at the time it reports (the device's own record), and an exposure that never
    showed is not in the bracket. (Before: 145 of 216 takes in these scenes returned the
    previous exposure's frame.)"""
    sim, clock, mask, _ = _fisheye_camera(scene, seed, "DSHOW" if seed == 2 else "V4L2")
    b = Bracketer(sim, WHERE, clock=clock, mask=mask)
    seen = _checked_takes(b, sim)
    brackets = [b.bracket() for _ in range(3)]
    t = b._cur_t
    while t > b.t_min * 1.01:  # down to the shortest (the lamp alone above black), back up
        t = b.take(t / 4)[1]["t_s"]
    for _ in range(3):
        t = b.take(t * 4)[1]["t_s"]
    wrong = [(t, got) for t, got, info in seen if info["settled"] and
             any(g != pytest.approx(t, rel=1e-9) for g in got)]
    assert wrong == [], wrong
    assert b.exposure_s == pytest.approx(t)
    for db in brackets:
        assert not any(db.unsettled)
        assert set(db.bracket.times).isdisjoint(db.left_out_s)
    judged = [info for _, _, info in seen if info["verdict"] != "unchanged"]
    assert len(judged) >= 6  # exposures changed and judged
    # Judged by the frames where any sample can tell (the rest waited the full count).
    by_frames = [i for i in judged if i["judged"]]
    assert all(i["settle"] <= 4 for i in by_frames)
    assert all(i["settle"] == MAX_SETTLE_FRAMES for i in judged if not i["judged"])


@pytest.mark.parametrize("scene", ["lamp", "dark"])
def test_brackets_of_an_unchanged_room_give_one_lamp_power(scene):
    """Four brackets of one unchanged room, each merged and mapped as the live probe does:
    the lamp's power (luminance x solid angle within 12 degrees of it) is one number to
    within 10 % (noise and 20 % flicker averaged over 3 frames move it ~1 %; a stale frame
    taken for an exposure 4x off moves it 4x). Measured spread <= 1.3 %."""
    sim, clock, mask, to = _fisheye_camera(scene, 4)
    b = Bracketer(sim, WHERE, clock=clock, mask=mask)
    h = 32
    near = (pixel_directions(h) @ to) > np.cos(np.radians(12.0))
    omega = pixel_solid_angles(h)
    powers = []
    for _ in range(4):
        db = b.bracket()
        m = merge_bracket(db.bracket.frames, db.bracket.times, true_table(sim))
        lower = m.clipped.max(axis=2) > 0
        env = GEOMETRIES["fisheye-up"].to_envmap(m.radiance, lower, h).env
        powers.append(float(((env @ REC709_LUMINANCE) * omega)[near].sum()))
    truth = float(((_lamp_room(*SCENES[scene])[0] @ REC709_LUMINANCE) *
                   pixel_solid_angles(64))[(pixel_directions(64) @ to) >
                                           np.cos(np.radians(12.0))].sum())
    assert max(powers) / min(powers) - 1 < 0.10, powers
    # And it is the lamp's: the map's resampling and the lens blur keep power to a few %.
    assert np.median(powers) == pytest.approx(truth, rel=0.1)


def test_an_exposure_no_pixel_can_tell_waits_the_full_count(room, rays):
    """A view black at both exposures: no frame can say when the new exposure came, so the
    take waits MAX_SETTLE_FRAMES frames (twice the longest UVC latency) and says so."""
    sim, clock = camera(room * 1e-6, rays, seed=8)
    b = Bracketer(sim, WHERE, clock=clock)
    _, info = b.take(0.005)
    assert info["settled"] and not info["judged"] and info["verdict"] == "unknown"
    assert info["settle"] == MAX_SETTLE_FRAMES
    assert all(r.exposure_s == pytest.approx(info["t_s"]) for r in
               list(sim.records)[-info["averaged"]:])


def test_read_and_exposure_are_the_cameras_current_state(room, rays):
    sim, clock = camera(room, rays, seed=9, flicker=0.0)
    b = Bracketer(sim, WHERE, clock=clock)
    _, info = b.take(0.04)
    assert b.exposure_s == info["t_s"] == pytest.approx(0.04)
    n = len(sim.records)
    frame = b.read()
    assert len(sim.records) == n + 1  # one frame, no settling
    assert frame.shape == (CAM.height, CAM.width, 3) and frame.dtype == np.uint8
    assert sim.records[-1].exposure_s == pytest.approx(0.04)
    # RGB: the device's BGR frame reversed (a red-only scene reads in channel 0).
    red = room.copy()
    red[..., 1:] = 0
    sim.switch(red)
    assert b.read()[..., 0].mean() > 10 * b.read()[..., 2].mean()

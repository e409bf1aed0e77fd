"""The stand-in world's models on their own: sensor, response, room, rig, trajectory."""

import numpy as np
import pytest

from ar_relight.core.equirect import REC709_LUMINANCE, pixel_directions, pixel_solid_angles
from ar_relight.world.config import AR_CAMERA, PROBE_CAMERA, WorldConfig
from ar_relight.world.geometry import look_at, pixel_rays, project, rig_rotation
from ar_relight.world.probe import rig_angles
from ar_relight.world.room import default_states, render_room
from ar_relight.world.trajectory import ar_trajectory


@pytest.mark.parametrize("camera", [AR_CAMERA, PROBE_CAMERA], ids=["ar", "probe"])
def test_response_is_monotonic_with_exact_inverse(camera):
    r = camera.sensor.response
    x = np.linspace(0, 1, 4097)[:, None].repeat(3, 1)
    y = r(x)
    assert np.all(np.diff(y, axis=0) > 0)
    np.testing.assert_allclose(y[[0, -1]], [[0, 0, 0], [1, 1, 1]], atol=1e-12)
    np.testing.assert_allclose(r.inverse(y), x, atol=1e-12)
    table = r.inverse_table()
    assert table.shape == (256, 3) and np.all(np.diff(table, axis=0) > 0)


def test_sensor_clips_quantises_and_is_seeded():
    s = AR_CAMERA.sensor
    rad = np.array([[[0.0, 0.0, 0.0], [1e6, 1e6, 1e6], [np.nan, np.inf, 0.5]]])
    a = s.expose(rad, 0.01, np.random.default_rng(3))
    assert a.dtype == np.uint8
    assert np.all(a[0, 1] == 255) and np.all(a[0, 0] < 8) and a[0, 2, 0] == 255
    np.testing.assert_array_equal(a, s.expose(rad, 0.01, np.random.default_rng(3)))
    # Shot noise: the standard deviation in linear signal follows sqrt(X / full_well).
    flat = np.full((200, 200, 3), 0.25)
    z = s.expose(flat, 1.0, np.random.default_rng(4))
    x = s.response.inverse(z / 255.0)
    want = np.sqrt(0.25 / s.full_well_e)
    assert 0.8 * want < x.std() < 1.25 * want


def test_room_lamps_are_far_brighter_than_walls():
    for state in default_states():
        env = render_room(state, 128, 2)
        assert np.isfinite(env).all() and env.min() > 0
        lum = env @ REC709_LUMINANCE
        ratio = lum.max() / np.median(lum)
        assert 1e3 <= ratio <= 1e5, (state.name, ratio)


def test_room_supersampling_keeps_lamp_power_across_resolutions():
    # A lamp covers ~3 pixels at 128 rows and a fraction of one at 32: the pixel average
    # must deliver the same power (solid-angle integral) either way.
    state = default_states()[0]
    powers = []
    for h in (32, 128):
        env = render_room(state, h, 8)
        powers.append((env * pixel_solid_angles(h)[..., None]).sum(axis=(0, 1)))
    np.testing.assert_allclose(powers[0], powers[1], rtol=0.03)


def test_lighting_states_change_irradiance():
    a, b = (render_room(s, 64, 2) for s in default_states())
    w = pixel_solid_angles(64)[..., None] * np.clip(pixel_directions(64)[..., 2:], 0, None)
    ea, eb = (w * a).sum(), (w * b).sum()
    assert abs(ea - eb) / ea > 0.05


def test_rig_covers_the_sphere_with_overlap():
    cfg = WorldConfig()
    views = rig_angles(cfg.probe_yaw_steps, cfg.probe_pitch_deg)
    assert len(views) >= 12
    cam = PROBE_CAMERA
    rays = pixel_rays(cam.K, cam.dist, cam.width, cam.height, 1)[::8, ::8].reshape(-1, 3)
    dirs = pixel_directions(32).reshape(-1, 3)
    seen = np.zeros(len(dirs), int)
    for yaw, pitch in views:
        world = rays @ rig_rotation(yaw, pitch).T
        # A direction is seen when some pixel ray is within ~2 degrees of it.
        seen += (dirs @ world.T).max(axis=1) > np.cos(np.radians(2.5))
    assert seen.min() >= 1
    assert np.mean(seen >= 2) > 0.3  # overlaps for blending


def test_rig_rotation_is_a_rotation_with_level_rows():
    for yaw, pitch in [(0, 0), (90, 52), (225, -52), (10, 89)]:
        r = rig_rotation(yaw, pitch)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1)
        assert abs(r[2, 0]) < 1e-12  # camera x axis horizontal


def test_pixel_rays_invert_projection():
    cam = AR_CAMERA
    rays = pixel_rays(cam.K, cam.dist, cam.width, cam.height, 1)
    pts = rays[::37, ::41].reshape(-1, 3)
    px = project(pts, np.eye(4), cam.K, cam.dist)
    gy, gx = np.mgrid[0:cam.height:37, 0:cam.width:41]
    np.testing.assert_allclose(px, np.stack([gx.ravel(), gy.ravel()], -1), atol=1e-3)


def test_trajectory_is_seeded_and_looks_at_the_board():
    cfg = WorldConfig()
    a = ar_trajectory(cfg, np.random.default_rng(5))
    np.testing.assert_array_equal(a, ar_trajectory(cfg, np.random.default_rng(5)))
    assert np.abs(a - ar_trajectory(cfg, np.random.default_rng(6))).max() > 1e-3
    assert len(a) == cfg.n_frames >= 150
    centre = np.array([0.14, -0.1, 0.0, 1.0])
    cam_pts = a @ centre
    assert np.all(cam_pts[:, 2] > 0.3)  # the board is in front, at ~0.5 m
    t = look_at([1, 0, 1], [0, 0, 0])
    assert (t @ [0, 0, 0, 1])[:2] == pytest.approx([0, 0])

"""The second stand-in world: the room seen from a point, its lighting, its config and path."""

import json
from dataclasses import replace

import numpy as np
import pytest

from ar_relight.core.equirect import (
    REC709_LUMINANCE,
    pixel_directions,
    pixel_solid_angles,
)
from ar_relight.core.errors import ParameterError
from ar_relight.world.config import WorldConfig
from ar_relight.world.config_file import load_world
from ar_relight.world.geometry import project
from ar_relight.world.room import default_states, render_room
from ar_relight.world.trajectory import ar_trajectory

from conftest import RECORDING

# The generator's trajectory stream: default_rng([seed, _TRAJ = 2, 0]).
_TRAJ = 2


def _poses(config):
    return ar_trajectory(config, np.random.default_rng([config.seed, _TRAJ, 0]))


def test_origin_eye_renders_the_recorded_map_bit_for_bit():
    # The bundled truth map was written by the room from the world's truth eye (float32 EXR,
    # read back exactly): the same eye must give the same bits (~5 s at 256 rows).
    from ar_relight.envmap import read_envmap

    cfg = load_world("default")
    state = cfg.lights[0]
    want = read_envmap(RECORDING / "truth" / f"env_{state.name}.exr")
    np.testing.assert_array_equal(render_room(state, 256, 4, eye=cfg.truth_eye), want)
    np.testing.assert_array_equal(render_room(state, 32, 2, eye=None),
                                  render_room(state, 32, 2, eye=(0.0, 0.0, 0.0)))


def _lamp_pixel_and_power(env, direction, cone_rad):
    """Direction of the brightest pixel's centre, and radiance x solid angle (3,) summed
    over the pixels within ``cone_rad`` of ``direction``."""
    h = env.shape[0]
    dirs = pixel_directions(h)
    i, j = np.unravel_index(np.argmax(env @ REC709_LUMINANCE), env.shape[:2])
    cone = dirs @ direction > np.cos(cone_rad)
    power = (env * pixel_solid_angles(h)[..., None])[cone].sum(axis=0)
    return dirs[i, j], power


def test_lamp_moves_and_grows_with_the_eye():
    cfg = load_world("second")
    state = cfg.lights[0]
    (lamp,) = state.lamps
    h = 128
    pixel = np.pi / h  # a pixel's angular height (its width is that times sin(theta))
    seen = {}
    for eye in ((0.0, 0.0, 0.0), cfg.probe_at, cfg.truth_eye, (-0.8, 0.9, 0.6)):
        env = render_room(state, h, 4, eye=eye)
        v = np.asarray(lamp.centre) - eye
        dist = np.linalg.norm(v)
        v /= dist
        brightest, power = _lamp_pixel_and_power(env, v, lamp.radius / dist + 3 * pixel)
        # The brightest pixel's centre lies within a pixel's diagonal of the lamp's centre.
        assert np.arccos(min(brightest @ v, 1.0)) < np.sqrt(2) * pixel, eye
        # Power: radiance x the sphere's solid angle from the eye. The stratified 4 x 4
        # sub-samples are 0.006 rad apart; on a disc of radius >= 0.027 rad ~70 of them fall
        # and a lattice's count in a disc errs by a few at the rim (measured 0.2-2.3 %); the
        # walls in the cone add < 0.5 % (0.5 against 3000). A smaller disc holds too few
        # samples (~20 at 0.015 rad: 11 % off): direction only.
        omega = 2 * np.pi * (1 - np.sqrt(1 - (lamp.radius / dist) ** 2))
        if lamp.radius / dist >= 0.027:
            np.testing.assert_allclose(power, np.asarray(lamp.radiance) * omega, rtol=0.05)
        seen[eye] = v, omega
    # Parallax between the probe beside the board and the object: a few degrees (pixels at
    # 128 rows are 1.4 degrees) and a few per cent in solid angle, as room lamps 2 m away
    # and a probe 0.2 m off give.
    (v_p, om_p), (v_o, om_o) = seen[cfg.probe_at], seen[cfg.truth_eye]
    assert 2 < np.degrees(np.arccos(v_p @ v_o)) < 10
    assert 0.02 < abs(om_o / om_p - 1) < 0.3


def test_second_states_are_coloured_brighter_and_change():
    def saturation(c):
        return (max(c) - min(c)) / max(c)

    default, second = load_world("default").lights, load_world("second").lights
    assert max(saturation(lp.radiance) for s in default for lp in s.lamps) <= 0.5
    assert min(saturation(lp.radiance) for s in second for lp in s.lamps) >= 0.7
    # Two hues: the brightest channel of the lamps in the second state differ (blue, red).
    assert {int(np.argmax(lp.radiance)) for lp in second[1].lamps} == {0, 2}
    for s in second:
        np.testing.assert_allclose(np.divide(s.sky_radiance, default[0].sky_radiance), 3.0)
    # The lamp moves between the states.
    assert second[0].lamps[0].centre != second[1].lamps[0].centre
    cfg = load_world("second")
    w = pixel_solid_angles(64)[..., None] * np.clip(pixel_directions(64)[..., 2:], 0, None)
    irr = []
    for s in second:
        for eye in (None, cfg.probe_at, cfg.truth_eye):
            env = render_room(s, 128, 2, eye=eye)
            lum = env @ REC709_LUMINANCE
            # Lamps as much brighter than the walls as the default's are (measured: the
            # default 4.5e3..1.3e4, these 5.9e3..1.1e4).
            assert 1e3 <= lum.max() / np.median(lum) <= 1e5, (s.name, eye)
        irr.append((w * render_room(s, 64, 2, eye=cfg.truth_eye)).sum(axis=(0, 1)))
    # The change is large in the blue/red balance the object sees (measured 2.7x in r/b).
    ratio = (irr[1][0] / irr[1][2]) / (irr[0][0] / irr[0][2])
    assert ratio > 1.5, ratio


def test_default_config_keeps_the_recorded_path():
    cfg = load_world("default")
    assert (cfg.object_at, cfg.trajectory) == (None, {})
    truth = json.loads((RECORDING / "truth" / "truth.json").read_text())
    # The recording was made by this code; its JSON floats round-trip exactly, and 1e-12
    # leaves room only for another machine's last-bit rounding (measured 3e-16).
    np.testing.assert_allclose(_poses(cfg), truth["ar_poses_T_cam_world"], rtol=0, atol=1e-12)
    # The default's settings given explicitly give the same bits.
    from ar_relight.world.trajectory import PATH_PARAMS

    explicit = replace(cfg, trajectory={p.name: p.default for p in PATH_PARAMS})
    np.testing.assert_array_equal(_poses(explicit), _poses(cfg))


def test_second_config_differs_from_the_default():
    from ar_relight.pipeline.options import check_placement

    d, s = load_world("default"), load_world("second")
    assert s.name != d.name
    for field in ("object_name", "object_at", "lights", "probe_at", "truth_eye", "trajectory",
                  "n_frames", "change_frame", "seed", "ar_camera", "probe_camera",
                  "ar_exposure_steps"):
        assert getattr(s, field) != getattr(d, field), field
    assert s.board == d.board
    # The AR camera more sensitive than the probe in one world, less in the other.
    assert d.ar_camera.sensor.gain > d.probe_camera.sensor.gain
    assert s.ar_camera.sensor.gain < s.probe_camera.sensor.gain
    assert check_placement(s.object_at, s.board) == s.object_at
    assert np.linalg.norm(s.placement - d.placement) > 0.05
    np.testing.assert_array_equal(d.placement, [0.14, -0.1, 0.0])
    assert np.linalg.norm(np.subtract(s.probe_at[:2], s.object_at)) > 0.15
    # Another orbit: camera centres of the two paths never come within 10 cm of each other.
    eyes = [np.einsum("nji,nj->ni", -p[:, :3, :3], p[:, :3, 3]) for p in (_poses(d), _poses(s))]
    gap = np.linalg.norm(eyes[0][:, None] - eyes[1][None], axis=-1).min()
    assert gap > 0.1, gap
    assert eyes[1][:, 2].max() < eyes[0][:, 2].min()  # lower all along


def test_second_path_keeps_the_board_in_view():
    cfg = load_world("second")
    bw, bh = cfg.board.size_m
    corners = np.array([[0, 0, 0], [bw, 0, 0], [bw, -bh, 0], [0, -bh, 0.0]])
    cam = cfg.ar_camera
    a0, a1 = cfg.away_frames
    seen = []
    for pose in _poses(cfg):
        px = project(corners, pose, cam.K, cam.dist)
        z = corners @ pose[2, :3] + pose[2, 3]
        seen.append(bool(np.all((z > 0) & (px[:, 0] >= 0) & (px[:, 0] <= cam.width - 1)
                                & (px[:, 1] >= 0) & (px[:, 1] <= cam.height - 1))))
    seen = np.array(seen)
    away = (np.arange(cfg.n_frames) >= a0) & (np.arange(cfg.n_frames) < a1)
    assert seen[~away].mean() >= 0.8, seen[~away].mean()
    assert not seen[away].all()  # the swing away does take the board partly out of view


def test_bad_settings_are_refused_by_name():
    with pytest.raises(ParameterError, match=r"^lights:"):
        WorldConfig(lights=default_states()[:1])
    with pytest.raises(ParameterError, match=r"^probe_at:.*outside the room"):
        WorldConfig(probe_at=(0.0, 0.0, 3.0))
    with pytest.raises(ParameterError, match=r"^truth_eye:.*inside the lamp"):
        WorldConfig(lights=load_world("second").lights, truth_eye=(1.3, 0.9, 1.35))
    with pytest.raises(ParameterError, match=r"^object_at:"):
        WorldConfig(object_at=(0.1,))
    with pytest.raises(ParameterError, match=r"^trajectory:.*azimuth_stat_deg"):
        WorldConfig(trajectory={"azimuth_stat_deg": 0.0})
    with pytest.raises(ParameterError, match=r"^trajectory.radius_m:"):
        WorldConfig(trajectory={"radius_m": -1.0})
    with pytest.raises(ParameterError, match=r"^eye:"):
        render_room(default_states()[0], 8, 1, eye=(9.0, 0.0, 0.0))


def test_a_sample_count_the_sampler_would_round_is_refused_by_name():
    """Mitsuba's low-discrepancy sampler silently rounds 32 samples up to 64: the truth's
    recorded sample counts (and its noise) would then be wrong."""
    from ar_relight.core.errors import InputError
    from ar_relight.world.generate import check_samples

    check_samples(WorldConfig())
    check_samples(WorldConfig.small())
    check_samples(load_world("second"))
    for name in ("spp", "truth_spp", "truth_shadow_spp", "budget_spp"):
        with pytest.raises(InputError, match=rf"^{name}: .*power of 4, got 32$"):
            check_samples(WorldConfig(**{name: 32}))

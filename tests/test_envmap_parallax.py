"""envmap.parallax: the probe's map moved to the object through a room-sized sphere; checked
against a world that is that sphere (analytic), against the second recorded world's maps
rendered at the probe and at the cup, and as the pipeline uses it (the recording's probe
position, --probe-at, the lighting worker, bad input)."""

import json
import logging
import subprocess
import sys

import numpy as np
import pytest

from ar_relight.core.equirect import pixel_directions, pixel_solid_angles
from ar_relight.core.errors import ParameterError
from ar_relight.core.recording import load_recording
from ar_relight.envmap import (
    ROOM_RADIUS,
    Parallax,
    downsample_area,
    fibonacci_normals,
    irradiance,
    parallax_for,
    read_envmap,
)
from ar_relight.pipeline.lighting import LightingWorker
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.precompute import precompute
from ar_relight.relight.methods import make_relighter

from conftest import ROOT

CUP = ROOT / "recordings" / "tabletop_cup"
KNOT = ROOT / "recordings" / "tabletop_default"
PROBE = np.array([0.4, -0.1, 0.05])
TARGET = np.array([0.2, -0.06, 0.045])


def _sphere_world(h, probe, radius, field):
    """The map seen from ``probe`` of a room that is the sphere of ``radius`` around it,
    whose radiance at a point X (metres, relative to the probe) is ``field(X)``."""
    return field(radius * pixel_directions(h)).astype(np.float32)


def _seen_from(h, probe, target, radius, field, ss=8):
    """The same room seen from ``target``, each pixel averaged over ss² rays, exactly."""
    w = 2 * h
    u = (np.arange(w * ss) + 0.5) / (w * ss)
    v = (np.arange(h * ss) + 0.5) / (h * ss)
    from ar_relight.core.equirect import uv_to_direction

    d = uv_to_direction(u[None, :], v[:, None])
    q = np.asarray(target) - np.asarray(probe)
    b = d @ q
    t = -b + np.sqrt(b * b - (q @ q - radius**2))
    x = q + t[..., None] * d
    return field(x).reshape(h, ss, w, ss, 3).mean(axis=(1, 3))


def _power(env):
    """Radiance times solid angle summed over the map, per channel."""
    return (env * pixel_solid_angles(env.shape[0])[..., None]).sum(axis=(0, 1))


def _normals():
    """300 normals of the upper hemisphere, where an object on the table faces its light."""
    n = fibonacci_normals(600)
    return n[n[:, 2] > 0]


def test_a_uniform_room_is_the_same_from_anywhere():
    env = np.full((32, 64, 3), 0.7, np.float32)
    out = Parallax(PROBE, TARGET, 2.0)(env)
    assert out.shape == env.shape and out.dtype == np.float32
    # Bilinear weights sum to 1 in float32: a few ulps.
    np.testing.assert_allclose(out, 0.7, rtol=1e-6)


def test_a_smooth_sphere_room_is_seen_from_the_target_as_it_is():
    """A room whose radiance varies smoothly over the sphere: the moved map is the exact view
    from the target up to the bilinear lookup's error, second order in the pixel's size
    (64 rows: 2.8 degrees; the field changes by ~1 % per pixel, its curvature by ~1e-4), away
    from the poles. Within two rows of a pole a pixel is a sliver (under 8 % of an equator
    pixel's solid angle) and bilinear weights across it are first order: ~4e-3 there."""
    r = 2.0

    def field(x):
        return np.stack([1.0 + 0.5 * x[..., 0] / r, 1.0 + 0.3 * x[..., 2] / r,
                         1.0 + 0.4 * (x[..., 1] / r) ** 2], axis=-1)

    env = _sphere_world(64, PROBE, r, field)
    truth = _seen_from(64, PROBE, TARGET, r, field)
    moved = Parallax(PROBE, TARGET, r)(env)
    err = np.abs(moved / truth - 1)
    assert err[3:-3].max() < 1e-3 and err.max() < 5e-3, err.max(axis=(1, 2))
    sa = pixel_solid_angles(64)[..., None]
    assert (err * sa).sum() / (sa.sum() * 3) < 5e-4
    # ...and the offset is not a no-op at this size: the map seen from the probe is 6 % off.
    assert np.abs(env / truth - 1).max() > 2e-2


def test_a_lamp_the_object_is_nearer_to_gives_it_more_light():
    """A small bright lamp on the sphere 0.5 m from the probe, the target 0.2 m nearer to it:
    the lamp covers (0.5 / 0.3)^2 ~ 2.8x the solid angle and gives that much more power. The
    lamp is ~6 pixels across at 128 rows; the moved map's power matches the exact view's
    within 2 % (its edge pixels are bilinear blends, whose integral keeps the power)."""
    r = 0.5
    lamp = np.array([0.0, 0.0, r])  # above the probe, relative to it
    target = PROBE + np.array([0.0, 0.0, 0.2])

    def field(x):
        inside = np.linalg.norm(x - lamp, axis=-1) < 0.025
        return np.where(inside[..., None], 1000.0, 0.01) * np.ones(3)

    env = _sphere_world(128, PROBE, r, field)
    truth = _seen_from(128, PROBE, target, r, field)
    moved = Parallax(PROBE, target, r)(env)
    p_env, p_truth, p_moved = _power(env), _power(truth), _power(moved)
    assert p_truth[0] > 2.5 * p_env[0]
    np.testing.assert_allclose(p_moved, p_truth, rtol=0.02)


@pytest.mark.parametrize("state", ["blue_lamp", "blue_moved_amber"])
def test_the_cup_world_map_at_the_cup_from_the_probes(state):
    """The second recorded world renders its room from the probe (0.2 m beside the cup) and
    from the cup. Moved through the default 2 m sphere (the room is a 5 x 4.4 x 2.8 m box,
    not a sphere), the probe's map gives the cup's irradiance over 300 upper normals within
    the composite's targets: a diffuse object's radiance is its irradiance times its albedo,
    so the map's irradiance error passes into the object's mean (target 2 %) and relative
    RMS (target 5 %) whole. As the probe saw it, the map misses the RMS target: the move is
    what meets it. The figures are in BENCHMARKS.md."""
    truth = CUP / "truth"
    if not truth.is_dir():
        pytest.skip("the cup recording's truth is not here")
    at_cup = downsample_area(read_envmap(truth / f"env_{state}.exr"), 128)
    at_probe = downsample_area(read_envmap(truth / f"env_{state}_probe.exr"), 128)
    meta = json.loads((truth / "truth.json").read_text())
    moved = Parallax(meta["probe_at_m"], meta["truth_eye_m"], ROOM_RADIUS.default)(at_probe)
    n = _normals()
    e0 = irradiance(at_cup, n, np.float64)
    rel = {k: irradiance(m, n, np.float64) / e0 - 1
           for k, m in (("seen", at_probe), ("moved", moved))}
    rms = {k: float(np.sqrt((r**2).mean())) for k, r in rel.items()}
    mean = {k: abs(float(r.mean())) for k, r in rel.items()}
    print(f"{state}: irradiance RMS {rms['moved']:.2%} moved, {rms['seen']:.2%} as seen; "
          f"|mean| {mean['moved']:.2%} moved, {mean['seen']:.2%} as seen")
    assert rms["moved"] < 0.05 < rms["seen"], rms  # the object's rel. RMS target, 5 %
    assert mean["moved"] < 0.02 and mean["seen"] > mean["moved"], mean  # mean target, 2 %


def test_nothing_to_move_is_left_out_and_logged(caplog):
    with caplog.at_level(logging.INFO, logger="ar_relight.envmap.parallax"):
        assert parallax_for(None, TARGET) is None
        assert parallax_for(TARGET + 1e-4, TARGET) is None
        p = parallax_for(PROBE, TARGET)
    assert isinstance(p, Parallax) and abs(p.distance_m - 0.204) < 1e-3
    text = caplog.text
    assert "no probe position given" in text and "parallax skipped: the probe stands" in text
    assert "moved 0.204 m" in text


@pytest.mark.parametrize("args, name, says", [
    ((PROBE, TARGET, 0.0), "room_radius", "got 0"),
    ((PROBE, TARGET, -1.0), "room_radius", "got -1"),
    ((PROBE, TARGET, 0.1), "room_radius", "0.204 m from the probe"),
    (((0.0, np.nan, 0.0), TARGET, 2.0), "probe_at", "nan"),
    (((0.0, 1.0), TARGET, 2.0), "probe_at", "(0.0, 1.0)"),
])
def test_bad_positions_and_radii_are_named(args, name, says):
    with pytest.raises(ParameterError) as e:
        Parallax(*args)
    assert e.value.what == name and says in e.value.problem, e.value


def test_the_recording_says_where_its_probe_stood():
    assert load_recording(CUP).probe_position_m == (0.4, -0.1, 0.05)
    assert load_recording(KNOT).probe_position_m == (0.32, 0.0, 0.09)


def test_the_lighting_worker_lights_the_map_moved_to_the_object():
    mesh = load_mesh("sphere_cluster")
    relighter = make_relighter("paper", mesh, precompute(mesh).transfer, grid=8)
    moved = Parallax(PROBE, TARGET, 2.0)
    states = []
    w = LightingWorker(None, relighter, None, keep_going=True, on_publish=states.append,
                       parallax=moved)
    try:
        env = np.full((32, 64, 3), 0.2, np.float32)
        env[8, 10] = 300.0
        w.submit_env(env, "room")
        w.drain()
    finally:
        w.close()
    expect = moved(env)
    np.testing.assert_array_equal(states[-1].env, expect)
    np.testing.assert_array_equal(states[-1].radiance, relighter.relight(expect))
    assert not np.array_equal(expect, env)
    assert w.events[-1]["timings_ms"]["parallax_ms"] >= 0


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "ar_relight", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("flags, says", [
    (["--probe-at", "0.4,-0.1"], "--probe-at: expected X,Y,Z in metres, got '0.4,-0.1'"),
    (["--probe-at", "0.4,nan,0"], "--probe-at: must be 3 finite numbers"),
    (["--room-radius", "0"], "--room-radius"),
    (["--probe-at", "3,0,0"], "--room-radius: the object is"),
])
def test_the_cli_refuses_bad_probe_positions_in_one_line(tmp_path, flags, says):
    out = tmp_path / "out"
    r = _cli("replay", str(CUP), "--mesh", "cup", "--at", "0.2,-0.06", "--out", str(out),
             *flags)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], r.stderr
    assert not out.exists()


def test_replay_and_live_move_the_probes_maps_to_the_object():
    """The recording's probe position by default, --probe-at over it, and for a map file;
    nothing to move for a map file whose probe position is not given."""
    from ar_relight.pipeline import Replay, ReplayOptions
    from ar_relight.pipeline.live import Live, LiveOptions

    at = (0.2, -0.06)
    replay = Replay(CUP, "cup", ReplayOptions(placement=at))
    moved = replay.object.parallax
    assert tuple(moved.probe_m) == (0.4, -0.1, 0.05)
    np.testing.assert_allclose(moved.target_m, replay.object.centre_m)
    centre = tuple(replay.object.centre_m.tolist())
    assert Replay(CUP, "cup", ReplayOptions(placement=at, probe_at=centre)).object.parallax \
        is None
    assert tuple(Replay(KNOT, "torus_knot").object.parallax.probe_m) == (0.32, 0.0, 0.09)
    live = Live(str(CUP), str(CUP), "cup", None, LiveOptions(placement=at))
    assert tuple(live.object.parallax.probe_m) == (0.4, -0.1, 0.05)
    assert live.worker.parallax is live.object.parallax
    exr = CUP / "truth" / "env_blue_lamp_probe.exr"
    live = Live(str(CUP), str(exr), "cup", None,
                LiveOptions(placement=at, probe_at=(0.3, -0.06, 0.05), room_radius=3.0))
    p = live.object.parallax
    assert tuple(p.probe_m) == (0.3, -0.06, 0.05) and p.room_radius == 3.0
    assert Live(str(CUP), str(exr), "cup", None, LiveOptions(placement=at)).object.parallax \
        is None

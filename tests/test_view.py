"""``ar-relight view``: the orbit, the skybox against its NumPy reference and its geometry,
the display's exposure, the session re-lit when its map file changes, and bad input."""

import os
import subprocess
import sys

import numpy as np
import pytest

from ar_relight.core.camera import camera_centre, orbit_pose
from ar_relight.core.equirect import direction_to_uv
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.envmap import write_envmap
from ar_relight.render.skybox import Skybox, exposure_scale

from conftest import RECORDING, ROOT, one_line_error

K = np.array([[60.0, 0.0, 31.5], [0.0, 60.0, 23.5], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("yaw,pitch", [(0, 0), (-60, 20), (135, -45), (300, 84)])
def test_the_orbit_looks_at_its_target_from_its_angles(yaw, pitch):
    target = np.array([0.1, -0.2, 0.05])
    T = orbit_pose(target, 0.7, yaw, pitch)
    eye = camera_centre(T)
    assert np.linalg.norm(eye - target) == pytest.approx(0.7)
    offset = (eye - target) / 0.7
    assert np.degrees(np.arcsin(offset[2])) == pytest.approx(pitch)
    if abs(pitch) < 89:
        assert np.degrees(np.arctan2(offset[1], offset[0])) % 360 == pytest.approx(yaw % 360)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    cam = T[:3, :3] @ target + T[:3, 3]
    np.testing.assert_allclose(cam[:2], 0, atol=1e-12)  # the target on the optical axis
    assert cam[2] > 0
    assert T[1, 2] < 0  # image y (down) points away from world +Z: the image is upright


def _map(h=32, seed=3):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.0, 2.0, (h, 2 * h, 3)).astype(np.float32)


def test_the_skybox_kernel_is_its_numpy_reference():
    sky = Skybox(K, 64, 48)
    rng = np.random.default_rng(5)
    obj = rng.uniform(0, 0.6, (48, 64, 3)).astype(np.float32)
    alpha = np.clip(rng.uniform(-0.5, 1.5, (48, 64)), 0, 1).astype(np.float32)
    obj *= alpha[..., None]  # premultiplied
    for yaw, pitch in ((0, 0), (77, 30), (-150, -80)):
        T = orbit_pose([0, 0, 0], 1.0, yaw, pitch)
        fast = sky.frame(_map(), T, obj, alpha, 0.7).astype(int)
        ref = sky.frame_reference(_map(), T, obj, alpha, 0.7).astype(int)
        # The kernel's table: within a quarter level of the curve, so one level at most.
        assert np.abs(fast - ref).max() <= 1


def test_the_sky_at_the_image_centre_is_the_map_along_the_optical_axis():
    """A map black but for one pixel: the camera looking along that pixel's direction sees
    it at the image centre, and nowhere far from it."""
    h = 64
    env = np.zeros((h, 2 * h, 3), np.float32)
    row, col = 20, 37
    env[row, col] = 1.0
    from ar_relight.core.equirect import pixel_directions

    d = pixel_directions(h)[row, col]
    T = orbit_pose(np.zeros(3), 1.0, np.degrees(np.arctan2(-d[1], -d[0])),
                   np.degrees(np.arcsin(-d[2])))  # the eye opposite d: it looks along d
    big = np.array([[400.0, 0, 31.5], [0, 400.0, 31.5], [0, 0, 1]])
    sky = Skybox(big, 64, 64)
    frame = sky.frame_reference(env, T, np.zeros((64, 64, 3), np.float32),
                                np.zeros((64, 64), np.float32), 1.0)
    lit = np.argwhere(frame[..., 0] > 0)
    centre = lit.mean(axis=0)
    np.testing.assert_allclose(centre, [31.5, 31.5], atol=1.0)
    u, v = direction_to_uv(d)
    assert (int(u * 2 * h), int(v * h)) == (col, row)


def test_the_object_covers_the_sky_by_its_alpha():
    sky = Skybox(K, 64, 48)
    env = np.full((16, 32, 3), 0.25, np.float32)
    obj = np.zeros((48, 64, 3), np.float32)
    alpha = np.zeros((48, 64), np.float32)
    obj[10:20, 10:20], alpha[10:20, 10:20] = 1.0, 1.0  # opaque white
    obj[30:40, 30:40], alpha[30:40, 30:40] = 0.0, 1.0  # opaque black
    f = sky.frame(env, np.eye(4), obj, alpha, 1.0)
    assert (f[10:20, 10:20] == 255).all() and (f[30:40, 30:40] == 0).all()
    assert (f[0, 0] == 137).all()  # sRGB of 0.25


def test_the_exposure_follows_the_map_and_the_stops():
    env = _map()
    s = exposure_scale(env)
    assert exposure_scale(env * 4) == pytest.approx(s / 4, rel=1e-5)
    assert exposure_scale(env, 2) == pytest.approx(4 * s)
    assert exposure_scale(np.zeros_like(env)) == 1.0
    assert np.isfinite(exposure_scale(np.where(env > 1, env, 0).astype(np.float32)))


def _sphere_glb(path):
    import trimesh
    from trimesh.visual.material import PBRMaterial

    m = trimesh.creation.icosphere(2, radius=0.05)
    m.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(
        baseColorFactor=[0.8, 0.6, 0.4, 1.0], metallicFactor=0.0, roughnessFactor=0.4))
    m.export(path)
    return path


def _lamp_map(h, azimuth_deg, seed=0):
    """A dim sky and one bright lamp 30° up at ``azimuth_deg``."""
    from ar_relight.core.equirect import pixel_directions

    d = pixel_directions(h)
    a = np.radians(azimuth_deg)
    lamp = np.array([np.cos(a) * np.cos(0.52), np.sin(a) * np.cos(0.52), np.sin(0.52)])
    env = np.full((h, 2 * h, 3), 0.2, np.float32)
    env[d @ lamp > np.cos(np.radians(8))] = 40.0
    return env


@pytest.fixture
def sphere(tmp_path, monkeypatch):
    monkeypatch.setenv("AR_RELIGHT_CACHE", str(tmp_path / "cache"))
    return _sphere_glb(tmp_path / "sphere.glb")


def test_the_session_is_lit_again_when_its_map_file_changes(tmp_path, sphere):
    from ar_relight.pipeline.view import ViewOptions, ViewSession
    from ar_relight.pipeline.view_maps import view_source

    path = tmp_path / "room.exr"
    write_envmap(path, _lamp_map(64, 0))
    s = ViewSession(sphere, view_source(path), None, ViewOptions(size=(96, 72), samples=0))
    assert s.step() and s.version == 1 and s.lighting["reason"] == "start"
    first = s.last_frame.copy()
    assert not s.step()  # nothing changed: nothing drawn
    # The lamp moved to the other side (and the file's time with it).
    write_envmap(path, _lamp_map(64, 180))
    st = os.stat(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert s.step() and s.version == 2 and s.lighting["reason"] == "file changed"
    centre = (slice(30, 42), slice(42, 54))  # the object's middle
    assert np.abs(s.last_frame[centre].astype(int) - first[centre]).max() > 20
    # A rewrite that is no map: the last light is kept, and said.
    path.write_bytes(b"not an exr")
    assert not s.step() and s.version == 2
    assert "the last map is kept" in s.source.error and str(path) in s.source.error
    # Turning the view draws a new frame under the same light.
    before = s.last_frame.copy()
    run = {c.name: c for c in s.table}
    run["orbit"].run({"yaw": 90, "pitch": 10})
    assert s.step() and s.version == 2
    assert (s.last_frame != before).any()
    with pytest.raises(ParameterError, match="yaw"):
        run["orbit"].run({"yaw": 1e6})
    with pytest.raises(ParameterError, match="exposure"):
        run["exposure"].run(7)
    with pytest.raises(ParameterError, match="one light"):
        run["light"].run("other.exr")
    s.renderer.release()


def test_a_recording_offers_its_probe_sequences(tmp_path, sphere):
    if not (RECORDING / "manifest.json").is_file():
        pytest.skip("the bundled recording is not made (make recordings)")
    from ar_relight.pipeline.view import ViewOptions, ViewSession
    from ar_relight.pipeline.view_maps import view_source

    source = view_source(RECORDING)
    ids = [i for i, _ in source.choices]
    assert len(ids) >= 2
    s = ViewSession(sphere, source, None, ViewOptions(size=(64, 48), samples=0))
    assert s.step() and s.lighting["map"] == ids[0]
    first = s.map.env
    {c.name: c for c in s.table}["light"].run(ids[1])
    assert s.step() and s.version == 2 and s.lighting["map"] == ids[1]
    assert np.abs(s.map.env - first).max() > 0  # another light
    s.renderer.release()


def test_bad_env_is_refused(tmp_path):
    from ar_relight.pipeline.view_maps import view_source

    with pytest.raises(InputError, match="not a recording"):
        view_source(tmp_path)
    with pytest.raises(InputError, match=r"\.exr, \.hdr"):
        view_source(tmp_path / "room.png")
    with pytest.raises(InputError, match="not found"):
        view_source(tmp_path / "room.exr")


@pytest.mark.parametrize("args,words", [
    (["--size", "640"], ["--size", "'640'"]),
    (["--size", "10x10"], ["--size", "'10x10'"]),
    (["--duration", "0"], ["--duration", "0"]),
])
def test_the_command_refuses_bad_flags_in_one_line(tmp_path, args, words):
    env = tmp_path / "room.exr"
    write_envmap(env, _lamp_map(16, 0))
    r = subprocess.run([sys.executable, "-m", "ar_relight", "view", "sphere_cluster", str(env),
                        "--port", "0", *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    one_line_error(r, *words)


def test_a_broken_map_or_a_missing_mesh_is_refused_in_one_line(tmp_path):
    env = tmp_path / "room.exr"
    env.write_bytes(b"not an exr")
    r = subprocess.run([sys.executable, "-m", "ar_relight", "view", "sphere_cluster", str(env),
                        "--port", "0"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    one_line_error(r, str(env))
    write_envmap(env, _lamp_map(16, 0))
    r = subprocess.run([sys.executable, "-m", "ar_relight", "view", str(tmp_path / "no.glb"),
                        str(env), "--port", "0"], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    one_line_error(r, "no.glb", "not found")

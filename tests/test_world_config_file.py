"""World files (``make-recordings --config FILE``): the bundled worlds are files, TOML and JSON
say the same, every key is a real setting, and bad files are refused naming the key."""

import json
import subprocess
import sys
import tomllib
from dataclasses import fields

import numpy as np
import pytest

from ar_relight.core.errors import InputError
from ar_relight.world.config import WorldConfig
from ar_relight.world.config_file import (
    SCHEMA,
    WORLDS,
    config_from_dict,
    load_world,
    read_world_config,
)

from conftest import ROOT, one_line_error


def test_every_key_sets_a_real_setting():
    names = {f.name for f in fields(WorldConfig)}
    for section, keys in SCHEMA.items():
        for key, (name, _) in keys.items():
            assert name in names, (section, key, name)


@pytest.mark.parametrize("name", sorted(WORLDS))
def test_bundled_worlds_load_and_json_says_the_same(name, tmp_path):
    cfg = load_world(name)
    assert cfg.name.startswith("tabletop_") and len(cfg.lights) == 2
    data = tomllib.loads(WORLDS[name].read_text())
    path = tmp_path / "world.json"
    path.write_text(json.dumps(data))
    assert read_world_config(path) == cfg
    assert load_world(name, seed=99).seed == 99


def test_an_empty_file_is_the_defaults_and_keys_land_where_they_say(tmp_path):
    assert config_from_dict({}) == WorldConfig()
    cfg = config_from_dict({"session": {"frames": 60, "light_change_frame": 20,
                                        "truth_frames": 0},
                            "cameras": {"ar": {"gain": 3.0, "white_balance": [1.2, 1, 0.8]}},
                            "ar_exposure": {"steps": [{"frame": 30, "factor": 2.0}]},
                            "object": {"demo": "cup", "albedo": [0.5, 0.4, 0.3]}})
    assert (cfg.n_frames, cfg.change_frame, cfg.object_name) == (60, 20, "cup")
    assert cfg.ar_camera.sensor.gain == 3.0 and cfg.ar_camera.fx == WorldConfig().ar_camera.fx
    assert cfg.ar_exposure_steps == ((30, 2.0, False),)
    actual, reported = cfg.ar_exposures([0.1, 0.2])
    np.testing.assert_allclose(actual[[0, 19, 20, 29, 30, 59]], [0.1, 0.1, 0.2, 0.2, 0.4, 0.4])
    np.testing.assert_allclose(reported[[0, 30, 59]], [0.1, 0.2, 0.2])  # the step unsaid


@pytest.mark.parametrize("data, key", [
    ({"sesion": {}}, "sesion"),
    ({"session": {"frame": 10}}, "session.frame"),
    ({"cameras": {"ar": {"gian": 2.0}}}, "cameras.ar.gian"),
    ({"cameras": {"depth": {}}}, "cameras.depth"),
    ({"lights": [{"name": "a", "lamps": [{"centre_m": [1, 1, 1], "radius_m": 0.05,
                                          "radiance": [1, 1, 1], "colour": 2}]}]},
     "lights[0].lamps[0].colour"),
    ({"cameras": {"ar": {"gain": -2.0}}}, "cameras.ar.gain"),
    ({"cameras": {"probe": {"white_balance": [1.0, 0.0, 1.0]}}}, "cameras.probe.white_balance"),
    ({"session": {"frames": "many"}}, "session.frames"),
    ({"session": {"light_change_frame": 500}}, "session.light_change_frame"),
    ({"lights": [{"lamps": [{"centre_m": [0.1, -0.1, 0.02], "radius_m": 0.05,
                             "radiance": [1, 1, 1]}]}, {}]}, "lights[0].lamps[0].centre_m"),
    ({"lights": [{"lamps": [{"centre_m": [1, 1, 1], "radius_m": 0.05}]}, {}]},
     "lights[0].lamps[0].radiance"),
    ({"lights": [{}]}, "lights"),
    ({"probe": {"position_m": [0.0, 0.0, 9.0]}}, "probe.position_m"),
    ({"probe": {"in_manifest": "no"}}, "probe.in_manifest"),
    ({"object": {"mesh": "no_such_mesh.ply"}}, "object.mesh"),
    ({"ar_exposure": {"steps": [{"frame": 3, "factor": 0}]}}, "ar_exposure.steps"),
    ({"camera_path": {"radius_m": -1}}, "camera_path.radius_m"),
])
def test_a_bad_key_or_value_is_refused_naming_the_key(data, key):
    with pytest.raises(InputError, match=rf"key '{__import__('re').escape(key)}'"):
        config_from_dict(data, "w.toml")


@pytest.mark.parametrize("path", sorted((ROOT / "scripts" / "worlds").glob("*.toml")),
                         ids=lambda p: p.stem)
def test_the_worlds_not_bundled_load(path):
    """Every world file kept in the repository loads (its mesh where it names one in
    ../shared/data, else skipped)."""
    data = tomllib.loads(path.read_text())
    mesh = data.get("object", {}).get("mesh")
    if mesh is not None and not (path.parent / mesh).is_file():
        pytest.skip(f"{mesh} not here")
    cfg = read_world_config(path)
    assert cfg.settle_frame() < cfg.n_frames


def test_a_session_too_short_to_score_its_second_light_is_refused():
    """The second light is shown only once its probe sequence is complete (and rebuilt):
    a session that ends before then would have truth frames of the old light, or none."""
    ok = config_from_dict({"session": {"frames": 200, "light_change_frame": 60}})
    settle = ok.settle_frame()
    start, length = ok.probe_starts()[0][1], ok.probe_starts()[1]
    assert settle == int(np.ceil((start + length + 1.0) * ok.fps)) and settle < 200
    with pytest.raises(InputError, match=rf"key 'session.frames'.*frame {settle}.*got {settle}"):
        config_from_dict({"session": {"frames": settle, "light_change_frame": 60}}, "w.toml")
    # No truth frames, or one (before the change): nothing to score after it.
    config_from_dict({"session": {"frames": settle, "light_change_frame": 60,
                                  "truth_frames": 1}})


def test_files_that_are_not_world_files_are_refused_naming_the_file(tmp_path):
    bad = tmp_path / "w.toml"
    bad.write_text("name = \n")
    with pytest.raises(InputError, match=r"w\.toml: is not valid TOML"):
        read_world_config(bad)
    other = tmp_path / "w.yaml"
    other.write_text("name: x\n")
    with pytest.raises(InputError, match=r"expected a \.toml or \.json"):
        read_world_config(other)
    with pytest.raises(InputError, match=r"cannot be read"):
        read_world_config(tmp_path / "missing.toml")
    arr = tmp_path / "a.json"
    arr.write_text("[1, 2]")
    with pytest.raises(InputError, match=r"must hold a table"):
        read_world_config(arr)


def test_a_mesh_file_is_found_beside_the_world_file(tmp_path):
    import trimesh

    trimesh.creation.box((0.05, 0.05, 0.05)).export(tmp_path / "box.ply")
    (tmp_path / "w.toml").write_text('[object]\nmesh = "box.ply"\nalbedo = [0.3, 0.3, 0.3]\n')
    cfg = read_world_config(tmp_path / "w.toml")
    from ar_relight.world.generate import world_object

    mesh = world_object(cfg)
    assert len(mesh.faces) == 12 and mesh.albedo == (0.3, 0.3, 0.3)


def test_cli_refuses_a_bad_world_file_in_one_line(tmp_path):
    (tmp_path / "w.toml").write_text('[cameras.ar]\ngain = -3\n')
    r = subprocess.run([sys.executable, "-m", "ar_relight", "make-recordings", "--config",
                        str(tmp_path / "w.toml"), "--out", str(tmp_path / "rec")], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    one_line_error(r, "w.toml", "cameras.ar.gain", "-3")
    assert not (tmp_path / "rec").exists()
    r = subprocess.run([sys.executable, "-m", "ar_relight", "make-recordings", "--config",
                        str(tmp_path / "w.toml"), "--world", "second"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)
    one_line_error(r, "--config")


def test_every_key_is_documented():
    from ar_relight.world.config_file import BOARD_KEYS, CAMERA_KEYS, LAMP_KEYS

    doc = (ROOT / "docs" / "WORLD_CONFIG.md").read_text()
    keys = [k for sec in SCHEMA.values() for k in sec] + list(CAMERA_KEYS) + \
        list(LAMP_KEYS) + list(BOARD_KEYS) + [f"[{s}]" for s in SCHEMA if s]
    missing = [k for k in keys if f"`{k}`" not in doc]
    assert not missing, missing


def test_a_world_may_keep_its_probe_position_out_of_the_manifest():
    c = config_from_dict({"probe": {"position_m": [0.3, 0.1, 0.1], "in_manifest": False}},
                         "w.toml")
    assert c.probe_at == (0.3, 0.1, 0.1) and c.probe_in_manifest is False
    assert config_from_dict({}, "w.toml").probe_in_manifest is True

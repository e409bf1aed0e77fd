"""A stand-in world from a file: ``make-recordings --config FILE`` (TOML or JSON).

Every key of the file is in :data:`SCHEMA` (section → key → the :class:`WorldConfig` field it
sets and what it must be); a key left out keeps the field's default. An unknown key, a value
of the wrong kind, a missing mesh or an impossible value (a negative gain, a lamp inside the
table) is refused naming the file and the key. ``docs/WORLD_CONFIG.md`` documents the keys;
the bundled worlds are ``world/worlds/*.toml``.

Example::

    name = "my_world"
    [object]
    demo = "cup"
    at_m = [0.20, -0.06]
    [[lights]]
    name = "lamp"
    sky = [24.0, 30.0, 40.0]
    lamps = [{centre_m = [1.6, -1.5, 1.1], radius_m = 0.045, radiance = [5200, 4100, 2600]}]
"""

import json
import tomllib
from dataclasses import fields, replace
from pathlib import Path

import numpy as np

from ar_relight.core.board import BoardSpec
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.world.config import AR_CAMERA, PROBE_CAMERA, CameraSpec, WorldConfig
from ar_relight.world.room import Lamp, LightingState
from ar_relight.world.sensor import ResponseCurve, Sensor


def _num(v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise ValueError(f"must be a finite number, got {v!r}")
    return float(v)


def _pos(v):
    v = _num(v)
    if v <= 0:
        raise ValueError(f"must be positive, got {v!r}")
    return v


def _int(v):
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"must be a whole number, got {v!r}")
    return v


def _text(v):
    if not isinstance(v, str) or not v:
        raise ValueError(f"must be a non-empty string, got {v!r}")
    return v


def _vec(n=None, item=_num):
    def check(v):
        if not isinstance(v, (list, tuple)) or (n is not None and len(v) != n) or not v:
            raise ValueError(f"must be a list of {n or 'some'} numbers, got {v!r}")
        return tuple(item(x) for x in v)
    return check


def _steps(v):
    if not isinstance(v, list):
        raise ValueError(f"must be a list of {{frame, factor, announced}} tables, got {v!r}")
    out = []
    for s in v:
        if not isinstance(s, dict) or set(s) - {"frame", "factor", "announced"} or \
                not {"frame", "factor"} <= set(s):
            raise ValueError(f"each step is {{frame, factor, announced}}, got {s!r}")
        out.append((_int(s["frame"]), _pos(s["factor"]), bool(s.get("announced", False))))
    return tuple(out)


def _boolean(v):
    if not isinstance(v, bool):
        raise ValueError(f"must be true or false, got {v!r}")
    return v


# section -> key -> (WorldConfig field, check). Section "" is the file's top level.
SCHEMA = {
    "": {"name": ("name", _text), "seed": ("seed", _int)},
    "session": {"frames": ("n_frames", _int), "fps": ("fps", _pos),
                "light_change_frame": ("change_frame", _int),
                "truth_frames": ("n_composites", _int),
                "occluder_frames": ("occluder_frames", _vec(2, _int)),
                "away_frames": ("away_frames", _vec(2, _int)),
                "video_quality": ("video_quality", _int)},
    "object": {"demo": ("object_name", _text), "mesh": ("object_mesh", _text),
               "albedo": ("object_albedo", _vec(3, _pos)), "at_m": ("object_at", _vec(2)),
               "up": ("object_up", _text), "units": ("object_units", _text),
               "scale": ("object_scale", _pos), "fit_m": ("object_fit_m", _pos),
               "keep_origin": ("object_keep_origin", _boolean)},
    "table": {"albedo": ("table_albedo", _vec(3, _pos)), "board_white": ("board_white", _pos),
              "board_black": ("board_black", _pos)},
    "probe": {"position_m": ("probe_at", _vec(3)),
              "in_manifest": ("probe_in_manifest", _boolean),
              "yaw_steps": ("probe_yaw_steps", _int),
              "pitch_deg": ("probe_pitch_deg", _vec()),
              "exposures_s": ("probe_exposures_s", _vec(None, _pos)),
              "frame_interval_s": ("probe_frame_interval_s", _pos),
              "supersample": ("probe_supersample", _int)},
    "ar_exposure": {"fixed_s": ("ar_exposure_s", _pos),
                    "auto_target": ("ar_target_exposure", _pos),
                    "steps": ("ar_exposure_steps", _steps)},
    "truth": {"eye_m": ("truth_eye", _vec(3)), "spp": ("truth_spp", _int),
              "renders": ("truth_renders", _int), "shadow_spp": ("truth_shadow_spp", _int),
              "shadow_renders": ("truth_shadow_renders", _int),
              "max_depth": ("truth_max_depth", _int), "budget_spp": ("budget_spp", _int)},
    "render": {"spp": ("spp", _int), "max_depth": ("max_depth", _int),
               "render_scale": ("render_scale", _int), "env_height": ("env_height", _int),
               "env_supersample": ("env_supersample", _int),
               "board_px_per_m": ("board_px_per_m", _pos)},
    "calibration": {"ar_images": ("n_calibration_ar", _int),
                    "probe_images": ("n_calibration_probe", _int),
                    "ar_distance_m": ("calibration_distance_ar_m", _vec(2, _pos)),
                    "probe_distance_m": ("calibration_distance_probe_m", _vec(2, _pos)),
                    "response_exposures_s": ("response_exposures_s", _vec(None, _pos))},
}
# Sections whose keys are not WorldConfig fields: read by their own functions below.
CAMERA_KEYS = {"width": _int, "height": _int, "fx": _pos, "fy": _pos, "cx": _num, "cy": _num,
               "distortion": _vec(5), "gamma": _vec(3, _pos), "knee": _vec(3, _pos),
               "toe": _pos, "full_well_e": _pos, "read_noise_e": _num, "gain": _pos,
               "white_balance": _vec(3, _pos)}
LAMP_KEYS = {"centre_m": _vec(3), "radius_m": _pos, "radiance": _vec(3)}
LIGHT_KEYS = ("name", "sky", "lamps")
BOARD_KEYS = {"dictionary": _text, "squares_x": _int, "squares_y": _int,
              "square_length_m": _pos, "marker_length_m": _pos}
OTHER_SECTIONS = ("cameras", "lights", "board", "camera_path")
# A field's name in errors raised by WorldConfig itself -> the file's key for it.
_KEY_OF = {field: f"{sec}.{key}" if sec else key
           for sec, keys in SCHEMA.items() for key, (field, _) in keys.items()}
_KEY_OF.update(lights="lights", trajectory="camera_path")


# The bundled worlds by name (``make-recordings --world NAME``): each a world file.
WORLDS_DIR = Path(__file__).with_name("worlds")
WORLDS = {"default": WORLDS_DIR / "tabletop_default.toml",
          "second": WORLDS_DIR / "tabletop_cup.toml"}


def load_world(name, seed=None):
    """A bundled world by its name in :data:`WORLDS`, with another ``seed`` if given."""
    if name not in WORLDS:
        raise ParameterError("world", f"unknown world {name!r}; valid: {', '.join(WORLDS)}")
    config = read_world_config(WORLDS[name])
    return config if seed is None else replace(config, seed=int(seed))


def read_world_config(path):
    """The :class:`WorldConfig` a world file (``.toml`` or ``.json``) describes; errors name
    the file and the key (``InputError``)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise InputError(path, f"cannot be read ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise InputError(path, "is not UTF-8 text") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(text)
        elif path.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        else:
            raise InputError(path, f"expected a .toml or .json world file, got "
                                   f"'{path.suffix or 'no suffix'}'")
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as e:
        raise InputError(path, f"is not valid {path.suffix[1:].upper()}: "
                               f"{' '.join(str(e).split())}") from None
    if not isinstance(data, dict):
        raise InputError(path, f"must hold a table of settings, got {type(data).__name__}")
    return config_from_dict(data, path)


def config_from_dict(data, where="world file"):
    """A :class:`WorldConfig` from a world file's parsed content (see :data:`SCHEMA`)."""
    valid = set(SCHEMA[""]) | set(SCHEMA) - {""} | set(OTHER_SECTIONS)
    _no_unknown(where, "", data, valid)
    kw = {}
    for sec, keys in SCHEMA.items():
        table = data if sec == "" else data.get(sec, {})
        if sec and not isinstance(table, dict):
            raise InputError(where, f"key '{sec}': must be a table, got {table!r}")
        if sec:
            _no_unknown(where, sec, table, keys)
        for key, (name, check) in keys.items():
            if key in table:
                kw[name] = _checked(where, f"{sec}.{key}" if sec else key, check, table[key])
    if "mesh" in data.get("object", {}):
        mesh = Path(kw["object_mesh"])
        if not mesh.is_absolute() and isinstance(where, Path):
            kw["object_mesh"] = str(where.parent / mesh)
        if not Path(kw["object_mesh"]).is_file():
            raise InputError(where, f"key 'object.mesh': no such file {kw['object_mesh']}")
    cams = data.get("cameras", {})
    _no_unknown(where, "cameras", cams, ("ar", "probe"))
    for name, default in (("ar", AR_CAMERA), ("probe", PROBE_CAMERA)):
        if name in cams:
            kw[f"{name}_camera"] = _camera(where, name, cams[name], default)
    if "lights" in data:
        kw["lights"] = _lights(where, data["lights"])
    if "board" in data:
        kw["board"] = _board(where, data["board"])
    if "camera_path" in data:
        if not isinstance(data["camera_path"], dict):
            raise InputError(where, "key 'camera_path': must be a table")
        kw["trajectory"] = dict(data["camera_path"])
    try:
        config = replace(WorldConfig(), **kw) if kw else WorldConfig()
        config.check_scored()
        return config
    except ParameterError as e:
        field = str(e).split(":", 1)[0]
        base = field.split(".", 1)[0].split("[", 1)[0]
        key = _KEY_OF.get(base, base) + field[len(base):]
        raise InputError(where, f"key '{key}': {str(e).split(':', 1)[1].strip()}") from None


def _no_unknown(where, section, table, valid):
    unknown = sorted(set(table) - set(valid))
    if unknown:
        at = f"{section}." if section else ""
        raise InputError(where, f"unknown key '{at}{unknown[0]}'; valid in "
                                f"{section or 'the top level'}: {', '.join(sorted(valid))}")


def _checked(where, key, check, value):
    try:
        return check(value)
    except ValueError as e:
        raise InputError(where, f"key '{key}': {e}") from None


def _camera(where, name, table, default):
    if not isinstance(table, dict):
        raise InputError(where, f"key 'cameras.{name}': must be a table")
    _no_unknown(where, f"cameras.{name}", table, CAMERA_KEYS)
    v = {k: _checked(where, f"cameras.{name}.{k}", CAMERA_KEYS[k], x) for k, x in table.items()}
    s, r = default.sensor, default.sensor.response
    response = ResponseCurve(v.get("gamma", r.gamma), v.get("knee", r.knee), v.get("toe", r.toe))
    if v.get("read_noise_e", 0.0) < 0:
        raise InputError(where, f"key 'cameras.{name}.read_noise_e': must be >= 0, got "
                                f"{v['read_noise_e']}")
    try:
        sensor = Sensor(response, v.get("full_well_e", s.full_well_e),
                        v.get("read_noise_e", s.read_noise_e), v.get("gain", s.gain),
                        v.get("white_balance", s.white_balance))
    except ParameterError as e:
        field, why = str(e).split(":", 1)
        raise InputError(where, f"key 'cameras.{name}.{field}':{why}") from None
    geo = {f.name: v.get(f.name, getattr(default, f.name)) for f in fields(CameraSpec)
           if f.name in ("width", "height", "fx", "fy", "cx", "cy")}
    return CameraSpec(name, dist=v.get("distortion", default.dist), sensor=sensor, **geo)


def _lights(where, lights):
    if not isinstance(lights, list):
        raise InputError(where, "key 'lights': must be a list of [[lights]] tables")
    out = []
    for k, light in enumerate(lights):
        at = f"lights[{k}]"
        if not isinstance(light, dict):
            raise InputError(where, f"key '{at}': must be a table")
        _no_unknown(where, at, light, LIGHT_KEYS)
        name = _checked(where, f"{at}.name", _text, light.get("name", f"light_{k}"))
        sky = _checked(where, f"{at}.sky", _vec(3), light.get("sky", (24.0, 30.0, 40.0)))
        lamps = light.get("lamps", [])
        if not isinstance(lamps, list):
            raise InputError(where, f"key '{at}.lamps': must be a list of tables")
        made = []
        for j, lamp in enumerate(lamps):
            lat = f"{at}.lamps[{j}]"
            if not isinstance(lamp, dict):
                raise InputError(where, f"key '{lat}': must be a table")
            _no_unknown(where, lat, lamp, LAMP_KEYS)
            missing = sorted(set(LAMP_KEYS) - set(lamp))
            if missing:
                raise InputError(where, f"key '{lat}.{missing[0]}': missing")
            v = {key: _checked(where, f"{lat}.{key}", LAMP_KEYS[key], x)
                 for key, x in lamp.items()}
            made.append(Lamp(v["centre_m"], v["radius_m"], v["radiance"]))
        out.append(LightingState(name, tuple(made), sky))
    return tuple(out)


def _board(where, table):
    if not isinstance(table, dict):
        raise InputError(where, "key 'board': must be a table")
    _no_unknown(where, "board", table, BOARD_KEYS)
    v = {k: _checked(where, f"board.{k}", BOARD_KEYS[k], x) for k, x in table.items()}
    d = WorldConfig.__dataclass_fields__["board"].default
    return BoardSpec("charuco", v.get("dictionary", d.dictionary),
                     v.get("squares_x", d.squares_x), v.get("squares_y", d.squares_y),
                     v.get("square_length_m", d.square_length_m),
                     v.get("marker_length_m", d.marker_length_m))

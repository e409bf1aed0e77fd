"""The AR camera's path around the table: a hand-held orbit with shake, a stretch where it
swings away from the board, and an occluder (a hand-sized box) crossing the board."""

import numpy as np

from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param
from ar_relight.world.geometry import look_at

# The orbit's settings, read from ``WorldConfig.trajectory`` by name; the defaults are the
# default recording's path. Angles in degrees or radians as named, lengths in metres; the
# shakes are scales of smooth noise (radians for angles).
PATH_PARAMS = (
    Param("azimuth_start_deg", -125.0, "azimuth of the first frame about the board's centre "
          "(0 along +X, towards +Y)", float),
    Param("azimuth_span_deg", 95.0, "azimuth travelled over the session (negative: the other "
          "way round)", float),
    Param("elevation_deg", 48.0, "mean elevation above the table", float, lo=5.0, hi=85.0),
    Param("elevation_swing_deg", 10.0, "amplitude of the elevation's one slow swing", float,
          lo=0.0, hi=40.0),
    Param("radius_m", 0.5, "mean distance from the board's centre", float, lo=0.05,
          lo_open=True),
    Param("radius_swing_m", 0.04, "amplitude of the distance's one and a half swings", float,
          lo=0.0),
    Param("azimuth_shake", 0.03, "hand shake of the azimuth (rad)", float, lo=0.0),
    Param("elevation_shake", 0.02, "hand shake of the elevation (rad)", float, lo=0.0),
    Param("radius_shake_m", 0.008, "hand shake of the distance", float, lo=0.0),
    Param("roll_shake", 0.04, "hand shake of the roll (rad)", float, lo=0.0),
    Param("target_shake_m", 0.008, "wander of the point looked at, in x and y", float, lo=0.0),
    Param("away_dx_m", 0.27, "x offset of the point looked at during the swing away", float),
    Param("away_dy_m", 0.15, "y offset of the point looked at during the swing away", float),
)
_BY_NAME = {p.name: p for p in PATH_PARAMS}


def path_settings(trajectory):
    """Every path setting: ``trajectory`` (dict name -> value, may be empty) checked against
    :data:`PATH_PARAMS` and completed with their defaults; an unknown name is refused with
    ``ParameterError("trajectory")``."""
    unknown = sorted(set(trajectory) - set(_BY_NAME))
    if unknown:
        raise ParameterError("trajectory", f"unknown setting(s) {', '.join(unknown)}; known: "
                                           f"{', '.join(_BY_NAME)}")
    return {name: p.check(trajectory.get(name, p.default), f"trajectory.{name}")
            for name, p in _BY_NAME.items()}


def _smooth_noise(rng, n, k=4, scale=1.0):
    t = np.arange(n) / max(n - 1, 1)
    out = np.zeros(n)
    for j in range(1, k + 1):
        out += rng.normal(0, 1) * np.sin(2 * np.pi * (j * 1.3 * t + rng.random())) / j
    return scale * out


def ar_trajectory(config, rng):
    """T_cam_world (n_frames, 4, 4) float64 for the AR camera: an orbit about the board's
    centre shaped by ``config.trajectory`` (see :data:`PATH_PARAMS`)."""
    p = path_settings(config.trajectory)
    n = config.n_frames
    bw, bh = config.board.size_m
    centre = np.array([bw / 2, -bh / 2, 0.0])
    s = np.arange(n) / max(n - 1, 1)
    # The draws keep their order (azimuth, elevation, radius, roll, target x, y): a seed
    # gives the same path whatever the settings' values.
    azim = (np.radians(p["azimuth_start_deg"] + p["azimuth_span_deg"] * s)
            + _smooth_noise(rng, n, scale=p["azimuth_shake"]))
    elev = (np.radians(p["elevation_deg"] + p["elevation_swing_deg"] * np.sin(2 * np.pi * s))
            + _smooth_noise(rng, n, scale=p["elevation_shake"]))
    radius = (p["radius_m"] + p["radius_swing_m"] * np.sin(3 * np.pi * s)
              + _smooth_noise(rng, n, scale=p["radius_shake_m"]))
    roll = _smooth_noise(rng, n, scale=p["roll_shake"])
    target = centre + np.stack([_smooth_noise(rng, n, scale=p["target_shake_m"]),
                                _smooth_noise(rng, n, scale=p["target_shake_m"]),
                                np.zeros(n)], -1)
    a0, a1 = config.away_frames
    if a1 > a0:  # swing the view away so the board leaves the frame partly, then comes back
        k = np.arange(n)
        ramp = np.clip(np.minimum(k - a0, a1 - k) / max((a1 - a0) / 3, 1), 0, 1)
        target = target + ramp[:, None] * np.array([p["away_dx_m"], p["away_dy_m"], 0.0])
    poses = np.empty((n, 4, 4))
    for i in range(n):
        eye = centre + radius[i] * np.array([np.cos(elev[i]) * np.cos(azim[i]),
                                             np.cos(elev[i]) * np.sin(azim[i]),
                                             np.sin(elev[i])])
        poses[i] = look_at(eye, target[i], roll[i])
    return poses


def occluder_boxes(config):
    """Per frame: None, or (centre (3,), half-size (3,)) of the occluding box, metres."""
    bw, bh = config.board.size_m
    o0, o1 = config.occluder_frames
    boxes = []
    for i in range(config.n_frames):
        if o0 <= i < o1:
            f = (i - o0) / max(o1 - o0 - 1, 1)
            centre = np.array([-0.05 + f * (bw + 0.1), -bh * 0.45, 0.07])
            boxes.append((centre, np.array([0.04, 0.09, 0.02])))
        else:
            boxes.append(None)
    return boxes

"""A procedural indoor room as an HDR environment map seen from a point above the table.

The room is a box around the table (which is at the origin, its top at z = 0): diffuse walls,
floor and ceiling lit by small spherical lamps and a window of bright sky. Wall radiance is
albedo / pi times the irradiance from the lamps (inverse square, cosine), from the window
(integrated over its area) and a constant share for interreflection, so lamps are 10^3 to 10^5
times brighter than the walls, as real ones are.

The map is seen from an ``eye`` (world frame, metres; the origin by default): rays from the
eye meet the lamp spheres and the box, so a lamp near the table changes direction and size
between the probe's position and the object's (parallax).
"""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.equirect import pixel_directions, uv_to_direction
from ar_relight.core.errors import ParameterError
from ar_relight.core.validate import check_array

# Room box (metres, world frame): the table top is z = 0, the floor 0.75 m below.
ROOM_MIN = np.array([-2.6, -2.1, -0.75])
ROOM_MAX = np.array([2.4, 2.3, 2.05])
WINDOW = {"wall_y": ROOM_MAX[1], "x": (-1.3, 0.5), "z": (0.05, 1.45)}
AMBIENT_SHARE = 0.25


@dataclass(frozen=True)
class Lamp:
    """A spherical lamp: centre (m, world), radius (m), RGB radiance (relative units)."""

    centre: tuple
    radius: float
    radiance: tuple

    @property
    def intensity(self):
        """Radiant intensity (radiance x projected area), per channel."""
        return np.asarray(self.radiance) * np.pi * self.radius**2


@dataclass(frozen=True)
class LightingState:
    """One lighting condition of the room."""

    name: str
    lamps: tuple
    sky_radiance: tuple = (24.0, 30.0, 40.0)

    def to_dict(self):
        return {"name": self.name, "sky_radiance": list(self.sky_radiance),
                "lamps": [{"centre": list(lp.centre), "radius_m": lp.radius,
                           "radiance": list(lp.radiance)} for lp in self.lamps]}


def default_states():
    """Lamp on the left; then that lamp off and another lamp on at the other side."""
    warm = (5200.0, 4100.0, 2600.0)
    return (
        LightingState("lamp_left", (Lamp((1.6, -1.5, 1.1), 0.045, warm),)),
        LightingState("lamp_right", (Lamp((-1.9, 1.2, 0.9), 0.04, (4600.0, 4300.0, 3700.0)),
                                     Lamp((0.9, 1.6, 1.7), 0.03, warm))),
    )


def _albedo(surface, p):
    """Diffuse albedo (n, 3) of the room surfaces at points p (n, 3)."""
    a = np.empty((len(p), 3))
    walls = np.array([[0.62, 0.58, 0.52], [0.55, 0.6, 0.62], [0.64, 0.6, 0.55],
                      [0.5, 0.52, 0.56]])
    for k in range(4):
        a[surface == k] = walls[k]
    floor = surface == 4
    plank = np.floor(p[floor, 0] / 0.18)
    grain = 0.85 + 0.15 * np.sin(plank * 12.9898) ** 2
    a[floor] = np.array([0.42, 0.3, 0.2]) * grain[:, None]
    a[surface == 5] = [0.8, 0.8, 0.8]
    # A door (dark wood) on the -x wall and a picture on the -y wall give the walls structure.
    door = (surface == 0) & (np.abs(p[:, 1] - 0.9) < 0.45) & (p[:, 2] < 1.3)
    a[door] = [0.25, 0.16, 0.1]
    pic = (surface == 2) & (np.abs(p[:, 0] + 0.4) < 0.5) & (np.abs(p[:, 2] - 0.8) < 0.35)
    a[pic] = np.array([0.2, 0.35, 0.6]) * (1 + 0.5 * (np.sin(p[pic, 0] * 30) > 0))[:, None]
    return a


_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1.0]])


def _hit_box(d, eye):
    """Distance and surface id (0: -x, 1: +x, 2: -y, 3: +y, 4: floor, 5: ceiling) of rays
    from ``eye`` (3,) along unit directions d (n, 3)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.where(d > 0, (ROOM_MAX - eye) / d,
                          np.where(d < 0, (ROOM_MIN - eye) / d, np.inf))
    axis = np.argmin(t_axis, axis=1)
    t = t_axis[np.arange(len(d)), axis]
    sign_pos = d[np.arange(len(d)), axis] > 0
    surface = np.select([axis == 0, axis == 1, axis == 2],
                        [np.where(sign_pos, 1, 0), np.where(sign_pos, 3, 2),
                         np.where(sign_pos, 5, 4)])
    return t, surface


def _window_samples(n=6):
    xs = np.linspace(*WINDOW["x"], n + 1)
    zs = np.linspace(*WINDOW["z"], n + 1)
    xc, zc = (xs[:-1] + xs[1:]) / 2, (zs[:-1] + zs[1:]) / 2
    x, z = np.meshgrid(xc, zc)
    pts = np.stack([x.ravel(), np.full(x.size, WINDOW["wall_y"]), z.ravel()], -1)
    area = (xs[1] - xs[0]) * (zs[1] - zs[0])
    return pts, area


def _in_window(p, surface):
    return ((surface == 3) & (p[:, 0] > WINDOW["x"][0]) & (p[:, 0] < WINDOW["x"][1])
            & (p[:, 2] > WINDOW["z"][0]) & (p[:, 2] < WINDOW["z"][1]))


def _sky(state, d, p):
    """Sky seen through the window, with dark mullions (window frame bars)."""
    elev = np.clip(d[:, 2], -0.2, 1.0)
    sky = np.asarray(state.sky_radiance) * (0.7 + 0.6 * elev)[:, None]
    xm = (WINDOW["x"][0] + WINDOW["x"][1]) / 2
    zm = (WINDOW["z"][0] + WINDOW["z"][1]) / 2
    bar = (np.abs(p[:, 0] - xm) < 0.03) | (np.abs(p[:, 2] - zm) < 0.03)
    sky[bar] = 0.05
    return sky


_ORIGIN = np.zeros(3)


def _surface(d, eye=_ORIGIN):
    """Hit point (n, 3), surface id (n,) and inward normal (n, 3) of rays from ``eye``."""
    t, surface = _hit_box(d, eye)
    return eye + d * t[:, None], surface, _NORMALS[surface]


def _irradiance(state, p, normal):
    """Irradiance (n, 3) at wall points from the lamps and the window (no occlusion: the
    room is convex and the lamps are small)."""
    e = np.zeros((len(p), 3))
    for lamp in state.lamps:
        v = np.asarray(lamp.centre) - p
        r2 = np.einsum("ij,ij->i", v, v)
        cos = np.clip(np.einsum("ij,ij->i", v, normal) / np.sqrt(r2), 0, None)
        e += (cos / r2)[:, None] * lamp.intensity
    w_pts, w_area = _window_samples()
    sky_at = np.asarray(state.sky_radiance)
    for q in w_pts:
        v = q - p
        r2 = np.maximum(np.einsum("ij,ij->i", v, v), 1e-6)
        r = np.sqrt(r2)
        cos_p = np.clip(np.einsum("ij,ij->i", v, normal) / r, 0, None)
        cos_q = np.clip(-v[:, 1] / r, 0, None)  # window normal is -y, into the room
        e += (cos_p * cos_q * w_area / r2)[:, None] * sky_at
    return e


def ambient_irradiance(state):
    """The interreflection term: a share of the room's mean direct irradiance, (3,)."""
    p, _, normal = _surface(pixel_directions(32).reshape(-1, 3))
    return AMBIENT_SHARE * _irradiance(state, p, normal).mean(axis=0)


def _radiance(state, d, ambient, eye=_ORIGIN):
    """Radiance (n, 3) along unit directions d (n, 3) from ``eye`` (3,)."""
    p, surface, normal = _surface(d, eye)
    rad = _albedo(surface, p) / np.pi * (_irradiance(state, p, normal) + ambient)
    win = _in_window(p, surface)
    rad[win] = _sky(state, d[win], p[win])
    for lamp in state.lamps:  # lamps are spheres in front of the walls
        c = np.asarray(lamp.centre) - eye
        b = d @ c
        hit = (b**2 - (c @ c - lamp.radius**2) > 0) & (b > 0)
        rad[hit] = lamp.radiance
    return rad


def check_lamp(lamp, what="lamp"):
    """Refuse (``ParameterError(what)``) a lamp that is not a sphere of positive size and
    non-negative finite radiance inside the room, clear of the table top (z = 0 over
    ``TABLE_EXTENT_M``) and above it."""
    from ar_relight.world.tabletop import TABLE_EXTENT_M

    c = check_array(f"{what}.centre_m", np.asarray(lamp.centre, float), (3,), finite=True)
    r = float(lamp.radius)
    rad = np.asarray(lamp.radiance, float)
    if not (np.isfinite(r) and r > 0):
        raise ParameterError(f"{what}.radius_m", f"must be a positive length, got {r!r}")
    if rad.shape != (3,) or not np.all(np.isfinite(rad)) or np.any(rad < 0):
        raise ParameterError(f"{what}.radiance", f"must be 3 finite numbers >= 0, got "
                                                 f"{rad.tolist()}")
    if np.any(c - r <= ROOM_MIN) or np.any(c + r >= ROOM_MAX):
        raise ParameterError(f"{what}.centre_m", f"{tuple(c.tolist())} m (radius {r} m) does not "
                                               f"fit inside the room {tuple(ROOM_MIN.tolist())}"
                                               f"..{tuple(ROOM_MAX.tolist())}")
    (x0, x1), (y0, y1) = TABLE_EXTENT_M
    if c[2] - r <= 0 and x0 - r < c[0] < x1 + r and y0 - r < c[1] < y1 + r:
        raise ParameterError(f"{what}.centre_m", f"{tuple(c.tolist())} m (radius {r} m) lies in "
                                               f"or under the table (its top is z = 0 over x "
                                               f"{x0}..{x1}, y {y0}..{y1} m)")


def check_eye(eye, state, what="eye"):
    """``eye`` (3,) metres world frame as float64, or the origin for None: refused with
    ``ParameterError(what)`` outside the room or inside one of ``state``'s lamps."""
    if eye is None:
        return _ORIGIN
    e = check_array(what, np.asarray(eye, float), (3,), finite=True)
    if np.any(e <= ROOM_MIN) or np.any(e >= ROOM_MAX):
        raise ParameterError(what, f"{tuple(e.tolist())} m lies outside the room "
                                    f"{tuple(ROOM_MIN.tolist())}..{tuple(ROOM_MAX.tolist())}")
    for lamp in state.lamps:
        if np.linalg.norm(e - np.asarray(lamp.centre)) <= lamp.radius:
            raise ParameterError(what, f"{tuple(e.tolist())} m lies inside the lamp at "
                                        f"{lamp.centre} (radius {lamp.radius} m)")
    return e


def render_room(state, height, supersample=4, chunk=1 << 18, eye=(0.0, 0.0, 0.0)):
    """The room's environment map seen from ``eye``: (height, 2 height, 3) float32,
    scene-linear, world-frame directions.

    ``eye`` is a point (3,) in metres, world frame, inside the room (None: the origin). Each
    pixel is the solid-angle-weighted mean radiance over its footprint, estimated with
    ``supersample`` x ``supersample`` stratified sub-samples (deterministic), so a lamp keeps
    its power whatever its size in pixels. The walls' lighting (and the interreflection share)
    does not depend on the eye; only what each ray meets does.
    """
    eye = check_eye(eye, state)
    w = 2 * height
    s = supersample
    ambient = ambient_irradiance(state)
    offs = (np.arange(s) + 0.5) / s
    out = np.zeros((height, w, 3), np.float64)
    jj, ii = np.meshgrid(np.arange(w), np.arange(height))
    for o_v in offs:
        vv = (ii + o_v) / height
        weight = np.sin(np.pi * vv)
        for o_u in offs:
            d = uv_to_direction((jj + o_u) / w, vv).reshape(-1, 3)
            rad = np.concatenate([_radiance(state, d[k:k + chunk], ambient, eye)
                                  for k in range(0, len(d), chunk)])
            out += rad.reshape(height, w, 3) * weight[..., None]
    norm = np.zeros((height, 1))
    for o_v in offs:
        norm += np.sin(np.pi * (np.arange(height)[:, None] + o_v) / height) * s
    return (out / norm[..., None]).astype(np.float32)

"""The map seen from the object, made from the map the probe saw from beside it.

A probe captures the room from where it stands; the object stands elsewhere. Light from a lamp
2 m away reaches an object 0.2 m from the probe from a few degrees off, and nearer or farther:
the lamp covers a different solid angle, so the object receives a few per cent more or less of
its light (measured on the second recorded world: irradiance 6.6-7.4 % RMS off over normals).

Convention
----------
The room is a sphere of radius ``room_radius`` (m) centred on the probe: every pixel of the
probe's map is radiance leaving the point of that sphere in its direction. The map at the
target is read back through the sphere: for each direction ``d`` from the target ``o``, the
ray ``o + t d`` meets the sphere at ``X``, and the radiance is the probe map's at
``(X - p) / |X - p|``. Radiance is kept along a ray, so a lamp the target is nearer to covers
more pixels at the same radiance and gives more light, as it should. Positions are metres in
the world frame (the board's, Z up), maps are (H, 2H, 3) float32, equirectangular in the same
frame. Each output pixel averages ``SUPERSAMPLE``² bilinear lookups.

The warp depends on the positions and the map's size only, so it is computed once per size,
as a sparse matrix from the probe's pixels to the target's, and each map then costs one
product (0.8 ms at 128 rows here, ``bench composite``).

The sphere is a proxy: a room's walls and lamps are not all at one distance. On the second
recorded world (a 5 x 4.4 x 2.8 m room, lamps 1.9-2.3 m from the table, the probe 0.2 m from
the cup), the proxy at 2 m leaves the irradiance over 300 upper normals 1.9-2.3 % RMS from
the map rendered at the cup (mean 0.4-0.6 %), against 6.6-7.4 % (2.0-4.9 %) as seen. The
distance matters less than the move: a sphere of 1.5, 3 or 5 m leaves 4.7, 2.0 or 4.0 % in
the worse light state, one of 1 m 11.5 % (``bench composite``, BENCHMARKS.md).
"""

import logging

import numpy as np
import scipy.sparse as sp

from ar_relight.core.equirect import bilinear_taps, check_envmap, uv_to_direction
from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param

log = logging.getLogger(__name__)

# A table in a room some 4-5 m across under a 2.5-3 m ceiling: walls and lamps ~1.5-2.5 m
# from the table.
ROOM_RADIUS = Param("room_radius", 2.0, "distance in metres from the probe to the room's "
                    "walls and lamps, for moving its map to the object (a sphere around the "
                    "probe)", kind=float, lo=0.0, lo_open=True, metavar="M")
SUPERSAMPLE = 2
# Offsets below this share of the radius move no direction by more than ~0.06 degrees and no
# lamp's light by more than ~0.2 %: the map is used as seen.
NEGLIGIBLE = 1e-3


def check_position(value, name):
    """(3,) float64 metres from 3 finite numbers, or ParameterError naming ``name``."""
    try:
        p = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError(name, f"must be 3 numbers (x, y, z metres), got {value!r}") \
            from None
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ParameterError(name, f"must be 3 finite numbers (x, y, z metres), got {value!r}")
    return p


class Parallax:
    """Moves maps from the probe's position to a target's.

    Parameters
    ----------
    probe_m, target_m : (3,) float, metres, world frame.
    room_radius : metres, :data:`ROOM_RADIUS`; the target must lie inside the sphere.
    supersample : lookups per output pixel edge.
    """

    def __init__(self, probe_m, target_m, room_radius=ROOM_RADIUS.default,
                 supersample=SUPERSAMPLE):
        self.probe_m = check_position(probe_m, "probe_at")
        self.target_m = check_position(target_m, "target")
        self.room_radius = ROOM_RADIUS.check(room_radius)
        self.supersample = int(supersample)
        self.offset_m = self.target_m - self.probe_m
        self.distance_m = float(np.linalg.norm(self.offset_m))
        if self.distance_m >= self.room_radius:
            raise ParameterError("room_radius", f"the object is {self.distance_m:.3f} m from "
                                                f"the probe, not inside a room of radius "
                                                f"{self.room_radius:g} m around it")
        self._warps = {}

    def _warp(self, h):
        """(h·2h, h·2h) float32 CSR: each target pixel's weights over the probe's pixels."""
        w, s = 2 * h, self.supersample
        u = (np.arange(w * s) + 0.5) / (w * s)
        v = (np.arange(h * s) + 0.5) / (h * s)
        d = uv_to_direction(u[None, :], v[:, None]).reshape(-1, 3)  # (h s · w s, 3)
        q = self.offset_m
        b = d @ q
        t = -b + np.sqrt(b * b - (q @ q - self.room_radius**2))  # > 0: q is inside
        x = q + t[:, None] * d
        idx, wts = bilinear_taps(h, x / np.linalg.norm(x, axis=1, keepdims=True))
        # The output pixel of each lookup (row-major sub-samples); repeated taps are summed.
        iy, ix = np.divmod(np.arange(len(d)), w * s)
        pixel = np.repeat((iy // s) * w + ix // s, 4)
        return sp.csr_matrix(((wts / s**2).ravel().astype(np.float32),
                              (pixel, idx.ravel())), shape=(h * w, h * w))

    def __call__(self, env):
        """``env`` (H, 2H, 3) float32 seen from the probe → the same map seen from the
        target, (H, 2H, 3) float32."""
        env = check_envmap(env)
        h, w = env.shape[:2]
        warp = self._warps.get(h)
        if warp is None:
            warp = self._warps[h] = self._warp(h)
        return (warp @ env.reshape(-1, 3)).reshape(h, w, 3)


def parallax_for(probe_m, target_m, room_radius=ROOM_RADIUS.default, what="the object"):
    """A :class:`Parallax` from ``probe_m`` to ``target_m``, or None (logged) when the probe
    position is unknown (None: the map is taken as seen from the target) or the offset is
    negligible against the room."""
    room_radius = ROOM_RADIUS.check(room_radius)
    if probe_m is None:
        log.info("parallax skipped: no probe position given: the map is used as if "
                 "captured at %s", what)
        return None
    p = Parallax(probe_m, target_m, room_radius)
    if p.distance_m < NEGLIGIBLE * room_radius:
        log.info("parallax skipped: the probe stands %.4f m from %s (under %.0e of the "
                 "room's %g m)", p.distance_m, what, NEGLIGIBLE, room_radius)
        return None
    log.info("parallax: the probe's map moved %.3f m to %s (offset %s m, room radius %g m)",
             p.distance_m, what, np.round(p.offset_m, 3).tolist(), room_radius)
    return p

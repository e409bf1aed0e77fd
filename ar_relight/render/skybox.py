"""The object inside its map: the map drawn behind the object as a skybox, and the frame a
screen shows (exposure, sRGB, 8 bits), for ``ar-relight view``.

Convention
----------
A pinhole camera (``K`` (3, 3), no distortion) at the origin of its map (a skybox has no
parallax): the pixel ``(x, y)`` (OpenCV centres at integers) sees the map along
``R_world_cam @ K^-1 [x, y, 1]``, bilinear (:func:`ar_relight.core.equirect.sample_bilinear`,
the NumPy reference of :func:`frame_kernel`). The object's premultiplied radiance goes over
it: ``obj + (1 - alpha) · sky``; the frame is ``min(scale · that, 1)`` sRGB-encoded
(IEC 61966-2-1) to 8 bits through a table of :data:`ENCODE_BINS` linear steps (at most a
quarter of a level from the exact curve, where its slope is steepest, at black).
"""

import math

import numpy as np

from ar_relight.core.base_colour import linear_to_srgb
from ar_relight.core.camera import pixel_rays
from ar_relight.core.equirect import check_envmap, pixel_solid_angles, sample_bilinear
from ar_relight.core.numba_cache import numba
from ar_relight.core.validate import check_array

nb = numba()  # before any decorator: the cache locator is chosen when a kernel is made

ENCODE_BINS = 16384  # 12.92 × 255 / 16384 = 0.2 of a level per bin at black
# The display's exposure: the map's log-average luminance (solid-angle weighted) goes to
# this linear value (Reinhard's key of a normal scene), times 2^EV.
KEY = 0.18
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def _encode_table():
    x = (np.arange(ENCODE_BINS) + 0.5) / ENCODE_BINS
    return np.round(np.clip(linear_to_srgb(x), 0, 1) * 255).astype(np.uint8)


def exposure_scale(env, ev=0.0):
    """The display scale of a map (H, 2H, 3) float32: :data:`KEY` over its solid-angle
    weighted log-average luminance, times ``2 ** ev``; 1 for a black map.

    >>> round(exposure_scale(np.full((8, 16, 3), 0.36, np.float32)), 6)
    0.5
    """
    env = check_envmap(env)
    lum = np.maximum(env.astype(np.float64) @ LUMINANCE, 0.0)
    w = pixel_solid_angles(env.shape[0])
    lit = lum > 0
    if not lit.any():
        return 2.0 ** ev
    mean = math.exp(float(np.sum(w[lit] * np.log(lum[lit])) / np.sum(w[lit])))
    return KEY / mean * 2.0 ** ev


@nb.njit(nogil=True, parallel=True, cache=True)
def frame_kernel(env, rays, R, obj, alpha, scale, table, out):
    """The displayed frame: ``out`` (H, W, 3) uint8 from env (h, 2h, 3) float32, rays
    (H, W, 3) float32 camera frame, R (3, 3) float32 R_world_cam, obj (H, W, 3) float32
    premultiplied radiance, alpha (H, W) float32, scale float32, table (bins,) uint8."""
    h, w = env.shape[0], env.shape[1]
    bins = table.shape[0]
    for y in nb.prange(rays.shape[0]):
        for x in range(rays.shape[1]):
            d0 = R[0, 0] * rays[y, x, 0] + R[0, 1] * rays[y, x, 1] + R[0, 2] * rays[y, x, 2]
            d1 = R[1, 0] * rays[y, x, 0] + R[1, 1] * rays[y, x, 1] + R[1, 2] * rays[y, x, 2]
            d2 = R[2, 0] * rays[y, x, 0] + R[2, 1] * rays[y, x, 1] + R[2, 2] * rays[y, x, 2]
            n = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            u = math.atan2(d1, d0) / (2.0 * math.pi)
            u -= math.floor(u)
            v = math.acos(min(max(d2 / n, -1.0), 1.0)) / math.pi
            fxp = u * w - 0.5
            fyp = min(max(v * h - 0.5, 0.0), h - 1.0)
            x0f = math.floor(fxp)
            y0f = min(math.floor(fyp), h - 2.0) if h > 1 else 0.0
            fx, fy = fxp - x0f, fyp - y0f
            x0 = int(x0f) % w
            x1 = (x0 + 1) % w
            y0 = int(y0f)
            y1 = min(y0 + 1, h - 1)
            a = alpha[y, x]
            for c in range(3):
                top = env[y0, x0, c] * (1.0 - fx) + env[y0, x1, c] * fx
                bot = env[y1, x0, c] * (1.0 - fx) + env[y1, x1, c] * fx
                sky = top * (1.0 - fy) + bot * fy
                lin = (obj[y, x, c] + (1.0 - a) * sky) * scale
                q = int(min(max(lin, 0.0), 1.0) * bins)
                out[y, x, c] = table[min(q, bins - 1)]


class Skybox:
    """A pinhole view of a map with an object over it, as a screen shows it.

    Parameters
    ----------
    K : (3, 3) array_like, the pinhole's intrinsics, pixels.
    width, height : int, the frame's size.

    Examples
    --------
    >>> sky = Skybox([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]], 64, 48)
    >>> env = np.full((16, 32, 3), 0.5, np.float32)
    >>> frame = sky.frame(env, np.eye(4), np.zeros((48, 64, 3), np.float32),
    ...                   np.zeros((48, 64), np.float32), 1.0)
    >>> frame.shape, int(frame[0, 0, 0])  # sRGB of 0.5
    ((48, 64, 3), 188)
    """

    def __init__(self, K, width, height):
        self.K = check_array("K", K, (3, 3), finite=True).astype(np.float64)
        self.width, self.height = int(width), int(height)
        self.rays = pixel_rays(self.K, np.zeros(5), self.width, self.height).astype(np.float32)
        self._table = _encode_table()

    def _shapes(self, obj, alpha):
        obj = check_array("obj", obj, (self.height, self.width, 3), finite=True)
        alpha = check_array("alpha", alpha, (self.height, self.width), finite=True)
        return np.ascontiguousarray(obj, np.float32), np.ascontiguousarray(alpha, np.float32)

    def frame(self, env, T_cam_world, obj, alpha, scale, out=None):
        """The displayed frame (height, width, 3) uint8 RGB: the map ``env`` (h, 2h, 3)
        float32 seen from the pose ``T_cam_world`` (4, 4) (its rotation; a skybox has no
        position), the object's premultiplied radiance ``obj`` (height, width, 3) float32 and
        coverage ``alpha`` (height, width) over it, times ``scale``, sRGB-encoded."""
        env = np.ascontiguousarray(check_envmap(env), np.float32)
        T = check_array("T_cam_world", T_cam_world, (4, 4), finite=True)
        obj, alpha = self._shapes(obj, alpha)
        out = np.empty((self.height, self.width, 3), np.uint8) if out is None else out
        R = np.ascontiguousarray(np.asarray(T, np.float64)[:3, :3].T, np.float32)
        frame_kernel(env, self.rays, R, obj, alpha, np.float32(scale), self._table, out)
        return out

    def frame_reference(self, env, T_cam_world, obj, alpha, scale):
        """:meth:`frame` in NumPy, float64, the exact sRGB curve (the kernel's reference)."""
        obj, alpha = self._shapes(obj, alpha)
        R = np.asarray(T_cam_world, np.float64)[:3, :3].T
        d = self.rays.astype(np.float64) @ R.T
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        sky = sample_bilinear(env, d).astype(np.float64)
        lin = (obj + (1.0 - alpha[..., None]) * sky) * scale
        return np.round(linear_to_srgb(np.clip(lin, 0, 1)) * 255).astype(np.uint8)

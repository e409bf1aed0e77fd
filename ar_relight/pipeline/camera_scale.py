"""The per-channel scale from the probe's radiance units to the AR camera's, from what both
cameras see, re-estimated as the session runs.

Each camera's response is scaled at its own clip point (``capture.response``), so a probe
map and an AR frame agree on radiance only if the two sensors clip at the same radiance x
exposure time; real cameras differ by factors of 2-10 in sensitivity and by several per cent
between channels (white balance), and a webcam may change its exposure without saying so.
The object is shaded in the probe's units; the compositor multiplies its radiance by this
scale (``render.composite``) so it lands in the AR camera's.

Convention
----------
``scale`` (3,) float32: AR radiance (levels through the AR response, divided by the frame's
reported exposure) per unit of the probe map's radiance, per channel.

Modes (:data:`MODES`, ``--camera-scale``):

- ``table`` (default): points on the table around the board, a ring ``RING_M`` outside its
  edge (world frame, z = 0; :func:`shared_points`), seen by the AR camera (projected with its
  calibration and the frame's pose, 3 x 3 pixels, no level clipped or near black, the pixels
  alike) and by the probe in its map's lower hemisphere (its own map before the parallax,
  looked up from its position; only points at least ``MIN_DEPRESSION_DEG`` below its horizon,
  where a few pixels alike around them). A diffuse surface sends the same radiance to both:
  per channel the median over points of the ratio, AR / probe.
- ``grey:R``: the same points are a surface of known reflectance R (a grey card, a table
  whose albedo is known): ``scale = pi L_AR / (R E_up)`` with ``E_up`` the probe map's
  irradiance of an up-facing point. For a probe that does not see the table.
- ``none``: 1 (each camera's units as its response gives them: both must clip alike).
- ``R,G,B``: a fixed scale.

A frame's estimate is taken when at least ``MIN_POINTS`` points are read and their log
ratios agree (median absolute deviation at most ``MAX_SPREAD``); the scale is the per-channel
median of the last ``WINDOW`` frames' estimates since the probe's map last changed (a new map
starts the window again), so a step of the AR camera's exposure or white balance is followed
within ``WINDOW`` frames and a single odd frame is not. An estimate more than ``MAX_JUMP``
times off the current scale under the same map is implausible: said in one line (once per run
of them) and dropped, the last good scale kept. Its uncertainty is ``1.4826 MAD / sqrt(n)``
of the log ratios (relative, per channel). No estimate yet: the scale is 1, said so.
"""

import logging
import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.core.equirect import pixel_directions, pixel_solid_angles, sample_bilinear
from ar_relight.core.errors import ParameterError

log = logging.getLogger(__name__)

MODES = ("table", "grey:R", "none", "R,G,B")
DEFAULT_MODE = "table"
# The ring of shared points: from RING_M[0] to RING_M[1] outside the board's edge, on a grid of
# RING_STEP_M (metres).
RING_M = (0.02, 0.12)
RING_STEP_M = 0.01
# The probe reads a point only this far below its horizon (a texel then spans at most about
# 1/sin of this along the table) and where its map is alike within NEIGHBOUR_ALIKE at points
# NEIGHBOUR_M away on either side.
MIN_DEPRESSION_DEG = 10.0
NEIGHBOUR_M = 0.01
NEIGHBOUR_ALIKE = 0.08
# AR levels used: no channel clipped or near black (quantisation); the 3 x 3 pixels alike
# within AR_ALIKE (no edge, no hand's border).
AR_LEVELS = (8, 247)
AR_ALIKE = 0.08
MIN_POINTS = 20
MAX_SPREAD = 0.08  # median absolute deviation of the log ratios, per channel
WINDOW = 5
MAX_JUMP = 4.0
SCALE_RANGE = (1e-4, 1e4)


@dataclass(frozen=True)
class ScaleMode:
    """A parsed ``--camera-scale``: ``kind`` one of table / grey / none / fixed; ``value`` the
    reflectance (grey) or (3,) scale (fixed)."""

    kind: str
    value: object = None

    def __str__(self):
        if self.kind == "grey":
            return f"grey:{self.value:g}"
        if self.kind == "fixed":
            return ",".join(f"{v:g}" for v in self.value)
        return self.kind


def parse_mode(text, what="camera_scale"):
    """A :class:`ScaleMode` from ``table``, ``none``, ``grey:R`` (0 < R <= 1) or ``R,G,B``
    (positive); anything else refused naming ``what`` and the value."""
    if isinstance(text, ScaleMode):
        return text
    t = str(text).strip().lower()
    if t in ("table", "none"):
        return ScaleMode(t)
    try:
        if t.startswith("grey:") or t.startswith("gray:"):
            r = float(t.split(":", 1)[1])
            if math.isfinite(r) and 0 < r <= 1:
                return ScaleMode("grey", r)
        else:
            v = tuple(float(x) for x in t.split(","))
            if len(v) == 3 and all(math.isfinite(x) and x > 0 for x in v):
                return ScaleMode("fixed", v)
    except ValueError:
        pass
    raise ParameterError(what, f"expected table, none, grey:R (0 < R <= 1) or three positive "
                               f"numbers R,G,B, got {text!r}")


def shared_points(board):
    """(N, 3) float64 world points on the table in the ring ``RING_M`` around ``board``'s
    rectangle (x in [0, W], y in [-H, 0], z = 0), on a ``RING_STEP_M`` grid."""
    bw, bh = board.size_m
    lo, hi = RING_M
    x = np.arange(-hi, bw + hi + 1e-9, RING_STEP_M)
    y = np.arange(-bh - hi, hi + 1e-9, RING_STEP_M)
    X, Y = np.meshgrid(x, y)
    dx = np.maximum.reduce([-X, np.zeros_like(X), X - bw])
    dy = np.maximum.reduce([-bh - Y, np.zeros_like(Y), Y])
    d = np.hypot(dx, dy)
    keep = (d >= lo) & (d <= hi)
    return np.stack([X[keep], Y[keep], np.zeros(keep.sum())], axis=1)


def up_irradiance(env):
    """(3,) float64 irradiance of an up-facing point from the map's upper hemisphere."""
    h = env.shape[0]
    w = np.clip(pixel_directions(h)[..., 2], 0, None) * pixel_solid_angles(h)
    return np.tensordot(w, env.astype(np.float64), axes=([0, 1], [0, 1]))


def probe_radiance(env, probe_m, points):
    """(N, 3) float64 radiance of world ``points`` (N, 3) in the probe's own map ``env``
    (H, 2H, 3) float32 seen from ``probe_m`` (3,) metres; NaN where the probe sees a point
    too near its horizon or not alike its neighbours."""
    probe = np.asarray(probe_m, np.float64)
    out = np.full((len(points), 3), np.nan)
    v = points - probe
    dist = np.linalg.norm(v, axis=1)
    depression = np.degrees(np.arcsin(np.clip(-v[:, 2] / np.maximum(dist, 1e-12), -1, 1)))
    ok = depression >= MIN_DEPRESSION_DEG
    if not ok.any():
        return out
    p = points[ok]
    looks = [p] + [p + np.array(o) for o in ((NEIGHBOUR_M, 0, 0), (-NEIGHBOUR_M, 0, 0),
                                            (0, NEIGHBOUR_M, 0), (0, -NEIGHBOUR_M, 0))]
    vals = []
    for q in looks:
        d = q - probe
        vals.append(sample_bilinear(env, d / np.linalg.norm(d, axis=1, keepdims=True))
                    .astype(np.float64))
    vals = np.stack(vals)  # (5, K, 3)
    centre = vals[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        alike = np.all(np.abs(vals / centre - 1) <= NEIGHBOUR_ALIKE, axis=(0, 2)) & \
            np.all(centre > 0, axis=1)
    idx = np.flatnonzero(ok)[alike]
    out[idx] = centre[alike]
    return out


def ar_radiance(rgb, exposure_s, T_cam_world, calibration, radiometry, points):
    """(N, 3) float64 radiance (AR units) of world ``points`` in the AR frame ``rgb`` (H, W, 3)
    uint8 taken at ``exposure_s`` from pose ``T_cam_world``: the mean of 3 x 3 pixels; NaN
    where not in view, a level outside ``AR_LEVELS`` or the pixels not alike."""
    h, w = rgb.shape[:2]
    out = np.full((len(points), 3), np.nan)
    z = points @ T_cam_world[2, :3] + T_cam_world[2, 3]
    px, _ = cv2.projectPoints(points, cv2.Rodrigues(T_cam_world[:3, :3])[0], T_cam_world[:3, 3],
                              calibration.camera_matrix, calibration.dist_coeffs)
    px = np.rint(px.reshape(-1, 2))
    ok = (z > 0) & np.all(np.isfinite(px), axis=1) & (px[:, 0] >= 1) & (px[:, 0] < w - 1) & \
        (px[:, 1] >= 1) & (px[:, 1] < h - 1)
    if not ok.any():
        return out
    px = px[ok].astype(np.int64)
    d = np.arange(-1, 2)
    levels = rgb[px[:, 1, None, None] + d[None, :, None], px[:, 0, None, None] + d[None, None, :]]
    good = np.all((levels >= AR_LEVELS[0]) & (levels <= AR_LEVELS[1]), axis=(1, 2, 3))
    rad = radiometry.to_radiance(levels, exposure_s).astype(np.float64)  # (K, 3, 3, 3)
    mean = rad.mean(axis=(1, 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        good &= np.all(np.abs(rad / mean[:, None, None] - 1) <= AR_ALIKE, axis=(1, 2, 3))
    idx = np.flatnonzero(ok)[good]
    out[idx] = mean[good]
    return out


@dataclass(frozen=True)
class ScaleEstimate:
    """The scale shown on a frame: ``scale`` (3,) float32; ``sigma`` (3,) relative
    uncertainty (NaN when not estimated); ``points`` read on the frame; ``status`` (estimated
    / kept / fixed / none / waiting) and ``note`` saying why."""

    scale: np.ndarray
    sigma: np.ndarray
    points: int
    status: str
    note: str = ""


class CameraScale:
    """The probe → AR scale of one session (see the module docstring).

    Parameters
    ----------
    mode : ScaleMode or its text. board : BoardSpec. calibration : the AR camera's
    CameraCalibration. radiometry : its render.radiometry.CameraRadiometry. probe_m : (3,)
    metres where the probe stands, world frame, or None (unknown: the ``table`` mode cannot
    match its map with the table, says so and keeps 1).
    """

    def __init__(self, mode, board, calibration, radiometry, probe_m=None):
        self.mode = parse_mode(mode)
        self.calibration, self.radiometry = calibration, radiometry
        self.probe_m = None if probe_m is None else np.asarray(probe_m, np.float64)
        self.points = shared_points(board)
        self.scale = np.ones(3, np.float32)
        self.sigma = np.full(3, np.nan, np.float32)
        self.estimated = False
        self._window, self._map_id, self._probe = [], None, None
        self._warned = set()  # the kinds of refusal said since the last estimate taken
        self.map_ms = []  # the probe side's time at each new map (ms)
        self.source = self._source()
        if self.mode.kind == "fixed":
            self.scale = np.asarray(self.mode.value, np.float32)
        if self.mode.kind == "table" and self.probe_m is None:
            log.warning("camera scale: the probe's position is unknown, so its map cannot be "
                        "matched with the table; the scale stays 1 (give --probe-at, or "
                        "--camera-scale grey:R with the table's reflectance)")
        log.info("camera scale: %s", self.source)

    def _source(self):
        n = len(self.points)
        k = self.mode.kind
        if k == "table":
            return (f"the table around the board ({n} points {RING_M[0] * 100:g}-"
                    f"{RING_M[1] * 100:g} cm outside its edge) seen by both cameras")
        if k == "grey":
            return (f"the table around the board as a reflectance {self.mode.value:g} "
                    f"({n} points) under the probe map's irradiance")
        if k == "fixed":
            return f"fixed {self.mode}"
        return "none: each camera's units as its response gives them"

    def set_map(self, env, key):
        """The probe's own map ``env`` (H, 2H, 3) float32 (before any parallax) of the lighting
        ``key`` shown from now on: the probe's side of the ratio, and a new window."""
        if key == self._map_id or self.mode.kind in ("none", "fixed"):
            return
        t0 = time.perf_counter()
        self._map_id, self._window = key, []
        if self.mode.kind == "table":
            self._probe = (probe_radiance(env, self.probe_m, self.points)
                           if self.probe_m is not None else None)
        else:
            e_up = up_irradiance(env)
            self._probe = np.repeat((self.mode.value / np.pi * e_up)[None], len(self.points),
                                    axis=0)
        self.map_ms.append((time.perf_counter() - t0) * 1e3)

    def update(self, rgb, exposure_s, T_cam_world):
        """The scale to composite this frame with (a :class:`ScaleEstimate`), from the frame
        ``rgb`` (H, W, 3) uint8 at ``exposure_s`` seen from ``T_cam_world`` (None: not
        tracked, the last scale kept)."""
        k = self.mode.kind
        if k in ("none", "fixed"):
            return ScaleEstimate(self.scale, self.sigma, 0, k)
        if self._probe is None or T_cam_world is None:
            return self._kept(0, "no map or no pose yet" if self._probe is None else
                              "frame not tracked", None)
        ar = ar_radiance(rgb, exposure_s, T_cam_world, self.calibration, self.radiometry,
                         self.points)
        good = np.all(np.isfinite(ar) & np.isfinite(self._probe), axis=1)
        n = int(good.sum())
        if n < MIN_POINTS:
            return self._kept(n, f"{n} shared points read (at least {MIN_POINTS} needed: the "
                                 f"table around the board out of view, clipped or black?)",
                              "points")
        with np.errstate(divide="ignore", invalid="ignore"):
            lr = np.log(ar[good] / self._probe[good])
        med = np.median(lr, axis=0)
        mad = np.median(np.abs(lr - med), axis=0)
        if np.any(mad > MAX_SPREAD) or not np.all(np.isfinite(med)):
            return self._kept(n, f"the {n} shared points disagree (spread "
                                 f"{', '.join(f'{v:.0%}' for v in mad)} > {MAX_SPREAD:.0%})",
                              "disagree")
        est = np.exp(med)
        if np.any(est < SCALE_RANGE[0]) or np.any(est > SCALE_RANGE[1]) or (
                self.estimated and self._window and
                np.any(np.abs(np.log(est / self.scale)) > math.log(MAX_JUMP))):
            return self._kept(n, f"estimate {_rgb(est)} is implausible against "
                                 f"{_rgb(self.scale)} (more than {MAX_JUMP:g}x off)",
                              "implausible")
        self._window = (self._window + [est])[-WINDOW:]
        self.scale = np.median(np.stack(self._window), axis=0).astype(np.float32)
        self.sigma = (1.4826 * mad / math.sqrt(n)).astype(np.float32)
        if not self.estimated:
            log.info("camera scale: first estimate %s (+-%s) from %d points", _rgb(self.scale),
                     _rgb(self.sigma * 100, "%"), n)
        self.estimated = True
        self._warned.clear()
        return ScaleEstimate(self.scale, self.sigma, n, "estimated")

    def _kept(self, n, why, kind):
        """The last scale, and ``why`` said once per ``kind`` of refusal (None: not said) until
        an estimate is taken again."""
        if kind is not None and kind not in self._warned:
            log.warning("camera scale: %s; %s", why, f"the last good scale {_rgb(self.scale)} "
                        "is kept" if self.estimated else "the scale stays 1 until one is found")
            self._warned.add(kind)
        return ScaleEstimate(self.scale, self.sigma, n, "kept" if self.estimated else "waiting",
                             why)


def _rgb(v, unit=""):
    return "/".join(f"{float(x):.3g}{unit}" for x in v)

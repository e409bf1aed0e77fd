"""A simulated UVC probe camera: a drop-in for ``cv2.VideoCapture`` with a real device's quirks.

What it reproduces (each one something ``capture.device`` has to cope with):

- **Real-time pacing**: frames come at ``fps`` on the injected ``clock``; ``read`` blocks
  until the next frame is due (``clock.sleep`` when the clock has one, else ``time.sleep``).
  An exposure longer than the frame period lengthens the period, as UVC cameras do. Frames
  the reader was too late for are gone (the newest frame is delivered, never a queue).
- **Exposure latency**: a new exposure (or exposure mode) takes effect after a random
  ``settle`` = 2..4 frames (seeded); until then frames keep the old exposure while the
  driver already reads the new value back.
- **Driver units** of the backend chosen (``getBackendName``): V4L2's
  ``exposure_time_absolute`` in integer 100 us units and ``V4L2_CID_EXPOSURE_AUTO`` values
  (1 manual, 3 aperture priority; others refused); DirectShow's and Media Foundation's
  integer log2 seconds with OpenCV's auto-exposure convention (0.25 manual, 0.75 auto);
  DirectShow reads the auto-exposure mode back as -1 (unknown), as its drivers often do;
  AVFOUNDATION refuses both properties (OpenCV has no manual exposure there).
  Values are clamped to the device's range (``exposure_range_s``), as drivers clamp.
- **Auto exposure that sticks** (``auto_exposure_sticks=True``): the driver accepts manual
  mode and any exposure, reads them back, and keeps exposing automatically (mean linear
  level 0.18) — only the frames show it.
- **Mains flicker**: the flickering part of the light (pixels of the map brighter than
  ``lamp_threshold`` times its median luminance, or an explicit ``flicker_map``) is
  modulated by ``1 + flicker * cos(2 pi * 2 mains * t)``, integrated over each frame's
  exposure window, so an exposure of a whole number of half mains periods sees none.
- **Sensor**: shot (Poisson) and read noise and the response curve of
  ``world.sensor.Sensor`` (default: the stand-in probe camera's), 8-bit frames, BGR out.
- **Lens**: ``rays`` (h, w, 3) or (h, w, k, 3) world unit directions, k sub-pixel rays
  averaged per pixel; NaN rays read black (outside an image circle). The radiance image is
  computed once per scene map (bilinear lookups), so a frame costs a multiply-add, the
  noise and the response.

Every frame delivered is logged in ``records`` (:class:`FrameRecord`: index, end time,
exposure, mode), the truth tests compare a capture against.
"""

import collections
import functools
import time
from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.core.camera import pixel_rays, rig_rotation
from ar_relight.core.equirect import REC709_LUMINANCE, bilinear_taps, check_envmap
from ar_relight.core.validate import check_array

BACKENDS = ("V4L2", "DSHOW", "MSMF", "AVFOUNDATION")
_V4L2_UNIT_S = 1e-4
# Shot noise is drawn exactly (Poisson, by a table of its inverse distribution) below this
# mean and as its normal limit above (skew 1/sqrt(mean) <= 0.32 there).
_POISSON_BELOW = 10.0
_POISSON_MEANS = 32   # table rows per electron of mean (each row a bin's centre)
_POISSON_U = 4096     # table columns: the uniform variate in steps of 1/4096
_AUTO_TARGET = 0.18  # mean linear exposure (of full well) the simulated auto exposure aims at


@dataclass(frozen=True)
class FrameRecord:
    """The truth about one delivered frame: ``index`` (frames since open, dropped ones
    counted), ``t_end_s`` (clock time the exposure ended), ``exposure_s`` (what the sensor
    integrated), ``auto`` (exposed by auto exposure), ``flicker_gain`` (mean gain of the
    flickering light over the exposure window)."""

    index: int
    t_end_s: float
    exposure_s: float
    auto: bool
    flicker_gain: float


class FakeClock:
    """A clock for tests: ``clock()`` reads it, ``clock.sleep(dt)`` advances it at once."""

    def __init__(self, t0=0.0):
        self.t = float(t0)

    def __call__(self):
        return self.t

    def sleep(self, dt):
        self.t += max(float(dt), 0.0)


def lens_rays(K, dist, width, height, R_world_cam=None, supersample=2):
    """World directions of an OpenCV (pinhole + distortion) camera's sub-pixel rays.

    Parameters
    ----------
    K : (3, 3) intrinsics, pixels; dist : OpenCV distortion coefficients.
    R_world_cam : (3, 3) camera axes in world coordinates (``core.camera.rig_rotation``);
        identity when None.
    supersample : s, rays per pixel side.

    Returns
    -------
    (height, width, s*s, 3) float64 unit directions, world frame.
    """
    s = int(supersample)
    r = pixel_rays(np.asarray(K, float), dist, width, height, s)  # (h s, w s, 3)
    if R_world_cam is not None:
        r = r @ np.asarray(R_world_cam, float).T
    return (r.reshape(height, s, width, s, 3).transpose(0, 2, 1, 3, 4)
            .reshape(height, width, s * s, 3))


def calibration_rays(calibration, yaw_deg=0.0, pitch_deg=0.0, supersample=2):
    """:func:`lens_rays` of a ``core.calibration.CameraCalibration`` (its size must be known)
    on the probe rig at (yaw, pitch) degrees."""
    return lens_rays(calibration.camera_matrix, calibration.dist_coeffs, calibration.width,
                     calibration.height, rig_rotation(yaw_deg, pitch_deg), supersample)


def _bilinear_taps(h, rays, valid):
    """The four (flat pixel index, weight) taps of ``sample_bilinear`` on an (h, 2h) map
    for each ray (weights 0 for invalid rays): (N, 4) int64 and (N, 4) float32."""
    idx, wt = bilinear_taps(h, rays)
    return idx, (wt * valid[:, None]).astype(np.float32)


@functools.cache
def _poisson_table():
    """(rows, _POISSON_U) uint8: the Poisson quantile of u = (j + 1/2) / _POISSON_U at mean
    (i + 1/2) / _POISSON_MEANS, for means below :data:`_POISSON_BELOW`."""
    lam = (np.arange(int(_POISSON_BELOW * _POISSON_MEANS)) + 0.5) / _POISSON_MEANS
    k = np.arange(64)
    log_pmf = k[None, :] * np.log(lam[:, None]) - lam[:, None] - np.cumsum(
        np.log(np.maximum(k, 1)))[None, :]
    cdf = np.cumsum(np.exp(log_pmf), axis=1)
    u = (np.arange(_POISSON_U) + 0.5) / _POISSON_U
    return np.stack([np.searchsorted(c, u) for c in cdf]).astype(np.uint8)


def _level_lut(thresholds):
    """Per channel, the level at the lower edge of each of B bins over [0, 1] of linear
    exposure, B a power of two finer than the closest thresholds, so a bin holds at most
    one: level = lut[bin] + (x >= threshold[lut[bin]]) is the threshold search's answer."""
    gap = float(np.diff(thresholds, axis=1).min())
    bins = 1 << int(np.clip(np.ceil(np.log2(2.0 / max(gap, 1e-9))), 12, 22))
    edges = np.arange(bins + 1, dtype=np.float64) / bins
    lut = np.stack([np.searchsorted(th, edges, side="right") for th in thresholds])
    padded = np.concatenate([thresholds, np.full((3, 1), np.inf, np.float32)], axis=1)
    return bins, lut.astype(np.uint8), np.ascontiguousarray(padded)


def _luminance(img):
    return img @ REC709_LUMINANCE.astype(img.dtype)


class SimulatedCamera:
    """A probe camera in a simulated room (see the module's description).

    Parameters
    ----------
    scene : (H, 2H, 3) float32 env map (internal equirect convention), or a callable
        ``t -> map`` of the clock time (re-sampled only when it returns another array).
    rays : (h, w, 3) or (h, w, k, 3) world unit directions (NaN: black).
    backend : one of :data:`BACKENDS`.
    fps : nominal frame rate.
    seed : seeds the settle delays and the sensor noise.
    settle : (lo, hi) frames (inclusive) before a new exposure shows in the frames.
    auto_exposure_sticks : the driver accepts manual exposure but keeps auto exposure.
    flicker : modulation depth of the flickering light (0: none).
    mains_hz : mains frequency; the light flickers at twice it.
    noise : shot and read noise (False: the noise-free expectation, rounded).
    clock : callable returning seconds; ``clock.sleep`` used for waiting if present.
    sensor : ``world.sensor.Sensor`` (default: the stand-in probe camera's).
    exposure_range_s : (min, max) the driver clamps exposure times to.
    lamp_threshold : flickering light = map pixels above this times the median luminance.
    flicker_map : explicit flickering part of a fixed ``scene`` (same shape, <= scene).
    wb_lockable : whether the driver lets automatic white balance be turned off.
    """

    def __init__(self, scene, rays, backend="V4L2", fps=30.0, seed=0, settle=(2, 4),
                 auto_exposure_sticks=False, flicker=0.2, mains_hz=50, noise=True,
                 clock=time.monotonic, sensor=None, exposure_range_s=(1e-4, 0.5),
                 lamp_threshold=100.0, flicker_map=None, wb_lockable=True):
        if backend not in BACKENDS:
            raise ValueError(f"backend: one of {', '.join(BACKENDS)}, got {backend!r}")
        rays = np.asarray(rays, np.float64)
        if rays.ndim == 3:
            rays = rays[:, :, None, :]
        check_array("rays", rays, (None, None, None, 3))
        if sensor is None:
            from ar_relight.world.config import PROBE_CAMERA

            sensor = PROBE_CAMERA.sensor
        self.backend, self.fps, self.sensor = backend, float(fps), sensor
        self.height, self.width, k = rays.shape[:3]
        valid = np.all(np.isfinite(rays), axis=-1)  # (h, w, k)
        self._rays = np.where(valid[..., None], rays, 0.0).reshape(-1, 3)
        self._valid = valid.reshape(-1).astype(np.float32)
        self._k = k
        self.settle, self.sticks = tuple(settle), bool(auto_exposure_sticks)
        self.flicker, self.mains_hz, self.noise = float(flicker), float(mains_hz), bool(noise)
        self.clock = clock
        self._sleep = getattr(clock, "sleep", time.sleep)
        self.range_s = (float(exposure_range_s[0]), float(exposure_range_s[1]))
        self.lamp_threshold, self.wb_lockable = float(lamp_threshold), bool(wb_lockable)
        self._rng = np.random.default_rng([seed, 0])
        self._noise_rng = np.random.default_rng([seed, 1])
        self._scene, self._flicker_map = scene, flicker_map
        self._cached_env, self._rest, self._lamp = None, None, None
        self._taps = None
        self._auto, self._exposure = True, 0.01   # requested state (what the driver reads back)
        self._wb_auto = True
        self._schedule = [(0, True, 0.01)]       # (first frame index, auto, exposure_s)
        self._k_next, self._t_next = 0, None
        self._opened = True
        self._grabbed = None
        y = (np.arange(255, dtype=np.float64)[:, None] + 0.5) / 255.0
        self._thresholds = np.ascontiguousarray(
            sensor.response.inverse(np.repeat(y, 3, axis=1)).T.astype(np.float32))
        self._bins, self._lut, self._padded = _level_lut(self._thresholds)
        self.records = collections.deque(maxlen=4096)
        self.last = None

    # --- the scene ------------------------------------------------------------------------
    def switch(self, env, flicker_map=None):
        """Change the room's light at once (a lamp switched): the next frame shows ``env``."""
        self._scene, self._flicker_map, self._cached_env = env, flicker_map, None

    def radiance(self, t=None):
        """The lens's view of the scene now: (h, w, 3) float32 radiance, flicker-free
        (steady + flickering parts at their mean). The truth a merged bracket is
        compared against."""
        rest, lamp = self._parts(self.clock() if t is None else t)
        return rest + lamp

    def _parts(self, t):
        env = self._scene(t) if callable(self._scene) else self._scene
        if env is not self._cached_env:
            env = check_envmap(env)
            if self._flicker_map is not None:
                lamp_env = check_envmap(self._flicker_map)
            else:
                lum = _luminance(env)
                lamp_env = np.where((lum > self.lamp_threshold * np.median(lum))[..., None],
                                    env, 0.0).astype(np.float32)
            self._rest = self._view(env - lamp_env)
            self._lamp = self._view(lamp_env)
            self._cached_env = env
        return self._rest, self._lamp

    def _view(self, env):
        """The lens's radiance image of ``env``: ``core.equirect.sample_bilinear``'s lookup
        with its (pixel, weight) taps computed once per map height, so a new map costs one
        gather."""
        h = env.shape[0]
        if self._taps is None or self._taps[0] != h:
            self._taps = (h, *_bilinear_taps(h, self._rays, self._valid))
        _, idx, w = self._taps
        rad = np.einsum("nk,nkc->nc", w, env.reshape(-1, 3)[idx])
        return rad.reshape(self.height, self.width, self._k, 3).mean(axis=2)

    # --- timing and exposure --------------------------------------------------------------
    def _state(self, k):
        for first, auto, t in reversed(self._schedule):
            if first <= k:
                return auto, t
        return self._schedule[0][1:]

    def _period(self, exposure_s):
        return max(1.0 / self.fps, exposure_s)

    def _auto_exposure(self, rad):
        lum = float(np.mean(_luminance(rad)))
        t = _AUTO_TARGET / max(lum, 1e-12)
        return float(np.clip(t, *self.range_s))

    def _request(self, auto=None, exposure_s=None):
        if auto is not None:
            self._auto = auto
        if exposure_s is not None:
            self._exposure = float(np.clip(exposure_s, *self.range_s))
        delay = int(self._rng.integers(self.settle[0], self.settle[1] + 1))
        first = self._k_next + delay
        self._schedule = [s for s in self._schedule if s[0] < first]
        self._schedule.append((first, self._auto or self.sticks, self._exposure))

    def _flicker_gain(self, t_end, exposure_s):
        if self.flicker == 0.0:
            return 1.0
        w = 2 * np.pi * 2 * self.mains_hz
        return 1.0 + self.flicker * (np.sin(w * t_end) - np.sin(w * (t_end - exposure_s))) / (
            w * exposure_s)

    def _expose(self, rad, t):
        """The sensor's frame (``world.sensor.Sensor.expose``'s model), fast enough for real
        time, in float32: shot noise Poisson below :data:`_POISSON_BELOW` electrons (a
        table of its quantiles) and its normal limit above, read noise normal, then the
        response quantised by thresholds: level z where f(x) crosses (z - 1/2) / 255,
        exactly Sensor's rounding (found through a table of bins holding at most one)."""
        fw = self.sensor.full_well_e
        mean = np.clip(rad * np.float32(t * fw), 0.0, np.float32(2.0 * fw))
        e = mean
        if self.noise:
            rng, rn = self._noise_rng, np.float32(self.sensor.read_noise_e)
            z = rng.standard_normal(mean.shape, np.float32)
            e = mean + np.sqrt(mean + rn * rn) * z
            low = mean < _POISSON_BELOW
            if low.any():
                m = mean[low]
                row = (m * _POISSON_MEANS).astype(np.int32)
                col = (rng.random(m.size, np.float32) * _POISSON_U).astype(np.int32)
                e[low] = _poisson_table()[row, np.minimum(col, _POISSON_U - 1)] + rn * z[low]
        x = e * np.float32(1.0 / fw)
        idx = np.clip(x * np.float32(self._bins), 0, self._bins).astype(np.int32)
        out = np.empty(x.shape, np.uint8)
        for c in range(3):
            zc = self._lut[c][idx[..., c]]
            out[..., c] = zc + (x[..., c] >= self._padded[c][zc])
        return out

    # --- cv2.VideoCapture's interface -----------------------------------------------------
    def isOpened(self):  # OpenCV's name
        return self._opened

    def getBackendName(self):  # OpenCV's name
        return self.backend

    def release(self):
        self._opened = False

    def grab(self):
        """Wait for the next frame (dropping those the reader was too late for) and take it."""
        if not self._opened:
            return False
        now = self.clock()
        if self._t_next is None:
            self._t_next = now + 1.0 / self.fps
        while True:  # frames already over before now are gone: skip to the newest due
            auto, t = self._state(self._k_next)
            nxt = self._t_next + self._period(self._state(self._k_next + 1)[1])
            if nxt > now:
                break
            self._k_next += 1
            self._t_next = nxt
        if now < self._t_next:
            self._sleep(self._t_next - now)
        auto, t = self._state(self._k_next)
        self._grabbed = (self._k_next, self._t_next, auto, t)
        self._k_next += 1
        self._t_next += self._period(self._state(self._k_next)[1])
        return True

    def retrieve(self):
        """The grabbed frame: (True, (h, w, 3) uint8 BGR)."""
        if self._grabbed is None:
            return False, None
        k, t_end, auto, t = self._grabbed
        rest, lamp = self._parts(t_end)
        if auto:
            t = self._auto_exposure(rest + lamp)
        gain = self._flicker_gain(t_end, t)
        rad = rest + lamp * np.float32(gain)
        rgb = self._expose(rad, t)
        self.last = FrameRecord(k, t_end, t, auto, float(gain))
        self.records.append(self.last)
        self._grabbed = None
        return True, np.ascontiguousarray(rgb[..., ::-1])

    def read(self):
        if not self.grab():
            return False, None
        return self.retrieve()

    def set(self, prop, value):
        """Set a property in the backend's driver units; False where the driver refuses."""
        value = float(value)
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE:
            if self.backend == "V4L2":
                modes = {1.0: False, 3.0: True}  # V4L2_EXPOSURE_MANUAL, _APERTURE_PRIORITY
            elif self.backend in ("DSHOW", "MSMF"):
                modes = {0.25: False, 0.75: True}
            else:
                return False
            if value not in modes:
                return False
            self._request(auto=modes[value])
            return True
        if prop == cv2.CAP_PROP_EXPOSURE:
            if self.backend == "V4L2":
                t = round(value) * _V4L2_UNIT_S
            elif self.backend in ("DSHOW", "MSMF"):
                t = 2.0 ** round(value)
            else:
                return False
            lo, hi = self.range_s
            t = float(np.clip(t, lo, hi))
            if self.backend == "V4L2":  # the range is whole units too
                t = round(t / _V4L2_UNIT_S) * _V4L2_UNIT_S
            else:
                t = 2.0 ** float(np.clip(round(np.log2(t)), np.ceil(np.log2(lo)),
                                         np.floor(np.log2(hi))))
            # DirectShow turns auto exposure off when an exposure is set (OpenCV #17019).
            self._request(auto=False if self.backend == "DSHOW" else None, exposure_s=t)
            return True
        if prop == cv2.CAP_PROP_AUTO_WB:
            if not self.wb_lockable or self.backend == "AVFOUNDATION":
                return False
            self._wb_auto = value != 0.0
            return True
        return False

    def get(self, prop):
        """A property in driver units (0 where the backend does not know it, as OpenCV)."""
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            return float(self.width)
        if prop == cv2.CAP_PROP_FRAME_HEIGHT:
            return float(self.height)
        if prop == cv2.CAP_PROP_FPS:
            return self.fps
        if prop == cv2.CAP_PROP_AUTO_EXPOSURE:
            if self.backend == "V4L2":
                return 3.0 if self._auto else 1.0
            if self.backend == "MSMF":
                return 0.75 if self._auto else 0.25
            return -1.0 if self.backend == "DSHOW" else 0.0
        if prop == cv2.CAP_PROP_EXPOSURE:
            if self.backend == "V4L2":
                return float(round(self._exposure / _V4L2_UNIT_S))
            if self.backend in ("DSHOW", "MSMF"):
                return float(round(np.log2(self._exposure)))
            return 0.0
        if prop == cv2.CAP_PROP_AUTO_WB:
            return 1.0 if self._wb_auto else 0.0
        return 0.0

"""Bracketing a live UVC probe camera through OpenCV.

Hardware meant: any UVC webcam (or a 360/fisheye camera that enumerates as one) whose driver
exposes *manual exposure* to OpenCV: on Linux (V4L2) the controls ``auto_exposure`` (menu:
1 manual, 3 aperture priority) and ``exposure_time_absolute`` (100 us units) — check with
``v4l2-ctl -d /dev/videoN -l``; on Windows DirectShow or Media Foundation the camera's
exposure control (log2 seconds). White balance must be lockable (``white_balance_automatic``
/ ``CAP_PROP_AUTO_WB``) or colours drift between brackets. macOS (AVFOUNDATION) offers no
manual exposure through OpenCV and is refused with that sentence.

Convention
----------
Frames leave here RGB uint8 (OpenCV's BGR converted once, at :meth:`Bracketer.take`).
Exposure times are seconds as the driver reads them back (its units quantise the request).

Backend quirks (:func:`backend_quirks`, from ``cap.getBackendName()``):

- ``V4L2``: ``CAP_PROP_AUTO_EXPOSURE`` passes V4L2's menu value through (1 manual,
  3 aperture priority; OpenCV 3's 0.25/0.75 is refused by 4.x, opencv#14494); some drivers
  only leave auto mode after a round trip 3 -> 1 (opencv#9738), tried when 1 does not stick.
  ``CAP_PROP_EXPOSURE`` is ``exposure_time_absolute``, integer 100 us units.
- ``DSHOW``, ``MSMF``: ``CAP_PROP_EXPOSURE`` is log2 seconds (-5 = 1/32 s), most drivers
  integer steps only; ``CAP_PROP_AUTO_EXPOSURE`` 0.25 = manual, 0.75 = auto (opencv#9738);
  DirectShow often reads the mode back as -1 (unknown) and turns auto exposure off when an
  exposure is set (opencv#17019): there only the frames can tell.
- anything else (``AVFOUNDATION``, ``GSTREAMER``, ...): no manual exposure through OpenCV.

Settling (:meth:`Bracketer.take`): a camera applies a new exposure a few frames after the
driver accepted it, so the frames after a change are judged, not counted, pixel by pixel
(every channel of up to 20k pixels): for each, the *stale* band (its level in the last
exposure's frame, +- two frames' noise, and flicker where that exposure is flicker-unsafe)
and the *predicted* interval at the new time (from the last frame and from the nearest
exposure taken, scaled by the time ratio through the inverse response with the curve's
uncertainty, a level within the noise of black or of clipping being only a bound). A
sample whose predicted interval lies outside its stale band *must* move; one whose interval
only reaches beyond it (a clipped pixel going shorter, a black one going longer) *may*.
With enough samples that must move, a frame is the new exposure's when most of them moved
into their interval, stale when most stayed, and otherwise the light changed; with only
samples that may move, it is the new exposure's when clipped or black ones left full scale
or black (a stale frame moves none), or enough mid-level ones moved as predicted. The mean
level is not the test: a small lamp or a mostly clipped view moves it by less than the
noise. When no sample can tell (the view black or clipped at both exposures)
:data:`MAX_SETTLE_FRAMES` frames are dropped, twice the longest UVC latency (1-4 frames),
and the take says it was counted (``judged`` False). A frame that moved otherwise after
:data:`MAX_SETTLE_FRAMES` means the light changed: the bracket starts again from it. An
exposure whose frames still show the one before is left out of the bracket (said in its
log), and two such takes in a row mean the auto exposure stayed on (one-line
:class:`DeviceError`).

Mains flicker (:func:`flicker_safe`, :func:`flicker_frames`): lamps on AC flicker at twice
the mains frequency. An exposure of a whole number of half periods integrates whole cycles
and sees none, so exposures above 10 ms are rounded to multiples of 1/(2 mains). Shorter
ones (and times a driver cannot make flicker-safe, DirectShow's powers of two) are averaged
over the fewest consecutive frames whose flicker phases cancel: at 30 fps and 50 Hz the
phase advances 1/3 cycle per frame, so 3 frames cancel the flicker's fundamental exactly;
at 30 fps and 60 Hz every frame sees the same phase and averaging cannot help (logged: such
exposures carry up to the lamps' modulation depth as a bias).
"""

import logging
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ar_relight.capture.bracket import make_bracket
from ar_relight.capture.merge import CLIP_LEVEL
from ar_relight.core.errors import InputError
from ar_relight.core.params import Param
from ar_relight.core.validate import check_int

log = logging.getLogger(__name__)


def _mains_rule(value, what):
    if value not in (50, 60):
        from ar_relight.core.errors import ParameterError

        raise ParameterError(what, f"must be 50 or 60 (Hz), got {value}")
    return value


MAINS = Param("mains", 50, "mains frequency of the room's lamps in Hz (50 or 60): exposures "
                           "above 10 ms are whole half periods of it", kind=int,
              rule=_mains_rule, metavar="HZ")
BRACKET_BUDGET_S = Param("bracket_budget", 1.5, "time budget of one adaptive bracket, seconds",
                         kind=float, lo=0.05, metavar="S")

#: Frames dropped at most while waiting for a new exposure to show (UVC cameras: 1-4).
MAX_SETTLE_FRAMES = 8
#: Bracket step: 2 stops. With the merge's full-weight window (levels 16..240, about 7 stops
#: of linear exposure through a gamma ~2 curve) every radiance is well exposed in two or
#: three frames, which the merge's time and motion checks need, and each change of exposure
#: is a factor 4, far from the stale frame for the settle test.
STEP = 4.0
#: First exposure of a first bracket: two half periods of 50 Hz mains (and 2.4 of 60 Hz).
START_S = 0.02
#: Longest exposure used unless asked: a 0.5 s frame already costs a third of the budget.
MAX_EXPOSURE_S = 0.5
#: "Darkest above the noise": this percentile of the luminance level in the longest frame
#: must reach the merge's full-weight level.
DARK_PERCENTILE = 1.0
DARK_TARGET = 16
_MAX_PASSES = 3  # bracket passes when the light changes under it
# The settle test (see the module's description). One frame's temporal noise stays within
# this many levels of its expectation: an 8-bit webcam's is 1-1.5 levels rms (the stand-in
# probe's at most 1.5), so a frame pair differs by at most twice this but in ~1 % of samples.
_NOISE_LEVELS = 3
# A single frame's flickering light at most this factor from its mean (20 % mains flicker
# reads 0.8..1.2 of the mean), allowed for at flicker-unsafe exposures.
_FLICKER_BOUND = 1.3
# What a level at one exposure says of the level at another: the ln-move of linear
# exposure through the settle curve is ln(ratio) times an exponent in this range. Unknown
# curve (a gamma 2.2 assumed): a camera's linear toe doubles the move in dark frames (to
# 2.05x measured on the stand-in probe at level 5), a soft shoulder halves it; known curve:
# flicker and the curve's fit.
_CURVE_EXPONENTS = (0.5, 2.5)
_CURVE_EXPONENTS_KNOWN = (0.8, 1.25)
# Samples (pixel-channels) a verdict needs: a 4-degree lamp in a 120-row fisheye covers
# ~20 pixels, 60 samples.
_MIN_SAMPLES = 16
# Samples whose move can only be one-sided (the stale level clipped or black, or a
# prediction too wide) from mid levels: noise crosses the band in ~1 % of them, so they
# tell a new exposure only when more than this share moved.
_MID_SHARE = 0.03
# Pixels judged at most (every k-th row and column above): the test runs on every frame.
_JUDGED_PIXELS = 20_000
_FLICKER_FLOOR_S = 0.01


class DeviceError(InputError):
    """A camera that cannot be bracketed: one line naming the camera (``what``)."""


@dataclass(frozen=True)
class Quirks:
    """How one OpenCV backend speaks exposure.

    Attributes
    ----------
    backend : OpenCV's backend name.
    units : "v4l2" (100 us integers), "log2" (log2 seconds) or None (no manual exposure).
    manual, auto : ``CAP_PROP_AUTO_EXPOSURE`` values for manual and automatic exposure.
    extremes : driver values asked for to read the device's range back (drivers clamp).
    refusal : why exposure cannot be controlled (None when it can).
    """

    backend: str
    units: str | None
    manual: float | None = None
    auto: float | None = None
    extremes: tuple = ()
    refusal: str | None = None

    def to_driver(self, t_s):
        if self.units == "v4l2":
            return float(max(1, round(t_s / 1e-4)))
        return float(round(np.log2(t_s)))  # the drivers take whole steps (OpenCV casts)

    def to_seconds(self, value):
        if self.units == "v4l2":
            return float(value) * 1e-4
        return float(2.0 ** float(value))


def backend_quirks(cap):
    """The :class:`Quirks` of ``cap``'s backend (``cap.getBackendName()``)."""
    try:
        name = str(cap.getBackendName()).upper()
    except cv2.error:
        name = "UNKNOWN"
    if name in ("V4L2", "V4L"):
        return Quirks(name, "v4l2", 1.0, 3.0, (1.0, 1e5))
    if name in ("DSHOW", "MSMF"):
        return Quirks(name, "log2", 0.25, 0.75, (-14.0, 1.0))
    return Quirks(name, None, refusal=f"OpenCV's {name} backend has no manual exposure "
                                      "control, so the camera cannot be bracketed; use it "
                                      "through V4L2 (Linux) or DirectShow/Media Foundation "
                                      "(Windows)")


def flicker_safe(t_s, mains_hz):
    """An exposure time that integrates whole flicker cycles: above 10 ms the nearest
    multiple of 1/(2 mains) (at least one), below it ``t_s`` unchanged (see
    :func:`flicker_frames`)."""
    if t_s <= _FLICKER_FLOOR_S:
        return float(t_s)
    half = 1.0 / (2.0 * mains_hz)
    return max(1, round(t_s / half)) * half


def is_flicker_safe(t_s, mains_hz, tol=0.02):
    """Whether ``t_s`` is within ``tol`` of a whole number (>= 1) of half mains periods."""
    n = t_s * 2.0 * mains_hz
    return n >= 1.0 - tol and abs(n - round(n)) <= tol * max(round(n), 1)


def flicker_frames(fps, mains_hz, max_frames=6):
    """Consecutive frames to average at a flicker-unsafe exposure: the fewest (>= 2) whose
    flicker phases cancel (residual of the fundamental <= 5 %), or 1 when the camera's frame
    rate is locked to the flicker (every frame at one phase: averaging cannot help)."""
    r = (2.0 * mains_hz / fps) % 1.0
    best, best_res = 1, 1.0
    for k in range(2, max_frames + 1):
        res = abs(np.exp(2j * np.pi * r * np.arange(k)).sum()) / k
        if res <= 0.05:
            return k
        if res < best_res - 1e-9:
            best, best_res = k, res
    return best if best_res <= 0.5 else 1


def open_camera(index, where=None):
    """``cv2.VideoCapture(index)``, OpenCV's own warnings held back; a camera that does not
    open is a :class:`DeviceError` naming it."""
    where = where or f"camera {index}"
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        cap = cv2.VideoCapture(int(index))
        ok = cap.isOpened()
    finally:
        cv2.utils.logging.setLogLevel(level)
    if not ok:
        raise DeviceError(where, f"cannot be opened (cv2.VideoCapture({index}): no such "
                                 "device, no permission, or in use by another program)")
    return cap


def _set_manual_mode(cap, q, where):
    """Turn auto exposure off; DeviceError when the driver refuses (read back)."""
    prop = cv2.CAP_PROP_AUTO_EXPOSURE
    ok = cap.set(prop, q.manual)
    back = cap.get(prop)
    if q.units == "v4l2" and not (ok and back == q.manual):
        cap.set(prop, q.auto)   # some drivers leave auto only via aperture priority (#9738)
        ok = cap.set(prop, q.manual)
        back = cap.get(prop)
    if back == q.manual or (back == -1.0 and q.backend == "DSHOW"):
        return  # DirectShow's -1: mode unreadable, the frames will tell
    raise DeviceError(where, f"auto exposure refuses to turn off: {q.backend} "
                             f"CAP_PROP_AUTO_EXPOSURE set to {q.manual:g} "
                             f"({'accepted' if ok else 'refused'}), read back {back:g}")


def lock_exposure(cap, t_s, where, quirks=None, mode=True):
    """Manual exposure of ``t_s`` seconds, set and read back.

    Parameters
    ----------
    mode : also turn auto exposure off (once per camera is enough).

    Returns
    -------
    float, the exposure in seconds the driver reads back (its units and range quantise and
    clamp the request).

    Raises
    ------
    DeviceError
        Naming ``where``, when the backend has no manual exposure, auto exposure does not
        turn off, or the exposure is refused.
    """
    q = quirks or backend_quirks(cap)
    if q.refusal:
        raise DeviceError(where, q.refusal)
    if mode:
        _set_manual_mode(cap, q, where)
    value = q.to_driver(t_s)
    ok = cap.set(cv2.CAP_PROP_EXPOSURE, value)
    back = cap.get(cv2.CAP_PROP_EXPOSURE)
    if q.units == "v4l2" and back <= 0:
        back = float("nan")
    t = q.to_seconds(back) if np.isfinite(back) else float("nan")
    if not ok or not (np.isfinite(t) and t > 0):
        raise DeviceError(where, f"the driver refuses manual exposure: {q.backend} "
                                 f"CAP_PROP_EXPOSURE set to {value:g} for {t_s * 1e3:.3g} ms "
                                 f"({'accepted' if ok else 'refused'}), read back {back:g}")
    return t


def lock_white_balance(cap, where):
    """Automatic white balance off (``CAP_PROP_AUTO_WB`` 0, read back): None when locked,
    else the sentence saying the driver refused (colours may drift between brackets)."""
    ok = cap.set(cv2.CAP_PROP_AUTO_WB, 0)
    back = cap.get(cv2.CAP_PROP_AUTO_WB)
    if ok and back == 0:
        return None
    return (f"{where}: the driver did not lock white balance (CAP_PROP_AUTO_WB set to 0 "
            f"{'accepted' if ok else 'refused'}, read back {back:g}); colours may drift "
            "between brackets")


def _gamma_table():
    z = np.arange(256, dtype=np.float64)[:, None] / 255.0
    return np.repeat(z ** 2.2, 3, axis=1)


@dataclass
class DeviceBracket:
    """One adaptive bracket of the live camera.

    Attributes
    ----------
    bracket : ``capture.bracket.Bracket`` (frames RGB uint8, times ascending, seconds as
        read back).
    clipped : the brightest pixels were still clipped at the shortest exposure the camera
        has (the merge flags them as a lower bound).
    dark : the darkest pixels were still below :data:`DARK_TARGET` at the longest exposure
        allowed (range or budget).
    settle_frames : frames dropped before each exposure showed, in ``bracket.times`` order.
    averaged : frames averaged per exposure (flicker), same order.
    unsettled : exposures whose frames never matched the prediction, same order: always
        False, such exposures are left out (``left_out_s``, said in ``log``).
    elapsed_s : wall time of the bracket.
    budget_hit : the budget stopped an extension (``clipped`` or ``dark`` then says which;
        with ``clipped`` and not ``budget_hit``, the camera's shortest exposure was reached).
    log : one sentence per decision.
    left_out_s : exposures (seconds, read back) whose frames never showed them, left out.
    """

    bracket: object
    clipped: bool
    dark: bool
    settle_frames: list
    averaged: list
    unsettled: list
    elapsed_s: float
    budget_hit: bool = False
    log: list = field(default_factory=list)
    left_out_s: list = field(default_factory=list)


class Bracketer:
    """Adaptive exposure brackets of one camera (an opened ``cv2.VideoCapture`` or a drop-in).

    Parameters
    ----------
    cap : the capture; its auto exposure is turned off here.
    where : how messages name the camera (``"camera 0"``).
    mains_hz : :data:`MAINS`.
    budget_s : :data:`BRACKET_BUDGET_S`.
    t_min_s, t_max_s : limits inside the device's range (read back from the driver by
        asking for its extremes); None: the device's (``t_max_s`` at most
        :data:`MAX_EXPOSURE_S`).
    response : ``InverseResponse`` or (256, 3) table used to predict frames; None: a gamma
        2.2 curve (the settle test only needs the direction and rough size of a change).
    mask : (H, W) bool, pixels to judge clipping and darkness on (e.g. a fisheye's image
        circle); None: all.
    clock : seconds, for ``elapsed_s`` and the budget.
    yaw_deg, pitch_deg : stored in the brackets (rig views).
    """

    def __init__(self, cap, where, mains_hz=MAINS.default, budget_s=BRACKET_BUDGET_S.default,
                 t_min_s=None, t_max_s=None, response=None, mask=None, clock=time.monotonic,
                 yaw_deg=0.0, pitch_deg=0.0):
        self.cap, self.where = cap, str(where)
        self.mains_hz = MAINS.check(mains_hz)
        self.budget_s = BRACKET_BUDGET_S.check(budget_s)
        self.quirks = backend_quirks(cap)
        if self.quirks.refusal:
            raise DeviceError(self.where, self.quirks.refusal)
        table = getattr(response, "table", response)
        self._table = _gamma_table() if table is None else np.asarray(table, np.float64)
        self._known = table is not None
        self.mask = None if mask is None else np.asarray(mask, bool)
        self.clock, self.yaw_deg, self.pitch_deg = clock, float(yaw_deg), float(pitch_deg)
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        self.fps = fps if np.isfinite(fps) and fps > 0 else 30.0
        self.average_k = flicker_frames(self.fps, self.mains_hz)
        if self.average_k == 1:
            log.info("%s: %g fps is locked to %d Hz mains flicker (every frame at one phase): "
                     "exposures under 10 ms carry up to the lamps' flicker depth as a bias",
                     self.where, self.fps, 2 * self.mains_hz)
        _set_manual_mode(cap, self.quirks, self.where)
        lo, hi = self._device_range()
        self.t_min = max(lo, t_min_s) if t_min_s is not None else lo
        self.t_max = min(hi, t_max_s if t_max_s is not None else MAX_EXPOSURE_S)
        if self.t_max < self.t_min:
            raise DeviceError(self.where, f"no exposure between {self.t_min * 1e3:.3g} ms "
                                          f"and {self.t_max * 1e3:.3g} ms (the device's range "
                                          f"is {lo * 1e3:.3g}..{hi * 1e3:.3g} ms)")
        self._cur_t, self._last = None, None
        self._expected_settle = 4
        self._prime()

    # --- device set-up -------------------------------------------------------------------
    def _device_range(self):
        """The device's exposure range in seconds: its extremes asked for and read back."""
        q, out = self.quirks, []
        for v in q.extremes[::-1]:  # longest first: the camera is left at a short exposure
            self.cap.set(cv2.CAP_PROP_EXPOSURE, v)
            back = self.cap.get(cv2.CAP_PROP_EXPOSURE)
            out.insert(0, q.to_seconds(back) if np.isfinite(back) and
                       (back > 0 or q.units == "log2") else float("nan"))
        if not all(np.isfinite(out)) or out[0] >= out[1]:
            log.info("%s: exposure range not readable (read back %s); assuming 0.1..500 ms",
                     self.where, out)
            return 1e-4, MAX_EXPOSURE_S
        return out[0], out[1]

    def _prime(self):
        """First exposure: nothing is known about the frames before it, so here alone a fixed
        :data:`MAX_SETTLE_FRAMES` frames are dropped; every later change is judged."""
        t = self._clamp(flicker_safe(START_S, self.mains_hz))
        self._cur_t = lock_exposure(self.cap, t, self.where, self.quirks, mode=False)
        for _ in range(MAX_SETTLE_FRAMES):
            self._read()
        self._last = (self._read(), self._cur_t)

    def _clamp(self, t):
        return float(min(max(t, self.t_min), self.t_max))

    def _read(self):
        ok, bgr = self.cap.read()
        if not ok or bgr is None:
            raise DeviceError(self.where, "stopped delivering frames")
        return np.ascontiguousarray(bgr[..., ::-1])

    # --- the settle test ------------------------------------------------------------------
    def _forward(self, x):
        """Linear exposure (..., 3) -> predicted 8-bit level, through the inverse table."""
        out = np.empty(x.shape, np.float64)
        for c in range(3):
            col = self._table[:, c]
            out[..., c] = np.interp(x[..., c], col, np.arange(256.0))
        return np.where(x >= self._table[255], 255.0, out)

    def _sub(self, frame):
        h, w = frame.shape[:2]
        k = max(1, int(np.ceil(np.sqrt(h * w / _JUDGED_PIXELS))))
        return frame[::k, ::k].reshape(-1, 3)

    def _interval(self, z, ratio, flicker):
        """Level interval (lo, hi) of a frame ``ratio`` times as long as the one that read
        ``z`` ((N, 3) uint8), each bound :data:`_NOISE_LEVELS` wide for both frames' noise:
        a level within the noise of black says only an upper bound, one within the noise of
        clipping only a lower bound; ``flicker`` widens for a single flicker-unsafe frame."""
        n, ch = _NOISE_LEVELS, np.arange(3)
        z = z.astype(np.int64)
        x_lo = np.where(z - n <= 0, 0.0, self._table[np.clip(z - n, 0, 255), ch])
        x_hi = np.where(z + n >= CLIP_LEVEL, np.inf, self._table[np.clip(z + n, 0, 255), ch])
        a0, a1 = _CURVE_EXPONENTS_KNOWN if self._known else _CURVE_EXPONENTS
        if ratio < 1:
            a0, a1 = a1, a0
        f = _FLICKER_BOUND if flicker else 1.0
        with np.errstate(invalid="ignore"):  # inf * ratio stays inf
            lo, hi = x_lo * ratio ** a0 / f, x_hi * ratio ** a1 * f
        return self._forward(lo) - n, self._forward(hi) + n

    def _settle_plan(self, t, source):
        """What the frames after a change to ``t`` must show (see the module's description):
        the samples that can tell the stale exposure (:attr:`_last`) from ``t``, their stale
        band and the direction the new exposure moves them. None: ``t`` is the stale
        frame's exposure (nothing to wait for)."""
        stale, t_stale = self._last
        if t == t_stale:
            return None
        z_s = self._sub(stale)
        unsafe = not is_flicker_safe(t, self.mains_hz)
        b_lo, b_hi = self._interval(z_s, 1.0, not is_flicker_safe(t_stale, self.mains_hz))
        p_lo, p_hi = self._interval(z_s, t / t_stale, unsafe)
        if source is not None and source[1] != t_stale:
            q_lo, q_hi = self._interval(self._sub(source[0]), t / source[1], unsafe)
            lo, hi = np.maximum(p_lo, q_lo), np.minimum(p_hi, q_hi)
            ok = lo <= hi  # the two predictions agree; else the source's (nearer) alone
            p_lo, p_hi = np.where(ok, lo, q_lo), np.where(ok, hi, q_hi)
        must = (p_lo > b_hi) | (p_hi < b_lo)
        # A sample tells when the new exposure may put it a frame's noise beyond the band.
        tell = (p_hi > b_hi + _NOISE_LEVELS) | (p_lo < b_lo - _NOISE_LEVELS)
        z = z_s[tell]
        ext = (z >= CLIP_LEVEL) | (z <= 2 * _NOISE_LEVELS)
        return {"index": np.flatnonzero(tell), "b": (b_lo[tell], b_hi[tell]),
                "p": (p_lo[tell], p_hi[tell]), "must": must[tell], "ext": ext,
                "pred": 0.5 * np.clip(p_lo[tell] + p_hi[tell], 0, 510),
                "stale": float(z.mean()) if z.size else float(z_s.mean())}

    def _verdict(self, frame, plan):
        """"new" (``frame`` shows the plan's exposure), "stale" (it shows the one before),
        "other" (neither: the light changed) or "unknown" (no sample can tell), and the mean
        levels (observed, predicted, stale) of the samples that could."""
        if not plan["index"].size:
            return "unknown", (float(frame.mean()), plan["stale"], plan["stale"])
        f = self._sub(frame).reshape(-1)[plan["index"]]
        inside = (f >= plan["b"][0]) & (f <= plan["b"][1])
        moved = ~inside & (f >= plan["p"][0]) & (f <= plan["p"][1])  # as predicted
        wrong = ~inside & ~moved
        levels = (float(f.mean()), float(plan["pred"].mean()), plan["stale"])
        must = plan["must"]
        n_must = int(must.sum())
        if n_must >= _MIN_SAMPLES:  # samples the new exposure must move decide
            if moved[must].sum() * 2 > n_must:
                return "new", levels
            if inside[must].sum() * 2 > n_must:
                return "stale", levels
            return "other", levels
        # Only one-sided evidence: a clipped sample leaving full scale, a black one leaving
        # black, or many mid-level ones moving the way the new exposure may move them.
        # A stale frame moves none of the first two, and few of the last.
        mid = ~plan["ext"] & ~must
        n_moved, n_wrong = int(moved.sum()), int(wrong.sum())
        if n_wrong > max(_MIN_SAMPLES, _MID_SHARE * f.size) and n_wrong > n_moved:
            return "other", levels
        if n_wrong * 4 <= n_moved and (int((moved & ~mid).sum()) >= _MIN_SAMPLES or int(
                (moved & mid).sum()) >= max(_MIN_SAMPLES, _MID_SHARE * int(mid.sum()))):
            return "new", levels
        return "unknown", levels

    # --- one exposure ---------------------------------------------------------------------
    @property
    def exposure_s(self):
        """The exposure the camera was last set to, seconds as the driver read it back."""
        return self._cur_t

    def read(self):
        """One frame at the current exposure as it comes (no settling, no averaging):
        (H, W, 3) uint8 RGB. Raises DeviceError when the camera stopped delivering."""
        return self._read()

    def take(self, t_s, source=None):
        """Set exposure ``t_s`` (clamped to the range) and return its frame.

        Frames are dropped until one shows the new exposure (judged on the samples that
        can tell it from the last, see the module's description); when none can (the view
        black or clipped at both exposures) :data:`MAX_SETTLE_FRAMES` frames are dropped,
        more than any UVC camera's latency. A flicker-unsafe time averages
        :func:`flicker_frames` frames.

        Parameters
        ----------
        source : (frame RGB uint8, time) to predict from besides the last frame taken.

        Returns
        -------
        frame : (H, W, 3) uint8 RGB.
        info : dict with ``t_s`` (read back), ``settle`` (frames dropped), ``settled``
            (the frame has exposure ``t_s``), ``judged`` (settled as the frames showed, not
            by count), ``verdict`` (the last frame's: "new", "unchanged", "unknown",
            "stale" or "other"), ``averaged``, ``levels`` (observed, predicted, stale mean
            levels of the samples judged).
        """
        t = lock_exposure(self.cap, self._clamp(t_s), self.where, self.quirks, mode=False)
        plan = self._settle_plan(t, source)
        verdict, levels = "unchanged", None
        for dropped in range(MAX_SETTLE_FRAMES + 1):
            frame = self._read()
            if plan is None:
                break
            verdict, levels = self._verdict(frame, plan)
            log.debug("%s %.4g ms, frame %d after the change: %s %s", self.where, t * 1e3,
                      dropped, verdict, levels)
            if verdict == "new":
                break
        if levels is None:
            levels = (float(frame.mean()),) * 3
        settled = verdict in ("new", "unchanged", "unknown")
        k = 1 if is_flicker_safe(t, self.mains_hz) else self.average_k
        if k > 1 and verdict != "stale":
            acc = frame.astype(np.float32)
            for _ in range(k - 1):
                acc += self._read()
            frame = np.clip(np.rint(acc / k), 0, 255).astype(np.uint8)
        self._cur_t = t
        if verdict != "stale":  # "other": 8 frames on, the exposure is t, the light new
            self._last = (frame, t)
        if verdict == "new":
            self._expected_settle = max(self._expected_settle - 1, dropped, 1)
        return frame, {"t_s": t, "settle": int(dropped), "settled": bool(settled),
                       "judged": verdict in ("new", "unchanged"), "verdict": verdict,
                       "averaged": k if verdict != "stale" else 1,
                       "levels": tuple(round(float(v), 1) for v in levels)}

    # --- the adaptive bracket ---------------------------------------------------------------
    def _judged(self, frame):
        return frame if self.mask is None else frame[self.mask]

    def _clipped(self, frame):
        return bool((self._judged(frame) >= CLIP_LEVEL).any())

    def _dark_level(self, frame):
        y = self._judged(frame).reshape(-1, 3).astype(np.float32) @ np.float32(
            [0.2126, 0.7152, 0.0722])
        return float(np.percentile(y, DARK_PERCENTILE))

    def _cost(self, t):
        """Expected seconds of a take at ``t``: the stale frames run at the current
        exposure's frame period, the new ones at ``t``'s."""
        k = 1 if is_flicker_safe(t, self.mains_hz) else self.average_k
        period = 1.0 / self.fps
        return (self._expected_settle * max(period, self._cur_t) + (k + 0.5) * max(period, t))

    def _longer(self, t, level):
        """Next exposure up from ``t`` whose darkest pixels read ``level``: what brings them
        to :data:`DARK_TARGET` by the inverse curve (x 1.25 margin), at least 2x (a step the
        settle test sees) and at most :data:`STEP`."""
        x = self._table[:, 1]
        need = np.interp(DARK_TARGET, np.arange(256), x) / max(
            np.interp(max(level, 1.0), np.arange(256), x), 1e-12)
        return t * float(np.clip(1.25 * need, 2.0, STEP))

    def _inconsistent(self, taken, notes):
        """With the response known, the merge's own check of times against brightness
        (``capture.merge.consistent_frames``): a light changed exactly while an exposure
        settled makes a frame look like another exposure's, which the settle test cannot
        tell; this catches it. True (and noted) when the bracket must be taken again."""
        if not self._known or len(taken) < 2:
            return False
        from ar_relight.capture.merge import consistent_frames

        times = sorted(taken)
        try:
            consistent_frames(np.stack([taken[t][0] for t in times]), np.asarray(times),
                              self._table, [f"{t * 1e3:.4g} ms" for t in times])
        except InputError as e:
            notes.append(f"frames inconsistent with their times ({e}); taken again")
            return True
        return False

    def _extend(self, taken, grab, t0, notes, restarted):
        """Extend ``taken`` (time -> (frame, info)) shorter, then longer (see
        :meth:`bracket`); stops early when ``restarted()`` says the light changed.
        Returns (clipped, dark, budget_hit)."""
        clipped = dark = budget_hit = False
        while True:  # shorter
            lo = min(taken)
            if not self._clipped(taken[lo][0]):
                break
            if lo <= self.t_min * (1 + 1e-6):
                clipped = True
                notes.append(f"brightest pixels clipped at the shortest exposure "
                             f"{lo * 1e3:.3g} ms: a lower bound")
                break
            t = self._clamp(flicker_safe(lo / STEP, self.mains_hz))
            if self.clock() - t0 + self._cost(t) > self.budget_s:
                clipped = budget_hit = True
                notes.append(f"budget {self.budget_s:g} s reached going shorter; brightest "
                             "pixels still clipped: a lower bound")
                break
            got = grab(t, (taken[lo][0], lo))
            if restarted():
                return clipped, dark, budget_hit
            if got == lo:  # the driver's units cannot go shorter
                clipped = True
                break
        while True:  # longer
            hi = max(taken)
            level = self._dark_level(taken[hi][0])
            if level >= DARK_TARGET:
                break
            if hi >= self.t_max * (1 - 1e-6):
                dark = True
                notes.append(f"darkest pixels at level {level:.0f} at the longest exposure "
                             f"{hi * 1e3:.3g} ms")
                break
            t = self._clamp(flicker_safe(self._longer(hi, level), self.mains_hz))
            if self.clock() - t0 + self._cost(t) > self.budget_s:
                dark = budget_hit = True
                notes.append(f"budget {self.budget_s:g} s reached going longer; darkest "
                             f"pixels at level {level:.0f}")
                break
            got = grab(t, (taken[hi][0], hi))
            if restarted():
                return clipped, dark, budget_hit
            if got == hi:
                dark = True
                break
        return clipped, dark, budget_hit

    def bracket(self):
        """One adaptive bracket (see :class:`DeviceBracket`).

        Starts at the exposure the camera is at (no settling), extends shorter in steps of
        :data:`STEP` until the brightest pixels are unclipped or the shortest exposure is
        reached (``clipped``), and longer until the darkest reach :data:`DARK_TARGET` or the
        longest exposure or the budget is reached (``dark``). Consecutive brackets so
        alternate in direction. Exposures above 10 ms are flicker-safe.

        Raises
        ------
        DeviceError
            When two exposures in a row never show in the frames (auto exposure stays on).
        """
        t0 = self.clock()
        notes, taken, left_out = [], {}, []
        misses = 0

        def grab(t, source):
            nonlocal misses
            frame, info = self.take(t, source)
            t_back = info["t_s"]
            if not info["settled"]:
                obs, pred, stale = info["levels"]
                if info["verdict"] == "other":
                    # The frames changed, but not as the exposure says: the light changed.
                    # The frames before are another scene's: start again from this one.
                    notes.append(f"{t_back * 1e3:.3g} ms: the scene changed during the "
                                 f"bracket (mean level {obs:.0f}, expected {pred:.0f}); "
                                 "restarted from this exposure")
                    taken.clear()
                    restarted[0] = True
                    # 8 frames after the request exceed any UVC latency (1-4 frames): the
                    # frame has the new exposure, only the light it shows is new.
                    info = dict(info, settled=True)
                else:
                    misses += 1
                    left_out.append(t_back)
                    notes.append(f"{t_back * 1e3:.3g} ms: frames did not follow the "
                                 f"exposure within {MAX_SETTLE_FRAMES} frames (mean level "
                                 f"{obs:.0f}, expected {pred:.0f}, previous {stale:.0f}); "
                                 "left out of the bracket, restarted from this exposure")
                    if misses >= 2:
                        raise DeviceError(self.where, "auto exposure stays on: the driver "
                                                      "accepted manual exposure but two "
                                                      "exposures in a row did not change "
                                                      f"the frames (last: {t_back * 1e3:.3g}"
                                                      f" ms, mean level {obs:.0f}, expected "
                                                      f"{pred:.0f}); turn auto exposure off "
                                                      "in the camera's own controls")
                    # 8 frames on, a camera with auto exposure off shows t: the light
                    # changed as much as the exposure did (a lamp off while it settled).
                    # Start again from t; a camera stuck in auto exposure misses again.
                    self._last = (frame, t_back)
                    taken.clear()
                    restarted[0] = True
                    return t_back
            else:
                if info["verdict"] == "new":
                    misses = 0
                if not info["judged"]:
                    notes.append(f"{t_back * 1e3:.3g} ms: no pixel tells it from the exposure "
                                 f"before (black or clipped at both): taken "
                                 f"{MAX_SETTLE_FRAMES} frames after the change")
            taken[t_back] = (frame, info)
            return t_back

        def start():  # the frame the camera is at (again, once, if it is not what it says)
            while not taken:
                grab(self._cur_t, None)

        restarted = [False]  # set by grab when the light changed under the bracket
        start()
        clipped = dark = budget_hit = False
        for _ in range(_MAX_PASSES):
            restarted[0] = False
            start()
            clipped, dark, budget_hit = self._extend(taken, grab, t0, notes,
                                                     lambda: restarted[0])
            if not restarted[0] and not self._inconsistent(taken, notes):
                break
            if not restarted[0]:  # start again from the frame the camera is at now
                taken.clear()
                start()
        start()
        times = sorted(taken)
        frames = [taken[t][0] for t in times]
        infos = [taken[t][1] for t in times]
        b = make_bracket(frames, times, [f"{self.where} {t * 1e3:.4g} ms" for t in times],
                         self.yaw_deg, self.pitch_deg)
        elapsed = self.clock() - t0
        notes.insert(0, f"{len(times)} exposures {times[0] * 1e3:.3g}..{times[-1] * 1e3:.3g} "
                        f"ms in {elapsed:.2f} s, settled after {[i['settle'] for i in infos]} "
                        "frames")
        return DeviceBracket(b, clipped, dark, [i["settle"] for i in infos],
                             [i["averaged"] for i in infos],
                             [not i["settled"] for i in infos], elapsed, budget_hit, notes,
                             left_out)


# Percent of the pixels clipped in a calibration's longest exposure: the solver's scale is
# the boundary between clipped and unclipped samples of known radiance. Measured on six
# views of the stand-in room: 10 % leaves too few flat clipped samples in some, 50 % wastes
# exposures on clipped frames; 20 % gave the smallest errors. Below 0.5 % there is no scale.
_CAL_CLIPPED = 20.0
_CAL_MIN_CLIPPED = 0.5


def _calibration_centre(br, exposures, step_stops):
    """Centre of a calibration bracket: its longest exposure clips the brightest
    :data:`_CAL_CLIPPED` percent of the pixels (the solver's scale needs clipped samples of
    known radiance), its shortest ``(exposures - 1) * step_stops`` stops below. Radiance
    is estimated from an adaptive bracket through the Bracketer's curve (a gamma when
    unknown: only the first guess depends on it), then the clipped share is measured."""
    from ar_relight.capture.merge import merge_bracket

    b = br.bracket().bracket
    rad = merge_bracket(b.frames, b.times, br._table.astype(np.float32),
                        check_motion=False).radiance.max(axis=2)
    if br.mask is not None:
        rad = rad[br.mask]
    t_long = br._clamp(1.0 / max(float(np.percentile(rad, 100 - _CAL_CLIPPED)), 1e-12))
    for _ in range(8):  # the estimate's curve is a guess: measured, a stop at a time
        frame, info = br.take(t_long)
        judged = br._judged(frame).reshape(-1, 3)
        share = (judged.max(axis=1) >= 255).mean() * 100
        if share >= _CAL_CLIPPED or t_long >= br.t_max:
            break
        t_long = br._clamp(2 * info["t_s"])
    if share < _CAL_MIN_CLIPPED:
        raise DeviceError(br.where, f"only {share:.2g} % of the view reaches full scale at the "
                                    f"longest exposure {t_long * 1e3:.3g} ms: point the camera "
                                    "at a static scene with a lamp or a window in view")
    return t_long / 2.0 ** ((exposures - 1) / 2 * step_stops)


def calibrate_response(cap, where, mains_hz=MAINS.default, views=1, exposures=11,
                       step_stops=1.0, centre_s=None, frames_per_exposure=4, between=None,
                       method="debevec", blur=None, samples=6000, bracketer=None):
    """The camera's inverse response from static brackets (``capture.response``).

    Each view is ``exposures`` exposures ``step_stops`` apart around ``centre_s`` (default:
    placed so the longest clips the brightest 20 % of the pixels), each the mean
    of ``frames_per_exposure`` frames (static scene: the mean halves the noise at 4, so more
    5x5 patches pass the solver's flatness test). ``between(i)`` is called before view i > 0
    (turn the camera to another part of the room). The camera must not move during a view.
    A static view of a noisy webcam is what ``capture.response`` meets in the AR camera's
    bracket: its frames are box-filtered ``blur`` x ``blur`` (default ``AR_RESPONSE_BLUR``,
    5) before sampling, so flat patches pass the solver's flatness test in dark exposures.
    ``samples`` per channel go to the solve (its factorisation time grows steeply with
    samples x exposures: 6000 x 11 took 6 s per channel here; a 320 x 240 view of the
    stand-in room came within 1.8 % of the true curve with 6000, 2.4 % with 3000, 5.6 % with
    2000).

    Returns
    -------
    capture.response.InverseResponse (``info`` records the camera and the times).
    """
    from ar_relight.capture.response import AR_RESPONSE_BLUR, recover_response

    views = check_int(views, "views", lo=1)
    exposures = check_int(exposures, "exposures", lo=3)
    frames_per_exposure = check_int(frames_per_exposure, "frames_per_exposure", lo=1)
    br = bracketer or Bracketer(cap, where, mains_hz)
    if centre_s is None:
        centre_s = _calibration_centre(br, exposures, step_stops)
    offsets = (np.arange(exposures) - (exposures - 1) / 2) * step_stops
    q = br.quirks
    # What the driver will make of each time (range, flicker, units); repeats taken once.
    wanted = sorted({round(q.to_seconds(q.to_driver(br._clamp(flicker_safe(
        centre_s * 2.0 ** o, br.mains_hz)))), 9) for o in offsets})
    if len(wanted) < 3:
        raise DeviceError(where, f"the device's exposure range gives only {len(wanted)} "
                                 f"different exposures around {centre_s * 1e3:.3g} ms")
    exposures = len(wanted)
    # Every change of at least 2 steps (the settle test's margin against flicker at 1 stop):
    # even indices up, then odd ones.
    order = list(range(0, exposures, 2)) + list(range(1, exposures, 2))
    brackets = []
    for v in range(views):
        if v and between is not None:
            between(v)
        frames, times = [], []
        for i in order:
            near = int(np.argmin(np.abs(np.log(np.asarray(times) / wanted[i])))) if times \
                else None
            frame, info = br.take(wanted[i], None if near is None else
                                  (frames[near], times[near]))
            if not info["settled"]:
                obs, pred, _ = info["levels"]
                raise DeviceError(where, f"the frames did not follow exposure "
                                         f"{info['t_s'] * 1e3:.3g} ms within "
                                         f"{MAX_SETTLE_FRAMES} frames (mean level {obs:.0f}, "
                                         f"expected {pred:.0f}): auto exposure on, or the "
                                         "scene changed")
            acc = frame.astype(np.float32) * info["averaged"]
            n = info["averaged"]
            while n < frames_per_exposure:
                acc += br._read()
                n += 1
            frames.append(np.clip(np.rint(acc / n), 0, 255).astype(np.uint8))
            times.append(info["t_s"])
        brackets.append(make_bracket(frames, times, [f"{where} view {v} {t * 1e3:.4g} ms"
                                                     for t in times]))
    response = recover_response(brackets, method, samples=samples,
                                blur=AR_RESPONSE_BLUR if blur is None else blur)
    response.info.update({"camera": str(where), "backend": br.quirks.backend,
                          "times_s": [round(float(t), 7) for t in brackets[0].times]})
    return response

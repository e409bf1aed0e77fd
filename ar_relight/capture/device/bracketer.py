"""Bracketing a live UVC probe camera through OpenCV: :class:`Bracketer`.

Frames leave here RGB uint8 (OpenCV's BGR converted once, at :meth:`Bracketer.take`).
Exposure times are seconds as the driver reads them back (its units quantise the request).
The driver and its quirks are ``driver``'s, the settle test ``settle``'s, the exposure
schedule and the flicker rules ``schedule``'s, the adaptive bracket ``adaptive``'s.
"""

import logging
import time

import cv2
import numpy as np

from ar_relight.capture.device.adaptive import AdaptiveBracket
from ar_relight.capture.device.driver import (
    DeviceError,
    backend_quirks,
    device_range,
    lock_exposure,
    set_manual_mode,
)
from ar_relight.capture.device.schedule import (
    BRACKET_BUDGET_S,
    MAINS,
    MAX_EXPOSURE_S,
    START_S,
    flicker_frames,
    flicker_safe,
    is_flicker_safe,
)
from ar_relight.capture.device.settle import MAX_SETTLE_FRAMES, SettleJudge, gamma_table

log = logging.getLogger(__name__)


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
        self.table = gamma_table() if table is None else np.asarray(table, np.float64)
        self.known = table is not None
        self.judge = SettleJudge(self.table, self.known, self.mains_hz)
        self.mask = None if mask is None else np.asarray(mask, bool)
        self.clock, self.yaw_deg, self.pitch_deg = clock, float(yaw_deg), float(pitch_deg)
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        self.fps = fps if np.isfinite(fps) and fps > 0 else 30.0
        self.average_k = flicker_frames(self.fps, self.mains_hz)
        if self.average_k == 1:
            log.info("%s: %g fps is locked to %d Hz mains flicker (every frame at one phase): "
                     "exposures under 10 ms carry up to the lamps' flicker depth as a bias",
                     self.where, self.fps, 2 * self.mains_hz)
        set_manual_mode(cap, self.quirks, self.where)
        lo, hi = device_range(cap, self.quirks, self.where)
        self.t_min = max(lo, t_min_s) if t_min_s is not None else lo
        self.t_max = min(hi, t_max_s if t_max_s is not None else MAX_EXPOSURE_S)
        if self.t_max < self.t_min:
            raise DeviceError(self.where, f"no exposure between {self.t_min * 1e3:.3g} ms "
                                          f"and {self.t_max * 1e3:.3g} ms (the device's range "
                                          f"is {lo * 1e3:.3g}..{hi * 1e3:.3g} ms)")
        self._cur_t, self._last = None, None
        self.expected_settle = 4  # frames a change takes to show, as last seen
        self._prime()

    # --- device set-up -------------------------------------------------------------------
    def _prime(self):
        """First exposure: nothing is known about the frames before it, so here alone a fixed
        :data:`MAX_SETTLE_FRAMES` frames are dropped; every later change is judged."""
        t = self.clamp(flicker_safe(START_S, self.mains_hz))
        self._cur_t = lock_exposure(self.cap, t, self.where, self.quirks, mode=False)
        for _ in range(MAX_SETTLE_FRAMES):
            self._read()
        self._last = (self._read(), self._cur_t)

    def clamp(self, t):
        """``t`` seconds within the exposure range :attr:`t_min` .. :attr:`t_max`."""
        return float(min(max(t, self.t_min), self.t_max))

    def _read(self):
        ok, bgr = self.cap.read()
        if not ok or bgr is None:
            raise DeviceError(self.where, "stopped delivering frames")
        return np.ascontiguousarray(bgr[..., ::-1])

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
        can tell it from the last, ``settle``); when none can (the view black or clipped at
        both exposures) :data:`MAX_SETTLE_FRAMES` frames are dropped, more than any UVC
        camera's latency. A flicker-unsafe time averages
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
        t = lock_exposure(self.cap, self.clamp(t_s), self.where, self.quirks, mode=False)
        plan = self.judge.plan(self._last, t, source)
        verdict, levels = "unchanged", None
        for dropped in range(MAX_SETTLE_FRAMES + 1):
            frame = self._read()
            if plan is None:
                break
            verdict, levels = self.judge.verdict(frame, plan)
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
            self.expected_settle = max(self.expected_settle - 1, dropped, 1)
        return frame, {"t_s": t, "settle": int(dropped), "settled": bool(settled),
                       "judged": verdict in ("new", "unchanged"), "verdict": verdict,
                       "averaged": k if verdict != "stale" else 1,
                       "levels": tuple(round(float(v), 1) for v in levels)}

    # --- the adaptive bracket ---------------------------------------------------------------
    def judged(self, frame):
        """The pixels of ``frame`` clipping and darkness are judged on (:attr:`mask`)."""
        return frame if self.mask is None else frame[self.mask]

    def rebase(self, frame, t_s):
        """Take ``frame`` as the camera's last at ``t_s``: the next change is judged against
        it (a bracket starting again after the light changed)."""
        self._last = (frame, t_s)

    def bracket(self):
        """One adaptive bracket (see ``adaptive.DeviceBracket``).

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
        return AdaptiveBracket(self).run()

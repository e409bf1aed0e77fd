"""A UVC camera's driver through OpenCV: opening it, its backend's quirks, and locking its
exposure and white balance.

Hardware meant: any UVC webcam (or a 360/fisheye camera that enumerates as one) whose driver
exposes *manual exposure* to OpenCV: on Linux (V4L2) the controls ``auto_exposure`` (menu:
1 manual, 3 aperture priority) and ``exposure_time_absolute`` (100 us units) — check with
``v4l2-ctl -d /dev/videoN -l``; on Windows DirectShow or Media Foundation the camera's
exposure control (log2 seconds). White balance must be lockable (``white_balance_automatic``
/ ``CAP_PROP_AUTO_WB``) or colours drift between brackets. macOS (AVFOUNDATION) offers no
manual exposure through OpenCV and is refused with that sentence.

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
"""

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.capture.device.schedule import MAX_EXPOSURE_S
from ar_relight.core.devices import device_index
from ar_relight.core.errors import InputError

log = logging.getLogger(__name__)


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


def open_camera(index, where=None, what="camera"):
    """``cv2.VideoCapture(index)``, OpenCV's own warnings held back; an index OpenCV would
    misread is a ParameterError naming ``what`` (:func:`ar_relight.core.devices.device_index`),
    a camera that does not open a :class:`DeviceError` naming it."""
    index = device_index(index, what)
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


def set_manual_mode(cap, q, where):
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
        set_manual_mode(cap, q, where)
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


def device_range(cap, q, where):
    """The device's exposure range in seconds: its extremes (``q.extremes``) asked for and
    read back; 0.1 ms .. :data:`~schedule.MAX_EXPOSURE_S` when unreadable."""
    out = []
    for v in q.extremes[::-1]:  # longest first: the camera is left at a short exposure
        cap.set(cv2.CAP_PROP_EXPOSURE, v)
        back = cap.get(cv2.CAP_PROP_EXPOSURE)
        out.insert(0, q.to_seconds(back) if np.isfinite(back) and
                   (back > 0 or q.units == "log2") else float("nan"))
    if not all(np.isfinite(out)) or out[0] >= out[1]:
        log.info("%s: exposure range not readable (read back %s); assuming 0.1..500 ms",
                 where, out)
        return 1e-4, MAX_EXPOSURE_S
    return out[0], out[1]

"""Live probing from a probe camera device: bracket, merge, map, hand the map to the lighting.

A :class:`DeviceProbe` runs on a thread of its own, beside the AR camera's (a separate
device): it brackets the probe camera (:class:`ar_relight.capture.device.Bracketer`, adaptive:
extended while the brightest pixels clip or the darkest are in the noise, within its budget),
merges the bracket with the probe's response (read from beside its calibration, else the sRGB
curve assumed, said in the log), turns the probe image into an environment map with its
geometry (``capture.geometry.GEOMETRIES``; an image circle found in the first bracket is kept)
and submits it to the lighting worker, whose light monitor decides whether the light changed:
nobody has to ask for a recapture.

Between brackets the probe *watches* (:mod:`.probe_watch`): one frame every ``WATCH_S`` at one
of the last bracket's exposures, compared with the picture right after that bracket. A changed
picture (a lamp switched, moved, the daylight gone) is bracketed at once; an unchanged one
again after :data:`PROBE_REFRESH_S` (slow drifts below the watch's threshold). So a change of
light is mapped within about a bracket of happening, and the probe costs the CPU it shares
with the video loop only when the light moves (measured, tests/test_live_device_probe.py: the
probe thread 12 % of a core while bracketing back to back at 160x120, 4-5 % while watching). A
bracket during which the light changed (the picture before and after it differ) is taken
again; one whose frames contradict their exposure times is refused by the merge, said, and
taken again. A change undone within one bracket goes unseen until the refresh.

With the ``rig`` geometry the probe camera is a narrower lens turned through views by a
:class:`~ar_relight.pipeline.rig.RigDriver` (by hand, confirmed on the viewer's page; a
command; a serial line); each view is bracketed once the rig reports it in place (a failed
bracket is taken again at the same view), and the views make a map through
``capture.ProbeCapture`` (the probe's calibration and response). The next sequence starts
after :data:`PROBE_REFRESH_S`.

The video loop never waits for this thread: the device's ``read`` blocks in OpenCV (the GIL
released), the merge kernel releases the GIL and runs on one numba thread here (its parallel
loop would take both cores from the video loop), and the thread runs below the video loop's
scheduling priority (:data:`PROBE_NICE`).

Convention
----------
Frames come from the device as BGR and are RGB uint8 (H, W, 3) from the Bracketer and the
watch on. Maps are (h, 2h, 3) float32, scene-linear, internal equirect convention, world
frame. Times are ``time.perf_counter()`` seconds.
"""

import dataclasses
import logging
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ar_relight.capture import ProbeCapture
from ar_relight.capture.device import DeviceError
from ar_relight.capture.geometry import GEOMETRIES, FisheyeUp, Rig
from ar_relight.capture.merge import merge_bracket, set_merge_threads
from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.capture.response import calibrated_response
from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.errors import ArRelightError, ParameterError
from ar_relight.core.params import Param
from ar_relight.pipeline.probe_mapping import FrameMapping
from ar_relight.pipeline.probe_watch import (
    CHANGE_RATIO,
    CHANGE_RATIO_FLICKER,
    WATCH_AGREE_FRAMES,
    WATCH_S,
    picture_change,
)
from ar_relight.pipeline.rig import ManualRig, SerialRig, default_rig_views
from ar_relight.pipeline.sources import POLL_S, _Thread
from ar_relight.pipeline.threads import PROBE_NICE, lower_priority

log = logging.getLogger(__name__)

# The geometry whose views a rig turns the probe through (its maps come from ProbeCapture).
RIG = Rig.name
# The registry's geometries, the default (an upward fisheye) first.
_GEOMETRY_CHOICES = (FisheyeUp.name, *(name for name in GEOMETRIES if name != FisheyeUp.name))
PROBE_GEOMETRY = Param("probe_geometry", _GEOMETRY_CHOICES[0], "how the probe camera sees the "
                       f"room: {', '.join(_GEOMETRY_CHOICES[:-1])} or {_GEOMETRY_CHOICES[-1]}",
                       kind=str, choices=_GEOMETRY_CHOICES, metavar="GEOMETRY")
PROBE_REFRESH_S = Param("probe_refresh", 5.0, "seconds between brackets while the probe "
                                              "camera's picture does not change (0: bracket "
                                              "continuously)", kind=float, lo=0.0,
                         metavar="S")
# A device that stops delivering is reopened this often.
REOPEN_S = 1.0
# The bracket's picture on the page: this many pixels wide, JPEG at this quality.
THUMB_WIDTH = 240
THUMB_QUALITY = 80
def probe_response(calibration):
    """The probe camera's inverse response and where it came from
    (:func:`ar_relight.capture.response.calibrated_response`)."""
    return calibrated_response(calibration, "probe camera",
                               "the map's absolute scale is approximate")


def open_camera(index):
    """The real device: OpenCV's capture of camera ``index`` (``capture.device.open_camera``:
    a DeviceError when it does not open)."""
    from ar_relight.capture.device import open_camera as opencv_camera

    return opencv_camera(index, f"probe camera {index}")


def open_probe_device(index, open_device=None):
    """Open probe camera ``index`` and check that its driver takes a manual exposure:
    ``(capture, None)``, or ``(None, the sentence saying why not)`` (not there, no manual
    exposure on its backend, auto exposure that does not turn off), the capture released."""
    from ar_relight.capture.device import lock_exposure

    where = f"probe camera {index}"
    try:
        cap = (open_device or open_camera)(index)
    except ArRelightError as e:
        return None, str(e)
    if cap is None or not cap.isOpened():
        if cap is not None:
            cap.release()
        return None, f"{where} cannot be opened"
    try:
        lock_exposure(cap, 1 / 125, where)
    except ArRelightError as e:
        cap.release()
        return None, str(e)
    return cap, None


# -- the probe thread -------------------------------------------------------------------------

@dataclass
class DeviceProbeOptions:
    """How a live probe camera is used (``ar-relight live --probe camera:N``).

    ``geometry`` one of :data:`PROBE_GEOMETRY`'s choices; ``settings`` the geometry's own
    (by their declared names, checked by it); ``calibration`` the probe camera's calibration
    file (its response is read from beside it; the rig needs its intrinsics); ``mains_hz``
    the mains frequency lamps flicker at (``capture.device.MAINS``); ``budget_s`` one
    bracket's time budget (None: ``BRACKET_BUDGET_S``); ``refresh_s`` the longest wait
    between brackets (:data:`PROBE_REFRESH_S`); ``rig`` a :class:`RigDriver` (None:
    :class:`ManualRig`) and ``rig_views`` its (yaw, pitch) views (None: the default rig).
    """

    geometry: str = PROBE_GEOMETRY.default
    settings: dict = field(default_factory=dict)
    calibration: str | None = None
    mains_hz: float | None = None
    budget_s: float | None = None
    refresh_s: float = PROBE_REFRESH_S.default
    rig: object = None
    rig_views: tuple | None = None

    def __post_init__(self):
        from ar_relight.capture.device import BRACKET_BUDGET_S, MAINS

        self.geometry = PROBE_GEOMETRY.check(self.geometry)
        self.refresh_s = PROBE_REFRESH_S.check(self.refresh_s)
        self.mains_hz = MAINS.check(MAINS.default if self.mains_hz is None else self.mains_hz)
        self.budget_s = BRACKET_BUDGET_S.check(BRACKET_BUDGET_S.default if self.budget_s is None
                                               else self.budget_s)
        if self.geometry == RIG:
            if self.calibration is None:
                raise ParameterError("probe_calibration", "the rig geometry needs the probe "
                                                          "camera's calibration (its lens)")
            if self.settings:
                raise ParameterError(next(iter(self.settings)), "the rig has no geometry "
                                                                "settings")
            self.rig_views = tuple(self.rig_views or default_rig_views())
            if self.rig is None:
                self.rig = ManualRig()
        else:
            self.settings = _geometry(self.geometry).settings(dict(self.settings))
            if self.rig is not None or self.rig_views is not None:
                what = "rig_views" if self.rig is None else \
                    "rig_serial" if isinstance(self.rig, SerialRig) else "rig_command"
                raise ParameterError(what, f"a rig turns a probe of geometry rig, not "
                                           f"{self.geometry}")


def _geometry(name):
    """The geometry called ``name`` (``capture.geometry.GEOMETRIES``)."""
    if name not in GEOMETRIES:
        raise ParameterError("probe_geometry", f"must be one of "
                                               f"{', '.join(PROBE_GEOMETRY.choices)}, got "
                                               f"{name!r}")
    return GEOMETRIES[name]


def geometry_settings(geometry, pairs, where="probe_set"):
    """``NAME=VALUE`` texts as a geometry's settings (each value read as its declared kind;
    checked by :class:`DeviceProbeOptions`). Raises ParameterError naming ``where``."""
    params = {} if geometry == RIG else {p.name: p for p in _geometry(geometry).params}
    out = {}
    for text in pairs:
        name, eq, value = str(text).partition("=")
        name = name.strip().replace("-", "_")
        if not eq or not name:
            raise ParameterError(where, f"expected NAME=VALUE, got {text!r}")
        if name not in params:
            raise ParameterError(where, f"{name!r} is not a setting of geometry {geometry} "
                                        f"(its settings: {', '.join(params) or 'none'})")
        kind = params[name].kind
        try:
            out[name] = params[name].check(kind(value.strip()) if kind in (int, float)
                                           else value.strip(), name)
        except ValueError:
            raise ParameterError(where, f"{name}: expected {kind.__name__}, got "
                                        f"{value!r}") from None
        except ParameterError as e:
            raise ParameterError(where, str(e)) from None
    return out


def thumbnail(radiance, width=THUMB_WIDTH, quality=THUMB_QUALITY):
    """A small JPEG of a merged bracket (H, W, 3) float32 scene-linear: taken down by area to
    ``width`` pixels, the median luminance exposed to 0.18, Reinhard's curve on luminance (a
    lamp is white, not clipped colour), sRGB-encoded. Returns bytes."""
    h, w = radiance.shape[:2]
    small = cv2.resize(np.nan_to_num(radiance, nan=0.0, posinf=0.0).astype(np.float32),
                       (width, max(1, round(h * width / w))), interpolation=cv2.INTER_AREA)
    small = np.clip(small, 0.0, None)
    y = small @ REC709_LUMINANCE.astype(np.float32)
    med = float(np.median(y[y > 0])) if (y > 0).any() else 1.0
    small *= 0.18 / med
    small /= (1.0 + small @ REC709_LUMINANCE.astype(np.float32))[..., None]
    v = np.clip(small, 0.0, 1.0)
    v = np.where(v <= 0.0031308, 12.92 * v, 1.055 * v ** (1 / 2.4) - 0.055)
    bgr = cv2.cvtColor(np.round(v * 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
    ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return jpg.tobytes() if ok else b""


class DeviceProbe(_Thread):
    """A probe camera bracketed continuously, each map submitted to the lighting worker.

    Parameters
    ----------
    cap : an opened ``cv2.VideoCapture`` or anything with its interface (the simulated
        device), e.g. from :func:`open_probe_device`; released when the thread ends.
    index : int, the device's index (for messages and reopening).
    worker : the lighting worker (``submit_env``); may be set later, before :meth:`initial`.
    options : DeviceProbeOptions.
    height : int, rows of the map (h, 2h).
    open_device : callable(index) -> capture, to reopen a device that stopped delivering
        (default: :func:`open_camera`).
    on_image : callable(jpeg bytes, n) or None: each bracket's picture (:func:`thumbnail`),
        called on this thread.

    Raises
    ------
    DeviceError
        When the camera cannot be bracketed (``capture.device.Bracketer``: auto exposure
        that does not turn off, no exposure range).
    """

    name = "probe"

    def __init__(self, cap, index, worker, options=None, height=MAP_HEIGHT, open_device=None,
                 on_image=None):
        self.cap, self.index, self.worker = cap, index, worker
        self.options = o = options or DeviceProbeOptions()
        self.height, self.on_image = height, on_image
        self.open_device = open_device or open_camera
        self.where = f"probe camera {index}"
        self.response, self.response_where = probe_response(o.calibration)
        self._measured = not self.response_where.startswith("assumed")
        self._table = self.response.table.astype(np.float64)
        self.rig = o.rig if o.geometry == RIG else None
        self.mapping = None if self.rig is not None else \
            FrameMapping(_geometry(o.geometry), o.settings, height, self.where)
        self.capture = None
        if self.rig is not None:
            from ar_relight.core.calibration import read_calibration

            self.capture = ProbeCapture(read_calibration(o.calibration), self.response,
                                        height)
        self.bracketer = self._bracketer(cap)
        self.n = 0  # maps submitted
        self.image_n = 0  # pictures made
        self.image = None  # the last bracket's picture (JPEG bytes)
        self.cycles_s = []  # seconds per map, the last 20
        self.work_s = []  # of which merging and mapping (CPU), the last 20
        self._force = False
        self._watching = None  # the last bracket (DeviceBracket) while its picture is watched
        self._before = None  # (exposure, frame): the picture that set the last bracket off
        self._device = {"brackets": 0, "last_bracket": None, "last_map": None, "rig": None}
        self._lock = threading.Lock()
        super().__init__()
        self._set("starting", f"{o.geometry}; response {self.response_where}")

    def describe(self):
        return f"{self.where} ({self.options.geometry})"

    def _bracketer(self, cap):
        from ar_relight.capture.device import Bracketer

        o = self.options
        w, h = (int(cap.get(p)) for p in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT))
        return Bracketer(cap, self.where, mains_hz=o.mains_hz, budget_s=o.budget_s,
                         response=self.response if self._measured else None,
                         mask=None if self.mapping is None else
                         self.mapping.mask((h, w) if w > 0 and h > 0 else None))

    # -- the viewer's state ---------------------------------------------------------------

    def device_state(self):
        """What the page shows of the probe (JSON-able): status and message, brackets and
        maps so far, the last bracket's times, settle frames, clipped / dark and duration,
        the median time per map, the last map's age, the rig's view and prompt."""
        with self._lock:
            d = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self._device.items()}
        last = d.pop("last_map")
        d.update(status=self.status["status"], message=self.status["message"],
                 geometry=self.options.geometry, maps=self.n, response=self.response_where,
                 cycle_s=float(np.median(self.cycles_s)) if self.cycles_s else None,
                 last_map_age_s=None if last is None else time.perf_counter() - last)
        if self.rig is not None:
            d["rig"] = {"driver": self.rig.describe(), "message": self.rig.message,
                        "waiting": bool(getattr(self.rig, "waiting", False)), **(d["rig"] or {})}
        return d

    def confirm_view(self, _value=None):
        """The viewer's confirm button: the manual rig's view is in place."""
        if not isinstance(self.rig, ManualRig):
            raise ParameterError("confirm_view", "this probe is not turned by hand")
        return self.rig.confirm()

    # -- running --------------------------------------------------------------------------

    def initial(self):
        """One map before the first frame (not for a rig, whose views may wait on the user);
        True when it was submitted."""
        if self.rig is not None:
            self._set("live", "the rig's first sequence is taken once the session runs")
            return False
        try:
            self._one_map()
            return True
        except ArRelightError as e:
            self._set("failing", f"first bracket: {e}; trying again once the session runs")
            return False

    def recapture(self):
        """The probe brackets continuously: the next map is rebuilt even if the monitor
        finds it unchanged."""
        self._force = True
        return {"message": "the next probe map is rebuilt as it is"}

    def _run(self):
        lower_priority(PROBE_NICE)
        set_merge_threads(1)  # this thread's parallel regions (the merge): one core
        try:
            while not self.stop_event.is_set():
                try:
                    if self._watching is not None and not self._wait_for_change():
                        return
                    if not self._one_map():
                        return
                except ArRelightError as e:
                    self._watching = None  # bracket again at once
                    if self._still_open():
                        self._set("failing", f"{e}; taking the next bracket")
                        self.stop_event.wait(POLL_S)
                    else:
                        self._reopen(str(e))
        finally:
            self.cap.release()
            if hasattr(self.rig, "close"):
                self.rig.close()

    def _wait_for_change(self):
        """Between brackets: one frame every ``WATCH_S`` at one of the last bracket's
        exposures (the longest flicker-safe one a frame period allows), compared with the
        picture at that exposure right after the bracket; True (bracket now) when the
        picture changed or :data:`PROBE_REFRESH_S` passed, False when stopped."""
        from ar_relight.capture.device import is_flicker_safe

        db, self._watching = self._watching, None
        deadline = time.perf_counter() + self.options.refresh_s
        if db is True or self.options.refresh_s == 0:  # a rig's sequence, or no watching
            return not self.stop_event.wait(max(0.0, deadline - time.perf_counter()))
        b, period = db.bracket, 1.0 / self.bracketer.fps
        fit = [k for k, t in enumerate(b.times) if t <= period * 1.01]
        safe = [k for k in fit if is_flicker_safe(b.times[k], self.options.mains_hz)]
        k = (safe or fit or [0])[-1]
        ratio = CHANGE_RATIO if safe else CHANGE_RATIO_FLICKER
        # The reference: the exposure set (take returns its first frame that shows it), then
        # the first of two frames in a row that agree (noise and flicker alone do not differ).
        t = float(b.times[k])
        ref, _ = self.bracketer.take(t)
        for _ in range(WATCH_AGREE_FRAMES):
            frame = self._read()
            if self._changed(ref, frame, ratio) is None:
                break
            ref = frame
        # The picture before the bracket (what set it off) against the one after: another
        # light came while it was taken, and its map mixes the two.
        before, self._before = self._before, (t, ref)
        if before is not None and before[0] == t:
            why = self._changed(before[1], ref, ratio)
            if why is not None:
                log.info("%s: the light changed while it was bracketed (%s): again",
                         self.where, why)
                return True
        while True:
            if time.perf_counter() >= deadline or self.stop_event.wait(WATCH_S) or \
                    self._force:  # a recapture asked for: now
                return not self.stop_event.is_set()
            frame = self._read()
            why = self._changed(ref, frame, ratio)
            if why is not None:
                self._before = (t, frame)
                log.info("%s: %s: bracketing", self.where, why)
                return True

    def _read(self):
        return self.bracketer.read()

    def _changed(self, ref, frame, ratio):
        """Why ``frame`` shows another light than ``ref`` inside the bracket's mask, by the
        probe's response, or None (:func:`~.probe_watch.picture_change`)."""
        return picture_change(ref, frame, ratio, self.bracketer.mask, self._table)

    def _still_open(self):
        try:
            return bool(self.cap.isOpened())
        except cv2.error:
            return False

    def _reopen(self, why):
        """The device went away: reopened every :data:`REOPEN_S` until it brackets again."""
        attempt = 0
        while not self.stop_event.is_set():
            attempt += 1
            self._set("reconnecting", f"{why}; reopening (attempt {attempt})")
            self.cap.release()
            if self.stop_event.wait(REOPEN_S):
                return
            cap, why = open_probe_device(self.index, self.open_device)
            if cap is not None:
                try:
                    self.cap, self.bracketer = cap, self._bracketer(cap)
                    return
                except ArRelightError as e:
                    why = str(e)

    def _bracket(self):
        """One bracket and its merge: (DeviceBracket, MergeResult); the state and the
        picture updated."""
        db = self.bracketer.bracket()
        t0 = time.perf_counter()
        b = db.bracket
        # An exposure whose frames never showed it carries another exposure's frame: left
        # out (the merge would refuse the whole bracket for its contradicting time).
        keep = ~np.asarray(db.unsettled, bool)
        if not keep.any():
            raise DeviceError(self.where, "no exposure of the bracket showed in the frames")
        merged = merge_bracket(b.frames[keep], b.times[keep], self._table)
        info = {"times_s": [float(t) for t in b.times], "settle_frames": list(db.settle_frames),
                "averaged": list(db.averaged), "elapsed_s": float(db.elapsed_s),
                "clipped": bool(db.clipped), "dark": bool(db.dark),
                "unsettled": int(sum(db.unsettled)), "rejected": len(merged.rejected),
                "size": [int(b.frames.shape[2]), int(b.frames.shape[1])]}
        with self._lock:
            self._device["brackets"] += 1
            self._device["last_bracket"] = info
        for line in db.log:
            log.debug("%s: %s", self.where, line)
        self.image = thumbnail(merged.radiance)
        self.image_n += 1
        if self.on_image is not None:
            self.on_image(self.image, self.image_n)
        return db, merged, time.perf_counter() - t0

    def _map(self, merged):
        """The bracket's map (GeometryResult); an image circle found in it is kept, and the
        next brackets' clipping judged inside it."""
        res, found = self.mapping.map(merged)
        if found is not None:
            self.bracketer.mask = found
        return res

    def _one_map(self):
        """Bracket (every view, for the rig), make the map, submit it. False: stopped."""
        t0 = time.perf_counter()
        if self.rig is not None:
            env, clipped, work, note = self._rig_map()
            if env is None:
                return False
            self._watching = True  # views move: the next sequence after the refresh time
        else:
            db, merged, work = self._bracket()
            a = time.perf_counter()
            env, clipped, note = self._map(merged).env, db.clipped, ""
            work += time.perf_counter() - a
            self._watching = db
        t_end = time.perf_counter()
        self.n += 1
        force, self._force = self._force, False
        self.worker.submit_env(env, f"{self.where} map {self.n}", available=t_end,
                               force=force, reason="recapture" if force else None)
        self.cycles_s = (self.cycles_s + [t_end - t0])[-20:]
        self.work_s = (self.work_s + [work])[-20:]
        with self._lock:
            self._device["last_map"] = t_end
        msg = f"map {self.n} after {t_end - t0:.2f} s{note}"
        if clipped:
            msg += ("; a source stays clipped at the shortest exposure: its power is a lower "
                    "bound")
        self._set("live", msg)
        return True

    def _rig_map(self):
        """Every rig view in place and bracketed, then one map: (env, clipped, seconds of
        merging, note), env None when stopped."""
        views, brackets, clipped, work = self.options.rig_views, [], False, 0.0
        for k, (yaw, pitch) in enumerate(views, 1):
            with self._lock:
                self._device["rig"] = {"view": k, "views": len(views), "yaw_deg": yaw,
                                       "pitch_deg": pitch}
            self._set("moving", f"view {k} of {len(views)}: yaw {yaw:g}°, pitch {pitch:g}°")
            while True:
                try:
                    if not self.rig.move_to(yaw, pitch, self.stop_event, view=k):
                        return None, False, work, ""
                    break
                except ArRelightError as e:
                    self._set("failing", f"rig: {e}; view {k} again")
                    if self.stop_event.wait(REOPEN_S):
                        return None, False, work, ""
            while True:  # the rig stays at the view while the bracket is taken again
                try:
                    db, _, dt = self._bracket()
                    break
                except ArRelightError as e:
                    if not self._still_open():
                        raise
                    self._set("failing", f"view {k} of {len(views)}: {e}; bracketing it "
                                         f"again")
                    if self.stop_event.is_set():
                        return None, False, work, ""
            clipped |= db.clipped
            work += dt
            keep = ~np.asarray(db.unsettled, bool)
            b = db.bracket
            brackets.append(dataclasses.replace(
                b, frames=b.frames[keep], times=b.times[keep],
                files=tuple(f for f, k in zip(b.files, keep, strict=True) if k),
                yaw_deg=float(yaw), pitch_deg=float(pitch)))
        a = time.perf_counter()
        res = self.capture.capture(brackets, f"{self.where} sequence {self.n + 1}")
        return res.env, clipped, work + time.perf_counter() - a, f" from {len(views)} views"

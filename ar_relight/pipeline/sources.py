"""Live inputs: the AR camera's frames and the probe's sequences, each on a thread of its own.

The AR camera is a camera device, a video file or a recording folder; recorded frames come at
their timestamps on the session clock, so a recording stands in for the camera in real time.
Each frame goes into a :class:`LatestFrame`, a one-frame mailbox: a frame the video loop did
not take before the next one came is dropped (counted), never queued, so what the loop works
on is at most one frame old.

The probe is a recording's probe sequences (each view handed to the lighting worker as soon as
its exposures are in, each sequence when its last frame is taken) or an environment map file;
a probe camera device is :mod:`.probe_device`'s. A camera device as the AR camera has its
exposure and white balance locked where its driver allows it (said where it does not).

Convention
----------
Times: ``t_capture`` is ``time.perf_counter()`` when a frame was taken (for recorded frames,
the moment the session clock reached its timestamp); ``timestamp_s`` is on the session clock,
seconds since the session started, plus whole loop periods when a recording loops.
"""

import heapq
import itertools
import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.devices import device_index
from ar_relight.core.errors import ArRelightError, InputError, ParameterError
from ar_relight.core.recording import MANIFEST, load_recording

log = logging.getLogger(__name__)

# A camera device that stops delivering frames is reopened this often.
RECONNECT_S = 1.0
# Threads blocked on a clock wake at least this often to see a stop request.
POLL_S = 0.05


@dataclass(frozen=True)
class CameraFrame:
    """One AR camera frame: ``rgb`` (H, W, 3) uint8, the camera's own encoding."""

    index: int
    rgb: np.ndarray
    t_capture: float
    timestamp_s: float
    exposure_s: float


class LatestFrame:
    """A one-frame mailbox between a camera thread and the video loop."""

    def __init__(self):
        self._cond = threading.Condition()
        self._frame = None
        self.dropped = 0

    def put(self, frame):
        with self._cond:
            if self._frame is not None:
                self.dropped += 1
            self._frame = frame
            self._cond.notify()

    def take(self, timeout):
        """The newest frame not taken yet, or None after ``timeout`` seconds."""
        with self._cond:
            if self._frame is None:
                self._cond.wait(timeout)
            frame, self._frame = self._frame, None
            return frame


class SessionClock:
    """Seconds since the session started, on ``time.perf_counter``."""

    def __init__(self):
        self.t0 = time.perf_counter()

    def now(self):
        return time.perf_counter() - self.t0

    def wall(self, t_s):
        """The perf_counter time at session time ``t_s``."""
        return self.t0 + t_s

    def sleep_until(self, t_s, stop):
        """Sleep until session time ``t_s``; False if ``stop`` was set first."""
        while not stop.is_set():
            left = t_s - self.now()
            if left <= 0:
                return True
            stop.wait(min(left, POLL_S))
        return False


class _Thread:
    """A source on a daemon thread, with a status the page shows."""

    name = "source"

    def __init__(self):
        self.stop_event = threading.Event()
        self.status = {"status": "starting", "message": "", "source": self.describe()}
        self._thread = None

    def describe(self):
        return self.name

    def _set(self, status, message):
        if (status, message) != (self.status["status"], self.status["message"]):
            (log.warning if status in ("ended", "reconnecting", "error", "failing")
             else log.info)("%s: %s", self.describe(), message)
        self.status = {"status": status, "message": message, "source": self.describe()}

    def start(self):
        self._thread = threading.Thread(target=self._guarded, name=self.name, daemon=True)
        self._thread.start()

    def _guarded(self):
        try:
            self._run()
        except Exception as e:  # shown on the page; the session keeps what it has
            log.debug("%s failed", self.describe(), exc_info=e)
            self._set("error", f"stopped: {e}")

    def stop(self, timeout=0.5):
        self.stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout)


# -- AR cameras -------------------------------------------------------------------------------

class RecordingCamera(_Thread):
    """A recording's AR video at its timestamps and exposures; ``loop`` starts it over."""

    name = "camera"

    def __init__(self, rec, slot, clock, loop=False):
        self.rec, self.slot, self.clock, self.loop = rec, slot, clock, loop
        frames = rec.ar_frames
        step = (frames[-1].timestamp_s - frames[0].timestamp_s) / max(len(frames) - 1, 1)
        self.period = frames[-1].timestamp_s - frames[0].timestamp_s + (step or 1 / 30)
        super().__init__()

    def describe(self):
        return f"recording {self.rec.name}"

    def _run(self):
        frames, n = self.rec.ar_frames, 0
        t_first = frames[0].timestamp_s
        for k in itertools.count():
            cap = cv2.VideoCapture(str(self.rec.ar_video))
            try:
                if not cap.isOpened():
                    raise InputError(self.rec.ar_video, "OpenCV cannot open the AR video")
                self._set("live", f"playing {len(frames)} frames"
                                  + (f", loop {k + 1}" if self.loop else ""))
                for fr in frames:
                    t = k * self.period + fr.timestamp_s - t_first
                    if not self.clock.sleep_until(t, self.stop_event):
                        return
                    ok, bgr = cap.read()
                    if not ok:
                        log.warning("%s: frame %d could not be decoded: skipped",
                                    self.rec.ar_video, fr.index)
                        continue
                    self.slot.put(CameraFrame(n, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
                                              self.clock.wall(t), t, fr.exposure_s))
                    n += 1
            finally:
                cap.release()
            if not self.loop:
                self._set("ended", f"the recording ended after {n} frames; the last frame "
                                   f"stays up (Ctrl-C stops)")
                return


class VideoCamera(_Thread):
    """A camera device (``int``, reopened when it stops delivering) or a video file (paced
    at its frame rate; ``loop`` starts it over), at a fixed ``exposure_s``."""

    name = "camera"

    def __init__(self, spec, slot, clock, exposure_s, loop=False):
        self.spec, self.slot, self.clock = spec, slot, clock
        self.exposure_s, self.loop = exposure_s, loop
        self.device = isinstance(spec, int)
        self.refused = []  # what the device's driver would not lock, said in the status
        super().__init__()

    def describe(self):
        return f"camera {self.spec}" if self.device else f"video {Path(self.spec).name}"

    def _open(self):
        cap = cv2.VideoCapture(self.spec) if self.device else cv2.VideoCapture(str(self.spec))
        if not cap.isOpened():
            cap.release()
            return None
        if self.device:  # the frames' radiometry assumes one exposure and white balance
            self.exposure_s, self.refused = lock_camera(cap, self.exposure_s, self.describe())
        return cap

    def _run(self):
        n, attempt, cap = 0, 0, None
        while not self.stop_event.is_set():
            cap = self._open()
            if cap is None:
                if not self.device:
                    raise InputError(self.spec, "OpenCV cannot open this video")
                attempt += 1
                self._set("reconnecting", f"camera {self.spec} is not there; retrying every "
                                          f"{RECONNECT_S:g} s (attempt {attempt})")
                self.stop_event.wait(RECONNECT_S)
                continue
            attempt = 0
            fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
            self._set("live", "; ".join(["capturing", *self.refused]) if self.device
                      else f"playing at {fps:g} fps")
            t_next = self.clock.now()
            try:
                while not self.stop_event.is_set():
                    if not self.device:  # a file has no shutter: pace it
                        if not self.clock.sleep_until(t_next, self.stop_event):
                            return
                        t_next += 1.0 / fps
                    ok, bgr = cap.read()
                    t = self.clock.now()
                    if not ok or bgr is None:
                        break
                    self.slot.put(CameraFrame(n, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
                                              self.clock.wall(t), t, self.exposure_s))
                    n += 1
            finally:
                cap.release()
            if self.device:
                self._set("reconnecting", f"camera {self.spec} stopped delivering frames; "
                                          f"reopening")
                self.stop_event.wait(RECONNECT_S)
            elif not self.loop:
                self._set("ended", f"the video ended after {n} frames; the last frame stays "
                                   f"up (Ctrl-C stops)")
                return


def lock_camera(cap, exposure_s, where):
    """Lock a camera device's exposure at ``exposure_s`` seconds and its white balance
    (``capture.device``): returns (the exposure the driver reads back, or ``exposure_s`` where
    it refused; the sentences of what it refused, each logged)."""
    from ar_relight.capture.device import lock_exposure, lock_white_balance

    refused = []
    try:
        got = lock_exposure(cap, exposure_s, where)
        if not math.isclose(got, exposure_s, rel_tol=0.02):
            log.info("%s: exposure %g s asked, the driver set %g s", where, exposure_s, got)
        exposure_s = got
    except ArRelightError as e:
        refused.append(f"exposure not locked ({e}): the object's brightness is approximate")
    wb = lock_white_balance(cap, where)
    if wb is not None:
        refused.append(f"white balance not locked ({wb})")
    for r in refused:
        log.warning("%s: %s", where, r)
    return exposure_s, refused


def _recording_folder(p, what):
    """Whether ``p`` is a recording's folder; a folder that is not one is refused, naming
    the parameter ``what`` it was given as."""
    if not p.is_dir():
        return False
    if not (p / MANIFEST).is_file():
        raise ParameterError(what, f"{p} is a folder without a {MANIFEST}: not a recording")
    return True


def camera_kind(spec):
    """What ``camera`` names: 'device' (an index), 'recording' (a folder with a
    manifest.json) or 'video' (a file); anything else is an InputError."""
    text = str(spec).strip()
    if text.lstrip("+-").isdigit():
        device_index(text, "camera")
        return "device"
    p = Path(text)
    if _recording_folder(p, "camera"):
        return "recording"
    if p.is_file():
        return "video"
    raise ParameterError("camera", f"{text!r} is neither a camera index, a video file nor a "
                                   f"recording folder")


# -- probes -----------------------------------------------------------------------------------

class RecordingProbe(_Thread):
    """A recording's probe sequences on the session clock: each view is handed to the worker
    when its last exposure is taken, each sequence when it is complete. With ``period`` (the
    AR recording's loop period), the sequences repeat every period, as the light did.

    Sequences complete at or before session time 0 are captured by :meth:`initial` before the
    first frame: there is no light to show the object in before them.
    """

    name = "probe"

    def __init__(self, rec, worker, clock, period=None):
        self.rec, self.worker, self.clock, self.period = rec, worker, clock, period
        self.last = None  # (key, sequence) of the newest complete sequence
        self._lock = threading.Lock()
        super().__init__()

    def describe(self):
        return f"probe sequences of {self.rec.name}"

    def _t0(self):
        return self.rec.ar_frames[0].timestamp_s if self.rec.ar_frames else 0.0

    def initial(self):
        """Submit the sequences already complete at session time 0; True if any."""
        done = [s for s in self.rec.probe_sequences if s.complete_s - self._t0() <= 0]
        for s in done:
            self.worker.submit(s, self.clock.wall(0.0), key=s.id)
            self.last = (s.id, s)
        return bool(done)

    def _events(self):
        """(session time, kind, key, sequence, view) in time order, every period."""
        base = []
        for s in self.rec.probe_sequences:
            for i, v in enumerate(s.views):
                base.append((max(f.timestamp_s for f in v.frames) - self._t0(), "view", s, i))
            base.append((s.complete_s - self._t0(), "sequence", s, None))
        base.sort(key=lambda e: e[0])
        # A sequence can span more than a period (its views are taken over seconds), so the
        # periods' events interleave: keep a heap, loading period k + 1 before any event at
        # or past its earliest time is handed out.
        heap, n = [], itertools.count()

        def load(k):
            shift = k * self.period if self.period else 0.0
            for t, kind, s, i in base:
                if t + shift > 0:
                    key = f"{s.id}#{k}" if self.period else s.id
                    heapq.heappush(heap, (t + shift, next(n), kind, key, s, i))

        load(0)
        k_next = 1
        while heap:
            while self.period and heap[0][0] >= base[0][0] + k_next * self.period:
                load(k_next)
                k_next += 1
            t, _, kind, key, s, i = heapq.heappop(heap)
            yield t, kind, key, s, i

    def _run(self):
        self._set("live", f"{len(self.rec.probe_sequences)} sequences"
                          + (f", repeating every {self.period:.2f} s" if self.period else ""))
        for t, kind, key, seq, i in self._events():
            if not self.clock.sleep_until(t, self.stop_event):
                return
            if kind == "view":
                self.worker.submit_view(seq, i, key=key, available=self.clock.wall(t))
            else:
                self.worker.submit(seq, self.clock.wall(t), key=key)
                with self._lock:
                    self.last = (key, seq)
        self._set("ended", "no more probe sequences in the recording")

    def recapture(self):
        with self._lock:
            last = self.last
        if last is None:
            raise InputError("recapture", "no probe sequence has been taken yet")
        key, seq = last
        self.worker.submit(seq, key=f"{key} (recaptured)", force=True, reason="recapture")
        return {"message": f"recapturing from {seq.id}"}


def read_env_probe(path, height, repair=False):
    """The map of an environment map file as the probe hands it on: (h, 2h, 3) float32, h at
    most ``height`` (taken down by area); NaN, Inf and negative pixels refused, or replaced
    with ``repair`` (``envmap.read_envmap``: the one policy for map files).

    Raises
    ------
    InputError
        Naming the file, for one that cannot be read as a map.
    """
    from ar_relight.envmap import downsample_area, read_envmap

    env = read_envmap(path, repair=repair)
    if env.shape[0] > height:
        env = downsample_area(env, height)
    return env


class EnvProbe(_Thread):
    """An environment map file as the probe: read at the start and again on recapture.

    ``first``: the map already read (:func:`read_env_probe`, by a set-up that checks it before
    anything slow), used for the first lighting instead of reading the file again.
    """

    name = "probe"

    def __init__(self, path, worker, height, first=None, repair=False):
        self.path, self.worker, self.height, self.repair = Path(path), worker, height, repair
        self._first = first
        super().__init__()

    def describe(self):
        return f"environment map {self.path.name}"

    def _read(self):
        return read_env_probe(self.path, self.height, self.repair)

    def initial(self):
        env, self._first = self._first, None  # the map is not kept past its first use
        self.worker.submit_env(self._read() if env is None else env, self.path.name)
        return True

    def start(self):  # nothing runs between recaptures
        self._set("live", "read at start and on recapture")

    def recapture(self):
        self.worker.submit_env(self._read(), f"{self.path.name} (re-read)", force=True,
                               reason="recapture")
        return {"message": f"re-reading {self.path}"}


def probe_kind(spec, what="probe", device=True):
    """What a live session's ``probe`` names: 'recording', 'env' (.exr/.hdr) or 'device'
    ('camera:N'; refused where ``device`` is False, as for the fallback of a probe camera);
    anything else is a ParameterError naming ``what``."""
    text = str(spec)
    if text.startswith("camera:") and device:
        device_index(text[7:], what, shown=text)
        return "device"
    p = Path(text)
    if text.strip() and _recording_folder(p, what):
        return "recording"
    if p.suffix.lower() in (".exr", ".hdr"):
        if not p.is_file():
            raise ParameterError(what, f"{p} does not exist")
        return "env"
    camera = " nor a probe camera (camera:N)" if device else ""
    raise ParameterError(what, f"{text!r} is neither a recording folder{',' if device else ''}"
                               f" {'an' if device else 'nor an'} environment map (.exr, .hdr)"
                               f"{camera}")


def open_recording(spec, what):
    """The recording at ``spec``; one that cannot be read is a ParameterError naming the
    parameter ``what`` that gave it."""
    try:
        return load_recording(spec)
    except InputError:
        raise
    except OSError as e:
        raise ParameterError(what, f"cannot read recording {spec}: {e}") from None

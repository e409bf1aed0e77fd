"""Where ``ar-relight view`` takes its light from: a map file, re-read when it changes, or a
recording's capture, one probe sequence's map at a time.

Each source says which maps it offers (:attr:`choices`, the page's ``light`` select) and hands
out a new :class:`ViewMap` from :meth:`poll` when the light changes (a file rewritten, another
sequence chosen), None otherwise. A map is kept twice: at the lighting's height, and at up to
:data:`SKY_HEIGHT` rows for the skybox, whose pixels are much smaller than the lighting's.
"""

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.errors import ArRelightError, InputError, ParameterError
from ar_relight.core.recording import MANIFEST
from ar_relight.envmap import downsample_area
from ar_relight.pipeline.sources import read_env_probe

log = logging.getLogger(__name__)

# Rows of the map drawn as the skybox (a 2048 × 1024 map: 0.18° a pixel, about two of the
# view's pixels at its 40° field and 480 rows).
SKY_HEIGHT = 1024


@dataclass
class ViewMap:
    """One light: ``env`` (h, 2h, 3) float32 at the lighting's height and ``sky`` (the same
    map at up to :data:`SKY_HEIGHT` rows), scene-linear, world frame (Z up); ``name`` what
    the page shows; ``reason`` why it came (``"start"``, ``"file changed"``, ``"chosen"``);
    ``read_ms`` what reading or capturing it took."""

    env: np.ndarray
    sky: np.ndarray
    name: str
    reason: str
    read_ms: float


class MapFile:
    """An environment map file (EXR or HDR), read at the start and again whenever its
    modification time or size changes; a rewrite that cannot be read (half written by a tool
    that does not write atomically) keeps the last map and says so once."""

    def __init__(self, path, height=MAP_HEIGHT, repair=False):
        self.path, self.height, self.repair = Path(path), int(height), bool(repair)
        self._stamp = self._pending = None
        self.error = None
        self.choices = ((self.path.name, self.path.name),)
        self.current = self.path.name
        self._read("start")  # a file that cannot be read is refused now (InputError)

    def describe(self):
        return f"environment map {self.path} (re-read when it changes)"

    def _stat(self):
        try:
            st = self.path.stat()
        except OSError:
            return None
        return st.st_mtime_ns, st.st_size

    def _read(self, reason):
        t0 = time.perf_counter()
        stamp = self._stat()
        sky = read_env_probe(self.path, SKY_HEIGHT, self.repair)
        env = downsample_area(sky, self.height) if sky.shape[0] > self.height else sky
        self._stamp = stamp
        self._pending = ViewMap(env, sky, self.path.name, reason,
                                (time.perf_counter() - t0) * 1e3)

    def choose(self, name):
        if name != self.current:
            raise ParameterError("light", f"unknown map {name!r}; this view has "
                                          f"{self.current!r}")

    def poll(self):
        """A new :class:`ViewMap` when the file changed since it was last read, else None."""
        pending, self._pending = self._pending, None
        if pending is not None:
            return pending
        stamp = self._stat()
        if stamp == self._stamp:
            return None
        try:
            self._read("file changed")
        except InputError as e:
            self._stamp = stamp  # said once per rewrite, the last good map kept
            self.error = f"{e}; the last map is kept"
            log.warning("%s", self.error)
            return None
        self.error = None
        return self.poll()


class RecordingMaps:
    """A recording's probe sequences, each captured into its map the first time it is chosen
    (the first at the start), as ``ar-relight capture`` makes it; moved from where the probe
    stood to the object when the manifest says where that was (``parallax``, a callable on
    a map, or None: taken as seen)."""

    def __init__(self, root, height=MAP_HEIGHT):
        from ar_relight.capture import ProbeCapture
        from ar_relight.capture.probe import check_capture
        from ar_relight.capture.response import probe_camera_response
        from ar_relight.core.calibration import read_calibration
        from ar_relight.core.recording import load_recording

        self.recording = rec = load_recording(root)
        if not rec.probe_sequences:
            raise InputError(Path(root) / MANIFEST, "the recording has no probe sequences")
        self.calibration = read_calibration(rec.probe_calibration)
        for seq in rec.probe_sequences:
            check_capture(self.calibration, seq, height, where=f"probe sequence {seq.id}")
        self.response, self.response_source = probe_camera_response(rec)
        self.capture = ProbeCapture(self.calibration, self.response, height)
        self.parallax = None
        self.choices = tuple((s.id, f"{s.id} ({s.complete_s:.1f} s)")
                             for s in rec.probe_sequences)
        self._maps = {}
        self._lock = threading.Lock()
        self.current = None
        self._wanted = (rec.probe_sequences[0].id, "start")
        self.error = None

    @property
    def probe_position_m(self):
        """Where the manifest says the probe stood ((3,) metres, world frame), or None."""
        return self.recording.probe_position_m

    def describe(self):
        return (f"recording {self.recording.root} ({len(self.choices)} probe sequences; "
                f"response {self.response_source})")

    def choose(self, name):
        """Take the light of probe sequence ``name`` next (captured at the next poll)."""
        if name not in dict(self.choices):
            raise ParameterError("light", f"unknown probe sequence {name!r}; the recording "
                                          f"has {', '.join(n for n, _ in self.choices)}")
        with self._lock:
            self._wanted = (name, "chosen")

    def poll(self):
        """The chosen sequence's :class:`ViewMap` when the choice changed, else None."""
        with self._lock:
            wanted, self._wanted = self._wanted, None
        if wanted is None or wanted[0] == self.current:
            return None
        name, reason = wanted
        t0 = time.perf_counter()
        env = self._maps.get(name)
        if env is None:
            from ar_relight.capture import load_sequence

            seq = next(s for s in self.recording.probe_sequences if s.id == name)
            try:
                env = self.capture.capture(load_sequence(seq), f"probe sequence {name}").env
            except ArRelightError as e:
                self.error = f"probe sequence {name}: {e}; the last map is kept"
                log.warning("%s", self.error)
                return None
            if self.parallax is not None:
                env = self.parallax(env)
            self._maps[name] = env
        self.current, self.error = name, None
        return ViewMap(env, env, name, reason, (time.perf_counter() - t0) * 1e3)


def view_source(spec, height=MAP_HEIGHT, repair=False):
    """The light of ``ar-relight view``'s ENV: a map file (``.exr``, ``.hdr``) or a recording
    folder; anything else is an InputError naming it."""
    p = Path(spec)
    if p.is_dir():
        if not (p / MANIFEST).is_file():
            raise InputError(p, f"a folder that is not a recording (no {MANIFEST}); ENV is an "
                                f"environment map (.exr, .hdr) or a recording folder")
        return RecordingMaps(p, height)
    if p.suffix.lower() not in (".exr", ".hdr"):
        raise InputError(p, "ENV is an environment map (.exr, .hdr) or a recording folder")
    if not p.is_file():
        raise InputError(p, "environment map not found")
    return MapFile(p, height, repair)

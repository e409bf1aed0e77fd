"""A video file written atomically: frames go to a temporary file renamed only when complete.

An interrupted or failed run removes the temporary file, so no truncated video ever sits
under the final name pretending to be the whole session: any exception in the block (Ctrl-C
and SIGTERM included), a frame the encoder could not write (a full disk), a video that does
not read back with every frame. A session without a frame leaves no file (an .mp4 without
frames does not open).
"""

import contextlib
import logging
import queue
import threading
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.atomic import atomic_path, cannot_grow
from ar_relight.core.errors import InputError

log = logging.getLogger(__name__)

# MPEG-4 Part 2 in an .mp4: the one encoder OpenCV's pip wheels always carry.
FOURCC = "mp4v"

# OpenCV logs a warning line for each frame FFmpeg fails to write: while a sink is open its
# log stops at errors, the sink reporting the failure itself, once. Counted: sinks may nest.
_quiet = {"open": 0, "level": None}
_quiet_lock = threading.Lock()


@contextlib.contextmanager
def _opencv_warnings_off():
    """OpenCV's log at errors only while the block runs (and any other sink's is open)."""
    with _quiet_lock:
        if _quiet["open"] == 0:
            _quiet["level"] = cv2.utils.logging.getLogLevel()
            cv2.utils.logging.setLogLevel(min(_quiet["level"], cv2.utils.logging.LOG_LEVEL_ERROR))
        _quiet["open"] += 1
    try:
        yield
    finally:
        with _quiet_lock:
            _quiet["open"] -= 1
            if _quiet["open"] == 0:
                cv2.utils.logging.setLogLevel(_quiet["level"])


class VideoSink:
    """Write RGB frames to ``path`` (.mp4) at ``fps``; encoding runs on its own thread.

    Use as a context manager; :meth:`write` takes (H, W, 3) uint8 RGB frames of ``size``
    (width, height). The file appears at ``path`` when the block exits normally, every frame
    in it; otherwise nothing does.

    Raises
    ------
    InputError
        On entry, when ``path`` cannot be written (:func:`~ar_relight.core.atomic.check_target`)
        or OpenCV cannot open a writer for it; from :meth:`write` or on exit, when a frame
        could not be written (the disk full: the file system's reason is given) or the
        finished video does not read back with every frame.
    """

    def __init__(self, path, fps, size):
        self.path = Path(path)
        if self.path.suffix.lower() != ".mp4":
            raise InputError(self.path, "the composite video is an .mp4 file")
        if not (np.isfinite(fps) and fps > 0):
            raise InputError("fps", f"expected a positive frame rate, got {fps!r}")
        self.fps, self.size = float(fps), (int(size[0]), int(size[1]))
        self.frames = 0
        self._stack = contextlib.ExitStack()
        self._queue = queue.Queue(maxsize=4)
        self._error = None

    def __enter__(self):
        self._tmp = self._stack.enter_context(atomic_path(self.path, "the video"))
        try:
            self._stack.enter_context(_opencv_warnings_off())
            self._writer = cv2.VideoWriter(str(self._tmp), cv2.VideoWriter_fourcc(*FOURCC),
                                           self.fps, self.size)
            if not self._writer.isOpened():
                raise InputError(self.path, f"OpenCV cannot open a {FOURCC} video writer for it")
            self._thread = threading.Thread(target=self._run, name="video-encode", daemon=True)
            self._thread.start()
        except BaseException as e:  # the temporary goes: nothing is renamed
            self._abandon(e)
            raise
        return self

    def _run(self):
        """The encoder thread: write each queued frame until the None that ends the queue.
        After a failure it only drains the queue; the error reaches the next :meth:`write`."""
        written = 0
        while (item := self._queue.get()) is not None:
            if self._error is not None:
                continue
            try:
                ok = self._writer.write(cv2.cvtColor(item, cv2.COLOR_RGB2BGR))
            except Exception as e:  # any failure is the producer's to see
                self._error = e
                continue
            if ok is False:  # FFmpeg failed to write it: say why the file cannot grow
                reason = cannot_grow(self._tmp) or "the encoder could not write it"
                self._error = InputError(self.path, f"cannot write the video: frame "
                                                    f"{written + 1} not written ({reason})")
            written += 1

    def write(self, frame_rgb):
        """Queue one frame (copied by the caller if it will be reused)."""
        if self._error is not None:
            raise self._error
        if frame_rgb.shape != (self.size[1], self.size[0], 3) or frame_rgb.dtype != np.uint8:
            raise InputError("frame", f"expected ({self.size[1]}, {self.size[0]}, 3) uint8, got "
                                      f"{frame_rgb.shape} {frame_rgb.dtype}")
        self._queue.put(frame_rgb)
        self.frames += 1

    def __exit__(self, kind, value, tb):
        error = value
        try:
            self._finish()
            if error is None:
                error = self._error or self._read_back_problem()
        except BaseException as e:  # e.g. a second Ctrl-C while finishing: still abandoned
            error = error or e
        if error is None:
            self._stack.close()  # renames onto the final name
            log.info("wrote %s (%d frames)", self.path, self.frames)
            return False
        self._abandon(error)
        if isinstance(error, _NoFrames):
            log.warning("%s not written: no frames", self.path)
            return False
        # info, not warning: the error itself is the one line the user sees
        log.info("%s not written: the run stopped after %d frames", self.path, self.frames)
        if error is not value:
            raise error
        return False

    def _finish(self):
        """End the encoder thread (it writes what is queued) and close the file."""
        self._queue.put(None)
        self._thread.join()
        self._writer.release()

    def _read_back_problem(self):
        """Why the finished video is not to be kept (an error), or None: no frames (an .mp4
        without frames does not open), or it does not read back with every frame."""
        if self.frames == 0:
            return _NoFrames()
        reason = cannot_grow(self._tmp)  # first: FFmpeg logs its own line on a cut file
        if reason is not None:
            return InputError(self.path, f"cannot write the video: {reason}")
        cap = cv2.VideoCapture(str(self._tmp))
        try:
            count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
        finally:
            cap.release()
        if count == self.frames:
            return None
        return InputError(self.path, f"cannot write the video: {count} of {self.frames} "
                                     f"frames read back (the encoder did not finish it)")

    def _abandon(self, error):
        """Remove the temporary and undo the log level; the atomic write sees ``error`` (and
        raises its own error instead when the disk is full)."""
        self._stack.__exit__(type(error), error, error.__traceback__)


class _NoFrames(Exception):
    """A session ended before its first frame: no video is kept, and that is no error."""

"""A video file written atomically: frames go to a temporary file renamed only when complete.

An interrupted or failed run removes the temporary file, so no truncated video ever sits
under the final name pretending to be the whole session.
"""

import contextlib
import logging
import queue
import threading
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.atomic import atomic_path
from ar_relight.core.errors import InputError

log = logging.getLogger(__name__)

# MPEG-4 Part 2 in an .mp4: the one encoder OpenCV's pip wheels always carry.
FOURCC = "mp4v"


class VideoSink:
    """Write RGB frames to ``path`` (.mp4) at ``fps``; encoding runs on its own thread.

    Use as a context manager; :meth:`write` takes (H, W, 3) uint8 RGB frames of ``size``
    (width, height). The file appears at ``path`` when the block exits normally.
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
        tmp = self._stack.enter_context(atomic_path(self.path))
        self._writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*FOURCC), self.fps,
                                       self.size)
        if not self._writer.isOpened():
            self._stack.close()
            raise InputError(self.path, f"OpenCV cannot open a {FOURCC} video writer for it")
        self._thread = threading.Thread(target=self._run, name="video-encode", daemon=True)
        self._thread.start()
        return self

    def _run(self):
        while (item := self._queue.get()) is not None:
            try:
                self._writer.write(cv2.cvtColor(item, cv2.COLOR_RGB2BGR))
            except cv2.error as e:  # reported to the writer of the next frame
                self._error = e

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
        self._queue.put(None)
        self._thread.join()
        self._writer.release()
        if kind is None and self._error is not None:
            kind = type(self._error)
        if kind is None:
            self._stack.close()  # renames onto the final name
            log.info("wrote %s (%d frames)", self.path, self.frames)
        else:  # the temporary file is removed: no partial video under the final name
            self._stack.__exit__(kind, value, tb)
            log.warning("%s not written: the run stopped after %d frames", self.path,
                        self.frames)
        if self._error is not None and value is None:
            raise self._error
        return False

"""What native libraries print while they read a file, caught rather than shown.

OpenCV's decoders (libjpeg's "Corrupt JPEG data: ...", libpng's errors) and OpenEXR's core
report a bad file on the process's stderr (file descriptor 2) before they return or raise:
shown, those lines would add to a refusal that is one line, and they are the only sign that
libjpeg filled a damaged scan with grey. So a read runs inside :func:`caught`, which points
descriptor 2 at a temporary file and gives the read the lines written while it ran.

Reads on several threads (a view's frames decode in parallel: OpenCV releases the GIL) share
one redirection, counted: the first in points descriptor 2 at the file, the last out puts it
back, and each read gets the bytes written during its own window. A window that overlapped
another read is marked ``shared``: its lines may be the other read's, so a caller that would
refuse its file on them reads it again alone (``caught(alone=True)`` waits until no other read
runs and holds new ones back meanwhile). Python's own ``sys.stderr`` writes to descriptor 2
too: a line of this package's log (``LEVEL ar_relight...``, the CLI's format) that another
thread writes during a window is passed on to the real stderr, once; any other line is the
read's, and logged at DEBUG.
"""

import contextlib
import io
import logging
import os
import re
import sys
import tempfile
import threading
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

# A line of this package's own log as the CLI formats it: never a native library's.
_OURS = re.compile(r"^(?:DEBUG|INFO|WARNING|ERROR|CRITICAL) ar_relight[.:]")


@dataclass
class Window:
    """What was printed while one read ran: ``lines`` (stripped, non-empty; set when the
    read's block ends) and whether another read ran at the same time (``shared``)."""

    lines: list = field(default_factory=list)
    shared: bool = False


class _Redirection:
    """Descriptor 2 pointed at one temporary file while any read runs (module's doc)."""

    def __init__(self):
        self._cond = threading.Condition()
        self._active = 0       # reads in their windows
        self._entered = 0      # windows begun, ever: a change during a window means overlap
        self._alone = False    # a read that must run alone holds the others back
        self._file = self._saved = None
        self._passed = 0       # bytes of the file already looked at for lines to pass on

    def _start(self):
        sys.stdout.flush()
        sys.stderr.flush()
        self._saved = os.dup(2)
        self._file = tempfile.TemporaryFile()
        self._passed = 0
        os.dup2(self._file.fileno(), 2)

    def _stop(self):
        sys.stderr.flush()
        os.dup2(self._saved, 2)
        os.close(self._saved)
        self._file.close()
        self._file = self._saved = None

    def _pass_on(self, data):
        """Write this package's own log lines among ``data`` to the real stderr."""
        ours = [line for line in data.decode("utf-8", "replace").splitlines(keepends=True)
                if _OURS.match(line)]
        if ours:
            os.write(self._saved, "".join(ours).encode())

    @contextlib.contextmanager
    def window(self, alone=False):
        with self._cond:
            self._cond.wait_for(lambda: not self._alone and not (alone and self._active))
            self._alone = alone
            if self._active == 0:
                self._start()
            self._active += 1
            self._entered += 1
            entered, shared = self._entered, self._active > 1
            start = os.fstat(self._file.fileno()).st_size
        w = Window(shared=shared)
        try:
            yield w
        finally:
            with self._cond:
                sys.stderr.flush()
                fd = self._file.fileno()
                end = os.fstat(fd).st_size
                data = os.pread(fd, end - start, start) if end > start else b""
                self._pass_on(data[max(self._passed - start, 0):])
                self._passed = max(self._passed, end)
                w.shared = w.shared or self._entered != entered
                self._active -= 1
                if alone:
                    self._alone = False
                if self._active == 0:
                    self._stop()
                self._cond.notify_all()
            text = data.decode("utf-8", "replace")
            w.lines = [line.strip() for line in text.splitlines()
                       if line.strip() and not _OURS.match(line)]
            for line in w.lines:
                log.debug("native library: %s", line)


_REDIRECTION = _Redirection()


def caught(alone=False):
    """A context manager yielding a :class:`Window`: what descriptor 2 receives while the
    block runs (see the module's doc; ``alone``: no other read runs meanwhile)."""
    return _REDIRECTION.window(alone)


def quietly(read, alone=False):
    """Call ``read()`` with what native libraries print caught (descriptor 2, and Python's
    ``sys.stdout``, where OpenEXR's binding prints, when on the main thread).

    Returns
    -------
    value : what ``read`` returned, or None when it raised.
    error : the exception it raised, or None.
    window : :class:`Window`, its ``lines`` what was printed meanwhile.
    """
    value = error = None
    out = io.StringIO()
    on_main = threading.current_thread() is threading.main_thread()
    with caught(alone) as window, (contextlib.redirect_stdout(out) if on_main
                                   else contextlib.nullcontext()):
        try:
            value = read()
        except Exception as e:  # every failure of a native reader is the file's
            error = e
    window.lines += [line.strip() for line in out.getvalue().splitlines() if line.strip()]
    return value, error, window

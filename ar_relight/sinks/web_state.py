"""What the live viewer's producers publish and its handlers read: the newest frame, stats,
status, environment map and probe picture under one lock, the records of frames sent, and the
loop's wake-up events (the threading model is in :mod:`ar_relight.sinks.web`)."""

import asyncio
import contextlib
import functools
import json
import math
import threading
from collections import deque

MAX_SENT_RECORDS = 10_000
LATENCY_WINDOW = 60  # sent records behind stream_latency_ms

dumps = functools.partial(json.dumps, allow_nan=False, separators=(",", ":"))


class ViewerState:
    """The slots the producer threads fill and the loop thread reads.

    Guarded by :attr:`lock`: ``frame`` (sequence number, jpeg bytes, meta), ``seq``,
    ``stats``, ``status`` (kind -> message), ``envmap`` (png bytes, version), ``probe_image``
    (jpeg bytes, number), ``sent`` (records of the frames written) and ``recent`` ((t_capture,
    t_sent) behind the latency figures). Owned by the loop thread once started: ``loop``,
    ``frame_event`` and ``change_event`` (fresh ones swapped in at every :meth:`pulse`),
    ``clients`` (open MJPEG streams), ``next_client`` and ``stopping``.
    """

    def __init__(self):
        self.lock = threading.Lock()
        self.frame = None
        self.seq = 0
        self.stats = {}
        self.status = {}
        self.envmap = None
        self.probe_image = None
        self.sent = deque(maxlen=MAX_SENT_RECORDS)
        self.recent = deque(maxlen=LATENCY_WINDOW)
        self._wake_pending = False
        self.loop = None
        self.frame_event = self.change_event = None
        self.clients = 0
        self.next_client = 0
        self.stopping = False

    def put(self, name, value):
        """Any thread: replace slot ``name`` with ``value`` and wake the loop."""
        with self.lock:
            setattr(self, name, value)
        self.kick()

    def put_frame(self, data, meta):
        """Any thread: a new frame, replacing any not yet sent."""
        with self.lock:
            self.seq += 1
            self.frame = (self.seq, data, meta)
        self.kick()

    def put_status(self, kind, message):
        """Any thread: ``kind``'s banner message, or none (``message`` None)."""
        with self.lock:
            if message is None:
                self.status.pop(str(kind), None)
            else:
                self.status[str(kind)] = str(message)
        self.kick()

    def record_sent(self, meta, t_sent, client):
        """Loop thread: frame ``meta`` written to ``client`` at ``t_sent``."""
        with self.lock:
            self.sent.append({"index": meta["index"],
                              "lighting_version": meta["lighting_version"],
                              "t_capture": meta["t_capture"], "t_sent": t_sent,
                              "client": client})
            self.recent.append((meta["t_capture"], t_sent))

    def drain_sent(self):
        """Any thread: the records of frames sent since the last call, oldest first."""
        with self.lock:
            records = list(self.sent)
            self.sent.clear()
        return records

    def kick(self):
        # Any thread: wake the loop once for however many publications happen before it runs.
        loop = self.loop
        if loop is None:
            return
        with self.lock:
            if self._wake_pending:
                return
            self._wake_pending = True
        with contextlib.suppress(RuntimeError):  # loop closed: the viewer has stopped
            loop.call_soon_threadsafe(self._wake)

    def _wake(self):
        with self.lock:
            self._wake_pending = False
        self.pulse()

    def pulse(self):
        # Loop thread. Each waiter holds the event current when it looked; swapping in a fresh
        # one before setting the old wakes exactly the waiters that may have missed something.
        if self.frame_event is None:
            return
        frame_event, change_event = self.frame_event, self.change_event
        self.frame_event, self.change_event = asyncio.Event(), asyncio.Event()
        frame_event.set()
        change_event.set()

    def merged(self):
        """The published stats with the server's own fields (what /ws and /api/stats send)."""
        with self.lock:
            merged = dict(self.stats)
            status = dict(self.status)
            envmap_version = None if self.envmap is None else self.envmap[1]
            probe_image = None if self.probe_image is None else self.probe_image[1]
            latencies = sorted((sent - capture) * 1000.0 for capture, sent in self.recent)
        merged.update(clients=self.clients,
                      stream_latency_ms={"median": percentile(latencies, 50),
                                         "p95": percentile(latencies, 95)},
                      status=status, envmap_version=envmap_version)
        if probe_image is not None:  # only sessions with a probe camera have one
            merged["probe_image"] = probe_image
        return merged


def percentile(sorted_values, q):
    """Linearly interpolated percentile of an ascending list; None when it is empty."""
    if not sorted_values:
        return None
    pos = (len(sorted_values) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    value = sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)
    return round(value, 3)


def jsonable(value):
    """A deep copy of ``value`` that strict JSON can encode (NaN and infinities become null)."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # NumPy scalars and arrays
        return jsonable(value.tolist())
    return str(value)

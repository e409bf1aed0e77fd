"""Live browser viewer: the composite as an MJPEG stream, its stats over a WebSocket, controls.

Threading model
---------------
The server is an aiohttp application on an asyncio event loop that runs on its own daemon
thread, named ``"web"``. The pipeline never touches that loop: its threads call the
thread-safe :meth:`WebViewer.publish_frame`, :meth:`~WebViewer.publish_stats`,
:meth:`~WebViewer.publish_envmap` and :meth:`~WebViewer.set_status`, which store the newest
value under a lock and schedule one wake-up on the loop with ``call_soon_threadsafe`` (at
most one is pending at a time, however fast the producer is). Publishing never waits for a
client, so a slow or stalled browser cannot hold up the pipeline.

Delivery is latest-only. There is a single frame slot, not a queue: each MJPEG client, once
its previous write has drained, sends whatever frame is newest and skips those it missed. What
a viewer shows is therefore at most one frame behind the producer (plus what sits in the
socket buffers), never a growing backlog.

Each part of the stream normally carries ``Content-Length``, ``X-Frame-Index`` and
``X-Lighting-Version``. Browsers (an ``Accept`` that lists ``image/`` types) get a different
framing: Chromium displays a part only once it has parsed the next part's headers, so the
next part's (plain) headers are sent right after each frame, and the newest frame shows at
once rather than when the one after it arrives, or never if the producer pauses.

The page's controls come from one table (:mod:`ar_relight.sinks.controls`) that the session
hands over: the page builds its widgets from ``/api/controls``, and ``POST /api/control``
accepts only the table's names. A control runs in the loop's default executor, so a slow one
never stalls the streams. aiohttp itself is imported by :meth:`WebViewer.start`, which keeps
``import ar_relight.sinks`` cheap.

Where each part lives: the published slots and their lock in :mod:`~ar_relight.sinks.web_state`,
the endpoints in :mod:`~ar_relight.sinks.web_handlers`, the loop's thread in
:mod:`~ar_relight.sinks.web_server`, the host check in :mod:`~ar_relight.sinks.hosts`.
"""

import logging
import threading

from ar_relight.core.params import Param
from ar_relight.core.validate import check_int
from ar_relight.sinks.controls import check_controls
from ar_relight.sinks.hosts import as_literal, check_host, is_loopback
from ar_relight.sinks.web_handlers import Handlers
from ar_relight.sinks.web_server import ServerThread
from ar_relight.sinks.web_state import ViewerState, jsonable

log = logging.getLogger(__name__)

# This machine only unless asked: the page's controls change the session.
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
PAGES = ("index.html", "view.html")  # what a viewer may serve at "/" (sinks/static)
# 80: what bench live's glass-to-glass figures (BENCHMARKS.md) were measured at.
JPEG_QUALITY = Param("jpeg_quality", 80, "stream JPEG quality", lo=1, hi=100, metavar="Q")


class WebViewer:
    """Serve the live composite, its stats and its controls to browsers.

    Parameters
    ----------
    host : str
        Address to listen on, checked at once by :func:`~ar_relight.sinks.hosts.check_host`
        (a literal address of this machine, or a name known without the network). Anything
        but a loopback address makes the viewer reachable from other machines, which is
        warned about then.
    port : int
        TCP port; 0 picks a free one (see :attr:`url`).
    on_control : callable, optional
        ``on_control(name, value) -> dict | None``, run instead of the control's own
        :meth:`~ar_relight.sinks.controls.Control.run` once ``name`` is found in the table;
        None (the default): the entry runs. Either runs on an executor thread for each
        ``POST /api/control``; an :class:`~ar_relight.core.errors.ArRelightError` raised
        answers 400 with its message, a returned dict is merged into the 200 answer.
    title : str
        Shown in the page's title bar.
    controls : sequence of :class:`~ar_relight.sinks.controls.Control`
        The page's controls, in order (see :meth:`set_controls`); none by default.
    page : str
        The page served at ``/``, a file of ``sinks/static``: ``index.html`` (the live
        composite, the default) or ``view.html`` (``ar-relight view``'s object in its map).

    Notes
    -----
    Endpoints: ``/`` (the page), ``/stream.mjpg`` (MJPEG, latest frame only), ``/ws`` (stats
    pushed as JSON), ``/api/stats`` (the same JSON on request), ``/api/controls`` (the control
    table, as :func:`~ar_relight.sinks.controls.describe_controls` gives it), ``/api/control``
    (POST ``{"name": ..., "value": ...}``), ``/envmap.png``, ``/probe.jpg`` (a probe
    camera's last bracket) and ``/static/...``.
    """

    def __init__(self, host=DEFAULT_HOST, port=DEFAULT_PORT, on_control=None,
                 title="ar-relight live", controls=(), page="index.html"):
        port = check_int(port, "port", 0, 65535)
        addresses = check_host(host)
        if on_control is not None and not callable(on_control):
            raise TypeError(f"on_control must be callable, got {on_control!r}")
        self.host, self.port = as_literal(host) or host.strip(), port  # [::1] as ::1
        if not is_loopback(addresses):
            log.warning("the live viewer listens on %s: it is reachable from other machines "
                        "on the network, without any authentication", self.host or "*")
        self.on_control = on_control
        self.title = str(title)
        if page not in PAGES:
            raise ValueError(f"page must be one of {', '.join(PAGES)}, got {page!r}")
        self.page = page
        self._controls = check_controls(controls)
        self._state = ViewerState()  # shared with the producer threads, under its lock
        self._server = self._thread = None  # the loop's ServerThread and its thread
        self._stopped = False

    # ------------------------------------------------------------------ lifecycle

    def start(self):
        """Start serving on a daemon thread named "web"; return once listening.

        Returns
        -------
        WebViewer
            ``self``.

        Raises
        ------
        ParameterError
            ``port`` when the port cannot be bound (in use, not allowed), ``host`` when the
            host name does not resolve or is no address of this machine.
        """
        if self._server is not None:
            raise RuntimeError("WebViewer.start() may be called once")
        handlers = Handlers(self._state, self, self.title, self.page)
        self._server = ServerThread(handlers, self._state, self.host, self.port)
        try:
            self._server.start()
        except BaseException:
            self._stopped = True
            raise
        finally:
            self._thread = self._server.thread
        log.info("live viewer at %s", self.url)
        return self

    def stop(self, timeout=0.5):
        """Close every stream and WebSocket, stop the loop and join its thread.

        Returns within about ``timeout`` + 0.2 s even with clients connected (streams are
        cancelled once the graceful part of the budget is spent). Calling it again, or
        before :meth:`start`, does nothing.

        Parameters
        ----------
        timeout : float
            Seconds allowed for the shutdown.
        """
        if self._stopped or self._server is None:
            self._stopped = True
            return
        if threading.current_thread() is self._thread:
            raise RuntimeError("WebViewer.stop() cannot be called from the viewer's own loop")
        self._stopped = True
        self._server.stop(max(0.0, float(timeout)))
        log.info("live viewer stopped")

    def __enter__(self):
        if self._server is None:
            self.start()
        return self

    def __exit__(self, kind, value, tb):
        self.stop()

    @property
    def url(self):
        """``http://HOST:PORT/``, with the port actually bound once started."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        bound = None if self._server is None else self._server.bound_port
        return f"http://{host}:{bound if bound is not None else self.port}/"

    @property
    def clients(self):
        """Number of open MJPEG streams."""
        return self._state.clients

    @property
    def controls(self):
        """The control table (a tuple of :class:`~ar_relight.sinks.controls.Control`)."""
        return self._controls

    def set_controls(self, controls):
        """Replace the control table (thread-safe): pages build their widgets from it when
        they connect, and the server takes only its names from now on.

        Parameters
        ----------
        controls : sequence of :class:`~ar_relight.sinks.controls.Control`
            In the order the page shows them; names must be distinct.
        """
        self._controls = check_controls(controls)  # one reference swap: readers see either

    # ------------------------------------------------------------------ producer side

    def publish_frame(self, jpeg, meta):
        """Offer a new JPEG; it replaces any frame not yet sent (thread-safe, non-blocking).

        Parameters
        ----------
        jpeg : bytes
            The encoded frame (any bytes-like object; it is not modified).
        meta : dict
            At least ``"index"`` (int), ``"t_capture"`` (``time.perf_counter()`` when the
            camera frame was captured) and ``"lighting_version"`` (int).
        """
        data = jpeg if isinstance(jpeg, bytes) else bytes(memoryview(jpeg))
        meta = {**meta, "index": int(meta["index"]), "t_capture": float(meta["t_capture"]),
                "lighting_version": int(meta["lighting_version"])}
        self._state.put_frame(data, meta)

    def publish_stats(self, stats):
        """Replace the stats the page shows (thread-safe, non-blocking).

        Parameters
        ----------
        stats : dict
            JSON-like; NumPy scalars and arrays become numbers and lists, non-finite floats
            null. The dict is copied, so the caller may reuse it.
        """
        if not isinstance(stats, dict):
            raise TypeError(f"stats must be a dict, got {type(stats).__name__}")
        self._state.put("stats", jsonable(stats))

    def publish_envmap(self, png, version):
        """Replace the environment map served at ``/envmap.png`` (thread-safe).

        Parameters
        ----------
        png : bytes
            The map, tone-mapped and PNG-encoded.
        version : int
            Lighting version it belongs to; the page reloads the image when it changes.
        """
        data = png if isinstance(png, bytes) else bytes(memoryview(png))
        self._state.put("envmap", (data, int(version)))

    def publish_probe_image(self, jpeg, number):
        """Replace the probe camera's picture served at ``/probe.jpg`` (thread-safe).

        Parameters
        ----------
        jpeg : bytes
            The last bracket, tone-mapped, JPEG-encoded.
        number : int
            Counts the pictures; the page reloads the image when it changes.
        """
        data = jpeg if isinstance(jpeg, bytes) else bytes(memoryview(jpeg))
        self._state.put("probe_image", (data, int(number)))

    def set_status(self, kind, message):
        """Show ``message`` in the page's banner under ``kind``; None clears it (thread-safe).

        Parameters
        ----------
        kind : str
            What the message is about, e.g. ``"camera"`` or ``"probe"``; one message a kind.
        message : str or None
            Text to show, or None to remove that kind's message.
        """
        self._state.put_status(kind, message)

    def sent(self):
        """Drain the records of JPEGs written to clients since the last call.

        Returns
        -------
        list of dict
            Oldest first, each ``{"index", "lighting_version", "t_capture", "t_sent",
            "client"}``; ``t_sent`` is ``time.perf_counter()`` after the write to that client
            drained. At most the last 10000 are kept.
        """
        return self._state.drain_sent()

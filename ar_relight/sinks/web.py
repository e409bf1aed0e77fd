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
"""

import asyncio
import concurrent.futures
import contextlib
import errno
import functools
import hashlib
import html
import ipaddress
import json
import logging
import math
import os
import socket
import threading
import time
import weakref
from collections import deque
from pathlib import Path

from ar_relight.core.errors import ArRelightError, ParameterError
from ar_relight.core.params import Param
from ar_relight.core.validate import check_int
from ar_relight.sinks.controls import check_controls, describe_controls, find_control

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"
BOUNDARY = "frame"
DELIMITER = f"--{BOUNDARY}\r\n".encode()
PLAIN_PART_HEAD = b"Content-Type: image/jpeg\r\n\r\n"  # the headers browsers get, sent early
MAX_SENT_RECORDS = 10_000
LATENCY_WINDOW = 60  # sent records behind stream_latency_ms
WS_MIN_INTERVAL_S = 0.1  # at most 10 stats pushes a second per page
WS_MAX_INTERVAL_S = 1.0  # and at least one a second, changed or not
WS_CLOSE_TIMEOUT_S = 0.2  # how long a closing WebSocket waits for the page's reply
WS_HEARTBEAT_S = 10.0  # pings drop pages whose machine vanished without closing
LIVENESS_S = 1.0  # how often an idle stream checks that its client is still there
HTTP_SHUTDOWN_TIMEOUT_S = 0.1  # per connection, after the streams have been ended

_dumps = functools.partial(json.dumps, allow_nan=False, separators=(",", ":"))


# This machine only unless asked: the page's controls change the session.
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
# 80: what bench live's glass-to-glass figures (BENCHMARKS.md) were measured at.
JPEG_QUALITY = Param("jpeg_quality", 80, "stream JPEG quality", lo=1, hi=100, metavar="Q")


class WebViewer:
    """Serve the live composite, its stats and its controls to browsers.

    Parameters
    ----------
    host : str
        Address to listen on, checked at once by :func:`check_host` (a literal address of
        this machine, or a name known without the network). Anything but a loopback address
        makes the viewer reachable from other machines, which is warned about then.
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

    Notes
    -----
    Endpoints: ``/`` (the page), ``/stream.mjpg`` (MJPEG, latest frame only), ``/ws`` (stats
    pushed as JSON), ``/api/stats`` (the same JSON on request), ``/api/controls`` (the control
    table, as :func:`~ar_relight.sinks.controls.describe_controls` gives it), ``/api/control``
    (POST ``{"name": ..., "value": ...}``), ``/envmap.png``, ``/probe.jpg`` (a probe
    camera's last bracket) and ``/static/...``.
    """

    def __init__(self, host=DEFAULT_HOST, port=DEFAULT_PORT, on_control=None,
                 title="ar-relight live", controls=()):
        port = check_int(port, "port", 0, 65535)
        addresses = check_host(host)
        if on_control is not None and not callable(on_control):
            raise TypeError(f"on_control must be callable, got {on_control!r}")
        self.host, self.port = _literal(host) or host.strip(), port  # [::1] as ::1
        if not all(ipaddress.ip_address(a).is_loopback for a in addresses):
            log.warning("the live viewer listens on %s: it is reachable from other machines "
                        "on the network, without any authentication", self.host or "*")
        self.on_control = on_control
        self.title = str(title)
        self._controls = check_controls(controls)

        # Shared with the producer threads; everything below is guarded by _lock.
        self._lock = threading.Lock()
        self._frame = None  # (sequence number, jpeg bytes, meta)
        self._seq = 0
        self._stats = {}
        self._status = {}
        self._envmap = None  # (png bytes, version)
        self._probe_image = None  # (jpeg bytes, number): a probe camera's last bracket
        self._sent = deque(maxlen=MAX_SENT_RECORDS)
        self._recent = deque(maxlen=LATENCY_WINDOW)  # (t_capture, t_sent)
        self._wake_pending = False

        # Owned by the loop thread once started.
        self._loop = self._thread = self._runner = None
        self._bound_port = None
        self._frame_event = self._change_event = None
        self._clients = 0
        self._next_client = 0
        self._handlers = {}  # task of a stream / WebSocket handler -> future done when it ends
        self._transports = weakref.WeakSet()  # of every request, to abort on shutdown
        self._websockets = set()
        self._stopping = False
        self._stopped = False
        self._page_html = None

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
        if self._thread is not None:
            raise RuntimeError("WebViewer.start() may be called once")
        self._page_html = _page(self.title)
        loop = asyncio.new_event_loop()
        ready, outcome = threading.Event(), {}
        self._loop = loop
        self._thread = threading.Thread(target=self._run, args=(loop, ready, outcome),
                                        name="web", daemon=True)
        self._thread.start()
        ready.wait()
        error = outcome.get("error")
        if error is not None:
            self._thread.join()
            self._stopped = True
            if isinstance(error, socket.gaierror):
                raise ParameterError("host", f"cannot resolve {self.host!r}: {error}") \
                    from error
            if isinstance(error, OSError):
                reason = os.strerror(error.errno).lower() if error.errno else str(error)
                what = "host" if error.errno == errno.EADDRNOTAVAIL else "port"
                raise ParameterError(what, f"cannot listen on {self.host}:{self.port}: "
                                            f"{reason}") from error
            raise error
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
        if self._stopped or self._thread is None:
            self._stopped = True
            return
        if threading.current_thread() is self._thread:
            raise RuntimeError("WebViewer.stop() cannot be called from the viewer's own loop")
        self._stopped = True
        t0 = time.perf_counter()
        timeout = max(0.0, float(timeout))
        loop, thread = self._loop, self._thread
        if thread.is_alive():
            future = asyncio.run_coroutine_threadsafe(self._shutdown(timeout), loop)
            try:
                future.result(timeout + 0.1)
            except concurrent.futures.TimeoutError:
                future.cancel()
                log.warning("the live viewer did not shut down within %.1f s", timeout)
            except Exception:
                log.exception("error while shutting down the live viewer")
            with contextlib.suppress(RuntimeError):  # the loop already ended
                loop.call_soon_threadsafe(loop.stop)
            thread.join(max(0.05, t0 + timeout + 0.2 - time.perf_counter()))
        log.info("live viewer stopped")

    def __enter__(self):
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, kind, value, tb):
        self.stop()

    @property
    def url(self):
        """``http://HOST:PORT/``, with the port actually bound once started."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        port = self._bound_port if self._bound_port is not None else self.port
        return f"http://{host}:{port}/"

    @property
    def clients(self):
        """Number of open MJPEG streams."""
        return self._clients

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
        with self._lock:
            self._seq += 1
            self._frame = (self._seq, data, meta)
        self._kick()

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
        clean = _jsonable(stats)
        with self._lock:
            self._stats = clean
        self._kick()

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
        with self._lock:
            self._envmap = (data, int(version))
        self._kick()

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
        with self._lock:
            self._probe_image = (data, int(number))
        self._kick()

    def set_status(self, kind, message):
        """Show ``message`` in the page's banner under ``kind``; None clears it (thread-safe).

        Parameters
        ----------
        kind : str
            What the message is about, e.g. ``"camera"`` or ``"probe"``; one message a kind.
        message : str or None
            Text to show, or None to remove that kind's message.
        """
        with self._lock:
            if message is None:
                self._status.pop(str(kind), None)
            else:
                self._status[str(kind)] = str(message)
        self._kick()

    def sent(self):
        """Drain the records of JPEGs written to clients since the last call.

        Returns
        -------
        list of dict
            Oldest first, each ``{"index", "lighting_version", "t_capture", "t_sent",
            "client"}``; ``t_sent`` is ``time.perf_counter()`` after the write to that client
            drained. At most the last 10000 are kept.
        """
        with self._lock:
            records = list(self._sent)
            self._sent.clear()
        return records

    def _kick(self):
        # Any thread: wake the loop once for however many publications happen before it runs.
        loop = self._loop
        if loop is None:
            return
        with self._lock:
            if self._wake_pending:
                return
            self._wake_pending = True
        with contextlib.suppress(RuntimeError):  # loop closed: the viewer has stopped
            loop.call_soon_threadsafe(self._wake)

    def _wake(self):
        with self._lock:
            self._wake_pending = False
        self._pulse()

    def _pulse(self):
        # Loop thread. Each waiter holds the event current when it looked; swapping in a fresh
        # one before setting the old wakes exactly the waiters that may have missed something.
        if self._frame_event is None:
            return
        frame_event, change_event = self._frame_event, self._change_event
        self._frame_event, self._change_event = asyncio.Event(), asyncio.Event()
        frame_event.set()
        change_event.set()

    def _merged(self):
        """The published stats with the server's own fields (what /ws and /api/stats send)."""
        with self._lock:
            merged = dict(self._stats)
            status = dict(self._status)
            envmap_version = None if self._envmap is None else self._envmap[1]
            probe_image = None if self._probe_image is None else self._probe_image[1]
            latencies = sorted((sent - capture) * 1000.0 for capture, sent in self._recent)
        merged.update(clients=self._clients,
                      stream_latency_ms={"median": _percentile(latencies, 50),
                                         "p95": _percentile(latencies, 95)},
                      status=status, envmap_version=envmap_version)
        if probe_image is not None:  # only sessions with a probe camera have one
            merged["probe_image"] = probe_image
        return merged

    # ------------------------------------------------------------------ loop thread

    def _run(self, loop, ready, outcome):
        asyncio.set_event_loop(loop)
        try:
            try:
                loop.run_until_complete(self._setup())
            except BaseException as e:
                outcome["error"] = e
                return
            finally:
                ready.set()
            loop.run_forever()
        finally:
            self._close_loop(loop)

    @staticmethod
    def _close_loop(loop):
        try:
            tasks = asyncio.all_tasks(loop)
            for task in tasks:
                task.cancel()
            if tasks:
                loop.run_until_complete(asyncio.wait(tasks, timeout=0.1))
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            loop.close()

    async def _setup(self):
        from aiohttp import web

        self._frame_event, self._change_event = asyncio.Event(), asyncio.Event()

        @web.middleware
        async def track_transport(request, handler):
            if request.transport is not None:
                self._transports.add(request.transport)
            return await handler(request)

        app = web.Application(middlewares=[track_transport])
        app.router.add_get("/", self._handle_page)
        app.router.add_get("/stream.mjpg", self._handle_stream)
        app.router.add_get("/ws", self._handle_ws)
        app.router.add_get("/api/stats", self._handle_stats)
        app.router.add_get("/api/controls", self._handle_controls)
        app.router.add_post("/api/control", self._handle_control)
        app.router.add_get("/envmap.png", self._handle_envmap)
        app.router.add_get("/probe.jpg", self._handle_probe_image)
        app.router.add_static("/static/", STATIC_DIR)
        # handler_cancellation: a stream waiting for the next frame learns at once that its
        # client left, instead of at the next write.
        runner = web.AppRunner(app, access_log=None, handler_cancellation=True,
                               shutdown_timeout=HTTP_SHUTDOWN_TIMEOUT_S)
        await runner.setup()
        try:
            await web.TCPSite(runner, self.host, self.port).start()
        except BaseException:
            await runner.cleanup()
            raise
        self._runner = runner
        self._bound_port = runner.addresses[0][1]

    async def _shutdown(self, budget):
        from aiohttp import WSCloseCode

        loop = asyncio.get_running_loop()
        deadline = loop.time() + budget
        self._stopping = True
        self._pulse()  # streams and pushers see _stopping and return
        closing = [asyncio.ensure_future(ws.close(code=WSCloseCode.GOING_AWAY,
                                                  message=b"viewer stopped"))
                   for ws in list(self._websockets)]
        waiting = closing + list(self._handlers.values())
        if waiting:
            # A client that does not read keeps a write (or the close handshake) pending:
            # after the graceful share of the budget, cancel what is left.
            _, pending = await asyncio.wait(waiting, timeout=0.5 * budget)
            for future in closing:
                future.cancel()
            for task, done in list(self._handlers.items()):
                if not done.done():
                    task.cancel()
            if pending:
                await asyncio.wait(pending, timeout=max(0.02, 0.1 * budget))
        for future in closing:
            if future.done() and not future.cancelled():
                future.exception()  # retrieved: a failed close needs no report
        try:
            if self._runner is not None:
                await asyncio.wait_for(self._runner.cleanup(),
                                       timeout=max(0.05, deadline - loop.time() + 0.05))
        finally:
            # A client that stopped reading leaves a closed connection still holding unsent
            # data, waiting to flush: drop it, or its socket outlives the loop.
            for transport in list(self._transports):
                transport.abort()
            await asyncio.sleep(0)  # let the aborts close their sockets

    def _enter_handler(self):
        done = asyncio.get_running_loop().create_future()
        self._handlers[asyncio.current_task()] = done
        return done

    def _exit_handler(self, done):
        self._handlers.pop(asyncio.current_task(), None)
        if not done.done():
            done.set_result(None)

    # ------------------------------------------------------------------ handlers

    async def _handle_page(self, request):
        from aiohttp import web

        return web.Response(text=self._page_html, content_type="text/html",
                            headers={"Cache-Control": "no-cache"})

    async def _handle_stream(self, request):
        from aiohttp import web

        resp = web.StreamResponse(headers={
            "Content-Type": f"multipart/x-mixed-replace; boundary={BOUNDARY}",
            "Cache-Control": "no-store, no-cache, must-revalidate",
            "Pragma": "no-cache",
            "X-Accel-Buffering": "no",  # a reverse proxy must not buffer a live stream
        })
        await resp.prepare(request)
        # Chromium shows a part only once it has parsed the *next* part's headers, so with
        # per-part headers a browser would always show the frame before last, and never the
        # final frame of a pause. Browsers therefore get each next part's headers straight
        # after the current part; those cannot know its length or index, which an <img>
        # has no use for anyway. Scripts get exact headers before every part.
        early = _accepts_images(request)
        await resp.write(DELIMITER + PLAIN_PART_HEAD if early else DELIMITER)
        self._next_client += 1
        client = self._next_client
        self._clients += 1
        self._pulse()
        done = self._enter_handler()
        last = 0
        try:
            while not self._stopping:
                event = self._frame_event
                frame = self._frame
                if frame is None or frame[0] <= last:
                    if not await _wait(event, LIVENESS_S) and _gone(request):
                        break
                    continue
                seq, jpeg, meta = frame
                if early:
                    part = (jpeg, b"\r\n", DELIMITER, PLAIN_PART_HEAD)
                else:
                    head = (f"Content-Type: image/jpeg\r\n"
                            f"Content-Length: {len(jpeg)}\r\n"
                            f"X-Frame-Index: {meta['index']}\r\n"
                            f"X-Lighting-Version: {meta['lighting_version']}\r\n\r\n")
                    part = (head.encode(), jpeg, b"\r\n", DELIMITER)
                # One write per part: it returns once the transport has drained, so a slow
                # client holds at most this frame and then jumps to the newest.
                await resp.write(b"".join(part))
                t_sent = time.perf_counter()
                last = seq
                with self._lock:
                    self._sent.append({"index": meta["index"],
                                       "lighting_version": meta["lighting_version"],
                                       "t_capture": meta["t_capture"], "t_sent": t_sent,
                                       "client": client})
                    self._recent.append((meta["t_capture"], t_sent))
        except ConnectionError:
            pass  # the client went away mid-write
        finally:
            self._clients -= 1
            self._pulse()
            self._exit_handler(done)
        return resp

    async def _handle_ws(self, request):
        from aiohttp import web

        ws = web.WebSocketResponse(timeout=WS_CLOSE_TIMEOUT_S, heartbeat=WS_HEARTBEAT_S)
        await ws.prepare(request)
        done = self._enter_handler()
        self._websockets.add(ws)
        pusher = asyncio.create_task(self._push_stats(ws))
        pusher.add_done_callback(_report_failure)
        try:
            async for _message in ws:
                pass  # the page sends controls by POST; reading just keeps the socket serviced
        finally:
            # No await in here: a disconnect may cancel this task a second time.
            pusher.cancel()
            self._websockets.discard(ws)
            self._exit_handler(done)
        return ws

    async def _push_stats(self, ws):
        last_payload, last_t = None, -math.inf
        try:
            while not ws.closed and not self._stopping:
                event = self._change_event
                payload = _dumps(self._merged())
                if payload != last_payload or time.perf_counter() - last_t >= WS_MAX_INTERVAL_S:
                    await ws.send_str(payload)
                    last_payload, last_t = payload, time.perf_counter()
                await asyncio.sleep(WS_MIN_INTERVAL_S)
                remaining = WS_MAX_INTERVAL_S - (time.perf_counter() - last_t)
                if remaining > 0:
                    await _wait(event, remaining)
        except ConnectionError:
            pass  # the page went away; the handler's read loop ends too

    async def _handle_stats(self, request):
        from aiohttp import web

        return web.json_response(self._merged(), dumps=_dumps,
                                 headers={"Cache-Control": "no-store"})

    async def _handle_controls(self, request):
        from aiohttp import web

        return web.json_response(_jsonable(describe_controls(self._controls)), dumps=_dumps,
                                 headers={"Cache-Control": "no-store"})

    async def _handle_control(self, request):
        from aiohttp import web

        def error(status, message):
            return web.json_response({"error": message}, status=status, dumps=_dumps)

        try:
            body = await request.json()
        except ValueError as e:
            return error(400, f"the request body is not JSON: {e}")
        if not isinstance(body, dict):
            return error(400, 'expected a JSON object {"name": ..., "value": ...}, got '
                              f"{type(body).__name__}")
        name = body.get("name")
        if "name" not in body:
            return error(400, 'missing "name" (expected {"name": str, "value": any})')
        if not isinstance(name, str) or not name:
            return error(400, f'"name" must be a non-empty string, got {name!r}')
        controls = self._controls
        if not controls:
            return error(400, f"{name}: this viewer takes no controls")
        try:
            control = find_control(controls, name)
        except ArRelightError as e:
            return error(400, str(e))
        run = control.run if self.on_control is None else \
            functools.partial(self.on_control, name)
        value = body.get("value")
        loop = asyncio.get_running_loop()
        try:
            result = await loop.run_in_executor(None, run, value)
        except ArRelightError as e:
            return error(400, str(e))
        except Exception as e:
            log.exception("control %r (value %r) failed", name, value)
            return error(500, f"{name}: {type(e).__name__}: {e}")
        if result is None:
            result = {}
        elif not isinstance(result, dict):
            result = {"result": result}
        return web.json_response(_jsonable({"ok": True, **result}), dumps=_dumps)

    async def _handle_envmap(self, request):
        from aiohttp import web

        with self._lock:
            envmap = self._envmap
        if envmap is None:
            return web.Response(status=404, text="no environment map yet\n",
                                headers={"Cache-Control": "no-store"})
        png, version = envmap
        return web.Response(body=png, content_type="image/png",
                            headers={"Cache-Control": "no-store",
                                     "X-Envmap-Version": str(version)})

    async def _handle_probe_image(self, request):
        from aiohttp import web

        with self._lock:
            image = self._probe_image
        if image is None:
            return web.Response(status=404, text="no probe camera picture yet\n",
                                headers={"Cache-Control": "no-store"})
        jpeg, number = image
        return web.Response(body=jpeg, content_type="image/jpeg",
                            headers={"Cache-Control": "no-store",
                                     "X-Probe-Image": str(number)})


# ---------------------------------------------------------------------- helpers


def _page(title):
    """index.html with the title and a cache-busting version of the assets filled in."""
    page = (STATIC_DIR / "index.html").read_text(encoding="utf-8")
    digest = hashlib.sha1(usedforsecurity=False)
    for path in sorted(STATIC_DIR.iterdir()):
        if path.is_file():
            digest.update(path.read_bytes())
    return (page.replace("{{title}}", html.escape(title))
                .replace("{{version}}", digest.hexdigest()[:12]))


HOSTS_FILE = Path("/etc/hosts")
_ALL_INTERFACES = ("", "0.0.0.0", "::")


def _hosts_file_addresses(name):
    """The addresses ``name`` has in the hosts file (no network), lower-case match; localhost
    is 127.0.0.1 even without one."""
    found = []
    try:
        lines = HOSTS_FILE.read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    for line in lines:
        fields = line.split("#", 1)[0].split()
        if len(fields) >= 2 and name.lower() in (f.lower() for f in fields[1:]):
            found.append(fields[0])
    if not found and name.lower() == "localhost":
        found = ["127.0.0.1"]
    return [a for a in found if _literal(a) is not None]


def _literal(text):
    """``text`` as an IPv4 or IPv6 address (brackets and a zone allowed), else None."""
    try:
        return str(ipaddress.ip_address(text.strip().removeprefix("[").removesuffix("]")))
    except ValueError:
        return None


def _bindable(address):
    """The reason ``address`` cannot be listened on here (not one of this machine's, no IPv6),
    or None. Binds port 0 and closes: no port is taken."""
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind((address, 0))
    except OSError as e:
        if e.errno == errno.EADDRNOTAVAIL:
            return "it is not an address of this machine"
        return os.strerror(e.errno).lower() if e.errno else str(e)
    return None


def check_host(host, what="host"):
    """The addresses the viewer would listen on for ``host``, checked at once: a list of
    literal addresses; raises ``ParameterError(what)`` quoting the value.

    Accepted: a literal IPv4 or IPv6 address of this machine (``[::1]`` as well), ``""``,
    ``0.0.0.0`` or ``::`` for every interface, and names the hosts file gives an address
    (``localhost`` always). *Decision*: other names are refused rather than looked up,
    because a DNS lookup can hang for many seconds on a machine without the network; give
    the address instead. Each address is bound once on port 0 and closed, so one that is
    not this machine's is refused here, before any set-up, not when the server starts.
    """
    if not isinstance(host, str):
        raise ParameterError(what, f"must be an address such as 127.0.0.1, got {host!r}")
    text = host.strip()
    if "/" in text or "://" in text:
        raise ParameterError(what, f"{host!r} is a URL; give the address alone, e.g. "
                                   f"127.0.0.1 (and the port with port)")
    head, _, tail = text.rpartition(":")
    if tail.isdigit() and _literal(head) is not None and _literal(text) is None:
        raise ParameterError(what, f"{host!r} has a port; give the address alone ({head}) "
                                   f"and the port with port")
    literal = "0.0.0.0" if text == "" else _literal(text)
    addresses = [literal] if literal is not None else _hosts_file_addresses(text)
    if not addresses:
        raise ParameterError(what, f"{host!r} is neither an IPv4 or IPv6 address nor a name "
                                   f"{HOSTS_FILE} gives an address (names are not looked up "
                                   f"in DNS); give an address of this machine, e.g. 127.0.0.1")
    for a in addresses:
        why = None if a in _ALL_INTERFACES else _bindable(a)
        if why is not None:
            shown = host if a == text else f"{host} ({a})"
            raise ParameterError(what, f"cannot listen on {shown}: {why}")
    return addresses


def _accepts_images(request):
    """Whether the request comes from a browser: every browser's image and page requests
    list ``image/...`` types in Accept; HTTP libraries, curl and FFmpeg send ``*/*``."""
    return "image/" in request.headers.get("Accept", "")


def _gone(request):
    transport = request.transport
    return transport is None or transport.is_closing()


def _report_failure(task):
    if not task.cancelled() and task.exception() is not None:
        log.error("live viewer task failed", exc_info=task.exception())


async def _wait(event, timeout):
    """Wait for ``event`` at most ``timeout`` seconds; True if it was set."""
    try:
        async with asyncio.timeout(timeout):
            await event.wait()
    except TimeoutError:
        return False
    return True


def _percentile(sorted_values, q):
    """Linearly interpolated percentile of an ascending list; None when it is empty."""
    if not sorted_values:
        return None
    pos = (len(sorted_values) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    value = sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)
    return round(value, 3)


def _jsonable(value):
    """A deep copy of ``value`` that strict JSON can encode (NaN and infinities become null)."""
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # NumPy scalars and arrays
        return _jsonable(value.tolist())
    return str(value)

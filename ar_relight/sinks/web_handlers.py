"""The live viewer's endpoints, on its event loop: the page, the MJPEG stream, the stats
WebSocket and JSON, the controls, the environment map and the probe picture (the threading
model and the stream's framing are in :mod:`ar_relight.sinks.web`). aiohttp is imported
where a handler runs, never at import."""

import asyncio
import functools
import hashlib
import html
import logging
import math
import time
import weakref
from pathlib import Path

from ar_relight.core.errors import ArRelightError
from ar_relight.sinks.controls import describe_controls, find_control
from ar_relight.sinks.web_state import dumps, jsonable

log = logging.getLogger(__name__)

STATIC_DIR = Path(__file__).resolve().parent / "static"
BOUNDARY = "frame"
DELIMITER = f"--{BOUNDARY}\r\n".encode()
PLAIN_PART_HEAD = b"Content-Type: image/jpeg\r\n\r\n"  # the headers browsers get, sent early
WS_MIN_INTERVAL_S = 0.1  # at most 10 stats pushes a second per page
WS_MAX_INTERVAL_S = 1.0  # and at least one a second, changed or not
WS_CLOSE_TIMEOUT_S = 0.2  # how long a closing WebSocket waits for the page's reply
WS_HEARTBEAT_S = 10.0  # pings drop pages whose machine vanished without closing
LIVENESS_S = 1.0  # how often an idle stream checks that its client is still there


class Handlers:
    """The endpoints of one viewer, over its :class:`~ar_relight.sinks.web_state.ViewerState`
    ``state``; ``viewer`` gives the control table and ``on_control`` at each request (both
    can change while it runs). Keeps what a shutdown must end: the open stream and WebSocket
    handlers and every request's transport."""

    def __init__(self, state, viewer, title, page_name="index.html"):
        self.state, self.viewer = state, viewer
        self.page_html = page(title, page_name)
        self.running = {}  # task of a stream / WebSocket handler -> future done when it ends
        self.transports = weakref.WeakSet()  # of every request, to abort on shutdown
        self.websockets = set()

    def app(self):
        """The aiohttp application serving these endpoints."""
        from aiohttp import web

        @web.middleware
        async def track_transport(request, handler):
            if request.transport is not None:
                self.transports.add(request.transport)
            return await handler(request)

        app = web.Application(middlewares=[track_transport])
        app.router.add_get("/", self.page)
        app.router.add_get("/stream.mjpg", self.stream)
        app.router.add_get("/ws", self.ws)
        app.router.add_get("/api/stats", self.stats)
        app.router.add_get("/api/controls", self.controls)
        app.router.add_post("/api/control", self.control)
        app.router.add_get("/envmap.png", self.envmap)
        app.router.add_get("/probe.jpg", self.probe_image)
        app.router.add_static("/static/", STATIC_DIR)
        return app

    async def end_all(self, budget):
        """Close every WebSocket and end every stream within about ``budget`` seconds: a
        client that does not read keeps a write (or the close handshake) pending, so after
        the graceful share of the budget what is left is cancelled."""
        from aiohttp import WSCloseCode

        closing = [asyncio.ensure_future(ws.close(code=WSCloseCode.GOING_AWAY,
                                                  message=b"viewer stopped"))
                   for ws in list(self.websockets)]
        waiting = closing + list(self.running.values())
        if waiting:
            _, pending = await asyncio.wait(waiting, timeout=0.5 * budget)
            for future in closing:
                future.cancel()
            for task, done in list(self.running.items()):
                if not done.done():
                    task.cancel()
            if pending:
                await asyncio.wait(pending, timeout=max(0.02, 0.1 * budget))
        for future in closing:
            if future.done() and not future.cancelled():
                future.exception()  # retrieved: a failed close needs no report

    def abort_transports(self):
        """Drop every connection: a client that stopped reading leaves a closed connection
        still holding unsent data, waiting to flush, whose socket would outlive the loop."""
        for transport in list(self.transports):
            transport.abort()

    def _enter(self):
        done = asyncio.get_running_loop().create_future()
        self.running[asyncio.current_task()] = done
        return done

    def _exit(self, done):
        self.running.pop(asyncio.current_task(), None)
        if not done.done():
            done.set_result(None)

    async def page(self, request):
        from aiohttp import web

        return web.Response(text=self.page_html, content_type="text/html",
                            headers={"Cache-Control": "no-cache"})

    async def stream(self, request):
        from aiohttp import web

        s = self.state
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
        s.next_client += 1
        client = s.next_client
        s.clients += 1
        s.pulse()
        done = self._enter()
        last = 0
        try:
            while not s.stopping:
                event = s.frame_event
                frame = s.frame
                if frame is None or frame[0] <= last:
                    if not await wait(event, LIVENESS_S) and _gone(request):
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
                last = seq
                s.record_sent(meta, time.perf_counter(), client)
        except ConnectionError:
            pass  # the client went away mid-write
        finally:
            s.clients -= 1
            s.pulse()
            self._exit(done)
        return resp

    async def ws(self, request):
        from aiohttp import web

        ws = web.WebSocketResponse(timeout=WS_CLOSE_TIMEOUT_S, heartbeat=WS_HEARTBEAT_S)
        await ws.prepare(request)
        done = self._enter()
        self.websockets.add(ws)
        pusher = asyncio.create_task(self._push_stats(ws))
        pusher.add_done_callback(_report_failure)
        try:
            async for _message in ws:
                pass  # the page sends controls by POST; reading just keeps the socket serviced
        finally:
            # No await in here: a disconnect may cancel this task a second time.
            pusher.cancel()
            self.websockets.discard(ws)
            self._exit(done)
        return ws

    async def _push_stats(self, ws):
        s = self.state
        last_payload, last_t = None, -math.inf
        try:
            while not ws.closed and not s.stopping:
                event = s.change_event
                payload = dumps(s.merged())
                if payload != last_payload or time.perf_counter() - last_t >= WS_MAX_INTERVAL_S:
                    await ws.send_str(payload)
                    last_payload, last_t = payload, time.perf_counter()
                await asyncio.sleep(WS_MIN_INTERVAL_S)
                remaining = WS_MAX_INTERVAL_S - (time.perf_counter() - last_t)
                if remaining > 0:
                    await wait(event, remaining)
        except ConnectionError:
            pass  # the page went away; the handler's read loop ends too

    async def stats(self, request):
        from aiohttp import web

        return web.json_response(self.state.merged(), dumps=dumps,
                                 headers={"Cache-Control": "no-store"})

    async def controls(self, request):
        from aiohttp import web

        return web.json_response(jsonable(describe_controls(self.viewer.controls)),
                                 dumps=dumps, headers={"Cache-Control": "no-store"})

    async def control(self, request):
        from aiohttp import web

        def error(status, message):
            return web.json_response({"error": message}, status=status, dumps=dumps)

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
        controls, on_control = self.viewer.controls, self.viewer.on_control
        if not controls:
            return error(400, f"{name}: this viewer takes no controls")
        try:
            control = find_control(controls, name)
        except ArRelightError as e:
            return error(400, str(e))
        run = control.run if on_control is None else functools.partial(on_control, name)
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
        return web.json_response(jsonable({"ok": True, **result}), dumps=dumps)

    async def envmap(self, request):
        return _image(self.state, "envmap", "image/png", "X-Envmap-Version",
                      "no environment map yet\n")

    async def probe_image(self, request):
        return _image(self.state, "probe_image", "image/jpeg", "X-Probe-Image",
                      "no probe camera picture yet\n")


def _image(state, slot, content_type, version_header, missing):
    """The picture in ``state``'s ``slot`` (bytes, version) with its version, or 404."""
    from aiohttp import web

    with state.lock:
        image = getattr(state, slot)
    if image is None:
        return web.Response(status=404, text=missing, headers={"Cache-Control": "no-store"})
    data, version = image
    return web.Response(body=data, content_type=content_type,
                        headers={"Cache-Control": "no-store", version_header: str(version)})


def page(title, name="index.html"):
    """The page ``name`` of :data:`STATIC_DIR` (the live viewer's ``index.html``, ``view``'s
    ``view.html``) with the title and a cache-busting version of the assets filled in."""
    text = (STATIC_DIR / name).read_text(encoding="utf-8")
    digest = hashlib.sha1(usedforsecurity=False)
    for path in sorted(STATIC_DIR.iterdir()):
        if path.is_file():
            digest.update(path.read_bytes())
    return (text.replace("{{title}}", html.escape(title))
                .replace("{{version}}", digest.hexdigest()[:12]))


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


async def wait(event, timeout):
    """Wait for ``event`` at most ``timeout`` seconds; True if it was set."""
    try:
        async with asyncio.timeout(timeout):
            await event.wait()
    except TimeoutError:
        return False
    return True

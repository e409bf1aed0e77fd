"""The live browser viewer, against the real server on 127.0.0.1 with real HTTP clients.

Each step waits (at most :data:`WAIT_S`) for what it needs — a part, a message, a client
counted, the page showing a picture — never for a time to pass; where time is the subject (the
page's hold of a control, the shutdown's budget) it is read off the clock of the part that
keeps it."""

import asyncio
import functools
import json
import logging
import os
import re
import socket
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import aiohttp
import cv2
import numpy as np
import pytest

from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.validate import check_int
from ar_relight.sinks.controls import (
    Control,
    check_bool,
    check_controls,
    control_values,
    describe_controls,
)
from ar_relight.sinks.web import WebViewer

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
W, H = 320, 240
# How long any one awaited event may take before the test fails (a bound on waiting, never a
# claim about speed).
WAIT_S = 60
WAIT_MS = WAIT_S * 1000

STATS = {
    "fps": 29.7, "frame": 120, "dropped": 3,
    "stages_ms": {"decode": 1.2, "detect": 3.4, "pose": 0.5, "render": 6.1, "distort": 1.0,
                  "composite": 0.8, "jpeg": 2.2},
    "frame_latency_ms": {"median": 41.0, "p95": 55.5},
    "tracking": {"status": "held", "points": 48, "reprojection_px": 0.41},
    "lighting": {"version": 7, "age_s": 2.1, "sequence": "probe_b", "reason": "scheduled",
                 "rebuild_ms": 180.0, "building": False, "latency_ms": 240.0,
                 "method": "sh", "fidelity": "full", "budget": 4, "budget_name": "order",
                 "budget_label": "SH bands"},
    "probe": {"status": "ok", "message": "3 brackets merged", "source": "recording"},
    "camera": {"status": "live", "message": "", "source": "recordings/tabletop_default"},
    "controls": {"shadows": True, "level": None},
    "object_bbox": [100, 60, 220, 180],
    "frame_size": [W, H],
    "events": [{"time": "12:00:01", "level": "info", "text": "lighting v7 (scheduled)"},
               {"time": "12:00:02", "level": "warning", "text": "tracking held"}],
}


LEVELS = ((None, "all"), (128, "128"), (64, "64"), (32, "32"), (16, "16"))


class Controls:
    """A control table whose entries record their calls, answer with a dict and can be told
    to fail; one of each kind, and one disabled."""

    def __init__(self):
        self.calls = []
        self.fail = {}  # control name -> exception to raise
        self.table = (
            Control("recapture", "button", "Recapture lighting now",
                    apply=self._apply("recapture")),
            Control("shadows", "switch", "Shadows", apply=self._apply("shadows"),
                    check=functools.partial(check_bool, what="shadows")),
            Control("level", "select", "Detail level", apply=self._apply("level"),
                    choices=LEVELS, check=functools.partial(check_int, what="level", lo=1,
                                                            hi=1024, allow_none=True)),
            Control("fog", "switch", "Fog", apply=self._apply("fog"), enabled=False,
                    note="no fog in this room"),
            Control("show_envmap", "page", "Show environment map"),
        )

    def _apply(self, name):
        def apply(value):
            self.calls.append((name, value, threading.current_thread().name))
            if name in self.fail:
                raise self.fail[name]
            return {"echo": value}

        return apply


@pytest.fixture
def controls():
    return Controls()


@pytest.fixture
def viewer(controls):
    v = WebViewer(port=0, controls=controls.table).start()
    yield v
    v.stop()


def quadrants(seed):
    """A (H, W, 3) BGR image of four flat colours that depend on ``seed``."""
    rng = np.random.default_rng(seed)
    colours = rng.integers(20, 235, size=(4, 3))
    img = np.empty((H, W, 3), np.uint8)
    img[:H // 2, :W // 2], img[:H // 2, W // 2:] = colours[0], colours[1]
    img[H // 2:, :W // 2], img[H // 2:, W // 2:] = colours[2], colours[3]
    return img


def encode(img, quality=92):
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def meta(index, version=1):
    return {"index": index, "t_capture": time.perf_counter(), "lighting_version": version}


async def read_part(content):
    """Read one part of the multipart/x-mixed-replace stream: (headers, body)."""
    line = await content.readline()
    while line == b"\r\n":
        line = await content.readline()
    if not line:
        raise EOFError("the stream ended")
    assert line == b"--frame\r\n", line
    headers = {}
    while (line := await content.readline()) != b"\r\n":
        if not line:
            raise EOFError("the stream ended")
        key, value = line.decode().split(":", 1)
        headers[key.strip().lower()] = value.strip()
    body = await content.readexactly(int(headers["content-length"]))
    assert await content.readexactly(2) == b"\r\n"
    return headers, body


def wait_until(predicate, timeout=WAIT_S, what="condition"):
    deadline = time.perf_counter() + timeout
    while not predicate():
        if time.perf_counter() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.01)


def get_json(url):
    with urllib.request.urlopen(url, timeout=WAIT_S) as r:
        return json.loads(r.read())


def post(url, body):
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method="POST",
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=WAIT_S) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        with e:
            return e.code, json.loads(e.read())


def test_page_is_served(viewer):
    with urllib.request.urlopen(viewer.url, timeout=WAIT_S) as r:
        assert r.status == 200
        assert r.headers["Content-Type"].startswith("text/html")
        page = r.read().decode()
    assert 'id="stream"' in page
    assert "<title>ar-relight live</title>" in page
    with urllib.request.urlopen(viewer.url + "static/viewer.js", timeout=WAIT_S) as r:
        assert b"/stream.mjpg" in r.read()


def test_url_reports_the_bound_port(viewer):
    assert viewer.url.startswith("http://127.0.0.1:")
    port = int(viewer.url.rstrip("/").rsplit(":", 1)[1])
    assert port > 0 and viewer.url == f"http://127.0.0.1:{port}/"


def test_stream_delivers_published_jpegs(viewer):
    images = {i: quadrants(i) for i in (1, 2)}
    jpegs = {i: encode(img) for i, img in images.items()}

    async def main():
        viewer.publish_frame(jpegs[1], meta(1, version=4))
        async with aiohttp.ClientSession() as session:
            async with session.get(viewer.url + "stream.mjpg") as resp:
                assert resp.status == 200
                assert resp.headers["Content-Type"] == "multipart/x-mixed-replace; boundary=frame"
                first = await asyncio.wait_for(read_part(resp.content), WAIT_S)
                viewer.publish_frame(jpegs[2], meta(2, version=5))
                second = await asyncio.wait_for(read_part(resp.content), WAIT_S)
        return first, second

    for (headers, body), index, version in zip(asyncio.run(main()), (1, 2), (4, 5), strict=True):
        assert headers["content-type"] == "image/jpeg"
        assert headers["x-frame-index"] == str(index)
        assert headers["x-lighting-version"] == str(version)
        assert body == jpegs[index]
        decoded = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
        assert decoded.shape == (H, W, 3)
        # Flat quadrants survive JPEG within a few levels away from their edges.
        for ys, xs in ((slice(10, 100), slice(10, 140)), (slice(140, 230), slice(180, 310))):
            diff = decoded[ys, xs].astype(int) - images[index][ys, xs].astype(int)
            assert np.abs(diff).max() <= 6
    stats = get_json(viewer.url + "api/stats")
    assert stats["stream_latency_ms"]["median"] >= 0
    assert stats["stream_latency_ms"]["p95"] >= stats["stream_latency_ms"]["median"]


def test_stream_for_browsers_completes_each_part_at_once(viewer):
    # Chromium shows a part once it has parsed the next part's headers: a browser gets those
    # right after each frame, so the newest frame appears without waiting for another.
    jpeg = encode(quadrants(9))
    viewer.publish_frame(jpeg, meta(1))
    head = b"--frame\r\nContent-Type: image/jpeg\r\n\r\n"
    expected = head + jpeg + b"\r\n" + head

    async def main():
        async with aiohttp.ClientSession() as session:
            accept = {"Accept": "image/avif,image/webp,image/apng,image/*,*/*;q=0.8"}
            async with session.get(viewer.url + "stream.mjpg", headers=accept) as resp:
                return await asyncio.wait_for(resp.content.readexactly(len(expected)),
                                              WAIT_S)

    assert asyncio.run(main()) == expected
    assert [r["index"] for r in viewer.sent()] == [1]


def test_stream_is_latest_only(viewer):
    # A client that reads nothing while n incompressible frames (0.6 MB each, 60 MB in all)
    # are published: the socket buffers (a few MB on loopback) hold a handful, the server
    # holds one more, and the newest is what it sends once the client reads again.
    jpeg = noise_jpeg()
    n = 100

    async def main():
        async with aiohttp.ClientSession() as session:
            async with session.get(viewer.url + "stream.mjpg") as resp:
                await asyncio.to_thread(wait_until, lambda: viewer.clients == 1)
                # This loop does not read (nor run) until every frame is published.
                for i in range(n):
                    viewer.publish_frame(jpeg, meta(i))
                seen = []
                while not seen or seen[-1] != n - 1:
                    headers, body = await asyncio.wait_for(read_part(resp.content), WAIT_S)
                    assert body == jpeg
                    seen.append(int(headers["x-frame-index"]))
        return seen

    seen = asyncio.run(main())
    assert seen == sorted(set(seen)), "an older frame came after a newer one"
    assert seen[-1] == n - 1
    assert len(seen) < n, "a slow client should skip to the newest frame"
    sent = viewer.sent()
    assert [r["index"] for r in sent] == seen


def test_two_clients_and_sent_records(viewer):
    jpeg = encode(quadrants(3))
    stop = threading.Event()

    def produce():
        i = 0
        while not stop.is_set():
            viewer.publish_frame(jpeg, meta(i, version=2))
            i += 1
            time.sleep(0.02)

    async def read_some(resp, k=3):
        return [int((await asyncio.wait_for(read_part(resp.content), WAIT_S))[0]
                    ["x-frame-index"]) for _ in range(k)]

    async def main():
        async with aiohttp.ClientSession() as session:
            a = await session.get(viewer.url + "stream.mjpg")
            await asyncio.to_thread(wait_until, lambda: viewer.clients == 1)
            b = await session.get(viewer.url + "stream.mjpg")
            await asyncio.to_thread(wait_until, lambda: viewer.clients == 2)
            got_a, got_b = await asyncio.gather(read_some(a), read_some(b))
            assert viewer.clients == 2
            assert get_json(viewer.url + "api/stats")["clients"] == 2
            a.close()
            b.close()
        return got_a, got_b

    producer = threading.Thread(target=produce)
    producer.start()
    try:
        got_a, got_b = asyncio.run(main())
        wait_until(lambda: viewer.clients == 0, what="clients to drop to 0")
    finally:
        stop.set()
        producer.join()
    records = viewer.sent()
    assert {r["client"] for r in records} == {1, 2}
    for r in records:
        assert set(r) == {"index", "lighting_version", "t_capture", "t_sent", "client"}
        assert r["t_sent"] >= r["t_capture"]
        assert r["lighting_version"] == 2
    # Each client's records start with what it read, in order (it may have been sent more).
    for client, got in ((1, got_a), (2, got_b)):
        indices = [r["index"] for r in records if r["client"] == client]
        assert indices[:len(got)] == got
    assert viewer.sent() == []  # drained


def test_api_stats_merges_server_fields(viewer):
    stats = get_json(viewer.url + "api/stats")
    assert stats == {"clients": 0, "stream_latency_ms": {"median": None, "p95": None},
                     "status": {}, "envmap_version": None}
    viewer.publish_stats({**STATS, "fps": np.float32(29.5), "dropped": np.int64(3),
                          "object_bbox": np.array([1, 2, 3, 4]), "nan": float("nan")})
    viewer.set_status("camera", "the recording ended")
    viewer.set_status("probe", "probe capture failing")
    stats = get_json(viewer.url + "api/stats")
    assert stats["fps"] == 29.5 and stats["dropped"] == 3
    assert stats["object_bbox"] == [1, 2, 3, 4] and stats["nan"] is None
    assert stats["tracking"] == STATS["tracking"]
    assert stats["lighting"]["version"] == 7
    assert stats["clients"] == 0
    assert stats["status"] == {"camera": "the recording ended", "probe": "probe capture failing"}
    viewer.set_status("camera", None)
    assert get_json(viewer.url + "api/stats")["status"] == {"probe": "probe capture failing"}


def test_websocket_pushes_stats(viewer, monkeypatch):
    from ar_relight.sinks import web_handlers

    async def main():
        async with aiohttp.ClientSession() as session:
            async with session.ws_connect(viewer.url + "ws") as ws:
                first = await asyncio.wait_for(ws.receive_json(), WAIT_S)
                assert first["clients"] == 0 and first["status"] == {}
                # Unchanged stats are still repeated (every WS_MAX_INTERVAL_S).
                again = await asyncio.wait_for(ws.receive_json(), WAIT_S)
                assert again == first
                # With the repeat an hour apart from now on, a message that says the new
                # stats was pushed because they changed (a repeat already on its way says
                # the old ones).
                monkeypatch.setattr(web_handlers, "WS_MAX_INTERVAL_S", 3600.0)
                viewer.publish_stats(STATS)
                viewer.set_status("camera", "reconnecting to the camera")
                while True:
                    msg = await asyncio.wait_for(ws.receive_json(), WAIT_S)
                    if msg.get("fps") == STATS["fps"] and msg["status"]:
                        break
                    assert msg == first or msg.get("fps") == STATS["fps"], msg
                assert msg["lighting"] == STATS["lighting"]
                assert msg["status"] == {"camera": "reconnecting to the camera"}
                # A burst of changes is pushed at most once per WS_MIN_INTERVAL_S (the pusher
                # sleeps that long after each push), the newest last: counted until it
                # comes, on this side's clock, which a push cannot precede.
                t0 = time.perf_counter()
                for i in range(60):
                    viewer.publish_stats({**STATS, "frame": i})
                    await asyncio.sleep(0.01)
                count = 0
                while True:
                    msg = await asyncio.wait_for(ws.receive_json(), WAIT_S)
                    count += 1
                    if msg.get("frame") == 59:
                        break
                # (one may have been on its way at t0)
                assert count <= 2 + (time.perf_counter() - t0) / web_handlers.WS_MIN_INTERVAL_S
                await ws.send_str("ignored")
                await ws.close()

    asyncio.run(main())


def test_control_dispatch(viewer, controls):
    status, body = post(viewer.url + "api/control", {"name": "level", "value": 32})
    assert (status, body) == (200, {"ok": True, "echo": 32})
    assert controls.calls[-1][:2] == ("level", 32)
    assert controls.calls[-1][2] != "web"  # ran off the event loop
    status, body = post(viewer.url + "api/control", {"name": "recapture"})
    assert (status, body) == (200, {"ok": True, "echo": None})
    assert controls.calls[-1][:2] == ("recapture", None)


def test_control_input_error_is_400(viewer, controls):
    controls.fail["shadows"] = InputError("shadows", "this object has no shadow transfer")
    status, body = post(viewer.url + "api/control", {"name": "shadows", "value": True})
    assert status == 400
    assert body == {"error": "shadows: this object has no shadow transfer"}


@pytest.mark.parametrize(("name", "value"), [("level", "many"), ("level", 0), ("level", True),
                                             ("shadows", 1), ("shadows", None)])
def test_control_bad_value_is_400_naming_field_and_value(viewer, controls, name, value):
    status, body = post(viewer.url + "api/control", {"name": name, "value": value})
    assert status == 400
    assert body["error"].startswith(f"{name}: ") and body["error"].endswith(f"got {value!r}")
    assert controls.calls == []  # checked before it is applied


def test_unknown_control_lists_the_tables_names(viewer, controls):
    status, body = post(viewer.url + "api/control", {"name": "zoom", "value": 2})
    assert status == 400
    # Every name the server takes, in the table's order; the page-only one is no such name.
    assert body == {"error": "name: unknown control 'zoom'; valid: recapture, shadows, level, "
                             "fog"}
    valid = body["error"].split("valid: ")[1].split(", ")
    assert valid == [c.name for c in controls.table if c.kind != "page"]
    assert controls.calls == []


def test_page_only_and_disabled_controls_are_refused(viewer, controls):
    status, body = post(viewer.url + "api/control", {"name": "show_envmap", "value": True})
    assert status == 400 and body["error"].startswith("show_envmap: ")
    assert "page alone" in body["error"]
    status, body = post(viewer.url + "api/control", {"name": "fog", "value": True})
    assert (status, body) == (400, {"error": "fog: no fog in this room"})
    assert controls.calls == []


def test_api_controls_serves_the_table(viewer, controls):
    table = get_json(viewer.url + "api/controls")
    assert table == describe_controls(controls.table)
    assert [c["name"] for c in table] == ["recapture", "shadows", "level", "fog", "show_envmap"]
    assert [c["kind"] for c in table] == ["button", "switch", "select", "switch", "page"]
    assert table[2]["choices"] == [{"value": None, "label": "all"},
                                   *({"value": v, "label": str(v)} for v in (128, 64, 32, 16))]
    assert table[3]["enabled"] is False and table[3]["note"] == "no fog in this room"
    # A new table replaces the old one for the page and for the server at once.
    viewer.set_controls(controls.table[:1])
    assert [c["name"] for c in get_json(viewer.url + "api/controls")] == ["recapture"]
    status, body = post(viewer.url + "api/control", {"name": "level", "value": 32})
    assert (status, body) == (400, {"error": "name: unknown control 'level'; valid: "
                                             "recapture"})


def test_viewer_without_controls():
    with WebViewer(port=0) as v:
        assert get_json(v.url + "api/controls") == []
        status, body = post(v.url + "api/control", {"name": "recapture"})
    assert (status, body) == (400, {"error": "recapture: this viewer takes no controls"})


def test_on_control_runs_instead_of_the_entry_for_the_tables_names(controls):
    seen = []
    with WebViewer(port=0, controls=controls.table,
                   on_control=lambda name, value: seen.append((name, value))) as v:
        assert post(v.url + "api/control", {"name": "level", "value": "many"}) == \
            (200, {"ok": True})
        status, _ = post(v.url + "api/control", {"name": "zoom", "value": 1})
    assert status == 400
    assert seen == [("level", "many")] and controls.calls == []


def test_control_table_is_checked():
    ok = Control("go", "button", "Go", apply=print)
    with pytest.raises(ValueError, match="kind"):
        Control("go", "slider", "Go", apply=print)
    with pytest.raises(ValueError, match="needs apply"):
        Control("go", "switch", "Go")
    with pytest.raises(ValueError, match="nothing on the server"):
        Control("map", "page", "Map", apply=print)
    with pytest.raises(ValueError, match="choices"):
        Control("pick", "select", "Pick", apply=print)
    with pytest.raises(ValueError, match="repeated: go"):
        check_controls((ok, ok))
    with pytest.raises(TypeError):
        WebViewer(port=0, controls=({"name": "go"},))
    values = control_values((ok, Control("on", "switch", "On", apply=print,
                                         current=lambda: False)))
    assert values == {"on": False}


@pytest.mark.parametrize(("body", "word"), [(b"{not json", "JSON"), (b"", "JSON"),
                                            (b"[1, 2]", "object"), (b'{"value": 1}', "name"),
                                            (b'{"name": 3}', "name")])
def test_control_bad_request_is_400(viewer, controls, body, word):
    status, answer = post(viewer.url + "api/control", body)
    assert status == 400
    assert word in answer["error"]
    assert controls.calls == []


def test_envmap(viewer):
    with pytest.raises(urllib.error.HTTPError) as e:
        urllib.request.urlopen(viewer.url + "envmap.png", timeout=WAIT_S)
    with e.value:
        assert e.value.code == 404
    ok, png = cv2.imencode(".png", quadrants(5))
    assert ok
    viewer.publish_envmap(png.tobytes(), 3)
    with urllib.request.urlopen(viewer.url + "envmap.png", timeout=WAIT_S) as r:
        assert r.headers["Content-Type"] == "image/png"
        assert r.headers["Cache-Control"] == "no-store"
        assert r.read() == png.tobytes()
    assert get_json(viewer.url + "api/stats")["envmap_version"] == 3


def test_port_in_use_is_an_input_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        v = WebViewer(port=port)
        with pytest.raises(InputError) as e:
            v.start()
    assert isinstance(e.value, ParameterError) and e.value.what == "port"
    assert f"127.0.0.1:{port}" in str(e.value)
    assert not v._thread.is_alive()
    v.stop()  # harmless after a failed start


def test_address_of_another_machine_is_a_host_error():
    # TEST-NET-1: no interface of this machine. Refused when the viewer is made, before a
    # session's set-up, not when it starts.
    with pytest.raises(ParameterError) as e:
        WebViewer(host="192.0.2.1", port=0)
    assert e.value.what == "host" and "192.0.2.1" in str(e.value)


@pytest.mark.parametrize("port", [70000, -1, True, 80.0, "80"])
def test_bad_port_argument(port):
    with pytest.raises(ParameterError) as e:
        WebViewer(port=port)
    assert e.value.what == "port" and str(e.value).endswith(f"got {port!r}")


def test_non_loopback_host_warns(caplog):
    with caplog.at_level(logging.WARNING, logger="ar_relight.sinks.web"):
        v = WebViewer(host="0.0.0.0", port=0).start()
        v.stop()
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert any("0.0.0.0" in r.getMessage() and "other machines" in r.getMessage()
               for r in warnings)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="ar_relight.sinks.web"):
        WebViewer(port=0).start().stop()
    assert not [r for r in caplog.records if r.levelno == logging.WARNING]


def noise_jpeg():
    """An incompressible 640x480 JPEG (about 0.6 MB), to fill socket buffers quickly."""
    noise = np.random.default_rng(0).integers(0, 256, size=(480, 640, 3), dtype=np.uint8)
    return encode(noise, quality=95)


def test_stop_with_clients_connected_is_prompt():
    v = WebViewer(port=0).start()
    port = int(v.url.rstrip("/").rsplit(":", 1)[1])
    big = noise_jpeg()
    # One client that never reads: the server's write to it blocks once the buffers fill.
    stalled = socket.create_connection(("127.0.0.1", port))
    try:
        stalled.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        stalled.sendall(b"GET /stream.mjpg HTTP/1.1\r\nHost: test\r\n\r\n")
        wait_until(lambda: v.clients == 1, what="the stalled client")
        for i in range(20):
            v.publish_frame(big, meta(i))
            time.sleep(0.005)

        async def main():
            async with aiohttp.ClientSession() as session:
                async with session.get(v.url + "stream.mjpg") as resp, \
                        session.ws_connect(v.url + "ws") as ws:
                    await asyncio.wait_for(read_part(resp.content), WAIT_S)
                    await asyncio.wait_for(ws.receive_json(), WAIT_S)
                    assert v.clients == 2
                    # Called from this loop, these clients cannot even answer the close.
                    # The call's own duration is the subject: stop() returns within its
                    # budget (0.5 s + 0.2 s) whatever its clients do.
                    t0 = time.perf_counter()
                    v.stop()
                    elapsed = time.perf_counter() - t0
                    with pytest.raises((EOFError, aiohttp.ClientError,
                                        asyncio.IncompleteReadError)):
                        while True:  # what was in flight, then the end
                            await asyncio.wait_for(read_part(resp.content), WAIT_S)
                    assert (await asyncio.wait_for(ws.receive(), WAIT_S)).type in (
                        aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED,
                        aiohttp.WSMsgType.CLOSING, aiohttp.WSMsgType.ERROR)
            return elapsed

        elapsed = asyncio.run(main())
    finally:
        stalled.close()
    assert elapsed < 1.5
    assert not v._thread.is_alive()
    v.stop()  # idempotent
    # The port is free again: the same address can be bound by a new viewer at once.
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
    WebViewer(port=port).start().stop()


def test_publishing_outside_the_lifetime_is_harmless():
    v = WebViewer(port=0)
    v.stop()  # before start: nothing to do
    v.publish_frame(encode(quadrants(7)), meta(5))
    v.publish_stats({"fps": 1.0})
    v.set_status("camera", "waiting")
    v.start()
    try:
        assert get_json(v.url + "api/stats")["status"] == {"camera": "waiting"}
    finally:
        v.stop()
    v.publish_frame(encode(quadrants(7)), meta(6))
    v.publish_envmap(b"png", 1)
    assert [r["index"] for r in v.sent()] == []


PIXEL_JS = """([x, y, rgb]) => {
    const img = document.getElementById("stream");
    if (!img.naturalWidth) return false;
    const c = document.createElement("canvas");
    c.width = img.naturalWidth;
    c.height = img.naturalHeight;
    const g = c.getContext("2d");
    g.drawImage(img, 0, 0);
    const px = g.getImageData(x, y, 1, 1).data;
    return rgb.every((v, i) => Math.abs(px[i] - v) <= 8);
}"""


def shows(page, img, timeout=WAIT_MS):
    """Wait until the page's stream shows ``img`` (BGR), judged by two of its quadrants."""
    for x, y in ((40, 40), (W - 40, H - 40)):
        rgb = [int(v) for v in img[y, x, ::-1]]
        page.wait_for_function(PIXEL_JS, arg=[x, y, rgb], timeout=timeout)


CONTROLS_JS = """() => [...document.querySelectorAll("#controls [data-control]")].map((n) => {
    const input = document.getElementById("control-" + n.dataset.control);
    const label = (n.querySelector("span") || n).textContent.trim();
    return {name: n.dataset.control, kind: n.dataset.kind, label,
            disabled: input.disabled, title: n.title,
            options: [...n.querySelectorAll("option")].map((o) => o.textContent)};
})"""


SELECTED_JS = "s => s.selectedOptions[0].textContent"


def check_page_controls(page, controls, viewer):
    """The page shows exactly the table's controls, in order, as the table says; the
    page-only one shows the environment map without asking the server."""
    page.wait_for_selector("#controls [data-control]", timeout=WAIT_MS)
    built = page.evaluate(CONTROLS_JS)
    expected = [{"name": c.name, "kind": c.kind, "label": c.label,
                 "disabled": not c.enabled, "title": "" if c.enabled else c.note,
                 "options": [label for _, label in c.choices]} for c in controls.table]
    assert built == expected
    # Checked and selected as the stats say (shadows on, level null: "all").
    assert page.is_checked("#control-shadows")
    assert page.eval_on_selector("#control-level", SELECTED_JS) == "all"
    ok, png = cv2.imencode(".png", quadrants(4))
    assert ok
    viewer.publish_envmap(png.tobytes(), 7)
    assert page.is_hidden("#envmap-panel")
    page.check("#control-show_envmap")
    page.wait_for_function("document.getElementById('envmap').naturalWidth === "
                           f"{W}", timeout=WAIT_MS)
    assert "lighting v7" in page.text_content("#envmap-caption")
    page.uncheck("#control-show_envmap")
    assert page.is_hidden("#envmap-panel")
    assert controls.calls == []


# The page's own clock: when the level control was changed, and when it shows the stats'
# value ("all") again.
HOLD_JS = """() => {
    const s = document.getElementById("control-level");
    const w = window.heldLevel = {};
    s.addEventListener("change", () => { w.changed = performance.now(); });
    const id = setInterval(() => {
        if (w.changed !== undefined && s.selectedOptions[0].textContent === "all") {
            w.reverted = performance.now();
            clearInterval(id);
        }
    }, 10);
}"""


def check_select_is_held_then_follows_the_stats(page, controls):
    """A choice is sent as the table's value and stays shown while the stats still say the
    old one (they are pushed all along, saying level null) for CONTROL_HOLD_MS after the
    control's answer, by the page's clock; then the stats win again."""
    hold_ms = int(re.search(r"CONTROL_HOLD_MS = (\d+)", (
        Path(__file__).parents[1] / "ar_relight/sinks/static/viewer.js").read_text()).group(1))
    page.evaluate(HOLD_JS)
    page.select_option("#control-level", label="32")
    wait_until(lambda: ("level", 32) in [c[:2] for c in controls.calls],
               what="the level control")
    page.wait_for_function("window.heldLevel.reverted !== undefined", timeout=WAIT_MS)
    held_ms = page.evaluate("window.heldLevel.reverted - window.heldLevel.changed")
    assert held_ms >= hold_ms, (held_ms, hold_ms)  # not dropped at the next push


def test_page_in_chromium(controls):
    if not CHROMIUM.exists():
        if os.environ.get("CI"):  # .ci/run installs it
            pytest.fail(f"Debian's Chromium is not installed at {CHROMIUM}")
        pytest.skip(f"Debian's Chromium is not installed at {CHROMIUM}")
    from playwright.sync_api import sync_playwright

    first = WebViewer(port=0, controls=controls.table).start()
    port = int(first.url.rstrip("/").rsplit(":", 1)[1])
    current = {"viewer": first}
    stop = threading.Event()
    images = [quadrants(i) for i in (10, 11, 12)]
    jpegs = [encode(img) for img in images]

    def produce():
        i = 0
        while not stop.is_set():
            v = current["viewer"]
            v.publish_frame(jpegs[2], meta(100 + i, version=7))
            v.publish_stats({**STATS, "frame": 100 + i})
            i += 1
            time.sleep(0.05)

    producer = threading.Thread(target=produce, daemon=True)
    second = None
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            try:
                page = browser.new_page()
                js_errors = []
                page.on("pageerror", lambda e: js_errors.append(str(e)))
                first.publish_stats(STATS)
                first.publish_frame(jpegs[0], meta(1, version=7))
                page.goto(first.url)
                page.wait_for_function(
                    "document.getElementById('lighting-version').textContent === '7'",
                    timeout=WAIT_MS)
                assert page.text_content("#tracking") == "held"
                assert page.get_attribute("#tracking", "data-status") == "held"
                # Which method lit the object, which of its versions, with which budget.
                assert page.text_content("#lighting-method") == "sh · full · SH bands: 4"
                page.wait_for_function(
                    f"document.getElementById('stream').naturalWidth === {W}", timeout=WAIT_MS)
                shows(page, images[0])
                # A single newer frame replaces it, with no frame after it to push it out.
                first.publish_frame(jpegs[1], meta(2, version=7))
                shows(page, images[1])

                assert page.text_content("#fps") == "29.7"
                assert page.text_content("#lighting-age").endswith("s ago")
                assert page.locator("#events li").count() == 2
                check_page_controls(page, controls, first)
                assert page.is_hidden("#banner")
                page.wait_for_function("document.getElementById('clients').textContent === '1'",
                                       timeout=WAIT_MS)

                producer.start()
                shows(page, images[2])
                page.click("#control-recapture")
                wait_until(lambda: ("recapture", None) in [c[:2] for c in controls.calls],
                           what="the recapture control")
                check_select_is_held_then_follows_the_stats(page, controls)
                controls.fail["shadows"] = InputError("shadows", "no shadow transfer")
                page.click("#control-shadows")
                page.wait_for_selector("#control-error:not([hidden])", timeout=WAIT_MS)
                assert "no shadow transfer" in page.text_content("#control-error")
                # A failed change goes back to what the session says (shadows on).
                page.wait_for_function(
                    "document.getElementById('control-shadows').checked", timeout=WAIT_MS)

                first.stop()
                page.wait_for_function(
                    "!document.getElementById('banner').hidden && document.getElementById("
                    "'banner').textContent.includes('connection lost')", timeout=WAIT_MS)

                second = WebViewer(port=port, controls=controls.table).start()
                current["viewer"] = second
                page.wait_for_function("document.getElementById('banner').hidden",
                                       timeout=WAIT_MS)
                wait_until(lambda: second.clients == 1, what="the page to reopen the stream")
                records = []
                wait_until(lambda: records.extend(second.sent()) or records,
                           what="frames on the reopened stream")
                shows(page, images[2])
                page.wait_for_function(
                    "document.getElementById('lighting-version').textContent === '7'",
                    timeout=WAIT_MS)
                assert js_errors == []
            finally:
                browser.close()
    finally:
        stop.set()
        if producer.is_alive():
            producer.join()
        first.stop()
        if second is not None:
            second.stop()


def test_importing_sinks_does_not_import_aiohttp():
    import subprocess
    import sys

    code = "import sys, ar_relight.sinks; print('aiohttp' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.strip() == "False"

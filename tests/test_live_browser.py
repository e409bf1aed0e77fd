"""`ar-relight live` fed by the bundled recording, watched in Debian's Chromium (headless,
driven by Playwright): the stream follows the recorded light change, the controls act, two
viewers and a reconnect work, and Ctrl-C stops it promptly leaving complete files only.

Nothing here waits for a time to pass or counts what happens in one: each step waits (at most
:data:`WAIT_S`) for a state the session says it is in — the stats' lighting (version,
sequence, fidelity, reason), the version the last frame was shown with, the camera's status —
or for the page to show a given frame, identified by its own index and lighting version in
the stream (:class:`StreamWitness`)."""

import base64
import json
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from ar_relight.core.recording import load_recording
from ar_relight.relight.paper import GridRelighter

from conftest import RECORDING, ROOT

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
# Set-up (transfer from the cache, lighting grid, shadow plane, first capture) takes ~10 s
# alone; a loaded machine gets several times that.
START_TIMEOUT_S = 120
# How long any one awaited state may take before the test fails: the lighting rebuilt, the
# page updated (a bound on waiting, never a claim about speed: under load each takes longer).
WAIT_S = 120
WAIT_MS = WAIT_S * 1000

if not CHROMIUM.is_file():
    if os.environ.get("CI"):  # .ci/run installs it: its absence there is a broken CI
        raise RuntimeError(f"Debian's Chromium is not installed at {CHROMIUM}")
    pytestmark = pytest.mark.skip(reason=f"Debian's Chromium is not installed at {CHROMIUM} "
                                         f"(.ci/run installs it)")


def _default_ctrl_c():
    # A shell without job control starts background commands with SIGINT ignored, and a
    # process that starts with it ignored never gets Python's Ctrl-C handler: give the
    # child the default, as a terminal would, so the tests' Ctrl-C reaches it wherever the
    # suite was started from.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


class StatsPoller:
    """The viewer's stats read over HTTP from ``self.url``, and waited on."""

    url = None

    def stats(self, what="stats"):
        with urllib.request.urlopen(self.url + f"api/{what}", timeout=WAIT_S) as r:
            return json.loads(r.read())

    def wait_stats(self, pred, what, timeout=WAIT_S):
        deadline = time.monotonic() + timeout
        s = None
        while time.monotonic() < deadline:
            s = self.stats()
            if pred(s):
                return s
            time.sleep(0.02)
        pytest.fail(f"timed out after {timeout} s waiting for {what}; last stats: "
                    f"{json.dumps(s)[:2000]}")


class LiveProcess(StatsPoller):
    """`ar-relight live` on the bundled recording (or ``camera`` and ``probe``), in a
    process of its own."""

    def __init__(self, *args, camera=RECORDING, probe=RECORDING):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ar_relight", "live", "--camera", str(camera),
             "--probe", str(probe), "--mesh", "torus_knot", "--port", "0", *args],
            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            preexec_fn=_default_ctrl_c)
        self.lines = queue.Queue()
        self.output = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.url = None
        deadline = time.monotonic() + START_TIMEOUT_S
        while self.url is None:
            try:
                line = self.lines.get(timeout=max(deadline - time.monotonic(), 0.01))
            except queue.Empty:
                self.kill()
                pytest.fail("ar-relight live did not start:\n" + "".join(self.output))
            if line is None:
                pytest.fail("ar-relight live exited:\n" + "".join(self.output))
            if line.startswith("viewer at "):
                self.url = line.split()[2]

    def _read(self):
        for line in self.proc.stdout:
            self.output.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.close()

    def close(self):
        try:
            self.proc.wait(WAIT_S)
        finally:  # a process that did not stop must not outlive the test
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(WAIT_S)
            self._reader.join(WAIT_S)
            self.proc.stdout.close()


class StreamWitness:
    """A script's client of ``/stream.mjpg`` beside the page, on a thread: it keeps every
    part it is sent by the part's own ``X-Frame-Index`` and ``X-Lighting-Version`` (a script
    gets those headers before each part; the server sends every client the same JPEG of a
    frame), so a picture the page shows can be named by the frame and lighting it is."""

    def __init__(self, url):
        host, port = url.split("//")[1].strip("/").rsplit(":", 1)
        # HTTP/1.0: the stream comes unchunked, parts back to back until the server closes.
        self.sock = socket.create_connection((host, int(port)), timeout=WAIT_S)
        self.sock.sendall(b"GET /stream.mjpg HTTP/1.0\r\nHost: test\r\n\r\n")
        self.parts = {}  # (frame index, lighting version) -> JPEG bytes
        self.cond = threading.Condition()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        self.sock.settimeout(0.2)  # to see stop between parts
        buf, head_done = b"", False
        while not self.stop.is_set():
            try:
                chunk = self.sock.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError:
                break
            if not chunk:
                break
            buf += chunk
            if not head_done:  # the HTTP response's own headers
                if b"\r\n\r\n" not in buf:
                    continue
                buf, head_done = buf.split(b"\r\n\r\n", 1)[1], True
            while True:  # whole parts: --frame, headers, Content-Length bytes, CRLF
                if not buf.startswith(b"--frame\r\n") or b"\r\n\r\n" not in buf:
                    break
                head, rest = buf[len(b"--frame\r\n"):].split(b"\r\n\r\n", 1)
                fields = dict(line.split(": ", 1) for line in head.decode().split("\r\n"))
                n = int(fields["Content-Length"])
                if len(rest) < n + 2:
                    break
                key = (int(fields["X-Frame-Index"]), int(fields["X-Lighting-Version"]))
                with self.cond:
                    self.parts.setdefault(key, rest[:n])
                    self.cond.notify_all()
                buf = rest[n + 2:]

    def picture(self, index, version):
        """The decoded frame ``index`` under lighting ``version`` (BGR, int), once it is
        sent."""
        with self.cond:
            if not self.cond.wait_for(lambda: (index, version) in self.parts, WAIT_S):
                pytest.fail(f"the stream sent no frame {index} under lighting v{version}; "
                            f"it sent {sorted(self.parts)[-20:]}")
            jpeg = self.parts[(index, version)]
        return cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).astype(int)

    def versions(self, index):
        """The lighting versions frame ``index`` was sent with."""
        with self.cond:
            return sorted(v for i, v in self.parts if i == index)

    def close(self):
        self.stop.set()
        self.thread.join(WAIT_S)
        self.sock.close()


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


# The pixels of the frame the stream's <img> shows now, drawn into a canvas: the decoded
# frame itself (0.04-0.1 s, against 0.3-0.6 s for a screenshot of the element).
FRAME_JS = """() => { const i = document.querySelector('#stream');
    const c = document.createElement('canvas');
    c.width = i.naturalWidth; c.height = i.naturalHeight;
    c.getContext('2d').drawImage(i, 0, 0);
    return c.toDataURL('image/png'); }"""


def _page_frame(page):
    """The frame the page shows (BGR, int)."""
    url = page.evaluate(FRAME_JS)
    png = base64.b64decode(url.split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int)


def _diff(a, b):
    """Per pixel, the largest difference over the channels, in 8-bit levels."""
    return np.abs(a - b).max(axis=2)


# Two decodings of one JPEG (Chromium's, OpenCV's) differ by a level or two here and there;
# two pictures that differ nowhere by more than this are the same picture (a light rebuilt
# from the same map: the same shading but for float rounding).
SAME_LEVELS = 2


def _page_shows(page, witness, index, version):
    """Wait until the page shows frame ``index`` under lighting ``version``: on the pixels
    where that picture and another the stream sent of the frame differ, nearer to it than
    to the other, for every other; returns the page's picture."""
    want = witness.picture(index, version)
    deadline, near = time.monotonic() + WAIT_S, None
    while time.monotonic() < deadline:
        img = _page_frame(page)
        near = {}
        for v in witness.versions(index):
            other = witness.picture(index, v)
            where = _diff(other, want) > SAME_LEVELS
            if v != version and where.any():
                near[v] = (float(_diff(img, want)[where].mean()),
                           float(_diff(img, other)[where].mean()))
        if img.shape == want.shape and all(mine < theirs for mine, theirs in near.values()):
            return img
        page.wait_for_timeout(50)
    pytest.fail(f"the page never showed frame {index} under lighting v{version}: "
                f"(to it, to the other) per other version {near}")


# A pixel is the object's where the stream differs from the recording's own frame by more
# than this, in 8-bit levels: the two JPEG codings (the file's, the stream's) differ by a
# median of 1-2 levels and ~15 at the board's edges; the object differs from the table and
# the board under it by 40 and more. Two pictures of the object differ at a pixel, beyond
# any coding difference, by as much.
OBJECT_DIFF = 30


def _recorded_frame(index):
    """The recording's own video frame ``index`` (BGR, int)."""
    cap = cv2.VideoCapture(str(load_recording(RECORDING).ar_video))
    try:
        for i in range(index + 1):
            ok, img = cap.read()
            assert ok, f"the recording's video ends before frame {i}"
    finally:
        cap.release()
    return img.astype(int)


# Versions per change of light of the paper's method (coarse, then full).
N = len(GridRelighter.fidelities)
# The bundled recording cut after this frame (3.33 s): the room's light changed at 3.0 s,
# the probe's sequence that sees it is complete at 5.07 s, the camera looks away from 4.07 s.
CUT = 100
# The first light's lamp (lamp_left, azimuth -44° from the object) and the second's main lamp
# (lamp_right, 148°) are on opposite sides of the room; each lights the half of the object
# that faces it, far brighter than the sky: about half of the object's pixels trade direct
# light for none or the other way round when the light changes. A quarter at least.
RELIT_SHARE = 0.25


def _relit(a, b, raw, box):
    """The share of the object's pixels in ``box`` (x0, y0, x1, y1) that pictures ``a`` and
    ``b`` of one frame (its recorded picture ``raw``) show differently, and how many
    object pixels there are."""
    x0, y0, x1, y1 = box
    a, b, raw = a[y0:y1, x0:x1], b[y0:y1, x0:x1], raw[y0:y1, x0:x1]
    obj = (_diff(a, raw) > OBJECT_DIFF) | (_diff(b, raw) > OBJECT_DIFF)
    return float((_diff(a, b)[obj] > OBJECT_DIFF).mean()), int(obj.sum())


def _light(s, sequence, fidelity="full", reason=None):
    """Whether the stats say the newest lighting is ``sequence``'s at ``fidelity`` (with
    ``reason``) and the last frame shown has it."""
    li = s.get("lighting") or {}
    return (li.get("sequence", "").startswith(sequence) and li.get("fidelity") == fidelity
            and (reason is None or li.get("reason") == reason)
            and s.get("shown_version") == li.get("version"))


def test_stream_follows_the_light_change_and_recapture(browser, recording_copy):
    """The recording cut after frame :data:`CUT` (3.33 s), played once: its last frame — the
    table already under the new light, the object still under the old, as the probe last saw
    it — stays up and is shown again under each new lighting (the picture follows the light
    when the video has stopped). The probe's second sequence (complete at 5.07 s) brings the
    new light: the same frame, the same view, under both lights, so what differs is the
    light alone. Then a recapture: the same light rebuilt, the same picture."""
    manifest, write, _ = recording_copy
    manifest["ar_camera"]["frames"] = manifest["ar_camera"]["frames"][:CUT + 1]
    rec = write(manifest)
    live = LiveProcess(camera=rec, probe=rec)
    witness = StreamWitness(live.url)
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(live.url)
        page.wait_for_function("document.querySelector('#stream').naturalWidth === 640",
                               timeout=WAIT_MS)
        # The camera ended, the second light (seq_001) built in full and the last frame shown
        # with it.
        st = live.wait_stats(lambda s: s["camera"]["status"] == "ended" and
                             _light(s, "seq_001"), "the recording to end, its last frame "
                             "under the second light, in full")
        new = st["shown_version"]
        # The version the last frame was first sent with: the one it was composited with, at
        # the camera's end (3.33 s), long before the second sequence (5.07 s) — the first
        # light's in full (its coarse version 1 was replaced before the first frame: the
        # first lighting is built whole before the video starts), not one of the second's.
        sent = witness.versions(CUT)
        assert sent and N <= sent[0] <= new - N, (sent, new)
        old = sent[0]
        box = st["object_bbox"]
        raw = _recorded_frame(CUT)
        before, after = witness.picture(CUT, old), witness.picture(CUT, new)
        share, n_object = _relit(before, after, raw, box)
        assert n_object > 2000, (n_object, box)  # the object is in view, not its edge
        assert share >= RELIT_SHARE, (share, n_object, old, new)
        # The page shows it: the second light's picture, not the first's (nor a coarse one).
        _page_shows(page, witness, CUT, new)
        page.wait_for_function("document.querySelector('#banner').textContent"
                               ".includes('ended')", timeout=WAIT_MS)
        page.wait_for_function("document.querySelector('#lighting-version').textContent"
                               f".trim() === '{new}'", timeout=WAIT_MS)
        assert page.text_content("#tracking").strip() == "tracked"
        # The method, which of its versions and its budget.
        page.wait_for_function("document.querySelector('#lighting-method').textContent === "
                               "'paper · full · transfer coefficients per vertex: all'",
                               timeout=WAIT_MS)
        ev = st["lighting"]
        assert (ev["method"], ev["fidelity"], ev["budget"]) == ("paper", "full", None)
        assert ev["reason"] == "light changed"

        # Recapture: the same light again, rebuilt anyway (coarse, then full), and the stats
        # say so; the last frame shown again under it looks as it did under that light.
        page.click("#control-recapture")
        st = live.wait_stats(lambda s: _light(s, "seq_001", reason="recapture"),
                             "the recaptured light, in full, on the last frame")
        again = st["shown_version"]
        assert again > new
        page.wait_for_function("document.querySelector('#lighting-version').textContent"
                               f".trim() === '{again}'", timeout=WAIT_MS)
        assert "recapture" in page.text_content("#lighting-reason")
        share_again, _ = _relit(after, witness.picture(CUT, again), raw, box)
        assert share_again == 0.0, share_again
        _page_shows(page, witness, CUT, again)
    finally:
        live.proc.send_signal(signal.SIGINT)
        live.close()
        witness.close()


CONTROLS_JS = """() => [...document.querySelectorAll("#controls [data-control]")].map((n) => ({
    name: n.dataset.control, kind: n.dataset.kind,
    label: (n.querySelector("span") || n).textContent.trim(),
    options: [...n.querySelectorAll("option")].map((o) => o.textContent)}))"""


def check_page_controls(page, live):
    """The page shows the session's control table, entry for entry, and nothing else."""
    table = live.stats("controls")
    assert [c["name"] for c in table] == ["recapture", "shadows", "transfer_coeffs",
                                          "show_envmap"]
    page.wait_for_selector("#controls [data-control]", timeout=WAIT_MS)
    assert page.evaluate(CONTROLS_JS) == [
        {"name": c["name"], "kind": c["kind"], "label": c["label"],
         "options": [o["label"] for o in c["choices"]]} for c in table]
    assert table[2]["label"] == "Transfer coefficients per vertex"
    assert table[2]["choices"][0] == {"value": None, "label": "all"}
    # The environment map is the page's own: shown without asking the session.
    page.check("#control-show_envmap")
    page.wait_for_function("document.getElementById('envmap').naturalWidth > 0",
                           timeout=WAIT_MS)


def _children(pid):
    found = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text()
        found.update(int(c) for c in text.split())
    return found


def test_two_viewers_controls_reconnect_and_ctrl_c(browser, tmp_path):
    record = tmp_path / "rec"
    live = LiveProcess("--loop", "--record", str(record))
    try:
        pages = [browser.new_page(), browser.new_page()]
        for p in pages:
            p.goto(live.url)
        for p in pages:
            p.wait_for_function("document.querySelector('#stream').naturalWidth === 640",
                                timeout=WAIT_MS)
        live.wait_stats(lambda s: s["clients"] == 2, "two stream clients")
        # One viewer goes away and comes back: the server notices both.
        pages[0].close()
        live.wait_stats(lambda s: s["clients"] == 1, "the closed viewer's stream to end")
        again = browser.new_page()
        again.goto(live.url)
        again.wait_for_function("document.querySelector('#stream').naturalWidth === 640",
                                timeout=WAIT_MS)
        live.wait_stats(lambda s: s["clients"] == 2, "the reconnected viewer")

        check_page_controls(again, live)
        # Shadows off, then fewer transfer coefficients per vertex: a new lighting version,
        # re-shaded.
        again.uncheck("#control-shadows")
        live.wait_stats(lambda s: s.get("controls", {}).get("shadows") is False,
                        "shadows off")
        v = live.stats()["lighting"]["version"]
        again.select_option("#control-transfer_coeffs", label="32")
        # A newer version at 32 coefficients: the re-shade's own, or the looped recording's
        # next change of light, which supersedes it and keeps the budget (seen on a loaded
        # machine: the re-shade's version never shown, the light change's at 32).
        st = live.wait_stats(lambda s: s["lighting"]["version"] > v
                             and s["lighting"]["budget"] == 32,
                             "the lighting shaded again with 32 coefficients")
        assert any(e["text"] == "transfer coefficients per vertex: 32" for e in st["events"])
        assert st["controls"]["transfer_coeffs"] == 32
        assert (st["lighting"]["budget_name"], st["lighting"]["budget"]) == \
            ("transfer_coeffs", 32)
        again.wait_for_function("document.querySelector('#lighting-method').textContent"
                                ".endsWith('transfer coefficients per vertex: 32')",
                                timeout=WAIT_MS)
        # The other page shows a frame rate (a number, once two frames were shown).
        pages[1].wait_for_function("/^[0-9]/.test(document.querySelector('#fps')"
                                   ".textContent.trim())", timeout=WAIT_MS)
        # More than ten frames composited, so the recording below has something to hold.
        live.wait_stats(lambda s: s["frame"] > 10, "more than ten frames")
        children = _children(live.proc.pid)
    except BaseException:
        live.kill()
        raise
    # Ctrl-C: every loop stops within a second, by the session's own clock (from the stop
    # request to the last thread joined: "stopped in S s"), the recording is finished,
    # nothing is left.
    live.proc.send_signal(signal.SIGINT)
    code = live.proc.wait(WAIT_S)
    live.close()
    out = "".join(live.output)
    assert code == 0, out
    stopped = re.search(r"^stopped in ([0-9.]+) s", out, re.MULTILINE)
    assert stopped is not None, out
    assert float(stopped.group(1)) < 1.0, out
    for pid in children:
        assert not Path(f"/proc/{pid}").exists() or \
            "zombie" in Path(f"/proc/{pid}/status").read_text(), pid
    assert sorted(p.name for p in record.iterdir()) == ["composite.mp4", "frames.csv"]
    cap = cv2.VideoCapture(str(record / "composite.mp4"))
    frames = []
    while (got := cap.read())[0]:
        frames.append(got[1].shape)
    cap.release()
    rows = (record / "frames.csv").read_text().splitlines()
    # Every composited frame is in the video, which is complete (decodable to its end).
    assert len(frames) == len(rows) - 1 > 10 and set(frames) == {(480, 640, 3)}
    assert not any(tmp_path.rglob("*.tmp*")) and not any(tmp_path.rglob(".*"))


def test_video_file_without_the_board(browser, tmp_path, recording):
    """A video file as the camera (with its calibration): no board in it, so the object is
    hidden and the page says the board is lost; when the file ends, the page says that."""
    video = tmp_path / "table.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
    for i in range(45):  # 1.5 s of a plain table
        w.write(np.full((480, 640, 3), 120 + i % 3, np.uint8))
    w.release()
    live = LiveProcess("--calibration", str(recording.ar_calibration), camera=video)
    try:
        page = browser.new_page()
        page.goto(live.url)
        page.wait_for_function("document.querySelector('#tracking').textContent.trim() "
                               "=== 'lost'", timeout=WAIT_MS)
        st = live.stats()
        assert st["object_bbox"] is None and st["tracking"]["points"] == 0
        page.wait_for_function("document.querySelector('#banner').textContent"
                               ".includes('ended')", timeout=WAIT_MS)
        assert live.stats()["camera"]["status"] == "ended"
        # The picture is the file's own: nothing was drawn over it.
        img = cv2.imdecode(np.frombuffer(page.locator("#stream").screenshot(), np.uint8),
                           cv2.IMREAD_GRAYSCALE)
        assert abs(float(np.median(img)) - 121) < 4  # JPEG twice (file, stream) and a resize
    finally:
        live.proc.send_signal(signal.SIGINT)
        live.close()

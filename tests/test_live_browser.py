"""`ar-relight live` fed by the bundled recording, watched in Debian's Chromium (headless,
driven by Playwright): the stream follows the recorded light change, the controls act, two
viewers and a reconnect work, and Ctrl-C stops it promptly leaving complete files only."""

import base64
import json
import os
import queue
import signal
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

# Versions per change of light of the paper's method (coarse, full): change k (from 1) is
# versions (k - 1) N + 1 .. k N + T, its full one k N + T, where T = 2 versions of the first
# light bounced again with the table's albedo found in the frames (the first tracked frame,
# then four; relight.bounce, pipeline.table_albedo.TableAlbedoEstimate), both within the first
# second, long before the light changes.
N = len(GridRelighter.fidelities)
T = 2

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic"]
# Set-up (transfer from the cache, lighting grid, shadow plane, first capture) takes ~10 s
# alone; a loaded machine gets several times that.
START_TIMEOUT_S = 120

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
        with urllib.request.urlopen(self.url + f"api/{what}", timeout=5) as r:
            return json.loads(r.read())

    def wait_stats(self, pred, timeout, what):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self.stats()
            if pred(s):
                return s
            time.sleep(0.02)
        pytest.fail(f"timed out waiting for {what}; last stats: {json.dumps(s)[:2000]}")


class LiveProcess(StatsPoller):
    """`ar-relight live` on the bundled recording, in a process of its own."""

    def __init__(self, *args, camera=RECORDING):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ar_relight", "live", "--camera", str(camera),
             "--probe", str(RECORDING), "--mesh", "torus_knot", "--port", "0", *args],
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
            self.proc.wait(10)
        finally:  # a process that did not stop must not outlive the test
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(10)
            self._reader.join(10)
            self.proc.stdout.close()


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


# The pixels of the frame the stream's <img> shows now, drawn into a canvas: the decoded
# frame itself, ~10x faster than a screenshot of the element (0.04-0.1 s against 0.3-0.6 s
# during playback on two cores), which would span several frames of the stream.
FRAME_JS = """() => { const i = document.querySelector('#stream');
    const c = document.createElement('canvas');
    c.width = i.naturalWidth; c.height = i.naturalHeight;
    c.getContext('2d').drawImage(i, 0, 0);
    return c.toDataURL('image/png'); }"""


def _shot(page, stats):
    """The frame the page shows (BGR, the frame's pixels) and the object's box in ``stats``."""
    url = page.evaluate(FRAME_JS)
    png = base64.b64decode(url.split(",", 1)[1])
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[1::-1] == tuple(stats["frame_size"]), (img.shape, stats["frame_size"])
    return img, stats["object_bbox"]


# A pixel is the object's where the stream differs from the recording's own frame by more
# than this, in 8-bit levels: the two JPEG codings (the file's, the stream's) differ by a
# median of 1-2 levels and ~15 at the board's edges; the object differs from the table and
# the board under it by 40 and more.
OBJECT_DIFF = 30


def _recorded_frames(indices):
    """The recording's own video frames at ``indices``, by index."""
    cap = cv2.VideoCapture(str(load_recording(RECORDING).ar_video))
    found = {}
    try:
        for i in range(max(indices) + 1):
            ok, img = cap.read()
            assert ok, f"the recording's video ends before frame {i}"
            if i in indices:
                found[i] = img
    finally:
        cap.release()
    return found


def _object_chroma(looks):
    """Mean colour of the object's pixels in each look, as shares of B+G+R.

    ``looks``: (image, object box, timestamp read before, timestamp read after). The frame a
    look shows is the recording's frame between the two reads that matches it best outside
    the object's box; the object's pixels are those inside the box that differ from it.
    """
    times = np.array([f.timestamp_s for f in load_recording(RECORDING).ar_frames])
    spans = [range(max(int(np.searchsorted(times, t0 - 1e-6)) - 1, 0),
                   min(int(np.searchsorted(times, t1 + 1e-6)) + 1, len(times)))
             for _, _, t0, t1 in looks]
    frames = _recorded_frames({i for span in spans for i in span})
    chroma = []
    for (img, (x0, y0, x1, y1), _, _), span in zip(looks, spans, strict=True):
        outside = np.ones(img.shape[:2], bool)
        outside[y0:y1, x0:x1] = False
        err = {i: np.median(np.abs(img[outside].astype(int) - frames[i][outside])) for i in span}
        raw = frames[min(err, key=err.get)]
        assert min(err.values()) <= 2, ("no recorded frame matches a look", err)
        diff = np.abs(img[y0:y1, x0:x1].astype(int) - raw[y0:y1, x0:x1]).max(axis=2)
        obj = img[y0:y1, x0:x1][diff > OBJECT_DIFF]
        assert len(obj) > 2000, (len(obj), (x0, y0, x1, y1))
        c = obj.mean(axis=0)
        chroma.append(c / c.sum())
    return chroma


def test_stream_follows_the_light_change_and_recapture(browser):
    """Without --loop: the recording plays once (the real light changes at 3.0 s; the probe
    sequence that sees it is complete at 5.07 s; the video ends at 5.97 s)."""
    live = LiveProcess()
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(live.url)
        page.wait_for_function("document.querySelector('#stream').naturalWidth === 640",
                               timeout=30_000)
        # Between the real change (3.0 s) and the camera looking away (4.07–4.87 s): the
        # table already shows the new light, the object the old one. Two looks at different
        # frames under one lighting. A look shows a frame no older than the stats read
        # before it and no newer than those read after it, so it counts when both reads are
        # inside 3.0–4.0 s under the first light in full. Looks are taken back to back
        # across the window, however many a loaded machine manages.
        live.wait_stats(lambda s: s.get("timestamp_s") is not None and
                        2.9 <= s["timestamp_s"] and s["shown_version"] == N + T,
                        30, "a frame from 2.9 s under the first light, in full")
        looks = []
        while True:
            before = live.stats()
            if before["timestamp_s"] >= 4.0 or before["shown_version"] != N + T:
                break
            img, box = _shot(page, before)
            after = live.stats()
            if (before["timestamp_s"] >= 3.0 and after["timestamp_s"] < 4.0
                    and after["shown_version"] == N + T
                    and (not looks or before["timestamp_s"] > looks[-1][3])):
                looks.append((img, box, before["timestamp_s"], after["timestamp_s"]))
        assert len(looks) >= 2, f"{len(looks)} look(s) in 3.0–4.0 s; last stats {before}"
        # ...and one after the video ended, its last frame under the new lighting.
        # (Should the new lighting come after the last frame, that frame is shown again
        # under it: the picture follows the light even when the video has stopped.)
        st = live.wait_stats(lambda s: s["camera"]["status"] == "ended" and
                             s["shown_version"] == 2 * N + T, 30,
                             "the recording to end, its last frame under the second light, "
                             "in full")
        page.wait_for_function("document.querySelector('#banner').textContent"
                               ".includes('ended')", timeout=5_000)
        img, box = _shot(page, st)
        first = _object_chroma(looks)
        second, = _object_chroma([(img, box, st["timestamp_s"], st["timestamp_s"])])
        # The view moves between the looks (measured: the object's shares by 0.002 at most
        # across 3.0-4.0 s); the lighting switch moves them far more (the lamps' colours
        # differ by ~20 % in R/B; measured 0.02).
        same = np.ptp(first, axis=0).max()
        switch = np.abs(second - first[-1]).max()
        assert switch > 3 * same and switch > 0.01, (switch, same)
        assert page.text_content("#lighting-version").strip() == str(2 * N + T)
        assert page.text_content("#tracking").strip() == "tracked"
        # The method, which of its versions and its budget.
        page.wait_for_function("document.querySelector('#lighting-method').textContent === "
                               "'paper · full · transfer coefficients per vertex: all'",
                               timeout=5_000)
        ev = live.stats()["lighting"]
        assert (ev["method"], ev["fidelity"], ev["budget"]) == ("paper", "full", None)

        # Recapture: the same light again, rebuilt anyway (coarse, then full), and the stats
        # say so.
        page.click("#control-recapture")
        page.wait_for_function("document.querySelector('#lighting-version').textContent"
                               f".trim() === '{3 * N + T}'", timeout=30_000)
        assert "recapture" in page.text_content("#lighting-reason")
        assert live.stats()["lighting"]["reason"] == "recapture"
    finally:
        live.proc.send_signal(signal.SIGINT)
        live.close()


CONTROLS_JS = """() => [...document.querySelectorAll("#controls [data-control]")].map((n) => ({
    name: n.dataset.control, kind: n.dataset.kind,
    label: (n.querySelector("span") || n).textContent.trim(),
    options: [...n.querySelectorAll("option")].map((o) => o.textContent)}))"""


def check_page_controls(page, live):
    """The page shows the session's control table, entry for entry, and nothing else."""
    table = live.stats("controls")
    assert [c["name"] for c in table] == ["recapture", "shadows", "transfer_coeffs",
                                          "show_envmap"]
    page.wait_for_selector("#controls [data-control]", timeout=10_000)
    assert page.evaluate(CONTROLS_JS) == [
        {"name": c["name"], "kind": c["kind"], "label": c["label"],
         "options": [o["label"] for o in c["choices"]]} for c in table]
    assert table[2]["label"] == "Transfer coefficients per vertex"
    assert table[2]["choices"][0] == {"value": None, "label": "all"}
    # The environment map is the page's own: shown without asking the session.
    page.check("#control-show_envmap")
    page.wait_for_function("document.getElementById('envmap').naturalWidth > 0",
                           timeout=10_000)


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
                                timeout=30_000)
        live.wait_stats(lambda s: s["clients"] == 2, 10, "two stream clients")
        # One viewer goes away and comes back: the server notices both.
        pages[0].close()
        live.wait_stats(lambda s: s["clients"] == 1, 10, "the closed viewer's stream to end")
        again = browser.new_page()
        again.goto(live.url)
        again.wait_for_function("document.querySelector('#stream').naturalWidth === 640",
                                timeout=30_000)
        live.wait_stats(lambda s: s["clients"] == 2, 10, "the reconnected viewer")

        check_page_controls(again, live)
        # Shadows off, then fewer transfer coefficients per vertex: a new lighting version,
        # re-shaded.
        again.uncheck("#control-shadows")
        live.wait_stats(lambda s: s.get("controls", {}).get("shadows") is False, 10,
                        "shadows off")
        v = live.stats()["lighting"]["version"]
        again.select_option("#control-transfer_coeffs", label="32")
        # A newer version at 32 coefficients: the re-shade's own, or the looped recording's
        # next change of light, which supersedes it and keeps the budget (seen on a loaded
        # machine: the re-shade's version never shown, the light change's at 32).
        st = live.wait_stats(lambda s: s["lighting"]["version"] > v
                             and s["lighting"]["budget"] == 32, 30,
                             "the lighting shaded again with 32 coefficients")
        assert any(e["text"] == "transfer coefficients per vertex: 32" for e in st["events"])
        assert st["controls"]["transfer_coeffs"] == 32
        assert (st["lighting"]["budget_name"], st["lighting"]["budget"]) == \
            ("transfer_coeffs", 32)
        again.wait_for_function("document.querySelector('#lighting-method').textContent"
                                ".endsWith('transfer coefficients per vertex: 32')",
                                timeout=5_000)
        assert pages[1].text_content("#fps").strip() not in ("", "–", "-")
        children = _children(live.proc.pid)
    except BaseException:
        live.kill()
        raise
    # Ctrl-C: everything stops within a second, the recording is finished, nothing is left.
    t0 = time.monotonic()
    live.proc.send_signal(signal.SIGINT)
    code = live.proc.wait(10)
    stop_s = time.monotonic() - t0
    live.close()
    out = "".join(live.output)
    assert code == 0, out
    assert stop_s < 1.0, (stop_s, out)
    assert "stopped in" in out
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
                               "=== 'lost'", timeout=30_000)
        st = live.stats()
        assert st["object_bbox"] is None and st["tracking"]["points"] == 0
        page.wait_for_function("document.querySelector('#banner').textContent"
                               ".includes('ended')", timeout=30_000)
        assert live.stats()["camera"]["status"] == "ended"
        # The picture is the file's own: nothing was drawn over it.
        img = cv2.imdecode(np.frombuffer(page.locator("#stream").screenshot(), np.uint8),
                           cv2.IMREAD_GRAYSCALE)
        assert abs(float(np.median(img)) - 121) < 4  # JPEG twice (file, stream) and a resize
    finally:
        live.proc.send_signal(signal.SIGINT)
        live.close()

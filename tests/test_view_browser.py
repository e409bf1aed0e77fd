"""`ar-relight view` watched in Debian's Chromium (headless, driven by Playwright): the page
shows the server's render, a drag, the wheel and the keys turn it, the exposure control acts,
a rewritten map file re-lights it, and Ctrl-C stops it.

Each step waits (at most :data:`WAIT_S`) for a state the session says it is in — its stats'
view angles, distance, exposure and lighting version — or for the page to show a picture
other than the one before; nothing waits for a time to pass."""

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

import cv2
import numpy as np
import pytest
from test_live_browser import CHROMIUM, CHROMIUM_ARGS, FRAME_JS, SAME_LEVELS, WAIT_S
from test_view import _lamp_map, _sphere_glb

from ar_relight.envmap import write_envmap

from conftest import ROOT

START_TIMEOUT_S = 180  # the sphere's transfer and lighting grid, on a loaded machine
# A stop brighter raises the sky's sRGB level from 116 to 160 (the map's 0.2 under its
# key): far more than this, and more than any JPEG coding's difference.
BRIGHTER_LEVELS = 15

pytestmark = pytest.mark.skipif(not CHROMIUM.is_file(), reason="Chromium is not installed "
                                f"at {CHROMIUM} (.ci/run installs it)")


class View:
    """``ar-relight view`` in a process of its own, its URL read from its output."""

    def __init__(self, mesh, env, cache):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "ar_relight", "view", str(mesh), str(env), "--port", "0",
             "--size", "320x240"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, env={**os.environ, "AR_RELIGHT_CACHE": str(cache)},
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
        self.lines, self.output = queue.Queue(), []
        threading.Thread(target=self._read, daemon=True).start()
        self.url = None
        deadline = time.monotonic() + START_TIMEOUT_S
        while self.url is None:
            try:
                line = self.lines.get(timeout=max(deadline - time.monotonic(), 0.01))
            except queue.Empty:
                self.proc.kill()
                pytest.fail("ar-relight view did not start:\n" + "".join(self.output))
            if line is None:
                pytest.fail("ar-relight view exited:\n" + "".join(self.output))
            if line.startswith("viewer at "):
                self.url = line.split()[2]

    def _read(self):
        for line in self.proc.stdout:
            self.output.append(line)
            self.lines.put(line)
        self.lines.put(None)

    def stats(self):
        with urllib.request.urlopen(self.url + "api/stats", timeout=WAIT_S) as r:
            return json.loads(r.read())

    def wait(self, pred, what):
        deadline, s = time.monotonic() + WAIT_S, None
        while time.monotonic() < deadline:
            s = self.stats()
            if pred(s):
                return s
            time.sleep(0.02)
        pytest.fail(f"timed out waiting for {what}; last stats: {json.dumps(s)[:1500]}")

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(WAIT_S)
        self.proc.stdout.close()


def _frame(page):
    png = base64.b64decode(page.evaluate(FRAME_JS).split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(int)


def _page_changes(page, before):
    """Wait until the page shows a picture that differs from ``before`` beyond the JPEG
    decoders' disagreement; returns it."""
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        img = _frame(page)
        if img.shape == before.shape and np.abs(img - before).max() > SAME_LEVELS:
            return img
        page.wait_for_timeout(50)
    pytest.fail("the page's picture never changed")


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


def test_the_page_turns_the_object_and_follows_its_map(browser, tmp_path):
    env = tmp_path / "room.exr"
    write_envmap(env, _lamp_map(64, 0))
    view = View(_sphere_glb(tmp_path / "sphere.glb"), env, tmp_path / "cache")
    try:
        page = browser.new_page(viewport={"width": 1200, "height": 800})
        page.goto(view.url)
        page.wait_for_function("document.querySelector('#stream').naturalWidth === 320",
                               timeout=WAIT_S * 1000)
        s0 = view.wait(lambda s: s.get("frames", 0) >= 1, "the first frame")
        yaw0, pitch0 = s0["view"]["yaw_deg"], s0["view"]["pitch_deg"]
        page.wait_for_function("document.querySelector('#lighting-version').textContent "
                               "=== '1'", timeout=WAIT_S * 1000)
        first = shown = _frame(page)

        # A drag to the left turns the object (yaw up by 0.4° a pixel: view.js).
        box = page.locator("#stage").bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.mouse.move(cx, cy)
        page.mouse.down()
        page.mouse.move(cx - 50, cy, steps=5)
        page.mouse.up()
        s = view.wait(lambda s: abs(s["view"]["yaw_deg"] - (yaw0 + 20)) < 1e-6,
                      "the drag's 20° of yaw")
        assert s["view"]["pitch_deg"] == pytest.approx(pitch0)
        _page_changes(page, shown)

        # The keys: up raises the camera 10°, R puts it back where it started.
        page.keyboard.press("ArrowUp")
        view.wait(lambda s: abs(s["view"]["pitch_deg"] - (pitch0 + 10)) < 1e-6, "ArrowUp")
        page.keyboard.press("r")
        view.wait(lambda s: abs(s["view"]["yaw_deg"] - yaw0) < 1e-6 and abs(
            s["view"]["pitch_deg"] - pitch0) < 1e-6, "the reset")
        d0 = s0["view"]["distance_m"]
        page.mouse.move(cx, cy)
        page.mouse.wheel(0, 300)  # away: 1.1³ farther
        view.wait(lambda s: abs(s["view"]["distance_m"] - d0 * 1.1 ** 3) < 1e-6 * d0,
                  "the wheel's zoom")

        # The exposure control, from the table: a stop brighter. The view's rotation is
        # the first one again (the zoom moves the camera, not the sky), so the sky in the
        # corners (the map's uniform 0.2, far from its lamp) is the first picture's, brighter.
        page.select_option("#control-exposure", label="+1 EV")
        view.wait(lambda s: s["ev"] == 1, "the exposure of +1 EV")
        corner = (slice(0, 20), slice(0, 20))
        dim = first[corner].mean()
        deadline = time.monotonic() + WAIT_S
        while _frame(page)[corner].mean() < dim + BRIGHTER_LEVELS:
            assert time.monotonic() < deadline, "the page never showed the brighter sky"
            page.wait_for_timeout(50)

        # The map file rewritten with the lamp on the other side: lit again, and shown.
        before = _frame(page)
        write_envmap(env, _lamp_map(64, 180))
        st = os.stat(env)
        os.utime(env, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
        s = view.wait(lambda s: s["lighting"]["version"] == 2, "the rewritten map's light")
        assert s["lighting"]["reason"] == "file changed"
        page.wait_for_function("document.querySelector('#lighting-version').textContent "
                               "=== '2'", timeout=WAIT_S * 1000)
        _page_changes(page, before)

        # Ctrl-C: it stops, saying what it drew.
        view.proc.send_signal(signal.SIGINT)
        assert view.proc.wait(WAIT_S) == 0
        out = "".join(view.output)
        assert "stopped:" in out and "2 lighting versions" in out, out
    finally:
        view.close()

"""A live probe camera's card on the viewer's page, in Debian's Chromium (headless, driven by
Playwright): a session in this process with a simulated probe camera shows its bracket's
exposures, its state and a picture that follows a lamp moved in the room, and says so when
the camera is unplugged; a probe turned by hand is asked for view after view on the page,
each confirmed with the page's button, and the views make a map.

The session (``Live`` with its ``WebViewer`` on port 0) runs on a thread of its own; the
page is driven from the test's thread (Playwright's sync API stays on the thread that made
it). Each step waits (at most ``WAIT_S``) for a state: the stats', the page's, the rig's.
The probe camera is ``world.device.SimulatedCamera``, 160x120 and noise-free (see
test_live_device_probe for why), and the object is lit by spherical harmonics: the page's
part is what is tested here, not the lighting's cost.
"""

import json
import math
import os
import threading

import pytest
from test_live_browser import CHROMIUM, CHROMIUM_ARGS, WAIT_MS, WAIT_S, StatsPoller
from test_live_device_probe import TurnedRoom, small_probe_calibration

from ar_relight.bench.probe_live import lamp_room
from ar_relight.capture.geometry import GEOMETRIES
from ar_relight.pipeline.live import Live, LiveOptions
from ar_relight.pipeline.probe_device import DeviceProbeOptions
from ar_relight.pipeline.rig import ManualRig, parse_rig_views
from ar_relight.sinks import WebViewer
from ar_relight.world.device import SimulatedCamera

from conftest import RECORDING

if not CHROMIUM.is_file():
    if os.environ.get("CI"):  # .ci/run installs it: its absence there is a broken CI
        raise RuntimeError(f"Debian's Chromium is not installed at {CHROMIUM}")
    pytestmark = pytest.mark.skip(reason=f"Debian's Chromium is not installed at {CHROMIUM} "
                                         f"(.ci/run installs it)")

FRAME = (120, 160)  # the probe camera's frames, rows x columns
H = 32  # map rows
START_TIMEOUT_S = 120  # set-up of the object and the first bracket: a few s, more when loaded
HOUR_S = 3600.0  # a rig timeout no step of a test reaches
CONFIRM = "Probe turned: take this view"
AMBER = "rgb(210, 153, 34)"  # viewer.css --amber
ACCENT = "rgb(88, 166, 255)"  # viewer.css --accent

# The brightest part of the picture (the lamp), as fractions of the picture's size from its
# centre: the picture drawn at its own pixels on a canvas (same origin: readable).
LAMP_JS = """() => {
    const img = document.getElementById("probe-image");
    const c = document.createElement("canvas");
    c.width = img.naturalWidth; c.height = img.naturalHeight;
    const g = c.getContext("2d");
    g.drawImage(img, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data;
    let max = 0;
    for (let i = 0; i < d.length; i += 4) max = Math.max(max, d[i] + d[i + 1] + d[i + 2]);
    let n = 0, sx = 0, sy = 0;
    for (let i = 0; i < d.length; i += 4) {
        if (d[i] + d[i + 1] + d[i + 2] >= 0.95 * max) {
            const p = i / 4; n++; sx += p % c.width; sy += Math.floor(p / c.width);
        }
    }
    return {src: img.getAttribute("src"), w: c.width, h: c.height, n,
            x: (sx / n + 0.5) / c.width - 0.5, y: (sy / n + 0.5) / c.height - 0.5};
}"""


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


class Session(StatsPoller):
    """``Live`` fed by the bundled recording (the AR camera) and a probe camera, its viewer
    on port 0, run on a thread until :meth:`close`."""

    def __init__(self, open_device, device_probe):
        self.viewer = WebViewer(port=0, title="ar-relight live: sphere_cluster")
        self.live = Live(str(RECORDING), "camera:0", "sphere_cluster", self.viewer,
                         LiveOptions(env_height=H, samples=0, loop=True, method="sh",
                                     device_probe=device_probe),
                         open_device=open_device)
        started, self.box = threading.Event(), {}
        self.live.on_started = started.set

        def run():
            try:
                self.live.run(duration_s=120)
            except BaseException as e:  # said by close(), on the test's thread
                self.box["error"] = e
            finally:
                started.set()

        self.thread = threading.Thread(target=run, name="live-session")
        self.thread.start()
        if not started.wait(START_TIMEOUT_S) or "error" in self.box:
            self.close()
            pytest.fail(f"the session did not start: {self.box.get('error')!r}")
        self.url = self.viewer.url

    def close(self):
        self.live.stop_event.set()
        self.thread.join(WAIT_S)
        assert not self.thread.is_alive(), "the session did not stop"
        if "error" in self.box:
            raise self.box["error"]


def _page(browser):
    """A page whose console errors and uncaught exceptions are collected."""
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    errors = []
    page.on("console", lambda m: errors.append(f"console: {m.text} ({m.location['url']})")
            if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    return page, errors


def _js_round(x):
    return math.floor(x + 0.5)  # Math.round: halves go up


def _exposures_text(times):
    """The card's words for a bracket's exposure times (viewer.js renderProbeDevice)."""
    last = times[-1]
    end = f"{last:.2f} s" if last >= 0.1 else f"1/{_js_round(1 / last)} s"
    return f"{len(times)} exposures 1/{_js_round(1 / times[0])}…{end}"


def _wait_page(page, s, js, timeout_ms, what):
    """``page.wait_for_function(js)``; on a timeout, the failure shows the card and stats."""
    from playwright.sync_api import TimeoutError as PageTimeout

    try:
        page.wait_for_function(js, timeout=timeout_ms)
    except PageTimeout:
        card = page.evaluate("[...document.querySelectorAll('#probe-device, #probe-status, "
                             "#probe-message')].map((n) => n.textContent.trim())")
        pytest.fail(f"timed out waiting for {what}; the card says {card}; stats "
                    f"{json.dumps(s.stats().get('probe_device'))[:1500]}")


def _text(page, selector):
    return page.text_content(selector).strip()


def test_the_probe_card_shows_the_bracket_its_picture_and_an_unplugged_camera(browser):
    cam = SimulatedCamera(lamp_room(0.0), GEOMETRIES["fisheye-up"].rays(FRAME), fps=30, seed=3,
                          noise=False)
    s = Session(lambda index: cam, DeviceProbeOptions(refresh_s=60.0))
    try:
        page, errors = _page(browser)
        page.goto(s.url)
        page.wait_for_function("document.getElementById('probe-image').naturalWidth > 0",
                               timeout=WAIT_MS)
        st = s.stats()
        d = st["probe_device"]
        b = d["last_bracket"]
        assert d["geometry"] == "fisheye-up" and d["maps"] == 1 and st["probe_image"] == 1
        assert b["times_s"] == sorted(b["times_s"]) and len(b["times_s"]) >= 3
        # The card: no rig (no prompt), the bracket's times, settle frames, clipping as the
        # stats say, the map's age; the pill and message say the lighting's state and source.
        assert page.is_visible("#probe-device") and page.is_hidden("#probe-prompt")
        page.wait_for_function("document.getElementById('probe-bracket').textContent"
                               ".includes('last map')", timeout=WAIT_MS)
        card = _text(page, "#probe-bracket")
        assert card.startswith(_exposures_text(b["times_s"])), (card, b)
        assert f"settle {','.join(map(str, b['settle_frames']))} frames" in card, (card, b)
        assert f"bracket {b['elapsed_s']:.2f} s" in card
        assert ("a source clipped: lower bound" in card) == b["clipped"]
        assert "s ago" in card and "a map every" in card
        page.wait_for_function("document.getElementById('probe-status').textContent.trim()"
                               " === 'ok'", timeout=WAIT_MS)
        assert "probe camera 0 (fisheye-up)" in _text(page, "#probe-message")
        assert _text(page, "#probe-status") == st["probe"]["status"] == "ok"
        before = page.evaluate(LAMP_JS)
        # 240 wide, the frame's 4:3; the lamp (45 degrees up) halfway out from the centre of
        # the fisheye's circle, a few pixels of the picture.
        assert (before["src"], before["w"], before["h"]) == ("/probe.jpg?n=1", 240, 180)
        assert 0 < before["n"] < 500 and math.hypot(before["x"], before["y"]) > 0.1, before

        cam.switch(lamp_room(180.0))  # the lamp moved to the other side of the room
        s.wait_stats(lambda t: (t["probe_device"] or {}).get("maps", 0) >= 2,
                     "the switch to be bracketed")
        page.wait_for_function("document.getElementById('probe-image').getAttribute('src')"
                               " !== '/probe.jpg?n=1' && document.getElementById("
                               "'probe-image').complete", timeout=WAIT_MS)
        page.wait_for_function("document.getElementById('probe-image').naturalWidth > 0",
                               timeout=WAIT_MS)
        after = page.evaluate(LAMP_JS)
        # The lamp is now across the centre from where it was: the offsets point opposite
        # ways (the same elevation, azimuth turned 180 degrees; a few pixels' blur).
        dot = before["x"] * after["x"] + before["y"] * after["y"]
        cos = dot / (math.hypot(before["x"], before["y"]) * math.hypot(after["x"], after["y"]))
        assert cos < -0.9, (before, after)
        assert page.is_hidden("#probe-state")

        # Unplugged (and not there to reopen): the card says so, in amber, while the last
        # map still lights the object.
        cam.release()
        _wait_page(page, s, "document.getElementById('probe-state').textContent"
                   ".startsWith('reconnecting: ')", WAIT_MS, "the card to say it reconnects")
        state = _text(page, "#probe-state")
        assert "probe camera 0" in state and "reopening (attempt" in state, state
        assert page.evaluate("getComputedStyle(document.getElementById('probe-state'))"
                             ".color") == AMBER
        assert errors == [], errors
    finally:
        s.close()


def test_a_manual_rig_is_turned_and_confirmed_on_the_page(browser, tmp_path, recording):
    path, cal = small_probe_calibration(tmp_path, recording)
    views = parse_rig_views(str(RECORDING))  # the recording's own: 4 yaw steps x 3 rows
    room = TurnedRoom(cal, lamp_room(0.0, h=128))
    # The user is slow for view 1 (the rig's timeout made short then: the page says it
    # waits) and quick for the others (an hour's timeout: each stays asked for plainly until
    # confirmed), whatever time each step takes.
    rig = ManualRig(timeout_s=HOUR_S)
    s = Session(lambda index: room.cam,
                DeviceProbeOptions(geometry="rig", calibration=str(path), rig=rig,
                                   rig_views=views, refresh_s=60.0))
    try:
        page, errors = _page(browser)
        page.goto(s.url)
        button = page.get_by_role("button", name=CONFIRM)
        button.wait_for(timeout=WAIT_MS)
        assert button.get_attribute("id") == "control-confirm_view"
        prompt = "document.getElementById('probe-prompt')"
        colour = f"getComputedStyle({prompt}).color"
        for k, (yaw, pitch) in enumerate(views, 1):
            where = f"view {k}: yaw {yaw:g}°, pitch {pitch:g}°"
            if k == 1:
                # Asked for as the session started; the user is slow (past the rig's timeout,
                # made short now): the page says the rig waits, in amber.
                rig.timeout_s = 0.1
                _wait_page(page, s, f"{prompt}.dataset.waiting === '1'", WAIT_MS,
                           "the rig to wait for view 1")
                assert page.evaluate(colour) == AMBER
                waiting = _text(page, "#probe-prompt")
                assert waiting.startswith("waiting ") and waiting.endswith(
                    f"for view 1 (yaw {yaw:g}°, pitch {pitch:g}°) to be confirmed"), waiting
            else:
                # Asked for while the page looks on: the plain prompt, not amber (the rig's
                # timeout is an hour now).
                asked = f"turn the probe to {where}, then confirm"
                _wait_page(page, s, f"{prompt}.textContent === {json.dumps(asked)}", WAIT_MS,
                           f"view {k} to be asked for")
                assert page.get_attribute("#probe-prompt", "data-waiting") == "0"
                assert page.evaluate(f"getComputedStyle({prompt}).borderLeftColor") == ACCENT
                assert page.evaluate(colour) != AMBER
            assert page.is_visible("#probe-prompt")
            assert f"view {k} of {len(views)}" in _text(page, "#probe-bracket")
            rig.timeout_s = HOUR_S  # the next views are confirmed at once
            room.turn(yaw, pitch)
            button.click()
            # Confirmed: the rig moves on (or, after the last view, makes the map).
            page.wait_for_function(f"!{prompt}.textContent.startsWith('turn the probe to "
                                   f"view {k}:') && !{prompt}.textContent.startsWith("
                                   f"'waiting ')", timeout=WAIT_MS)
        st = s.wait_stats(lambda t: (t["lighting"] or {}).get("sequence") ==
                          "probe camera 0 map 1", "the rig's map to light the object")
        assert st["probe_device"]["maps"] == 1
        assert st["probe_device"]["rig"]["message"] == f"view {len(views)} confirmed"
        page.wait_for_function("document.getElementById('lighting-reason').textContent"
                               ".includes('probe camera 0 map 1')", timeout=WAIT_MS)
        page.wait_for_function("document.getElementById('probe-bracket').textContent"
                               ".includes('last map')", timeout=WAIT_MS)
        assert page.evaluate(colour) != AMBER  # nothing awaited: no call to act
        page.wait_for_function("document.getElementById('probe-image').naturalWidth > 0",
                               timeout=WAIT_MS)
        assert errors == [], errors
    finally:
        s.close()

"""A live probe camera against the simulated device: a light switched in the room reaches the
composite by itself, bracketing costs the video loop no frame, the rig's drivers (by hand
through the viewer's control, a command, a serial line), the AR camera's locks, and bad input.

The probe is ``world.device.SimulatedCamera`` (paced at 30 fps in real time, exposures taking
effect 2-4 frames late, driver units), 160x120 and noise-free: its own frame synthesis
(about 1.5 ms a frame here) is the stand-in for the camera's hardware, not work of the
pipeline, and is kept small so that it does not load the 2 cores the video loop shares.

Each test waits (at most :data:`WAIT_S`) for the states it checks — frames composited, maps
made, the rig's prompt, the probe's reads — never for a time to pass; the one latency target
(a switched light composited within 2 s) is read off the session's own timestamps.
"""

import os
import sys
import threading
import time

import cv2
import numpy as np
import pytest

from ar_relight.bench.probe_live import lamp_room, lamp_side
from ar_relight.capture.geometry import GEOMETRIES
from ar_relight.cli import main
from ar_relight.core.equirect import pixel_directions
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.pipeline.probe_device import DeviceProbe, DeviceProbeOptions, open_probe_device
from ar_relight.pipeline.probe_watch import WATCH_AGREE_FRAMES
from ar_relight.pipeline.rig import CommandRig, ManualRig, SerialRig, parse_rig_views
from ar_relight.world.device import SimulatedCamera, calibration_rays

from conftest import RECORDING

FRAME = (120, 160)  # the probe camera's frames, rows x columns
H = 32  # map rows: the lighting follows a change at its cost, not the capture's
# How long any one awaited state may take before the test fails (a bound on waiting, never a
# claim about speed).
WAIT_S = 120
HOUR_S = 3600.0  # a rig timeout no step of a test reaches


def _camera(env, **kw):
    return SimulatedCamera(env, GEOMETRIES["fisheye-up"].rays(FRAME), fps=30, seed=3,
                           noise=False, **kw)


def _wait(pred, timeout=WAIT_S, stop=None):
    deadline = time.perf_counter() + timeout
    while time.perf_counter() < deadline and not (stop is not None and stop.is_set()):
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_a_light_switched_in_the_room_reaches_the_composite_within_2_s():
    """End to end: the probe brackets the room at start, then only watches its picture; the
    lamp moved (``switch``) is seen, bracketed, mapped, submitted, judged changed by the
    monitor and rebuilt, and a frame showing it is composited within 2 s — no recapture."""
    from ar_relight.pipeline.live import Live, LiveOptions

    cam = _camera(lamp_room(0.0))
    live = Live(str(RECORDING), "camera:0", "sphere_cluster", None,
                LiveOptions(env_height=H, samples=0, keep_history=True, loop=True, method="sh",
                            device_probe=DeviceProbeOptions(refresh_s=60.0)),
                open_device=lambda index: cam)
    side = {}
    live.worker.on_publish = lambda light: side.__setitem__(light.version, lamp_side(light.env))
    box = {}

    def switch_once_running():
        try:
            if not _wait(lambda: len(live.frame_rows) >= 20, stop=live.stop_event):
                return
            box["maps_before"] = live.probe.n
            box["t"] = time.perf_counter()  # the switch itself: what the latency counts from
            cam.switch(lamp_room(180.0))
            _wait(lambda: any(side.get(r["lighting_version"]) == "-X"
                              for r in list(live.frame_rows)), stop=live.stop_event)
        finally:
            live.stop_event.set()

    user = threading.Thread(target=switch_once_running)
    user.start()
    live.run(duration_s=2 * WAIT_S)
    user.join()
    assert "t" in box, "the session never composited 20 frames"
    first = live.frame_rows[0]["lighting_version"]
    assert first and side[first] == "+X"  # lit by the first bracket before the first frame
    # One bracket at start, none while the picture stays (refresh 60 s), one for the switch.
    assert box["maps_before"] == 1
    new = [r for r in live.frame_rows if side.get(r["lighting_version"]) == "-X"]
    assert new, f"no frame showed the switched light: {live.probe.device_state()}"
    r = new[0]
    # When the first frame showing it was composited: its capture on the session clock plus
    # the video loop's own latency for it.
    shown = live.clock.wall(r["timestamp_s"]) + r["latency_ms"] / 1e3
    latency = shown - box["t"]
    built = [e for e in live.worker.events if e.get("version")]
    assert all(e["reason"] != "recapture" for e in built)
    assert built[-1]["reason"] == "light changed"
    st = live.probe.device_state()
    b = st["last_bracket"]
    assert b["times_s"] == sorted(b["times_s"]) and len(b["times_s"]) >= 3
    assert b["size"] == [FRAME[1], FRAME[0]] and st["status"] == "live" and st["maps"] >= 2
    assert live.probe.image[:2] == b"\xff\xd8"  # the page's picture of the last bracket
    print(f"\nswitch -> composite {latency:.2f} s; bracket {b['elapsed_s']:.2f} s "
          f"({len(b['times_s'])} exposures, settle {b['settle_frames']}); map cycle "
          f"{st['cycle_s']:.2f} s, of it merge + map {np.median(live.probe.work_s) * 1e3:.0f} "
          f"ms; rebuild {built[-1]['versions'][-1]['ready_ms']:.0f} ms")
    assert latency < 2.0


class _Maps:
    """A lighting worker that only counts maps: bracketing's cost, without the rebuilds a
    change of light also costs (the lighting worker's, not the probe's)."""

    def __init__(self):
        self.n, self.forced = 0, []

    def submit_env(self, env, label, force=False, **kw):
        self.n += 1
        self.forced.append(force)


def _thread_cpu_s(thread):
    return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))


# The drop test: each bracketing window takes this many maps, one bracket after another.
WINDOW_MAPS = 2
# Frames composited of each kind of window, at least (pairs of windows are added until then).
MIN_FRAMES = 20


def test_bracketing_drops_no_ar_frame(tmp_path):
    """A live session (the recording's 30 fps video) with a probe camera beside it, in
    alternating windows: the probe bracketing back to back (a recapture asked for as each
    map is made, :data:`WINDOW_MAPS` maps; a lamp moved instead would have its brackets taken
    again, as they should be, when it moves while they are taken) or watching its picture
    for as many camera frames as the bracketing window before it took. The AR mailbox drops
    frames only when the video loop is late (the two cores are shared with the lighting, the
    decoder and other programs), so both kinds of window drop some; bracketing must not drop
    more than chance gives. Windows are counted in the camera's own frames (composited plus
    dropped), not in seconds."""
    from ar_relight.envmap import write_envmap
    from ar_relight.pipeline.live import Live, LiveOptions

    write_envmap(tmp_path / "room.exr", lamp_room(0.0))
    live = Live(str(RECORDING), str(tmp_path / "room.exr"), "sphere_cluster", None,
                LiveOptions(env_height=H, samples=0, loop=True, method="sh"))
    cam = _camera(lamp_room(0.0))
    maps = _Maps()
    probe = DeviceProbe(cam, 0, maps, DeviceProbeOptions(refresh_s=60.0), height=H)
    probe.initial()
    probe.start()
    counts = {True: [0, 0, 0], False: [0, 0, 0]}  # bracketing: [dropped, frames, maps]
    cpu, wall = {True: 0.0, False: 0.0}, {True: 0.0, False: 0.0}
    box = {"pairs": 0}

    def delivered():  # camera frames so far: composited or dropped as stale
        return live.frames_done + live.slot.dropped

    def window(on, length=None):
        """One window; returns its length in camera frames."""
        d0, f0, m0, n0 = live.slot.dropped, live.frames_done, maps.n, delivered()
        c0, t0 = _thread_cpu_s(probe._thread), time.perf_counter()
        if on:
            for k in range(1, WINDOW_MAPS + 1):
                probe.recapture()  # the watch ends at once: a bracket
                if not _wait(lambda k=k: maps.n >= m0 + k, stop=live.stop_event):
                    box["stuck"] = f"no map {k} of a bracketing window: {probe.device_state()}"
                    return None
        else:
            _wait(lambda: delivered() >= n0 + length, stop=live.stop_event)
        c = counts[on]
        c[0] += live.slot.dropped - d0
        c[1] += live.frames_done - f0
        c[2] += maps.n - m0
        cpu[on] += _thread_cpu_s(probe._thread) - c0
        wall[on] += time.perf_counter() - t0
        return delivered() - n0

    def windows():
        try:
            if not _wait(lambda: live.frames_done >= 30, stop=live.stop_event):
                return
            while box["pairs"] < 4 or min(counts[True][1], counts[False][1]) < MIN_FRAMES:
                if box["pairs"] >= 40:
                    return  # said by the asserts below
                # The watching window starts once the bracketing one's last map is made:
                # nothing is asked for then, and the picture stays as it was.
                length = window(True)
                if length is None:
                    return
                window(False, length)
                box["pairs"] += 1
        finally:
            live.stop_event.set()

    user = threading.Thread(target=windows)
    user.start()
    try:
        live.run(duration_s=5 * WAIT_S)
    finally:
        user.join()
        probe.stop(2.0)
    (d_on, f_on, m_on), (d_off, f_off, m_off) = counts[True], counts[False]
    print(f"\nbracketing: {d_on} dropped of {d_on + f_on}, {m_on} maps, probe thread "
          f"{cpu[True] / max(wall[True], 1e-9):.0%} of a core; watching: {d_off} dropped of "
          f"{d_off + f_off}, {m_off} maps, {cpu[False] / max(wall[False], 1e-9):.0%}; "
          f"{box['pairs']} pairs of windows")
    assert "stuck" not in box, box["stuck"]
    assert f_on >= MIN_FRAMES and f_off >= MIN_FRAMES, (f_on, f_off, box)
    assert m_on == WINDOW_MAPS * box["pairs"]  # it did bracket ...
    assert m_off == 0  # ... and between, it watched (nothing asked, the picture unchanged)
    # Drops in windows interleaved under the same load differ by chance: as counts, by
    # about sqrt(their sum) (more, in bursts); 3 of that is what chance does not reach.
    # With 320x240 frames and the probe at the video loop's priority the bracketing windows
    # were seen to drop 69 against 36 (beyond this bound); at 160x120, 9 against 10.
    assert d_on <= d_off + 3 * np.sqrt(d_on + d_off) + 2


# Frames the probe reads from the camera after its first bracket while nothing changes: the
# watch's reference (the exposure set, up to the camera's 4 frames of settling and one that
# shows it, then frames until two agree) and at least 15 compared with it, one every WATCH_S.
WATCHED = 4 + 1 + WATCH_AGREE_FRAMES + 15


def test_the_watch_sees_a_switch_and_not_the_noise():
    """Between brackets the probe compares frames with the picture after the last bracket:
    sensor noise and 20 % lamp flicker are no change (a noisy camera watched for
    :data:`WATCHED` frames brackets nothing more); a lamp moved is one (bracketed at once);
    so is a recapture."""
    cam = SimulatedCamera(lamp_room(0.0), GEOMETRIES["fisheye-up"].rays(FRAME), fps=30, seed=5,
                          noise=True, flicker=0.2)
    maps = _Maps()
    probe = DeviceProbe(cam, 0, maps, DeviceProbeOptions(refresh_s=60.0), height=H)
    probe.initial()
    read = len(cam.records)  # the frames the first bracket took (the camera's own count)
    probe.start()
    try:
        assert _wait(lambda: len(cam.records) >= read + WATCHED)
        assert maps.n == 1  # noise and flicker alone: nothing bracketed
        cam.switch(lamp_room(180.0))
        assert _wait(lambda: maps.n == 2)
        probe.recapture()  # the viewer's button: a map now, rebuilt even if unchanged
        assert _wait(lambda: maps.n == 3) and maps.forced == [False, False, True]
    finally:
        probe.stop(2.0)


def test_a_probe_camera_that_cannot_bracket_needs_the_fallback_with_the_reason():
    """The device module's reason is the one said, before the object's set-up (the fallback
    itself is the path test_pipeline_live covers)."""
    from ar_relight.pipeline.live import Live, LiveOptions

    def mac(index):  # OpenCV's AVFOUNDATION backend has no manual exposure
        return _camera(lamp_room(0.0), backend="AVFOUNDATION")

    cap, why = open_probe_device(4, mac)
    assert cap is None and "AVFOUNDATION backend has no manual exposure" in why
    with pytest.raises(ParameterError, match="AVFOUNDATION") as e:
        Live(str(RECORDING), "camera:4", "sphere_cluster", None, LiveOptions(method="sh"),
             open_device=mac)
    assert e.value.what == "probe_fallback" and "--probe-fallback" not in str(e.value)


def test_the_ar_camera_device_has_its_exposure_and_white_balance_locked(monkeypatch):
    from ar_relight.pipeline import sources

    opened = {}

    def device(backend, **kw):
        def make(spec):
            opened["cam"] = _camera(lamp_room(0.0), backend=backend, **kw)
            return opened["cam"]
        return make

    cam = sources.VideoCamera(0, sources.LatestFrame(), sources.SessionClock(), 1 / 60)
    monkeypatch.setattr(sources.cv2, "VideoCapture", device("V4L2"))
    cam._open()
    c = opened["cam"]
    assert c.get(cv2.CAP_PROP_AUTO_EXPOSURE) == 1.0 and c.get(cv2.CAP_PROP_AUTO_WB) == 0.0
    # V4L2's 100 us units: 1/60 s is set as 167 units, 16.7 ms, and the frames say so.
    assert cam.exposure_s == pytest.approx(0.0167) and cam.refused == []
    cam = sources.VideoCamera(0, sources.LatestFrame(), sources.SessionClock(), 1 / 60)
    monkeypatch.setattr(sources.cv2, "VideoCapture", device("V4L2", wb_lockable=False))
    cam._open()
    assert len(cam.refused) == 1 and "white balance" in cam.refused[0]
    cam = sources.VideoCamera(0, sources.LatestFrame(), sources.SessionClock(), 1 / 60)
    monkeypatch.setattr(sources.cv2, "VideoCapture", device("AVFOUNDATION"))
    cam._open()
    assert cam.exposure_s == 1 / 60  # what the frames are taken as: the driver's own
    assert [r.split(" (")[0] for r in cam.refused] == ["exposure not locked",
                                                       "white balance not locked"]


class TurnedRoom:
    """A probe camera on a rig, simulated as one device (its exposure state carries from
    view to view, as a real camera's does) at rig angles (0, 0) in a room turned the other
    way: at view (yaw, pitch) it sees env(R_view R_0^T d) for its ray d."""

    def __init__(self, calibration, env):
        from ar_relight.core.camera import rig_rotation

        self.env, self.r0 = env, rig_rotation(0.0, 0.0)
        self.cam = SimulatedCamera(self._turned(rig_rotation(0.0, 0.0)),
                                   calibration_rays(calibration, supersample=1), fps=30,
                                   seed=7, noise=False)
        self.rig_rotation = rig_rotation

    def _turned(self, r_view):
        from ar_relight.core.equirect import sample_bilinear

        d = pixel_directions(64)
        return sample_bilinear(self.env, d @ (r_view @ self.r0.T).T).astype(np.float32)

    def turn(self, yaw_deg, pitch_deg):
        self.cam.switch(self._turned(self.rig_rotation(yaw_deg, pitch_deg)))


def small_probe_calibration(tmp_path, recording):
    """The bundled probe camera's calibration at a quarter of its size (160x120)."""
    from ar_relight.core.calibration import read_calibration, write_calibration

    cal = read_calibration(recording.probe_calibration)
    cal.camera_matrix = cal.camera_matrix.copy()
    cal.camera_matrix[:2] *= 0.25
    cal.width, cal.height = cal.width // 4, cal.height // 4
    write_calibration(tmp_path / "probe.yml", cal)
    return tmp_path / "probe.yml", read_calibration(tmp_path / "probe.yml")


def test_a_manual_rig_confirmed_from_the_page_makes_a_map(tmp_path, recording):
    """The rig turned by hand: the session's control table gains "confirm_view"; the page
    asks for each view, says "waiting" once the timeout passed, and each confirmation (the
    control, as POST /api/control runs it) brackets the view; all views make one map."""
    from ar_relight.pipeline.live import Live, LiveOptions

    path, cal = small_probe_calibration(tmp_path, recording)
    views = parse_rig_views(str(RECORDING))  # the recording's own: 4 yaw steps x 3 rows
    assert len(views) == 12
    room = TurnedRoom(cal, lamp_room(0.0, h=128))
    # An hour's timeout: a view asked for stays asked for plainly until confirmed, however
    # long the test takes to look; made short for view 1 (the user is slow there).
    rig = ManualRig(timeout_s=HOUR_S)
    live = Live(str(RECORDING), "camera:0", "sphere_cluster", None,
                LiveOptions(env_height=H, samples=0, keep_history=True, loop=True, method="sh",
                            device_probe=DeviceProbeOptions(geometry="rig", calibration=str(path),
                                                            rig=rig, rig_views=views,
                                                            refresh_s=60.0)),
                open_device=lambda index: room.cam)
    assert [c.name for c in live.controls][-1] == "confirm_view"
    with pytest.raises(ParameterError, match="no probe view is awaited"):
        live.control("confirm_view", None)
    seen = {}

    def turn_and_confirm():
        try:
            for k, v in enumerate(views, 1):
                if not _wait(lambda k=k: (live.probe.device_state()["rig"] or {}).get("view")
                             == k and rig._asked is not None, stop=live.stop_event):
                    return
                st = live.probe.device_state()
                seen.setdefault("prompt", st["rig"]["message"])
                if k == 1:  # the user is slow: past the rig's timeout, the page says it waits
                    rig.timeout_s = 0.1
                    _wait(lambda: live.probe.device_state()["rig"]["waiting"],
                          stop=live.stop_event)
                    seen["waiting"] = live.probe.device_state()["rig"]["message"]
                    rig.timeout_s = HOUR_S
                room.turn(*v)
                seen.setdefault("answers", []).append(live.control("confirm_view", None))
            _wait(lambda: live.worker.latest() is not None, stop=live.stop_event)
        finally:
            live.stop_event.set()

    user = threading.Thread(target=turn_and_confirm)
    user.start()
    live.run(duration_s=2 * WAIT_S)
    user.join()
    assert seen["prompt"] == (f"turn the probe to view 1: yaw {views[0][0]:g}°, pitch "
                              f"{views[0][1]:g}°, then confirm")
    assert seen["waiting"].startswith("waiting ") and "view 1" in seen["waiting"]
    assert len(seen["answers"]) == 12 and "confirmed" in seen["answers"][0]["message"]
    light = live.worker.latest()
    assert light is not None and lamp_side(light.env) == "+X"
    assert light.sequence == "probe camera 0 map 1"


def test_a_command_rig_runs_its_command_and_checks_its_status(tmp_path):
    script = tmp_path / "rotator.py"
    script.write_text("import sys\n"
                      "open(sys.argv[1], 'a').write(' '.join(sys.argv[2:]) + '\\n')\n"
                      "if float(sys.argv[2]) > 180:\n"
                      "    sys.exit('yaw beyond the end stop')\n")
    log = tmp_path / "moves.txt"
    rig = CommandRig(f"{sys.executable} {script} {log} {{yaw}} --pitch {{pitch}}")
    assert rig.move_to(90, -52) is True
    assert rig.move_to(45.5, 0) is True
    assert log.read_text() == "90 --pitch -52\n45.5 --pitch 0\n"
    with pytest.raises(InputError, match=r"exited with status 1: yaw beyond the end stop"):
        rig.move_to(270, 52)
    with pytest.raises(ParameterError, match=r"rig_command: .*\{yaw\} and \{pitch\}"):
        CommandRig("rotator --to {angle}")
    with pytest.raises(InputError, match="'no-such-rotator' not found"):
        CommandRig("no-such-rotator {yaw}").move_to(0, 0)


def test_a_serial_rig_writes_a_line_and_waits_for_ok():
    master, slave = os.openpty()
    port = os.ttyname(slave)
    lines, stop = [], threading.Event()

    def device():  # the rig's controller: "ok" once there, "err" past its end stop
        buf = b""
        while not stop.is_set():
            import select

            if select.select([master], [], [], 0.05)[0]:
                buf += os.read(master, 1024)
                while b"\n" in buf:
                    line, buf = buf.split(b"\n", 1)
                    lines.append(line.decode())
                    if line.startswith(b"MOVE 999"):
                        os.write(master, b"err end stop\r\n")
                    elif not line.startswith(b"MOVE 7"):  # 7: never answered
                        os.write(master, b"busy\r\nok\r\n")

    t = threading.Thread(target=device)
    t.start()
    # Answered moves wait as long as the controller takes (its thread may be late on a
    # loaded machine); the unanswered one waits out a short timeout.
    rig = SerialRig(port, "MOVE {yaw} {pitch}", timeout_s=WAIT_S)
    try:
        assert rig.move_to(90, -52) is True and rig.move_to(0, 52) is True
        with pytest.raises(InputError, match=r"refused 'MOVE 999 0': err end stop"):
            rig.move_to(999, 0)
        rig.timeout_s = 0.5
        with pytest.raises(InputError, match=r"no 'ok' from the rig within 0.5 s"):
            rig.move_to(7, 0)
    finally:
        rig.close()
        stop.set()
        t.join()
        os.close(master)
        os.close(slave)
    assert lines == ["MOVE 90 -52", "MOVE 0 52", "MOVE 999 0", "MOVE 7 0"]
    with pytest.raises(InputError, match="cannot open the rig's serial line"):
        SerialRig("/dev/no-such-tty").move_to(0, 0)


def _live_error(capsys, *args):
    code = main(["live", "--mesh", "torus_knot", "--port", "0", "--camera", str(RECORDING),
                 *args])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err


def test_bad_probe_camera_flags_are_one_line(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:  # the parser's own refusal: one line, status 2
        main(["live", "--mesh", "torus_knot", "--probe", "camera:0", "--probe-geometry",
              "sideways"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1
    assert "--probe-geometry" in err and "'sideways'" in err
    assert "--probe-calibration" in _live_error(capsys, "--probe", "camera:0",
                                                "--probe-geometry", "rig")
    assert "--probe-set" in _live_error(capsys, "--probe", "camera:0", "--probe-set",
                                        "circle=wide")
    assert "--probe-set" in _live_error(capsys, "--probe", "camera:0", "--probe-set",
                                        "zoom=2")
    assert "--rig-views" in _live_error(capsys, "--probe", "camera:0", "--probe-geometry",
                                        "rig", "--probe-calibration", "x.yml", "--rig-views",
                                        "0,0;90")
    assert "--mains" in _live_error(capsys, "--probe", "camera:0", "--mains", "55")
    assert "--probe-geometry" in _live_error(capsys, "--probe", str(RECORDING),
                                             "--probe-geometry", "equirect")


def test_the_viewer_serves_the_last_bracket_and_the_probe_state():
    import json
    import urllib.error
    import urllib.request

    from ar_relight.sinks import WebViewer

    cam = _camera(lamp_room(0.0))
    v = WebViewer(port=0).start()
    try:
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(v.url + "probe.jpg", timeout=WAIT_S)
        with e.value:  # its response holds the socket: closed here, not when collected
            assert e.value.code == 404
        probe = DeviceProbe(cam, 0, _Maps(), DeviceProbeOptions(), height=H,
                            on_image=v.publish_probe_image)
        probe.initial()
        with urllib.request.urlopen(v.url + "probe.jpg", timeout=WAIT_S) as r:
            jpeg, number = r.read(), r.headers["X-Probe-Image"]
        assert jpeg == probe.image and number == "1"
        img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (180, 240, 3)  # 240 wide, the frame's 4:3
        v.publish_stats({"probe_device": probe.device_state()})
        with urllib.request.urlopen(v.url + "api/stats", timeout=WAIT_S) as r:
            stats = json.loads(r.read())
        assert stats["probe_image"] == 1
        d = stats["probe_device"]
        assert d["maps"] == 1 and d["geometry"] == "fisheye-up" and d["status"] == "live"
        assert d["response"].startswith("assumed sRGB") and d["last_bracket"]["times_s"]
    finally:
        v.stop()
        cam.release()

"""The live session's parts without a browser: mailbox, probe schedule, incremental capture,
the lighting worker's failure, recapture, superseded-sequence and budget paths, the control
table of every method, and bad input to `ar-relight live`.

A live session here runs until what it is there for has happened — a version shown, a
budget's lighting sent, frames up to a given one composited — and is then stopped; its
duration is only a bound (:data:`WAIT_S`) on how long that may take.
"""

import contextlib
import dataclasses
import json
import shutil
import threading
import time
import urllib.request

import numpy as np
import pytest

from ar_relight.capture import ProbeCapture, load_sequence
from ar_relight.capture.bracket import load_view
from ar_relight.capture.response import probe_camera_response
from ar_relight.cli import main
from ar_relight.core.calibration import read_calibration
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.pipeline.lighting import LightingWorker
from ar_relight.pipeline.sources import (
    CameraFrame,
    LatestFrame,
    RecordingProbe,
    SessionClock,
    camera_kind,
    probe_kind,
)

from conftest import RECORDING

# How long a session may take to reach what a test waits for before it fails (a bound on
# waiting, never a claim about speed).
WAIT_S = 120


def _until(pred, stop, timeout=WAIT_S):
    """Wait until ``pred()`` (True) or ``stop`` is set or ``timeout`` passes (False)."""
    deadline = time.monotonic() + timeout
    while not pred():
        if stop.is_set() or time.monotonic() > deadline:
            return False
        stop.wait(0.02)
    return True


def _frame(i):
    return CameraFrame(i, np.zeros((2, 2, 3), np.uint8), 0.0, i / 30, 0.01)


def test_latest_frame_drops_stale_frames():
    slot = LatestFrame()
    assert slot.take(0.0) is None
    for i in range(3):
        slot.put(_frame(i))
    assert slot.take(0.0).index == 2 and slot.dropped == 2
    assert slot.take(0.0) is None  # taken frames are gone, never shown twice
    got = []
    t = threading.Thread(target=lambda: got.append(slot.take(WAIT_S)))
    t.start()
    slot.put(_frame(7))  # wakes a waiting taker
    t.join(WAIT_S)
    assert got[0].index == 7


def test_probe_schedule_repeats_with_the_loop(recording):
    probe = RecordingProbe(recording, None, SessionClock(), period=6.0)
    events = []
    for ev in probe._events():
        events.append(ev)
        if ev[0] > 12.5:
            break
    times = [t for t, *_ in events]
    assert times == sorted(times) and times[0] > 0
    seqs = [(round(t, 3), key) for t, kind, key, _, _ in events if kind == "sequence"]
    s0, s1 = (s.complete_s for s in recording.probe_sequences)
    # seq_000 is complete before the session starts (initial()), so it first comes back
    # one period later; seq_001 at its own time, then both every period.
    assert seqs[:3] == [(round(s1, 3), "seq_001#0"), (round(s0 + 6.0, 3), "seq_000#1"),
                        (round(s1 + 6.0, 3), "seq_001#1")]
    views = [e for e in events if e[1] == "view" and e[2] == "seq_001#0"]
    assert len(views) == len(recording.probe_sequences[1].views)
    # Each view is handed over when its last exposure is taken, before the sequence.
    for t, _, _, seq, i in views:
        assert t == pytest.approx(max(f.timestamp_s for f in seq.views[i].frames))
        assert t <= s1


@pytest.fixture(scope="module")
def probe_capture(recording):
    cal = read_calibration(recording.probe_calibration)
    return ProbeCapture(cal, probe_camera_response(recording)[0], 64)


def test_views_merged_ahead_give_the_same_map(recording, probe_capture):
    seq = recording.probe_sequences[1]
    full = probe_capture.capture(load_sequence(seq))
    brackets = [load_view(v) for v in seq.views]
    op = probe_capture.operator(brackets)
    ahead = {i: probe_capture.merge_view(brackets[i], op) for i in (0, 3, 7)}
    part = probe_capture.capture(brackets, merged=ahead)
    np.testing.assert_array_equal(part.env, full.env)  # the same arithmetic, any order
    np.testing.assert_array_equal(part.lower_bound, full.lower_bound)


def test_a_session_that_starts_with_views_merges_them_ahead(recording, sh_relighter):
    """A live session's first job is a view, before any operator exists: the operator is
    built from the manifest's stand-ins (angles, exposure times, frame size), and every
    view is merged ahead, none failed (the stand-ins lacked the times its memory check
    reads, so each first view failed and the sequence was merged whole)."""
    cal = read_calibration(recording.probe_calibration)
    fresh = ProbeCapture(cal, probe_camera_response(recording)[0], 64)  # no operator yet
    seq = recording.probe_sequences[0]
    w = LightingWorker(fresh, sh_relighter, None, keep_going=True)
    try:
        for i in range(len(seq.views)):
            w.submit_view(seq, i)
        w.submit(seq)
        w.drain()
    finally:
        w.close()
    assert not [e for e in w.events if e.get("failed")]
    assert w.events[-1]["timings_ms"]["merged_ahead"] == len(seq.views)
    assert w.latest().version >= 1


@pytest.fixture(scope="module")
def sh_relighter():
    """A real relighter that is quick to build: SH on the sphere cluster (528 vertices)."""
    from ar_relight.prt.mesh import load_mesh
    from ar_relight.relight.methods import make_relighter

    return make_relighter("sh", load_mesh("sphere_cluster"))


def _broken_sequence(seq, tmp_path):
    """``seq`` with one exposure of its last view replaced by a file that is not a JPEG."""
    bad = tmp_path / "broken.jpg"
    bad.write_bytes(b"not a jpeg")
    view = seq.views[-1]
    frames = (dataclasses.replace(view.frames[0], file=bad), *view.frames[1:])
    views = (*seq.views[:-1], dataclasses.replace(view, frames=frames))
    return dataclasses.replace(seq, id="seq_broken", views=views), bad


def test_failing_probe_keeps_the_last_lighting(recording, probe_capture, sh_relighter,
                                              tmp_path):
    s0, s1 = recording.probe_sequences
    w = LightingWorker(probe_capture, sh_relighter, None, keep_going=True)
    try:
        w.submit(s0)
        w.drain()
        first = w.latest()
        assert first.version == 1 and w.status["status"] == "ok"
        broken, _ = _broken_sequence(s1, tmp_path)
        for i in range(len(broken.views)):
            w.submit_view(broken, i)
        w.submit(broken)
        w.drain()
        assert w.latest() is first  # nothing half-built replaces it
        assert w.status["status"] == "failing"
        assert "broken.jpg" in w.status["message"] and "keeping lighting v1" in \
            w.status["message"]
        assert w.events[-1]["failed"]
        # The probe recovers: the next good sequence is built as usual.
        w.submit(s1)
        w.drain()
        assert w.latest().version == 2 and w.status["status"] == "ok"
    finally:
        w.close()


def test_recapture_rebuilds_an_unchanged_light_and_a_budget_relights(recording,
                                                                     probe_capture,
                                                                     sh_relighter):
    s0 = recording.probe_sequences[0]
    w = LightingWorker(probe_capture, sh_relighter, None, keep_going=True)
    try:
        w.submit(s0)
        w.drain()
        w.submit(s0, key="again")  # the same light: the monitor skips it
        w.drain()
        assert w.latest().version == 1 and "no relighting" in w.events[-1]["skipped"]
        w.submit(s0, key="recaptured", force=True, reason="recapture")
        w.drain()
        assert w.latest().version == 2 and w.latest().reason == "recapture"
        before = w.latest()
        w.set_budget(2)
        w.drain()
        st = w.latest()
        assert (st.version, st.budget, st.method, st.fidelity) == (3, 2, "sh", "full")
        assert st.reason == "SH bands (order^2 coefficients per channel): 2"
        # Computed again from the same map (not captured again), at the new order.
        assert st.env is before.env
        prt = sh_relighter.prt
        np.testing.assert_array_equal(st.radiance, prt.shade(prt.lighting(st.env, order=2),
                                                             order=2))
        assert not np.array_equal(st.radiance, before.radiance)
    finally:
        sh_relighter.set_budget(4)
        w.close()


def test_views_of_a_superseded_sequence_are_never_merged(recording, probe_capture,
                                                         sh_relighter, monkeypatch):
    """A sequence completed while the lighting is busy, then a newer map before it starts:
    its queued views and the sequence are dropped unrun, said in the events."""
    s1 = recording.probe_sequences[1]
    merged = []
    merge = probe_capture.merge_view
    monkeypatch.setattr(probe_capture, "merge_view",
                        lambda *a, **k: merged.append(1) or merge(*a, **k))
    env = np.full((32, 64, 3), 0.5, np.float32)
    env[8, 20] = 300.0
    w = None

    def busy(state):  # on the worker's thread: all of these queue up behind it
        if state.sequence == "first":
            for i in range(len(s1.views)):
                w.submit_view(s1, i)
            w.submit(s1)
            w.submit_env(env * 2, "newer")

    w = LightingWorker(probe_capture, sh_relighter, None, keep_going=True, on_publish=busy)
    try:
        w.submit_env(env, "first")
        w.drain()
        assert merged == [] and w._views == {}
        ev = {e["sequence"]: e for e in w.events}
        assert ev[s1.id]["superseded"] == "by newer: dropped before it started"
        assert w.latest().sequence == "newer" and w.latest().version == 2
    finally:
        w.close()


def test_worker_without_keep_going_raises(recording, probe_capture, sh_relighter, tmp_path):
    broken, _ = _broken_sequence(recording.probe_sequences[1], tmp_path)
    w = LightingWorker(probe_capture, sh_relighter, None)
    try:
        w.submit(broken)
        with pytest.raises(InputError, match=r"broken\.jpg"):
            w.drain()
    finally:
        w.close()


def test_source_kinds(tmp_path):
    assert camera_kind("0") == "device" and camera_kind(RECORDING) == "recording"
    video = RECORDING / "ar" / "frames.avi"
    assert camera_kind(video) == "video"
    with pytest.raises(ParameterError, match="neither") as e:
        camera_kind(tmp_path / "missing.avi")
    assert e.value.what == "camera"
    with pytest.raises(InputError, match="without a manifest") as e:
        camera_kind(tmp_path)
    assert e.value.what == "camera"
    assert probe_kind(RECORDING) == "recording" and probe_kind("camera:1") == "device"
    with pytest.raises(ParameterError, match="does not exist") as e:
        probe_kind(tmp_path / "env.exr")
    assert e.value.what == "probe"
    with pytest.raises(ParameterError, match="a camera index is an integer") as e:
        probe_kind("camera:x")
    assert e.value.what == "probe"


@pytest.mark.parametrize(("camera", "probe", "what", "words"), [
    ("3", str(RECORDING), "calibration", "has no manifest"),
    (str(RECORDING), "camera:57", "probe_fallback", "probe camera 57"),
    (str(RECORDING), "missing.exr", "probe", "does not exist"),
    ("missing.avi", str(RECORDING), "camera", "neither"),
])
def test_live_errors_name_their_parameters(camera, probe, what, words):
    """Bad input is said before the object is set up, under the parameter's own name (the CLI
    shows it as its flag)."""
    from ar_relight.pipeline.live import Live

    with pytest.raises(ParameterError, match=words) as e:
        Live(camera, probe, "torus_knot")
    assert e.value.what == what


def _live_error(capsys, *args):
    code = main(["live", "--mesh", "torus_knot", "--port", "0", *args])
    err = capsys.readouterr().err
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    return err


def test_live_bad_input_is_one_line(capsys, tmp_path):
    rec = str(RECORDING)
    assert "--calibration" in _live_error(capsys, "--camera", "3", "--probe", rec)
    assert "--port" in _live_error(capsys, "--camera", rec, "--probe", rec, "--port", "70000")
    assert "--transfer-coeffs" in _live_error(capsys, "--camera", rec, "--probe", rec,
                                              "--transfer-coeffs", "many")
    assert "--exposure" in _live_error(capsys, "--camera", rec, "--probe", rec,
                                       "--exposure", "0")
    assert "missing.exr" in _live_error(capsys, "--camera", rec, "--probe",
                                        str(tmp_path / "missing.exr"))
    (tmp_path / "f").write_text("x")
    assert "not a folder" in _live_error(capsys, "--camera", rec, "--probe", rec, "--record",
                                         str(tmp_path / "f"))


def test_probe_camera_that_cannot_bracket_needs_a_fallback(capsys):
    # No camera device on this index: said so, with what to give instead.
    err = _live_error(capsys, "--camera", str(RECORDING), "--probe", "camera:57")
    assert "probe camera 57" in err and "--probe-fallback" in err


@pytest.mark.parametrize("flag, value, words", [
    ("--probe-fallback", "/nonexistent/room.exr", "does not exist"),
    ("--probe-fallback", "camera:2", "neither a recording folder nor an environment map"),
    ("--probe-fallback", "", "neither a recording folder"),
    ("--rig-views", "", "expected YAW,PITCH"),
    ("--rig-views", "/", "'/': /: not a recording"),
])
def test_a_probe_cameras_own_flags_are_named(capsys, flag, value, words):
    """Each is checked before the camera is tried, and named as given (the fallback was
    named --probe, after a warning that the camera could not be opened)."""
    err = _live_error(capsys, "--camera", str(RECORDING), "--probe", "camera:57", flag, value)
    assert err.startswith(f"ar-relight live: error: {flag}: ") and words in err, err


def test_video_file_camera_needs_a_calibration_of_its_size(capsys, tmp_path, recording):
    from ar_relight.core.calibration import write_calibration

    cal = read_calibration(recording.ar_calibration)
    cal.width, cal.height = 320, 240
    write_calibration(tmp_path / "small.yml", cal)
    shutil.copy(RECORDING / "ar" / "frames.avi", tmp_path / "v.avi")
    err = _live_error(capsys, "--camera", str(tmp_path / "v.avi"), "--probe", str(RECORDING),
                      "--calibration", str(tmp_path / "small.yml"))
    assert "320x240" in err and "640x480" in err


def test_bench_live_quick_measures_both_latencies(tmp_path):
    """The benchmark's short form: a real session on the recording, served to a stream
    client; its report holds frame latencies and the recorded light change's latency."""
    from ar_relight.bench.live import run

    run(tmp_path, quick=True)
    report = json.loads((tmp_path / "live.json").read_text())
    row = next(r for r in report["rows"] if r["window"] == "all")
    assert row["frames_sent"] > 30
    assert 0 < row["g2g_median_ms"] <= row["g2g_p95_ms"]
    assert row["lighting_changes"] >= 1 and row["lighting_median_ms"] > 0
    assert (tmp_path / "live.md").read_text().count("| 4 |") == 2


def test_live_with_an_environment_map_probe_and_its_controls(tmp_path):
    """An EXR as the probe: read before the first frame, re-read on recapture (rebuilt
    though unchanged); controls check their values; frames are composited meanwhile."""
    from ar_relight.pipeline.live import Live, LiveOptions
    from ar_relight.relight.methods import METHODS
    from ar_relight.sinks import WebViewer
    from ar_relight.sinks.controls import control_values

    _room(tmp_path)
    viewer = WebViewer(port=0)
    live = Live(str(RECORDING), str(tmp_path / "room.exr"), "torus_knot", viewer,
                # bounces 0: the versions counted here are the controls' (the bounce's own
                # re-bounced versions are tested in test_bounce_pipeline)
                LiveOptions(env_height=64, keep_history=True, transfer_coeffs=64, bounces=0))
    # One table: the viewer gets it as it is, and its names are the only valid ones.
    assert viewer.controls is live.controls
    assert [(c.name, c.kind) for c in live.controls] == [
        ("recapture", "button"), ("shadows", "switch"), ("transfer_coeffs", "select"),
        ("show_envmap", "page")]
    coeffs = live.controls[2]
    assert coeffs.label == "Transfer coefficients per vertex"
    assert coeffs.choices == METHODS["paper"].budget_choices(live.object.relighter)
    assert coeffs.choices[:2] == ((None, "all"), (4096, "4096")) and (32, "32") in coeffs.choices
    assert control_values(live.controls) == {"shadows": True, "transfer_coeffs": 64}
    with pytest.raises(ParameterError, match=r"^transfer_coeffs: .*got 'many'$"):
        live.control("transfer_coeffs", "many")
    with pytest.raises(ParameterError, match=r"^shadows: .*got 1$"):
        live.control("shadows", 1)
    with pytest.raises(ParameterError, match=r"^name: unknown control 'budget'; valid: "
                                             r"recapture, shadows, transfer_coeffs$"):
        live.control("budget", 32)
    assert live.control("transfer_coeffs", 32) == {
        "transfer_coeffs": 32, "message": "transfer coefficients per vertex: 32"}
    assert live.control("shadows", False) == {"shadows": False}
    assert control_values(live.controls)["shadows"] is False
    assert live.control("shadows", True) == {"shadows": True}
    n = len(live.object.relighter.fidelities)  # versions per change of light

    def recapture_once_frames_flow():
        try:
            if _until(lambda: len(live.frame_rows) >= 5, live.stop_event):
                live.control("recapture", None)
            # Until the recapture's full version (the second light's last) is shown, and
            # more than ten frames are composited.
            _until(lambda: live.frames_done > 10 and any(
                r["lighting_version"] == 2 * n for r in list(live.frame_rows)),
                live.stop_event)
        finally:
            live.stop_event.set()

    asker = threading.Thread(target=recapture_once_frames_flow)
    asker.start()
    summary = live.run(duration_s=WAIT_S)
    asker.join()
    built = [e for e in live.worker.events if e.get("version")]
    assert [(e["version"], e["full_version"]) for e in built] == [(1, n), (n + 1, 2 * n)]
    assert built[0]["sequence"] == "room.exr" and built[1]["reason"] == "recapture"
    # The control came before the first lighting: every lighting is shaded with 32.
    assert {e["budget"] for ev in built for e in ev["versions"]} == {32}
    assert live.worker.latest().budget == 32 and live.object.relighter.budget == 32
    assert [e["text"] for e in live._events][:3] == [
        "transfer coefficients per vertex: 32", "shadows off", "shadows on"]
    assert summary["frames"] > 10 and summary["stop_s"] < 1.0
    shown = {r["lighting_version"] for r in live.frame_rows}
    assert shown <= set(range(2 * n + 1)) and n in shown  # from the first full version on
    assert {r["lighting_method"] for r in live.frame_rows} == {"paper"}


def _room(folder, h=64):
    """An EXR probe of a grey room with one lamp, ``folder``/room.exr."""
    from ar_relight.envmap import write_envmap

    env = np.full((h, 2 * h, 3), 0.5, np.float32)
    env[10:12, 30:32] = 400.0  # a lamp
    write_envmap(folder / "room.exr", env)
    return folder / "room.exr"


def _http(url, body=None):
    """(status, JSON answer) of a GET, or of a POST of ``body`` as JSON."""
    import urllib.error

    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method="GET" if data is None else "POST",
                                 headers={"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=WAIT_S) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        with e:
            return e.code, json.loads(e.read())


@pytest.mark.parametrize(("method", "budget", "bad", "refusal"), [
    ("sh", 2, 9, "order: must be an integer in 1..8, got 9"),
    ("ng2003", 50, 0, "k: must be an integer in 1..6144, got 0"),
])
def test_live_with_a_peer_method_and_its_budget_control_from_the_page(tmp_path, method,
                                                                      budget, bad, refusal):
    """Live with another method than the paper's: the page's budget control is that
    method's (from /api/controls), a bad value is a 400 naming it, a good one relights with
    the new budget and frames show it."""
    from ar_relight.pipeline.live import Live, LiveOptions
    from ar_relight.relight.methods import METHODS
    from ar_relight.sinks import WebViewer

    viewer = WebViewer(port=0)
    live = Live(str(RECORDING), str(_room(tmp_path)), "sphere_cluster", viewer,
                LiveOptions(env_height=64, keep_history=True, method=method, bounces=0))
    b, page = METHODS[method].budget, {}

    def watch():  # a stream client: what is sent to it is what latencies count
        with contextlib.suppress(OSError), \
                urllib.request.urlopen(viewer.url + "stream.mjpg", timeout=WAIT_S) as stream:
            while not live.stop_event.is_set() and stream.read(65536):
                pass

    def use_the_page():
        try:
            _until(lambda: len(live.frame_rows) >= 5, live.stop_event)
            page["watcher"] = threading.Thread(target=watch)
            page["watcher"].start()
            page["table"] = _http(viewer.url + "api/controls")
            page["bad"] = _http(viewer.url + "api/control", {"name": b.name, "value": bad})
            page["ok"] = _http(viewer.url + "api/control", {"name": b.name, "value": budget})
            # Until a frame sent shows the new budget's version.
            _until(lambda: (light := live.worker.latest()).budget == budget
                   and light.version in live.lighting_latency, live.stop_event)
        finally:
            live.stop_event.set()

    user = threading.Thread(target=use_the_page)
    user.start()
    summary = live.run(duration_s=WAIT_S)
    user.join()
    page["watcher"].join(WAIT_S)
    status, table = page["table"]
    control = next(c for c in table if c["kind"] == "select")
    r = live.object.relighter
    assert status == 200 and control["name"] == b.name and control["enabled"]
    assert control["label"] == b.help[:1].upper() + b.help[1:]
    assert [c["value"] for c in control["choices"]] == [
        v for v, _ in METHODS[method].budget_choices(r)]
    assert r.budget_keeps_lighting is False and b.default in [c["value"] for c in
                                                               control["choices"]]
    assert page["bad"] == (400, {"error": refusal})
    assert page["ok"] == (200, {"ok": True, b.name: budget, "message": f"{b.help}: {budget}"})
    light = live.worker.latest()
    assert (light.method, light.fidelity, light.budget) == (method, "full", budget)
    assert light.reason == f"{b.help}: {budget}"
    ev = live.worker.events[-1]
    assert ev["reason"] == light.reason and ev["latency_ms"] == ev["full_latency_ms"] > 0
    assert summary["lighting_changes"][-1] == {
        "sequence": "room.exr", "version": light.version, "full_version": light.version,
        "latency_ms": ev["latency_ms"], "full_latency_ms": ev["full_latency_ms"]}
    rows = [row for row in live.frame_rows if row["lighting_version"] == light.version]
    assert rows and {row["lighting_method"] for row in live.frame_rows} == {method}
    assert {row["lighting_fidelity"] for row in rows} == {"full"}


def _cut_exr(folder):
    from ar_relight.core.imageio import write_exr

    write_exr(folder / "full.exr", np.full((32, 64, 3), 0.5, np.float32))
    data = (folder / "full.exr").read_bytes()
    (folder / "cut.exr").write_bytes(data[: len(data) - 16])
    return folder / "cut.exr"


@pytest.mark.parametrize("how", ["probe", "fallback"])
def test_a_broken_probe_map_is_refused_before_the_object_is_set_up(monkeypatch, tmp_path, how):
    from ar_relight.pipeline import live as live_module
    from ar_relight.pipeline import session as session_module

    def never(*args, **kwargs):
        raise AssertionError("the object was set up before the probe map was read")

    monkeypatch.setattr(session_module, "VirtualObject", never)
    monkeypatch.setattr(session_module, "open_probe_device",
                        lambda index, open_device=None: (None, f"probe camera {index} cannot "
                                                               f"be opened"))
    cut = _cut_exr(tmp_path)
    probe, fallback = (cut, None) if how == "probe" else ("camera:57", str(cut))
    with pytest.raises(InputError, match=r"cannot read EXR.*truncated or corrupt") as e:
        live_module.Live(str(RECORDING), str(probe), "torus_knot", None,
                         live_module.LiveOptions(probe_fallback=fallback))
    assert str(e.value.what) == str(cut)


class _Worker:
    def __init__(self):
        self.submitted = []

    def submit_env(self, env, label, **kwargs):
        self.submitted.append((env, label))


def test_an_env_probe_uses_the_map_read_at_set_up_once_and_reads_the_file_on_recapture(
        monkeypatch, tmp_path):
    from ar_relight.envmap import write_envmap
    from ar_relight.pipeline import sources

    env = np.full((16, 32, 3), 0.25, np.float32)
    write_envmap(tmp_path / "room.exr", env)
    first = sources.read_env_probe(tmp_path / "room.exr", 8)
    assert first.shape == (8, 16, 3)  # taken down to the height asked for
    reads = []
    read = sources.read_env_probe
    monkeypatch.setattr(sources, "read_env_probe", lambda *a: reads.append(a) or read(*a))
    worker = _Worker()
    probe = sources.EnvProbe(tmp_path / "room.exr", worker, 8, first=first)
    probe.initial()
    assert worker.submitted[0][0] is first and reads == []  # no second read
    probe.recapture()
    assert len(reads) == 1 and worker.submitted[1][0].shape == (8, 16, 3)
    probe.initial()  # the map read at set-up serves once: the file is read again
    assert len(reads) == 2


def test_live_follows_the_ar_cameras_unannounced_exposure_step():
    """Live on the default recording, whose AR camera doubles its exposure 1 s in without
    saying so: the camera scale, found on the table in the frames live has time for, is back
    within 2 % of its settled value within the issue's 1 s target (on the recording's own
    timestamps), and every row says it. The session runs until it has composited a frame
    1.8 s past the step (the settled value is read 1-1.5 s after it; the room's light
    changes 2 s after it)."""
    from types import SimpleNamespace

    from ar_relight.evaluate import scale_follow
    from ar_relight.pipeline.live import Live, LiveOptions

    truth = json.loads((RECORDING / "truth" / "truth.json").read_text())
    (step,) = truth["ar_exposure_steps"]
    live = Live(str(RECORDING), str(RECORDING), "sphere_cluster", None,
                LiveOptions(env_height=64, bounces=0))
    last = step["frame"] + round(1.8 * 30)

    def stop_past_the_step():
        try:
            _until(lambda: live.frame_rows and live.frame_rows[-1]["frame"] >= last,
                   live.stop_event)
        finally:
            live.stop_event.set()

    user = threading.Thread(target=stop_past_the_step)
    user.start()
    live.run(duration_s=WAIT_S)
    user.join()
    assert live.frame_rows[-1]["frame"] >= last
    rows = [r for r in live.frame_rows if r.get("camera_scale_r") is not None]
    assert len(rows) == len(live.frame_rows) > 10
    follow = scale_follow(SimpleNamespace(rows=rows), truth, 30.0)["steps"][0]
    assert follow["recovery_s"] is not None and follow["recovery_s"] <= 1.0, follow

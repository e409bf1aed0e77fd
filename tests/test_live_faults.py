"""Faults while live runs: a viewer's client vanishing in the middle of a frame, the probe
recording's files deleted under the session. Each: the session goes on, the reason is shown,
nothing is left behind. Each waits (at most :data:`WAIT_S`) for the state it checks, never
for a time to pass."""

import logging
import os
import shutil
import socket
import struct
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from ar_relight.sinks.web import WebViewer

from conftest import RECORDING, ROOT

# How long any one awaited state may take before the test fails (a bound on waiting, never a
# claim about speed).
WAIT_S = 120


def _noise_jpeg(w=640, h=480, seed=0):
    """An incompressible JPEG (~0.5 MB): one frame spans many socket writes."""
    img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert ok and len(buf) > 200_000
    return buf.tobytes()


def _wait(pred, timeout=WAIT_S, what="it"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def _stream_client(port):
    s = socket.create_connection(("127.0.0.1", port), timeout=WAIT_S)
    s.sendall(b"GET /stream.mjpg HTTP/1.1\r\nHost: test\r\n\r\n")
    return s


def test_a_client_vanishing_mid_frame_leaves_the_others_served(caplog):
    v = WebViewer(port=0).start()
    port = int(v.url.rstrip("/").rsplit(":", 1)[1])
    jpeg = _noise_jpeg()
    stop = threading.Event()

    def produce():
        i = 0
        while not stop.is_set():
            v.publish_frame(jpeg, {"index": i, "t_capture": time.perf_counter(),
                                   "lighting_version": 1})
            i += 1
            time.sleep(0.01)

    producer = threading.Thread(target=produce)
    try:
        with caplog.at_level(logging.WARNING, logger="ar_relight"):
            producer.start()
            gone = _stream_client(port)
            _wait(lambda: v.clients == 1, what="the first client")
            assert len(gone.recv(65536)) > 0  # inside a frame: the rest is still to come
            # Vanish without a goodbye: SO_LINGER 0 makes close() send a reset, as a page
            # killed mid-download or a dropped network does.
            gone.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            gone.close()
            _wait(lambda: v.clients == 0, what="the vanished client to be dropped")
            # Another client is served whole frames as before.
            other = _stream_client(port)
            try:
                data = b""
                while data.count(b"\xff\xd9") < 2:  # two complete JPEGs
                    chunk = other.recv(1 << 20)
                    assert chunk, "the server closed the second client"
                    data += chunk
                assert b"Content-Type: image/jpeg" in data and v.clients == 1
            finally:
                other.close()
    finally:
        stop.set()
        producer.join()
        v.stop()
    assert not v._thread.is_alive()
    # A vanished client is an ordinary event, not an error to report.
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR], caplog.text


def _linked_copy(root, dst):
    """The bundled recording and the calibrations it names (``../../calibration``) as hard
    links under ``dst``: deleting a file of the copy leaves the original."""
    for part in (RECORDING.relative_to(ROOT), Path("calibration")):
        shutil.copytree(ROOT / part, dst / part, copy_function=os.link)
    return dst / RECORDING.relative_to(ROOT)


def test_probe_files_deleted_while_live_runs_keep_the_last_lighting(tmp_path):
    import gc
    import warnings

    from ar_relight.pipeline.live import Live, LiveOptions

    # This test opens no socket: collect what earlier tests' servers left for the collector
    # now, so a socket they closed late is not reported against this session.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ResourceWarning)
        gc.collect()

    rec = _linked_copy(ROOT, tmp_path)
    live = Live(str(rec), str(rec), "sphere_cluster", None,
                LiveOptions(samples=0, keep_history=True))
    # The second probe sequence's frames vanish before the session reaches them (as a
    # recording on a disk being cleaned up would).
    second = live.rec.probe_sequences[1]
    doomed = [f.file for view in second.views for f in view.frames]
    frames_before = []

    def until(pred):
        deadline = time.monotonic() + WAIT_S
        while not pred() and not live.stop_event.is_set() and time.monotonic() < deadline:
            live.stop_event.wait(0.02)

    def delete_once_running():
        try:
            until(lambda: len(live.frame_rows) >= 3)
            frames_before.append(len(live.frame_rows))
            for p in doomed:
                os.unlink(p)
            # Until the second sequence's job has failed and ten more frames are composited.
            until(lambda: live.frames_done > frames_before[0] + 10 and any(
                e.get("failed") for e in list(live.worker.events)
                if e["sequence"] == second.id))
        finally:
            live.stop_event.set()

    deleter = threading.Thread(target=delete_once_running)
    deleter.start()
    summary = live.run(duration_s=WAIT_S)
    deleter.join()
    # The session went on composited frames after the files were gone...
    assert summary["frames"] > frames_before[0] + 10
    # ...kept the lighting it had, and says why, naming a missing file.
    first = live.worker.latest()
    assert first.sequence == live.rec.probe_sequences[0].id and first.fidelity == "full"
    # its coarse, its full, and the full bounced again with the table's albedo found in the
    # frames (the first tracked frame, then four: two, unless load left too few frames)
    from ar_relight.pipeline.lighting import is_rebounce

    table = [e for e in live.worker.events if is_rebounce(e) and e.get("version")]
    assert 1 <= len(table) <= 2
    assert first.version == len(live.object.relighter.fidelities) + len(table)
    assert live.worker.status["status"] == "failing"
    assert any(str(p.name) in live.worker.status["message"] for p in doomed)
    assert RECORDING.joinpath(os.path.relpath(doomed[0], rec)).is_file()

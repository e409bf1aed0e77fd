"""The whole pipeline on a recorded session: track, relight, render, composite, in time order.

Two threads. The *video loop* (the caller's thread) decodes each AR frame, tracks the board,
renders the relit object and its shadow at the pose and composites them over the frame. The
*lighting worker* takes each probe sequence once the replay clock reaches the time its last
frame was taken: capture → light monitor → lighting grid → per-vertex radiance and shadow
ratios, published as one immutable :class:`LightingState`. The video loop picks up the newest
state between frames, so frames keep coming while lighting is rebuilt and no frame ever mixes
two lightings. Sequences already complete when the session starts are captured before its
first frame (there is no light to show the object in before them).

Convention
----------
The object's mesh is in its own frame, metres, Z up, z = 0 its resting plane; it is placed
with its origin at ``placement`` on the board (world frame, default the board's centre),
translated only, so its normals (and transfer) hold in the world frame unchanged.
"""

import contextlib
import logging
import math
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ar_relight.capture import (
    ProbeCapture,
    load_sequence,
    read_response,
    recover_response,
    response_path,
    write_response,
)
from ar_relight.capture.response import ar_camera_response
from ar_relight.core.calibration import read_calibration
from ar_relight.core.errors import InputError
from ar_relight.core.recording import load_recording
from ar_relight.envmap import LightMonitor
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.plane import rests_on_table, support_plane
from ar_relight.prt.precompute import precompute
from ar_relight.relight.paper import GridRelighter
from ar_relight.relight.shadow import ShadowRatio
from ar_relight.render.composite import Compositor
from ar_relight.render.radiometry import CameraRadiometry
from ar_relight.tracking.tracker import Tracker

log = logging.getLogger(__name__)

# A mesh more than this many board diagonals across is almost surely not in metres.
MAX_MESH_BOARD_RATIO = 10.0
# Scheduling priority of the video loop relative to the lighting worker (see Replay.run).
VIDEO_NICE = 5
# The per-frame stages timed in frames.csv, in loop order.
STAGES = ("decode", "detect", "pose", "upload", "render", "read", "distort", "composite",
          "encode")


@dataclass
class ReplayOptions:
    """Settings of a replay (see ``ar-relight replay --help``)."""

    grid: int = 32
    sources: int = 16
    env_height: int = 128
    shadow: bool = True
    hold_s: float = 0.25
    filter: bool = True
    samples: int = 4
    placement: tuple | None = None  # (x, y) metres, world frame; None: the board's centre
    max_frames: int | None = None
    keep_frames: tuple = ()  # frame indices whose composites are returned (for evaluation)


@dataclass(frozen=True)
class LightingState:
    """One published lighting: every array is new, never written again."""

    version: int
    sequence: str
    radiance: np.ndarray  # (V, 3) float32 per-vertex outgoing radiance
    shadow: np.ndarray | None  # (M,) float32 plane shadow ratios, None without a plane
    available_wall: float  # perf_counter time the sequence became available
    timings_ms: dict


@dataclass
class ReplayResult:
    rows: list
    lighting: list  # dicts per probe sequence: version, latency, timings, skipped
    summary: dict
    kept: dict = field(default_factory=dict)  # frame index -> composited (H, W, 3) uint8


def check_video_size(calibration, width, height, where):
    """The calibration must belong to frames of this size (the intrinsics are in pixels)."""
    if calibration.width is None:
        log.warning("%s: calibration has no image size; assuming it is the video's %dx%d",
                    where, width, height)
        return
    if (calibration.width, calibration.height) != (width, height):
        raise InputError(where, f"calibration is for {calibration.width}x{calibration.height} "
                                f"images but the video's frames are {width}x{height}")


def place_mesh(mesh, board, placement=None):
    """The mesh's vertices in the world frame (V, 3) float32, origin at ``placement``."""
    bw, bh = board.size_m
    xy = (bw / 2, -bh / 2) if placement is None else placement
    extent = float(np.max(np.ptp(mesh.vertices, axis=0)))
    diag = math.hypot(bw, bh)
    if extent > MAX_MESH_BOARD_RATIO * diag:
        raise InputError("--mesh", f"{mesh.name} is {extent:.3g} m across, {extent / diag:.0f}x "
                                   f"the board's {diag:.3g} m diagonal; meshes are read in "
                                   f"metres")
    offset = np.array([xy[0], xy[1], 0.0], np.float32)
    return np.asarray(mesh.vertices, np.float32) + offset


def behind_camera(vertices, T_cam_world):
    """True when every vertex (V, 3) world frame lies behind the camera (z_cam <= 0): nothing
    of the object can be drawn at this pose (checked on the bounding box's corners)."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    z = corners @ T_cam_world[2, :3] + T_cam_world[2, 3]
    return bool(np.all(z <= 0.0))


class LightingWorker:
    """Builds lighting from probe sequences on a thread of its own (see module docstring)."""

    def __init__(self, probe_capture, relighter, shadow):
        self.capture, self.relighter, self.shadow = probe_capture, relighter, shadow
        self.monitor = LightMonitor()
        self.events = []
        self._latest = None
        self._version = 0
        self._lock = threading.Lock()
        self._queue = queue.Queue()
        self._error = None
        self._thread = threading.Thread(target=self._run, name="lighting", daemon=True)
        self._thread.start()

    def submit(self, sequence):
        self._queue.put((sequence, time.perf_counter()))

    def latest(self):
        if self._error is not None:
            raise self._error
        with self._lock:
            return self._latest

    def drain(self):
        """Wait until every submitted sequence is processed."""
        self._queue.join()
        if self._error is not None:
            raise self._error

    def close(self):
        self._queue.put(None)
        self._thread.join()

    def _run(self):
        while (item := self._queue.get()) is not None:
            try:
                self._process(*item)
            except Exception as e:  # surfaced to the video loop by latest()
                self._error = e
            finally:
                self._queue.task_done()
        self._queue.task_done()

    def _process(self, seq, available):
        t = {}
        t0 = time.perf_counter()
        brackets = load_sequence(seq)
        t1 = time.perf_counter()
        cap = self.capture.capture(brackets, f"probe sequence {seq.id}")
        t2 = time.perf_counter()
        change = self.monitor.update(cap.env)
        t3 = time.perf_counter()
        t.update(decode_ms=(t1 - t0) * 1e3, capture_ms=(t2 - t0) * 1e3,
                 monitor_ms=(t3 - t2) * 1e3)
        event = {"sequence": seq.id, "available_wall": available, "timings_ms": t,
                 "relative_change": change.relative_change, "version": None,
                 "latency_ms": None, "first_frame": None}
        if not change.changed:
            event["skipped"] = (f"light changed by {change.relative_change:.2%} "
                                f"(threshold {change.threshold:.0%}): no relighting")
            log.info("%s: %s", seq.id, event["skipped"])
            self.events.append(event)
            return
        lighting = self.relighter.lighting(cap.env)
        t4 = time.perf_counter()
        radiance = self.relighter.shade(lighting)
        t5 = time.perf_counter()
        ratio = self.shadow.ratio(cap.env) if self.shadow is not None else None
        t6 = time.perf_counter()
        t.update(lighting_ms=(t4 - t3) * 1e3, shade_ms=(t5 - t4) * 1e3,
                 shadow_ms=(t6 - t5) * 1e3, total_ms=(t6 - t0) * 1e3)
        self._version += 1
        event["version"] = self._version
        self.events.append(event)
        state = LightingState(self._version, seq.id, radiance, ratio, available, t)
        with self._lock:
            self._latest = state
        log.info("%s: lighting v%d ready %.0f ms after the sequence was available "
                 "(capture %.0f, lighting %.0f, shading %.0f, shadow %.0f)", seq.id,
                 self._version, (t6 - available) * 1e3, t["capture_ms"], t["lighting_ms"],
                 t["shade_ms"], t["shadow_ms"])


def _probe_response(rec, first_sequence):
    path = response_path(rec.probe_calibration)
    if path.is_file():
        return read_response(path)
    response = recover_response(load_sequence(first_sequence))
    write_response(path, response)
    log.info("probe response recovered from %s and stored in %s", first_sequence.id, path)
    return response


class Replay:
    """Everything a replay sets up once: cameras, object, transfer, renderer, tracker."""

    def __init__(self, recording, mesh, options=None):
        self.options = o = options or ReplayOptions()
        self.rec = rec = load_recording(recording) if not hasattr(recording, "root") else \
            recording
        t0 = time.perf_counter()
        self.calibration = read_calibration(rec.ar_calibration)
        cap = cv2.VideoCapture(str(rec.ar_video))
        try:
            if not cap.isOpened():
                raise InputError(rec.ar_video, "OpenCV cannot open the AR video")
            self.size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                         int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
            self.fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        finally:
            cap.release()
        check_video_size(self.calibration, *self.size, rec.ar_calibration)
        response, source = ar_camera_response(rec)
        log.info("AR camera response: %s", source)
        self.compositor = Compositor(CameraRadiometry(response.table))

        self.mesh = load_mesh(mesh)
        self.vertices = place_mesh(self.mesh, rec.board, o.placement)
        transfer = precompute(self.mesh).transfer
        self.relighter = GridRelighter(transfer, self.mesh.normals, self.mesh.albedo,
                                       grid=o.grid, sources=o.sources)
        self.plane = None
        if not o.shadow:
            log.info("shadow pass skipped: turned off")
        elif not rests_on_table(self.vertices):
            log.info("shadow pass skipped: the object does not rest on the table (lowest "
                     "point %.3f m above it): no support plane", float(self.vertices[:, 2].min()))
        else:
            self.plane = support_plane(self.vertices, self.mesh.faces, res=transfer.res,
                                       charts=transfer.charts)
        self.shadow = ShadowRatio(self.plane) if self.plane is not None else None
        probe_cal = read_calibration(rec.probe_calibration)
        self.probe = ProbeCapture(probe_cal, _probe_response(rec, rec.probe_sequences[0]),
                                  o.env_height)
        self.setup_s = time.perf_counter() - t0

    def _renderer(self):
        from ar_relight.render.renderer import Renderer

        w, h = self.size
        r = Renderer(w, h, self.calibration.camera_matrix, self.calibration.dist_coeffs,
                     samples=self.options.samples)
        r.set_mesh(self.vertices, self.mesh.faces,
                   closed=bool(self.mesh.report.get("watertight", False)))
        if self.plane is not None:
            r.set_shadow_plane(self.plane.vertices, self.plane.faces,
                               np.ones(len(self.plane.vertices), np.float32))
        return r

    def run(self, video_sink=None, on_frame=None):
        """Replay the session; ``video_sink`` (a :class:`ar_relight.sinks.VideoSink`, entered)
        gets every composited frame. Returns a :class:`ReplayResult`.

        The video loop runs on a thread of its own at a lower scheduling priority (nice +5;
        the GL rasteriser's and the encoder's threads, started from it, inherit it), so that
        on a machine with few cores a lighting rebuild is not starved by frames: the video
        only has to keep up, the lighting has to be fast. Ctrl-C stops it at the next frame.
        """
        worker = LightingWorker(self.probe, self.relighter, self.shadow)
        stop, box = threading.Event(), {}

        def loop():
            try:
                with contextlib.suppress(OSError, AttributeError):  # not everywhere
                    os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), VIDEO_NICE)
                box["result"] = self._run_loop(worker, video_sink, on_frame, stop)
            except BaseException as e:
                box["error"] = e

        thread = threading.Thread(target=loop, name="video")
        try:
            thread.start()
            while thread.is_alive():
                thread.join(0.1)
        except KeyboardInterrupt:
            stop.set()
            thread.join()
            raise
        finally:
            worker.close()
        if "error" in box:
            raise box["error"]
        return box["result"]

    def _run_loop(self, worker, video_sink, on_frame, stop):
        o, rec = self.options, self.rec
        frames = rec.ar_frames[: o.max_frames] if o.max_frames else rec.ar_frames
        pending = sorted(rec.probe_sequences, key=lambda s: s.complete_s)
        renderer = self._renderer()
        tracker = Tracker(rec.board, self.calibration, hold_s=o.hold_s, filter=o.filter)
        cap = cv2.VideoCapture(str(rec.ar_video))
        rows, kept = [], {}
        counts = {"decode_failed": 0, "behind_camera": 0, "no_lighting": 0}
        shown_version, t_start = 0, None
        try:
            t0 = frames[0].timestamp_s
            while pending and pending[0].complete_s <= t0:
                worker.submit(pending.pop(0))
            worker.drain()
            t_start = time.perf_counter()
            for fr in frames:
                if stop.is_set():
                    raise KeyboardInterrupt
                tm = {}
                a = time.perf_counter()
                ok, bgr = cap.read()
                if not ok or bgr is None:
                    counts["decode_failed"] += 1
                    log.warning("frame %d (t = %.3f s) could not be decoded: skipped",
                                fr.index, fr.timestamp_s)
                    rows.append({"frame": fr.index, "timestamp_s": fr.timestamp_s,
                                 "status": "decode_failed"})
                    continue
                if bgr.shape[1::-1] != self.size:
                    raise InputError(rec.ar_video, f"frame {fr.index} is {bgr.shape[1]}x"
                                                   f"{bgr.shape[0]}, not {self.size[0]}x"
                                                   f"{self.size[1]} like the first")
                rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                tm["decode"] = (time.perf_counter() - a) * 1e3
                while pending and pending[0].complete_s <= fr.timestamp_s:
                    worker.submit(pending.pop(0))
                st = tracker.update(rgb, fr.timestamp_s)
                tm["detect"], tm["pose"] = st.detect_ms, st.pose_ms
                a = time.perf_counter()
                light = worker.latest()
                if light is not None and light.version != shown_version:
                    renderer.set_radiance(light.radiance)
                    if light.shadow is not None:
                        renderer.update_shadow_ratio(light.shadow)
                tm["upload"] = (time.perf_counter() - a) * 1e3
                status, out, changed = st.status, rgb, 0
                if light is None:
                    counts["no_lighting"] += 1
                elif st.T_cam_world is not None:
                    if behind_camera(self.vertices, st.T_cam_world):
                        status = "behind_camera"
                        counts["behind_camera"] += 1
                    else:
                        r = renderer.render(st.T_cam_world)
                        tm.update({k: v for k, v in r.timings_ms.items()})
                        a = time.perf_counter()
                        if r.bbox is not None:
                            out, changed = self.compositor.composite(
                                rgb, fr.exposure_s, r.radiance, r.alpha, r.shadow, r.bbox)
                        tm["composite"] = (time.perf_counter() - a) * 1e3
                a = time.perf_counter()
                if video_sink is not None:
                    video_sink.write(out)
                tm["encode"] = (time.perf_counter() - a) * 1e3
                now = time.perf_counter()
                version = 0
                if light is not None and st.T_cam_world is not None and status != \
                        "behind_camera":
                    version = light.version
                    if version != shown_version:
                        shown_version = version
                        for ev in worker.events:
                            if ev["version"] == version:
                                ev["latency_ms"] = (now - ev["available_wall"]) * 1e3
                                ev["first_frame"] = fr.index
                if fr.index in o.keep_frames:
                    kept[fr.index] = out.copy() if out is rgb else out
                row = {"frame": fr.index, "timestamp_s": fr.timestamp_s, "status": status,
                       "lighting_version": version, "n_points": st.n_points,
                       "reprojection_px": st.reprojection_rms_px, "composited_px": changed,
                       "timings_ms": tm, "wall_s": now - t_start}
                if st.T_cam_world is not None:
                    rvec, _ = cv2.Rodrigues(st.T_cam_world[:3, :3])
                    row.update(zip(("rvec_x", "rvec_y", "rvec_z"), rvec.ravel().tolist(),
                                   strict=True))
                    row.update(zip(("tvec_x_m", "tvec_y_m", "tvec_z_m"),
                                   st.T_cam_world[:3, 3].tolist(), strict=True))
                rows.append(row)
                if on_frame is not None:
                    on_frame(fr.index, len(frames))
            for s in pending:
                log.info("%s completes at t = %.2f s, after the last frame: not used", s.id,
                         s.complete_s)
        finally:
            cap.release()
            renderer.release()
        wall = time.perf_counter() - t_start if t_start is not None else 0.0
        shown = [r for r in rows if r["status"] != "decode_failed"]
        summary = {"frames": len(rows), "frames_written": len(shown), "wall_s": wall,
                   "fps": len(shown) / wall if wall > 0 else float("nan"),
                   "setup_s": self.setup_s, **counts,
                   "tracked": sum(r["status"] == "tracked" for r in rows),
                   "held": sum(r["status"] == "held" for r in rows),
                   "lost": sum(r["status"] == "lost" for r in rows),
                   "shadow": self.plane is not None}
        events = [{k: v for k, v in ev.items() if k != "available_wall"}
                  for ev in worker.events]
        return ReplayResult(rows, events, summary, kept)


def write_outputs(result, out_dir, title):
    """frames.csv and report.html of a replay into ``out_dir`` (the video is written live)."""
    from ar_relight.sinks import write_frames_csv, write_report

    out_dir = Path(out_dir)
    write_frames_csv(out_dir / "frames.csv", result.rows, STAGES)
    summary = [(k, f"{v:.4g}" if isinstance(v, float) else v)
               for k, v in result.summary.items()]
    for ev in result.lighting:
        label = f"lighting {ev['sequence']}"
        if ev.get("skipped"):
            summary.append((label, ev["skipped"]))
        elif ev.get("latency_ms") is not None:
            summary.append((label, f"v{ev['version']}: first shown at frame "
                                   f"{ev['first_frame']}, {ev['latency_ms']:.0f} ms after "
                                   f"the sequence was available"))
        else:
            summary.append((label, f"v{ev['version']}: never shown"))
    write_report(out_dir / "report.html", title, summary, result.rows, STAGES, result.lighting,
                 result.summary.get("pose_errors"))

"""The live demo: camera in, relit composite out to a browser, lighting rebuilt as it changes.

Threads, each with one job, none waiting on another's work:

- *camera* (:mod:`.sources`): takes frames and puts each in a one-frame mailbox; a frame not
  taken before the next one comes is dropped, so the video loop works on the newest.
- *probe* (:mod:`.sources`): hands the lighting worker each probe view as its exposures are in
  and each sequence when complete (or an environment map file, on start and on recapture); a
  probe camera (:mod:`.probe_device`) brackets, maps and hands over a map when its picture
  changes (and every refresh period).
- *lighting* (:class:`~ar_relight.pipeline.lighting.LightingWorker`): merges views ahead,
  rebuilds lighting when the light changed, publishes immutable versions, keeps the last good
  one when the probe fails.
- *video* (nice +5, as in replay): newest frame → track → render → composite → JPEG →
  the viewer; it never waits for lighting: it takes the newest published version.
- *web* (:class:`ar_relight.sinks.WebViewer`): serves the page, the MJPEG stream (latest
  frame only, per client) and the stats (:mod:`.live_stats`); the controls are this
  session's table (:mod:`.live_controls`), which the page builds its widgets from and which
  runs them.

The scene (cameras, probe, object) is set up by :class:`~ar_relight.pipeline.session.Session`,
as for a replay. The main thread only waits; Ctrl-C sets one stop event that every loop checks
at least every 50 ms, then everything is joined with short timeouts and a ``--record`` video
is finished (its file appears complete or not at all).
"""

import collections
import logging
import threading
import time
from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.core.board import BoardSpec
from ar_relight.core.errors import ParameterError
from ar_relight.core.validate import check_int
from ar_relight.pipeline.frame import FRAME_STAGES, pose_fields, scale_fields
from ar_relight.pipeline.live_controls import LiveControls, event
from ar_relight.pipeline.live_stats import LiveStats, recent
from ar_relight.pipeline.options import SceneOptions
from ar_relight.pipeline.session import CameraSource, ProbeSource, Session
from ar_relight.pipeline.sources import (
    CameraFrame,
    EnvProbe,
    LatestFrame,
    RecordingCamera,
    RecordingProbe,
    SessionClock,
    VideoCamera,
)
from ar_relight.pipeline.threads import VIDEO_NICE, lower_priority, one_blas_thread
from ar_relight.relight.methods import live_method
from ar_relight.render.radiometry import EXPOSURE_S
from ar_relight.sinks.web import JPEG_QUALITY

log = logging.getLogger(__name__)

# With no camera frame for this long, the last one is shown anew when the lighting changes.
STALE_S = 0.25
# Frame rows and sent records kept without keep_history (latencies over the recent past).
HISTORY = 3000
# "capture": from the frame's capture to the video loop taking it (decoding, the mailbox).
LIVE_STAGES = ("capture", *FRAME_STAGES, "jpeg")


@dataclass
class LiveOptions(SceneOptions):
    """Settings of a live session (see ``ar-relight live --help``)."""
    loop: bool = False
    jpeg_quality: int = JPEG_QUALITY.default
    transfer_coeffs: int | None = None  # the paper's budget to start with; None: all
    exposure_s: float = EXPOSURE_S.default  # for cameras without a manifest
    # Keep every frame's row and every sent record (for --record's frames.csv and the
    # benchmark); otherwise only the last HISTORY, so a session can run for days.
    keep_history: bool = False
    calibration: str | None = None  # for cameras without a manifest
    board: BoardSpec | None = None  # for cameras without a manifest; None: DEFAULT_BOARD
    probe_fallback: str | None = None
    device_probe: object = None  # DeviceProbeOptions of a probe camera; None: its defaults

    def __post_init__(self):
        super().__post_init__()
        self.jpeg_quality = JPEG_QUALITY.check(self.jpeg_quality)
        self.exposure_s = EXPOSURE_S.check(self.exposure_s)
        if self.board is not None and not isinstance(self.board, BoardSpec):
            raise ParameterError("board", f"expected a BoardSpec, got {self.board!r}")
        # At least 1 here, before any set-up; at most N² once the transfer is known
        # (GridRelighter.set_transfer_coeffs).
        self.transfer_coeffs = check_int(self.transfer_coeffs, "transfer_coeffs", 1,
                                         allow_none=True)
        b = live_method(self.method).budget
        if self.transfer_coeffs is not None and b.name != "transfer_coeffs":
            raise ParameterError("transfer_coeffs", f"is the paper's budget; method "
                                                    f"{self.method} starts from its {b.name} "
                                                    f"setting, got {self.transfer_coeffs!r}")


class Live:
    """A live session: sources, object, lighting worker, video loop and viewer.

    Parameters
    ----------
    camera : str, a camera index, a video file or a recording folder (see ``camera_kind``).
    probe : str, a recording folder, an environment map (.exr/.hdr) or ``camera:N``.
    mesh : str, a bundled object or a mesh file in metres.
    viewer : an unstarted :class:`ar_relight.sinks.WebViewer`, or None (no browser).
    options : LiveOptions.
    open_device : callable(index) -> capture for probe camera N, or None (OpenCV's).
    """

    on_started = None  # called once the viewer listens, before the first frame

    def __init__(self, camera, probe, mesh, viewer=None, options=None, open_device=None):
        self.options = o = options or LiveOptions()
        self.open_device = open_device
        t0 = time.perf_counter()
        self.clock = SessionClock()
        self.slot = LatestFrame()
        self.stop_event = threading.Event()
        self.viewer = viewer
        self._events = collections.deque(maxlen=20)  # the page's event lines, set-up's too
        self.session = s = Session(
            o, CameraSource(camera, o.calibration, o.board),
            ProbeSource(probe, o.probe_fallback, o.device_probe, open_device,
                        viewer.publish_probe_image if viewer else None), mesh,
            note=lambda level, text: self._events.append(event(level, text)))
        self.rec, self.board, self.calibration = s.rec, s.board, s.calibration
        self.size, self.fps, self.compositor = s.size, s.fps, s.compositor
        self.camera_kind, self.object, self.method = s.camera_kind, s.object, s.method
        self.camera = RecordingCamera(s.rec, self.slot, self.clock, o.loop) \
            if s.camera_kind == "recording" else \
            VideoCamera(s.camera_spec, self.slot, self.clock, o.exposure_s, o.loop)
        self._envmap_of = None  # the map last sent to the viewer
        self.worker = s.lighting_worker(keep_going=True,
                                        on_publish=self._publish_envmap if viewer else None)
        if o.transfer_coeffs is not None:
            self.object.relighter.set_budget(
                self.method.check_budget(self.object.relighter, o.transfer_coeffs))
        self.probe = self._make_probe()
        keep = None if o.keep_history else HISTORY
        self.frame_rows = collections.deque(maxlen=keep)
        self.frames_done = 0
        self.panel = LiveControls(self.object, self.worker, self.probe, self._events)
        self.controls = self.panel.table
        self.stats = LiveStats(self, LIVE_STAGES, keep)
        if viewer is not None:
            viewer.set_controls(self.controls)
        self._out_lock, self._closed = threading.Lock(), False
        self.setup_s = time.perf_counter() - t0

    @property
    def sent_records(self):
        """The viewer's records of the frames it sent (``WebViewer.sent``), oldest first."""
        return self.stats.sent_records

    @property
    def lighting_latency(self):
        """Lighting version -> ms from its input's availability to its first sent frame."""
        return self.stats.lighting_latency

    def _make_probe(self):
        """The probe's thread, made once: the map read at set-up lives on in the probe
        alone."""
        s = self.session
        kind, what = s.probe_kind, s.probe_source
        if kind == "device":
            what.worker = self.worker
            return what
        if kind == "recording":
            period = self.camera.period if what is s.rec and self.options.loop else None
            return RecordingProbe(what, self.worker, self.clock, period)
        first, s.probe_map = s.probe_map, None
        return EnvProbe(what, self.worker, self.options.env_height, first=first,
                        repair=self.options.repair_maps)

    def control(self, name, value):
        """Run one of the viewer's controls (:class:`~.live_controls.LiveControls`); returns
        a dict for the page, raises a ParameterError for an unknown name or a bad value."""
        return self.panel.run(name, value)

    # -- running ----------------------------------------------------------------------------

    def run(self, record=None, duration_s=None):
        """Run until Ctrl-C (or ``duration_s``); ``record``: an entered VideoSink or None.
        Returns a summary dict."""
        with one_blas_thread():
            return self._run(record, duration_s)

    def _run(self, record, duration_s):
        self.probe.initial()
        self.worker.drain()  # the first lighting before the first frame
        if self.viewer is not None:
            self.viewer.start()
        if self.on_started is not None:
            self.on_started()
        box, ready = {}, threading.Event()
        video = threading.Thread(target=self._video, args=(record, box, ready), name="video")
        try:
            video.start()
            while not ready.wait(0.05) and video.is_alive():
                pass
            self.clock.t0 = time.perf_counter()
            if "error" not in box:
                self.camera.start()
                self.probe.start()
            end = None if duration_s is None else self.clock.now() + duration_s
            while video.is_alive() and (end is None or self.clock.now() < end):
                video.join(0.05)
        except KeyboardInterrupt:
            log.info("stopping")
        finally:
            t_stop = time.perf_counter()
            self.stop_event.set()
            with self._out_lock:
                self._closed = True
            self.camera.stop(0.3)
            self.probe.stop(0.3)
            video.join(0.5)
            self.worker.close(0.3)
            if self.viewer is not None:
                self.viewer.stop(0.3)
            self.stop_s = time.perf_counter() - t_stop
        if "error" in box:
            raise box["error"]
        return self.summary()

    def _video(self, record, box, ready):
        try:
            lower_priority(VIDEO_NICE)
            self._video_loop(record, ready)
        except BaseException as e:
            box["error"] = e
        finally:
            ready.set()

    def _warm_up(self, fc):
        """Draw, composite and encode once from above the board before the clock starts, so
        the first real frame does not pay for shader compilation and kernel loading."""
        c = self.object.vertices.mean(axis=0)
        T = np.eye(4)
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down at the table, image x = +X
        T[:3, 3] = -T[:3, :3] @ (c + np.array([0.0, 0.0, 0.5]))
        rgb = np.zeros((self.size[1], self.size[0], 3), np.uint8)
        fc.renderer.set_radiance(np.zeros((self.object.render_vertices, 3), np.float32))
        r = fc.renderer.render(T)
        if r.bbox is not None:
            self.compositor.composite(rgb, 1 / 30, r.radiance, r.alpha, r.shadow, r.bbox)
        self.session.tracker().update(rgb, 0.0)  # a throwaway tracker
        cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality])

    def _video_loop(self, record, ready):
        o = self.options
        fc = self.session.frame_compositor()
        probe_fields = self.session.probe_fields()  # the same on every row
        self._warm_up(fc)
        ready.set()
        last = {"res": None}
        try:
            while not self.stop_event.is_set():
                f, track = self.slot.take(0.05), None
                if f is None:
                    f, track = self._stale_frame(last, fc)
                if f is None:
                    self.stats.publish(last["res"])
                    continue
                if f.rgb.shape[1::-1] != self.size:
                    raise ParameterError("camera", f"frame {f.index} is {f.rgb.shape[1]}x"
                                                   f"{f.rgb.shape[0]}, not the calibrated "
                                                   f"{self.size[0]}x{self.size[1]}")
                capture_ms = (time.perf_counter() - f.t_capture) * 1e3
                if fc.shadows != self.panel.shadows:
                    fc.set_shadows(self.panel.shadows)
                light = self.worker.latest()
                res = fc.process(f.rgb, f.exposure_s, f.timestamp_s, light, track)
                a = time.perf_counter()
                _, jpg = cv2.imencode(".jpg", cv2.cvtColor(res.out, cv2.COLOR_RGB2BGR),
                                       [cv2.IMWRITE_JPEG_QUALITY, o.jpeg_quality])
                t_done = time.perf_counter()
                tm = {"capture": capture_ms, **res.timings_ms, "jpeg": (t_done - a) * 1e3}
                if self.viewer is not None:
                    self.viewer.publish_frame(jpg.tobytes(), {
                        "index": f.index, "t_capture": f.t_capture,
                        "lighting_version": res.version})
                self.stats.frame(tm, f.t_capture, t_done)
                row = {"frame": f.index, "timestamp_s": f.timestamp_s, "status": res.status,
                       "lighting_version": res.version, "lighting_fidelity": res.fidelity,
                       "lighting_method": self.method.name, "n_points": res.track.n_points,
                       "reprojection_px": res.track.reprojection_rms_px,
                       "latency_ms": (t_done - f.t_capture) * 1e3, "timings_ms": tm}
                if res.track.T_cam_world is not None:
                    row.update(pose_fields(res.track.T_cam_world))
                row.update(scale_fields(res.scale))
                row.update(probe_fields)
                with self._out_lock:  # the record and its rows end together, at stop
                    if self._closed:
                        break
                    if record is not None:
                        record.write(res.out)
                    self.frame_rows.append(row)
                    self.frames_done += 1
                last["res"], last["frame"] = res, f
                last["shown"] = (light.version if light is not None else 0, fc.shadows)
                self.stats.publish(res)
        finally:
            fc.renderer.release()

    def _stale_frame(self, last, fc):
        """With no new frame (the camera ended or is reconnecting), the last one again when
        what it would show changed (a new lighting, shadows toggled), so the controls still
        act on the picture; as a frame captured now, tracked as it was."""
        res, f = last["res"], last.get("frame")
        if res is None or self.clock.now() - f.timestamp_s < STALE_S:
            return None, None
        light = self.worker.latest()
        key = (light.version if light is not None else 0, self.panel.shadows)
        if key == last.get("shown"):
            return None, None
        now = time.perf_counter()
        return (CameraFrame(f.index, f.rgb, now, f.timestamp_s, f.exposure_s),
                res.track)

    def _publish_envmap(self, light):
        """The map a lighting was built from, tone-mapped, to the viewer (worker thread)."""
        from ar_relight.envmap import tonemap

        if light.env is None or light.env is self._envmap_of:
            return  # a map's versions (coarse, full, another budget) share its picture
        self._envmap_of = light.env
        img = tonemap(light.env)
        ok, png = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if ok:
            self.viewer.publish_envmap(png.tobytes(), light.version)

    def summary(self):
        lat = [r["latency_ms"] for r in self.frame_rows]
        sent = [(s["t_sent"] - s["t_capture"]) * 1e3 for s in self.sent_records]
        return {
            "frames": self.frames_done, "dropped": self.slot.dropped,
            "frame_latency_ms": recent(lat), "glass_to_glass_ms": recent(sent),
            "sent": self.stats.frames_sent, "lighting_latency_ms": dict(self.lighting_latency),
            # Per change of light: to the first frame sent with any of its versions, and
            # to the first with its full one.
            "lighting_changes": [{k: e.get(k) for k in ("sequence", "version", "full_version",
                                                        "latency_ms", "full_latency_ms")}
                                 for e in self.worker.events if e.get("version")],
            "lighting": [{k: v for k, v in e.items() if k != "available_wall"}
                         for e in self.worker.events],
            "setup_s": self.setup_s, "stop_s": getattr(self, "stop_s", None),
        }

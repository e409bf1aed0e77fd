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
  frame only, per client) and the stats; the controls are this session's table
  (:meth:`Live._control_table`), which the page builds its widgets from and which runs them.

The main thread only waits; Ctrl-C sets one stop event that every loop checks at least every
50 ms, then everything is joined with short timeouts and a ``--record`` video is finished (its
file appears complete or not at all).
"""

import collections
import functools
import logging
import statistics
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ar_relight.capture import ProbeCapture
from ar_relight.capture.device import DeviceError
from ar_relight.capture.response import calibrated_response, probe_camera_response
from ar_relight.core.board import DEFAULT_BOARD, BoardSpec
from ar_relight.core.calibration import read_calibration
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.validate import check_int
from ar_relight.pipeline.common import (
    VIDEO_NICE,
    FrameCompositor,
    SceneOptions,
    VirtualObject,
    check_placement,
    check_video_size,
    lower_priority,
    one_blas_thread,
    pose_fields,
    video_size,
)
from ar_relight.pipeline.lighting import LightingWorker, budget_text
from ar_relight.pipeline.probe_device import DeviceProbe, DeviceProbeOptions, open_probe_device
from ar_relight.pipeline.rig import ManualRig
from ar_relight.pipeline.sources import (
    CameraFrame,
    EnvProbe,
    LatestFrame,
    RecordingCamera,
    RecordingProbe,
    SessionClock,
    VideoCamera,
    camera_kind,
    open_recording,
    probe_kind,
    read_env_probe,
)
from ar_relight.relight.methods import live_method
from ar_relight.render.composite import Compositor
from ar_relight.render.radiometry import EXPOSURE_S, CameraRadiometry
from ar_relight.sinks.controls import Control, check_bool, control_values, run_control
from ar_relight.sinks.web import JPEG_QUALITY
from ar_relight.tracking.tracker import Tracker

log = logging.getLogger(__name__)

# Per-stage times and latencies are medians over this many recent frames.
WINDOW = 60
# With no camera frame for this long, the last one is shown anew when the lighting changes.
STALE_S = 0.25
# Frame rows and sent records kept without keep_history (latencies over the recent past).
HISTORY = 3000
# The viewer's stats are refreshed this often.
STATS_S = 0.1
# "capture": from the frame's capture to the video loop taking it (decoding, the mailbox).
LIVE_STAGES = ("capture", "detect", "pose", "upload", "render", "read", "distort", "composite",
               "jpeg")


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


def _recent(values):
    v = list(values)
    if not v:
        return {"median": None, "p95": None}
    return {"median": statistics.median(v), "p95": float(np.percentile(v, 95))}


class Live:
    """A live session: sources, object, lighting worker, video loop and viewer.

    Parameters
    ----------
    camera : str, a camera index, a video file or a recording folder (see ``camera_kind``).
    probe : str, a recording folder, an environment map (.exr/.hdr) or ``camera:N``.
    mesh : str, a bundled object or a mesh file in metres.
    viewer : an unstarted :class:`ar_relight.sinks.WebViewer`, or None (no browser).
    options : LiveOptions.
    """

    on_started = None  # called once the viewer listens, before the first frame

    def __init__(self, camera, probe, mesh, viewer=None, options=None, open_device=None):
        self.options = o = options or LiveOptions()
        self.open_device = open_device  # probe camera N -> a capture (None: OpenCV's)
        t0 = time.perf_counter()
        self.clock = SessionClock()
        self.slot = LatestFrame()
        self.stop_event = threading.Event()
        self.viewer = viewer
        self._events = collections.deque(maxlen=20)  # before set-up: it may note a fallback
        self._setup_camera(camera, o)
        check_placement(o.placement, self.board)  # the board is known: before the probe
        self._setup_probe(probe, o)  # before the object: bad input is said in a moment
        self.object = VirtualObject(
            mesh, self.board, o.method, o.method_settings, o.shadow, o.placement,
            bounces=o.bounces, table_albedo=o.table_albedo,
            probe_at=o.probe_at if o.probe_at is not None else self._probe_position,
            room_radius=o.room_radius)
        self.method = self.object.method
        self._envmap_of = None  # the map last sent to the viewer
        self.worker = LightingWorker(self.probe_capture, self.object.relighter,
                                     self.object.shadow, keep_going=True,
                                     on_publish=self._publish_envmap if viewer else None,
                                     interreflection=self.object.interreflection,
                                     parallax=self.object.parallax)
        if o.transfer_coeffs is not None:
            self.object.relighter.set_budget(
                self.method.check_budget(self.object.relighter, o.transfer_coeffs))
        self.probe = self._make_probe()
        keep = None if o.keep_history else HISTORY
        self.frame_rows = collections.deque(maxlen=keep)
        self.sent_records = collections.deque(maxlen=keep)
        self.frames_done = self.frames_sent = 0
        # version -> ms from its input's availability to its first sent frame (each version:
        # a change of light's coarse and full ones apart; per change: summary()'s)
        self.lighting_latency = {}
        self._shadows = self.object.plane is not None
        self.controls = self._control_table()
        if viewer is not None:
            viewer.set_controls(self.controls)
        self._out_lock, self._closed = threading.Lock(), False
        self.setup_s = time.perf_counter() - t0

    # -- setup ------------------------------------------------------------------------------

    def _setup_camera(self, camera, o):
        kind = camera_kind(camera)
        self.camera_kind = kind
        if kind == "recording":
            self.rec = open_recording(camera, "camera")
            self.board = self.rec.board
            if o.board is not None and o.board != self.board:
                raise ParameterError("board", f"recording {camera} names its own board "
                                              f"({self.board.spec}); a board is given only for "
                                              f"a device or a video file, got {o.board.spec}")
            self.calibration = read_calibration(o.calibration or self.rec.ar_calibration)
            self.size, self.fps = video_size(self.rec.ar_video)
            check_video_size(self.calibration, *self.size, self.rec.ar_calibration)
            from ar_relight.capture.response import ar_camera_response

            response, where = ar_camera_response(self.rec)
            self.camera = RecordingCamera(self.rec, self.slot, self.clock, o.loop)
        else:
            self.rec = None
            if o.calibration is None:
                raise ParameterError("calibration", f"camera {camera!r} has no manifest: give "
                                                    f"its calibration (ar-relight calibrate)")
            self.board = DEFAULT_BOARD if o.board is None else o.board
            self.calibration = read_calibration(o.calibration)
            spec = int(camera) if kind == "device" else Path(camera)
            if kind == "video":
                self.size, self.fps = video_size(spec)
                check_video_size(self.calibration, *self.size, o.calibration)
            else:
                if self.calibration.width is None:
                    raise InputError(o.calibration, "has no image size; a camera device "
                                                    "needs it to know its frame size")
                self.size, self.fps = (self.calibration.width, self.calibration.height), 30.0
            response, where = calibrated_response(o.calibration, "AR camera",
                                                  "the object's brightness is approximate")
            self.camera = VideoCamera(spec, self.slot, self.clock, o.exposure_s, o.loop)
        log.info("AR camera response: %s", where)
        self.compositor = Compositor(CameraRadiometry(response.table))

    def _setup_probe(self, probe, o):
        self._probe_position = None  # a probe recording's own probe position, if it says
        kind = probe_kind(probe)
        if kind == "device":
            index = int(str(probe)[7:])
            made, why = self._device_probe(index, o)
            if made is not None:
                self._probe_args, self.probe_capture = ("device", made, None), None
                return
            if o.probe_fallback is None:
                raise ParameterError("probe_fallback", f"needed: {why}; give a recording or "
                                                       f"an environment map to use instead")
            log.warning("%s: using %s instead", why, o.probe_fallback)
            self._note("warning", f"{why}; using {o.probe_fallback}")
            probe, kind = o.probe_fallback, probe_kind(o.probe_fallback)
        self.probe_capture = None
        if kind == "recording":
            prec = self.rec if self.rec is not None and Path(probe).resolve() == \
                self.rec.root.resolve() else open_recording(probe, "probe")
            if not prec.probe_sequences:
                raise ParameterError("probe", f"{prec.root} has no probe sequences")
            self._probe_position = prec.probe_position_m
            cal = read_calibration(prec.probe_calibration)
            self.probe_capture = ProbeCapture(cal, probe_camera_response(prec)[0],
                                              o.env_height)
            period = self.camera.period if prec is self.rec and o.loop else None
            self._probe_args = ("recording", prec, period)
        else:
            # Read (and so checked) now, before the object's set-up: a map that cannot be
            # read is refused in a moment, not after the transfer; kept for the first lighting.
            self._probe_args = ("env", Path(probe), read_env_probe(probe, o.env_height))

    def _device_probe(self, index, o):
        """Probe camera ``index`` opened and its bracketing set up (its files read now: bad
        ones are said before the object's set-up): (DeviceProbe, None), or (None, why it
        cannot bracket)."""
        cap, why = open_probe_device(index, self.open_device)
        if cap is None:
            return None, why
        viewer = self.viewer
        try:
            return DeviceProbe(cap, index, None, o.device_probe or DeviceProbeOptions(),
                               o.env_height, self.open_device,
                               on_image=viewer.publish_probe_image if viewer else None), None
        except DeviceError as e:
            cap.release()
            return None, str(e)
        except BaseException:
            cap.release()
            raise

    def _make_probe(self):
        # Made once: the map read at set-up lives on in the probe alone.
        (kind, what, extra), self._probe_args = self._probe_args, None
        if kind == "device":
            what.worker = self.worker
            return what
        if kind == "recording":
            return RecordingProbe(what, self.worker, self.clock, extra)
        return EnvProbe(what, self.worker, self.options.env_height, first=extra)

    # -- controls (run on the web server's executor threads) -------------------------------

    def _control_table(self):
        """The viewer's controls, in the page's order: the only place they are listed. The
        budget control is the method's budget (its declared ``Param``: name, label, check;
        the choices its relighter can take)."""
        m, r = self.method, self.object.relighter
        b = m.budget
        return (
            Control("recapture", "button", "Recapture lighting now", apply=self._recapture),
            Control("shadows", "switch", "Shadows", apply=self._set_shadows,
                    check=functools.partial(check_bool, what="shadows"),
                    current=lambda: self._shadows, enabled=self.object.plane is not None,
                    note="this object has no support plane: no shadow"),
            Control(b.name, "select", b.help[:1].upper() + b.help[1:],
                    apply=self._set_budget, choices=m.budget_choices(r),
                    check=functools.partial(m.check_budget, r), current=lambda: r.budget),
            Control("show_envmap", "page", "Show environment map"),
        ) + ((Control("confirm_view", "button", "Probe turned: take this view",
                      apply=self.probe.confirm_view),)
             if isinstance(getattr(self.probe, "rig", None), ManualRig) else ())

    def control(self, name, value):
        """Run one of the viewer's controls; returns a dict for the page, raises a
        ParameterError for an unknown name or a bad value."""
        return run_control(self.controls, name, value)

    def _recapture(self, _value):
        out = self.probe.recapture()
        self._note("info", out["message"])
        return out

    def _set_shadows(self, on):
        self._shadows = on
        self._note("info", f"shadows {'on' if on else 'off'}")
        return {"shadows": on}

    def _set_budget(self, value):
        self.worker.set_budget(value)
        text = budget_text(self.object.relighter, value)
        self._note("info", text)
        return {self.method.budget.name: value, "message": text}

    def _note(self, level, text):
        self._events.append({"time": time.strftime("%H:%M:%S"), "level": level, "text": text})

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
        fc.renderer.set_radiance(np.zeros((len(self.object.vertices), 3), np.float32))
        r = fc.renderer.render(T)
        if r.bbox is not None:
            self.compositor.composite(rgb, 1 / 30, r.radiance, r.alpha, r.shadow, r.bbox)
        Tracker(self.board, self.calibration).update(rgb, 0.0)  # a throwaway tracker
        cv2.imencode(".jpg", rgb, [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality])

    def _video_loop(self, record, ready):
        o = self.options
        fc = FrameCompositor(self.object,
                             self.object.renderer(self.size, self.calibration, o.samples),
                             Tracker(self.board, self.calibration, hold_s=o.hold_s,
                                     filter=o.filter),
                             self.compositor)
        self._warm_up(fc)
        ready.set()
        stages = {k: collections.deque(maxlen=WINDOW) for k in LIVE_STAGES}
        frame_ms = collections.deque(maxlen=WINDOW)
        shown_at = collections.deque(maxlen=WINDOW)
        last = {"stats": 0.0, "res": None}
        try:
            while not self.stop_event.is_set():
                f, track = self.slot.take(0.05), None
                if f is None:
                    f, track = self._stale_frame(last, fc)
                if f is None:
                    self._publish_stats(last, stages, frame_ms, shown_at, force=False)
                    continue
                if f.rgb.shape[1::-1] != self.size:
                    raise ParameterError("camera", f"frame {f.index} is {f.rgb.shape[1]}x"
                                                   f"{f.rgb.shape[0]}, not the calibrated "
                                                   f"{self.size[0]}x{self.size[1]}")
                capture_ms = (time.perf_counter() - f.t_capture) * 1e3
                if fc.shadows != self._shadows:
                    fc.set_shadows(self._shadows)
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
                for k in LIVE_STAGES:
                    if k in tm:
                        stages[k].append(tm[k])
                frame_ms.append((t_done - f.t_capture) * 1e3)
                shown_at.append(t_done)
                row = {"frame": f.index, "timestamp_s": f.timestamp_s, "status": res.status,
                       "lighting_version": res.version, "lighting_fidelity": res.fidelity,
                       "lighting_method": self.method.name, "n_points": res.track.n_points,
                       "reprojection_px": res.track.reprojection_rms_px,
                       "latency_ms": (t_done - f.t_capture) * 1e3, "timings_ms": tm}
                if res.track.T_cam_world is not None:
                    row.update(pose_fields(res.track.T_cam_world))
                with self._out_lock:  # the record and its rows end together, at stop
                    if self._closed:
                        break
                    if record is not None:
                        record.write(res.out)
                    self.frame_rows.append(row)
                    self.frames_done += 1
                last["res"], last["frame"] = res, f
                last["shown"] = (light.version if light is not None else 0, fc.shadows)
                self._publish_stats(last, stages, frame_ms, shown_at, force=False)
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
        key = (light.version if light is not None else 0, self._shadows)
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

    def _account_sent(self):
        if self.viewer is None:
            return
        sent = self.viewer.sent()
        self.sent_records.extend(sent)
        self.frames_sent += len(sent)
        for s in sent:  # in the order sent: the first of each version is its first shown
            v = s["lighting_version"]
            if v and v not in self.lighting_latency:
                ms = self.worker.shown(v, s["index"], s["t_sent"])
                if ms is not None:
                    self.lighting_latency[v] = ms

    def _publish_stats(self, last, stages, frame_ms, shown_at, force):
        now = time.perf_counter()
        if now - last["stats"] < STATS_S and not force:
            return
        last["stats"] = now
        self._account_sent()
        if self.viewer is None:
            return
        res, light = last["res"], self.worker.latest()
        fps = None
        if len(shown_at) >= 2 and shown_at[-1] > shown_at[0]:
            fps = (len(shown_at) - 1) / (shown_at[-1] - shown_at[0])
            if now - shown_at[-1] > 1.0:
                fps = 0.0
        lat = self.lighting_latency.get(light.version) if light is not None else None
        stats = {
            "fps": fps, "frame": self.frames_done, "dropped": self.slot.dropped,
            "timestamp_s": self.frame_rows[-1]["timestamp_s"] if self.frame_rows else None,
            "shown_version": res.version if res is not None else None,
            "stages_ms": {k: statistics.median(v) for k, v in stages.items() if v},
            "frame_latency_ms": _recent(frame_ms),
            "tracking": None if res is None else {
                "status": res.track.status, "points": res.track.n_points,
                "reprojection_px": res.track.reprojection_rms_px},
            "lighting": None if light is None else {
                "version": light.version, "age_s": now - light.available_wall,
                "sequence": light.sequence, "reason": light.reason,
                "rebuild_ms": light.timings_ms.get("total_ms"),
                "building": self.worker.building, "latency_ms": lat,
                "method": light.method, "fidelity": light.fidelity, "budget": light.budget,
                "budget_name": self.method.budget.name,
                "budget_label": self.method.budget.help},
            "probe": {**self.worker.status, "source": self.probe.describe()},
            "probe_device": self.probe.device_state() if isinstance(self.probe, DeviceProbe)
            else None,
            "camera": dict(self.camera.status),
            "controls": control_values(self.controls),
            "object_bbox": list(res.object_bbox) if res is not None and res.object_bbox
            else None,
            "frame_size": list(self.size),
            "events": list(self._events),
        }
        self.viewer.publish_stats(stats)
        cam = self.camera.status
        self.viewer.set_status("camera", cam["message"] if cam["status"] in
                               ("ended", "reconnecting", "error") else None)
        pr = self.worker.status
        self.viewer.set_status("probe", pr["message"] if pr["status"] == "failing" else None)

    def summary(self):
        lat = [r["latency_ms"] for r in self.frame_rows]
        sent = [(s["t_sent"] - s["t_capture"]) * 1e3 for s in self.sent_records]
        return {
            "frames": self.frames_done, "dropped": self.slot.dropped,
            "frame_latency_ms": _recent(lat), "glass_to_glass_ms": _recent(sent),
            "sent": self.frames_sent, "lighting_latency_ms": dict(self.lighting_latency),
            # Per change of light: to the first frame sent with any of its versions, and
            # to the first with its full one.
            "lighting_changes": [{k: e.get(k) for k in ("sequence", "version", "full_version",
                                                        "latency_ms", "full_latency_ms")}
                                 for e in self.worker.events if e.get("version")],
            "lighting": [{k: v for k, v in e.items() if k != "available_wall"}
                         for e in self.worker.events],
            "setup_s": self.setup_s, "stop_s": getattr(self, "stop_s", None),
        }

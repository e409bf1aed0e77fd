"""The whole pipeline on a recorded session: track, relight, render, composite, in time order.

Two threads. The *video loop* (the caller's thread) decodes each AR frame, tracks the board,
renders the relit object and its shadow at the pose and composites them over the frame. The
*lighting worker* takes each probe sequence once the replay clock reaches the time its last
frame was taken: capture → light monitor → lighting grid → per-vertex radiance and shadow
ratios, published as one immutable :class:`LightingState`. The video loop picks up the newest
state between frames, so frames keep coming while lighting is rebuilt and no frame ever mixes
two lightings. Sequences already complete when the session starts are captured before its
first frame (there is no light to show the object in before them).

The scene (cameras, object, probe capture) is set up by
:class:`~ar_relight.pipeline.session.Session`; the object is placed as
:mod:`ar_relight.pipeline.virtual_object` says.
"""

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.core.recording import Recording, load_recording
from ar_relight.core.validate import check_int
from ar_relight.pipeline.frame import FRAME_STAGES, pose_fields, scale_fields
from ar_relight.pipeline.options import SceneOptions
from ar_relight.pipeline.session import CameraSource, ProbeSource, Session
from ar_relight.pipeline.threads import VIDEO_NICE, lower_priority, one_blas_thread

log = logging.getLogger(__name__)

# The per-frame stages timed in frames.csv, in loop order.
STAGES = ("decode", *FRAME_STAGES, "encode")


@dataclass
class ReplayOptions(SceneOptions):
    """Settings of a replay (see ``ar-relight replay --help``). ``max_frames``: the first N
    frames only (None, or more than the recording has: all of them)."""
    max_frames: int | None = None
    keep_frames: tuple = ()  # frame indices whose composites are returned (for evaluation)

    def __post_init__(self):
        super().__post_init__()
        self.max_frames = check_int(self.max_frames, "max_frames", 1, allow_none=True)


@dataclass
class ReplayResult:
    rows: list
    # The lighting worker's events (pipeline.lighting): per change of light its versions,
    # latency_ms (to the first frame showing one) and full_latency_ms (its full one)
    lighting: list
    summary: dict
    kept: dict = field(default_factory=dict)  # frame index -> composited (H, W, 3) uint8
    truth_report: dict | None = None  # the report's truth sections (bench.replay.evaluate)


class Replay:
    """A recording's session set up once (:class:`~ar_relight.pipeline.session.Session`: the
    cameras, the object and its transfer, the probe capture) and played by :meth:`run`."""

    def __init__(self, recording, mesh, options=None):
        self.options = o = options or ReplayOptions()
        # A path (str or Path; a Path has a .root too) or a loaded Recording.
        self.rec = rec = recording if isinstance(recording, Recording) else \
            load_recording(recording)
        if o.max_frames is not None and o.max_frames > len(rec.ar_frames):
            log.info("max_frames %d: the recording has %d frames, all played", o.max_frames,
                     len(rec.ar_frames))
        t0 = time.perf_counter()
        self.session = s = Session(o, CameraSource(rec), ProbeSource(rec), mesh)
        self.calibration, self.size, self.fps = s.calibration, s.size, s.fps
        self.compositor, self.object, self.probe = s.compositor, s.object, s.probe_capture
        self.mesh, self.vertices = self.object.mesh, self.object.vertices
        self.relighter, self.plane = self.object.relighter, self.object.plane
        self.shadow = self.object.shadow
        self.setup_s = time.perf_counter() - t0

    def run(self, video_sink=None, on_frame=None):
        """Replay the session; ``video_sink`` (a :class:`ar_relight.sinks.VideoSink`, entered)
        gets every composited frame. Returns a :class:`ReplayResult`.

        The video loop runs on a thread of its own at a lower scheduling priority (nice +5;
        the GL rasteriser's and the encoder's threads, started from it, inherit it), so that
        on a machine with few cores a lighting rebuild is not starved by frames: the video
        only has to keep up, the lighting has to be fast. Ctrl-C stops it at the next frame.
        """
        worker = self.session.lighting_worker()
        stop, box = threading.Event(), {}

        def loop():
            try:
                lower_priority(VIDEO_NICE)
                box["result"] = self._run_loop(worker, video_sink, on_frame, stop)
            except BaseException as e:
                box["error"] = e

        thread = threading.Thread(target=loop, name="video")
        blas = one_blas_thread()  # before the try: its finally restores it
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
            blas.restore_original_limits()
        if "error" in box:
            raise box["error"]
        return box["result"]

    def _run_loop(self, worker, video_sink, on_frame, stop):
        o, rec = self.options, self.rec
        frames = rec.ar_frames[: o.max_frames] if o.max_frames else rec.ar_frames
        pending = sorted(rec.probe_sequences, key=lambda s: s.complete_s)
        # Views of later sequences are merged as soon as their exposures are in (as live).
        views = sorted(((max(f.timestamp_s for f in v.frames), i, s)
                        for s in pending for i, v in enumerate(s.views)),
                       key=lambda e: (e[0], e[1]))
        fc = self.session.frame_compositor()
        probe_fields = self.session.probe_fields()  # the same on every row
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
                decode_ms = (time.perf_counter() - a) * 1e3
                while views and views[0][0] <= fr.timestamp_s:
                    _, i, seq = views.pop(0)
                    if seq.complete_s > t0:  # not one captured before the first frame
                        worker.submit_view(seq, i)
                while pending and pending[0].complete_s <= fr.timestamp_s:
                    worker.submit(pending.pop(0))
                found = fc.table_estimates
                res = fc.process(rgb, fr.exposure_s, fr.timestamp_s, worker.latest())
                if found == 0 and fc.table_estimates:
                    # The table's albedo was first found in this frame: the bounce is applied
                    # again with it (a few ms) and the frame shown under that, so the replay's
                    # first composites have the table's light too.
                    worker.drain()
                    res = fc.process(rgb, fr.exposure_s, fr.timestamp_s, worker.latest(),
                                     track=res.track)
                tm = {"decode": decode_ms, **res.timings_ms}
                if res.status in counts:
                    counts[res.status] += 1
                a = time.perf_counter()
                if video_sink is not None:
                    video_sink.write(res.out)
                tm["encode"] = (time.perf_counter() - a) * 1e3
                now = time.perf_counter()
                if res.version and res.version != shown_version:
                    shown_version = res.version
                    worker.shown(res.version, fr.index, now)
                if fr.index in o.keep_frames:
                    kept[fr.index] = res.out.copy() if res.out is rgb else res.out
                st = res.track
                row = {"frame": fr.index, "timestamp_s": fr.timestamp_s, "status": res.status,
                       "lighting_version": res.version, "lighting_fidelity": res.fidelity,
                       "lighting_method": self.relighter.name, "n_points": st.n_points,
                       "reprojection_px": st.reprojection_rms_px,
                       "composited_px": res.composited_px, "timings_ms": tm,
                       "wall_s": now - t_start}
                if st.T_cam_world is not None:
                    row.update(pose_fields(st.T_cam_world))
                row.update(scale_fields(res.scale))
                row.update(probe_fields)
                rows.append(row)
                if on_frame is not None:
                    on_frame(fr.index, len(frames))
            for s in pending:
                log.info("%s completes at t = %.2f s, after the last frame: not used", s.id,
                         s.complete_s)
        finally:
            cap.release()
            fc.renderer.release()
        wall = time.perf_counter() - t_start if t_start is not None else 0.0
        shown = [r for r in rows if r["status"] != "decode_failed"]
        summary = {"frames": len(rows), "frames_written": len(shown), "wall_s": wall,
                   "fps": len(shown) / wall if wall > 0 else float("nan"),
                   "setup_s": self.setup_s, "method": self.relighter.name, **counts,
                   "tracked": sum(r["status"] == "tracked" for r in rows),
                   "held": sum(r["status"] == "held" for r in rows),
                   "lost": sum(r["status"] == "lost" for r in rows),
                   "shadow": self.plane is not None, **_probe_summary(self.session),
                   **_scale_summary(fc, rows)}
        events = [{k: v for k, v in ev.items() if k != "available_wall"}
                  for ev in worker.events]
        return ReplayResult(rows, events, summary, kept)


def _probe_summary(session):
    """Where the probe stood, in a replay's summary: the position used for the parallax, what
    said so, and a located position's uncertainty and views."""
    loc, p = session.probe_location, session.probe_position
    return {"probe_position_m": None if p is None else ", ".join(f"{v:.4f}" for v in p),
            "probe_position_from": session.probe_position_from or "none (maps used as seen)",
            "probe_position_sigma_mm": None if loc is None else
            ", ".join(f"{v:.2f}" for v in loc.sigma_m * 1e3),
            "probe_views_located": None if loc is None else
            f"{len(loc.views)} of {loc.n_views}",
            "probe_rig_turned_deg": None if loc is None else loc.rotation_offset_deg}


def _scale_summary(fc, rows):
    """The camera scale's entries of a replay's summary: its mode and source, the frames
    that estimated it and the scale (and uncertainty) on the last frame."""
    cs = fc.camera_scale
    if cs is None:
        return {}
    last = next((r for r in reversed(rows) if r.get("camera_scale_r") is not None), {})
    return {"camera_scale": str(cs.mode), "camera_scale_source": cs.source,
            "camera_scale_frames": sum(r.get("camera_scale_status") == "estimated"
                                       for r in rows),
            "camera_scale_last": [last.get(f"camera_scale_{c}") for c in "rgb"] if last
            else None,
            "camera_scale_sigma_last": [last.get(f"camera_scale_sigma_{c}") for c in "rgb"]
            if last else None,
            "camera_scale_map_ms": float(np.median(cs.map_ms)) if cs.map_ms else None}


def _shown(value):
    """A summary value as one cell of the report, or None when it is not one value (a long
    list, a dict: left out). Numbers and text as they are (the report formats them and shows
    NaN as a dash), a short vector of numbers (an RGB albedo) as "0.41, 0.38, 0.35"."""
    import numbers

    if getattr(value, "ndim", 0):  # a NumPy array
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        if 0 < len(value) <= 4 and all(isinstance(v, numbers.Real) for v in value):
            return ", ".join(f"{float(v):.3g}" if math.isfinite(v) else "–" for v in value)
        return None
    return None if isinstance(value, dict) else value


def write_outputs(result, out_dir, title, truth=None):
    """frames.csv and report.html of a replay into ``out_dir`` (the video is written live).
    ``truth``: the composite against truth for the report (``sinks.write_report``), or None."""

    from ar_relight.sinks import write_frames_csv, write_report

    out_dir = Path(out_dir)
    write_frames_csv(out_dir / "frames.csv", result.rows, STAGES)
    s = result.summary
    labels = {"frames": "frames", "frames_written": "frames written",
              "wall_s": "wall time (s)", "fps": "frame rate (frames/s)",
              "setup_s": "set-up time (s)", "method": "relighting method",
              "decode_failed": "frames not decodable",
              "behind_camera": "frames with the object behind the camera",
              "no_lighting": "frames before the first lighting",
              "shadow": "shadow on the table",
              "probe_position_m": "probe position: x, y, z (m, world frame)",
              "probe_position_from": "probe position from",
              "probe_position_sigma_mm": "located probe position: one sigma in x, y, z (mm)",
              "probe_views_located": "probe views that show the board",
              "probe_rig_turned_deg": "probe rig turned from the board's frame (deg)",
              "camera_scale": "camera scale (probe → AR)",
              "camera_scale_source": "camera scale from",
              "camera_scale_frames": "frames that estimated the camera scale",
              "camera_scale_last": "camera scale on the last frame (R, G, B)",
              "camera_scale_sigma_last": "its relative uncertainty (R, G, B)",
              "camera_scale_map_ms": "camera scale: the probe's side per new map (ms)"}
    shares = {"tracked": "frames tracked (%)", "held": "frames held: last pose kept (%)",
              "lost": "frames lost: object hidden (%)"}
    summary = []
    for k, v in s.items():
        if k in shares:  # a count as a share of the frames, the count beside it
            pct = f"{100 * v / s['frames']:.1f}" if s.get("frames") else "–"
            summary.append((shares[k], f"{pct} ({v} frames)"))
        elif k != "pose_errors" and (cell := _shown(v)) is not None:
            summary.append((labels.get(k, k.replace("_", " ")), cell))
    pe = s.get("pose_errors")
    if pe is not None:  # per-frame values are plotted; the table says median and p95
        summary.append(("frames with a pose against truth", len(pe["frame"])))
        for key, label, scale, spec in (
                ("rotation_deg", "rotation error: median / p95 (deg)", 1.0, ".3f"),
                ("translation_m", "translation error: median / p95 (mm)", 1e3, ".2f")):
            v = np.asarray(pe[key], float) * scale
            v = v[np.isfinite(v)]
            summary.append((label, f"{np.median(v):{spec}} / {np.percentile(v, 95):{spec}}"
                            if len(v) else "–"))
    write_report(out_dir / "report.html", title, summary, result.rows, STAGES, result.lighting,
                 pe, truth)

"""What a live session tells its viewer: the stats refreshed every :data:`STATS_S` (frame rate,
per-stage times, tracking, lighting, probe, camera, controls), and the frames the viewer sent,
counted for the session's latencies."""

import collections
import statistics
import time

import numpy as np

from ar_relight.pipeline.probe_device import DeviceProbe
from ar_relight.sinks.controls import control_values

# Per-stage times and latencies are medians over this many recent frames.
WINDOW = 60
# The viewer's stats are refreshed this often.
STATS_S = 0.1


def recent(values):
    """Median and 95th percentile of ``values`` (None, None when there are none)."""
    v = list(values)
    if not v:
        return {"median": None, "p95": None}
    return {"median": statistics.median(v), "p95": float(np.percentile(v, 95))}


class LiveStats:
    """The stats of a live session (``live``: its viewer, worker, object, sources, controls
    and frame rows, read as they are), over the last :data:`WINDOW` frames; and the frames
    its viewer sent.

    ``stages`` names the per-frame stages timed (in the page's order); ``keep`` how many sent
    records are kept (None: all). :meth:`frame` is told of each frame shown (video loop),
    :meth:`publish` sends the stats at most every :data:`STATS_S` (video loop).
    :attr:`sent_records` are the viewer's sent records, :attr:`frames_sent` their count and
    :attr:`lighting_latency` per lighting version the ms from its input's availability to
    its first sent frame (each version: a change of light's coarse and full ones apart).
    """

    def __init__(self, live, stages, keep=None):
        self.live = live
        self.stages = {k: collections.deque(maxlen=WINDOW) for k in stages}
        self.frame_ms = collections.deque(maxlen=WINDOW)
        self.shown_at = collections.deque(maxlen=WINDOW)
        self.sent_records = collections.deque(maxlen=keep)
        self.frames_sent = 0
        self.lighting_latency = {}
        self._last_s = 0.0

    def frame(self, timings_ms, t_capture, t_done):
        """A frame was shown: its stage times (ms), capture and done times (perf_counter)."""
        for k, window in self.stages.items():
            if k in timings_ms:
                window.append(timings_ms[k])
        self.frame_ms.append((t_done - t_capture) * 1e3)
        self.shown_at.append(t_done)

    def account_sent(self):
        """The viewer's frames sent since the last call, counted; the first sent of each
        lighting version gives its latency (:meth:`LightingWorker.shown`)."""
        live = self.live
        if live.viewer is None:
            return
        sent = live.viewer.sent()
        self.sent_records.extend(sent)
        self.frames_sent += len(sent)
        for s in sent:  # in the order sent: the first of each version is its first shown
            v = s["lighting_version"]
            if v and v not in self.lighting_latency:
                ms = live.worker.shown(v, s["index"], s["t_sent"])
                if ms is not None:
                    self.lighting_latency[v] = ms

    def publish(self, res, force=False):
        """The stats to the viewer (``res``: the last FrameResult shown, or None), at most
        every :data:`STATS_S` unless ``force``; the sent frames counted first."""
        now = time.perf_counter()
        if now - self._last_s < STATS_S and not force:
            return
        self._last_s = now
        self.account_sent()
        live = self.live
        if live.viewer is None:
            return
        live.viewer.publish_stats(self._stats(res, now))
        cam = live.camera.status
        live.viewer.set_status("camera", cam["message"] if cam["status"] in
                               ("ended", "reconnecting", "error") else None)
        pr = live.worker.status
        live.viewer.set_status("probe", pr["message"] if pr["status"] == "failing" else None)

    def _fps(self, now):
        shown_at, fps = self.shown_at, None
        if len(shown_at) >= 2 and shown_at[-1] > shown_at[0]:
            fps = (len(shown_at) - 1) / (shown_at[-1] - shown_at[0])
            if now - shown_at[-1] > 1.0:
                fps = 0.0
        return fps

    def _stats(self, res, now):
        live = self.live
        light, method = live.worker.latest(), live.object.method
        lat = self.lighting_latency.get(light.version) if light is not None else None
        return {
            "fps": self._fps(now), "frame": live.frames_done, "dropped": live.slot.dropped,
            "timestamp_s": live.frame_rows[-1]["timestamp_s"] if live.frame_rows else None,
            "shown_version": res.version if res is not None else None,
            "stages_ms": {k: statistics.median(v) for k, v in self.stages.items() if v},
            "frame_latency_ms": recent(self.frame_ms),
            "tracking": None if res is None else {
                "status": res.track.status, "points": res.track.n_points,
                "reprojection_px": res.track.reprojection_rms_px},
            "lighting": None if light is None else {
                "version": light.version, "age_s": now - light.available_wall,
                "sequence": light.sequence, "reason": light.reason,
                "rebuild_ms": light.timings_ms.get("total_ms"),
                "building": live.worker.building, "latency_ms": lat,
                "method": light.method, "fidelity": light.fidelity, "budget": light.budget,
                "budget_name": method.budget.name,
                "budget_label": method.budget.help},
            "camera_scale": None if res is None or res.scale is None else {
                "scale": [float(v) for v in res.scale.scale],
                "sigma": [float(v) if np.isfinite(v) else None for v in res.scale.sigma],
                "points": res.scale.points, "status": res.scale.status, "note": res.scale.note},
            "probe": {**live.worker.status, "source": live.probe.describe()},
            "probe_device": live.probe.device_state() if isinstance(live.probe, DeviceProbe)
            else None,
            "camera": dict(live.camera.status),
            "controls": control_values(live.controls),
            "object_bbox": list(res.object_bbox) if res is not None and res.object_bbox
            else None,
            "frame_size": list(live.size),
            "events": list(live.panel.events),
        }

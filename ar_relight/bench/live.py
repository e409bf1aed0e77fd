"""``ar-relight bench live``: glass-to-glass frame latency and live lighting-change latency.

One live session on the bundled recording, looped (so its light changes twice per loop: to the
recorded change and back), served on a free loopback port with one MJPEG client reading the
stream as fast as it comes. After a warm-up, the session is cut into equal windows (the
repeats); per window and over all of them:

- *glass to glass*: a frame's capture (the moment the session clock reaches its timestamp)
  → its composited JPEG written to the client's socket;
- *lighting change*: a probe sequence complete (its last frame taken) → the first sent frame
  shaded with the lighting built from it.

Frames sent while a lighting is being rebuilt are also reported apart, since on two cores the
rebuild and the video share the CPU.
"""

import http.client
import threading
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, write_report


def _stats(values):
    v = np.asarray(values, float)
    if v.size == 0:
        return {"median": None, "p95": None, "n": 0}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "n": int(v.size)}


def _reader(url, stop):
    """Read the MJPEG stream and throw it away, as a browser would show it."""
    host, port = url.split("//")[1].strip("/").split(":")
    conn = http.client.HTTPConnection(host, int(port), timeout=2)
    try:
        conn.request("GET", "/stream.mjpg")
        resp = conn.getresponse()
        while not stop.is_set():
            if not resp.read1(1 << 16):
                break
    except OSError:
        pass
    finally:
        conn.close()


def run(out_dir, repeats=3, quick=False, recording="recordings/tabletop_default",
        mesh="torus_knot", window_s=12.0, warmup_s=3.0):
    from ar_relight.pipeline.live import Live, LiveOptions
    from ar_relight.sinks import WebViewer

    if quick:
        repeats, window_s, warmup_s = 1, 4.0, 1.0
    repeats = max(int(repeats), 1)
    opts = LiveOptions(loop=True)
    viewer = WebViewer("127.0.0.1", 0)
    live = Live(recording, recording, mesh, viewer, opts)
    viewer.on_control = live.control
    stop = threading.Event()
    reader = {}

    def started():
        reader["t"] = threading.Thread(target=_reader, args=(viewer.url, stop), daemon=True)
        reader["t"].start()

    live.on_started = started
    duration = warmup_s + repeats * window_s
    summary = live.run(duration_s=duration)
    stop.set()
    reader["t"].join(2)
    t0 = live.clock.t0
    sent = [s for s in live.sent_records if s["t_capture"] - t0 >= warmup_s]
    events = [e for e in live.worker.events if e.get("version") and e["version"] > 1
              and e.get("latency_ms") is not None]
    builds = [(e["available_wall"], e["available_wall"] + e["timings_ms"]["total_ms"] / 1e3)
              for e in live.worker.events if e.get("version")]

    def rebuilding(t):
        return any(a <= t <= b for a, b in builds)

    rows = []
    for k in range(repeats):
        lo, hi = t0 + warmup_s + k * window_s, t0 + warmup_s + (k + 1) * window_s
        w = [s for s in sent if lo <= s["t_capture"] < hi]
        g = _stats([(s["t_sent"] - s["t_capture"]) * 1e3 for s in w])
        calm = _stats([(s["t_sent"] - s["t_capture"]) * 1e3 for s in w
                       if not rebuilding(s["t_capture"])])
        lat = _stats([e["latency_ms"] for e in events if lo <= e["available_wall"] < hi])
        idx = sorted({s["index"] for s in w})
        rows.append({"window": k + 1, "frames_sent": len(w),
                     "fps": len(idx) / window_s, "g2g_median_ms": g["median"],
                     "g2g_p95_ms": g["p95"], "g2g_calm_p95_ms": calm["p95"],
                     "lighting_changes": lat["n"], "lighting_median_ms": lat["median"],
                     "lighting_max_ms": max((e["latency_ms"] for e in events
                                             if lo <= e["available_wall"] < hi), default=None)})
    g_all = _stats([(s["t_sent"] - s["t_capture"]) * 1e3 for s in sent])
    calm_all = _stats([(s["t_sent"] - s["t_capture"]) * 1e3 for s in sent
                       if not rebuilding(s["t_capture"])])
    lat_all = _stats([e["latency_ms"] for e in events])
    rows.append({"window": "all", "frames_sent": len(sent),
                 "fps": len({s["index"] for s in sent}) / (repeats * window_s),
                 "g2g_median_ms": g_all["median"], "g2g_p95_ms": g_all["p95"],
                 "g2g_calm_p95_ms": calm_all["p95"], "lighting_changes": lat_all["n"],
                 "lighting_median_ms": lat_all["median"],
                 "lighting_max_ms": max((e["latency_ms"] for e in events), default=None)})
    stage_ms = {}
    for r in live.frame_rows:
        for s, v in r["timings_ms"].items():
            stage_ms.setdefault(s, []).append(v)
    meta = {"machine": machine(), "recording": str(Path(recording)), "mesh": mesh,
            "vertices": len(live.object.vertices), "size": list(live.size),
            "warmup_s": warmup_s, "window_s": window_s, "windows": repeats,
            "options": {k: v for k, v in vars(opts).items()},
            "glass_to_glass_ms": g_all, "glass_to_glass_calm_ms": calm_all,
            "lighting_change_ms": lat_all,
            "lighting_p95_ms": lat_all["p95"],
            "stages_ms": {s: _stats(v) for s, v in stage_ms.items()},
            "dropped": summary["dropped"], "frames": summary["frames"],
            "lighting": [{k: v for k, v in e.items() if k != "available_wall"}
                         for e in live.worker.events],
            "setup_s": live.setup_s, "stop_s": live.stop_s,
            "targets": {"g2g_p95_ms": 60, "lighting_change_ms": 300}}
    notes = [f"Glass to glass (capture → JPEG sent): median {g_all['median']:.1f} ms, p95 "
             f"{g_all['p95']:.1f} ms over {g_all['n']} frames (target p95 ≤ 60 ms); outside "
             f"lighting rebuilds p95 {calm_all['p95']:.1f} ms." if g_all["n"] else
             "No frame was sent.",
             "Lighting change (sequence complete → first sent frame using it): "
             + (f"median {lat_all['median']:.0f} ms, p95 {lat_all['p95']:.0f} ms over "
                f"{lat_all['n']} changes (target ≤ 300 ms)." if lat_all["n"] else "none seen."),
             f"{summary['frames']} frames composited, {summary['dropped']} dropped as stale; "
             f"{len(live.object.vertices):,} vertices at {live.size[0]}x{live.size[1]}, "
             f"setup {live.setup_s:.1f} s (once)."]
    columns = [("window", "window", "{}"), ("frames sent", "frames_sent", "{}"),
               ("fps", "fps", "{:.1f}"), ("g2g median ms", "g2g_median_ms", "{:.1f}"),
               ("g2g p95 ms", "g2g_p95_ms", "{:.1f}"),
               ("g2g p95 outside rebuilds ms", "g2g_calm_p95_ms", "{:.1f}"),
               ("lighting changes", "lighting_changes", "{}"),
               ("lighting median ms", "lighting_median_ms", "{:.0f}"),
               ("lighting max ms", "lighting_max_ms", "{:.0f}")]
    return write_report(out_dir, "live", rows, columns, meta, notes)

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
rebuild and the video share the CPU. Sessions run one after the other: the default (4× MSAA,
interreflection on), with a 3×3 grid of samples instead (``--samples 9``), without the
bounce (``--bounces 0``) and without antialiasing (``--samples 0``), so the cost of each is
measured side by side; and the default and the grid at 1280×720, on the recording's frames
upscaled with their intrinsics (:mod:`ar_relight.bench.upscaled`).
"""

import http.client
import tempfile
import threading
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, options_json, write_report
from ar_relight.bench.upscaled import upscaled_recording
from ar_relight.render.renderer import SAMPLES


def _stats(values):
    v = np.asarray(values, float)
    if v.size == 0:
        return {"median": None, "p95": None, "n": 0}
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "n": int(v.size)}


def _ms(v):
    return "–" if v is None else f"{v:.0f} ms"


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


def _session(recording, mesh, samples, repeats, window_s, warmup_s, bounces=None):
    """One live session; (rows per window and over all, its details). ``bounces`` None:
    the default."""
    from ar_relight.pipeline.lighting import is_rebounce
    from ar_relight.pipeline.live import Live, LiveOptions
    from ar_relight.sinks import WebViewer

    kw = {} if bounces is None else {"bounces": bounces}
    opts = LiveOptions(loop=True, samples=samples, keep_history=True, **kw)
    viewer = WebViewer("127.0.0.1", 0)
    live = Live(recording, recording, mesh, viewer, opts)
    viewer.on_control = live.control
    stop = threading.Event()
    reader = {}

    def started():
        reader["t"] = threading.Thread(target=_reader, args=(viewer.url, stop), daemon=True)
        reader["t"].start()

    live.on_started = started
    summary = live.run(duration_s=warmup_s + repeats * window_s)
    stop.set()
    reader["t"].join(2)
    t0 = live.clock.t0
    sent = [s for s in live.sent_records if s["t_capture"] - t0 >= warmup_s]
    events = [e for e in live.worker.events if e.get("version") and e["version"] > 1
              and e.get("latency_ms") is not None and not is_rebounce(e)]
    builds = [(e["available_wall"], e["available_wall"] + e["timings_ms"]["total_ms"] / 1e3)
              for e in live.worker.events if e.get("version")]

    def rebuilding(t):
        return any(a <= t <= b for a, b in builds)

    def row(label, lo, hi):
        w = [s for s in sent if lo <= s["t_capture"] < hi]
        ev = [e["latency_ms"] for e in events if lo <= e["available_wall"] < hi]
        ev_full = [e["full_latency_ms"] for e in events if lo <= e["available_wall"] < hi
                   and e.get("full_latency_ms") is not None]
        g = _stats([(s["t_sent"] - s["t_capture"]) * 1e3 for s in w])
        calm = _stats([(s["t_sent"] - s["t_capture"]) * 1e3 for s in w
                       if not rebuilding(s["t_capture"])])
        lat, lat_full = _stats(ev), _stats(ev_full)
        return {"size": "x".join(map(str, live.size)), "samples": samples,
                "bounces": live.object.bounces, "window": label,
                "frames_sent": len(w),
                "fps": len({s["index"] for s in w}) / (hi - lo),
                "g2g_median_ms": g["median"], "g2g_p95_ms": g["p95"],
                "g2g_calm_p95_ms": calm["p95"], "lighting_changes": lat["n"],
                "lighting_median_ms": lat["median"], "lighting_p95_ms": lat["p95"],
                "lighting_max_ms": max(ev, default=None),
                "full_median_ms": lat_full["median"], "full_p95_ms": lat_full["p95"],
                "full_max_ms": max(ev_full, default=None)}

    start = t0 + warmup_s
    rows = [row(k + 1, start + k * window_s, start + (k + 1) * window_s)
            for k in range(repeats)]
    rows.append(row("all", start, start + repeats * window_s))
    stage_ms = {}
    for r in live.frame_rows:
        for st, v in r["timings_ms"].items():
            stage_ms.setdefault(st, []).append(v)
    details = {"samples": samples, "bounces": live.object.bounces, "options": options_json(opts),
               "stages_ms": {st: _stats(v) for st, v in stage_ms.items()},
               "dropped": summary["dropped"], "frames": summary["frames"],
               "lighting": [{k: v for k, v in e.items() if k != "available_wall"}
                            for e in live.worker.events],
               "vertices": len(live.object.vertices), "size": list(live.size),
               "setup_s": live.setup_s, "stop_s": live.stop_s}
    return rows, details


# (samples, bounces, AR frame size) per session: the default (4x MSAA, the bounce on); a
# 3x3 grid of samples instead; without the bounce (its cost); without antialiasing (its
# cost); the default and the grid on the recording's AR frames upscaled to a webcam's
# 1280x720 with its intrinsics (bench.upscaled). None: the default, the recording's size.
SESSIONS = ((SAMPLES.default, None, None), (9, None, None), (SAMPLES.default, 0, None),
            (0, None, None), (SAMPLES.default, None, (1280, 720)), (9, None, (1280, 720)))


# The targets of a live session by frame size (a quiet 2-core machine, the default
# settings): two frame periods to the first version, three to full accuracy at 640x480.
TARGETS = {"640x480": {"g2g_p95_ms": 33, "fps": 29.5, "first_p95_ms": 66, "full_p95_ms": 100},
           "1280x720": {"g2g_p95_ms": 50, "fps": 29}}


def run(out_dir, repeats=3, quick=False, recording="recordings/tabletop_default",
        mesh="torus_knot", window_s=12.0, warmup_s=3.0, sessions=SESSIONS):
    """``ar-relight bench live``: one session per setting of :data:`SESSIONS`, side by side
    in one run."""
    out_dir = Path(out_dir)
    if quick:
        # Long enough to hold the recorded change (5.07 s) and the change back (5.77 s).
        repeats, window_s, warmup_s, sessions = 1, 6.0, 1.0, sessions[:1]
    repeats = max(int(repeats), 1)
    rows, details = [], []
    with tempfile.TemporaryDirectory(prefix="ar-relight-bench-") as tmp:
        for n, b, size in sessions:
            rec = recording if size is None else upscaled_recording(
                recording, *size, Path(tmp) / f"{size[0]}x{size[1]}")
            r, d = _session(rec, mesh, n, repeats, window_s, warmup_s, b)
            rows += r
            details.append(d)
    sessions = details
    meta = {"machine": machine(), "recording": str(Path(recording)), "mesh": mesh,
            "warmup_s": warmup_s, "window_s": window_s, "windows": repeats,
            "sessions": sessions, "targets": TARGETS}
    notes = []
    for d, r in zip(sessions, [x for x in rows if x["window"] == "all"], strict=True):
        t = TARGETS.get(r["size"], {})
        g2g = (f"glass to glass (capture → JPEG sent) median {r['g2g_median_ms']:.1f} ms, "
               f"p95 {r['g2g_p95_ms']:.1f} ms over {r['frames_sent']} frames (target p95 ≤ "
               f"{_ms(t.get('g2g_p95_ms'))}, {t.get('fps', '–')} fps; outside lighting "
               f"rebuilds {r['g2g_calm_p95_ms']:.1f})"
               if r["frames_sent"] else "no frame sent")
        light = (f"lighting change (sequence complete → first sent frame using it) median "
                 f"{r['lighting_median_ms']:.0f} ms, p95 {r['lighting_p95_ms']:.0f} ms over "
                 f"{r['lighting_changes']} changes (target p95 ≤ "
                 f"{_ms(t.get('first_p95_ms'))}), at full accuracy p95 "
                 f"{_ms(r['full_p95_ms'])} (target ≤ {_ms(t.get('full_p95_ms'))})"
                 if r["lighting_changes"] else "no lighting change in the session")
        notes.append(f"{d['size'][0]}x{d['size'][1]}, samples {d['samples']}, bounces "
                     f"{d['bounces']}: {g2g}; {light}; {d['frames']} frames composited, "
                     f"{d['dropped']} dropped as stale.")
    d = sessions[0]
    notes.append(f"{d['vertices']:,} vertices at {d['size'][0]}x{d['size'][1]}, "
                 f"setup {d['setup_s']:.1f} s per session.")
    columns = [("size", "size", "{}"), ("samples", "samples", "{}"), ("bounces", "bounces", "{}"),
               ("window", "window", "{}"),
               ("frames sent", "frames_sent", "{}"), ("fps", "fps", "{:.1f}"),
               ("g2g median ms", "g2g_median_ms", "{:.1f}"),
               ("g2g p95 ms", "g2g_p95_ms", "{:.1f}"),
               ("g2g p95 outside rebuilds ms", "g2g_calm_p95_ms", "{:.1f}"),
               ("lighting changes", "lighting_changes", "{}"),
               ("first version median ms", "lighting_median_ms", "{:.0f}"),
               ("first p95 ms", "lighting_p95_ms", "{:.0f}"),
               ("full accuracy median ms", "full_median_ms", "{:.0f}"),
               ("full p95 ms", "full_p95_ms", "{:.0f}")]
    return write_report(out_dir, "live", rows, columns, meta, notes)

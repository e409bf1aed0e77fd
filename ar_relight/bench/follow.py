"""``ar-relight bench follow``: how fast and how accurately the object follows a change of light.

For every relighting method and setting, in one run, the bundled recording is replayed (all
frames, as fast as the machine goes, the lighting rebuilt beside the video as in ``replay``)
once to warm up and ``repeats`` times timed. Per change of light (a probe sequence complete →
frames), two latencies: to the first composited frame showing the new light (the coarse
version where a method has one) and to the first frame at the method's full accuracy; next to
them the composite's error against the recording's truth frames (``evaluate.evaluate``:
the object's and the shadow's pixels) and the whole loop's fps. The first lighting, before
frame 0, is not a change and is not counted.
"""

import logging
import tempfile
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, write_report
from ar_relight.core.atomic import finite_json

log = logging.getLogger(__name__)

# (method, label, settings): the paper's default and a cheaper grid, its GL path, the peers.
SETTINGS = (("paper", "G=32 + 16 sources", {}),
            ("paper", "G=16 + 16 sources", {"grid": 16}),
            ("paper", "G=32 + 16 sources, GL", {"shading": "gl"}),
            ("sh", "order 8", {"order": 8}),
            ("ng2003", "k=100", {"k": 100}),
            ("ng2003", "k=500", {"k": 500}))


def _stats(values):
    v = np.asarray([x for x in values if x is not None], float)
    return (float(np.median(v)), float(np.percentile(v, 95)), int(v.size)) if v.size else \
        (None, None, 0)


def _changes(result):
    """The lighting changes of one replay (version > 1, shown)."""
    from ar_relight.pipeline.lighting import is_rebounce

    return [ev for ev in result.lighting if ev.get("version") and ev["version"] > 1
            and ev.get("latency_ms") is not None and not is_rebounce(ev)]


def _truth_object(recording):
    """The demo object the recording's truth frames were rendered with (None: no truth)."""
    from ar_relight.evaluate import read_truth

    truth = read_truth(recording)
    return None if truth is None else truth.get("object", {}).get("name")


def _one(rec, mesh, method, label, settings, repeats):
    from ar_relight.evaluate import evaluate, truth_frames
    from ar_relight.pipeline import Replay, ReplayOptions
    from ar_relight.sinks import VideoSink

    opts = ReplayOptions(method=method, method_settings=dict(settings),
                         keep_frames=truth_frames(rec))
    replay = Replay(rec, mesh, opts)
    first, full, fps, errors = [], [], [], None
    with tempfile.TemporaryDirectory(prefix="ar-relight-bench-") as tmp:
        for k in range(1 + repeats):
            with VideoSink(Path(tmp) / "composite.mp4", replay.fps, replay.size) as sink:
                result = replay.run(sink)
            if not k:
                continue  # the first run warms up (kernels load, buffers fault in)
            fps.append(result.summary["fps"])
            for ev in _changes(result):
                first.append(ev["latency_ms"])
                full.append(ev.get("full_latency_ms"))
            if errors is None:  # the truth frames show the recording's own object only
                errors = evaluate(replay, result) or {} if _truth_object(rec) == mesh else {}
    row = {"method": method, "setting": label, "fps": float(np.median(fps))}
    for name, vals in (("first", first), ("full", full)):
        row[f"{name}_median_ms"], row[f"{name}_p95_ms"], row[f"{name}_n"] = _stats(vals)
    for key in ("object_rel_rms", "object_mean_rel", "shadow_rel_rms"):
        row[key] = errors.get(f"{key}_median")
    row["setup_s"] = replay.setup_s
    return row


def run(out_dir, repeats=3, quick=False, recording="recordings/tabletop_default",
        mesh="torus_knot", settings=SETTINGS):
    """Every method and setting in ``settings``, one after the other in one run."""
    from ar_relight.core.recording import load_recording

    out_dir = Path(out_dir)
    rec = load_recording(recording)
    if quick:
        mesh, repeats, settings = "sphere_cluster", 1, settings[:1] + settings[3:4]
    repeats = max(int(repeats), 1)
    rows = []
    for method, label, s in settings:
        log.info("bench follow: %s %s", method, label)
        rows.append(_one(rec, mesh, method, label, s, repeats))
    meta = {"machine": machine(), "recording": str(rec.root), "mesh": mesh,
            "repeats": repeats}
    notes = [f"{mesh}, the bundled recording replayed {repeats} time(s) per setting after a "
             "warm-up; latencies from a probe sequence complete to the first composited frame "
             "showing its light (first) and showing it at the method's full accuracy (full); "
             "errors: medians over the truth frames of the first timed run, relative to the "
             "truth's linear luminance (none for a mesh the truth was not rendered with)."]
    cols = [("method", "method", "{}"), ("setting", "setting", "{}"),
            ("first median ms", "first_median_ms", "{:.0f}"),
            ("first p95 ms", "first_p95_ms", "{:.0f}"),
            ("full median ms", "full_median_ms", "{:.0f}"),
            ("full p95 ms", "full_p95_ms", "{:.0f}"), ("changes", "first_n", "{}"),
            ("object rel. RMS", "object_rel_rms", "{:.2%}"),
            ("object mean", "object_mean_rel", "{:+.2%}"),
            ("shadow rel. RMS", "shadow_rel_rms", "{:.2%}"), ("fps", "fps", "{:.1f}")]
    return write_report(out_dir, "follow", finite_json(rows), cols, meta, notes)

"""``ar-relight bench replay``: the replay loop's speed — frames per second of the whole loop,
per-stage median and p95, and the lighting-change latency. (Its accuracy against the
recording's truth is ``evaluate``.)
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, options_json, write_report
from ar_relight.bench.upscaled import upscaled_recording
from ar_relight.core.atomic import finite_json


def _stats(values):
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))} if len(v) \
        else {"median": None, "p95": None}


# Configurations measured side by side, their runs interleaved: (label, replay options, AR
# frame size or None for the recording's own): the default (interreflection on), the
# direct-only transfer (its cost), and the default on the recording's AR frames upscaled to
# a webcam's 1280x720 with its intrinsics (bench.upscaled).
CONFIGS = (("default", {}, None), ("--bounces 0", {"bounces": 0}, None),
           ("1280x720 (upscaled)", {}, (1280, 720)))


def _summarise_runs(runs, stages):
    """Per-stage median/p95 over runs, and the lighting-change latencies (a version bounced
    again with the table's albedo is the same light: not a change)."""
    from ar_relight.pipeline.lighting import is_rebounce

    stage_rows = {s: [] for s in (*stages, "frame")}
    latencies, full, rebuild = [], [], []
    for r, _ in runs:
        shown = [x for x in r.rows if "timings_ms" in x]
        for s in stages:
            stage_rows[s] += [x["timings_ms"][s] for x in shown if s in x["timings_ms"]]
        walls = np.diff([0.0] + [x["wall_s"] for x in shown])
        stage_rows["frame"] += (walls * 1e3).tolist()
        changes = [ev for ev in r.lighting if ev.get("latency_ms") is not None
                   and ev["version"] > 1 and not is_rebounce(ev)]
        latencies += [ev["latency_ms"] for ev in changes]
        full += [ev["full_latency_ms"] for ev in changes
                 if ev.get("full_latency_ms") is not None]
        rebuild += [ev["timings_ms"]["total_ms"] for ev in changes
                    if "total_ms" in ev.get("timings_ms", {})]
    out = {s: _stats(v) for s, v in stage_rows.items()}
    out["lighting change (sequence available → first frame using it)"] = _stats(latencies)
    out["lighting change (sequence available → first frame at full accuracy)"] = _stats(full)
    out["lighting rebuild (capture → full version published)"] = _stats(rebuild)
    return out


def run(out_dir, repeats=3, quick=False, recording="recordings/tabletop_default",
        mesh="torus_knot", configs=CONFIGS):
    """``ar-relight bench replay``: the whole loop on the bundled recording, per configuration
    (interleaved: warm-up, then ``repeats`` rounds of one run each)."""
    from ar_relight.core.recording import load_recording
    from ar_relight.pipeline import STAGES, Replay, ReplayOptions
    from ar_relight.sinks import VideoSink

    out_dir = Path(out_dir)
    rec = load_recording(recording)
    if quick:  # the recording's own size only
        configs = tuple(c for c in configs if c[2] is None)
    with tempfile.TemporaryDirectory(prefix="ar-relight-bench-") as tmp:
        recs = {size: upscaled_recording(rec, *size, Path(tmp) / f"{size[0]}x{size[1]}")
                for size in {c[2] for c in configs} - {None}}
        recs[None] = rec
        replays = {label: Replay(recs[size], mesh,
                                 ReplayOptions(max_frames=30 if quick else None, **kw))
                   for label, kw, size in configs}
        runs = {label: [] for label in replays}
        for k in range(1 + (1 if quick else max(repeats, 1))):
            for label, replay in replays.items():
                with VideoSink(Path(tmp) / "composite.mp4", replay.fps, replay.size) as sink:
                    t0 = time.perf_counter()
                    result = replay.run(sink)
                    wall = time.perf_counter() - t0
                if k:  # the first round warms up (kernels load, buffers fault in)
                    runs[label].append((result, wall))
    rows, notes, per = [], [], {}
    for label, replay in replays.items():
        st = _summarise_runs(runs[label], STAGES)
        fps = [r.summary["fps"] for r, _ in runs[label]]
        per[label] = {"fps_median": float(np.median(fps)), "fps_min": float(np.min(fps)),
                      "setup_s": replay.setup_s, "lighting": runs[label][-1][0].lighting}
        for stage, v in st.items():
            rows.append({"config": label, "stage": stage, "median_ms": v["median"],
                         "p95_ms": v["p95"]})
        notes.append(f"{label}: whole loop {np.median(fps):.1f} fps median over "
                     f"{len(fps)} runs (min {np.min(fps):.1f}); setup {replay.setup_s:.1f} s "
                     f"(once).")
    first = next(iter(replays.values()))
    meta = {"machine": machine(), "recording": str(rec.root), "mesh": mesh,
            "vertices": len(first.vertices), "size": list(first.size),
            "sizes": {label: list(r.size) for label, r in replays.items()},
            "frames": runs[next(iter(runs))][-1][0].summary["frames"],
            "runs": len(runs[next(iter(runs))]), "configs": per,
            "options": {label: {k: v for k, v in options_json(r.options).items()
                                if k != "keep_frames"} for label, r in replays.items()}}
    notes.append(f"{first.size[0]}x{first.size[1]}, {len(first.vertices):,} vertices; the "
                 f"configurations' runs interleaved.")
    columns = [("config", "config", "{}"), ("stage", "stage", "{}"),
               ("median ms", "median_ms", "{:.2f}"), ("p95 ms", "p95_ms", "{:.2f}")]
    return write_report(out_dir, "replay", finite_json(rows), columns, finite_json(meta), notes)

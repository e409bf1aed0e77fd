"""Replay against the recording's truth, and the replay loop's speed.

``evaluate`` compares a replay with what the stand-in world knows (``truth/``; the pipeline
itself never reads it): the rendered pose of every frame against the true pose, and, on the
frames the world re-rendered with the object really present, the composite over the object's
and the shadow's pixels. ``run`` is ``ar-relight bench replay``: frames per second of the
whole loop, per-stage median and p95, and the lighting-change latency.
"""

import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, write_report
from ar_relight.bench.truth import (
    crop,
    error_maps,
    frame_errors,
    load_truth_frames,
    read_truth,
    summarise,
    true_response_table,
    truth_levels,
    truth_noise,
)
from ar_relight.core.atomic import finite_json
from ar_relight.tracking.pose import rotation_error_deg, translation_error_m


def pose_errors(rows, truth):
    """Per frame with a rendered pose: rotation (deg) and translation (m) error vs truth."""
    import cv2

    true = truth["ar_poses_T_cam_world"]
    out = {"frame": [], "rotation_deg": [], "translation_m": []}
    for r in rows:
        if r.get("rvec_x", "") == "" or r["frame"] >= len(true):
            continue
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(np.array([r["rvec_x"], r["rvec_y"], r["rvec_z"]]))[0]
        T[:3, 3] = (r["tvec_x_m"], r["tvec_y_m"], r["tvec_z_m"])
        Tt = np.asarray(true[r["frame"]])
        out["frame"].append(r["frame"])
        out["rotation_deg"].append(rotation_error_deg(T, Tt))
        out["translation_m"].append(translation_error_m(T, Tt))
    return out


# Truth frames shown side by side in the report (the first, middle and last).
REPORT_PANELS = 3


def _decoded(video, wanted):
    """{frame index: (H, W, 3) uint8 RGB} of the recorded frames ``wanted``."""
    import cv2

    frames = {}
    if not wanted:
        return frames
    cap = cv2.VideoCapture(str(video))
    try:
        for i in range(max(wanted) + 1):
            ok, bgr = cap.read()
            if not ok:
                break
            if i in wanted:
                frames[i] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    finally:
        cap.release()
    return frames


def composite_rows(tframes, composites, frames_rgb, recording, table, truth="full"):
    """:func:`~ar_relight.bench.truth.frame_errors` of every truth frame with a composite
    (``composites``: {frame: (H, W, 3) uint8}), in frame order."""
    exposure = {f.index: f.exposure_s for f in recording.ar_frames}
    rows = []
    for tf in tframes:
        if tf.frame not in composites or tf.frame not in frames_rgb:
            continue
        row = frame_errors(tf, crop(composites[tf.frame], tf.crop),
                           crop(frames_rgb[tf.frame], tf.crop), exposure[tf.frame], table, truth)
        row["timestamp_s"] = recording.ar_frames[tf.frame].timestamp_s
        rows.append(row)
    return rows


def report_truth(tframes, rows, composites, frames_rgb, recording, table, noise, budget=None):
    """The report's truth sections (``sinks.report``): summary, error over time, a few
    frames side by side, and the budget when one was measured."""
    if not rows:
        return None
    exposure = {f.index: f.exposure_s for f in recording.ar_frames}
    shown = [tf for tf in tframes if tf.frame in composites and tf.frame in frames_rgb]
    pick = {shown[k].frame for k in
            np.linspace(0, len(shown) - 1, min(REPORT_PANELS, len(shown))).round().astype(int)}
    panels = []
    for tf in shown:
        if tf.frame in pick:
            ours, bare = crop(composites[tf.frame], tf.crop), crop(frames_rgb[tf.frame], tf.crop)
            panels.append({"frame": tf.frame, "ours": ours,
                           "truth": truth_levels(tf, bare, exposure[tf.frame], table),
                           **error_maps(tf, ours, bare, exposure[tf.frame], table)})
    return {"summary": {**summarise(rows), "truth_noise_object": noise["object_rel"],
                        "truth_noise_shadow": noise["shadow_rel"]},
            "frames": [{k: r.get(k) for k in ("frame", "timestamp_s", "object_mean_rel",
                                              "object_rel_rms", "shadow_rel_rms", "psnr_db")}
                       for r in rows],
            "panels": panels, "budget": budget}


def unseen_light(recording, truth, tframes):
    """Truth frames taken before any probe sequence of their lighting state was complete: no
    pipeline can show that light yet (the replay shows the one before). They are left out
    of the replay's scores and listed (``light_not_seen``); the budget's offline rows, which
    light each state from its own captured map, keep them."""
    names = [s["name"] for s in truth.get("lighting_states", [])]
    by_id = {p["id"]: p["state"] for p in truth.get("probe_sequences", [])}
    ready = {}
    for seq in recording.probe_sequences:
        if seq.id in by_id and by_id[seq.id] in names:
            k = names.index(by_id[seq.id])
            ready[k] = min(ready.get(k, math.inf), seq.complete_s)
    out = set()
    for tf in tframes:
        state = tf.state if tf.state is not None else truth["frame_state"][tf.frame]
        if recording.ar_frames[tf.frame].timestamp_s < ready.get(state, math.inf):
            out.add(tf.frame)
    return out


def evaluate(replay, result):
    """Pose and composite errors of a finished replay (``pipeline.Replay`` and its result);
    None without truth. Adds ``pose_errors`` to ``result.summary`` and sets
    ``result.truth_report`` (the report's truth sections). Every number is finite or None
    (:func:`finite_json`), ready for ``truth_errors.json``."""
    rec = replay.rec
    truth = read_truth(rec)
    if truth is None:
        return None
    pe = pose_errors(result.rows, truth)
    result.summary["pose_errors"] = pe
    ev = {"pose_frames": len(pe["frame"])}
    if pe["frame"]:
        ev.update(rotation_median_deg=float(np.median(pe["rotation_deg"])),
                  rotation_p95_deg=float(np.percentile(pe["rotation_deg"], 95)),
                  translation_median_m=float(np.median(pe["translation_m"])),
                  translation_p95_m=float(np.percentile(pe["translation_m"], 95)))
    tframes = load_truth_frames(rec, truth, replay.size)
    table = true_response_table(rec)
    if table is None:
        table = replay.compositor.radiometry.table
        ev["meter"] = "the recovered response (the truth has no response_ar.csv)"
    frames = _decoded(rec.ar_video, set(result.kept))
    unseen = unseen_light(rec, truth, tframes)
    if unseen:
        ev["light_not_seen"] = sorted(unseen)
    rows = composite_rows([tf for tf in tframes if tf.frame not in unseen], result.kept,
                          frames, rec, table)
    ev["composites"] = rows
    ev["summary"] = summarise(rows)
    ev["truth_noise"] = truth_noise(tframes)
    for key, value in ev["summary"].items():
        if key != "frames":
            ev[f"{key}_median"] = value
    result.truth_report = report_truth(tframes, rows, result.kept, frames, rec, table,
                                       ev["truth_noise"])
    return finite_json(ev)


def truth_frames(recording):
    """Frame indices with a truth composite (to keep during a replay)."""
    truth = read_truth(recording)
    return tuple(c["frame"] for c in truth.get("composites", [])) if truth else ()


def _stats(values):
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))} if len(v) \
        else {"median": None, "p95": None}


# Configurations measured side by side, their runs interleaved: the default (interreflection
# on) and today's direct-only transfer (its cost).
CONFIGS = (("default", {}), ("--bounces 0", {"bounces": 0}))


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
    replays = {label: Replay(rec, mesh, ReplayOptions(max_frames=30 if quick else None, **kw))
               for label, kw in configs}
    runs = {label: [] for label in replays}
    with tempfile.TemporaryDirectory(prefix="ar-relight-bench-") as tmp:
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
            "frames": runs[next(iter(runs))][-1][0].summary["frames"],
            "runs": len(runs[next(iter(runs))]), "configs": per,
            "options": {label: {k: v for k, v in vars(r.options).items() if k != "keep_frames"}
                        for label, r in replays.items()}}
    notes.append(f"{first.size[0]}x{first.size[1]}, {len(first.vertices):,} vertices; the "
                 f"configurations' runs interleaved.")
    columns = [("config", "config", "{}"), ("stage", "stage", "{}"),
               ("median ms", "median_ms", "{:.2f}"), ("p95 ms", "p95_ms", "{:.2f}")]
    return write_report(out_dir, "replay", finite_json(rows), columns, finite_json(meta), notes)

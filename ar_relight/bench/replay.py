"""Replay against the recording's truth, and the replay loop's speed.

``evaluate`` compares a replay with what the stand-in world knows (``truth/``; the pipeline
itself never reads it): the rendered pose of every frame against the true pose, and, on the
frames the world re-rendered with the object really present, the composite over the object's
and the shadow's pixels. ``run`` is ``ar-relight bench replay``: frames per second of the
whole loop, per-stage median and p95, and the lighting-change latency.
"""

import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, write_report
from ar_relight.core.atomic import finite_json
from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.imageio import read_image8
from ar_relight.tracking.pose import rotation_error_deg, translation_error_m

# Truth shadow images store radiance-with / radiance-without as 0..255; below this the table
# is shadowed (2 %: above the 8-bit step and the path tracer's noise in that ratio).
SHADOW_PIXEL_RATIO = 0.98


def read_truth(recording):
    """truth.json of a recording, or None when it has none."""
    if recording.truth is None or not (recording.truth / "truth.json").is_file():
        return None
    return json.loads((recording.truth / "truth.json").read_text())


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


def _luminance(rgb):
    return rgb @ REC709_LUMINANCE.astype(np.float32)


def _ratio(num, den):
    """num / den as a float, None when the truth it is relative to is black (den 0)."""
    return float(num) / float(den) if den > 0 else None


def composite_errors(kept, truth, recording, radiometry, frames_rgb):
    """Errors of our composites on the truth frames.

    Parameters
    ----------
    kept : {frame: (H, W, 3) uint8} our composites. frames_rgb : {frame: (H, W, 3) uint8}
        the recorded frames themselves (the "no object, no shadow" baseline).
    radiometry : render.radiometry.CameraRadiometry of the AR camera.

    Returns a list of dicts per frame: object and shadow pixel counts, relative RMS error of
    linear luminance, mean |Δ| in 8-bit levels, for ours and for the bare frame (shadow).
    """
    out = []
    exposure = {f.index: f.exposure_s for f in recording.ar_frames}
    for c in truth.get("composites", []):
        i = c["frame"]
        if i not in kept:
            continue
        x, y, w, h = c["crop_xywh"]
        ref = read_image8(recording.truth / c["file"])
        cover = read_image8(recording.truth / c["object_coverage"])[y:y + h, x:x + w]
        ratio = read_image8(recording.truth / c["shadow_ratio"])[y:y + h, x:x + w] / 255.0
        cover = cover[..., 0] if cover.ndim == 3 else cover
        ratio = ratio[..., 0] if ratio.ndim == 3 else ratio
        ours = kept[i][y:y + h, x:x + w]
        bare = frames_rgb[i][y:y + h, x:x + w]
        t = exposure[i]
        lt, lo, lb = (_luminance(radiometry.to_radiance(a, t)) for a in (ref, ours, bare))
        row = {"frame": i}
        masks = {"object": cover > 0, "shadow": (cover == 0) & (ratio < SHADOW_PIXEL_RATIO)}
        for name, m in masks.items():
            row[f"{name}_px"] = int(m.sum())
            if not m.any():
                continue
            denom = float(np.sqrt(np.mean(lt[m] ** 2)))
            row[f"{name}_rel_rms"] = _ratio(np.sqrt(np.mean((lo[m] - lt[m]) ** 2)), denom)
            row[f"{name}_levels"] = float(np.abs(ours[m].astype(int) - ref[m]).mean())
            # The truth is path-traced at 16 spp: its noise dominates the RMS; the bias of
            # the mean is what the relighting gets right or wrong.
            mean_ratio = _ratio(lo[m].mean(), lt[m].mean())
            row[f"{name}_mean_rel"] = None if mean_ratio is None else mean_ratio - 1.0
            if name == "shadow":
                row["shadow_bare_rel_rms"] = _ratio(np.sqrt(np.mean((lb[m] - lt[m]) ** 2)),
                                                    denom)
                row["shadow_bare_levels"] = float(np.abs(bare[m].astype(int) - ref[m]).mean())
        out.append(row)
    return out


def evaluate(replay, result):
    """Pose and composite errors of a finished replay (``pipeline.Replay`` and its result);
    None without truth. Adds ``pose_errors`` to ``result.summary`` for the report. Every
    number is finite or None (:func:`finite_json`), ready for ``truth_errors.json``."""
    import cv2

    truth = read_truth(replay.rec)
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
    frames = {}
    if result.kept:
        cap = cv2.VideoCapture(str(replay.rec.ar_video))
        try:
            for i in range(max(result.kept) + 1):
                ok, bgr = cap.read()
                if not ok:
                    break
                if i in result.kept:
                    frames[i] = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        finally:
            cap.release()
    rows = composite_errors(result.kept, truth, replay.rec, replay.compositor.radiometry,
                            frames)
    ev["composites"] = rows
    for key in ("object_rel_rms", "object_levels", "object_mean_rel", "shadow_rel_rms",
                "shadow_levels", "shadow_mean_rel", "shadow_bare_rel_rms", "shadow_bare_levels"):
        vals = [r[key] for r in rows if r.get(key) is not None and math.isfinite(r[key])]
        if vals:
            ev[f"{key}_median"] = float(np.median(vals))
    return finite_json(ev)


def truth_frames(recording):
    """Frame indices with a truth composite (to keep during a replay)."""
    truth = read_truth(recording)
    return tuple(c["frame"] for c in truth.get("composites", [])) if truth else ()


def _stats(values):
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))} if len(v) \
        else {"median": None, "p95": None}


def run(out_dir, repeats=3, quick=False, recording="recordings/tabletop_default",
        mesh="torus_knot"):
    """``ar-relight bench replay``: the whole loop on the bundled recording, warm-up + repeats."""
    from ar_relight.core.recording import load_recording
    from ar_relight.pipeline import STAGES, Replay, ReplayOptions
    from ar_relight.sinks import VideoSink

    out_dir = Path(out_dir)
    rec = load_recording(recording)
    opts = ReplayOptions(max_frames=30 if quick else None)
    replay = Replay(rec, mesh, opts)
    runs = []
    with tempfile.TemporaryDirectory(prefix="ar-relight-bench-") as tmp:
        for k in range(1 + (1 if quick else max(repeats, 1))):
            with VideoSink(Path(tmp) / "composite.mp4", replay.fps, replay.size) as sink:
                t0 = time.perf_counter()
                result = replay.run(sink)
                wall = time.perf_counter() - t0
            if k:  # the first run warms up (kernels load, buffers fault in)
                runs.append((result, wall))
    rows = []
    fps = [r.summary["fps"] for r, _ in runs]
    stage_rows = {s: [] for s in (*STAGES, "frame")}
    latencies, full = [], []
    for r, _ in runs:
        shown = [x for x in r.rows if "timings_ms" in x]
        for s in STAGES:
            stage_rows[s] += [x["timings_ms"][s] for x in shown if s in x["timings_ms"]]
        walls = np.diff([0.0] + [x["wall_s"] for x in shown])
        stage_rows["frame"] += (walls * 1e3).tolist()
        changes = [ev for ev in r.lighting
                   if ev.get("latency_ms") is not None and ev["version"] > 1]
        latencies += [ev["latency_ms"] for ev in changes]
        full += [ev["full_latency_ms"] for ev in changes
                 if ev.get("full_latency_ms") is not None]
    for s, vals in stage_rows.items():
        st = _stats(vals)
        rows.append({"stage": s, "median_ms": st["median"], "p95_ms": st["p95"]})
    lat = _stats(latencies)
    rows.append({"stage": "lighting change (sequence available → first frame using it)",
                 "median_ms": lat["median"], "p95_ms": lat["p95"]})
    lat = _stats(full)
    rows.append({"stage": "lighting change (sequence available → first frame at full "
                          "accuracy)", "median_ms": lat["median"], "p95_ms": lat["p95"]})
    last = runs[-1][0]
    meta = {"machine": machine(), "recording": str(rec.root), "mesh": mesh,
            "vertices": len(replay.vertices), "size": list(replay.size),
            "frames": last.summary["frames"], "runs": len(runs),
            "fps_median": float(np.median(fps)), "fps_min": float(np.min(fps)),
            "options": {k: v for k, v in vars(opts).items() if k != "keep_frames"},
            "lighting": last.lighting, "setup_s": replay.setup_s}
    notes = [f"Whole loop: {np.median(fps):.1f} fps median over {len(runs)} runs "
             f"(min {np.min(fps):.1f}) at {replay.size[0]}x{replay.size[1]}, "
             f"{len(replay.vertices):,} vertices; setup {replay.setup_s:.1f} s (once)."]
    columns = [("stage", "stage", "{}"), ("median ms", "median_ms", "{:.2f}"),
               ("p95 ms", "p95_ms", "{:.2f}")]
    return write_report(out_dir, "replay", finite_json(rows), columns, finite_json(meta), notes)

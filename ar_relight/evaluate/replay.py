"""A finished replay against its recording's truth: what the stand-in world knows
(``truth/``; the pipeline itself never reads it).

The rendered pose of every frame is compared with the true pose and, on the frames the world
re-rendered with the object really present, the composite over the object's and the shadow's
pixels (``evaluate.errors``). ``ar-relight replay`` and the benchmarks call :func:`evaluate`.
"""


import numpy as np

from ar_relight.core.atomic import finite_json
from ar_relight.evaluate.errors import composite_rows, pooled, summarise, truth_noise
from ar_relight.evaluate.frames import (
    decode_frames,
    load_truth_frames,
    read_truth,
    true_response_table,
)
from ar_relight.evaluate.pose import pose_errors
from ar_relight.evaluate.report import report_truth


def shown_state(result, recording, truth):
    """{frame: the lighting state (index) whose map the replay showed on it}, from its rows'
    lighting versions and the worker's events (a version's sequence's state)."""
    names = [s["name"] for s in truth.get("lighting_states", [])]
    by_id = {p["id"]: p["state"] for p in truth.get("probe_sequences", [])}
    version_state = {}
    for ev in result.lighting:
        state = by_id.get(ev.get("sequence"))
        if state in names:
            for v in ev.get("versions", []):
                version_state[v["version"]] = names.index(state)
    return {r["frame"]: version_state.get(r.get("lighting_version"))
            for r in result.rows if r.get("lighting_version")}


def within_latency(result, recording, truth, tframes):
    """Truth frames on which the replay still showed another light than theirs (or none):
    the measured latency of a change, which no figure of the composite's accuracy should
    count; they are listed (``within_latency``) and left out of the scores."""
    shown = shown_state(result, recording, truth)
    out = set()
    for tf in tframes:
        state = tf.state if tf.state is not None else truth["frame_state"][tf.frame]
        if shown.get(tf.frame) != state:
            out.add(tf.frame)
    return out


# A followed step's scale, relative to the truth's, may differ from that before the step by the
# recovered response's shape between the table's two levels: each level is held to 2 %
# (capture.response's target), so two differ by at most 4 %.
FOLLOWED_WITHIN = 0.04


def scale_follow(result, truth, fps, tolerance=0.02, hold_s=0.5):
    """How the camera scale followed each of the AR camera's exposure steps the truth lists,
    or None without any. Per frame the estimate over the truth's scale (``rel``); per step its
    median over the half second before (``before``) and from 1 to 1.5 s after (``settled``):
    the step was followed when ``settled / before`` is within ``FOLLOWED_WITHIN`` of 1 on
    every channel, and ``recovery_s`` is the time until ``rel`` is within ``tolerance`` of
    ``settled`` on every channel and stays so for ``hold_s`` (None: not followed). Also the
    median |rel - 1| per channel over all frames with an estimate (which includes the
    recovered responses' own scale errors, which the estimate is right to take in)."""
    true = truth.get("camera_scale")
    if not true:
        return None
    est = {r["frame"]: np.array([r.get(f"camera_scale_{c}") for c in "rgb"], float)
           for r in result.rows if r.get("camera_scale_r") is not None}
    rel = {i: v / np.asarray(true[i], float) for i, v in est.items() if i < len(true)}
    out = {"median_abs_error_rgb": (np.median(np.abs(np.stack(list(rel.values())) - 1), axis=0)
                                    .tolist() if rel else None), "steps": []}

    def median(frames):
        got = [rel[i] for i in frames if i in rel]
        return np.median(np.stack(got), axis=0) if got else None

    n_hold = max(round(hold_s * fps), 1)
    for step in truth.get("ar_exposure_steps", []):
        f0 = int(step["frame"])
        entry = {"frame": f0, "factor": step["factor"], "announced": step["announced"],
                 "recovery_s": None, "settled_over_before": None}
        before = median(range(f0 - round(0.5 * fps), f0))
        settled = median(range(f0 + round(fps), f0 + round(1.5 * fps)))
        if before is not None and settled is not None:
            entry["settled_over_before"] = (settled / before).tolist()
            if np.all(np.abs(settled / before - 1) <= FOLLOWED_WITHIN):
                frames = sorted(i for i in rel if i >= f0)
                ok = {i for i in frames if np.all(np.abs(rel[i] / settled - 1) <= tolerance)}
                for i in frames:
                    if i in ok and all(j in ok for j in frames if i <= j < i + n_hold):
                        entry["recovery_s"] = (i - f0) / fps
                        break
        out["steps"].append(entry)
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
    frames = decode_frames(rec.ar_video, set(result.kept))
    late = within_latency(result, rec, truth, tframes)
    if late:
        ev["within_latency"] = sorted(late)
    rows = composite_rows([tf for tf in tframes if tf.frame not in late], result.kept,
                          frames, rec, table)
    ev["composites"] = rows
    ev["summary"] = summarise(rows)
    ev["pooled"] = pooled(rows)
    follow = scale_follow(result, truth, replay.fps)
    if follow is not None:
        ev["camera_scale"] = follow
    ev["truth_noise"] = truth_noise(tframes)
    for key, value in ev["summary"].items():
        if key != "frames":
            ev[f"{key}_median"] = value
    result.truth_report = report_truth(tframes, rows, result.kept, frames, rec, table,
                                       ev["truth_noise"])
    return finite_json(ev)

"""A finished replay against its recording's truth: what the stand-in world knows
(``truth/``; the pipeline itself never reads it).

The rendered pose of every frame is compared with the true pose and, on the frames the world
re-rendered with the object really present, the composite over the object's and the shadow's
pixels (``evaluate.errors``). ``ar-relight replay`` and the benchmarks call :func:`evaluate`.
"""

import math

import numpy as np

from ar_relight.core.atomic import finite_json
from ar_relight.evaluate.errors import composite_rows, summarise, truth_noise
from ar_relight.evaluate.frames import (
    decode_frames,
    load_truth_frames,
    read_truth,
    true_response_table,
)
from ar_relight.evaluate.pose import pose_errors
from ar_relight.evaluate.report import report_truth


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
    frames = decode_frames(rec.ar_video, set(result.kept))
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

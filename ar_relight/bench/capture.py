"""``bench capture``: one probe sequence → environment map, per stage, and its error.

Times the capture of each probe sequence of the bundled recording (12 views x 5 exposures
at 640 x 480 → 256 x 128) after a warm-up that builds the reprojection operator and compiles
the merge kernel; decoding the JPEG frames is timed apart (a live probe delivers frames in
memory). Accuracy against the recording's truth maps, brought to the same size by
area-weighted resampling: median relative error of luminance, total power and the brightest
source's power (luminance integrated over a 5 degree cone around the truth's brightest pixel).
Also each response-recovery method's time and error against the true curve.
"""

import json
import logging
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, repeat, summary, write_report
from ar_relight.capture import (
    WELL_EXPOSED,
    ProbeCapture,
    load_sequence,
    read_response,
    recover_response,
    response_path,
)
from ar_relight.capture.response import RESPONSE_METHODS
from ar_relight.core.calibration import read_calibration
from ar_relight.core.equirect import REC709_LUMINANCE, pixel_directions, pixel_solid_angles
from ar_relight.core.recording import load_recording
from ar_relight.envmap import downsample_area
from ar_relight.evaluate import capture_truth

log = logging.getLogger(__name__)

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "tabletop_default"
SOURCE_CONE_DEG = 5.0


def accuracy_against_truth(env, truth):
    """Errors of a captured map against a truth map (both (H, 2H, 3), same H).

    Returns
    -------
    dict with ``median_rel_error`` (median over pixels of |Y/Y_true - 1|),
    ``power_ratio`` (sum Y dOmega over the sphere, captured / true) and
    ``source_power_ratio`` (the same within 5 deg of the truth's brightest pixel).
    """
    h = env.shape[0]
    omega = pixel_solid_angles(h)
    y, yt = env @ REC709_LUMINANCE, truth @ REC709_LUMINANCE
    rel = np.abs(y / np.maximum(yt, 1e-12) - 1.0)
    d = pixel_directions(h)
    peak = d[np.unravel_index(np.argmax(yt), yt.shape)]
    cone = d @ peak >= np.cos(np.radians(SOURCE_CONE_DEG))
    return {"median_rel_error": float(np.median(rel)),
            "power_ratio": float((y * omega).sum() / (yt * omega).sum()),
            "source_power_ratio": float((y * omega)[cone].sum() / (yt * omega)[cone].sum())}


def _response_rows(brackets, truth_csv):
    true = read_response(truth_csv).table
    z = np.arange(256)
    well = (z >= WELL_EXPOSED[0]) & (z <= WELL_EXPOSED[1])
    rows = []
    for method in RESPONSE_METHODS:
        t0 = time.perf_counter()
        r = recover_response(brackets, method)
        secs = time.perf_counter() - t0
        rel = np.abs(r.table[well] / true[well] - 1.0)
        rows.append({"method": method, "seconds": secs, "max_rel": float(rel.max()),
                     "median_rel": float(np.median(rel)),
                     "monotonic_fixes": r.info["monotonic_fixes"]})
    return rows


def run(out_dir, repeats=20, quick=False, recording=RECORDING):
    rec = load_recording(recording)
    truth = json.loads((rec.truth / "truth.json").read_text())
    states = {s["id"]: s["state"] for s in truth["probe_sequences"]}
    calib = read_calibration(rec.probe_calibration)
    response_file = response_path(rec.probe_calibration)
    sequences = rec.probe_sequences[:1] if quick else rec.probe_sequences
    repeats = 1 if quick else max(repeats, 20)
    rows = []
    brackets0 = None
    for seq in sequences:
        dec_s, brackets = repeat(lambda s=seq: load_sequence(s), 1 if quick else 5)
        brackets0 = brackets0 or brackets
        response = (read_response(response_file) if response_file.is_file()
                    else recover_response(brackets))
        cap = ProbeCapture(calib, response, height=128)
        stages = []

        def once(cap=cap, brackets=brackets, stages=stages):
            res = cap.capture(brackets)
            stages.append(res.timings_ms)
            return res

        t0 = time.perf_counter()
        once()  # warm-up: builds the operator, compiles the kernel
        warm_s = time.perf_counter() - t0
        stages.clear()
        secs, res = repeat(once, repeats, warmup=0)
        true_env = downsample_area(capture_truth(rec, truth, states[seq.id]), 128)
        acc = accuracy_against_truth(res.env, true_env)
        med = {k: float(np.median([s[k] for s in stages])) for k in stages[0]}
        s = summary(secs)
        rows.append({"sequence": seq.id, "state": states[seq.id],
                     "decode_ms": 1e3 * float(np.median(dec_s)),
                     "consistency_ms": med["consistency_ms"], "merge_ms": med["merge_ms"],
                     "reproject_blend_ms": med["reproject_blend_ms"],
                     "median_ms": 1e3 * s["median_s"], "p95_ms": 1e3 * s["p95_s"],
                     "runs": s["runs"], "warmup_s": warm_s, **acc,
                     "power_error": acc["power_ratio"] - 1,
                     "source_power_error": acc["source_power_ratio"] - 1,
                     "rejected_frames": len(res.stats["rejected_frames"])})
    resp_rows = [] if quick else _response_rows(brackets0, rec.truth / "response_probe.csv")
    notes = ["Stages in ms (medians): consistency = motion check, merge = response lookup, "
             "weighted sum and 2x2 box average in one pass, reproject+blend = one sparse "
             "product (inverse mapping, feathering and hole filling baked in). Total excludes "
             "JPEG decoding (shown apart) and the one-off operator build (warm-up).", ""]
    if resp_rows:
        notes += ["Response recovery from seq_000 against the true curve over levels "
                  f"{WELL_EXPOSED[0]}..{WELL_EXPOSED[1]}:", "",
                  "| method | seconds | max rel. error | median rel. error | levels fixed |",
                  "|---|---|---|---|---|"]
        notes += [f"| {r['method']} | {r['seconds']:.2f} | {r['max_rel']:.2%} | "
                  f"{r['median_rel']:.2%} | {r['monotonic_fixes']} |" for r in resp_rows]
    columns = [("sequence", "sequence", "{}"), ("decode ms", "decode_ms", "{:.0f}"),
               ("consistency ms", "consistency_ms", "{:.1f}"), ("merge ms", "merge_ms", "{:.1f}"),
               ("reproject+blend ms", "reproject_blend_ms", "{:.1f}"),
               ("total median ms", "median_ms", "{:.1f}"), ("total p95 ms", "p95_ms", "{:.1f}"),
               ("median rel. error", "median_rel_error", "{:.2%}"),
               ("total power error", "power_error", "{:+.2%}"),
               ("brightest source power error", "source_power_error", "{:+.2%}")]
    meta = {"machine": machine(), "repeats": repeats, "map": "256x128",
            "response_methods": resp_rows}
    return write_report(Path(out_dir), "capture", rows, columns, meta, notes)

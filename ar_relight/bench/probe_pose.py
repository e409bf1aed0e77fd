"""``bench probe-pose``: the probe located from the board in its own views, error and time.

Two kinds of cases. The bundled recordings' probe sequences, located as a session does (the
first sequence's frames read from their files and searched for the board), against the
position the world rendered them from (the truth's ``probe_at_m``). And probes of this
benchmark's own: the stand-in world's probe camera (true lens, its sensor's response and
noise) on its rig at seeded positions 5-30 cm from the board's centre and 5-30 cm above the
table, a uniform sky lighting the table; the last turned 3° about +Z against the board. The
error is the distance to the truth, the rig's turn against what was made; the time is one
location (decode included for the recordings), median and p95 after a warm-up.
"""

import json
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, repeat, summary, write_report
from ar_relight.core.calibration import read_calibration
from ar_relight.core.recording import load_recording
from ar_relight.tracking.probe_pose import locate_in_sequence, locate_probe

RECORDINGS = Path(__file__).resolve().parents[2] / "recordings"
SEED = 2029
TURN_DEG = 3.0


def _row(case, loc, truth_m, turn_deg, secs):
    e = loc.position_m - np.asarray(truth_m, float)
    s = summary(secs)
    return {"case": case, "views": f"{len(loc.views)} of {loc.n_views}",
            "points": "+".join(str(v.n_points) for v in loc.views),
            "error_mm": 1e3 * float(np.linalg.norm(e)),
            "sigma_mm": 1e3 * float(loc.sigma_m.max()),
            "mahalanobis": float(np.sqrt(e @ np.linalg.inv(loc.cov_m2) @ e)),
            "rig_turn_error_deg": abs(loc.rotation_offset_deg - turn_deg),
            "median_ms": 1e3 * s["median_s"], "p95_ms": 1e3 * s["p95_s"], "runs": s["runs"]}


def _recording_rows(repeats, quick):
    rows = []
    for name in ("tabletop_default", "tabletop_cup"):
        rec = load_recording(RECORDINGS / name)
        truth = json.loads((rec.truth / "truth.json").read_text())
        cal = read_calibration(rec.probe_calibration)
        for seq in rec.probe_sequences[:1] if quick else rec.probe_sequences:
            secs, (loc, why) = repeat(
                lambda s=seq, b=rec.board, c=cal: locate_in_sequence(s, b, c), repeats)
            if loc is None:
                rows.append({"case": f"{name} {seq.id}", "views": why})
                continue
            rows.append(_row(f"{name} {seq.id}", loc, truth["probe_at_m"], 0.0, secs))
    return rows


def _own_rows(repeats, quick):
    from ar_relight.world.config import WorldConfig
    from ar_relight.world.probe import bracketed_views
    from ar_relight.world.tabletop import TableTop

    c = WorldConfig()
    cal = c.probe_camera.calibration()
    env = np.full((32, 64, 3), 30.0, np.float32)
    table = TableTop(c.board, c, env)
    rng = np.random.default_rng(SEED)
    bw, bh = c.board.size_m
    n = 2 if quick else 8
    rows = []
    for k in range(n):
        r, z, a = rng.uniform(0.05, 0.30), rng.uniform(0.05, 0.30), rng.uniform(0, 2 * np.pi)
        eye = np.array([bw / 2 + r * np.cos(a), -bh / 2 + r * np.sin(a), z])
        turn = TURN_DEG if k == n - 1 else 0.0
        views = list(bracketed_views(c, table, env, eye, rng, turn))
        secs, (loc, why) = repeat(lambda v=views: locate_probe(v, c.board, cal), repeats)
        case = (f"own: {100 * r:.0f} cm from the board's centre, {100 * z:.0f} cm up"
                + (f", rig turned {turn:g}°" if turn else ""))
        rows.append({"case": case, "views": why} if loc is None
                    else _row(case, loc, eye, turn, secs))
    return rows


def run(out_dir, repeats=5, quick=False):
    repeats = 1 if quick else max(repeats, 5)
    rows = _recording_rows(repeats, quick) + _own_rows(repeats, quick)
    columns = [("case", "case", "{}"), ("views with the board", "views", "{}"),
               ("points", "points", "{}"), ("error mm", "error_mm", "{:.2f}"),
               ("stated sigma mm (largest axis)", "sigma_mm", "{:.2f}"),
               ("error / sigma (Mahalanobis)", "mahalanobis", "{:.2f}"),
               ("rig turn error deg", "rig_turn_error_deg", "{:.3f}"),
               ("locate median ms", "median_ms", "{:.0f}"), ("p95 ms", "p95_ms", "{:.0f}")]
    notes = ["Targets: within 10 mm and 1° of the truth. Mahalanobis: the error under the "
             "stated covariance (3 degrees of freedom: 1.6 typical, 3.7 at 99.9 %). Recording "
             "times include reading the sequence's 60 JPEG frames."]
    meta = {"machine": machine(), "repeats": repeats, "seed": SEED}
    return write_report(Path(out_dir), "probe-pose", rows, columns, meta, notes)

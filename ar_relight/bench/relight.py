"""``bench relight``: lighting-change latency on the 20,000-vertex demo object.

From an environment map in memory (256 x 128, as capture delivers it) to vertex colours
ready, over a sequence of distinct lighting changes (the stand-in world's two states, each
change turned about +Z by a random azimuth and scaled per channel, seeded), median and p95
per stage: resampling to the integration's grid, texel integration, Haar, per-vertex dot
products; the total is the fused integration + Haar pass the pipeline uses, timed on its own
pass over the same changes. The peers (SH PRT, Ng 2003) run on the same changes in the same
run, and every method's error against ground truth is given next to its time.
"""

import logging
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.accuracy import RECORDING, SAMPLE_VERTICES, SEED, Case, relative_rms
from ar_relight.bench.timing import machine, write_report
from ar_relight.envmap import downsample_area, read_envmap
from ar_relight.relight.truth import ground_truth

log = logging.getLogger(__name__)

CHANGES = 60
PAPER = (("G=32, 64x64, two charts", {"grid": 32, "sources": 0}),
         ("G=32, 64x64, two charts + 16 sources", {"grid": 32, "sources": 16}))
PEERS = (("sh", "order 8", {"order": 8}), ("ng2003", "k=100", {"k": 100}),
         ("ng2003", "k=500", {"k": 500}))


def lighting_changes(count, seed=SEED, height=128):
    """``count`` distinct maps (H, 2H, 3) float32 from the world's two lighting states."""
    truth = RECORDING / "truth"
    states = [downsample_area(read_envmap(truth / f"env_lamp_{s}.exr"), height)
              for s in ("left", "right")]
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        env = np.roll(states[i % 2], int(rng.integers(0, 2 * height)), axis=1)
        out.append((env * rng.uniform(0.8, 1.25, 3)).astype(np.float32))
    return out


def _stats(ms):
    ms = np.asarray(ms)
    return float(np.median(ms)), float(np.percentile(ms, 95))


def _paper_row(case, label, params, envs, truth):
    paper = case.relighter("paper", label, params)
    lit = paper.lighting(envs[0])
    lit = paper.lighting(envs[0], stages=True)  # both paths compiled and warm
    rad = paper.shade(lit)
    stages = {k: [] for k in ("sources", "resample", "integrate", "haar", "shade")}
    totals, fused = [], []
    for env in envs[1:]:  # the stages apart
        lit = paper.lighting(env, stages=True)
        t0 = time.perf_counter()
        paper.shade(lit, out=rad)
        stages["shade"].append((time.perf_counter() - t0) * 1e3)
        for k in ("sources", "resample", "integrate", "haar"):
            stages[k].append(lit.timings_ms.get(k, 0.0))
    err = None
    for i, env in enumerate(envs[1:]):  # end to end, as the pipeline runs it
        t0 = time.perf_counter()
        lit = paper.lighting(env)
        paper.shade(lit, out=rad)
        totals.append((time.perf_counter() - t0) * 1e3)
        fused.append(lit.timings_ms["integrate+haar"])
        if i == 0:
            err = relative_rms(rad[case.rows], truth)
    row = {"method": "paper", "setting": label, "rel_rms_error": err, "changes": len(totals)}
    for k, v in stages.items():
        row[f"{k}_median_ms"], row[f"{k}_p95_ms"] = _stats(v)
    row["integrate+haar_median_ms"], row["integrate+haar_p95_ms"] = _stats(fused)
    row["total_median_ms"], row["total_p95_ms"] = _stats(totals)
    return row


def run(out_dir, quick=False, changes=CHANGES, mesh="torus_knot"):
    out_dir = Path(out_dir)
    if quick:
        mesh, changes = "sphere_cluster", 5
    case = Case(mesh, quick=False)
    envs = lighting_changes(changes + 1)  # the first one warms up
    m = case.mesh
    truth_env = envs[1]
    truth = ground_truth(m.vertices, m.faces, m.normals, m.albedo, truth_env, rows=case.rows)

    rows = [_paper_row(case, label, params, envs, truth) for label, params in PAPER]
    for method, label, params in PEERS:
        r = case.relighter(method, label, params)
        r.shade(r.lighting(envs[0]))
        light_ms, shade_ms, total = [], [], []
        for i, env in enumerate(envs[1:]):
            t0 = time.perf_counter()
            lt = r.lighting(env)
            t1 = time.perf_counter()
            out = r.shade(lt)
            t2 = time.perf_counter()
            light_ms.append((t1 - t0) * 1e3)
            shade_ms.append((t2 - t1) * 1e3)
            total.append((t2 - t0) * 1e3)
            if i == 0:
                err = relative_rms(out[case.rows], truth)
        row = {"method": method, "setting": label, "rel_rms_error": err, "changes": changes}
        row["integrate_median_ms"], row["integrate_p95_ms"] = _stats(light_ms)
        row["shade_median_ms"], row["shade_p95_ms"] = _stats(shade_ms)
        row["total_median_ms"], row["total_p95_ms"] = _stats(total)
        rows.append(row)

    cols = [("method", "method", "{}"), ("setting", "setting", "{}"),
            ("split sources ms (med / p95)", "sources", "{}"),
            ("resample", "resample", "{}"),
            ("integrate", "integrate", "{}"), ("Haar", "haar", "{}"),
            ("dot products", "shade", "{}"), ("integrate+Haar fused", "integrate+haar", "{}"),
            ("total median ms", "total_median_ms", "{:.1f}"),
            ("total p95 ms", "total_p95_ms", "{:.1f}"),
            ("rel. RMS error", "rel_rms_error", "{:.4f}")]
    for r in rows:
        for k in ("sources", "resample", "integrate", "haar", "shade", "integrate+haar"):
            if f"{k}_median_ms" in r:
                r[k] = f"{r[f'{k}_median_ms']:.1f} / {r[f'{k}_p95_ms']:.1f}"
    notes = [f"{mesh} ({len(m.vertices):,} vertices), {changes} lighting changes after one "
             f"warm-up; error on {SAMPLE_VERTICES} vertices against Embree ground truth for "
             "the first change. Stages timed on a separate pass (integration and Haar as two "
             "passes); the total is the pipeline's fused pass. Peers: 'integrate' is their "
             "lighting projection, 'dot products' their shading."]
    meta = {"machine": machine(), "mesh": mesh, "vertices": len(m.vertices),
            "changes": changes}
    return write_report(out_dir, "relight", rows, cols, meta, notes)

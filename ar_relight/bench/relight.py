"""``bench relight``: lighting-change latency on the 20,000-vertex demo object.

From an environment map in memory (256 x 128, as capture delivers it) to vertex colours
ready, over a sequence of distinct lighting changes (the stand-in world's two states, each
change turned about +Z by a random azimuth and scaled per channel, seeded), median and p95
per stage: preparing the map (check and scale, split-off sources, resampling to the
integration's grid: once per change, shared by both versions and the shadow), texel
integration, Haar, per-vertex dot products, the split-off sources' shading; the total is the
pipeline's own path (prepare, one fused integration + Haar pass, shade), timed on its own
pass over the same changes. The paper's method is given in both of its versions ("coarse":
the coarsest Haar levels, the first frame after a change; "full") and as the progressive
rebuild the lighting worker runs (prepare once, coarse then full). The peers (SH PRT, Ng 2003)
run on the same changes in the same run, and every row's error against ground truth is given
next to its time. BLAS is held to one thread, as the pipeline holds it.
"""

import logging
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.accuracy import RECORDING, SAMPLE_VERTICES, SEED, Case, relative_rms
from ar_relight.bench.timing import machine, write_report
from ar_relight.envmap import downsample_area, read_envmap
from ar_relight.evaluate.vertex_truth import ground_truth

log = logging.getLogger(__name__)

CHANGES = 60
PAPER = (("G=32, 64x64, two charts", {"grid": 32, "sources": 0}),
         ("G=32, 64x64, two charts + 16 sources", {"grid": 32, "sources": 16}))
PEERS = (("sh", "order 8", {"order": 8}), ("ng2003", "k=100", {"k": 100}),
         ("ng2003", "k=500", {"k": 500}))
STAGES = ("prepare", "sources", "resample", "integrate", "haar", "integrate+haar", "shade",
          "shade sources")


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


def _ms(t0):
    return (time.perf_counter() - t0) * 1e3


def _stage_pass(paper, fidelity, envs):
    """Per stage, the ms of each change (integration and Haar as two passes)."""
    from ar_relight.lighting.prepare import prepare_map
    from ar_relight.relight.kernels import source_kernel
    from ar_relight.relight.paper import dot_products

    stages = {k: [] for k in STAGES}
    rad = np.empty((paper.transfer.n_vertices, 3), np.float32)
    coarse = paper.coarse_res if fidelity == "coarse" else None
    for env in envs:
        t = {}
        t0 = time.perf_counter()
        prep = prepare_map(env, paper.grid.env_height, paper.sources, timings=t)
        t["prepare"] = _ms(t0)
        lit = paper.lighting(prep, fidelity, stages=True)
        t.update(lit.timings_ms)
        t["resample"] += lit.timings_ms.get("resample coarse", 0.0)
        t0 = time.perf_counter()
        dot_products(paper.sorted, paper.rows, paper.weights, lit.coefficients, paper.order,
                     rad, coarse_res=coarse)
        t["shade"] = _ms(t0)
        if len(lit.source_dirs):
            t0 = time.perf_counter()
            source_kernel()(paper.frames, paper.bits, lit.source_dirs, lit.source_power,
                            paper.sorted.res, rad)
            t["shade sources"] = _ms(t0)
        for k in STAGES:
            stages[k].append(t.get(k, 0.0))
    return stages


def _paper_rows(case, label, params, envs, truth):
    """Rows of one setting of the paper's method: each fidelity, then the progressive rebuild
    (prepare once, coarse then full, as the lighting worker runs it)."""
    paper = case.relighter("paper", label, params)
    rad = np.empty((paper.transfer.n_vertices, 3), np.float32)
    for fidelity in paper.fidelities:  # every path compiled and warm
        paper.shade(paper.lighting(envs[0], fidelity, stages=True), out=rad)
        paper.shade(paper.lighting(envs[0], fidelity), out=rad)
    rows = []
    totals = {f: [] for f in (*paper.fidelities, "both")}
    first = {f: [] for f in paper.fidelities}
    errors = {}
    fused = {f: [] for f in paper.fidelities}
    for i, env in enumerate(envs[1:]):  # end to end, as the pipeline runs it
        t0 = time.perf_counter()
        prep = paper.prepare(env)
        prep_ms = _ms(t0)
        for fidelity in paper.fidelities:
            t1 = time.perf_counter()
            lit = paper.lighting(prep, fidelity)
            paper.shade(lit, out=rad)
            ms = _ms(t1)
            totals[fidelity].append(prep_ms + ms)
            first[fidelity].append(_ms(t0))
            fused[fidelity].append(lit.timings_ms["integrate+haar"])
            if i == 0:
                errors[fidelity] = relative_rms(rad[case.rows], truth)
        totals["both"].append(_ms(t0))
    for fidelity in paper.fidelities:
        stages = _stage_pass(paper, fidelity, envs[1:])
        row = {"method": "paper", "setting": label, "fidelity": fidelity,
               "rel_rms_error": errors[fidelity], "changes": len(envs) - 1}
        for k, v in stages.items():
            if any(v):
                row[f"{k}_median_ms"], row[f"{k}_p95_ms"] = _stats(v)
        row["integrate+haar_median_ms"], row["integrate+haar_p95_ms"] = _stats(fused[fidelity])
        row["total_median_ms"], row["total_p95_ms"] = _stats(totals[fidelity])
        rows.append(row)
    both = {"method": "paper", "setting": label, "fidelity": "coarse, then full",
            "rel_rms_error": errors["full"], "changes": len(envs) - 1}
    both["first_median_ms"], both["first_p95_ms"] = _stats(first["coarse"])
    both["total_median_ms"], both["total_p95_ms"] = _stats(totals["both"])
    rows.append(both)
    return rows


def run(out_dir, quick=False, changes=CHANGES, mesh="torus_knot"):
    from ar_relight.pipeline.threads import one_blas_thread

    out_dir = Path(out_dir)
    if quick:
        mesh, changes = "sphere_cluster", 5
    case = Case(mesh, quick=False)
    envs = lighting_changes(changes + 1)  # the first one warms up
    m = case.mesh
    truth_env = envs[1]
    truth = ground_truth(m.vertices, m.faces, m.normals, m.albedo, truth_env, rows=case.rows)

    with one_blas_thread():
        rows = [r for label, params in PAPER for r in _paper_rows(case, label, params, envs,
                                                                   truth)]
        rows += [_peer_row(case, method, label, params, envs, truth, changes)
                 for method, label, params in PEERS]

    cols = [("method", "method", "{}"), ("setting", "setting", "{}"),
            ("version", "fidelity", "{}"),
            ("prepare ms (med / p95)", "prepare", "{}"),
            ("of which sources", "sources", "{}"), ("resample", "resample", "{}"),
            ("integrate", "integrate", "{}"), ("Haar", "haar", "{}"),
            ("dot products", "shade", "{}"), ("sources shading", "shade sources", "{}"),
            ("integrate+Haar fused", "integrate+haar", "{}"),
            ("first version median / p95", "first", "{}"),
            ("total median ms", "total_median_ms", "{:.1f}"),
            ("total p95 ms", "total_p95_ms", "{:.1f}"),
            ("rel. RMS error", "rel_rms_error", "{:.4f}")]
    for r in rows:
        for k in (*STAGES, "first"):
            if f"{k}_median_ms" in r:
                r[k] = f"{r[f'{k}_median_ms']:.1f} / {r[f'{k}_p95_ms']:.1f}"
    notes = [f"{mesh} ({len(m.vertices):,} vertices), {changes} lighting changes after one "
             f"warm-up; error on {SAMPLE_VERTICES} vertices against Embree ground truth for "
             "the first change. Stages timed on a separate pass (integration and Haar as two "
             "passes); the total is the pipeline's path (prepare, the fused pass, shade). "
             "'coarse, then full': the lighting worker's rebuild, prepare once, then each "
             "version; 'first version' is when the coarse one is ready, the total when the "
             "full one is. Peers: 'integrate' is their lighting projection, 'dot products' "
             "their shading."]
    meta = {"machine": machine(), "mesh": mesh, "vertices": len(m.vertices),
            "changes": changes}
    return write_report(out_dir, "relight", rows, cols, meta, notes)


def _peer_row(case, method, label, params, envs, truth, changes):
    r = case.relighter(method, label, params)
    r.shade(r.lighting(envs[0]))
    light_ms, shade_ms, total = [], [], []
    err = None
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
    row = {"method": method, "setting": label, "fidelity": "full", "rel_rms_error": err,
           "changes": changes}
    row["integrate_median_ms"], row["integrate_p95_ms"] = _stats(light_ms)
    row["shade_median_ms"], row["shade_p95_ms"] = _stats(shade_ms)
    row["total_median_ms"], row["total_p95_ms"] = _stats(total)
    return row

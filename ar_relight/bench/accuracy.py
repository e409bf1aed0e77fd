"""``bench accuracy``: every relighting method over a sweep of its settings, error against
ground truth next to relight time.

For each demo object and environment map: the ground truth (``evaluate.vertex_truth``: one
Embree shadow ray per pixel of the full-resolution map, shared with nothing else) on a fixed
random sample of vertices, then each method's relative RMS error over those vertices (RGB,
``sqrt(sum |B - B_true|^2 / sum |B_true|^2)``) and its relight time (``lighting`` +
``shade``, warm-up then repeats, median and p95), precompute time and bytes per vertex.
Writes ``accuracy.csv``, ``accuracy.json``, ``accuracy.md`` and ``accuracy.png`` (error
against time, one curve per method, one panel per environment, for the largest object).

Environments: the stand-in world's two lighting states (the bundled recording's truth maps),
a stiff one made from the first (a sun 10^6 x the map's mean radiance, 0.25 degrees across,
30 degrees up), and every map in ``../shared/data/envmaps`` when present.
"""

import csv
import io
import logging
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, summary, write_report
from ar_relight.core.atomic import write_bytes, write_json, write_text
from ar_relight.core.equirect import pixel_directions, pixel_solid_angles
from ar_relight.envmap import read_envmap
from ar_relight.evaluate.vertex_truth import ground_truth, sample_vertices
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.precompute import precompute
from ar_relight.relight.exact import ExactRelighter
from ar_relight.relight.methods import make_relighter
from ar_relight.relight.ng2003 import NgPRT
from ar_relight.relight.paper import ONE_CHART_CAP_DEG
from ar_relight.relight.sh import SHPRT
from ar_relight.relight.worldvis import cube_visibility

log = logging.getLogger(__name__)

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "tabletop_default"
MESHES = ("sphere_cluster", "cup", "torus_knot")
SAMPLE_VERTICES = 256
SEED = 0
SUN_RATIO = 1e6
NEGATIVE_REL = 1e-6  # a vertex counts as negative below -1e-6 x the largest |radiance|


def with_sun(env, ratio=SUN_RATIO, elevation_deg=30.0, azimuth_deg=200.0, radius_deg=0.25):
    """The map with a small sun of radiance ``ratio`` x its mean radiance added (in the pixels
    whose centres fall in the disc, at least the one nearest its centre)."""
    env = env.copy()
    h = env.shape[0]
    el, az = np.radians(elevation_deg), np.radians(azimuth_deg)
    d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    dirs = pixel_directions(h)
    disc = dirs @ d >= np.cos(np.radians(radius_deg))
    if not disc.any():
        disc.flat[np.argmax(dirs.reshape(-1, 3) @ d)] = True
    omega = pixel_solid_angles(h)
    mean = float((env.mean(axis=2) * omega).sum() / omega.sum())
    env[disc] += np.float32(ratio * mean)
    return env


def one_bright_pixel(h, direction, power=1.0):
    """An (h, 2h) black map with one pixel of the given power (radiance x sr): the pixel whose
    centre is nearest ``direction``."""
    env = np.zeros((h, 2 * h, 3), np.float32)
    d = np.asarray(direction, np.float64)
    k = int(np.argmax(pixel_directions(h).reshape(-1, 3) @ (d / np.linalg.norm(d))))
    env.reshape(-1, 3)[k] = power / pixel_solid_angles(h).reshape(-1)[k]
    return env


def stiff_environments(h=128):
    """The stiff cases: one bright pixel at the zenith, on the horizon, on an octahedral seam
    (the fold x = 0 of the lower half), and a black map."""
    return {"pixel at zenith": one_bright_pixel(h, (0, 0, 1)),
            "pixel on horizon": one_bright_pixel(h, (0.6, 0.8, 0)),
            "pixel on seam": one_bright_pixel(h, (0, 0.7071, -0.7071)),
            "black": np.zeros((h, 2 * h, 3), np.float32)}


def environments(shared_data=None, quick=False):
    """{name: (H, 2H, 3) float32 map} in a fixed order."""
    truth = RECORDING / "truth"
    envs = {"lamp_left": read_envmap(truth / "env_lamp_left.exr")}
    if quick:
        return envs
    envs["lamp_right"] = read_envmap(truth / "env_lamp_right.exr")
    envs["lamp_left+sun1e6"] = with_sun(envs["lamp_left"])
    if shared_data is not None and (Path(shared_data) / "envmaps").is_dir():
        for p in sorted((Path(shared_data) / "envmaps").glob("*.hdr")):
            envs[p.stem] = read_envmap(p)
    envs.update(stiff_environments())
    return envs


def _configs(quick):
    """(method, label, params, family) for the sweep; family names the plot's curve."""
    if quick:
        return [("paper", "G=8", {"grid": 8, "sources": 0}, "paper"),
                ("paper", "G=8 + 16 sources", {"grid": 8, "sources": 16}, "paper + sources"),
                ("sh", "order 3", {"order": 3}, "sh"), ("ng2003", "k=50", {"k": 50}, "ng2003"),
                ("exact", "exact", {}, "exact")]
    # "paper": the paper's grid (with two charts); variants change one setting of G = 32.
    base = {"grid": 32, "sources": 0}
    out = [("paper", f"G={g}", {"grid": g, "sources": 0}, "paper") for g in (8, 16, 24, 32, 48)]
    out += [("paper", f"G={g} + 16 sources", {"grid": g, "sources": 16}, "paper + 16 sources")
            for g in (16, 24, 32)]
    out += [("paper", f"G=32 + {s} sources", {"grid": 32, "sources": s},
             "paper G=32 + sources") for s in (64, 256)]
    out += [("paper", "G=32 one chart", {**base, "charts": 1}, "paper, one chart"),
            ("paper", f"G=32 one chart, cap {ONE_CHART_CAP_DEG:.0f}°",
             {**base, "charts": 1, "cap_deg": ONE_CHART_CAP_DEG}, "paper, one chart")]
    out += [("paper", f"G=32 keep {k}", {**base, "keep": k}, "paper, kept coefficients")
            for k in (64, 256, 1024)]
    out += [("paper", "G=32 env 32 rows", {**base, "env_height": 32}, "paper, env 32"),
            ("paper", "G=32 2x2 sub-pixels", {**base, "subsamples": 2}, "paper, sub-pixels"),
            ("paper", "G=32 1 sub-pixel", {**base, "subsamples": 1}, "paper, sub-pixels")]
    out += [("paper", f"G=32 transfer top {k}", {**base, "transfer_topk": k},
             "paper, transfer top-k") for k in (64, 128)]
    out += [("sh", f"order {n}", {"order": n}, "sh") for n in range(2, 9)]
    out += [("ng2003", f"k={k}", {"k": k}, "ng2003") for k in (10, 50, 100, 200, 500)]
    out += [("exact", "exact", {}, "exact")]
    return out


class Case:
    """One mesh's precomputed data, shared by every configuration."""

    def __init__(self, name, quick):
        self.mesh = load_mesh(name)
        self.name = name
        result = precompute(self.mesh)  # the cached file keeps its own compute time
        self.transfer = {2: result.transfer}
        self.paper_precompute_s = float(result.stats["seconds"])
        self.rows = sample_vertices(len(self.mesh.vertices), SAMPLE_VERTICES, SEED)
        t0 = time.perf_counter()
        vis = cube_visibility(self.mesh)
        vis_s = time.perf_counter() - t0
        self.sh = SHPRT.precompute(self.mesh, order=4 if quick else 8, visibility=vis)
        self.ng = NgPRT.precompute(self.mesh, visibility=vis)
        self.sh.precompute_s += vis_s
        self.ng.precompute_s += vis_s
        self._relighters = {}

    def transfer_for(self, charts):
        if charts not in self.transfer:
            self.transfer[charts] = precompute(self.mesh, charts=charts).transfer
        return self.transfer[charts]

    def relighter(self, method, label, params):
        key = (method, label)
        if key in self._relighters:
            return self._relighters[key]
        p = dict(params)
        if method == "paper":
            tr = self.transfer_for(p.pop("charts", 2))
            if "transfer_topk" in p:
                tr = tr.truncated(p.pop("transfer_topk"))
            r = make_relighter("paper", self.mesh, tr, **p)
            r.precompute_s = self.paper_precompute_s
        elif method == "exact":
            r = ExactRelighter(self.transfer[2], self.mesh.normals, self.mesh.albedo,
                               rows=self.rows)
            r.precompute_s = self.paper_precompute_s
        else:  # the peers share one precompute per mesh, at its highest order
            r = make_relighter(method, self.mesh, prt=self.sh if method == "sh" else self.ng,
                               **p)
        self._relighters[key] = r
        return r

    def drop(self, method, label):
        self._relighters.pop((method, label), None)


def relative_rms(a, b):
    """sqrt(sum |a - b|^2 / sum |b|^2); against an all-black truth, the plain RMS of a."""
    den = np.sum(b.astype(np.float64) ** 2)
    num = np.sum((a.astype(np.float64) - b) ** 2)
    return float(np.sqrt(num / den)) if den > 0 else float(np.sqrt(num / max(a.size, 1)))


def _time(r, env, repeats):
    seconds, rad = [], None
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        rad = r.shade(r.lighting(env))
        if i:  # the first is the warm-up (compiles kernels, builds operators)
            seconds.append(time.perf_counter() - t0)
    return summary(seconds), rad


def run(out_dir, repeats=3, quick=False, shared_data=None, meshes=None):
    out_dir = Path(out_dir)
    envs = environments(shared_data, quick)
    meshes = meshes or (("sphere_cluster",) if quick else MESHES)
    configs = _configs(quick)
    rows = []
    exact_time = {}
    for mesh_name in meshes:
        case = Case(mesh_name, quick)
        m = case.mesh
        n = len(m.vertices)
        for env_name, env in envs.items():
            t0 = time.perf_counter()
            truth, st = ground_truth(m.vertices, m.faces, m.normals, m.albedo, env,
                                     rows=case.rows, return_stats=True)
            log.info("%s / %s: truth on %d vertices, %d rays, %.1f s", mesh_name, env_name,
                     len(case.rows), st["rays"], time.perf_counter() - t0)
            for method, label, params, family in configs:
                r = case.relighter(method, label, params)
                if method == "exact":
                    sub = r.relight(env)
                    # Shaded on the sample only; its full-mesh time is measured once per mesh.
                    if mesh_name not in exact_time:
                        full = ExactRelighter(case.transfer[2], m.normals, m.albedo)
                        t1 = time.perf_counter()
                        full.relight(env)
                        exact_time[mesh_name] = time.perf_counter() - t1
                    t = {"median_s": exact_time[mesh_name], "p95_s": exact_time[mesh_name]}
                else:
                    t, rad = _time(r, env, repeats)
                    sub = rad[case.rows]
                rows.append({
                    "mesh": mesh_name, "vertices": n, "env": env_name,
                    "env_size": f"{env.shape[1]}x{env.shape[0]}", "method": method,
                    "family": family, "setting": label,
                    "rel_rms_error": relative_rms(sub, truth),
                    # Below rounding: a black vertex's sum of +- products lands at +-1e-8.
                    "negative_vertices": int((sub < -NEGATIVE_REL * max(
                        float(np.abs(sub).max()), 1e-30)).any(axis=1).sum()),
                    "finite": bool(np.isfinite(sub).all()),
                    "median_ms": t["median_s"] * 1e3, "p95_ms": t["p95_s"] * 1e3,
                    "precompute_s": float(r.precompute_s),
                    "bytes_per_vertex": float(r.nbytes) / (len(case.rows) if method == "exact"
                                                           else n),
                    "state_mb": getattr(r, "state_bytes", 0) / 1e6,
                    "truth_rays": int(st["rays"])})
                log.info("%s %s %s %s: %.4f, %.1f ms", mesh_name, env_name, method, label,
                         rows[-1]["rel_rms_error"], rows[-1]["median_ms"])
        del case
    return _report(out_dir, rows, repeats, envs, quick)


def _report(out_dir, rows, repeats, envs, quick):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    write_text(out_dir / "accuracy.csv", buf.getvalue())
    big = rows[-1]["mesh"]
    _plot(out_dir / "accuracy.png", [r for r in rows if r["mesh"] == big], big)
    stiff = set(stiff_environments())
    table = _summary_rows([r for r in rows if r["env"] not in stiff])
    cols = [("mesh", "mesh", "{}"), ("method", "method", "{}"), ("setting", "setting", "{}"),
            ("median rel. RMS error", "err_median", "{:.4f}"),
            ("worst env. error", "err_max", "{:.4f}"), ("worst env.", "worst_env", "{}"),
            ("relight median ms", "median_ms", "{:.1f}"), ("p95 ms", "p95_ms", "{:.1f}"),
            ("precompute s", "precompute_s", "{:.1f}"),
            ("bytes/vertex", "bytes_per_vertex", "{:.0f}"),
            ("lighting state MB", "state_mb", "{:.0f}"),
            ("negative vertices (max)", "negative", "{}")]
    notes = [f"Relative RMS error of per-vertex RGB radiance against Embree ground truth on "
             f"{SAMPLE_VERTICES} vertices (seed {SEED}); median and worst over the "
             f"{len(envs)} environments ({', '.join(envs)}). Relight = lighting + shading, "
             f"median of {repeats} after a warm-up; exact: one run over the whole mesh. "
             "Full per-environment rows in accuracy.csv; plot in accuracy.png."]
    meta = {"machine": machine(), "repeats": repeats, "quick": quick,
            "environments": list(envs), "sample_vertices": SAMPLE_VERTICES, "seed": SEED}
    write_json(out_dir / "accuracy.json", {"benchmark": "accuracy", **meta, "rows": rows})
    text = write_report(out_dir, "accuracy_summary", table, cols, meta, notes)
    key = {"G=32", "G=32 + 16 sources", "exact", "order 8", "k=200", "k=500", "G=8"}
    hard = [r for r in rows if r["env"] in stiff and r["setting"] in key]
    if hard:
        text += "\n" + write_report(out_dir, "accuracy_stiff", hard, [
            ("mesh", "mesh", "{}"), ("environment", "env", "{}"), ("method", "method", "{}"),
            ("setting", "setting", "{}"), ("rel. RMS error", "rel_rms_error", "{:.4f}"),
            ("all finite", "finite", "{}"), ("negative vertices", "negative_vertices", "{}")],
            meta, ["Stiff cases: one pixel holding all the light (power 1 sr·radiance) at the "
                   "zenith, on the horizon, on the octahedral seam x = 0 below the equator; "
                   "a black map (its error column is the plain RMS of the output, 0 = black). "
                   "Negative: vertices below -1e-6 x the largest |radiance| (not rounding)."])
    return text


def _summary_rows(rows):
    out = {}
    for r in rows:
        out.setdefault((r["mesh"], r["method"], r["setting"]), []).append(r)
    table = []
    for (mesh, method, setting), rs in out.items():
        err = np.array([r["rel_rms_error"] for r in rs])
        table.append({"mesh": mesh, "method": method, "setting": setting,
                      "err_median": float(np.median(err)), "err_max": float(err.max()),
                      "worst_env": rs[int(err.argmax())]["env"],
                      "median_ms": float(np.median([r["median_ms"] for r in rs])),
                      "p95_ms": float(np.median([r["p95_ms"] for r in rs])),
                      "precompute_s": rs[0]["precompute_s"],
                      "bytes_per_vertex": rs[0]["bytes_per_vertex"],
                      "state_mb": rs[0]["state_mb"],
                      "negative": max(r["negative_vertices"] for r in rs)})
    return table


def _plot(path, rows, mesh):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = [e for e in dict.fromkeys(r["env"] for r in rows)  # log axes: not the black map
            if any(r["rel_rms_error"] > 0 for r in rows if r["env"] == e)]
    cols = min(3, len(envs))
    nrows = -(-len(envs) // cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(5 * cols, 4 * nrows), squeeze=False)
    for ax, env in zip(axes.flat, envs, strict=False):
        sub = [r for r in rows if r["env"] == env]
        for fam in dict.fromkeys(r["family"] for r in sub):
            # In sweep order (coarse to fine), not by time: timing noise must not fold a curve.
            pts = [(r["median_ms"], r["rel_rms_error"]) for r in sub if r["family"] == fam]
            x, y = zip(*pts, strict=True)
            ax.plot(x, y, "o-" if len(pts) > 1 else "s", label=fam, ms=4)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"{mesh} / {env}", fontsize=9)
        ax.set_xlabel("relight time (ms)")
        ax.set_ylabel("relative RMS error")
        ax.grid(True, which="both", alpha=0.3)
    for ax in list(axes.flat)[len(envs):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    write_bytes(path, buf.getvalue())

"""``bench precompute``: the paper's Table 1 on this machine, with the bare Embree loop."""

import logging
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, repeat, summary, write_report
from ar_relight.core.cpus import usable_cpus
from ar_relight.core.pool import map_with_state
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.precompute import precompute, vertex_chunks
from ar_relight.prt.visibility import EmbreeScene, origin_offset, ray_batch

log = logging.getLogger(__name__)

# The paper (Zhang, Guo, Wan 2014, Table 1): vertices, precompute seconds.
PAPER = {"Bunny": (502, 10.0), "Head": (15943, 180.0), "Venus": (19847, 220.0)}
SHARED_MESHES = ("bun_zipper_res4.ply", "bun_zipper_res3.ply", "teapot.obj", "nefertiti.obj")


def _bare_job(vertices, faces, normals, res, offset):
    """One process's state: its own Embree scene and the rays' inputs."""
    return {"scene": EmbreeScene(vertices, faces), "v": vertices, "n": normals, "res": res,
            "off": offset}


def _bare_chunk(b, rows):
    """Seconds of the occlusion call for the rays of vertices ``rows``."""
    o, d = ray_batch(b["v"][rows], b["n"][rows], b["res"], b["off"])
    t0 = time.perf_counter()
    b["scene"].occluded(o, d)
    return time.perf_counter() - t0


def bare_embree_seconds(mesh, res, workers):
    """Wall seconds of the bare occlusion calls for the same rays, on ``workers`` processes
    (this one when 1, as the precompute itself; ray generation is outside the timed part)."""
    n = len(mesh.vertices)
    chunks = vertex_chunks(n)
    args = (mesh.vertices, mesh.faces, mesh.normals, res, origin_offset(mesh.vertices))
    cast = sum(map_with_state(_bare_chunk, chunks, _bare_job, args, workers))
    return cast / workers


def run(out_dir, repeats=3, res=64, shared_data=None, quick=False):
    workers = usable_cpus()
    sources = ["sphere_cluster", "cup", "torus_knot"]
    if shared_data is not None and not quick:
        sources += [str(Path(shared_data) / "meshes" / m) for m in SHARED_MESHES
                    if (Path(shared_data) / "meshes" / m).is_file()]
    if quick:
        sources, repeats = ["sphere_cluster"], 1
    rows = []
    for src in sources:
        mesh = load_mesh(src, res=res)
        seconds, result = repeat(lambda m=mesh: precompute(m, res=res, use_cache=False,
                                                           out=Path(out_dir) / "transfer.npz"),
                                 repeats, warmup=1)
        st = result.stats
        row = {"mesh": mesh.name, "vertices": st["vertices"], "faces": st["faces"],
               **summary(seconds), "rays": st["rays"],
               "bytes_per_vertex": st["bytes_per_vertex"],
               "open_vertices": st["open_vertices"], "skipped": st.get("skipped")}
        row["rays_per_s"] = st["rays"] / row["median_s"] if st["rays"] else None
        if st["rays"]:
            bare = [bare_embree_seconds(mesh, res, workers) for _ in range(repeats)]
            row["bare_median_s"] = float(np.median(bare))
            row["bare_rays_per_s"] = st["rays"] / row["bare_median_s"]
            row["ratio_to_bare"] = row["rays_per_s"] / row["bare_rays_per_s"]
        rows.append(row)
        log.info("%s: %s", mesh.name, row)
    (Path(out_dir) / "transfer.npz").unlink(missing_ok=True)
    meta = {"res": res, "workers": workers, "repeats": repeats, "warmup": 1,
            "machine": machine(), "paper_table1": PAPER}
    columns = [("mesh", "mesh", "{}"), ("vertices", "vertices", "{:,}"), ("faces", "faces", "{:,}"),
               ("median s", "median_s", "{:.2f}"), ("p95 s", "p95_s", "{:.2f}"),
               ("rays/s", "rays_per_s", "{:.3g}"), ("bare Embree rays/s", "bare_rays_per_s",
                                                    "{:.3g}"),
               ("ours / bare", "ratio_to_bare", "{:.2f}"), ("bytes/vertex", "bytes_per_vertex",
                                                          "{:.0f}"),
               ("open vertices", "open_vertices", "{:,}")]
    notes = ["Paper (2014, KD-tree): Bunny 502 v 10 s; Head 15,943 v 180 s; Venus 19,847 v 220 s.",
             f"{res}x{res} rays per vertex, exact; {workers} processes; median of {repeats} "
             "runs after one warm-up."]
    return write_report(Path(out_dir), "precompute", rows, columns, meta, notes)

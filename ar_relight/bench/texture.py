"""``bench texture``: a textured object drawn per pixel against per vertex — error against an
exact truth, and the frame's render time side by side.

Cases. *Plane*: a 0.2 m square on the table, a 16×16 vertex grid, a 256² seeded texture with
detail at every scale, under uniform radiance from the upper hemisphere: an open plane leaves
each point at exactly albedo · L, so the truth is the texture itself, and the error is the
drawing's alone (rel RMS over the covered pixels, the gradient energy against the truth's).
*Duck* (``../shared/data/meshes/Duck.glb``, fitted to 12 cm; skipped without the shared
data): the render time only (its truth, a path-traced textured scene, is not built here).
Both are drawn at 640×480 with MSAA 4 through the bundled recording's AR lens, from eight
poses around the object at 0.45 m, 35° up; the time is one ``Renderer.render`` (draw,
resolve, read, warp), per vertex and per pixel in turn from each pose (interleaved, so the
machine's load falls on both alike), median and p95 over the poses and repeats after a
warm-up, and the per-change cost of the textured path (``TexturedSurface.shading``).
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, summary, write_report
from ar_relight.core.calibration import read_calibration
from ar_relight.core.mesh_frame import MeshImport
from ar_relight.core.recording import load_recording
from ar_relight.evaluate.detail import gradient_energy

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "tabletop_default"
SEED = 2037  # the filter was chosen on seed 2031 (DECISIONS.md): not this texture
L = 0.8  # the sky's radiance (the frame's units do not matter to the figures)


def _plane_glb(folder, n=16, size=256):
    import trimesh
    from PIL import Image

    rng = np.random.default_rng(SEED)
    tex = np.zeros((size, size, 3))
    for cells in (4, 16, 64, 256):  # detail at every scale
        block = rng.uniform(0, 1, (cells, cells, 3))
        tex += np.kron(block, np.ones((size // cells, size // cells, 1)))
    tex = (255 * tex / 4).astype(np.uint8)
    g = np.linspace(-0.1, 0.1, n)
    x, y = np.meshgrid(g, g)
    v = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    uv = (v[:, :2] + 0.1) / 0.2
    k = np.arange(n * n).reshape(n, n)[:-1, :-1].ravel()
    faces = np.r_[np.c_[k, k + 1, k + n + 1], np.c_[k, k + n + 1, k + n]]
    mesh = trimesh.Trimesh(v, faces, process=False, visual=trimesh.visual.TextureVisuals(
        uv=uv, image=Image.fromarray(tex)))
    path = Path(folder) / "plane.glb"
    mesh.export(path)
    return path


def _poses(centre, n=8, distance=0.45, elevation_deg=35.0):
    """World → camera (4, 4) of ``n`` cameras around ``centre`` looking at it."""
    from ar_relight.world.geometry import look_at

    e = np.radians(elevation_deg)
    return [look_at(centre + distance * np.array([np.cos(a) * np.cos(e),
                                                  np.sin(a) * np.cos(e), np.sin(e)]), centre)
            for a in np.linspace(0, 2 * np.pi, n, endpoint=False)]


def _plane_truth(out, T, K, dist, texture, sub=4):
    """The exact image (H, W, 3) of the plane at z = 0, x, y in [-0.1, 0.1] m through the
    lens (K, dist): each pixel the mean of L times the texel at ``sub`` × ``sub`` points of
    its square (what a camera's pixel averages), where the drawing covers the pixel whole."""
    import cv2

    inside = out.alpha > 0.999
    ys, xs = np.nonzero(inside)
    off = (np.arange(sub) + 0.5) / sub - 0.5
    ox, oy = np.meshgrid(off, off)
    px = (xs[:, None] + ox.ravel()).ravel()
    py = (ys[:, None] + oy.ravel()).ravel()
    pts = cv2.undistortPoints(np.c_[px, py].reshape(-1, 1, 2).astype(np.float64), K,
                              None if dist is None else np.asarray(dist, np.float64))
    rays = np.c_[pts.reshape(-1, 2), np.ones(len(px))].T
    R, t = T[:3, :3], T[:3, 3]
    eye = -R.T @ t
    d = R.T @ rays
    p = eye[:, None] + d * (-eye[2] / d[2])
    values = L * texture.sample(np.c_[(p[0] + 0.1) / 0.2, (p[1] + 0.1) / 0.2])
    truth = np.zeros_like(out.radiance)
    truth[ys, xs] = values.reshape(len(xs), sub * sub, 3).mean(axis=1)
    return truth, inside


def _renderers(mesh, radiance, K, dist, size):
    """Two renderers of ``mesh``: per vertex and per pixel, with their radiance set; and the
    per-change cost of the textured one (ms)."""
    from ar_relight.render.renderer import Renderer

    s = mesh.surface
    flat = Renderer(*size, K, dist, samples=4)
    flat.set_mesh(mesh.vertices, mesh.faces, False)
    flat.set_radiance(radiance)
    tex = Renderer(*size, K, dist, samples=4)
    tex.set_mesh(mesh.vertices[s.vertex], s.faces, False, s.uv, s.texture.image)
    t0 = time.perf_counter()
    shading = s.shading(radiance, mesh.albedo)
    change_ms = 1e3 * (time.perf_counter() - t0)
    tex.set_radiance(shading)
    return {"per vertex": flat, "per pixel": tex}, change_ms


def _errors(r, poses, K, dist, texture):
    """Worst rel RMS and least gradient energy ratio over ``poses`` against the plane's
    truth."""
    rel, energy = [], []
    for T in poses:
        out = r.render(T)
        want, inside = _plane_truth(out, T, K, dist, texture)
        rel.append(np.sqrt(np.mean((out.radiance - want)[inside] ** 2)
                           / np.mean(want[inside] ** 2)))
        ys, xs = np.nonzero(inside)
        box = np.zeros(inside.shape, bool)
        box[ys.min() + 2:ys.max() - 1, xs.min() + 2:xs.max() - 1] = True
        per_channel = [gradient_energy(out.radiance[..., c], want[..., c], box)
                       for c in range(3)]
        energy.append(sum(e[1] for e in per_channel) / sum(e[2] for e in per_channel))
    return 100 * float(np.max(rel)), float(np.min(energy))


def _case(name, mesh, radiance, K, dist, size, repeats, truth=False):
    """Rows per vertex and per pixel: both drawn from every pose in turn (interleaved, so
    that the machine's load falls on both alike), after a warm-up."""
    centre = (mesh.vertices.min(axis=0) + mesh.vertices.max(axis=0)) / 2
    poses = _poses(centre)
    renderers, change_ms = _renderers(mesh, radiance, K, dist, size)
    try:
        secs = {k: [] for k in renderers}
        for r in renderers.values():
            r.render(poses[0])  # warm-up
        for _ in range(repeats):
            for T in poses:
                for k, r in renderers.items():
                    t0 = time.perf_counter()
                    r.render(T)
                    secs[k].append(time.perf_counter() - t0)
        rows = []
        for k, r in renderers.items():
            st = summary(secs[k])
            row = {"case": name, "drawn": k, "median_ms": 1e3 * st["median_s"],
                   "p95_ms": 1e3 * st["p95_s"], "runs": st["runs"],
                   "change_ms": change_ms if k == "per pixel" else None}
            if truth:
                row["rel_rms_pct"], row["energy"] = _errors(r, poses, K, dist,
                                                            mesh.surface.texture)
            rows.append(row)
    finally:
        for r in renderers.values():
            r.release()
    rows[1]["ratio"] = rows[1]["median_ms"] / rows[0]["median_ms"]
    return rows


def run(out_dir, repeats=3, quick=False, shared_data=None):
    from ar_relight.prt.mesh import load_mesh

    repeats = 1 if quick else max(repeats, 3)
    rec = load_recording(RECORDING)
    cal = read_calibration(rec.ar_calibration)
    K, dist, size = cal.camera_matrix, cal.dist_coeffs, (cal.width, cal.height)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        plane = load_mesh(_plane_glb(tmp), importing=MeshImport(up="z", keep_origin=True))
    rows += _case("plane, 16x16 vertices, 256² texture", plane, plane.albedo * L, K, dist, size,
                  repeats, truth=True)
    duck = None if shared_data is None else Path(shared_data) / "meshes" / "Duck.glb"
    if duck is not None and duck.is_file() and not quick:
        m = load_mesh(duck, importing=MeshImport(fit_m=0.12))
        rows += _case(f"Duck, {len(m.vertices):,} vertices, 512² texture", m, m.albedo * L, K,
                      dist, size, repeats)
    columns = [("case", "case", "{}"), ("drawn", "drawn", "{}"),
               ("rel RMS % (worst pose)", "rel_rms_pct", "{:.2f}"),
               ("gradient energy / truth's (worst pose)", "energy", "{:.3f}"),
               ("render median ms", "median_ms", "{:.2f}"), ("p95 ms", "p95_ms", "{:.2f}"),
               ("× per vertex", "ratio", "{:.2f}"), ("per change ms", "change_ms", "{:.3f}")]
    notes = ["Truth: the plane's exact image (L times the texel under each pixel), over the "
             "pixels it covers whole. Render: 640×480, MSAA 4, eight poses at 0.45 m, 35° "
             "up; per change: the textured path's extra work when the lighting changes. "
             "Targets (textured object): rel RMS ≤ 6 %, gradient energy ≥ 0.9 of the truth's; "
             "frame time at most +25 %."]
    meta = {"machine": machine(), "repeats": repeats, "seed": SEED}
    return write_report(Path(out_dir), "texture", rows, columns, meta, notes)

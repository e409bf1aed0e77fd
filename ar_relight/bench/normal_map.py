"""``bench normal-map``: normal-mapped glTF objects with the normal map drawn and left out,
against Mitsuba's ``normalmap`` around the principled BSDF — error and time side by side.

Cases: a UV sphere (4 cm radius, 64 × 32 quads, its seam split) whose normal texture holds
ridges and dimples (up to 25° of tilt; 8 ridges around, 6 from pole to pole), a white base
colour texture, as a rough dielectric (metallic 0, roughness 0.5) and a metal (roughness
0.3); each a glTF file loaded and lit by the pipeline (``VirtualObject``: the paper's method,
no table, no bounce) under the bundled recording's two truth maps (no constant of the normal
mapping was chosen on them; it has none). The truth: the stand-in world's Mitsuba renderer
with the same textures, direct light (``max_depth`` 2), 1,024 spp × 2 seeds; and the same
sphere without its normal texture, to show how much of the error is the approximation
(``core.normal_map``) and how much the shading's own. View, scoring and timing as ``bench
gloss`` (320×240 pinhole, 0.3 m, 30° up; every pixel the object covers whole).
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.gloss import MAPS, RECORDING, SIZE, _camera, _scores, render_truth
from ar_relight.bench.timing import machine, summary, write_report
from ar_relight.core.recording import load_recording

CASES = (("bumpy dielectric", 0.0, 0.5), ("bumpy metal", 1.0, 0.3))
TILT_DEG = 25.0
RIDGES, DIMPLES = 8, 6


def _uv_sphere(radius=0.04, nu=64, nv=32):
    """(vertices (V, 3), faces (F, 3), uv (V, 2)) of a sphere, z up, u east from +x, v up
    from the south pole (core.base_colour's convention), its seam and poles duplicated."""
    u, v = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1))
    phi, theta = 2 * np.pi * u, np.pi * (1 - v)
    verts = radius * np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi),
                               np.cos(theta)], axis=-1).reshape(-1, 3)
    faces = []
    for i in range(nv):
        for j in range(nu):
            a, b = i * (nu + 1) + j, (i + 1) * (nu + 1) + j
            faces += [[a, a + 1, b + 1], [a, b + 1, b]]
    return verts, np.array(faces), np.c_[u.ravel(), v.ravel()]


def _normal_texture(h=128, w=256):
    """(h, w, 3) uint8: a height field's tangent-space normals (x along u, y along v up),
    ``(n + 1) / 2`` as glTF stores them; the steepest tilt ``TILT_DEG``."""
    v, u = np.meshgrid((np.arange(h)[::-1] + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    # h = sin(2π R u) + sin(2π D v) sin(2π D u): slopes per unit of u and v
    du = 2 * np.pi * RIDGES * np.cos(2 * np.pi * RIDGES * u) + 2 * np.pi * DIMPLES * np.sin(
        2 * np.pi * DIMPLES * v) * np.cos(2 * np.pi * DIMPLES * u)
    dv = 2 * np.pi * DIMPLES * np.cos(2 * np.pi * DIMPLES * v) * np.sin(2 * np.pi * DIMPLES * u)
    k = np.tan(np.radians(TILT_DEG)) / np.max(np.hypot(du, dv))
    n = np.stack([-k * du, -k * dv, np.ones_like(du)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    return np.round((n + 1) / 2 * 255).astype(np.uint8)


def _glb(folder, name, metallic, roughness):
    import trimesh
    from PIL import Image
    from trimesh.visual.material import PBRMaterial

    from ar_relight.core.mesh_frame import Y_UP_TO_Z_UP

    v, f, uv = _uv_sphere()
    m = trimesh.Trimesh(v, f, process=False)
    t = np.eye(4)
    t[:3, :3] = np.linalg.inv(np.asarray(Y_UP_TO_Z_UP, float))[:3, :3]  # Z up → Y up
    m.apply_transform(t)
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=PBRMaterial(
        baseColorTexture=Image.fromarray(np.full((4, 4, 3), 255, np.uint8)),
        baseColorFactor=[0.8, 0.8, 0.8, 1.0], metallicFactor=metallic,
        roughnessFactor=roughness, normalTexture=Image.fromarray(_normal_texture())))
    path = Path(folder) / f"{name.replace(' ', '_')}.glb"
    m.export(path)
    return path


def _ours(obj, env, cam, T, repeats):
    """(image, render seconds, new-map ms) of the object as the pipeline draws it."""
    from types import SimpleNamespace

    radiance, _ = obj.light(env, bounces=0)
    r = obj.renderer((cam.width, cam.height), SimpleNamespace(
        camera_matrix=cam.K, dist_coeffs=np.zeros(5)), 4)
    try:
        r.set_radiance(obj.render_radiance(radiance))
        pre = [obj.set_reflections(r, env) for _ in range(max(repeats, 3))]
        obj.set_view(r, T)
        out = r.render(T)
        secs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            r.render(T)
            secs.append(time.perf_counter() - t0)
        return out, secs, pre
    finally:
        r.release()


def _truth(world, env, board, obj, cam, T, spp, box, normal_map):
    from ar_relight.world.scene import WorldMesh

    s = obj.surface
    mesh = WorldMesh(obj.mesh.name, obj.vertices[s.vertex], s.faces, (0.8, 0.8, 0.8),
                     np.asarray(s.uv, np.float64), s.texture, obj.mesh.gloss,
                     obj.mesh.normal_map if normal_map else None)
    return render_truth(world, env, board, mesh, cam, T, spp, box)


def run(out_dir, repeats=5, quick=False):
    from dataclasses import replace

    from ar_relight.envmap import read_envmap
    from ar_relight.pipeline.virtual_object import VirtualObject
    from ar_relight.world.config import WorldConfig

    rec = load_recording(RECORDING)
    spp = 64 if quick else 1024
    cases = CASES[:1] if quick else CASES
    maps = MAPS[:1] if quick else MAPS
    world = replace(WorldConfig(), render_scale=1, max_depth=2)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, metallic, rough in cases:
            path = _glb(tmp, name, metallic, rough)
            objs = {k: VirtualObject(path, rec.board, shadow=False, bounces=0, normal_map=k)
                    for k in ("on", "off")}
            cam, T = _camera(objs["on"].centre_m)
            for m in maps:
                env = read_envmap(rec.truth / f"{m}.exr")
                drawn = {k: _ours(o, env, cam, T, repeats) for k, o in objs.items()}
                x0, y0, x1, y1 = drawn["on"][0].object_bbox
                box = (max(x0 - 2, 0), max(y0 - 2, 0), min(x1 + 2, SIZE[0]),
                       min(y1 + 2, SIZE[1]))
                inside = drawn["on"][0].alpha > 0.999
                truths = {k: _truth(world, env, rec.board, objs["on"], cam, T, spp, box,
                                    k == "on") for k in ("on", "off")}
                for truth_k, ours_k, label in (("on", "off", "normal map left out"),
                                               ("on", "on", "with the normal map"),
                                               ("off", "off", "no normal map, both")):
                    a, b = truths[truth_k]
                    img, secs, pre = drawn[ours_k]
                    st = summary(secs)
                    rows.append({"case": name, "map": m, "drawn": label,
                                 **_scores(img.radiance, (a + b) / 2, a, b, inside),
                                 "render_ms": 1e3 * st["median_s"], "p95_ms": 1e3 * st["p95_s"],
                                 "new_map_ms": float(np.median(pre)),
                                 "pixels": int(inside.sum())})
    columns = [("case", "case", "{}"), ("map", "map", "{}"), ("drawn", "drawn", "{}"),
               ("rel RMS %", "rel_rms_pct", "{:.2f}"), ("mean %", "mean_pct", "{:+.2f}"),
               ("R/G/B mean %", "rgb_pct", "{}"), ("truth noise %", "noise_pct", "{:.2f}"),
               ("render median ms", "render_ms", "{:.2f}"), ("p95 ms", "p95_ms", "{:.2f}"),
               ("new map ms", "new_map_ms", "{:.1f}"), ("pixels", "pixels", "{}")]
    notes = [f"Truth: Mitsuba's normalmap around the principled BSDF, direct light, {spp} spp "
             "× 2 seeds; 'no normal map, both': the sphere without its normal texture, ours "
             "and the truth's (the shading's own error); scored over every pixel the object "
             "covers whole."]
    meta = {"machine": machine(), "repeats": repeats, "spp": spp, "size": list(SIZE)}
    return write_report(Path(out_dir), "normal_map", rows, columns, meta, notes)

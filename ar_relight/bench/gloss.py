"""``bench gloss``: glossy glTF objects with and without the specular term against Mitsuba's
principled BSDF — error, highlight position and time side by side.

Cases: a sphere (4 cm radius, 2,562 vertices) of a glossy dielectric (roughness 0.3) and of a
metal (roughness 0.2), and the demo knot as a metal (roughness 0.2: its own occlusion is what
the specular occlusion is for), each a glTF file with a metallic-roughness material, loaded
and lit by the pipeline (``VirtualObject``: the paper's method, no table, no bounce) under
the bundled recording's two truth maps (``env_lamp_left``, ``env_lamp_right``: lamps and a
window; no constant of the specular term was chosen on them). The truth: the stand-in
world's Mitsuba renderer (``world.mitsuba_render``) with the principled BSDF of the same
factors, direct light only (``max_depth`` 2, as ours: no interreflection on the object), two
seeds whose difference gives its noise. For the spheres a second truth, by the file's own
definition: glTF's BRDF summed exactly over the map (``world.sphere_truth``; the principled
BSDF adds its lobes where glTF mixes them by the Fresnel term, so the two truths differ by a
model, and that difference is a row of its own). The view: 320×240 pinhole, 0.3 m from the
object, 30° up. Scored: every pixel the object covers whole (its edge pixels, a blend with the
background, left out), rel RMS and mean against the truth; the highlight, the brightest
pixel of a 3×3 box-filtered luminance, its distance from the truth's.

Time: ours, one ``Renderer.render`` per view (draw, resolve, read; no lens warp), median and
p95 after a warm-up, diffuse and glossy interleaved; a new map's cost
(``VirtualObject.set_reflections``: the sources split off, the rest prefiltered, the
sources' visibility from each vertex), median over the repeats after ``WARM_UP`` untimed.
For the dielectric, each lobe alone too (ours: its map black for the reflections, or no
diffuse light; the truth's: its specular 0, or its base colour black), to show where its gap
lies.
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, summary, write_report
from ar_relight.core.recording import load_recording

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "tabletop_default"
MAPS = ("env_lamp_left", "env_lamp_right")
# (name, shape, metallic, roughness, linear base colour)
CASES = (("dielectric sphere", "sphere", 0.0, 0.3, (0.70, 0.22, 0.12)),
         ("metal sphere", "sphere", 1.0, 0.2, (0.95, 0.64, 0.54)),
         ("metal knot", "knot", 1.0, 0.2, (0.91, 0.92, 0.92)))
SIZE = (320, 240)
F_PX = 400.0
WARM_UP = 3  # new maps given before the timed ones (the first ones were up to 3x slower)
GLTF_SUB = 2  # rays a pixel along each axis of the exact glTF truth (world.sphere_truth)


def _glb(folder, name, shape, metallic, roughness, base):
    """A glTF file of the case (Y up, as glTF has it)."""
    import trimesh
    from trimesh.visual.material import PBRMaterial

    from ar_relight.core.mesh_frame import Y_UP_TO_Z_UP
    from ar_relight.objects import demo_object

    if shape == "sphere":
        m = trimesh.creation.icosphere(4, radius=0.04)
    else:
        d = demo_object("torus_knot")
        m = trimesh.Trimesh(d.vertices, d.faces, process=False)
    t = np.eye(4)
    t[:3, :3] = np.linalg.inv(np.asarray(Y_UP_TO_Z_UP, float))[:3, :3]  # Z up → Y up
    m.apply_transform(t)
    m.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(
        baseColorFactor=[*base, 1.0], metallicFactor=metallic, roughnessFactor=roughness))
    path = Path(folder) / f"{name.replace(' ', '_')}.glb"
    m.export(path)
    return path


def _camera(centre):
    from dataclasses import replace

    from ar_relight.world.config import AR_CAMERA
    from ar_relight.world.geometry import look_at

    w, h = SIZE
    cam = replace(AR_CAMERA, width=w, height=h, fx=F_PX, fy=F_PX, cx=w / 2 - 0.5,
                  cy=h / 2 - 0.5, dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    e = np.radians(30.0)
    eye = centre + 0.3 * np.array([np.cos(0.4) * np.cos(e), np.sin(0.4) * np.cos(e), np.sin(e)])
    return cam, look_at(eye, centre)


def _highlight(img, mask):
    """(row, col) of the brightest pixel of the 3×3 box-filtered luminance inside ``mask``."""
    import cv2

    lum = img @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    lum = cv2.blur(lum.astype(np.float32), (3, 3))
    lum[~mask] = -np.inf
    return np.array(np.unravel_index(np.argmax(lum), lum.shape), float)


def _truth(world_config, env, board, obj, cam, T, spp, box, lobe=None):
    """Two Mitsuba renders (seeds 1, 2) of the object alone under ``env``, direct light, over
    ``box`` (x0, y0, x1, y1) pixels (the rest zero); ``lobe``: one lobe alone
    (``TabletopRenderer.set_object``)."""
    from ar_relight.world.scene import WorldMesh

    mesh = WorldMesh(obj.mesh.name, obj.vertices, obj.mesh.faces,
                     tuple(float(c) for c in obj.mesh.albedo[0]), gloss=obj.mesh.gloss)
    return render_truth(world_config, env, board, mesh, cam, T, spp, box, lobe)


def render_truth(world_config, env, board, mesh, cam, T, spp, box, lobe=None):
    """Two Mitsuba renders (seeds 1, 2) of the world mesh ``mesh`` alone at the origin (see
    :func:`_truth`)."""
    from ar_relight.world.mitsuba_render import TabletopRenderer

    r = TabletopRenderer(env, board, world_config)
    try:
        r.set_object(mesh, np.zeros(3), lobe=lobe)
        x0, y0, x1, y1 = box
        out = []
        for seed in (1, 2):
            img = np.zeros((cam.height, cam.width, 3), np.float32)
            img[y0:y1, x0:x1] = r.render(T, cam, seed, with_object=True, table=False,
                                         spp=spp, max_depth=2, crop=(x0, y0, x1 - x0, y1 - y0))
            out.append(img)
        return out
    finally:
        r.close()


def _ours(obj, env, cam, T, repeats):
    """(diffuse image, glossy image, their render seconds, prefilter ms) of the object."""
    from ar_relight.render.renderer import Renderer

    radiance, _ = obj.light(env, bounces=0)
    out, secs, pre = {}, {"diffuse": [], "glossy": []}, []
    rs = {}
    try:
        for k in ("diffuse", "glossy"):
            r = rs[k] = Renderer(cam.width, cam.height, cam.K, None, samples=4, roi=True)
            gloss = obj.gloss_inputs() if k == "glossy" else None
            r.set_mesh(obj.vertices, obj.mesh.faces, True, gloss=gloss)
            r.set_radiance(obj.render_radiance(radiance) if gloss is not None else radiance)
            if gloss is not None:
                for i in range(WARM_UP + max(repeats, 3)):
                    ms = obj.set_reflections(r, env)
                    if i >= WARM_UP:
                        pre.append(ms)
                obj.set_view(r, T)
            out[k] = r.render(T)
        for _ in range(repeats):
            for k, r in rs.items():
                t0 = time.perf_counter()
                r.render(T)
                secs[k].append(time.perf_counter() - t0)
    finally:
        for r in rs.values():
            r.release()
    return out, secs, pre


def _lobes(obj, env, cam, T):
    """Our dielectric's two lobes alone: (diffuse: its map black for the reflections,
    specular: no diffuse light)."""
    from ar_relight.render.renderer import Renderer

    radiance, _ = obj.light(env, bounces=0)
    with Renderer(cam.width, cam.height, cam.K, None, samples=4) as r:
        r.set_mesh(obj.vertices, obj.mesh.faces, True, gloss=obj.gloss_inputs())
        r.set_radiance(obj.render_radiance(radiance))
        obj.set_view(r, T)
        obj.set_reflections(r, np.zeros_like(env))
        diffuse = r.render(T).radiance
        r.set_radiance(np.zeros_like(radiance))
        obj.set_reflections(r, env)
        return {"diffuse lobe": diffuse, "specular lobe": r.render(T).radiance}


def _scores(img, truth, a, b, inside):
    """Rel RMS, mean and per-channel mean of ``img`` against ``truth`` over ``inside``; the
    truth's noise from its two seeds ``a``, ``b`` (0 for an exact truth: ``a`` None)."""
    t = truth[inside]
    rel = np.sqrt(np.mean((img[inside] - t) ** 2) / np.mean(t ** 2))
    noise = 0.0 if a is None else \
        np.sqrt(np.mean((a - b)[inside] ** 2) / 2 / np.mean(t ** 2)) / np.sqrt(2)
    chan = img[inside].mean(axis=0) / t.mean(axis=0) - 1.0
    return {"rel_rms_pct": 100 * float(rel), "mean_pct": 100 * float(img[inside].mean()
                                                                    / t.mean() - 1.0),
            "rgb_pct": "/".join(f"{100 * c:+.1f}" for c in chan),
            "noise_pct": 100 * float(noise)}


def _gltf_truth(obj, env, cam, T, material, box, sub):
    """The sphere's exact direct light by glTF's own BRDF (``world.sphere_truth``), over
    ``box``: the sphere's centre and radius from the loaded vertices."""
    from ar_relight.world.sphere_truth import sphere_image

    metallic, rough, base = material
    c = obj.centre_m
    radius = float(np.max(np.linalg.norm(obj.vertices - c, axis=1)))
    img, _ = sphere_image(env, c, radius, cam.K, T, SIZE, base, metallic, rough, box, sub=sub)
    return img


def run(out_dir, repeats=5, quick=False):
    from dataclasses import replace

    from ar_relight.envmap import read_envmap
    from ar_relight.pipeline.virtual_object import VirtualObject
    from ar_relight.world.config import WorldConfig

    rec = load_recording(RECORDING)
    spp = 64 if quick else 1024  # the truth sampler takes squares of powers of two
    cases = CASES[:1] if quick else CASES
    maps = MAPS[:1] if quick else MAPS
    world = replace(WorldConfig(), render_scale=1, max_depth=2)
    sub = 1 if quick else GLTF_SUB
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, shape, metallic, rough, base in cases:
            obj = VirtualObject(_glb(tmp, name, shape, metallic, rough, base), rec.board,
                                shadow=False, bounces=0)
            cam, T = _camera(obj.centre_m)
            for m in maps:
                env = read_envmap(rec.truth / f"{m}.exr")
                out, secs, pre = _ours(obj, env, cam, T, repeats)
                x0, y0, x1, y1 = out["glossy"].object_bbox
                box = (max(x0 - 2, 0), max(y0 - 2, 0), min(x1 + 2, SIZE[0]),
                       min(y1 + 2, SIZE[1]))
                a, b = _truth(world, env, rec.board, obj, cam, T, spp, box)
                truth = (a + b) / 2
                inside = out["glossy"].alpha > 0.999
                peak = _highlight(truth, inside)
                for k in ("diffuse", "glossy"):
                    img = out[k].radiance
                    st = summary(secs[k])
                    rows.append({"case": name, "map": m, "drawn": k, "truth": "principled",
                                 **_scores(img, truth, a, b, inside),
                                 "highlight_px": float(np.linalg.norm(
                                     _highlight(img, inside) - peak)),
                                 "render_ms": 1e3 * st["median_s"],
                                 "p95_ms": 1e3 * st["p95_s"],
                                 "prefilter_ms": float(np.median(pre)) if k == "glossy"
                                 else None, "pixels": int(inside.sum())})
                if shape == "sphere":  # the file's own BRDF, summed exactly
                    g = _gltf_truth(obj, env, cam, T, (metallic, rough, base), box, sub)
                    gpeak = _highlight(g, inside)
                    for k, img in (("diffuse", out["diffuse"].radiance),
                                   ("glossy", out["glossy"].radiance),
                                   ("principled truth", truth)):
                        rows.append({"case": name, "map": m, "drawn": k, "truth": "glTF",
                                     **_scores(img, g, None, None, inside),
                                     "highlight_px": float(np.linalg.norm(
                                         _highlight(img, inside) - gpeak)),
                                     "pixels": int(inside.sum())})
                if metallic == 0 and not quick:  # where a dielectric's gap lies
                    for k, img in _lobes(obj, env, cam, T).items():
                        la, lb = _truth(world, env, rec.board, obj, cam, T, spp, box,
                                        k.split()[0])
                        rows.append({"case": name, "map": m, "drawn": k,
                                     "truth": "principled",
                                     **_scores(img, (la + lb) / 2, la, lb, inside),
                                     "pixels": int(inside.sum())})
    columns = [("case", "case", "{}"), ("map", "map", "{}"), ("drawn", "drawn", "{}"),
               ("truth", "truth", "{}"),
               ("rel RMS %", "rel_rms_pct", "{:.2f}"), ("mean %", "mean_pct", "{:+.2f}"),
               ("R/G/B mean %", "rgb_pct", "{}"), ("truth noise %", "noise_pct", "{:.2f}"),
               ("highlight off by px", "highlight_px", "{:.1f}"),
               ("render median ms", "render_ms", "{:.2f}"), ("p95 ms", "p95_ms", "{:.2f}"),
               ("prefilter ms", "prefilter_ms", "{:.1f}"), ("pixels", "pixels", "{}")]
    notes = [f"Truth 'principled': Mitsuba's principled BSDF, direct light, {spp} spp × 2 "
             "seeds. Truth 'glTF' (spheres): glTF's own BRDF (specification, appendix B) "
             f"summed over every pixel of the map at {sub}×{sub} rays a pixel "
             "(world.sphere_truth; exact, no noise). Scored over every pixel the object "
             "covers whole. Targets: glossy dielectric "
             "(roughness 0.3) rel RMS ≤ 8 %, metal (roughness 0.2) ≤ 10 %, highlights "
             "within 1 px; a lighting change at most +10 ms for the prefilter."]
    meta = {"machine": machine(), "repeats": repeats, "spp": spp, "size": list(SIZE)}
    return write_report(Path(out_dir), "gloss", rows, columns, meta, notes)

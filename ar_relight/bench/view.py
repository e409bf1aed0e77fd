"""``bench view``: what ``ar-relight view`` spends on a frame and on a new map, next to how far
its skybox kernel is from its NumPy reference.

Cases: the demo cup (diffuse), a glossy sphere (a glTF metal, roughness 0.2: the specular
term on) and, with the shared data, the Duck (a textured glTF fitted to 12 cm); each lit by
the bundled recording's two truth maps in turn (``env_lamp_left``, ``env_lamp_right``),
640×480 (``--quick``: 320×240), MSAA 4. A frame: the orbit turned 7° (the reflections'
occlusion for the view, the render, the skybox and the object over it, the JPEG), median and
p95 after a warm-up; a new map: its lighting and, when glossy, its reflections, median over
the repeats. The kernel's error: the largest difference in 8-bit levels from
``Skybox.frame_reference`` over a frame (its sRGB table's bound: 1).
"""

import tempfile
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, summary, write_report

RECORDING = Path(__file__).resolve().parents[2] / "recordings" / "tabletop_default"
MAPS = ("env_lamp_left", "env_lamp_right")
TURN_DEG = 7.0


def _metal_sphere(folder):
    import trimesh
    from trimesh.visual.material import PBRMaterial

    m = trimesh.creation.icosphere(4, radius=0.04)
    m.visual = trimesh.visual.TextureVisuals(material=PBRMaterial(
        baseColorFactor=[0.95, 0.64, 0.54, 1.0], metallicFactor=1.0, roughnessFactor=0.2))
    path = Path(folder) / "metal_sphere.glb"
    m.export(path)
    return path


class _Maps:
    """The truth maps as a view source, switched by :meth:`next`."""

    def __init__(self, maps):
        from ar_relight.pipeline.view_maps import ViewMap

        self.maps, self.k, self.ViewMap = maps, -1, ViewMap
        self.choices = tuple((name, name) for name, _ in maps)
        self.current, self.error = None, None

    def next(self):
        self.k = (self.k + 1) % len(self.maps)
        name, env = self.maps[self.k]
        self.current = name
        return self.ViewMap(env, env, name, "bench", 0.0)

    def choose(self, name):
        raise NotImplementedError("the benchmark switches its maps itself")

    def poll(self):
        return None


def _case(name, mesh, maps, size, repeats, importing):
    from ar_relight.pipeline.view import ViewOptions, ViewSession

    source = _Maps(maps)
    s = ViewSession(mesh, source, None, ViewOptions(size=size, mesh_import=importing))
    light = []
    for k in range(repeats + 1):  # the first: the warm-up
        t0 = time.perf_counter()
        s.relight(source.next())
        if k:
            light.append(time.perf_counter() - t0)
    frames, stages = [], {"render_ms": [], "sky_ms": [], "encode_ms": []}
    for k in range(3 * repeats + 2):
        s.orbit.turn(TURN_DEG, 0.0, 1.0)
        t0 = time.perf_counter()
        s.draw()
        if k >= 2:
            frames.append(time.perf_counter() - t0)
            for key in stages:
                stages[key].append(s.timings[key])
    T, _ = s.orbit.pose()
    out = s.renderer.render(T)
    from ar_relight.render.skybox import exposure_scale

    scale = exposure_scale(s.map.env, 0)
    fast = s.sky.frame(s.map.sky, T, out.radiance, out.alpha, scale).astype(int)
    ref = s.sky.frame_reference(s.map.sky, T, out.radiance, out.alpha, scale).astype(int)
    o = s.object
    s.renderer.release()
    f = summary(frames)
    return {"case": name, "vertices": len(o.vertices),
            "specular": "on" if o.gloss is not None else "off",
            "frame_ms": f["median_s"] * 1e3, "frame_p95_ms": f["p95_s"] * 1e3,
            **{k: float(np.median(v)) for k, v in stages.items()},
            "new_map_ms": summary(light)["median_s"] * 1e3,
            "sky_levels": int(np.abs(fast - ref).max()), "frames": f["runs"]}


def run(out_dir, repeats=5, quick=False, shared_data=None):
    from ar_relight.core.mesh_frame import MeshImport
    from ar_relight.core.recording import load_recording
    from ar_relight.envmap import read_envmap

    out_dir = Path(out_dir)
    rec = load_recording(RECORDING)
    maps = [(m, read_envmap(rec.truth / f"{m}.exr")) for m in MAPS]
    size = (320, 240) if quick else (640, 480)
    repeats = 2 if quick else repeats
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        cases = [("metal sphere", _metal_sphere(folder), MeshImport())]
        if not quick:
            cases.insert(0, ("cup", "cup", MeshImport()))
            duck = None if shared_data is None else Path(shared_data) / "meshes" / "Duck.glb"
            if duck is not None and duck.is_file():
                cases.append(("Duck (12 cm)", duck, MeshImport(fit_m=0.12)))
        for name, mesh, importing in cases:
            rows.append(_case(name, mesh, maps, size, repeats, importing))
    columns = [("case", "case", "{}"), ("vertices", "vertices", "{:,}"),
               ("specular", "specular", "{}"), ("frame ms", "frame_ms", "{:.1f}"),
               ("p95", "frame_p95_ms", "{:.1f}"), ("render", "render_ms", "{:.1f}"),
               ("sky", "sky_ms", "{:.1f}"), ("JPEG", "encode_ms", "{:.1f}"),
               ("new map ms", "new_map_ms", "{:.0f}"),
               ("sky vs reference (levels)", "sky_levels", "{}")]
    notes = [f"{size[0]}×{size[1]}, MSAA 4; a frame: the orbit turned {TURN_DEG:g}° "
             f"(render includes the reflections' occlusion for the view); new map: its "
             f"lighting and reflections; maps {', '.join(MAPS)}."]
    return write_report(out_dir, "view", rows, columns,
                        {"machine": machine(), "size": list(size)}, notes)

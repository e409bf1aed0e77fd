"""External check: per-vertex radiance from Mitsuba 3 (direct light only, diffuse), to compare
with ours.

For each vertex, rays start just outside the surface on its normal and point back at it;
Mitsuba's ``direct`` integrator (emitter and BSDF sampling, multiple importance) returns the
radiance leaving the vertex along its normal, which for a diffuse surface is the shaded value.
Mitsuba samples the environment map as a bilinearly interpolated image; ours treats it as
piecewise constant, so compare on maps smooth at the pixel scale. Uses the ``scalar_rgb``
variant (the vectorised LLVM one fails to compile on this machine's LLVM) and restores the
previous variant afterwards. Needs the ``truth`` extra.
"""

import tempfile
from pathlib import Path

import numpy as np

from ar_relight.core.imageio import write_exr
from ar_relight.world.mitsuba_render import ENV_TO_WORLD


def vertex_radiance(vertices, faces, normals, albedo, env, rows=None, spp=1024, batches=8,
                    seed=0):
    """Mitsuba's outgoing radiance at each vertex along its normal.

    Parameters
    ----------
    vertices, faces, normals : the mesh (world frame, metres), outward winding.
    albedo : (3,) linear RGB diffuse reflectance (one for the whole mesh).
    env : (H, 2H, 3) float32 equirect map, world frame (``core.equirect``).
    rows : the vertices to evaluate (default all).
    spp : samples per vertex in all; ``batches`` independent batches of spp / batches.

    Returns
    -------
    mean (R, 3) float64 and its standard error (R, 3) from the batches' spread; NaN for a
    vertex whose ray does not land on itself first (one inside another part of the mesh).
    """
    import mitsuba as mi
    import trimesh

    previous = mi.variant()
    mi.set_variant("scalar_rgb")
    try:
        with tempfile.TemporaryDirectory() as tmp:
            env_path, mesh_path = Path(tmp) / "env.exr", Path(tmp) / "mesh.ply"
            write_exr(env_path, np.asarray(env, np.float32))
            mesh = trimesh.Trimesh(vertices, faces, vertex_normals=normals, process=False)
            mesh_path.write_bytes(trimesh.exchange.ply.export_ply(mesh, vertex_normal=True))
            scene = mi.load_dict({
                "type": "scene", "integrator": {"type": "direct"},
                "env": {"type": "envmap", "filename": str(env_path),
                        "to_world": mi.ScalarTransform4f(ENV_TO_WORLD)},
                "obj": {"type": "ply", "filename": str(mesh_path),
                        "bsdf": {"type": "diffuse", "reflectance": {
                            "type": "rgb", "value": [float(a) for a in albedo]}}}})
            v = np.asarray(vertices, np.float64)
            delta = 1e-3 * float(np.linalg.norm(np.ptp(v, axis=0)))
            rows = np.arange(len(v)) if rows is None else np.asarray(rows)
            v, n = v[rows], np.asarray(normals, np.float64)[rows]
            per = max(1, spp // batches)
            sampler = mi.load_dict({"type": "independent"})
            integrator = scene.integrator()
            means = np.zeros((batches, len(v), 3))
            for i in range(len(v)):
                ray = mi.Ray3f(mi.Point3f(*(v[i] + delta * n[i])), mi.Vector3f(*(-n[i])))
                hit = scene.ray_intersect(ray)
                if not hit.is_valid() or abs(hit.t - delta) > 1e-2 * delta:
                    means[:, i] = np.nan
                    continue
                sampler.seed(seed * 1_000_003 + i)
                for b in range(batches):
                    acc = np.zeros(3)
                    for _ in range(per):
                        spec, _, _ = integrator.sample(scene, sampler, ray)
                        acc += np.array(spec)
                        sampler.advance()
                    means[b, i] = acc / per
            return means.mean(axis=0), means.std(axis=0, ddof=1) / np.sqrt(batches)
    finally:
        if previous:
            mi.set_variant(previous)

"""Per-vertex hemisphere visibility by Embree occlusion rays (the backend boundary).

Everything crossing into Embree is cast to float32 here, once. A pure-NumPy ray caster of the
same rays (:func:`visibility_reference`) is the reference the tests hold Embree to.
"""

import numpy as np

from ar_relight.core.frame import CHARTS, frame
from ar_relight.core.hemisphere import texel_directions

# Ray origins move off the surface by this fraction of the mesh's bounding-box diagonal, and
# at least a few float32 ulps of the coordinates: enough to clear the vertex's own faces on a
# flat plane at any scale, far below any wall thickness worth modelling.
ORIGIN_OFFSET_REL = 1e-5
ORIGIN_OFFSET_ULPS = 64


def origin_offset(vertices):
    """The ray origin offset (mesh units) for this mesh."""
    v = np.asarray(vertices, np.float64)
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    ulp = float(np.abs(v).max()) * float(np.finfo(np.float32).eps)
    # A Python float either way: it goes into the transfer file's JSON stats.
    return float(max(ORIGIN_OFFSET_REL * diag, ORIGIN_OFFSET_ULPS * ulp))


def ray_batch(vertices, normals, res, offset, charts=CHARTS):
    """Origins and directions of every texel ray of the given vertices.

    Returns (B * res * res, 3) float32 origins and directions, world frame, vertex-major then
    texel row-major (the hemisphere map's order).
    """
    local = texel_directions(res).reshape(-1, 3).astype(np.float32)
    R = frame(np.asarray(normals, np.float64), charts).astype(np.float32)  # (B, 3, 3): rows t, b, n
    dirs = np.matmul(local[None], R)  # d_world = R^T d_local, as row vectors
    origins = np.asarray(vertices, np.float64) + offset * np.asarray(normals, np.float64)
    origins = np.repeat(origins.astype(np.float32), len(local), axis=0)
    return origins, dirs.reshape(-1, 3)


class EmbreeScene:
    """One Embree scene of a triangle mesh: occlusion and closest-hit queries (float32
    crosses into Embree here)."""

    def __init__(self, vertices, faces):
        from embreex import mesh_construction, rtcore_scene

        self._scene = rtcore_scene.EmbreeScene()
        tris = np.asarray(vertices, np.float32)[np.asarray(faces)]
        mesh_construction.TriangleMesh(self._scene, np.ascontiguousarray(tris))

    def occluded(self, origins, directions):
        """(K,) bool: does the ray hit any triangle (t in (0, inf))."""
        return self._scene.run(origins, directions, query="OCCLUDED") != -1

    def hits(self, origins, dirs):
        """Closest hits: primID (K,) int (-1: none), t (K,) float64, barycentrics u, v (K,)
        float64."""
        r = self._scene.run(np.ascontiguousarray(origins, np.float32),
                            np.ascontiguousarray(dirs, np.float32), output=1)
        f = r["primID"].astype(np.int64)
        t = np.where(f >= 0, r["tfar"].astype(np.float64), np.inf)
        return f, t, r["u"].astype(np.float64), r["v"].astype(np.float64)


def visibility(scene, vertices, normals, res, offset, charts=CHARTS):
    """Visibility images (B, res, res) uint8 (1 open, 0 blocked) of a chunk of vertices."""
    o, d = ray_batch(vertices, normals, res, offset, charts)
    return (~scene.occluded(o, d)).astype(np.uint8).reshape(len(vertices), res, res)


def visibility_reference(vertices_mesh, faces, vertices, normals, res, offset, charts=CHARTS):
    """The same rays cast by Moller-Trumbore in NumPy (float64): tiny meshes only."""
    o, d = (a.astype(np.float64) for a in ray_batch(vertices, normals, res, offset, charts))
    tri = np.asarray(vertices_mesh, np.float64)[np.asarray(faces)]
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    hit = np.zeros(len(o), bool)
    for k in range(len(tri)):
        p = np.cross(d, e2[k])
        det = p @ e1[k]
        ok = np.abs(det) > 1e-15
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        s = o - v0[k]
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1[k])
        v = np.einsum("ij,ij->i", d, q) * inv
        t = (q @ e2[k]) * inv
        hit |= ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return (~hit).astype(np.uint8).reshape(len(vertices), res, res)

"""Ground-truth per-vertex diffuse radiance under an environment map, by brute-force rays.

What it computes
----------------
For a vertex x with unit normal n and linear albedo a, the outgoing radiance (RGB)::

    B = a / pi * sum over env pixels p with n . w_p > 0 of  L_p * Omega_p * (n . w_p) * V(x, w_p)

w_p is the world-frame direction of pixel p's centre, Omega_p its exact solid angle, L_p its
radiance, and V = 1 when a ray from x + eps * n along w_p hits no triangle. One occlusion ray
per pixel of the hemisphere, at the map's full resolution: this is the pixel-centre quadrature
of the shading integral for a piecewise-constant map, evaluated without sampling, and sums in
float64.

Independence
------------
Nothing here is shared with the relighting pipeline except the mesh arrays: the equirect pixel
directions and solid angles, the Embree scene (built with ``embreex`` directly, in robust
mode), and the ray-origin offset rule are all written out in this module, so that an error in
the pipeline's versions cannot cancel out in a comparison against this one. No stage uses it:
``bench accuracy``, ``bench relight`` and the tests measure the relighting methods against it.

Map convention (world frame, Z up): for a unit direction (x, y, z), u = (atan2(y, x) / 2 pi)
mod 1 (u = 0 at +X, increasing towards +Y), v = acos(z) / pi (v = 0 at +Z); an (H, W = 2H)
map's pixel (i, j) covers u in [j/W, (j+1)/W], v in [i/H, (i+1)/H], centre at
((j + 0.5)/W, (i + 0.5)/H).
"""

import logging
import time
from functools import cache

import numpy as np

from ar_relight.core.cpus import usable_cpus
from ar_relight.core.errors import InputError, ShapeError
from ar_relight.core.pool import map_with_state
from ar_relight.core.validate import check_array, check_int

log = logging.getLogger(__name__)

# Ray origin offset along the vertex normal: eps = max(OFFSET_REL * bounding-box diagonal,
# OFFSET_ULPS * float32 ulp of the largest coordinate magnitude). The first term clears the
# vertex's own faces at a crease at any mesh scale; the second keeps eps well above the float32
# rounding of the coordinates Embree sees (64 ulps), which matters for a mesh far from the
# origin. Both are far below any wall thickness worth modelling.
OFFSET_REL = 1e-5
OFFSET_ULPS = 64

# Normals must be unit to this tolerance (a non-unit normal scales the cosine silently).
UNIT_TOL = 1e-3


# --------------------------------------------------------------------------- equirect pixels


def env_pixel_directions(h):
    """Unit directions of the pixel centres of an (h, 2h) map.

    Returns
    -------
    (h * 2h, 3) float64, world frame, row-major (pixel (i, j) at index i * 2h + j).
    """
    w = 2 * h
    theta = np.pi * (np.arange(h) + 0.5) / h  # polar angle from +Z
    phi = 2 * np.pi * (np.arange(w) + 0.5) / w  # azimuth from +X towards +Y
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    d = np.stack([st * np.cos(phi), st * np.sin(phi), np.broadcast_to(ct, (h, w))], axis=-1)
    return d.reshape(-1, 3)


def env_row_solid_angles(h):
    """Exact solid angle (sr) of one pixel in each row of an (h, 2h) map: (h,) float64.

    A pixel of row i spans polar angles [pi i / h, pi (i + 1) / h] and 2 pi / w of azimuth:
    Omega_i = 2 pi / w * (cos theta_top - cos theta_bottom). The map sums to 4 pi.
    """
    theta = np.pi * np.arange(h + 1) / h
    return 2 * np.pi / (2 * h) * (np.cos(theta[:-1]) - np.cos(theta[1:]))


def ray_origin_offset(vertices):
    """Distance (mesh units) a ray origin moves along the normal; see ``OFFSET_REL``."""
    v = np.asarray(vertices, np.float64)
    diagonal = float(np.linalg.norm(v.max(axis=0) - v.min(axis=0)))
    ulp = float(np.abs(v).max()) * float(np.finfo(np.float32).eps)
    return max(OFFSET_REL * diagonal, OFFSET_ULPS * ulp)


# --------------------------------------------------------------------------- sampling


def sample_vertices(n_vertices, count, seed):
    """Sorted vertex indices to evaluate: ``count`` of ``n_vertices`` without replacement.

    Uses ``numpy.random.default_rng(seed)``; every vertex when ``count >= n_vertices``.

    Returns
    -------
    (min(count, n_vertices),) int64, ascending.
    """
    n_vertices, count = int(n_vertices), int(count)
    if n_vertices < 0:
        raise InputError("n_vertices", f"must be >= 0, got {n_vertices}")
    if count < 0:
        raise InputError("count", f"must be >= 0, got {count}")
    if count >= n_vertices:
        return np.arange(n_vertices, dtype=np.int64)
    idx = np.random.default_rng(seed).choice(n_vertices, size=count, replace=False)
    return np.sort(idx).astype(np.int64)


# --------------------------------------------------------------------------- validation


def _checked(name, a, shape):
    """``check_array`` with finiteness, its ShapeError re-raised as InputError(name, ...)."""
    try:
        return check_array(name, a, shape, finite=True)
    except ShapeError as e:
        msg = str(e)
        raise InputError(name, msg.removeprefix(f"{name}: ")) from None


def _check_env(env):
    """(H, 2H, 3) radiance, finite and non-negative, or InputError with the counts."""
    env = np.asarray(env)
    if env.ndim != 3 or env.shape[2] != 3 or env.shape[1] != 2 * env.shape[0] or not env.size:
        raise InputError("env", f"expected shape (H, W=2H, 3), got {tuple(env.shape)}")
    if not np.issubdtype(env.dtype, np.number) or np.iscomplexobj(env):
        raise InputError("env", f"expected real numbers, got dtype {env.dtype}")
    nan = int(np.count_nonzero(np.isnan(env)))
    inf = int(np.count_nonzero(np.isinf(env)))
    neg = int(np.count_nonzero(env < 0))
    if nan or inf or neg:
        raise InputError("env", f"{nan} NaN, {inf} Inf and {neg} negative values among "
                                f"{env.size} (radiance must be finite and >= 0)")
    return env  # kept at its own precision: the sums are float64


def _check_faces(faces, n):
    faces = _check_int("faces", faces, (None, 3))
    if faces.size and (faces.min() < 0 or faces.max() >= n):
        raise InputError("faces", f"indices must be in 0..{n - 1}, got range "
                                  f"{faces.min()}..{faces.max()}")
    return faces


def _check_int(name, a, shape):
    """An integer array of the given shape, or InputError naming ``name``."""
    a = _checked(name, a, shape)
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise InputError(name, f"expected integers, got dtype {a.dtype}")
    return a.astype(np.int64, copy=False)


def _check_normals(normals, n):
    normals = _checked("normals", normals, (n, 3)).astype(np.float64)
    bad = np.abs(np.linalg.norm(normals, axis=1) - 1.0) > UNIT_TOL
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError("normals", f"{int(bad.sum())} of {n} are not unit length (within "
                                    f"{UNIT_TOL}), e.g. row {k}: {normals[k].tolist()}")
    return normals


def _check_rows(rows, n):
    if rows is None:
        return np.arange(n, dtype=np.int64)
    rows = _check_int("rows", rows, (None,))
    if rows.size and (rows.min() < 0 or rows.max() >= n):
        raise InputError("rows", f"vertex indices must be in 0..{n - 1}, got "
                                 f"{rows.min()}..{rows.max()}")
    return rows


# --------------------------------------------------------------------------- rays


class _Occluder:
    """One Embree scene (robust mode) of the triangles: any-hit queries only."""

    def __init__(self, vertices, faces):
        from embreex import mesh_construction, rtcore_scene

        self._scene = rtcore_scene.EmbreeScene(robust=True)
        mesh_construction.TriangleMesh(
            self._scene, np.ascontiguousarray(vertices, np.float32),
            np.ascontiguousarray(faces, np.int32))

    def run(self, origins, directions):
        """(K,) int: -1 where a ray (float32 (K, 3) origins, unit directions) hits nothing."""
        return self._scene.run(origins, directions, query="OCCLUDED")


class _Lights:
    """The map's lit pixels: directions, and radiance times solid angle.

    ``dirs`` (P, 3) float64 unit directions, world frame; ``dirs32`` the same as float32 (what
    Embree gets); ``power`` (P, 3) float64 L_p * Omega_p (radiance x sr). Pixels black in all
    channels are left out: they add nothing, so they cast no rays.
    """

    def __init__(self, env):
        h = env.shape[0]
        lit = np.flatnonzero(env.reshape(-1, 3).max(axis=1) > 0)
        omega = np.repeat(env_row_solid_angles(h), 2 * h)[lit]
        self.dirs = env_pixel_directions(h)[lit]
        self.dirs32 = np.ascontiguousarray(self.dirs, np.float32)
        self.power = env.reshape(-1, 3)[lit].astype(np.float64) * omega[:, None]


def _open_sums(lights, normals, batch):
    """Unoccluded sums  sum_p power_p max(0, n . w_p)  for each normal: (B, 3) float64.

    Used for a convex mesh; vertices are grouped so a group's cosine table has at most
    ``batch`` entries.
    """
    out = np.zeros((len(normals), 3))
    step = max(1, batch // max(1, len(lights.dirs)))
    for s in range(0, len(normals), step):
        cos = np.maximum(normals[s:s + step] @ lights.dirs.T, 0.0)
        out[s:s + step] = cos @ lights.power
    return out


@cache
def _kernels():
    """numba kernels of the ray loop (compiled once and cached in the user's cache folder,
    :mod:`ar_relight.core.numba_cache`; none calls another, so none closes over one)."""
    from ar_relight.core.numba_cache import numba

    nb = numba()  # before any decorator: the cache locator is chosen when a kernel is made

    @nb.njit(cache=True)
    def hemisphere(dirs, n, idx, cos):
        """Write the lit pixels with n . w > 0 into idx, cos; return how many."""
        k = 0
        for p in range(dirs.shape[0]):
            c = dirs[p, 0] * n[0] + dirs[p, 1] * n[1] + dirs[p, 2] * n[2]
            if c > 0.0:
                idx[k] = p
                cos[k] = c
                k += 1
        return k

    @nb.njit(cache=True)
    def fill(dirs32, idx, origin, o_buf, d_buf, start):
        """Rays start.. of the buffers: the origin, towards each pixel of idx."""
        for r in range(idx.shape[0]):
            p = idx[r]
            for c in range(3):
                o_buf[start + r, c] = origin[c]
                d_buf[start + r, c] = dirs32[p, c]

    @nb.njit(cache=True)
    def accumulate(hit, start, idx, cos, power, out):
        """out += sum over open rays (hit == -1) of power[pixel] * cos, in ray order.

        Returns the number of blocked rays."""
        blocked = 0
        for r in range(idx.shape[0]):
            if hit[start + r] == -1:
                p = idx[r]
                for c in range(3):
                    out[c] += power[p, c] * cos[r]
            else:
                blocked += 1
        return blocked

    return hemisphere, fill, accumulate


def _occluded_sums(occluder, lights, origins, normals, batch):
    """Visible sums  sum_p power_p (n . w_p) V(x, w_p)  for each vertex: (B, 3) float64.

    origins (B, 3) float32 ray origins (vertex + eps n); normals (B, 3) float64 unit. Rays go
    to Embree in calls of at most ``batch`` rays from reused buffers (memory: ~24 bytes a ray
    there, ~16 a pixel in the per-vertex lists). A vertex's rays are split into pieces of
    ``batch`` that depend on the vertex alone, and summed in pixel order, so each vertex's
    float64 sum is the same however vertices are grouped into calls or workers. Returns the
    sums, the number of rays cast and the number blocked.
    """
    hemisphere, fill, accumulate = _kernels()
    n_pix = len(lights.dirs)
    o_buf = np.empty((min(batch, n_pix * len(normals)), 3), np.float32)
    d_buf = np.empty_like(o_buf)
    out = np.zeros((len(normals), 3))
    pending, size, rays, blocked = [], 0, 0, 0

    def flush():
        hit = occluder.run(o_buf[:size], d_buf[:size])
        return sum(accumulate(hit, start, idx, cos, lights.power, out[b])
                   for b, idx, cos, start in pending)

    for b in range(len(normals)):
        idx, cos = np.empty(n_pix, np.int64), np.empty(n_pix)
        k = hemisphere(lights.dirs, normals[b], idx, cos)
        idx, cos = idx[:k].copy(), cos[:k].copy()  # pending pieces keep only what they use
        rays += k
        for s in range(0, k, batch):
            part, part_cos = idx[s:min(k, s + batch)], cos[s:min(k, s + batch)]
            if size + len(part) > batch:
                blocked += flush()
                pending, size = [], 0
            fill(lights.dirs32, part, origins[b], o_buf, d_buf, size)
            pending.append((b, part, part_cos, size))
            size += len(part)
    if pending:
        blocked += flush()
    return out, rays, blocked


def _job(vertices, faces, lights, batch):
    """One process's state: its own Embree scene (a scene cannot cross a process boundary),
    the lights and the batch size; the numba kernels loaded."""
    _kernels()
    return {"occluder": _Occluder(vertices, faces), "lights": lights, "batch": batch}


def _job_task(job, chunk):
    origins, normals = chunk
    return _occluded_sums(job["occluder"], job["lights"], origins, normals, job["batch"])


def _chunks(n, workers):
    """Consecutive index ranges: about 8 per worker, so a slow chunk does not leave one idle."""
    k = max(1, min(n, 8 * workers))
    return [c for c in np.array_split(np.arange(n), k) if len(c)]


def _run_rays(vertices, faces, lights, origins, normals, batch, workers):
    """Visible sums for all vertices, in-process or on a pool: ((B, 3), rays, blocked)."""
    _kernels()  # compiled (and cached on disk) here, so workers only load it
    chunks = _chunks(len(normals), workers)
    args = (np.asarray(vertices, np.float32), np.asarray(faces, np.int32), lights, batch)
    workers = 1 if len(chunks) <= 1 else min(workers, len(chunks))
    parts = list(map_with_state(_job_task, [(origins[c], normals[c]) for c in chunks], _job,
                                args, workers))
    return (np.concatenate([p[0] for p in parts]), sum(p[1] for p in parts),
            sum(p[2] for p in parts))


def _is_convex(vertices, faces):
    """Closed and convex (trimesh's test, which also needs outward winding)."""
    import trimesh

    if len(faces) < 4:
        return False
    return bool(trimesh.Trimesh(vertices, faces, process=False).is_convex)


def _normals_in_normal_cones(vertices, faces, normals, rows):
    """Does every row's normal lie in its vertex's normal cone on a convex mesh?

    On a convex polytope the rays leaving vertex x that enter the solid are those inside the
    cone spanned by its edges x -> y; the hemisphere n . w > 0 avoids that cone exactly when
    n . (y - x) <= 0 for every neighbour y. A vertex no face uses (a point inside, say) or a
    normal tilted past an edge fails, and then rays are cast. Coplanar neighbours give
    n . (y - x) = 0 up to float32 rounding of the coordinates, allowed for.
    """
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])  # both directions
    wanted = np.zeros(len(vertices), bool)
    wanted[rows] = True
    used = np.zeros(len(vertices), bool)
    used[faces.ravel()] = True
    if not used[rows].all():
        return False
    e = edges[wanted[edges[:, 0]]]
    step = vertices[e[:, 1]] - vertices[e[:, 0]]
    along = np.einsum("ij,ij->i", normals[e[:, 0]], step)
    return bool(np.all(along <= 1e-6 * np.linalg.norm(step, axis=1)))


# --------------------------------------------------------------------------- entry point


def ground_truth(vertices, faces, normals, albedo, env, rows=None, batch_rays=2_000_000,
                 workers=None, *, return_stats=False, skip_convex=True):
    """Per-vertex outgoing diffuse radiance, one occlusion ray per env pixel of the hemisphere.

    Parameters
    ----------
    vertices : (N, 3) float, mesh units, world frame.
    faces : (M, 3) int, vertex indices.
    normals : (N, 3) float, unit vertex normals, world frame.
    albedo : (N, 3) float, linear RGB diffuse reflectance.
    env : (H, 2H, 3) float, scene-linear radiance, world frame (see the module docstring).
    rows : (R,) int, optional
        Vertex indices to evaluate (default all, in order).
    batch_rays : int
        Most rays in one Embree call (bounds memory: ~40 bytes a ray).
    workers : int, optional
        Processes over vertex chunks, each with its own Embree scene (default
        ``min(2, cpu count)``; 1 runs in this process). They start from a clean server
        process, not by plain fork (see :mod:`ar_relight.core.pool`), so a script that
        calls this with more than one worker needs the usual ``if __name__ == "__main__":``
        guard.
    return_stats : bool
        Also return a dict: ``rays`` cast, how many were ``blocked``, ``lit_pixels`` (map
        pixels not black), ``convex``, ``offset`` (mesh units), ``workers``, ``seconds``.
    skip_convex : bool
        When the mesh is closed and convex and each evaluated normal lies in its vertex's
        normal cone (so nothing can occlude its hemisphere), cast no rays and log it. False
        casts them anyway (tests use it to check the rays find no self-occlusion).

    Returns
    -------
    (R, 3) float32 radiance, the map's units (and the stats dict when asked).

    Raises
    ------
    InputError
        Naming the argument: wrong shape or dtype, NaN/Inf, non-unit normals, face or row
        indices out of range, W != 2H, NaN/Inf/negative map pixels (with their counts).
    """
    t0 = time.perf_counter()
    vertices = _checked("vertices", vertices, (None, 3)).astype(np.float64)
    n = len(vertices)
    faces = _check_faces(faces, n)
    normals = _check_normals(normals, n)
    albedo = _checked("albedo", albedo, (n, 3)).astype(np.float64)
    env = _check_env(env)
    rows = _check_rows(rows, n)
    batch = check_int(batch_rays, "batch_rays", lo=1)
    workers = min(2, usable_cpus()) if workers is None else check_int(
        workers, "workers", lo=1)

    lights = _Lights(env)
    offset = ray_origin_offset(vertices) if n else 0.0
    convex = (skip_convex and len(lights.dirs) > 0 and len(rows) > 0
              and _is_convex(vertices, faces)
              and _normals_in_normal_cones(vertices, faces, normals, rows))
    sel_n = normals[rows]
    if len(lights.dirs) == 0 or len(rows) == 0:
        sums, rays, blocked = np.zeros((len(rows), 3)), 0, 0
    elif convex or len(faces) == 0:
        log.info("%s: every hemisphere is open, no rays cast",
                 "mesh is closed and convex, normals in their vertices' normal cones"
                 if convex else "mesh has no faces")
        sums, rays, blocked = _open_sums(lights, sel_n, batch), 0, 0
    else:
        origins = (vertices[rows] + offset * sel_n).astype(np.float32)
        sums, rays, blocked = _run_rays(vertices, faces, lights, origins, sel_n, batch, workers)
    radiance = (albedo[rows] / np.pi * sums).astype(np.float32)
    if not return_stats:
        return radiance
    stats = {"rays": int(rays), "blocked": int(blocked), "lit_pixels": len(lights.dirs),
             "convex": bool(convex), "offset": offset, "workers": workers,
             "seconds": time.perf_counter() - t0}
    return radiance, stats

"""Interreflection transfer: sparse linear maps from direct radiance to one bounce of light.

Convention
----------
Everything is diffuse. Each vertex v (world frame, normal n_v) casts ``rays`` N
cosine-weighted directions about n_v: a k x k stratified pattern (k = sqrt N, a fixed jitter)
mapped to the disc by Shirley's concentric map and lifted to the hemisphere (Malley), the
pattern turned about n_v by a per-vertex angle (golden-ratio sequence) so neighbouring
vertices do not alias alike; the same seed gives the same bytes. Origins move off the surface
by :func:`ar_relight.prt.visibility.origin_offset`. Each ray's first hit:

- the object (Embree; triangle f, barycentrics (1 - u - v, u, v)): 1 / N on the vertex of f
  nearest the hit (largest barycentric) in ``obj`` (V x V). *Decision*, measured on the
  torus knot under the truth's lamp map: against 1024 rays with barycentric weights, 256 rays
  with barycentrics differ by 0.643 % relative RMS of the total radiance, with the nearest
  vertex by 0.648 %, at 1.12 M instead of 3.24 M non-zeros, which every shading multiplies;
- the support plane z = 0 (only with a plane; analytic, t = -o_z / d_z for d_z < 0, before
  any object hit): bilinear weights / N on the plane grid's four vertices around the hit in
  ``plane`` (V x M), or 1 / N in ``far`` (V,) beyond the grid; and 1 / N in ``env`` (V x P)
  at the pixel of the ray's direction in a small equirect map (``ENV_HEIGHT`` rows): the
  direct transfer lets such rays see the map's lower hemisphere, which the table replaces;
- nothing: no entry (the direct transfer has it).

With the plane, each plane vertex (normal +Z) casts N rays the same way; those hitting the
object give pi / N at the nearest vertex in ``onto_plane`` (M x V): the object's irradiance on
the table is ``onto_plane @ L``. Duplicates are summed; matrices are CSR,
float32 values, int32 indices. Shading with them is :mod:`ar_relight.relight.bounce`.

The maps are cached next to the transfers (``prt.cache``), keyed by the placed mesh, the
plane grid and these parameters; a stale or damaged file is logged and recomputed.
"""

import hashlib
import json
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ar_relight.core.atomic import sweep_stale
from ar_relight.core.errors import ArRelightError, InputError, ParameterError
from ar_relight.core.frame import frame
from ar_relight.core.params import Param
from ar_relight.core.validate import check_array
from ar_relight.prt.cache import (
    TransferFileError,
    check_cache_dir,
    default_cache_dir,
    load_bounce,
    save_bounce,
)
from ar_relight.prt.visibility import EmbreeScene, origin_offset


def _square(value, what):
    if math.isqrt(value) ** 2 != value:
        raise ParameterError(what, f"must be a square number (a k x k stratified pattern), "
                                   f"got {value!r}")
    return value


# 256 rays: the indirect term is ~10 % of a vertex's radiance and its stratified estimate
# well under 1/sqrt(256) = 6 % of itself, so < 0.5 % of the radiance.
BOUNCE_RAYS = Param("bounce_rays", 256, "cosine-weighted rays per vertex for the "
                    "interreflection maps (a square number)", lo=16, hi=65536, rule=_square,
                    metavar="N")
# Rows of the equirect map the map radiance replaced by the table is read from: 11 degree
# pixels; that radiance (the room's floor and table seen by the probe) varies slowly.
ENV_HEIGHT = 16
FORMAT = "ar-relight.bounce"
FORMAT_VERSION = 2  # 2: object hits at the nearest vertex
SEED = 20140601
_CHUNK_RAYS = 1 << 18  # rays per Embree call and per partial matrix
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BounceMaps:
    """The interreflection maps of one placed mesh (see the module's convention).

    Attributes
    ----------
    obj : (V, V) CSR float32, object hits / N at the hit triangles' nearest vertices.
    plane : (V, M) CSR float32 bilinear plane-grid weights / N, or None without a plane.
    far : (V,) float32 fraction of rays hitting the table beyond the grid (zeros without).
    env : (V, P) CSR float32, P = ENV_HEIGHT * 2 ENV_HEIGHT, fraction of rays hitting the
        table per map pixel of their direction (None without a plane).
    onto_plane : (M, V) CSR float32, pi / N per object hit at its nearest vertex (None
        without).
    rays : N. env_height : rows of the map ``env`` indexes.
    stats : seconds, rays, non-zeros, cache path and whether it came from there.
    """

    obj: object
    plane: object
    far: np.ndarray
    env: object
    onto_plane: object
    rays: int
    env_height: int = ENV_HEIGHT
    stats: dict = field(default_factory=dict)

    @property
    def nbytes(self):
        mats = [m for m in (self.obj, self.plane, self.env, self.onto_plane) if m is not None]
        return int(self.far.nbytes + sum(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
                                         for m in mats))


def cosine_pattern(rays, seed=SEED):
    """(N, 3) float64 unit directions, local frame (z the normal), cosine-weighted and
    stratified: a k x k grid of jittered points (fixed ``seed``), concentric disc, lifted."""
    k = math.isqrt(_square(int(rays), "rays"))
    rng = np.random.default_rng([seed, k])
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    a = 2 * (i.ravel() + rng.random(k * k)) / k - 1
    b = 2 * (j.ravel() + rng.random(k * k)) / k - 1
    # Shirley-Chiu concentric map of the square [-1, 1]^2 onto the unit disc.
    big = np.abs(a) > np.abs(b)
    safe_a = np.where(a == 0, 1.0, a)
    safe_b = np.where(b == 0, 1.0, b)
    r = np.where(big, a, b)
    phi = np.where(big, (np.pi / 4) * (b / safe_a), np.pi / 2 - (np.pi / 4) * (a / safe_b))
    x, y = r * np.cos(phi), r * np.sin(phi)
    z = np.sqrt(np.clip(1 - x * x - y * y, 0.0, None))
    return np.stack([x, y, z], axis=1)


def ray_directions(normals, index, pattern):
    """(B * N, 3) float64 world directions for vertices (B, 3) normals with global indices
    ``index`` (B,): the pattern turned about each normal by 2 pi frac(index * golden)."""
    R = frame(np.asarray(normals, np.float64), 2)  # rows t, b, n
    ang = 2 * np.pi * np.mod(np.asarray(index, np.float64) * _GOLDEN, 1.0)
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    px, py, pz = pattern[None, :, 0], pattern[None, :, 1], pattern[None, :, 2]
    lx, ly = c * px - s * py, s * px + c * py  # (B, N)
    d = lx[..., None] * R[:, None, 0] + ly[..., None] * R[:, None, 1] + \
        pz[..., None] * R[:, None, 2]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d.reshape(-1, 3)


def env_pixels(d, h=ENV_HEIGHT):
    """Pixel index (row * 2h + column) of unit directions (K, 3) in an (h, 2h) equirect map
    (the architecture's convention)."""
    w = 2 * h
    u = np.mod(np.arctan2(d[:, 1], d[:, 0]) / (2 * np.pi), 1.0)
    v = np.arccos(np.clip(d[:, 2], -1.0, 1.0)) / np.pi
    row = np.minimum((v * h).astype(np.int64), h - 1)
    col = np.minimum((u * w).astype(np.int64), w - 1)
    return row * w + col


@dataclass(frozen=True)
class PlaneGrid:
    """The grid of a support plane's vertices (``prt.plane.plane_grid``'s order: index
    iy * n + ix, x fastest), z = 0, world frame, metres: ``xs`` and ``ys`` (n,) float64 its
    ascending axes (evenly spaced or not)."""

    n: int
    xs: np.ndarray
    ys: np.ndarray

    @classmethod
    def of(cls, vertices):
        v = check_array("plane vertices", np.asarray(vertices, np.float64), (None, 3))
        n = math.isqrt(len(v))
        if n * n != len(v) or n < 2:
            raise InputError("plane vertices", f"{len(v)} vertices are not an n x n grid")
        xs, ys = v[:n, 0].copy(), v[::n, 1].copy()
        if np.any(np.diff(xs) <= 0) or np.any(np.diff(ys) <= 0):
            raise InputError("plane vertices", "not a grid with ascending x and y axes")
        return cls(n, xs, ys)

    def bilinear(self, q):
        """For hit points (K, 2): inside (K,) bool, and for those inside the four vertex
        indices (K_in, 4) and weights (K_in, 4)."""
        x, y = q[:, 0], q[:, 1]
        inside = (x >= self.xs[0]) & (x <= self.xs[-1]) & (y >= self.ys[0]) & \
            (y <= self.ys[-1])
        x, y = x[inside], y[inside]
        ix = np.clip(np.searchsorted(self.xs, x, side="right") - 1, 0, self.n - 2)
        iy = np.clip(np.searchsorted(self.ys, y, side="right") - 1, 0, self.n - 2)
        ax = (x - self.xs[ix]) / (self.xs[ix + 1] - self.xs[ix])
        ay = (y - self.ys[iy]) / (self.ys[iy + 1] - self.ys[iy])
        a = iy * self.n + ix
        idx = np.stack([a, a + 1, a + self.n, a + self.n + 1], axis=1)
        w = np.stack([(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay], axis=1)
        return inside, idx, w


def _gather(tracer, origins, dirs, plane_z=True):
    """Per ray: object hit (f, t, u, v) and, for rays that reach z = 0 first, the plane's t
    (inf elsewhere)."""
    f, t, u, v = tracer(origins, dirs)
    tp = np.full(len(dirs), np.inf)
    if plane_z:
        down = dirs[:, 2] < 0
        tp[down] = np.maximum(-origins[down, 2] / dirs[down, 2], 0.0)
    return f, t, u, v, tp


def nearest_vertex(faces, f, u, v):
    """(K,) the vertex of each hit triangle f nearest the hit (largest barycentric of
    (1 - u - v, u, v))."""
    corner = np.argmax(np.stack([1 - u - v, u, v], axis=1), axis=1)
    return faces[f, corner]


def _csr(rows, cols, vals, shape):
    """A (shape) CSR block from COO triples, duplicates summed (in float64, then float32)."""
    m = sp.coo_matrix((vals, (rows, cols)), shape=shape).tocsr()
    m.sum_duplicates()
    return m


def _trace_block(tracer, faces, pts, normals, first, pattern, offset, grid, n_obj):
    """One block of receivers: their rows of (obj, plane, far, env) as CSR blocks / arrays."""
    n = len(pattern)
    b = len(pts)
    d = ray_directions(normals, np.arange(first, first + b), pattern)
    o = np.repeat(np.asarray(pts, np.float64) + offset * np.asarray(normals, np.float64), n,
                  axis=0)
    f, t, u, v, tp = _gather(tracer, o, d, grid is not None)
    rows = np.repeat(np.arange(b, dtype=np.int64), n)
    on_obj = (f >= 0) & (t <= tp)
    vi = nearest_vertex(faces, f[on_obj], u[on_obj], v[on_obj])
    obj = _csr(rows[on_obj], vi, np.full(len(vi), 1.0 / n), (b, n_obj))
    if grid is None:
        return obj, None, np.zeros(b, np.float32), None
    on_plane = np.isfinite(tp) & ~on_obj
    q = o[on_plane] + tp[on_plane, None] * d[on_plane]
    inside, idx, wp = grid.bilinear(q[:, :2])
    pr = rows[on_plane]
    plane = _csr(np.repeat(pr[inside], 4), idx.ravel(), wp.ravel() / n,
                 (b, grid.n * grid.n))
    far = (np.bincount(pr[~inside], minlength=b) / n).astype(np.float32)
    pix = env_pixels(d[on_plane])
    env = _csr(pr, pix, np.full(len(pr), 1.0 / n), (b, 2 * ENV_HEIGHT ** 2))
    return obj, plane, far, env


def _onto_plane(tracer, faces, plane_vertices, pattern, offset, n_obj):
    n = len(pattern)
    m = len(plane_vertices)
    up = np.tile([[0.0, 0.0, 1.0]], (m, 1))
    blocks = []
    step = max(_CHUNK_RAYS // n, 1)
    for a in range(0, m, step):
        b = min(a + step, m)
        d = ray_directions(up[a:b], np.arange(a, b), pattern)
        o = np.repeat(np.asarray(plane_vertices[a:b], np.float64) + offset * up[a:b], n, axis=0)
        f, _, u, v = tracer(o, d)
        hit = f >= 0
        rows = np.repeat(np.arange(b - a, dtype=np.int64), n)[hit]
        vi = nearest_vertex(faces, f[hit], u[hit], v[hit])
        blocks.append(_csr(rows, vi, np.full(len(vi), np.pi / n), (b - a, n_obj)))
    return sp.vstack(blocks, format="csr")


def compute_maps(vertices, faces, normals, plane_vertices=None, rays=BOUNCE_RAYS.default,
                 tracer=None):
    """The :class:`BounceMaps` of a placed mesh, computed (no cache). ``tracer``: a function
    (origins, dirs) -> (primID, t, u, v) of closest hits to use instead of Embree."""
    t0 = time.perf_counter()
    rays = BOUNCE_RAYS.check(rays)
    vertices = check_array("vertices", np.asarray(vertices, np.float32), (None, 3))
    faces = check_array("faces", np.asarray(faces, np.int64), (None, 3))
    normals = check_array("normals", np.asarray(normals, np.float64), (len(vertices), 3))
    tracer = tracer or EmbreeScene(vertices, faces).hits
    grid = PlaneGrid.of(plane_vertices) if plane_vertices is not None else None
    pts = [vertices] + ([np.asarray(plane_vertices, np.float32)] if grid is not None else [])
    offset = origin_offset(np.concatenate(pts))
    pattern = cosine_pattern(rays)
    nv = len(vertices)
    step = max(_CHUNK_RAYS // rays, 1)
    parts = [_trace_block(tracer, faces, vertices[a:a + step], normals[a:a + step], a, pattern,
                          offset, grid, nv) for a in range(0, nv, step)]
    obj = sp.vstack([p[0] for p in parts], format="csr")
    far = np.concatenate([p[2] for p in parts]).astype(np.float32)
    plane = env = onto = None
    if grid is not None:
        plane = sp.vstack([p[1] for p in parts], format="csr")
        env = sp.vstack([p[3] for p in parts], format="csr")
        onto = _onto_plane(tracer, faces, np.asarray(plane_vertices, np.float32), pattern,
                           offset, nv)
    n_rays = nv * rays + (len(plane_vertices) * rays if grid is not None else 0)
    mats = [m for m in (obj, plane, env, onto) if m is not None]
    stats = {"seconds": time.perf_counter() - t0, "rays": n_rays, "rays_per_vertex": rays,
             "nonzeros": int(sum(m.nnz for m in mats)), "origin_offset": offset}
    return BounceMaps(*(_tidy(m) for m in (obj, plane)), far, _tidy(env), _tidy(onto), rays,
                      ENV_HEIGHT, stats)


def _tidy(m):
    """CSR with float32 values and int32 indices (what the products read), or None."""
    if m is None:
        return None
    m = m.tocsr()
    m.sum_duplicates()
    return sp.csr_matrix((m.data.astype(np.float32), m.indices.astype(np.int32),
                          m.indptr.astype(np.int32 if m.nnz < 2 ** 31 else np.int64)),
                         shape=m.shape)


def bounce_key(vertices, faces, normals, plane_vertices, rays):
    """SHA-256 of the format, the placed mesh, the plane grid and the parameters."""
    h = hashlib.sha256(f"{FORMAT}/{FORMAT_VERSION}".encode())
    for a in (vertices, faces, normals):
        h.update(np.ascontiguousarray(a).tobytes())
    if plane_vertices is not None:
        h.update(np.ascontiguousarray(plane_vertices, np.float32).tobytes())
    params = {"rays": rays, "env_height": ENV_HEIGHT, "seed": SEED,
              "plane": None if plane_vertices is None else len(plane_vertices)}
    h.update(json.dumps(params, sort_keys=True).encode())
    return h.hexdigest(), params


_MATS = ("obj", "plane", "env", "onto_plane")


def _to_arrays(maps):
    arrays = {"far": maps.far}
    for name in _MATS:
        m = getattr(maps, name)
        if m is not None:
            arrays.update({f"{name}_data": m.data, f"{name}_indices": m.indices,
                           f"{name}_indptr": m.indptr,
                           f"{name}_shape": np.asarray(m.shape, np.int64)})
    return arrays


def _from_arrays(arrays, meta, path):
    """BounceMaps of a file's arrays, every matrix's structure checked."""
    mats = {}
    v = len(arrays["far"])
    for name in _MATS:
        if f"{name}_data" not in arrays:
            mats[name] = None
            continue
        data, ind, ptr = (arrays[f"{name}_{k}"] for k in ("data", "indices", "indptr"))
        shape = tuple(int(s) for s in arrays[f"{name}_shape"])
        ok = (len(shape) == 2 and data.dtype == np.float32 and len(ptr) == shape[0] + 1
              and ptr[0] == 0 and ptr[-1] == len(data) == len(ind)
              and not np.any(np.diff(ptr) < 0) and bool(np.all(np.isfinite(data)))
              and (not len(ind) or (int(ind.min()) >= 0 and int(ind.max()) < shape[1])))
        if not ok:
            raise TransferFileError(f"{path}: the {name} map is inconsistent")
        mats[name] = sp.csr_matrix((data, ind, ptr), shape=shape)
    if mats["obj"] is None or mats["obj"].shape != (v, v) or not np.all(
            np.isfinite(arrays["far"])):
        raise TransferFileError(f"{path}: the object map is missing or inconsistent")
    stats = dict(meta.get("stats", {}))
    return BounceMaps(mats["obj"], mats["plane"], arrays["far"], mats["env"],
                      mats["onto_plane"], int(meta["params"]["rays"]), ENV_HEIGHT, stats)


def bounce_maps(mesh_vertices_world, faces, normals, plane=None, rays=BOUNCE_RAYS.default,
                use_cache=True, name="object"):
    """The :class:`BounceMaps` of a placed mesh over its support plane, cached.

    Parameters
    ----------
    mesh_vertices_world : (V, 3) float32 world frame, metres (the placed mesh).
    faces : (F, 3) int vertex indices. normals : (V, 3) unit, world frame.
    plane : a :class:`ar_relight.prt.plane.SupportPlane`, its (M, 3) grid vertices, or None
        (the object does not rest on the table: no plane terms).
    rays : :data:`BOUNCE_RAYS`. use_cache : reuse a valid cached file.
    name : the cache file's stem (the mesh's name).
    """
    rays = BOUNCE_RAYS.check(rays)
    pv = getattr(plane, "vertices", plane)
    pv = None if pv is None else np.asarray(pv, np.float32)
    v = np.asarray(mesh_vertices_world, np.float32)
    f = np.asarray(faces, np.int32)
    n = np.asarray(normals, np.float32)
    key, params = bounce_key(v, f, n, pv, rays)
    folder = default_cache_dir()
    path = folder / f"{name}-bounce-{key[:16]}.npz"
    if use_cache and path.is_file():
        try:
            arrays, meta = load_bounce(path, key)
            maps = _from_arrays(arrays, meta, path)
            maps.stats.update(path=str(path), from_cache=True)
            log.info("interreflection maps from cache %s", path)
            return maps
        except TransferFileError as e:
            log.warning("%s; recomputing", e)
    maps = compute_maps(v, f, n, pv, rays)
    maps.stats.update(path=str(path), from_cache=False)
    log.info("interreflection maps: %d vertices x %d rays%s, %d non-zeros, %.1f s", len(v),
             rays, f" (+ {len(pv)} plane vertices)" if pv is not None else "",
             maps.stats["nonzeros"], maps.stats["seconds"])
    try:
        sweep_stale(folder)
        check_cache_dir(folder)
        stats = {k: maps.stats[k] for k in ("seconds", "rays", "rays_per_vertex", "nonzeros")}
        save_bounce(path, _to_arrays(maps), params, key, stats)
    except (ArRelightError, OSError) as e:  # an unwritable cache costs the next run the rays
        log.warning("interreflection maps not cached (%s)", e)
    return maps

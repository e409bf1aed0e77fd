"""World-frame cube-map visibility and the integration of an environment map into cube texels.

This is the shared ground of the two classic PRT peers (:mod:`ar_relight.relight.sh`,
:mod:`ar_relight.relight.ng2003`): unlike the project's own method, which stores visibility
in each vertex's local hemisphere, both sample every vertex's visibility on one cube map of
directions fixed in the world frame.

Convention
----------
``res`` texels per face edge, 6 faces in the order +X, -X, +Y, -Y, +Z, -Z (face index 0..5).
Face f has a major axis ``n_f`` and two in-face axes ``a_f`` (column direction, coordinate s)
and ``b_f`` (row direction, coordinate t); the direction of face coordinates (s, t) in
[-1, 1]^2 is ``normalize(n_f + s a_f + t b_f)``:

====  ===========  ===========  ===========
face  n            a (column)   b (row)
====  ===========  ===========  ===========
+X    (+1, 0, 0)   (0, +1, 0)   (0, 0, -1)
-X    (-1, 0, 0)   (0, -1, 0)   (0, 0, -1)
+Y    (0, +1, 0)   (-1, 0, 0)   (0, 0, -1)
-Y    (0, -1, 0)   (+1, 0, 0)   (0, 0, -1)
+Z    (0, 0, +1)   (+1, 0, 0)   (0, +1, 0)
-Z    (0, 0, -1)   (+1, 0, 0)   (0, -1, 0)
====  ===========  ===========  ===========

On the four side faces a = Z x n (towards increasing azimuth) and b = -Z (row 0 at the top,
as in an image), so a 90 degree turn about Z carries each side face onto the next with its
texel grid unchanged, and the +-Z faces onto themselves with their grids turned: the texel set
is invariant under that turn. Texel (face, row, col) covers s in [-1 + 2 col/res,
-1 + 2 (col+1)/res], t likewise with row, its centre at s = -1 + (2 col + 1)/res,
t = -1 + (2 row + 1)/res. Flat texel index = face * res^2 + row * res + col; arrays over
texels are (6 * res * res, ...) in that order.
"""

import functools
import logging

import numpy as np
import scipy.sparse

from ar_relight.core.cpus import usable_cpus
from ar_relight.core.equirect import pixel_directions, pixel_solid_angles
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.pool import map_with_state
from ar_relight.core.progress import progress
from ar_relight.core.validate import check_int, is_integer

log = logging.getLogger(__name__)

FACE_NAMES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
# (6, 3, 3): per face the rows n, a, b of the table in the module docstring.
FACE_AXES = np.array([
    [[1, 0, 0], [0, 1, 0], [0, 0, -1]],
    [[-1, 0, 0], [0, -1, 0], [0, 0, -1]],
    [[0, 1, 0], [-1, 0, 0], [0, 0, -1]],
    [[0, -1, 0], [1, 0, 0], [0, 0, -1]],
    [[0, 0, 1], [1, 0, 0], [0, 1, 0]],
    [[0, 0, -1], [1, 0, 0], [0, -1, 0]],
], dtype=np.float64)

# Cube-map face resolution of the peers' world-frame visibility (6 x 32 x 32 texels).
CUBE_RES = 32
# Vertices per Embree call: 128 x ~3,000 rays above the horizon (at res 32) amortises the call
# and keeps one chunk's dense visibility (128 x 6,144 bytes) small.
CHUNK_VERTICES = 128


def check_cube_res(cube_res, name="cube_res", power_of_two=False):
    """Validate a cube-map resolution (texels per face edge); return it as int."""
    if not power_of_two:
        return check_int(cube_res, name, 1, 1024)
    if not (is_integer(cube_res) and 1 <= cube_res <= 1024 and cube_res & (cube_res - 1) == 0):
        raise ParameterError(name, f"must be a power of two in 1..1024, got {cube_res!r}")
    return int(cube_res)


def texel_centres(cube_res):
    """Face coordinates of the texel centres along one edge: (res,) float64."""
    return -1.0 + (2.0 * np.arange(cube_res) + 1.0) / cube_res


@functools.cache
def _texel_directions(cube_res):
    c = texel_centres(cube_res)
    t, s = np.meshgrid(c, c, indexing="ij")  # (row, col)
    d = (FACE_AXES[:, None, None, 0] + s[None, :, :, None] * FACE_AXES[:, None, None, 1]
         + t[None, :, :, None] * FACE_AXES[:, None, None, 2])
    d /= np.sqrt(1.0 + s * s + t * t)[None, :, :, None]
    d = d.reshape(-1, 3)
    d.flags.writeable = False
    return d


def texel_directions(cube_res=CUBE_RES):
    """Unit directions of the texel centres: (6 * res * res, 3) float64, world frame.

    The array is cached and read-only. Built from exact dyadic face coordinates, so a 90
    degree turn about Z permutes these directions exactly (bit for bit).
    """
    return _texel_directions(check_cube_res(cube_res))


def _corner_solid_angle(s, t):
    """Solid angle of the face rectangle [0, s] x [0, t] seen from the cube's centre."""
    return np.arctan2(s * t, np.sqrt(s * s + t * t + 1.0))


@functools.cache
def _texel_solid_angles(cube_res):
    e = -1.0 + 2.0 * np.arange(cube_res + 1) / cube_res
    t, s = np.meshgrid(e, e, indexing="ij")
    a = _corner_solid_angle(s, t)
    w = a[1:, 1:] - a[:-1, 1:] - a[1:, :-1] + a[:-1, :-1]  # (row, col), the same on all faces
    w = np.tile(w.ravel(), 6)
    w.flags.writeable = False
    return w


def texel_solid_angles(cube_res=CUBE_RES):
    """Exact solid angle of each texel: (6 * res * res,) float64 steradians, sums to 4 pi.

    Each face texel is a rectangle on the face plane at distance 1, whose solid angle is the
    inclusion-exclusion of the four corner rectangles [0, s] x [0, t], each
    atan2(s t, sqrt(s^2 + t^2 + 1)). Cached and read-only.
    """
    return _texel_solid_angles(check_cube_res(cube_res))


def direction_to_texel(d, cube_res=CUBE_RES):
    """Flat texel index of unit (or any non-zero) directions.

    Parameters
    ----------
    d : (..., 3) float, world frame.

    Returns
    -------
    (...) int64 texel index (face * res^2 + row * res + col). A direction exactly on a face
    edge goes to the first face (in +X, -X, +Y, -Y, +Z, -Z order) of largest |component|.
    """
    res = check_cube_res(cube_res)
    d = np.asarray(d, np.float64)
    axis = np.argmax(np.abs(d), axis=-1)
    major = np.take_along_axis(d, axis[..., None], axis=-1)[..., 0]
    face = 2 * axis + (major < 0)
    ax = FACE_AXES[face]  # (..., 3, 3)
    inv = 1.0 / np.abs(major)
    s = np.einsum("...i,...i->...", d, ax[..., 1, :]) * inv
    t = np.einsum("...i,...i->...", d, ax[..., 2, :]) * inv
    col = np.clip(np.floor((s + 1.0) * (0.5 * res)), 0, res - 1).astype(np.int64)
    row = np.clip(np.floor((t + 1.0) * (0.5 * res)), 0, res - 1).astype(np.int64)
    return (face * res + row) * res + col


def clamped_cosine(normals, cube_res=CUBE_RES):
    """max(0, n . omega) of each vertex at each texel centre: (V, 6 res^2) float32.

    The horizon test of :func:`cube_visibility` is ``clamped_cosine(...) > 0``: both are
    computed from the same float64 products, so they agree texel by texel.
    """
    d = texel_directions(cube_res)
    c = np.asarray(normals, np.float64) @ d.T
    return np.maximum(c, 0.0).astype(np.float32)


def _is_convex_closed(mesh):
    import trimesh

    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    return bool(tm.is_watertight and tm.is_convex)


def _cube_job(vertices, faces, cube_res, offset):
    """One process's state: the mesh and settings; its Embree scene comes with the first
    chunk."""
    return {"vertices": vertices, "faces": faces, "res": cube_res, "offset": offset,
            "scene": None}


def _chunk_visibility(job, args):
    """Visibility (B, 6 res^2) uint8 of one chunk: rays only above each vertex's horizon."""
    chunk_v, chunk_n = args
    if job["scene"] is None:  # each process builds its own: a scene cannot cross a fork
        from ar_relight.prt.visibility import EmbreeScene

        job["scene"] = EmbreeScene(job["vertices"], job["faces"])
    d = texel_directions(job["res"])
    above = clamped_cosine(chunk_n, job["res"]) > 0
    vi, ti = np.nonzero(above)
    origins = chunk_v.astype(np.float64) + job["offset"] * chunk_n.astype(np.float64)
    o = np.ascontiguousarray(origins.astype(np.float32)[vi])
    dirs = np.ascontiguousarray(d.astype(np.float32)[ti])
    vis = np.zeros(above.shape, np.uint8)
    if len(o):
        vis[vi, ti] = ~job["scene"].occluded(o, dirs)
    return vis


def cube_visibility(mesh, cube_res=CUBE_RES, workers=None):
    """Per-vertex visibility of every cube-map texel direction, world frame.

    Parameters
    ----------
    mesh : :class:`~ar_relight.prt.mesh.PreparedMesh` (vertices (V, 3) float32, faces
        (M, 3) int32, normals (V, 3) float32 unit).
    cube_res : texels per face edge.
    workers : processes over chunks of vertices (default: all cores; see
        :mod:`ar_relight.core.pool`).

    Returns
    -------
    (V, 6 res^2) uint8: 1 where a ray from v + origin_offset * n along the texel's centre
    direction hits nothing and n . omega > 0; 0 where it is blocked or below the horizon.
    A convex closed mesh casts no rays (every direction above the horizon is open).
    """
    res = check_cube_res(cube_res)
    vertices = np.ascontiguousarray(mesh.vertices, np.float32)
    normals = np.ascontiguousarray(mesh.normals, np.float32)
    n = len(vertices)
    if _is_convex_closed(mesh):
        log.info("%s is convex and closed: every direction above the horizon is open, "
                 "no rays cast", getattr(mesh, "name", "mesh"))
        return (clamped_cosine(normals, res) > 0).astype(np.uint8)
    # Embree (and the prt package) only where rays are cast: the methods' declarations import
    # this module, and the CLI reads them to build its flags.
    from ar_relight.prt.visibility import origin_offset

    offset = origin_offset(vertices)
    tasks = [(vertices[i:i + CHUNK_VERTICES], normals[i:i + CHUNK_VERTICES])
             for i in range(0, n, CHUNK_VERTICES)]
    workers = min(workers or usable_cpus(), len(tasks))
    results = map_with_state(_chunk_visibility, tasks, _cube_job,
                             (vertices, np.asarray(mesh.faces), res, offset), workers)
    parts = list(progress(results, desc="cube visibility", total=len(tasks), unit="chunk"))
    return np.concatenate(parts) if parts else np.zeros((0, 6 * res * res), np.uint8)


def check_visibility(visibility, n_vertices, cube_res, name="visibility"):
    """Validate a caller's :func:`cube_visibility` result for this mesh and resolution."""
    vis = np.asarray(visibility)
    want = (n_vertices, 6 * cube_res * cube_res)
    if vis.shape != want:
        raise InputError(name, f"expected shape {want} (vertices, 6 * cube_res^2 with "
                               f"cube_res={cube_res}), got {vis.shape}")
    return vis


@functools.lru_cache(maxsize=8)
def _lighting_operator(env_height, cube_res, subsamples):
    hs = env_height * subsamples
    d = pixel_directions(hs).reshape(-1, 3)  # (hs * 2 hs, 3): sub-sample centres
    omega = pixel_solid_angles(hs).ravel()  # exact sub-sample solid angles
    i, j = np.divmod(np.arange(hs * 2 * hs), 2 * hs)
    pixel = (i // subsamples) * (2 * env_height) + j // subsamples
    texel = direction_to_texel(d, cube_res)
    op = scipy.sparse.coo_matrix((omega, (texel, pixel)),
                                 shape=(6 * cube_res * cube_res, 2 * env_height**2))
    return op.tocsr()  # duplicates (sub-samples of one pixel in one texel) summed


def cube_lighting_operator(env_height, cube_res=CUBE_RES, subsamples=4):
    """Sparse operator integrating an equirect map over each cube texel.

    Each env pixel is split into ``subsamples`` x ``subsamples`` sub-pixels of the equirect
    grid (exact solid angles, so they sum to the pixel's); each deposits its solid angle into
    the texel its centre direction falls in. ``op @ env.reshape(-1, 3)`` is then, per texel,
    the integral of L over the texel (relative radiance x steradians, float64),
    and every pixel's power lands somewhere: the entries sum to 4 pi.

    Power is conserved at any sizes; for every texel to receive about its own solid angle,
    sub-pixels must be smaller than the smallest texel (1.6 degrees at a face corner at
    res 32): ``env_height * subsamples >= 8 * cube_res`` gives texel coverage within
    0.63..1.37 of the exact solid angle (at res 32); half that leaves some corner texels
    empty and their neighbours doubled.

    Parameters
    ----------
    env_height : H of the (H, 2H, 3) equirect map (see :mod:`ar_relight.core.equirect`).
    cube_res : texels per face edge.
    subsamples : sub-pixels per pixel edge.

    Returns
    -------
    scipy.sparse.csr_matrix, (6 res^2, 2 H^2) float64. Cached per (env_height, cube_res,
    subsamples): the same object is returned each time, do not modify it.
    """
    env_height = check_int(env_height, "env_height", 1, 8192)
    subsamples = check_int(subsamples, "subsamples", 1, 64)
    return _lighting_operator(env_height, check_cube_res(cube_res), subsamples)

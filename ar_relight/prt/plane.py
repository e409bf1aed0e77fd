"""The support plane under an object: a proxy of the real table and its visibility transfer.

Convention
----------
The plane is the world's z = 0 (the board lies on the table; ``core.board``), normal +Z. Its
vertices form a grid over a square centred under the object, the same axis in x and y: ``n``
evenly spaced vertices across the square that holds the object's shadow from any light above
``fine_elevation_deg`` (the contact shadow and the soft one, at the plane's finest spacing),
then ``rings`` more on each side whose spacing grows geometrically out to the square that holds
its shadow from any light above ``min_elevation_deg`` (a lamp low over the horizon casts a
shadow 11x the object's height long at 5 degrees; that far out, its penumbra has widened with
the distance). Each vertex's visibility is that of the object alone (the plane cannot shadow
itself), in the same hemisphere map and ``frame(n, charts)`` as the object's transfer, so the
lighting stage's integration applies to it unchanged.
"""

import hashlib
import json
import logging
import math
import time
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ar_relight.core.atomic import sweep_stale
from ar_relight.core.errors import ArRelightError, InputError
from ar_relight.core.frame import CHARTS
from ar_relight.core.validate import check_array
from ar_relight.prt.cache import (
    FORMAT,
    FORMAT_VERSION,
    TransferFileError,
    check_cache_dir,
    default_cache_dir,
    load_transfer,
    save_transfer,
)
from ar_relight.prt.sparse import SparseTransfer, assemble, sparsify
from ar_relight.prt.visibility import ORIGIN_OFFSET_REL, EmbreeScene, origin_offset, visibility

log = logging.getLogger(__name__)

# Shadows of lights lower than this are longer than the plane: lamps and windows near the
# table's height are common indoors, and 5 degrees is the lowest such lamp the method is held
# to. Within FINE_ELEVATION_DEG's reach (~3x the object's height from its footprint: the
# contact shadow and most of a soft one) the spacing is even and finest.
MIN_ELEVATION_DEG = 5.0
FINE_ELEVATION_DEG = 20.0
PLANE_VERTICES = 64  # across the fine square: ~5 mm spacing for a 0.3 m one
# Vertices per side beyond the fine square: the spacing grows by (r_min / r_fine)^(1/rings) a
# ring, from about the fine spacing at its edge to ~4 % of the distance at the outer edge.
PLANE_RINGS = 32
# An object whose lowest point is higher than this above the table does not rest on it.
CONTACT_TOLERANCE_M = 0.01
_CHUNK = 64


@dataclass(frozen=True)
class SupportPlane:
    """A proxy plane and its transfer.

    Attributes
    ----------
    vertices : (M, 3) float32, world frame, metres, z = 0.
    faces : (F, 3) int32, counter-clockwise seen from +Z.
    transfer : SparseTransfer, the object's occlusion of each vertex's upper hemisphere.
    seconds : float, time to build.
    """

    vertices: np.ndarray
    faces: np.ndarray
    transfer: SparseTransfer
    seconds: float

    @property
    def shadowed(self):
        """(M,) bool: vertices the object occludes at all."""
        return ~self.transfer.open


def rests_on_table(object_vertices, tolerance=CONTACT_TOLERANCE_M):
    """Whether an object (vertices (V, 3) world frame, metres) touches the z = 0 plane."""
    z = check_array("object_vertices", object_vertices, (None, 3))[:, 2]
    return bool(abs(float(z.min())) <= tolerance)


def plane_axis(half_width, height, n=PLANE_VERTICES, rings=PLANE_RINGS,
               min_elevation_deg=MIN_ELEVATION_DEG, fine_elevation_deg=FINE_ELEVATION_DEG):
    """(n + 2 rings,) float64 offsets from the object's footprint centre, ascending, metres:
    ``n`` even across the fine reach ``half_width + height / tan(fine)``, then ``rings``
    geometric out to ``half_width + height / tan(min)`` on each side (none where that reach is
    not beyond the fine one)."""
    fine = half_width + max(height, 0.0) / math.tan(math.radians(fine_elevation_deg))
    reach = half_width + max(height, 0.0) / math.tan(math.radians(min_elevation_deg))
    inner = np.linspace(-fine, fine, n)
    if rings == 0 or reach <= fine or fine <= 0:
        return inner
    outer = fine * (reach / fine) ** (np.arange(1, rings + 1) / rings)
    return np.concatenate([-outer[::-1], inner, outer])


def plane_grid(object_vertices, n=PLANE_VERTICES, min_elevation_deg=MIN_ELEVATION_DEG,
               rings=PLANE_RINGS, fine_elevation_deg=FINE_ELEVATION_DEG):
    """Vertices (m*m, 3) float32 (index iy * m + ix, x fastest; m = n + 2 rings, or n where
    the reach is not beyond the fine square) and faces of the plane under an object."""
    v = check_array("object_vertices", object_vertices, (None, 3)).astype(np.float64)
    if not isinstance(n, int) or n < 2:
        raise InputError("plane vertices", f"expected an integer >= 2, got {n!r}")
    if not isinstance(rings, int) or rings < 0:
        raise InputError("plane rings", f"expected an integer >= 0, got {rings!r}")
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = (lo[:2] + hi[:2]) / 2
    ax = plane_axis(float(np.max(hi[:2] - lo[:2])) / 2, float(hi[2]), n, rings,
                    min_elevation_deg, fine_elevation_deg)
    m = len(ax)
    gx, gy = np.meshgrid(centre[0] + ax, centre[1] + ax)
    verts = np.stack([gx.ravel(), gy.ravel(), np.zeros(m * m)], axis=1).astype(np.float32)
    i = np.arange(m - 1)
    a = (i[:, None] * m + i[None, :]).ravel()  # lower-left corner of each cell
    faces = np.concatenate([np.stack([a, a + 1, a + m + 1], 1),
                            np.stack([a, a + m + 1, a + m], 1)]).astype(np.int32)
    return verts, faces


def plane_key(object_vertices, object_faces, verts, res, charts):
    """SHA-256 of the format, the placed object, the plane's vertices and the parameters."""
    h = hashlib.sha256(f"{FORMAT}/{FORMAT_VERSION}/plane".encode())
    for a in (np.asarray(object_vertices, np.float32), np.asarray(object_faces, np.int32),
              np.asarray(verts, np.float32)):
        h.update(np.ascontiguousarray(a).tobytes())
    params = {"res": res, "charts": charts, "origin_offset_rel": ORIGIN_OFFSET_REL,
              "plane_vertices": len(verts)}
    h.update(json.dumps(params, sort_keys=True).encode())
    return h.hexdigest(), params


def support_plane(object_vertices, object_faces, res=64, n=PLANE_VERTICES, charts=CHARTS,
                  min_elevation_deg=MIN_ELEVATION_DEG, rings=PLANE_RINGS, use_cache=True,
                  name="object"):
    """Build the plane under an object (world frame) and its visibility transfer, cached in
    the transfer cache folder (``prt.cache``) by the placed object and the plane
    (``NAME-plane-KEY.npz``); an unwritable cache costs the next run the rays, said in the
    log.

    Rays are cast in this process: a few million, a few seconds, and no worker pool to start.
    """
    t0 = time.perf_counter()
    verts, faces = plane_grid(object_vertices, n, min_elevation_deg, rings)
    key, params = plane_key(object_vertices, object_faces, verts, res, charts)
    folder = default_cache_dir()
    path = folder / f"{name}-plane-{key[:16]}.npz"
    if use_cache and path.is_file():
        try:
            transfer, _, _ = load_transfer(path, key)
            log.info("support plane from cache %s", path)
            return SupportPlane(verts, faces, transfer, time.perf_counter() - t0)
        except TransferFileError as e:
            log.warning("%s; recomputing", e)
    scene = EmbreeScene(object_vertices, object_faces)
    normals = np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (len(verts), 1))
    offset = origin_offset(np.concatenate([verts, np.asarray(object_vertices, np.float32)]))
    parts = [sparsify(visibility(scene, verts[a:a + _CHUNK], normals[a:a + _CHUNK], res, offset,
                                 charts))
             for a in range(0, len(verts), _CHUNK)]
    transfer = assemble(parts, res, charts)
    seconds = time.perf_counter() - t0
    log.info("support plane: %d vertices (%d under the object's shadow reach), %d rays in "
             "%.1f s", len(verts), int((~transfer.open).sum()), len(verts) * res * res, seconds)
    plane = SupportPlane(verts, faces, transfer, seconds)
    try:
        sweep_stale(folder)
        check_cache_dir(folder)
        grid = SimpleNamespace(vertices=verts, faces=faces, normals=normals,
                               albedo=np.ones((len(verts), 3), np.float32),
                               name=f"{name} support plane", report={})
        save_transfer(path, transfer, grid, params, key, {"seconds": seconds})
    except (ArRelightError, OSError) as e:
        log.warning("support plane not cached (%s)", e)
    return plane

"""The support plane under an object: a proxy of the real table and its visibility transfer.

Convention
----------
The plane is the world's z = 0 (the board lies on the table; ``core.board``), normal +Z. Its
vertices form a regular ``n`` x ``n`` grid over a square centred under the object, sized so the
object's shadow from any light above ``min_elevation_deg`` falls inside it; each vertex's
visibility is that of the object alone (the plane cannot shadow itself), in the same hemisphere
map and ``frame(n, charts)`` as the object's transfer, so the lighting stage's integration
applies to it unchanged.
"""

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.core.frame import CHARTS
from ar_relight.core.validate import check_array
from ar_relight.prt.sparse import SparseTransfer, assemble, sparsify
from ar_relight.prt.visibility import EmbreeScene, origin_offset, visibility

log = logging.getLogger(__name__)

# Shadows of lights lower than this are longer than the plane; 20 degrees keeps the plane
# within ~3x the object's height of its footprint, which is the table area that matters.
MIN_ELEVATION_DEG = 20.0
PLANE_VERTICES = 64  # per side: ~5 mm spacing for a 0.3 m plane, finer than a soft shadow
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


def plane_grid(object_vertices, n=PLANE_VERTICES, min_elevation_deg=MIN_ELEVATION_DEG):
    """Vertices (n*n, 3) float32 and faces of the square plane under an object."""
    v = check_array("object_vertices", object_vertices, (None, 3)).astype(np.float64)
    if not isinstance(n, int) or n < 2:
        raise InputError("plane vertices", f"expected an integer >= 2, got {n!r}")
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre = (lo[:2] + hi[:2]) / 2
    reach = float(np.max(hi[:2] - lo[:2])) / 2 + max(float(hi[2]), 0.0) / math.tan(
        math.radians(min_elevation_deg))
    ax = np.linspace(-reach, reach, n)
    gx, gy = np.meshgrid(centre[0] + ax, centre[1] + ax)
    verts = np.stack([gx.ravel(), gy.ravel(), np.zeros(n * n)], axis=1).astype(np.float32)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()  # lower-left corner of each cell
    faces = np.concatenate([np.stack([a, a + 1, a + n + 1], 1),
                            np.stack([a, a + n + 1, a + n], 1)]).astype(np.int32)
    return verts, faces


def support_plane(object_vertices, object_faces, res=64, n=PLANE_VERTICES, charts=CHARTS,
                  min_elevation_deg=MIN_ELEVATION_DEG):
    """Build the plane under an object (world frame) and its visibility transfer.

    Rays are cast in this process: a few million, a few seconds, and no worker pool to start.
    """
    t0 = time.perf_counter()
    verts, faces = plane_grid(object_vertices, n, min_elevation_deg)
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
    return SupportPlane(verts, faces, transfer, seconds)

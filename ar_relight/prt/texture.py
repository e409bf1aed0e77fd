"""Albedo per pixel: a mesh's base-colour texture, and the surface the renderer draws it on —
the mesh split at its UV seams, each split vertex sharing its welded vertex's transfer.

Convention
----------
The texture and its UVs: :mod:`ar_relight.core.base_colour` (u right, v up the image).

Shading a textured mesh: every relighter gives a vertex's outgoing radiance as its albedo
times what it receives over π (the bounce included), so ``radiance / albedo`` at a vertex is
the light it receives, and a pixel is that, interpolated, times its own texel. The vertex
albedo is the texel at the vertex (:meth:`BaseColour.sample`, the same lookup the renderer
makes), floored at ``ALBEDO_FLOOR`` so that the division is defined (a black texel's light
is then drawn times its black texel: black).
"""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.base_colour import BaseColour
from ar_relight.core.params import Param

__all__ = ["ALBEDO_FLOOR", "TEXTURE", "BaseColour", "TexturedSurface", "split_at_seams"]

TEXTURE = Param("texture", "pixel", "how a textured mesh's base colour is drawn: pixel (per "
                "fragment, on the mesh split at its UV seams) or vertex (the texel at each "
                "vertex, interpolated: cheaper, and the detail finer than the vertices is "
                "lost)", kind=str, choices=("pixel", "vertex"), metavar="pixel|vertex")

# The least vertex albedo of a textured mesh: far below an 8-bit level's 1/255 in sRGB
# (5e-6 linear at level 0.5 would be 1e-3·level), so no bounce or division changes a pixel.
ALBEDO_FLOOR = 1e-6


@dataclass
class TexturedSurface:
    """The mesh the renderer draws for a textured mesh: split at its UV seams.

    vertex : (R,) int32, the welded (transfer) vertex of each render vertex.
    uv : (R, 2) float32, its UV (see the module's convention).
    faces : (F, 3) int32, the welded mesh's faces (same order and winding) in render vertices.
    texture : :class:`BaseColour`.
    """

    vertex: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    texture: BaseColour

    def shading(self, radiance, albedo):
        """Per render vertex (R, 3) float32: what vertex radiance ``radiance`` (V, 3) is
        times its texel's reciprocal, the light the vertex receives over π (``albedo`` (V, 3)
        the welded vertices' albedo, at least ``ALBEDO_FLOOR``)."""
        r = np.asarray(radiance, np.float32)
        return (r / np.asarray(albedo, np.float32))[self.vertex]


def split_at_seams(faces, corner_uv, n_vertices):
    """The render vertices of a welded mesh whose corners carry UVs: one per distinct (vertex,
    UV) pair.

    Parameters
    ----------
    faces : (F, 3) int, welded vertex indices.
    corner_uv : (F, 3, 2) float, each corner's UV.
    n_vertices : int, the welded mesh's vertex count (every render vertex indexes below it).

    Returns (vertex (R,) int32, uv (R, 2) float32, render faces (F, 3) int32).

    >>> f = np.array([[0, 1, 2], [2, 1, 3]])
    >>> uv = np.array([[[0, 0], [1, 0], [0, 1]], [[0.5, 1], [1, 0], [1, 1]]], float)
    >>> v, _, rf = split_at_seams(f, uv, 4)
    >>> v.tolist(), rf.tolist()  # vertex 2 has two UVs: it is drawn twice
    ([0, 1, 2, 2, 3], [[0, 1, 2], [3, 1, 4]])
    """
    faces = np.asarray(faces, np.int64).reshape(-1)
    uv = np.asarray(corner_uv, np.float64).reshape(-1, 2)
    keys = np.column_stack([faces.astype(np.float64), uv])
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # render vertices in the order their corners first appear
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    render_faces = rank[inverse.reshape(-1)].reshape(-1, 3).astype(np.int32)
    vertex = faces[first[order]].astype(np.int32)
    assert vertex.max(initial=-1) < n_vertices
    return vertex, uv[first[order]].astype(np.float32), render_faces

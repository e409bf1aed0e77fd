"""Albedo per pixel: a mesh's base-colour texture, and the surface the renderer draws it on —
the mesh split at its UV seams, each split vertex sharing its welded vertex's transfer.

Convention
----------
UVs are trimesh's: u to the right, v *up* the image (trimesh turns glTF's v-down UVs over on
reading), so image row 0 is v = 1. Texel centres lie at ((j + 0.5) / W, 1 − (i + 0.5) / H),
as OpenGL samples them with the image's row 0 as its first row; lookups repeat (glTF's
default wrap). The image is linear RGB reflectance in [0, 1], float32: the file's sRGB
decoded once, times the material's ``baseColorFactor`` (which trimesh's own vertex
sampling leaves out).

Shading a textured mesh: every relighter gives a vertex's outgoing radiance as its albedo
times what it receives over π (the bounce included), so ``radiance / albedo`` at a vertex is
the light it receives, and a pixel is that, interpolated, times its own texel. The vertex
albedo is the texel at the vertex (:meth:`BaseColour.sample`, the same lookup the renderer
makes), floored at ``ALBEDO_FLOOR`` so that the division is defined (a black texel's light
is then drawn times its black texel: black).
"""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.validate import check_array

# The least vertex albedo of a textured mesh: far below an 8-bit level's 1/255 in sRGB
# (5e-6 linear at level 0.5 would be 1e-3·level), so no bounce or division changes a pixel.
ALBEDO_FLOOR = 1e-6


def srgb_to_linear(c):
    """sRGB-encoded values in [0, 1] to linear (float64), the IEC 61966-2-1 curve."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


@dataclass
class BaseColour:
    """A base-colour texture.

    image : (H, W, 3) float32, linear RGB reflectance in [0, 1], row 0 the image's top: what
        is drawn (``source`` decoded, times ``factor``).
    source : the file's image (PIL, RGB) or None; factor : (3,) float, its linear factor.
        Kept so that a written asset holds the texture as it came (8 bits of a texture
        multiplied by a dark factor would lose its darks).
    """

    image: np.ndarray
    source: object = None
    factor: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        self.image = np.ascontiguousarray(check_array("image", self.image, (None, None, 3)),
                                          np.float32)

    @classmethod
    def from_material(cls, material):
        """The texture of a trimesh material (PBR's ``baseColorTexture`` times its
        ``baseColorFactor``, or a simple material's ``image`` times its ``diffuse``), or None
        when it has no image."""
        image = getattr(material, "baseColorTexture", None)
        factor = getattr(material, "baseColorFactor", None)
        if image is None:
            image = getattr(material, "image", None)
            factor = getattr(material, "diffuse", None)
        if image is None:
            return None
        image = image.convert("RGB")
        rgb = srgb_to_linear(np.asarray(image, np.float64) / 255.0)
        f = np.ones(3)
        if factor is not None:
            f = np.asarray(factor, np.float64)[:3]
            f = f / 255.0 if np.asarray(factor).dtype.kind in "ui" else f
        return cls(np.clip(rgb * f, 0, 1).astype(np.float32), image, tuple(float(c) for c in f))

    def sample(self, uv):
        """Bilinear lookups (N, 3) float32 at ``uv`` (N, 2), repeating (the renderer's
        lookup at full resolution; the NumPy reference of its fragment shader)."""
        uv = np.asarray(uv, np.float64)
        h, w = self.image.shape[:2]
        x = uv[:, 0] * w - 0.5
        y = (1.0 - uv[:, 1]) * h - 0.5
        x0, y0 = np.floor(x), np.floor(y)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
        img = self.image.astype(np.float64)

        def at(yy, xx):
            return img[yy % h, xx % w]

        top = at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx
        bottom = at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx
        return (top * (1 - fy) + bottom * fy).astype(np.float32)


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

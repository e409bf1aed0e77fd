"""A base-colour texture: decoded once (sRGB to linear, times its material's factor) and looked
up as the renderer looks it up; used by the mesh loader and by the stand-in world alike.

Convention
----------
UVs are trimesh's: u to the right, v *up* the image (trimesh turns glTF's v-down UVs over on
reading), so image row 0 is v = 1. Texel centres lie at ((j + 0.5) / W, 1 − (i + 0.5) / H),
as OpenGL samples them with the image's row 0 as its first row; lookups repeat (glTF's
default wrap). The image is linear RGB reflectance in [0, 1], float32: the file's sRGB
decoded once, times the material's ``baseColorFactor`` (which trimesh's own vertex
sampling leaves out).
"""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.validate import check_array


def material_factor(factor):
    """A material's colour factor as linear RGB (3,) float64: trimesh keeps glTF's floats as
    8-bit levels (ints over 255), a simple material's as floats; None is white."""
    if factor is None:
        return np.ones(3)
    f = np.asarray(factor, np.float64)[:3]
    return f / 255.0 if np.asarray(factor).dtype.kind in "ui" else f


def linear_to_srgb(c):
    """Linear values in [0, 1] to sRGB-encoded ones, the IEC 61966-2-1 curve (c's dtype)."""
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1 / 2.4) - 0.055)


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
        f = material_factor(factor)
        # One table per channel (level → linear × factor), looked up in float32: the image's
        # 12 bytes a pixel and no float64 copy of it (a 4k texture's would be 400 MB).
        lut = np.clip(srgb_to_linear(np.arange(256) / 255.0)[:, None] * f, 0, 1).astype(
            np.float32)
        levels = np.asarray(image)
        rgb = np.empty(levels.shape, np.float32)
        for c in range(3):
            rgb[..., c] = lut[levels[..., c], c]
        return cls(rgb, image, tuple(float(c) for c in f))

    def sample(self, uv):
        """Bilinear lookups (N, 3) float32 at ``uv`` (N, 2), repeating (the renderer's
        lookup at full resolution; the NumPy reference of its fragment shader)."""
        return bilinear_repeat(self.image, uv)


def bilinear_repeat(image, uv):
    """Bilinear lookups (N, C) float32 of ``image`` (H, W, C) at ``uv`` (N, 2) in the module's
    convention, repeating: OpenGL's lookup at full resolution."""
    uv = np.asarray(uv, np.float64)
    h, w = image.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, y0 = x0.astype(np.int64), y0.astype(np.int64)
    img = np.asarray(image).astype(np.float64)

    def at(yy, xx):
        return img[yy % h, xx % w]

    top = at(y0, x0) * (1 - fx) + at(y0, x0 + 1) * fx
    bottom = at(y0 + 1, x0) * (1 - fx) + at(y0 + 1, x0 + 1) * fx
    return (top * (1 - fy) + bottom * fy).astype(np.float32)

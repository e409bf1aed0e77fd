"""Gloss: a glTF metallic-roughness material's factors and texture, as the renderer's specular
term reads them.

Convention
----------
glTF 2.0's ``pbrMetallicRoughness``: ``metallicFactor`` and ``roughnessFactor`` (both 1 when
the file leaves them out, as the specification says), times the ``metallicRoughnessTexture``
where there is one: its green channel the roughness, its blue the metalness, both linear (no
sRGB curve). Roughness is perceptual: the GGX width is ``alpha = roughness ** 2``. The texture
shares the base-colour texture's UVs (:mod:`ar_relight.core.base_colour`: u right, v up the
image, row 0 the image's top, repeating).

Only a PBR material has gloss: a mesh file with none (OBJ, PLY, STL, OFF, a demo object, our
own relight result) is diffuse, as before.
"""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.base_colour import bilinear_repeat
from ar_relight.core.params import Param
from ar_relight.core.validate import check_array

__all__ = ["SPECULAR", "Gloss"]

SPECULAR = Param("specular", "on", "the specular term of a glossy (glTF metallic-roughness) "
                 "material: on (GGX reflections of the captured map) or off (diffuse only, "
                 "as a material without gloss)", kind=str, choices=("on", "off"),
                 metavar="on|off")


@dataclass
class Gloss:
    """A metallic-roughness material.

    metallic, roughness : float in [0, 1], the factors.
    texture : (H, W, 2) float32 or None: per texel roughness (channel 0, the file's green) and
        metalness (channel 1, its blue) in [0, 1], multiplied by the factors; row 0 the image's
        top.
    source : the file's image (PIL) or None, kept for a written asset.
    """

    metallic: float
    roughness: float
    texture: np.ndarray | None = None
    source: object = None

    def __post_init__(self):
        self.metallic = float(np.clip(self.metallic, 0.0, 1.0))
        self.roughness = float(np.clip(self.roughness, 0.0, 1.0))
        if self.texture is not None:
            self.texture = np.ascontiguousarray(
                check_array("metallic-roughness texture", self.texture, (None, None, 2),
                            finite=True), np.float32)

    @classmethod
    def from_material(cls, material):
        """The gloss of a trimesh material: a ``PBRMaterial``'s factors and texture, or None
        for any other material (or none)."""
        from trimesh.visual.material import PBRMaterial

        if not isinstance(material, PBRMaterial):
            return None
        metallic = 1.0 if material.metallicFactor is None else material.metallicFactor
        roughness = 1.0 if material.roughnessFactor is None else material.roughnessFactor
        image = material.metallicRoughnessTexture
        texture = None
        if image is not None:
            levels = np.asarray(image.convert("RGB"), np.float32) / 255.0
            texture = np.ascontiguousarray(levels[..., 1:3])
        return cls(metallic, roughness, texture, image)

    def sample(self, uv):
        """(roughness, metallic) at ``uv`` (N, 2): (N, 2) float32, the factors times the
        texture's bilinear lookup (the renderer's at full resolution), or the factors."""
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        f = np.array([self.roughness, self.metallic], np.float32)
        if self.texture is None:
            return np.tile(f, (len(uv), 1))
        return bilinear_repeat(self.texture, uv) * f

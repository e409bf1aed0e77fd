"""What the renderer needs of a normal-mapped object (:mod:`ar_relight.core.normal_map`'s
convention), and the uniforms and attributes it adds to a textured or glossy program
(``shaders.NORMAL_GLSL``)."""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.normal_map import RATIO_FLOOR
from ar_relight.core.validate import check_array

NORMAL_UNIT = 4  # the normal texture's unit (0-3: render.specular.UNITS)


@dataclass
class NormalInputs:
    """Per render vertex: ``normals`` (N, 3) float32 unit and ``tangents`` (N, 4) float32
    (``core.normal_map.vertex_tangents``), world frame; ``texture`` (H, W, 3) float32 the
    decoded tangent-space vectors (``NormalMap.texture``, the mesh's UVs); ``scale`` glTF's
    normal scale."""

    normals: np.ndarray
    tangents: np.ndarray
    texture: np.ndarray
    scale: float = 1.0

    def checked(self, n):
        """These inputs with their arrays checked for ``n`` render vertices, as float32."""
        def f(name, a, shape):
            return np.ascontiguousarray(check_array(name, a, shape, finite=True), np.float32)

        return NormalInputs(f("normals", self.normals, (n, 3)),
                            f("tangents", self.tangents, (n, 4)),
                            f("normal texture", self.texture, (None, None, 3)),
                            float(self.scale))


def program_parts(prog, inputs, glossy):
    """Set ``prog``'s normal-map uniforms (the irradiance zero until :func:`set_irradiance`);
    return its static attributes and textures (``gl_objects.Geometry``'s): the tangents,
    the normals where the program does not take them already (``glossy`` False), the normal
    texture."""
    prog["u_nm_scale"].value = inputs.scale
    prog["u_normal_map"].value = NORMAL_UNIT
    set_irradiance(prog, np.zeros((9, 3), np.float32))
    statics = [(inputs.tangents, "in_tangent")]
    if not glossy:
        statics.append((inputs.normals, "in_normal"))
    return statics, [(inputs.texture, "u_normal_map", NORMAL_UNIT)]


def set_irradiance(prog, sh):
    """Write the map's 9-term irradiance ``sh`` (9, 3) (``core.normal_map.sh_irradiance``)
    and the ratio's floor (``core.normal_map.RATIO_FLOOR`` of the mean irradiance)."""
    sh = np.ascontiguousarray(check_array("sh", sh, (9, 3), finite=True), np.float32)
    prog["u_sh"].write(sh.tobytes())
    mean = float(sh[0].mean()) * 0.5 / np.sqrt(np.pi)
    prog["u_sh_floor"].value = max(RATIO_FLOOR * mean, 1e-30)

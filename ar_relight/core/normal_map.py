"""Normal maps: a glTF material's tangent-space normal texture, the tangents it is read in, and
the per-pixel normal and diffuse light the renderer draws with it.

Convention
----------
glTF 2.0's ``normalTexture``: a texel's RGB, linear, is ``(n + 1) / 2`` of a unit normal in
tangent space, +X along the tangent (the direction of increasing u), +Y along the bitangent
(up the image: increasing v in :mod:`ar_relight.core.base_colour`'s convention, v up), +Z the
surface normal. The tangent frame of a render vertex (:func:`vertex_tangents`): the
area-weighted sum of its triangles' ∂P/∂u, made orthogonal to its normal (Gram–Schmidt), and
the handedness ``w = ±1`` that makes ``cross(n, t) · w`` point along ∂P/∂v — Lengyel's
construction, which MikkTSpace (glTF's rule for a file without ``TANGENT``) refines at
mirrored and degenerate UVs; the file's own ``TANGENT`` is not read (said by the loader).

A pixel's normal: ``normalize(T x + B y + N z)`` of the texel ``(x, y, z)`` (x and y scaled by
the texture's ``scale``), with T, B, N interpolated from the vertices. Its diffuse light: the
vertex's shadowed light (interpolated) times the unshadowed irradiance at the pixel's normal
over that at the interpolated geometric normal (:func:`diffuse_ratio`), both from the map's
9-term spherical-harmonic irradiance (:func:`sh_irradiance`): the object's shadowing stays the
vertex's, the bumps turn the light by the map's own gradient. With a flat texel (0.5, 0.5,
1.0) the ratio is exactly 1 and the drawing is the one without a normal map.
"""

import functools
from dataclasses import dataclass

import numpy as np

from ar_relight.core.base_colour import bilinear_repeat
from ar_relight.core.equirect import check_envmap, pixel_directions, pixel_solid_angles
from ar_relight.core.params import Param
from ar_relight.core.validate import check_array

__all__ = ["NORMAL_MAP", "NormalMap", "diffuse_ratio", "sh_basis", "sh_irradiance",
           "vertex_tangents"]

NORMAL_MAP = Param("normal_map", "on", "a glTF material's normal texture: on (each pixel's "
                   "normal for the specular term and its diffuse light) or off (the surface's "
                   "own normals)", kind=str, choices=("on", "off"), metavar="on|off")

# Ramamoorthi & Hanrahan's cosine-lobe factors per SH band (π, 2π/3, π/4) and the real SH
# basis's constants (bands 0-2), for irradiance from a map.
_BAND = np.array([np.pi] + [2 * np.pi / 3] * 3 + [np.pi / 4] * 5)
# Rows a map is brought to before its irradiance is taken (by area: the integral is kept; its
# 9 terms vary by under 0.02 across a 64-row map's pixel).
SH_HEIGHT = 64
# The least geometric-normal irradiance the ratio divides by, as a share of the map's mean
# irradiance (the DC term): the dark side of an object under one lamp stays finite.
RATIO_FLOOR = 1e-3


def sh_basis(d):
    """The 9 real SH basis functions (bands 0-2) at unit directions ``d`` (..., 3), world frame:
    (..., 9) float64."""
    d = np.asarray(d, np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    c0, c1 = 0.5 / np.sqrt(np.pi), np.sqrt(3 / (4 * np.pi))
    c2, c3, c4 = np.sqrt(15 / (4 * np.pi)), np.sqrt(5 / (16 * np.pi)), np.sqrt(15 / (16 * np.pi))
    return np.stack([np.full_like(x, c0), c1 * y, c1 * z, c1 * x, c2 * x * y, c2 * y * z,
                     c3 * (3 * z * z - 1), c2 * x * z, c4 * (x * x - y * y)], axis=-1)


def sh_irradiance(env):
    """(9, 3) float32: the coefficients whose basis sum at a unit normal n is the irradiance
    E(n) = ∫ L(ω) max(n·ω, 0) dω of the map ``env`` (H, 2H, 3) float32, world frame, to the
    accuracy of 9 terms (Ramamoorthi & Hanrahan: within a few per cent for a map's usual
    content).

    >>> c = sh_irradiance(np.ones((32, 64, 3), np.float32))
    >>> round(float(sh_basis([0.0, 0.0, 1.0]) @ c[:, 0]), 2)  # a uniform sky: E = π
    3.14
    """
    env = check_envmap(env)
    L = np.einsum("hwk,hwc->kc", _weighted_basis(env.shape[0]), env.astype(np.float64))
    return (L * _BAND[:, None]).astype(np.float32)


@functools.lru_cache(maxsize=4)
def _weighted_basis(h):
    """(h, 2h, 9) float64: the basis at an (h, 2h) map's pixel centres times their solid
    angles (read-only; one per map size)."""
    out = sh_basis(pixel_directions(h)) * pixel_solid_angles(h)[..., None]
    out.flags.writeable = False
    return out


def diffuse_ratio(sh, n_pixel, n_geometric):
    """(N,) float64: E(n_pixel) / E(n_geometric) by the SH irradiance ``sh`` (9, 3), luminance
    by channel mean, the numerator at least 0 and the denominator at least ``RATIO_FLOOR`` of
    the map's mean irradiance (the renderer's rule; its NumPy reference). Directions (N, 3)."""
    sh = np.asarray(sh, np.float64).mean(axis=1)
    e_p = np.maximum(sh_basis(n_pixel) @ sh, 0.0)
    # The map's mean irradiance over normals: the DC term's value, sh[0] / (2 √π).
    e_g = np.maximum(sh_basis(n_geometric) @ sh, RATIO_FLOOR * sh[0] * 0.5 / np.sqrt(np.pi))
    return e_p / e_g


def vertex_tangents(vertices, faces, normals, uv):
    """(V, 4) float32 tangents of a mesh's render vertices (the module's convention).

    vertices (V, 3), normals (V, 3) unit, same frame; faces (F, 3) int; uv (V, 2) (u right,
    v up). A vertex whose triangles have no UV extent gets any unit tangent orthogonal to
    its normal, w = 1.

    >>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    >>> t = vertex_tangents(v, [[0, 1, 2]], np.tile([0.0, 0, 1], (3, 1)), v[:, :2])
    >>> t[0].tolist()
    [1.0, 0.0, 0.0, 1.0]
    """
    v = check_array("vertices", vertices, (None, 3), finite=True).astype(np.float64)
    n = check_array("normals", normals, (len(v), 3), finite=True).astype(np.float64)
    uv = check_array("uv", uv, (len(v), 2), finite=True).astype(np.float64)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    e1, e2 = v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    d1, d2 = uv[f[:, 1]] - uv[f[:, 0]], uv[f[:, 2]] - uv[f[:, 0]]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    # ∂P/∂u and ∂P/∂v times det: weighted by the triangle's UV area's sign and size alone.
    s = np.sign(det)[:, None]
    dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) * s
    dpdv = (e2 * d1[:, 0:1] - e1 * d2[:, 0:1]) * s
    t, b = np.zeros_like(v), np.zeros_like(v)
    for k in range(3):
        np.add.at(t, f[:, k], dpdu)
        np.add.at(b, f[:, k], dpdv)
    t -= n * np.sum(t * n, axis=1, keepdims=True)
    length = np.linalg.norm(t, axis=1)
    flat = length < 1e-12 * max(np.abs(v).max(), 1e-30)
    if flat.any():  # any direction orthogonal to n
        other = np.where(np.abs(n[flat, 0:1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
        t[flat] = np.cross(n[flat], other)
        length[flat] = np.linalg.norm(t[flat], axis=1)
    t /= length[:, None]
    w = np.where(np.sum(np.cross(n, t) * b, axis=1) < 0, -1.0, 1.0)
    return np.column_stack([t, w]).astype(np.float32)


@dataclass
class NormalMap:
    """A material's normal texture.

    texture : (H, W, 3) float32, the decoded tangent-space vectors (2 texel - 1, not
        normalised: the renderer normalises after interpolation), row 0 the image's top.
    scale : float, glTF's ``normalTexture.scale`` (x and y multiplied by it).
    source : the file's image (PIL) or None.
    """

    texture: np.ndarray
    scale: float = 1.0
    source: object = None

    def __post_init__(self):
        self.texture = np.ascontiguousarray(check_array(
            "normal texture", self.texture, (None, None, 3), finite=True), np.float32)
        self.scale = float(self.scale)

    @classmethod
    def from_material(cls, material, scale=1.0):
        """The normal map of a trimesh ``PBRMaterial`` (None without a normal texture)."""
        image = getattr(material, "normalTexture", None)
        if image is None:
            return None
        levels = np.asarray(image.convert("RGB"), np.float32) / 255.0
        return cls(levels * 2.0 - 1.0, scale, image)

    def sample(self, uv):
        """(N, 3) float32 tangent-space vectors at ``uv`` (N, 2): the bilinear lookup (the
        renderer's at full resolution), x and y times ``scale``, normalised."""
        t = bilinear_repeat(self.texture, uv).astype(np.float64)
        t[:, :2] *= self.scale
        return (t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)).astype(
            np.float32)

    def normals(self, uv, normals, tangents):
        """(N, 3) float32 unit pixel normals at ``uv`` (N, 2) from interpolated ``normals``
        (N, 3) and ``tangents`` (N, 4) (the renderer's rule, its NumPy reference)."""
        n = np.asarray(normals, np.float64)
        n = n / np.linalg.norm(n, axis=1, keepdims=True)
        t = np.asarray(tangents, np.float64)
        tt = t[:, :3] - n * np.sum(t[:, :3] * n, axis=1, keepdims=True)
        tt /= np.maximum(np.linalg.norm(tt, axis=1, keepdims=True), 1e-12)
        b = np.cross(n, tt) * t[:, 3:4]
        m = self.sample(uv).astype(np.float64)
        p = tt * m[:, 0:1] + b * m[:, 1:2] + n * m[:, 2:3]
        return (p / np.linalg.norm(p, axis=1, keepdims=True)).astype(np.float32)

"""The octahedral hemisphere map: N x N texels over the local upper hemisphere (z = normal).

Convention
----------
For a unit direction d = (x, y, z), z >= 0, in a local frame whose z axis is the normal::

    p = d / (|x| + |y| + z)          # onto the octahedron's upper faces
    (u, v) = (p.x + p.y, p.x - p.y)  # the diamond |p.x| + |p.y| <= 1 turned into [-1, 1]^2

Texel (row i, column j) covers u in [-1 + 2j/N, -1 + 2(j+1)/N] and v in
[-1 + 2i/N, -1 + 2(i+1)/N]; its direction is that of its centre. N is a power of two so 2D Haar
applies. Texel solid angles vary about 5x across the map; :func:`texel_solid_angles` gives them
exactly (they sum to 2 pi).
"""

from functools import lru_cache

import numpy as np

from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param


def _power_of_two(n, what):
    if n & (n - 1):
        raise ParameterError(what, f"hemisphere resolution must be a power of two >= 2, "
                                   f"got {n!r}")
    return n


# N: 64 is the paper's (and precompute's, and the lighting's: they must agree).
RES = Param("res", 64, "hemisphere map resolution N (N x N texels, a power of two)", lo=2,
            rule=_power_of_two, metavar="N")


def check_resolution(n, what="res"):
    """N must be a power of two >= 2 (the declaration :data:`RES`)."""
    return RES.check(n, what)


def uv_to_direction(u, v):
    """(u, v) in [-1, 1]^2 → unit local directions (..., 3), z >= 0, float64."""
    u, v = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(v, np.float64))
    px, py = (u + v) / 2, (u - v) / 2
    d = np.stack([px, py, 1.0 - np.abs(px) - np.abs(py)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def direction_to_uv(d):
    """Local directions (..., 3) with z >= 0 → (u, v), each (...). Directions below the
    horizon are clamped onto it (z = 0)."""
    d = np.asarray(d, np.float64)
    x, y, z = d[..., 0], d[..., 1], np.maximum(d[..., 2], 0.0)
    s = np.abs(x) + np.abs(y) + z
    s = np.where(s > 0, s, 1.0)
    px, py = x / s, y / s
    return np.clip(px + py, -1, 1), np.clip(px - py, -1, 1)


def direction_to_texel(d, n):
    """Local directions (..., 3) → texel (row, col) indices, each (...) int."""
    u, v = direction_to_uv(d)
    col = np.clip(((u + 1) / 2 * n).astype(np.int64), 0, n - 1)
    row = np.clip(((v + 1) / 2 * n).astype(np.int64), 0, n - 1)
    return row, col


@lru_cache(maxsize=8)
def _directions(n):
    c = -1 + (2 * np.arange(n) + 1) / n
    d = uv_to_direction(c[None, :], c[:, None])
    d.setflags(write=False)
    return d


def texel_directions(n):
    """Directions of the texel centres: (N, N, 3) float64 (read-only), local frame."""
    return _directions(check_resolution(n))


def _triangle_solid_angle(a, b, c):
    """Solid angle of spherical triangles with unit vertices a, b, c (..., 3) (Van Oosterom
    and Strackee 1983)."""
    num = np.abs(np.einsum("...i,...i->...", a, np.cross(b, c)))
    den = (1 + np.einsum("...i,...i->...", a, b) + np.einsum("...i,...i->...", b, c)
           + np.einsum("...i,...i->...", c, a))
    return 2 * np.arctan2(num, den)


@lru_cache(maxsize=8)
def _solid_angles(n):
    e = -1 + 2 * np.arange(n + 1) / n
    corners = uv_to_direction(e[None, :], e[:, None])  # (n+1, n+1, 3), [row(v), col(u)]
    c00, c01 = corners[:-1, :-1], corners[:-1, 1:]
    c10, c11 = corners[1:, :-1], corners[1:, 1:]
    # The octahedron's face edges run along u = v and u = -v through texel corners. Split
    # each texel along the diagonal lying on such an edge (any diagonal off them), so each
    # half lies on one face: there its edges are great-circle arcs and the formula is exact.
    uc = -1 + (2 * np.arange(n) + 1) / n
    on_anti = np.abs(uc[None, :] + uc[:, None]) < 1.5 / n  # texel cut by u = -v
    main = _triangle_solid_angle(c00, c01, c11) + _triangle_solid_angle(c00, c11, c10)
    anti = _triangle_solid_angle(c01, c11, c10) + _triangle_solid_angle(c01, c10, c00)
    sa = np.where(on_anti, anti, main)
    sa.setflags(write=False)
    return sa


def texel_solid_angles(n):
    """Exact solid angle of each texel: (N, N) float64 (read-only), sums to 2 pi."""
    return _solid_angles(check_resolution(n))

"""The octahedral sphere map: the grid of normals the lighting stage is computed on.

Convention
----------
For a unit normal n = (x, y, z)::

    p = n / (|x| + |y| + |z|)
    z >= 0:  (u, v) = (p.x, p.y)
    z <  0:  (u, v) = ((1 - |p.y|) sign(p.x), (1 - |p.x|) sign(p.y))     # folded

with sign(0) = +1, onto the square [-1, 1]^2. A G x G grid has cell (row i, column j) centred
at u = -1 + (2j + 1)/G, v = -1 + (2i + 1)/G; grid normal index g = i G + j.

The folded border is mirrored: the point (1, v) is the point (1, -v), and (u, 1) is (-u, 1), so a
cell just outside the square is a cell inside, reflected: column G is column G - 1 on row
G - 1 - i, row -1 is row 0 on column G - 1 - j, and the corner beyond (-1, -1) is cell
(G - 1, G - 1) (all four corners are -Z). :func:`bilinear` wraps its four neighbours that way,
so interpolation is continuous across the whole sphere.
"""

from functools import lru_cache

import numpy as np

from ar_relight.core.validate import check_array, check_int


def _sign(x):
    return np.where(x >= 0, 1.0, -1.0)


def encode(n):
    """Unit normals (..., 3) → (u, v), each (...) float64 in [-1, 1]."""
    n = np.asarray(n, np.float64)
    check_array("n", n, (*n.shape[:-1], 3))
    s = np.abs(n).sum(axis=-1)
    s = np.where(s > 0, s, 1.0)
    px, py = n[..., 0] / s, n[..., 1] / s
    lower = n[..., 2] < 0
    u = np.where(lower, (1 - np.abs(py)) * _sign(px), px)
    v = np.where(lower, (1 - np.abs(px)) * _sign(py), py)
    return u, v


def decode(u, v):
    """(u, v) in [-1, 1]^2 → unit normals (..., 3) float64."""
    u, v = np.broadcast_arrays(np.asarray(u, np.float64), np.asarray(v, np.float64))
    z = 1 - np.abs(u) - np.abs(v)
    lower = z < 0
    x = np.where(lower, (1 - np.abs(v)) * _sign(u), u)
    y = np.where(lower, (1 - np.abs(u)) * _sign(v), v)
    n = np.stack([x, y, z], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


MIN_GRID = 2  # one cell per octahedron face pair: below it bilinear has no neighbours


def check_grid(g, what="grid"):
    """G must be an integer >= MIN_GRID."""
    return check_int(g, what, MIN_GRID)


@lru_cache(maxsize=8)
def _grid_normals(g):
    c = -1 + (2 * np.arange(g) + 1) / g
    n = decode(c[None, :], c[:, None]).reshape(-1, 3)
    n.setflags(write=False)
    return n


def grid_normals(g):
    """Normals at the cell centres: (G * G, 3) float64 (read-only), index g = row * G + col."""
    return _grid_normals(check_grid(g))


def _wrap(i, j, g):
    """Fold ghost cells (index -1 or G) back into the square: mirrored border."""
    out_j = (j < 0) | (j >= g)
    i = np.where(out_j, g - 1 - i, i)
    j = np.clip(j, 0, g - 1)
    out_i = (i < 0) | (i >= g)
    j = np.where(out_i, g - 1 - j, j)
    i = np.clip(i, 0, g - 1)
    return i, j


def bilinear(n, g):
    """Bilinear neighbours of unit normals on the G x G grid.

    Parameters
    ----------
    n : (K, 3) float, unit normals, world frame.
    g : grid size G.

    Returns
    -------
    index : (K, 4) int64 grid normal indices (row * G + col), wrapped across the border.
    weight : (K, 4) float64, non-negative, summing to 1 per row.
    """
    g = check_grid(g)
    n = check_array("n", np.asarray(n, np.float64), (None, 3))
    u, v = encode(n)
    x = (u + 1) / 2 * g - 0.5
    y = (v + 1) / 2 * g - 0.5
    j0, i0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = x - j0, y - i0
    index, weight = [], []
    for di, wy in ((0, 1 - fy), (1, fy)):
        for dj, wx in ((0, 1 - fx), (1, fx)):
            i, j = _wrap(i0 + di, j0 + dj, g)
            index.append(i * g + j)
            weight.append(wy * wx)
    return np.stack(index, axis=1), np.stack(weight, axis=1)

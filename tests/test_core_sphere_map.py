"""The octahedral sphere map of the normal grid: round trip, pinned convention, and bilinear
interpolation that stays continuous across the folded border."""

import numpy as np
import pytest

from ar_relight.core.errors import InputError
from ar_relight.core.sphere_map import bilinear, check_grid, decode, encode, grid_normals


def _unit(rng, k):
    d = rng.normal(size=(k, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_round_trip_and_pinned_convention():
    rng = np.random.default_rng(1)
    n = np.concatenate([_unit(rng, 5000), np.eye(3), -np.eye(3),
                        [[0.6, 0, -0.8], [0, -0.6, -0.8], [-0.6, 0, -0.8]]])  # on the folds
    u, v = encode(n)
    assert np.all(np.abs(u) <= 1) and np.all(np.abs(v) <= 1)
    np.testing.assert_allclose(decode(u, v), n, atol=1e-12)
    # Upper half is the plain projection; -Z sits on the four corners.
    np.testing.assert_allclose(np.stack(encode([0, 0, 1])), [0, 0])
    np.testing.assert_allclose(np.stack(encode([1, 0, 0])), [1, 0])
    for cu, cv in ((1, 1), (-1, 1), (1, -1), (-1, -1)):
        np.testing.assert_allclose(decode(cu, cv), [0, 0, -1], atol=1e-12)
    # The mirrored border: (1, v) and (1, -v) are the same normal.
    t = np.linspace(-1, 1, 9)
    np.testing.assert_allclose(decode(np.ones(9), t), decode(np.ones(9), -t), atol=1e-12)
    np.testing.assert_allclose(decode(t, np.ones(9)), decode(-t, np.ones(9)), atol=1e-12)


def test_grid_normals_are_the_cell_centres():
    g = 8
    n = grid_normals(g)
    assert n.shape == (64, 3)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-12)
    u, v = encode(n)
    np.testing.assert_allclose(u.reshape(g, g)[0], -1 + (2 * np.arange(g) + 1) / g, atol=1e-12)
    np.testing.assert_allclose(v.reshape(g, g)[:, 0], -1 + (2 * np.arange(g) + 1) / g,
                               atol=1e-12)
    idx, w = bilinear(n, g)  # a grid normal interpolates to itself
    np.testing.assert_allclose(w.max(axis=1), 1, atol=1e-9)
    np.testing.assert_array_equal(idx[np.arange(64), w.argmax(axis=1)], np.arange(64))


@pytest.mark.parametrize("g", [8, 32])
def test_bilinear_error_is_no_worse_across_the_border(g):
    """Interpolating the grid normals themselves reproduces n to first order in the cell size:
    the map has creases (the octahedron's edges, x = 0 or y = 0) where its derivative jumps,
    so a blend across one is off by O(1/G) (measured 1.19-1.25 / G for G = 8..64). Cells next to
    the folded border use wrapped (ghost) neighbours; a wrong wrap would pull in a normal far
    away, an O(1) error. So: the same first-order bound, and the border no worse than inside."""
    rng = np.random.default_rng(2)
    n = _unit(rng, 20000)
    idx, w = bilinear(n, g)
    assert np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=1), 1, atol=1e-12)
    err = np.linalg.norm((w[..., None] * grid_normals(g)[idx]).sum(axis=1) - n, axis=1)
    assert err.max() < 1.4 / g
    u, v = encode(n)
    border = (np.abs(u) > 1 - 1 / g) | (np.abs(v) > 1 - 1 / g)  # uses ghost cells
    assert border.sum() > 100
    assert err[border].max() <= err[~border].max() * 1.05


def test_bilinear_is_continuous_across_each_fold():
    g = 16
    eps = 1e-9
    for base in ([0.6, eps, -0.8], [eps, 0.6, -0.8], [-0.6, eps, -0.8], [eps, -0.6, -0.8],
                 [eps, eps, -1.0]):
        a = np.array(base)
        b = a.copy()
        b[:2] = np.where(np.abs(b[:2]) < 1e-6, -b[:2], b[:2])  # step across the fold
        pa, pb = (x / np.linalg.norm(x) for x in (a, b))
        fa = [(w[..., None] * grid_normals(g)[i]).sum(1) for i, w in [bilinear(pa[None], g)]]
        fb = [(w[..., None] * grid_normals(g)[i]).sum(1) for i, w in [bilinear(pb[None], g)]]
        np.testing.assert_allclose(fa[0], fb[0], atol=1e-6)


def test_bad_grid_size_is_refused():
    for bad in (1, 0, 2.5, "32"):
        with pytest.raises(InputError, match="grid"):
            check_grid(bad)

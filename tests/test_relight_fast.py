"""The paper's relighter, fast paths: the vector dot products and the coarse version against
NumPy, the rows it skips, the prepared map, the fidelities, the budget and the shading setting."""

import numpy as np
import pytest
import trimesh

from ar_relight.core.equirect import REC709_LUMINANCE, pixel_directions
from ar_relight.core.errors import ParameterError
from ar_relight.core.frame import chart, frame
from ar_relight.core.hemisphere import direction_to_texel
from ar_relight.core.sphere_map import bilinear
from ar_relight.lighting import LightingGrid
from ar_relight.lighting.grid import build_footprints, integrate_reference, resample_env
from ar_relight.lighting.prepare import prepare_map
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.plane import support_plane
from ar_relight.prt.precompute import precompute
from ar_relight.relight.paper import (
    SHADING,
    GridRelighter,
    Reordered,
    dot_products,
    dot_reference,
)
from ar_relight.relight.shadow import ShadowRatio

U = 2.0**-24  # float32 unit roundoff


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A ball over a box on the table, res 32: open, partly and heavily occluded vertices."""
    tmp = tmp_path_factory.mktemp("scene")
    ball = trimesh.creation.icosphere(2, radius=0.15)
    ball.apply_translation((0.05, 0.0, 0.35))
    box = trimesh.creation.box((0.4, 0.3, 0.2))
    box.apply_translation((0, 0, 0.1))
    path = tmp / "scene.ply"
    trimesh.util.concatenate([ball, box]).export(path)
    m = load_mesh(path)
    tr = precompute(m, res=32, out=tmp / "scene.npz", workers=1).transfer
    assert 0 < tr.open.sum() < tr.n_vertices
    return m, tr


def _env(h=32, seed=3):
    rng = np.random.default_rng(seed)
    d = pixel_directions(h)
    sky = 1.0 + 8.0 * np.clip(d @ np.array([0.3, -0.2, 0.93]), 0, 1) ** 6
    return (sky[..., None] * rng.uniform(0.5, 1.5, (h, 2 * h, 3))).astype(np.float32)


def _rounding_bound(transfer, rows, weights, coefficients, coarse_res=None):
    """Per vertex (V, 1): n u sum_j w_j sum_e |v_e L_j[i_e]| with n the longest chain of
    dependent float32 FMAs (half a vertex's entries, then the blend): the bound of recursive
    summation, |error| <= n u sum |terms|."""
    absolute = type(transfer).__new__(type(transfer))
    absolute.__dict__.update(transfer.__dict__)
    absolute.value = np.abs(transfer.value)
    sums = dot_reference(absolute, rows, np.abs(weights), np.abs(coefficients),
                         coarse_res=coarse_res)
    n = np.diff(transfer.offsets).max() // 2 + 16
    return (n * U * sums).max(axis=1, keepdims=True) + 1e-30


@pytest.mark.parametrize("coarse", [False, True])
def test_dot_kernels_match_the_numpy_reference(scene, coarse):
    m, tr = scene
    r = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=16, sources=0)
    lit = r.lighting(_env(), "coarse" if coarse else "full")
    cres = r.coarse_res if coarse else None
    got = dot_products(r.sorted, r.rows, r.weights, lit.coefficients, coarse_res=cres)
    want = dot_reference(r.sorted, r.rows, r.weights, lit.coefficients, coarse_res=cres)
    bound = _rounding_bound(r.sorted, r.rows, r.weights, lit.coefficients, cres)
    assert np.all(np.abs(got - want) <= bound)


def test_the_one_row_kernel_matches_the_numpy_reference(scene):
    """The shadow plane's kernel (one lighting row for every vertex) against the reference of
    the four-row one with weights (1, 0, 0, 0), within float32 summation's bound."""
    from ar_relight.relight.kernels import one_row_kernel

    m, tr = scene
    r = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=16, sources=0)
    lit = r.lighting(_env(), "full")
    k = tr.n_vertices
    rows = np.full((k, 4), 5, np.int32)
    weights = np.zeros((k, 4), np.float32)
    weights[:, 0] = 1.0
    want = dot_reference(tr, rows, weights, lit.coefficients)
    got = np.empty((k, 3), np.float32)
    one_row_kernel()(tr.offsets, tr.index, tr.value, tr.open, lit.coefficients[5], tr.res, got)
    assert np.all(np.abs(got - want) <= _rounding_bound(tr, rows, weights, lit.coefficients))
    assert tr.open.any() and (~tr.open).any()


def test_coarse_entries_come_first_with_their_count(scene):
    _, tr = scene
    order = np.random.default_rng(0).permutation(tr.n_vertices)
    s = Reordered(tr, order, coarse_res=8)
    plain = Reordered(tr, order)
    assert s.n_coarse.dtype == np.int32 and plain.n_coarse is None
    for v in range(s.n_vertices):
        a, b = s.offsets[v], s.offsets[v + 1]
        idx = s.index[a:b].astype(np.int64)
        corner = (idx // 32 < 8) & (idx % 32 < 8)
        k = s.n_coarse[v]
        assert corner[:k].all() and not corner[k:].any()
        # The same entries as the transfer's, each group in its stored order.
        pa, pb = plain.offsets[v], plain.offsets[v + 1]
        pidx = plain.index[pa:pb].astype(np.int64)
        pcorner = (pidx // 32 < 8) & (pidx % 32 < 8)
        np.testing.assert_array_equal(idx, np.concatenate([pidx[pcorner], pidx[~pcorner]]))
        np.testing.assert_array_equal(s.value[a:b], np.concatenate(
            [plain.value[pa:pb][pcorner], plain.value[pa:pb][~pcorner]]))


def test_the_coarse_version_is_coarse_lighting_times_coarse_transfer(scene):
    """NumPy from scratch: the coarse lighting is the n x n hemisphere's integral of the map at
    the coarse height (times n / N), Haar-transformed; each vertex's coarse shading is its
    transfer's n x n corner dotted with the bilinear blend of that lighting's rows."""
    m, tr = scene
    r = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=32, sources=0)
    n, big = r.coarse_res, tr.res
    env = _env()
    lit = r.lighting(env, "coarse")
    assert lit.fidelity == "coarse" and lit.coefficients.shape[1:] == (n * n, 3)
    small = resample_env(resample_env(env, 32).reshape(32, 64, 3), r.coarse_env_height)
    lighting = integrate_reference(r.coarse_grid.footprints, small.astype(np.float64), n)
    lighting *= n / big
    # The relighter's own lighting against it: float32 sums of a few terms per texel.
    np.testing.assert_allclose(lit.coefficients, lighting, rtol=0,
                               atol=1e-5 * np.abs(lighting).max())
    cells, weights = bilinear(m.normals, 8)
    rows = r.grid.row_of[chart(m.normals, 2)[:, None], cells]
    dense = tr.dense().reshape(tr.n_vertices, big, big)[:, :n, :n].reshape(tr.n_vertices, -1)
    want = np.einsum("vj,vt,vjtc->vc", weights, dense.astype(np.float64), lighting[rows])
    want *= m.albedo / np.pi
    got = r.shade(lit)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5 * np.abs(want).max())


def test_skipped_rows_give_the_numbers_of_every_row(scene):
    """The relighter makes only the rows its vertices interpolate; shading with a grid that has
    every row gives the same radiance, bit for bit."""
    m, tr = scene
    r = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=16, sources=0)
    full = LightingGrid(grid=8, res=tr.res, env_height=16, charts=2)
    assert r.grid.n_grid_rows < full.n_grid_rows == r.grid.n_reach_rows
    env = _env()
    cells, _ = bilinear(m.normals, 8)
    rows = full.row_of[chart(m.normals, 2)[:, None], cells][r.order]
    want = dot_products(r.sorted, rows, r.weights, full.compute(env).coefficients, r.order)
    want *= m.albedo / np.float32(np.pi)
    np.testing.assert_array_equal(r.shade(r.lighting(env)), np.clip(want, 0, None))


def test_a_prepared_map_gives_the_raw_map_numbers(scene):
    m, tr = scene
    r = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=16, sources=4)
    env = _env(64)
    env[5, 9] = 5e3  # a lamp for the split
    for fidelity in r.fidelities:
        raw = r.lighting(env, fidelity)
        raw_c, raw_rad = raw.coefficients.copy(), r.shade(raw).copy()
        prep = r.lighting(r.prepare(env), fidelity)
        assert prep.fidelity == raw.fidelity == fidelity
        np.testing.assert_array_equal(prep.coefficients, raw_c)
        np.testing.assert_array_equal(prep.source_power, raw.source_power)
        np.testing.assert_array_equal(r.shade(prep), raw_rad)
    plane = support_plane(m.vertices, m.faces, n=12, res=tr.res)
    shadow = ShadowRatio(plane, env_height=16)
    np.testing.assert_array_equal(shadow.ratio(env), shadow.ratio(prepare_map(env, 16)))
    assert shadow.ratio(env).min() < 0.9  # the box shadows part of the plane


def test_the_shadow_adds_split_sources_exactly(scene):
    """With sources split off, the ratio is Y(<V, L_rest(+Z)> + sum_s P_s cos_s V(t_s)) over
    Y(<1, L_rest(+Z)> + sum_s P_s cos_s), each source at its pixel's centre (NumPy)."""
    m, tr = scene
    plane = support_plane(m.vertices, m.faces, n=12, res=tr.res)
    shadow = ShadowRatio(plane, env_height=16)
    env = _env(64)
    env[8, 20] = 2e4
    env[20, 90] = 1e4
    prep = prepare_map(env, 16, sources=3)
    up = np.array([[0.0, 0.0, 1.0]])
    fp = build_footprints(up, tr.res, 16, 4)
    lit = integrate_reference(fp, prep.small.astype(np.float64), tr.res)[0]
    vis = plane.transfer.dense().reshape(plane.transfer.n_vertices, -1).astype(np.float64)
    local = prep.source_dirs.astype(np.float64) @ frame(up, tr.charts)[0].T
    row, col = direction_to_texel(local, tr.res)
    above = local[:, 2] > 0
    img = plane.transfer.visibility().reshape(len(vis), -1) > 0.5
    p_cos = prep.source_power * np.clip(local[:, 2], 0, None)[:, None]
    src = img[:, (row * tr.res + col)[above]] @ p_cos[above]
    y = np.asarray(REC709_LUMINANCE)
    want = ((vis @ lit) + src) @ y / ((tr.res * lit[0] + p_cos.sum(axis=0)) @ y)
    # float32 sums of a few hundred terms in the relighter: 1e-5 of a ratio in [0, 1].
    np.testing.assert_allclose(shadow.ratio(prep), np.clip(want, 0, 1), rtol=0, atol=2e-5)
    assert not np.allclose(shadow.ratio(prep), shadow.ratio(env), atol=1e-3)


def test_fidelities_and_their_buffers(scene):
    m, tr = scene
    r = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=16)
    assert r.fidelities == ("coarse", "full")
    ones = np.ones((16, 32, 3), np.float32)
    assert r.lighting(ones).fidelity == "full"
    with pytest.raises(ParameterError, match=r"^fidelity"):
        r.lighting(ones, "medium")
    # Each fidelity keeps two buffers: a lighting stays valid until the call after next of
    # its own fidelity, whatever the other one does meanwhile.
    a = r.lighting(ones, "coarse")
    want = r.shade(a).copy()
    r.lighting(ones * 2, "full")
    r.lighting(ones * 3, "full")
    b = r.lighting(ones * 4, "coarse")
    np.testing.assert_array_equal(r.shade(a), want)
    c = r.lighting(ones * 5, "coarse")
    assert c.coefficients is a.coefficients and b.coefficients is not a.coefficients


def test_white_furnace_in_both_fidelities(scene):
    """Under a uniform sky an open vertex receives pi E / pi = albedo x 1 in both versions:
    the coarse corner keeps the DC term, and the DC is all an open vertex has."""
    m, tr = scene
    r = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=32, sources=0)
    env = np.ones((32, 64, 3), np.float32)
    for fidelity in r.fidelities:
        rad = r.shade(r.lighting(env, fidelity))
        # Quadrature of the integration, 1e-4 (test_lighting_grid), at each fidelity's height.
        np.testing.assert_allclose(rad[tr.open], m.albedo[tr.open], rtol=2e-3)


def test_the_budget_is_the_transfer_truncation_and_keeps_the_lighting(scene):
    m, tr = scene
    r = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=16)
    assert r.budget is None and r.budget_keeps_lighting is True
    lit = r.lighting(_env())
    full = r.shade(lit).copy()
    r.set_budget(8)
    assert r.budget == 8 == r.transfer_coeffs
    cut = r.shade(lit).copy()
    assert not np.array_equal(cut, full)
    r.set_transfer_coeffs(8)
    np.testing.assert_array_equal(r.shade(lit), cut)
    r.set_budget(None)
    np.testing.assert_array_equal(r.shade(lit), full)
    with pytest.raises(ParameterError, match=r"^transfer_coeffs"):
        r.set_budget(0)


def test_the_shading_setting(scene):
    m, tr = scene
    assert SHADING.default == "cpu" and SHADING.choices == ("cpu", "gl")
    assert GridRelighter(tr, m.normals, m.albedo, grid=4, env_height=8,
                         shading="cpu").shading == "cpu"
    with pytest.raises(ParameterError, match=r"^shading: must be one of cpu, gl, got 'metal'"):
        GridRelighter(tr, m.normals, m.albedo, grid=4, env_height=8, shading="metal")

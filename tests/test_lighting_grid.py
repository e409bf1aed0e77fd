"""The lighting grid: energy-conserving texel integration, its Haar transform, truncation."""

import numpy as np
import pytest

from ar_relight.core.equirect import pixel_directions, pixel_solid_angles
from ar_relight.core.errors import InputError
from ar_relight.core.frame import chart, frame
from ar_relight.core.haar import haar2d, ihaar2d
from ar_relight.core.hemisphere import direction_to_texel
from ar_relight.core.sphere_map import bilinear, grid_normals
from ar_relight.lighting import LightingGrid, build_footprints
from ar_relight.lighting.grid import integrate_footprints, resample_env


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _reference(normal, env, res, subsamples):
    """The integral per texel by plain NumPy: every sub-pixel into its texel."""
    h = env.shape[0]
    s = subsamples
    d = pixel_directions(h * s).reshape(-1, 3)
    om = pixel_solid_angles(h * s).reshape(-1)
    rad = np.repeat(np.repeat(env, s, axis=0), s, axis=1).reshape(-1, 3)
    local = d @ frame(normal).T
    up = local[:, 2] > 0
    r, c = direction_to_texel(local[up], res)
    out = np.zeros((res * res, 3))
    np.add.at(out, r * res + c, rad[up] * (om[up] * local[up, 2])[:, None])
    return out


def test_integration_matches_a_numpy_reference_and_haar_matches_core():
    rng = np.random.default_rng(0)
    env = rng.random((8, 16, 3)).astype(np.float32) * 5
    normals = np.concatenate([_unit(rng.normal(size=(5, 3))), [[0, 0, 1], [0, 0, -1]]])
    res, s = 16, 3
    fp = build_footprints(normals, res, 8, s)
    for stages in (True, False):
        out = np.empty((len(normals), res * res, 3), np.float32)
        integrate_footprints(fp, resample_env(env, 8), res, out, stages=stages)
        for k, n in enumerate(normals):
            ref = _reference(n, env, res, s).reshape(res, res, 3)
            want = haar2d(ref.transpose(2, 0, 1).astype(np.float32))
            got = out[k].reshape(res, res, 3).transpose(2, 0, 1)
            # float32 sums of ~50 terms per texel, then 4 Haar levels: ~1e-6 relative.
            np.testing.assert_allclose(got, want, atol=2e-5 * np.abs(want).max())


def test_white_furnace_every_normal_receives_pi():
    g = LightingGrid(grid=8, res=32, env_height=32, subsamples=4)
    lit = g.compute(np.ones((32, 64, 3), np.float32))
    # DC of the orthonormal transform = sum / N, and the texels sum to the cosine integral pi.
    # Sub-pixels straddling the horizon are in or out by their centre: |cos| there is below
    # half a sub-pixel (0.35 deg, 0.006), over a band of ~1/500 of the hemisphere: < 1e-4.
    np.testing.assert_allclose(lit.coefficients[:, 0, :] * 32 / np.pi, 1, rtol=1e-4)


@pytest.mark.parametrize("elevation_deg", [80.0, 45.0, 12.0])
def test_a_small_sun_keeps_its_power_as_it_moves_across_texels(elevation_deg):
    """A sun 1/16 of a map pixel wide, moved in 0.2 degree steps across several texels: the
    irradiance it gives the +Z normal follows Phi cos(theta) with no flicker."""
    h = 256
    om = pixel_solid_angles(h)
    g = LightingGrid(grid=4, res=64, env_height=64, subsamples=4,
                     extra_normals=[[0.0, 0.0, 1.0]])
    got, want = [], []
    for az in np.radians(np.arange(0, 8, 0.2)):
        theta = np.radians(90 - elevation_deg)
        env = np.zeros((h, 2 * h, 3), np.float32)
        i = min(int(theta / np.pi * h), h - 1)
        j = int((az / (2 * np.pi)) % 1 * 2 * h)
        env[i, j] = 1.0 / om[i, j]  # power 1
        lit = g.compute(env)
        got.append(lit.extra[0, 0, 1] * 64)  # DC * N = sum of the texels = irradiance
        pd = pixel_directions(h)[i, j]
        want.append(pd[2])
    got, want = np.array(got), np.array(want)
    # The sun's power is spread over its 2.8-degree pixel at the integration's resolution; the
    # cosine across that pixel varies by sin(theta) * 1.4 degrees at most (0.025 relative
    # at 12 degrees elevation, where cos is smallest).
    tol = np.sin(np.radians(90 - elevation_deg)) * np.radians(1.5) / np.cos(
        np.radians(90 - elevation_deg))
    np.testing.assert_allclose(got, want, rtol=tol + 1e-5)
    assert np.abs(np.diff(got)).max() <= np.abs(np.diff(want)).max() + tol * want.max()


def test_truncation_keeps_the_largest_coefficients():
    rng = np.random.default_rng(3)
    env = rng.random((32, 64, 3)).astype(np.float32)
    full = LightingGrid(grid=4, res=16, env_height=32).compute(env).coefficients
    cut = LightingGrid(grid=4, res=16, env_height=32, keep=20).compute(env).coefficients
    lum = np.abs(full @ np.array([0.2126, 0.7152, 0.0722], np.float32))
    for k in range(len(full)):
        kept = np.flatnonzero(np.any(cut[k] != 0, axis=1))
        assert len(kept) == 20
        assert lum[k, kept].min() >= np.sort(lum[k])[-20] - 1e-6
        np.testing.assert_array_equal(cut[k, kept], full[k, kept])


def test_outputs_are_finite_for_stiff_maps():
    h = 64
    env = np.full((h, 2 * h, 3), 1e-3, np.float32)
    env[20, 40] = 1e9  # a sun 1e12 x the rest
    g = LightingGrid(grid=8, res=32, env_height=32)
    for e in (env, np.zeros_like(env)):
        c = g.compute(e).coefficients
        assert np.all(np.isfinite(c))
    assert np.all(g.compute(np.zeros_like(env)).coefficients == 0)
    # Energy is kept even when one pixel holds nearly all of it.
    sun = g.compute(env).coefficients
    img = ihaar2d(sun[:64, :, 1].reshape(-1, 32, 32))
    assert np.all(img >= -1e-6 * img.max())


def test_grid_rows_in_one_chart_and_in_two():
    env = np.random.default_rng(4).random((16, 32, 3)).astype(np.float32)
    one = LightingGrid(grid=4, res=8, env_height=16, extra_normals=[[0, 0, -1.0]], charts=1)
    assert one.n_normals == 17 and one.n_grid_rows == 16
    np.testing.assert_array_equal(one.row_of, np.arange(16)[None])
    other = LightingGrid(grid=2, res=8, env_height=16, charts=1,
                         extra_normals=np.concatenate([grid_normals(4), [[0, 0, -1.0]]]))
    np.testing.assert_allclose(one.compute(env).coefficients, other.compute(env).coefficients[4:],
                               rtol=1e-6, atol=1e-7)

    g = 16
    two = LightingGrid(grid=g, res=8, env_height=16, charts=2)
    # Each chart covers its hemisphere and a margin of about two cells: well under 2 G^2 rows.
    assert g * g < two.n_grid_rows < g * g + 12 * g
    rng = np.random.default_rng(6)
    n = rng.normal(size=(20000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    cells, _ = bilinear(n, g)
    assert np.all(two.row_of[chart(n, 2)[:, None], cells] >= 0)
    # A grid normal's row in its own chart is its lighting in frame(n, 2), as an extra normal's.
    gn = grid_normals(g)
    pick = [int(np.argmax(gn[:, 2])), int(np.argmin(gn[:, 2])), 3]
    ref = LightingGrid(grid=2, res=8, env_height=16, charts=2, extra_normals=gn[pick])
    lit, want = two.compute(env), ref.compute(env).extra
    for k, i in enumerate(pick):
        row = two.row_of[chart(gn[i], 2), i]
        np.testing.assert_allclose(lit.coefficients[row], want[k], rtol=1e-5, atol=1e-6)


def test_bad_parameters_are_refused():
    with pytest.raises(InputError, match="res"):
        LightingGrid(res=48)
    with pytest.raises(InputError, match="subsamples"):
        LightingGrid(grid=2, subsamples=0)
    with pytest.raises(InputError, match="keep"):
        LightingGrid(grid=2, res=8, keep=65)
    with pytest.raises(Exception, match=r"env.*\(8, 16, 3\)"):
        LightingGrid(grid=2, res=8, env_height=8).compute(np.zeros((8, 10, 3), np.float32))


def _max_entries_per_texel(fp, res):
    k = len(fp.offsets) - 1
    normal = np.repeat(np.arange(k), np.diff(fp.offsets))
    return int(np.bincount(normal * res * res + fp.texel.astype(np.int64)).max())


@pytest.mark.parametrize(("res", "env_height", "subsamples"), [(64, 32, 4), (16, 16, 2)])
def test_the_vector_kernels_match_their_numpy_reference(res, env_height, subsamples):
    """The four-lane integration and Haar (fused and as two passes) against NumPy in float64,
    entry by entry. Each texel is a float32 sum of at most m non-negative terms (relative
    error <= m u, u = 2^-24), and each of the log2 N Haar levels adds at most 2 u of the
    magnitudes it combines; a coefficient's magnitudes are at most N x the largest texel."""
    from ar_relight.lighting.grid import integrate_reference

    rng = np.random.default_rng(7)
    env = (rng.random((env_height, 2 * env_height, 3)) ** 4 * 30).astype(np.float32)
    normals = np.concatenate([_unit(rng.normal(size=(9, 3))), [[0, 0, 1], [0, 0, -1]]])
    fp = build_footprints(normals, res, env_height, subsamples)
    small = resample_env(env, env_height)
    ref = integrate_reference(fp, small.astype(np.float64), res)
    img = np.zeros((len(normals), res * res, 3))
    np.add.at(img, (np.repeat(np.arange(len(normals)), np.diff(fp.offsets)),
                    fp.texel.astype(np.int64)),
              fp.weight[:, None].astype(np.float64) * small[fp.pixel.astype(np.int64)])
    m = _max_entries_per_texel(fp, res)
    tol = (m + 2 * np.log2(res)) * 2.0**-24 * res * img.max()
    for stages in (False, True):
        out = np.empty((len(normals), res * res, 3), np.float32)
        integrate_footprints(fp, small, res, out, stages=stages)
        np.testing.assert_allclose(out, ref, rtol=0, atol=tol)


def test_rows_are_written_through_masked_stores_only():
    """The kernels write a (K, N*N, 3) array three floats per texel: the float after the last
    row (a sentinel) is never touched, and a row's neighbours are not clobbered."""
    from ar_relight.lighting.grid import integrate_reference

    fp = build_footprints([[0, 0, 1.0], [1.0, 0, 0]], 8, 8, 2)
    small = resample_env(np.random.default_rng(1).random((8, 16, 3)).astype(np.float32), 8)
    ref = integrate_reference(fp, small.astype(np.float64), 8)
    for stages in (False, True):
        buf = np.full(2 * 64 * 3 + 1, -7.0, np.float32)
        out = buf[:-1].reshape(2, 64, 3)
        integrate_footprints(fp, small, 8, out, stages=stages)
        assert buf[-1] == -7.0
        # float32 rounding of a few terms per texel (the test above argues the bound).
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-6 * np.abs(ref).max())


def test_only_the_cells_asked_for_get_rows_and_they_are_the_same_rows():
    g = 8
    env = np.random.default_rng(2).random((16, 32, 3)).astype(np.float32)
    full = LightingGrid(grid=g, res=8, env_height=16, charts=2)
    used = np.zeros((2, g * g), bool)
    used[0, [0, 5, 17, 40]] = True
    used[1, [3, 5, 63]] = True
    part = LightingGrid(grid=g, res=8, env_height=16, charts=2, used_cells=used)
    assert part.n_reach_rows == full.n_grid_rows
    reach = full.row_of >= 0
    assert part.n_grid_rows == int((reach & used).sum()) < full.n_grid_rows
    assert np.all((part.row_of >= 0) == (reach & used))
    a, b = full.compute(env).coefficients, part.compute(env).coefficients
    c, cell = np.nonzero(part.row_of >= 0)
    # The same footprints through the same kernel: the same numbers, bit for bit.
    np.testing.assert_array_equal(b[part.row_of[c, cell]], a[full.row_of[c, cell]])


def test_the_coarse_hemisphere_is_the_corner_of_the_full_transform():
    """Integrated into an n x n hemisphere, the lighting's Haar transform times n / N is the
    n x n corner of the N x N one's Mallat layout (each coarse texel is exactly 4 x 4 fine
    ones: the texel of a direction at N is floor(N x) and at n = N/4 floor(N x) // 4).
    Both are float32 sums of the same terms in another order: m u relative of the texels."""
    rng = np.random.default_rng(11)
    env = (rng.random((16, 32, 3)) ** 3 * 10).astype(np.float32)
    normals = np.concatenate([_unit(rng.normal(size=(6, 3))), [[0, 0, 1.0]]])
    fine = LightingGrid(grid=2, res=64, env_height=16, extra_normals=normals).compute(env)
    coarse = LightingGrid(grid=2, res=16, env_height=16, extra_normals=normals).compute(env)
    corner = fine.coefficients.reshape(-1, 64, 64, 3)[:, :16, :16].reshape(-1, 256, 3)
    np.testing.assert_allclose(coarse.coefficients * 0.25, corner, rtol=0,
                               atol=1e-5 * np.abs(corner).max())


def test_arrays_the_vector_kernels_cannot_address_are_refused():
    """The kernels step through rows of 3 (or 4) floats by a constant stride: any other layout
    is refused before a kernel runs, naming the array."""
    from ar_relight.core.errors import ArRelightError

    fp = build_footprints([[0, 0, 1.0]], 8, 8, 1)
    small = resample_env(np.ones((8, 16, 3), np.float32), 8)
    for out, what in ((np.empty((1, 64, 4), np.float32), "out"),
                      (np.empty((1, 64, 6), np.float32)[:, :, ::2], "out"),
                      (np.empty((1, 64, 3), np.float64), "out")):
        with pytest.raises(ArRelightError, match=f"^{what}"):
            integrate_footprints(fp, small, 8, out)
    with pytest.raises(ArRelightError, match=r"^env"):
        integrate_footprints(fp, np.ones((len(small), 5), np.float32), 8,
                             np.empty((1, 64, 3), np.float32))

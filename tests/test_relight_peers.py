"""The two classic PRT peers on world-frame cube-map visibility: SH (Sloan et al. 2002) and
all-frequency Haar wavelets (Ng et al. 2003), against quadrature bounds and brute-force sums."""

import numpy as np
import pytest
import trimesh

from ar_relight.core.equirect import pixel_directions, pixel_solid_angles
from ar_relight.core.errors import InputError
from ar_relight.core.haar import haar2d
from ar_relight.prt.mesh import PreparedMesh, area_weighted_normals
from ar_relight.relight import worldvis as wv
from ar_relight.relight.ng2003 import NgPRT
from ar_relight.relight.sh import SHPRT, negative_count, sh_basis

RES = 32  # the peers' default cube map


def _mesh(vertices, faces, name="scene", albedo=1.0):
    v = np.asarray(vertices, np.float32)
    f = np.asarray(faces, np.int32)
    n = area_weighted_normals(v, f).astype(np.float32)
    return PreparedMesh(name, v, f, n, np.full((len(v), 3), albedo, np.float32), {})


def _plane(n=5, size=2.0):
    x, y = np.meshgrid(np.linspace(-size / 2, size / 2, n), np.linspace(-size / 2, size / 2, n))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    f = np.concatenate([np.c_[a, a + 1, a + n + 1], np.c_[a, a + n + 1, a + n]])
    return v, f


@pytest.fixture(scope="module")
def ball_over_plane():
    """A ball floating over a square floor: the floor sees the ball's shadow, the ball's
    underside sees the floor. Small enough for a NumPy ray caster."""
    pv, pf = _plane()
    s = trimesh.creation.icosphere(1, radius=0.35)
    sv = np.asarray(s.vertices) + [0.1, -0.05, 0.5]
    v = np.concatenate([pv, sv])
    f = np.concatenate([pf, np.asarray(s.faces) + len(pv)])
    return _mesh(v, f)


@pytest.fixture(scope="module")
def ball_vis(ball_over_plane):
    return wv.cube_visibility(ball_over_plane, RES, workers=1)


def _env(h=64, seed=0, lamp=True):
    """A smooth sky, a broad warm lobe and a sharp lamp: (h, 2h, 3) float32, all positive."""
    d = pixel_directions(h)
    sun = np.array([0.5, 0.3, 0.81])
    sun /= np.linalg.norm(sun)
    c = d @ sun
    env = (0.3 + 0.2 * d[..., 2:3]) * [0.6, 0.8, 1.0] + 3.0 * np.maximum(c, 0)[..., None] ** 8
    env = env * [1.0, 0.9, 0.7] + np.random.default_rng(seed).uniform(0, 0.05, env.shape)
    if lamp:
        env[h // 5, (3 * h) // 2] = [400.0, 380.0, 300.0]  # a lamp one pixel wide
    return env.astype(np.float32)


def _texel_sum(mesh, vis, env, subsamples=4):
    """Brute force: albedo / pi * sum over texels of V max(0, n.w) * (integral of L over the
    texel), float64, no wavelets. At H = 64 NgPRT.lighting uses the same 4x4 sub-pixels."""
    lp = wv.cube_lighting_operator(env.shape[0], RES, subsamples) @ env.reshape(-1, 3)
    t = wv.clamped_cosine(mesh.normals, RES).astype(np.float64) * vis
    return mesh.albedo / np.pi * (t @ lp)


# 1. The cube map ---------------------------------------------------------------------------

@pytest.mark.parametrize("res", [1, 3, 16, 32, 64])
def test_cube_solid_angles_sum_to_4pi_and_directions_round_trip(res):
    w = wv.texel_solid_angles(res)
    assert w.shape == (6 * res * res,) and w.min() > 0
    assert abs(w.sum() / (4 * np.pi) - 1) < 1e-10  # closed form, float64 rounding only
    d = wv.texel_directions(res)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-15)
    assert np.array_equal(wv.direction_to_texel(d, res), np.arange(6 * res * res))
    # Texel corners' solid angle vs a dense sampling of the face (independent of the formula):
    # 64^2 sub-texel points per texel, Jacobian (1 + s^2 + t^2)^-3/2 ds dt, midpoint error
    # O((1/64)^2) of each texel's size.
    if res <= 3:
        k = 64
        e = -1 + (2 * np.arange(res * k) + 1) / (res * k)
        t, s = np.meshgrid(e, e, indexing="ij")
        jac = (2 / (res * k)) ** 2 / (1 + s * s + t * t) ** 1.5
        face = jac.reshape(res, k, res, k).sum(axis=(1, 3)).ravel()
        np.testing.assert_allclose(w[: res * res], face, rtol=1e-4)


def test_direction_to_texel_of_random_directions_lands_inside_its_texel():
    d = np.random.default_rng(1).normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    idx = wv.direction_to_texel(d, RES)
    centre = wv.texel_directions(RES)[idx]
    # The angle to the texel's centre is at most the texel's half-diagonal, which is largest
    # at a face's centre: atan(sqrt(2)/res), 2.5 degrees at res 32.
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", d, centre), -1, 1))
    assert ang.max() <= np.arctan(np.sqrt(2) / RES) + 1e-12
    # and on the face of its largest component.
    assert np.all(np.abs(d).argmax(1) == np.abs(centre).argmax(1))


def test_turn_about_z_permutes_the_texels_exactly():
    d = wv.texel_directions(RES)
    turned = np.c_[-d[:, 1], d[:, 0], d[:, 2]]
    perm = wv.direction_to_texel(turned, RES)
    assert np.array_equal(np.sort(perm), np.arange(len(d)))
    assert np.array_equal(d[perm], turned)  # bit for bit


@pytest.mark.parametrize("h, subsamples", [(16, 1), (32, 4), (64, 4)])
def test_lighting_operator_conserves_power(h, subsamples):
    op = wv.cube_lighting_operator(h, RES, subsamples)
    assert op.shape == (6 * RES * RES, 2 * h * h)
    # Every sub-pixel's exact solid angle lands in exactly one texel: the column sums are the
    # pixels' solid angles and all of it is 4 pi, to float64 summation rounding.
    np.testing.assert_allclose(np.asarray(op.sum(axis=0)).ravel(),
                               pixel_solid_angles(h).ravel(), rtol=1e-12)
    assert abs(op.sum() / (4 * np.pi) - 1) < 1e-12
    env = _env(h)
    power = (op @ env.reshape(-1, 3).astype(np.float64)).sum(0)
    np.testing.assert_allclose(power, (env * pixel_solid_angles(h)[..., None]).sum((0, 1)),
                               rtol=1e-12)
    # Each texel receives about its own solid angle: sub-pixels of 0.7 degrees (H = 64 with
    # 2x2) against texels of 1.2 (face corners) to 3.6 degrees (face centres) straddle texel
    # edges, so coverage is within the fraction of a texel a row of sub-pixels covers
    # (measured 0.63..1.37), and right on average.
    if h == 64:
        cov = np.asarray(op.sum(axis=1)).ravel() / wv.texel_solid_angles(RES)
        assert 0.55 < cov.min() and cov.max() < 1.45 and abs(np.median(cov) - 1) < 0.01


def test_tiny_lamp_keeps_its_power_and_lands_where_it_is():
    h = 64
    env = np.zeros((h, 2 * h, 3), np.float32)
    i, j = 20, 77
    env[i, j] = [1e4, 2e4, 3e4]
    lp = wv.cube_lighting_operator(h, RES, 4) @ env.reshape(-1, 3)
    np.testing.assert_allclose(lp.sum(0), env[i, j] * pixel_solid_angles(h)[i, j], rtol=1e-12)
    lit = np.nonzero(lp[:, 0])[0]
    # The lamp pixel is 2.8 x 2.4 degrees, texels 1.6 (face corners) to 3.6 degrees: a few
    # texels (here 1..4), each within a pixel's + a texel's half-diagonal of the lamp.
    assert 1 <= len(lit) <= 4
    ang = np.arccos(wv.texel_directions(RES)[lit] @ pixel_directions(h)[i, j])
    assert ang.max() < np.deg2rad(2.0 + 2.6)


def test_bad_resolutions_are_refused_naming_the_argument():
    with pytest.raises(InputError, match=r"cube_res.*0"):
        wv.texel_directions(0)
    with pytest.raises(InputError, match="env_height"):
        wv.cube_lighting_operator(-4, RES)
    with pytest.raises(InputError, match=r"cube_res.*power of two.*24"):
        NgPRT.precompute(_mesh(*_plane(3)), cube_res=24)
    with pytest.raises(InputError, match=r"order.*9"):
        SHPRT.precompute(_mesh(*_plane(3)), order=9, cube_res=8)


# 2. The SH basis ---------------------------------------------------------------------------

def test_sh_basis_matches_scipy_without_condon_shortley_phase():
    from scipy.special import sph_harm_y

    d = np.random.default_rng(2).normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d[0] = [0, 0, 1]  # the poles, where a sin(theta) division would fail
    d[1] = [0, 0, -1]
    theta, phi = np.arccos(np.clip(d[:, 2], -1, 1)), np.arctan2(d[:, 1], d[:, 0])
    y = sh_basis(d, 8)
    for band in range(8):
        for m in range(-band, band + 1):
            c = sph_harm_y(band, abs(m), theta, phi) * (-1) ** abs(m)  # phase removed
            ref = np.sqrt(2) * (c.real if m > 0 else c.imag) if m else c.real
            np.testing.assert_allclose(y[:, band * band + band + m], ref, atol=1e-12)
    np.testing.assert_allclose(y[:, 1:4], np.sqrt(3 / (4 * np.pi)) * d[:, [1, 2, 0]],
                               atol=1e-15)


def test_sh_basis_is_orthonormal_by_cube_quadrature():
    def gram(res):
        y = sh_basis(wv.texel_directions(res), 8)
        return (y * wv.texel_solid_angles(res)[:, None]).T @ y

    g64, g32 = gram(64), gram(32)
    eye = np.eye(64)
    # Midpoint quadrature on the cube (texel-centre value x exact texel solid angle) of a
    # polynomial of degree <= 14 has an O(h^2) error: measured 5.8e-4 at res 32, 1.46e-4 at
    # res 64 (ratio 4.00). Hence the bound at 64 and, as the proof the error is the
    # quadrature's and nothing else, the Richardson extrapolation (4 G64 - G32) / 3 is the
    # identity to O(h^4): measured 9e-7, 160x below the raw error; a wrong normalisation or
    # a lost cross term would leave it at 1e-4 or more.
    assert np.abs(g64 - eye).max() < 2e-4
    assert np.abs((4 * g64 - g32) / 3 - eye).max() < 3e-6


# 3. White furnace ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def icosphere():
    s = trimesh.creation.icosphere(2)
    m = _mesh(s.vertices, s.faces, "icosphere")
    m.report["watertight"] = True
    return m


def test_convex_mesh_casts_no_rays_and_sees_its_hemisphere(icosphere, caplog):
    with caplog.at_level("INFO"):
        vis = wv.cube_visibility(icosphere, RES)
    assert "no rays cast" in caplog.text
    assert np.array_equal(vis, (wv.clamped_cosine(icosphere.normals, RES) > 0))


def test_white_furnace(icosphere):
    vis = wv.cube_visibility(icosphere, RES)
    env = np.ones((64, 128, 3), np.float32)
    omega = wv.texel_solid_angles(RES)
    # The cube quadrature of the clamped cosine, pi in the limit: the error of midpoint
    # quadrature across the kink at the horizon, O(h^2), 3.2e-4 at res 32 (1.3e-3 at 16).
    e_cube = np.abs(wv.clamped_cosine(icosphere.normals, RES) @ omega / np.pi - 1).max()
    assert e_cube < 5e-4

    sh = SHPRT.precompute(icosphere, order=8, cube_res=RES, visibility=vis)
    light = sh.lighting(env)
    # Constant light is pure l = 0: L_0 = sqrt(4 pi) (pixel solid angles sum to 4 pi); the rest
    # is the pixel quadrature error of integrating Y_l0 over theta, O(1/H^2): norm 1.9e-3 at
    # H = 64 (largest single coefficient 1.3e-3).
    assert abs(light[0, 0] / np.sqrt(4 * np.pi) - 1) < 1e-6
    rest = np.linalg.norm(light[1:, 0])
    assert rest < 3e-3
    # So every order gives the same irradiance up to e_cube plus the product of that residue
    # with the transfer's l > 0 part, bounded by Cauchy-Schwarz: ||T|| <= ||max(0, cos)|| =
    # sqrt(2 pi / 3), and 1e-5 for float32 sums.
    bound = e_cube + np.sqrt(2 * np.pi / 3) * rest / np.pi + 1e-5
    for order in range(2, 9):
        err = np.abs(sh.shade(light, order) - 1).max()
        assert err < bound, (order, err, bound)

    ng = NgPRT.precompute(icosphere, cube_res=RES, visibility=vis)
    rad = ng.shade(ng.lighting(env, k=10**6))
    # Ng's texels carry the sub-pixels whose centres fall in them: on top of e_cube, solid
    # angle moves between neighbouring texels (coverage within +-30 %, see the operator test)
    # whose cosines differ by ~1/res, and mostly cancels: measured 4.2e-4 total at H = 64,
    # 4x4 sub-pixels. 1e-3 leaves a 2x margin (and is what the brief expected).
    assert np.abs(rad - 1).max() < 1e-3


# 4. Parseval: all coefficients = the texel sum ---------------------------------------------

def test_ng_with_every_coefficient_is_the_texel_sum(ball_over_plane, ball_vis):
    env = _env()
    ng = NgPRT.precompute(ball_over_plane, cube_res=RES, visibility=ball_vis)
    idx, vals = ng.lighting(env, k=6 * RES * RES + 1)
    assert np.array_equal(np.sort(idx), np.arange(6 * RES * RES))
    ref = _texel_sum(ball_over_plane, ball_vis, env)
    # Orthonormal Haar: the sum over coefficients equals the sum over texels. Differences are
    # float32 rounding of the stored transfer and lighting (~1e-7 relative each, summed over
    # ~3,000 terms of mixed sign) plus the dropped |c| <= 1e-6: 1e-5 of the largest radiance.
    np.testing.assert_allclose(ng.shade((idx, vals)), ref, rtol=1e-5,
                               atol=1e-5 * np.abs(ref).max())
    # The sparse transfer holds exactly the coefficients above TINY of each face's transform.
    t = wv.clamped_cosine(ball_over_plane.normals, RES) * ball_vis
    dense = haar2d(t.reshape(-1, 6, RES, RES)).reshape(len(t), -1)
    assert ng.transfer.nnz == np.count_nonzero(np.abs(dense) > 1e-6) < dense.size // 2
    np.testing.assert_array_equal(ng.transfer.toarray(), np.where(np.abs(dense) > 1e-6,
                                                                  dense, 0))


def test_process_pool_gives_the_same_visibility(ball_over_plane, ball_vis, monkeypatch):
    monkeypatch.setattr(wv, "CHUNK_VERTICES", 16)  # 5 chunks over 2 processes
    assert np.array_equal(wv.cube_visibility(ball_over_plane, RES, workers=2), ball_vis)


# 5. Occlusion: brute force over the same rays -------------------------------------------------

def _numpy_visibility(mesh, res):
    """The same rays as cube_visibility, cast by Moller-Trumbore in float64."""
    from ar_relight.prt.visibility import origin_offset

    cos = wv.clamped_cosine(mesh.normals, res)
    vi, ti = np.nonzero(cos > 0)
    o = (mesh.vertices.astype(np.float64) + origin_offset(mesh.vertices)
         * mesh.normals.astype(np.float64)).astype(np.float32).astype(np.float64)[vi]
    d = wv.texel_directions(res).astype(np.float32).astype(np.float64)[ti]
    tri = mesh.vertices.astype(np.float64)[mesh.faces]
    hit = np.zeros(len(o), bool)
    for v0, v1, v2 in tri:
        e1, e2 = v1 - v0, v2 - v0
        p = np.cross(d, e2)
        det = p @ e1
        inv = 1.0 / np.where(np.abs(det) > 1e-15, det, np.inf)
        s = o - v0
        u = np.einsum("ij,ij->i", s, p) * inv
        q = np.cross(s, e1)
        w = np.einsum("ij,ij->i", d, q) * inv
        t = (q @ e2) * inv
        hit |= (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0)
    vis = np.zeros(cos.shape, np.uint8)
    vis[vi, ti] = ~hit
    return vis


def test_occluded_scene_against_brute_force(ball_over_plane, ball_vis):
    mesh = ball_over_plane
    # Embree's rays against the NumPy caster: the same answers but for rays grazing an edge
    # (float32 vs float64 arithmetic); measured 0 of the 205,824 rays above the horizons.
    ref_vis = _numpy_visibility(mesh, RES)
    assert np.count_nonzero(ref_vis != ball_vis) <= 1e-4 * ball_vis.size
    shadowed = ball_vis.sum(1) < (wv.clamped_cosine(mesh.normals, RES) > 0).sum(1)
    assert shadowed[:25].sum() >= 3 and shadowed[25:].sum() >= 10  # floor and ball's underside

    env = _env()
    brute = _texel_sum(mesh, ref_vis, env)
    ng = NgPRT.precompute(mesh, cube_res=RES, visibility=ball_vis)
    full = ng.shade(ng.lighting(env, k=10**6))
    np.testing.assert_allclose(full, brute, rtol=1e-5, atol=1e-5 * brute.max())

    sh = SHPRT.precompute(mesh, order=8, cube_res=RES, visibility=ball_vis)
    light = sh.lighting(env)
    rel = [np.abs(sh.shade(light, o) - brute).max() / brute.max() for o in (2, 8)]
    # Order 8 cannot hold the lamp (one pixel, 1/9,000 of the sphere, 11 % of the light) nor
    # the sharp shadow edges: error 0.022 of the brightest vertex at order 8, 0.20 at order 2.
    assert rel[1] < 0.04 and rel[1] < 0.5 * rel[0], rel
    # Without the lamp the light is smooth and order 8 converges: 6e-4 (order 2: 0.16).
    env = _env(lamp=False)
    brute = _texel_sum(mesh, ref_vis, env)
    light = sh.lighting(env)
    rel = [np.abs(sh.shade(light, o) - brute).max() / brute.max() for o in (2, 8)]
    assert rel[1] < 2e-3 and rel[0] > 0.05, rel


def test_sh_order_8_is_exact_for_band_limited_light(ball_over_plane, ball_vis):
    # Light that is a polynomial of degree 3 in the direction lies in bands l <= 3: from order
    # 4 up the SH product loses nothing, so against the texel sum only quadrature remains
    # (cube midpoint vs texel integral, pixel projection): both O(h^2), measured 3.6e-4 at
    # orders 4..8; order 2 misses l = 2, 3: 0.025.
    h = 64
    d = pixel_directions(h)
    lum = 1.0 + 0.5 * d[..., 0] - 0.3 * d[..., 1] * d[..., 2] + 0.4 * d[..., 2] ** 3
    env = np.repeat(lum[..., None], 3, -1).astype(np.float32)
    brute = _texel_sum(ball_over_plane, ball_vis, env)
    sh = SHPRT.precompute(ball_over_plane, order=8, cube_res=RES, visibility=ball_vis)
    light = sh.lighting(env)
    for order in (4, 8):
        assert np.abs(sh.shade(light, order) - brute).max() / brute.max() < 1e-3
    assert np.abs(sh.shade(light, 2) - brute).max() / brute.max() > 1e-2


# 6. Non-negative light -------------------------------------------------------------------------

def test_sh_rings_negative_and_is_not_clipped_ng_stays_non_negative(ball_over_plane, ball_vis):
    h = 32
    env = np.zeros((h, 2 * h, 3), np.float32)
    env[4, 10] = 5e3  # one lamp high up, nothing else: most of the sphere is black
    sh = SHPRT.precompute(ball_over_plane, order=8, cube_res=RES, visibility=ball_vis)
    light = sh.lighting(env)
    negatives = {o: negative_count(sh.shade(light, o)) for o in range(2, 9)}
    assert max(negatives.values()) > 0, negatives  # ringing shows up, unclipped
    raw = sh.shade(light, 8)
    np.testing.assert_allclose(raw, sh.transfer @ light / np.pi, rtol=1e-5, atol=1e-6)

    ng = NgPRT.precompute(ball_over_plane, cube_res=RES, visibility=ball_vis)
    rad = ng.shade(ng.lighting(env, k=10**6))
    # A sum of non-negative products, up to float32 rounding of the Haar sums (~1e-6 of
    # the brightest vertex).
    assert rad.min() >= -1e-6 * rad.max() and rad.max() > 0


# 7. A quarter turn about Z ---------------------------------------------------------------------

def test_quarter_turn_about_z_gives_the_same_ng_result(ball_over_plane, ball_vis):
    m = ball_over_plane
    v = m.vertices
    turned = _mesh(np.c_[-v[:, 1], v[:, 0], v[:, 2]], m.faces)  # exact in float32
    assert np.array_equal(turned.normals, np.c_[-m.normals[:, 1], m.normals[:, 0],
                                                m.normals[:, 2]])
    vis_t = wv.cube_visibility(turned, RES, workers=1)
    d = wv.texel_directions(RES)
    perm = wv.direction_to_texel(np.c_[-d[:, 1], d[:, 0], d[:, 2]], RES)
    # The turned scene sees in the turned direction what the scene saw (Embree's float32
    # traversal may differ only for grazing rays: none here).
    assert np.count_nonzero(vis_t[:, perm] != ball_vis) <= 1e-4 * ball_vis.size

    env = _env(64)
    env_t = np.roll(env, env.shape[1] // 4, axis=1)  # u -> u + 1/4: a quarter turn about +Z
    ng = NgPRT.precompute(m, RES, visibility=ball_vis)
    ng_t = NgPRT.precompute(turned, RES, visibility=vis_t)
    for k in (50, 200, 10**6):
        a, b = ng.shade(ng.lighting(env, k)), ng_t.shade(ng_t.lighting(env_t, k))
        # The turn maps Haar basis functions onto Haar basis functions (up to sign), so the
        # same k coefficients are kept; only float rounding differs (sums in another order).
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6 * a.max())


# Bookkeeping ---------------------------------------------------------------------------------

def test_truncation_and_sizes(ball_over_plane, ball_vis):
    sh = SHPRT.precompute(ball_over_plane, order=8, cube_res=RES, visibility=ball_vis)
    sh4 = SHPRT.precompute(ball_over_plane, order=4, cube_res=RES, visibility=ball_vis)
    env = _env()
    # Truncating the order-8 transfer is the order-4 precompute.
    np.testing.assert_allclose(sh.shade(sh.lighting(env), order=4),
                               sh4.shade(sh4.lighting(env)), rtol=1e-5, atol=1e-6)
    assert sh.nbytes == len(ball_over_plane.vertices) * 64 * 4 and sh.precompute_s > 0
    with pytest.raises(InputError, match=r"order.*must be.*1..4.*8"):
        sh4.shade(sh4.lighting(env), order=8)

    ng = NgPRT.precompute(ball_over_plane, RES, visibility=ball_vis)
    few = NgPRT.precompute(ball_over_plane, RES, transfer_keep=64, visibility=ball_vis)
    assert np.diff(few.transfer.tocsr().indptr).max() <= 64
    assert few.nbytes < ng.nbytes
    idx, vals = ng.lighting(env, k=10)
    # float64: a float32 map's coefficients can exceed float32 (4 pi x 3.4e38).
    assert idx.shape == (10,) and vals.shape == (10, 3) and vals.dtype == np.float64
    lum = np.abs(ng.lighting_coefficients(env) @ [0.2126, 0.7152, 0.0722])
    assert np.isclose(np.abs(vals @ [0.2126, 0.7152, 0.0722]).min(), np.sort(lum)[-10],
                      rtol=1e-6)
    with pytest.raises(InputError, match=r"k.*0"):
        ng.lighting(env, k=0)
    with pytest.raises(InputError, match=r"visibility.*expected shape"):
        NgPRT.precompute(ball_over_plane, RES, visibility=ball_vis[:, :100])

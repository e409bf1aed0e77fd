"""The brute-force ground truth of per-vertex diffuse relighting, against analytic answers."""

import logging

import numpy as np
import pytest
import trimesh

from ar_relight.core.errors import InputError
from ar_relight.evaluate import ground_truth, sample_vertices
from ar_relight.prt.mesh import load_mesh


def _rows_of_pixels(h):
    """Independent restatement of the map convention: polar angles of the pixel-row centres
    and the exact solid angle of one pixel in each row, for an (h, 2h) map."""
    theta = np.pi * (np.arange(h) + 0.5) / h
    edges = np.linspace(0.0, np.pi, h + 1)
    omega = (np.cos(edges[:-1]) - np.cos(edges[1:])) * 2 * np.pi / (2 * h)
    return theta, omega


def _pixel_centres(h):
    """Directions of every pixel centre, (h, 2h, 3), from the same convention."""
    theta, _ = _rows_of_pixels(h)
    phi = 2 * np.pi * (np.arange(2 * h) + 0.5) / (2 * h)
    return np.stack(np.broadcast_arrays(np.sin(theta)[:, None] * np.cos(phi),
                                        np.sin(theta)[:, None] * np.sin(phi),
                                        np.cos(theta)[:, None]), -1)


def _pixel_direction(h, i, j):
    """World direction of pixel (i, j)'s centre: u = (j + 0.5) / W, v = (i + 0.5) / H."""
    u, v = (j + 0.5) / (2 * h), (i + 0.5) / h
    phi, theta = 2 * np.pi * u, np.pi * v
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def _floor(half=3.0, step=0.25, z=0.0):
    """A square grid on the plane z, vertex at every multiple of ``step``; normals +Z."""
    ticks = np.arange(-half, half + step / 2, step)
    n = len(ticks)
    x, y = np.meshgrid(ticks, ticks, indexing="ij")
    v = np.c_[x.ravel(), y.ravel(), np.full(n * n, z)]
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    f = np.concatenate([np.c_[a, a + n, a + n + 1], np.c_[a, a + n + 1, a + 1]])
    return v, f, np.tile([0.0, 0.0, 1.0], (len(v), 1))


def _vertex_at(v, x, y):
    k = int(np.argmin(np.hypot(v[:, 0] - x, v[:, 1] - y)))
    assert np.allclose(v[k, :2], (x, y))
    return k


def _icosphere():
    s = trimesh.creation.icosphere(subdivisions=3)
    return np.asarray(s.vertices), np.asarray(s.faces), np.asarray(s.vertex_normals)


# ----------------------------------------------------------------------------- 1. furnace


def test_white_furnace_on_a_sphere(caplog):
    v, f, n = _icosphere()
    h = 64
    env = np.ones((h, 2 * h, 3), np.float32)
    with caplog.at_level(logging.INFO, logger="ar_relight.evaluate.vertex_truth"):
        r, st = ground_truth(v, f, n, np.ones_like(v), env, return_stats=True)
    assert st["convex"] and st["rays"] == 0
    assert "closed and convex" in caplog.text and "no rays cast" in caplog.text

    # The only error is the pixel-centre rule's. For n = +-Z the rows align with the horizon
    # and it has a closed form: with D = pi/H, Omega_i = 2 pi/W * 2 sin(theta_i) sin(D/2), and
    # sum_i sin(2 theta_i) over the upper rows = 1/sin(D), so the sum is pi / cos(D/2):
    # radiance sec(D/2) = 1 + 3.01e-4 at H = 64. Matched to float32 rounding (3 ulps of 1).
    d = np.pi / h
    pole = np.abs(n[:, 2]) > 1 - 1e-12
    assert pole.sum() == 2
    np.testing.assert_allclose(r[pole], 1 / np.cos(d / 2), rtol=3.6e-7)
    # For tilted normals the horizon cuts pixels obliquely: still a second-order rule (error
    # ~ D^2: checked below by halving H), whose constant is not larger than at the pole
    # here (measured 2.8e-4 vs 3.0e-4). Allow 2x the pole's error: 6.0e-4. One wrongly
    # blocked pixel near the horizon would not show at this level, which is what the ray
    # check below is for.
    assert np.abs(r - 1).max() <= 2 * (1 / np.cos(d / 2) - 1)
    coarse = ground_truth(v, f, n, np.ones_like(v), np.ones((h // 2, h, 3), np.float32))
    ratio = np.abs(coarse - 1).max() / np.abs(r - 1).max()
    assert 3.5 < ratio < 4.5  # second order: halving D quarters the error

    # Casting the rays anyway: no ray may be blocked on a convex mesh (no acne from the
    # offset rule), and the sums are the same up to float64 summation order.
    r_rays, st_rays = ground_truth(v, f, n, np.ones_like(v), env, return_stats=True,
                                   skip_convex=False)
    assert st_rays["rays"] == len(v) * h * h  # half of the H x 2H pixels per vertex
    assert st_rays["blocked"] == 0
    np.testing.assert_allclose(r_rays, r, rtol=1e-6)


def _open_pixel_rule(h, normal, blocked=None):
    """sum over pixel centres w with n . w > 0 (and not ``blocked(w)``) of Omega cos / pi."""
    _, omega = _rows_of_pixels(h)
    d = _pixel_centres(h)
    cos = d @ normal
    keep = cos > 0
    if blocked is not None:
        keep &= ~blocked(d)
    return float((np.broadcast_to(omega[:, None], cos.shape) * cos)[keep].sum() / np.pi)


def test_convex_shortcut_only_where_every_hemisphere_is_open():
    # A vertex no face uses (here the centre of a closed sphere) sees the mesh.
    v, f, n = _icosphere()
    v = np.r_[v, [[0.0, 0.0, 0.0]]]
    n = np.r_[n, [[0.0, 0.0, 1.0]]]
    env = np.ones((16, 32, 3), np.float32)
    r, st = ground_truth(v, f, n, np.ones_like(v), env, rows=[len(v) - 1], return_stats=True)
    assert not st["convex"]
    assert st["rays"] == st["blocked"] == 16 * 16
    assert r.max() == 0

    # A cube corner (0.5, 0.5, 0.5) whose normal leans past the top face's edge towards -X:
    # part of its hemisphere dips into the cube. From the origin o = corner + eps n, with
    # eps n = eps (-0.6, 0, 0.8), a ray w meets the cube iff w_y < 0, w_z < 0 and it
    # crosses z = 0.5 before x = 0.5: w_x < 0.75 |w_z|. (Scale-free in eps, so exact.)
    box = trimesh.creation.box()
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    corner = int(np.flatnonzero((v == 0.5).all(axis=1))[0])
    n = np.asarray(box.vertex_normals).copy()
    n[corner] = [-0.6, 0.0, 0.8]
    h = 64
    env = np.ones((h, 2 * h, 3), np.float32)
    r, st = ground_truth(v, f, n, np.ones_like(v), env, rows=[corner], return_stats=True)
    assert not st["convex"] and st["blocked"] > 0
    expected = _open_pixel_rule(h, n[corner], lambda d: (d[..., 1] < 0) & (d[..., 2] < 0)
                                & (d[..., 0] < 0.75 * np.abs(d[..., 2])))
    assert expected < 0.96  # 5 % of the cosine-weighted hemisphere is in the cube
    # Equal to float32 rounding: no pixel centre lies within 1e-4 of the boundary (w_y = 0,
    # w_x = 0.75 |w_z|), far beyond the ~1e-7 rounding of a float32 ray.
    d = _pixel_centres(h)
    assert np.abs(d[..., 1]).min() > 1e-4
    assert np.abs(d[..., 0] - 0.75 * np.abs(d[..., 2])).min() > 1e-4
    np.testing.assert_allclose(r[0], expected, rtol=1e-6)


# ----------------------------------------------------------------------------- 2. one pixel


def test_single_bright_pixel_on_a_plane():
    h, i, j = 64, 10, 37  # theta = 29.5 deg, phi = 105.5 deg (pixel centre)
    lit = _pixel_direction(h, i, j)
    s, c = np.sin(1.0), np.cos(1.0)  # normals tilted 57 deg from +Z towards +X and -Y
    v, f, n = _floor(half=1.0, step=0.5)
    rows = [_vertex_at(v, x, 0.0) for x in (-1.0, -0.5, 0.0, 0.5, 1.0)]
    n[rows] = [[0, 0, 1.0], lit, [s, 0, c], [0, -s, c], -lit]  # the last faces away
    albedo = np.tile([0.8, 0.5, 0.3], (len(v), 1))
    radiance = np.array([2.0, 0.5, 7.0], np.float32)
    env = np.zeros((h, 2 * h, 3), np.float32)
    env[i, j] = radiance
    r, st = ground_truth(v, f, n, albedo, env, rows=rows, return_stats=True)

    # Exact: albedo/pi * L * Omega * cos for each normal that faces the pixel (its ray goes
    # up and meets nothing), 0 for the one that does not; float32 rounding only. The tilted
    # normals' cosines (0.36, 0.07) depend on the pixel's azimuth: a map mirrored in y would
    # give 0.87 for the -Y one, a half-pixel shift in u changes both by ~1e-3.
    _, omega = _rows_of_pixels(h)
    cos = n[rows] @ lit
    assert np.isclose(cos[0], np.cos(np.pi * (i + 0.5) / h)) and np.isclose(cos[1], 1.0)
    assert 0.05 < cos[3] < 0.1 and cos[4] < 0
    expected = albedo[rows] / np.pi * radiance * omega[i] * np.maximum(cos, 0)[:, None]
    np.testing.assert_allclose(r, expected, rtol=1e-6, atol=0)
    # One lit pixel: one ray per vertex that faces it, none for the other.
    assert st["lit_pixels"] == 1 and st["rays"] == 4 and st["blocked"] == 0


# ----------------------------------------------------------------------------- 3. occlusion


def _roof_integral(x0, y0, a, height):
    """Cosine-weighted solid angle of the square |x|, |y| <= a at z = height seen from
    (x0, y0, 0) below it, normal +Z: sum of four corner rectangles, each by the
    point-to-parallel-rectangle form factor (F = integral / pi)."""

    def corner(ax, by):
        p, q = ax / height, by / height
        sp, sq = np.sqrt(1 + p * p), np.sqrt(1 + q * q)
        return 0.5 * (p / sp * np.arctan(q / sp) + q / sq * np.arctan(p / sq))

    return sum(corner(ax, by) for ax in (a - x0, a + x0) for by in (a - y0, a + y0))


def _roof_outline(x0, y0, a, height):
    """Angular length (rad) of the roof's outline seen from (x0, y0, 0), and the largest
    cosine (to +Z) along it."""
    c = np.array([[a, a], [-a, a], [-a, -a], [a, -a]]) - [x0, y0]
    corners = np.c_[c, np.full(4, height)]
    corners /= np.linalg.norm(corners, axis=1, keepdims=True)
    length = sum(np.arccos(np.clip(corners[k] @ corners[(k + 1) % 4], -1, 1))
                 for k in range(4))
    t = np.linspace(0, 1, 1001)[:, None]
    pts = np.concatenate([c[k] + t * (c[(k + 1) % 4] - c[k]) for k in range(4)])
    cos_max = (height / np.sqrt((pts ** 2).sum(1) + height ** 2)).max()
    return length, cos_max


def test_roof_occludes_its_cosine_weighted_solid_angle():
    a, height, h = 1.0, 1.0, 512
    floor_v, floor_f, floor_n = _floor()
    roof_v = np.array([[a, a, height], [-a, a, height], [-a, -a, height], [a, -a, height]])
    v = np.r_[floor_v, roof_v]
    f = np.r_[floor_f, np.array([[0, 1, 2], [0, 2, 3]]) + len(floor_v)]
    n = np.r_[floor_n, np.tile([0.0, 0.0, -1.0], (4, 1))]
    albedo = np.tile([0.8, 0.6, 0.4], (len(v), 1))
    radiance = np.array([0.5, 1.0, 2.0])
    env = np.broadcast_to(radiance.astype(np.float32), (h, 2 * h, 3))
    points = [(0.0, 0.0), (0.5, 0.25)]
    rows = [_vertex_at(v, x, y) for x, y in points]
    r, st = ground_truth(v, f, n, albedo, env, rows=rows, return_stats=True)

    theta, omega = _rows_of_pixels(h)
    w = 2 * h
    upper = np.cos(theta) > 0
    d = _pixel_centres(h)[upper]
    weight = np.broadcast_to((omega * np.cos(theta))[upper, None], d.shape[:2])
    blocked_total = 0
    for k, (x0, y0) in enumerate(points):
        # (a) Against the continuous integral: radiance = albedo/pi * L * (pi - roof's
        # cosine-weighted solid angle). Only pixels the roof's outline crosses can be
        # misjudged (each by at most its own Omega * cos): they lie within one pixel diameter
        # D (<= sqrt(2) pi / H away from the poles) of an outline of angular length l, so
        # they cover at most 2 D l + pi D^2 sr, at cosines <= cos_max + D. The horizon's
        # own quadrature error (sec(pi/2H) - 1 = 1.9e-5 relative) is added.
        exact = albedo[rows[k]] / np.pi * radiance * (np.pi - _roof_integral(x0, y0, a, height))
        length, cos_max = _roof_outline(x0, y0, a, height)
        pix = np.sqrt(2) * np.pi / h
        bound = (2 * pix * length + np.pi * pix ** 2) * (cos_max + pix)
        tol = albedo[rows[k]] / np.pi * radiance * (bound + np.pi * (1 / np.cos(pix / 2) - 1))
        assert np.all(np.abs(r[k] - exact) <= tol), (r[k], exact, tol)
        assert np.all(tol < 0.05 * exact)  # the bound is tight enough to mean something

        # (b) Against the same pixel-centre rule with the roof tested analytically (ray and
        # plane, no Embree): equal but for rays through the outline itself to within float32
        # rounding, each worth at most max(Omega cos) / pi * L * albedo; allow two.
        t = (height - st["offset"]) / d[..., 2]
        hit = (np.abs(x0 + t * d[..., 0]) <= a) & (np.abs(y0 + t * d[..., 1]) <= a)
        blocked_total += int(hit.sum())
        pixel_rule = albedo[rows[k]] / np.pi * radiance * (weight * ~hit).sum()
        one_ray = albedo[rows[k]] / np.pi * radiance * weight.max()
        np.testing.assert_allclose(r[k], pixel_rule, rtol=1e-6, atol=2 * one_ray.max())
    assert st["rays"] == len(points) * h * w // 2
    assert abs(st["blocked"] - blocked_total) <= 2 * len(points)


def test_points_on_a_tilted_plane_far_from_the_origin_see_no_acne():
    # Points inside the faces (not on vertices) of a tilted 2 m plane 10 km from the origin,
    # rounded to float32 as a mesh's coordinates are: rounding (up to 4.9e-4 m a coordinate
    # there) puts them on either side of their face, far more than 1e-5 of the diagonal
    # (2.8e-5 m). The 64-ulp term of the offset rule must lift every ray origin clear: no
    # ray may be blocked (without that term some are).
    v, f, _ = _floor(half=1.0, step=0.5)
    v[:, 2] = 0.3 * v[:, 0] - 0.2 * v[:, 1]
    v = (v + [10_000.0, -7_000.0, 3_000.0]).astype(np.float32)
    normal = np.array([-0.3, 0.2, 1.0]) / np.linalg.norm([-0.3, 0.2, 1.0])
    centroids = v.astype(np.float64)[f].mean(axis=1).astype(np.float32)
    pts = np.r_[v, centroids]
    n = np.tile(normal, (len(pts), 1))
    rows = np.arange(len(v), len(pts))
    h = 32
    env = np.ones((h, 2 * h, 3), np.float32)
    r, st = ground_truth(pts, f, n, np.ones_like(pts), env, rows=rows, return_stats=True)
    assert st["blocked"] == 0 and st["rays"] > 0.95 * len(rows) * h * h
    np.testing.assert_allclose(r, _open_pixel_rule(h, normal), rtol=1e-6)


# ----------------------------------------------------------------------------- 4. rotation


@pytest.fixture(scope="module")
def cluster():
    m = load_mesh("sphere_cluster")
    env = np.random.default_rng(7).gamma(2.0, 1.0, (32, 64, 3)).astype(np.float32)
    r, st = ground_truth(m.vertices, m.faces, m.normals, m.albedo, env, return_stats=True,
                         workers=1)
    return m, env, r, st


def test_rotating_the_map_with_the_object_changes_nothing(cluster):
    m, env, r, st = cluster
    assert not st["convex"] and st["blocked"] > 0.05 * st["rays"]  # a real occlusion case

    def turn(a):  # 90 degrees about +Z: (x, y, z) -> (-y, x, z), exact in floating point
        return np.c_[-a[:, 1], a[:, 0], a[:, 2]]

    # Azimuth +90 degrees is u + 1/4: pixel column j moves to j + W/4.
    rolled = np.roll(env, env.shape[1] // 4, axis=1)
    r_turned, st_turned = ground_truth(turn(m.vertices), m.faces, turn(m.normals), m.albedo,
                                       rolled, return_stats=True)
    # The pixel grids coincide, so the same rays are cast up to the rounding of their
    # directions (1e-16): same blocked count, same sums to float32 rounding.
    assert st_turned["blocked"] == st["blocked"]
    np.testing.assert_allclose(r_turned, r, rtol=1e-6, atol=1e-7 * r.max())


def test_workers_and_batches_do_not_change_the_result(cluster):
    m, env, r, _ = cluster
    rows = sample_vertices(len(m.vertices), 40, seed=3)
    # A vertex's rays are summed in pixel order whatever the grouping, so results are
    # bit-identical across worker counts and batch sizes (300 rays splits every vertex).
    for kwargs in ({"workers": 2}, {"workers": 1, "batch_rays": 300}):
        part = ground_truth(m.vertices, m.faces, m.normals, m.albedo, env, rows=rows, **kwargs)
        np.testing.assert_array_equal(part, r[rows])


# ----------------------------------------------------------------------------- 5. black map


def test_black_map_casts_no_rays(cluster):
    m = cluster[0]
    env = np.zeros((32, 64, 3), np.float32)
    r, st = ground_truth(m.vertices, m.faces, m.normals, m.albedo, env, return_stats=True)
    assert st["rays"] == 0 and st["lit_pixels"] == 0
    assert r.shape == (len(m.vertices), 3) and not r.any()


def test_only_lit_pixels_cast_rays():
    # Lower half of the map lit, an upward plane vertex: no lit pixel above its horizon.
    v, f, n = _floor(half=1.0, step=0.5)
    env = np.zeros((32, 64, 3), np.float32)
    env[16:] = 1.0
    r, st = ground_truth(v, f, n, np.ones_like(v), env, rows=[0, 4], return_stats=True)
    assert st["lit_pixels"] == 16 * 64 and st["rays"] == 0 and not r.any()


# ----------------------------------------------------------------------------- 6. bad input


def test_bad_input_names_the_argument():
    v, f, n = _floor(half=1.0, step=0.5)
    alb = np.ones_like(v)
    env = np.ones((8, 16, 3), np.float32)

    bad = env.copy()
    bad[0, 0, 0], bad[1, 1] = np.nan, -1.0
    bad[2, 2, 2] = np.inf
    with pytest.raises(InputError, match=r"^env: 1 NaN, 1 Inf and 3 negative values among 384"):
        ground_truth(v, f, n, alb, bad)
    with pytest.raises(InputError, match=r"^env: expected shape \(H, W=2H, 3\), got \(8, 8, 3\)"):
        ground_truth(v, f, n, alb, np.ones((8, 8, 3)))
    with pytest.raises(InputError, match=r"^vertices: expected shape \(\*, 3\), got \(25, 2\)"):
        ground_truth(v[:, :2], f, n, alb, env)
    with pytest.raises(InputError, match=r"^normals: expected shape \(25, 3\), got \(24, 3\)"):
        ground_truth(v, f, n[:24], alb, env)
    with pytest.raises(InputError, match=r"^normals: 1 of 25 are not unit length"):
        ground_truth(v, f, np.r_[n[:24], [[0, 0, 2.0]]], alb, env)
    with pytest.raises(InputError, match=r"^albedo: 1 of 75 values are NaN or Inf"):
        ground_truth(v, f, n, np.r_[alb[:24], [[1, np.nan, 1]]], env)
    with pytest.raises(InputError, match=r"^faces: indices must be in 0\.\.24, got range 0\.\.25"):
        ground_truth(v, np.r_[f, [[0, 1, 25]]], n, alb, env)
    with pytest.raises(InputError, match=r"^faces: expected integers, got dtype float64"):
        ground_truth(v, f.astype(float), n, alb, env)
    with pytest.raises(InputError, match=r"^rows: vertex indices must be in 0\.\.24, got 0\.\.25"):
        ground_truth(v, f, n, alb, env, rows=[0, 25])
    with pytest.raises(InputError, match=r"^batch_rays: must be an integer >= 1, got 0"):
        ground_truth(v, f, n, alb, env, batch_rays=0)
    with pytest.raises(InputError, match=r"^workers: must be an integer >= 1, got 0"):
        ground_truth(v, f, n, alb, env, workers=0)


# ----------------------------------------------------------------------------- sampling


def test_sample_vertices():
    a = sample_vertices(20_000, 256, seed=5)
    assert a.dtype == np.int64 and len(a) == 256 == len(np.unique(a))
    assert np.all(np.diff(a) > 0) and a.min() >= 0 and a.max() < 20_000
    np.testing.assert_array_equal(a, sample_vertices(20_000, 256, seed=5))
    assert not np.array_equal(a, sample_vertices(20_000, 256, seed=6))
    np.testing.assert_array_equal(sample_vertices(10, 10, seed=0), np.arange(10))
    np.testing.assert_array_equal(sample_vertices(10, 99, seed=0), np.arange(10))
    with pytest.raises(InputError, match="count: must be >= 0, got -1"):
        sample_vertices(10, -1, seed=0)

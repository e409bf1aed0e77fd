"""The paper's per-vertex shading on the normal grid and exact: validation cases."""

import numpy as np
import pytest
import trimesh

from ar_relight.core.equirect import pixel_directions, pixel_solid_angles
from ar_relight.core.mesh_frame import MeshImport
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.precompute import precompute
from ar_relight.relight.exact import ExactRelighter
from ar_relight.relight.paper import GridRelighter

LUM = np.array([0.2126, 0.7152, 0.0722])


def _prepared(mesh, tmp_path, name, albedo=(1.0, 1.0, 1.0), res=32):
    path = tmp_path / f"{name}.ply"
    mesh.export(path)
    m = load_mesh(path, albedo=albedo, res=res, importing=MeshImport(keep_origin=True))
    return m, precompute(m, res=res, out=tmp_path / f"{name}.npz", workers=1).transfer


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    return _prepared(trimesh.creation.icosphere(subdivisions=3), tmp_path_factory.mktemp("s"),
                     "sphere")


@pytest.fixture(scope="module")
def plane(tmp_path_factory):
    """A flat 11 x 11 grid of vertices facing +Z: nothing occludes it."""
    x, y = np.meshgrid(np.linspace(-1, 1, 11), np.linspace(-1, 1, 11))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(121)]
    f = []
    for i in range(10):
        for j in range(10):
            a = i * 11 + j
            f += [[a, a + 1, a + 12], [a, a + 12, a + 11]]
    return _prepared(trimesh.Trimesh(v, f, process=False), tmp_path_factory.mktemp("p"),
                     "plane")


def _relighters(m, tr, **kw):
    return [GridRelighter(tr, m.normals, m.albedo, grid=16, env_height=32, sources=0, **kw),
            ExactRelighter(tr, m.normals, m.albedo, env_height=32)]


def test_white_furnace(sphere):
    m, tr = sphere
    assert tr.open.all()  # convex: every hemisphere open, no rays were cast
    env = np.ones((32, 64, 3), np.float32)
    for r in _relighters(m, tr):
        rad = r.relight(env)
        # Integration quadrature is good to 1e-4 (tests/test_lighting_grid.py); the grid's
        # bilinear weights sum to 1 over rows that are each pi: the same bound.
        np.testing.assert_allclose(rad, 1.0, rtol=5e-3)
        np.testing.assert_allclose(rad, 1.0, rtol=2e-4)


@pytest.mark.parametrize("elevation_deg", [90.0, 50.0, 20.0])
def test_a_small_source_over_a_plane_gives_kd_over_pi_e_cos(plane, elevation_deg):
    m, tr = plane
    h = 128
    theta = np.radians(90 - elevation_deg)
    d = np.array([np.sin(theta) * np.cos(0.3), np.sin(theta) * np.sin(0.3), np.cos(theta)])
    env = np.zeros((h, 2 * h, 3), np.float32)
    # a disc 3 degrees in radius of radiance 100: E_normal = L * Omega
    disc = pixel_directions(h) @ d > np.cos(np.radians(3))
    env[disc] = 100.0
    e_normal = 100.0 * pixel_solid_angles(h)[disc].sum()
    cos_mean = (pixel_directions(h)[disc] @ [0, 0, 1] * pixel_solid_angles(h)[disc]).sum() / \
        pixel_solid_angles(h)[disc].sum()
    want = 1.0 / np.pi * e_normal * cos_mean
    # The integration resamples to 64 x 32 pixels (5.6 degrees), and the disc's power is
    # spread over those pixels: cos across one (delta = 5.6 degrees) varies to first order by
    # sin(theta) delta / 2 (5 % of cos at 20 degrees elevation) and at the zenith by
    # delta^2 / 2; nothing else is lost (power is conserved). The grid (G = 16)
    # blends lighting of normals up to half a cell away (delta ~ pi / G): second order,
    # delta^2 / 2 of cos (a first-order tilt cancels between opposite neighbours).
    delta = np.radians(180 / 32)
    tol = np.tan(theta) * delta / 2 + delta**2 / 2 + 1e-3
    exact, grid = _relighters(m, tr)[::-1]
    np.testing.assert_allclose(exact.relight(env)[:, 1], want, rtol=tol)
    np.testing.assert_allclose(grid.relight(env)[:, 1], want, rtol=tol + (np.pi / 16) ** 2 / 2)


def test_fully_blocked_vertices_are_black(tmp_path):
    """A ball inside a closed box sees nothing but the box: black, while the box is lit."""
    ball = trimesh.creation.icosphere(subdivisions=1, radius=0.2)
    m, tr = _prepared(trimesh.util.concatenate([trimesh.creation.box((1, 1, 1)), ball]),
                      tmp_path, "ball_in_box")
    inside = np.linalg.norm(m.vertices, axis=1) < 0.3
    assert inside.sum() == len(ball.vertices)
    env = np.full((32, 64, 3), 10.0, np.float32)
    for r in _relighters(m, tr):
        rad = r.relight(env)
        np.testing.assert_array_equal(rad[inside], 0.0)
        assert rad[~inside].min() > 1.0


def test_output_is_non_negative_and_finite_for_stiff_maps(sphere):
    m, tr = sphere
    h = 64
    base = np.full((h, 2 * h, 3), 1.0, np.float32)
    sun = base.copy()
    sun[10, 37] = 1e6 / pixel_solid_angles(h)[10, 37] * pixel_solid_angles(h).mean()
    maps = {"sun 1e6": sun, "black": np.zeros_like(base)}
    for name, (i, j) in {"zenith": (0, 5), "horizon": (h // 2, 11), "seam": (h // 2, 0)}.items():
        e = np.zeros_like(base)
        e[i, j] = 1e4
        maps[name] = e
    for name, env in maps.items():
        for r in _relighters(m, tr):
            rad = r.relight(env)
            assert np.all(np.isfinite(rad)), name
            assert rad.min() >= -1e-6 * max(rad.max(), 1e-30), name
    for r in _relighters(m, tr):
        np.testing.assert_array_equal(r.relight(maps["black"]), 0.0)


def test_cap_vertices_get_their_exact_lighting(tmp_path):
    """Inside the cap around -Z the grid's rows are the vertices' own: equal to exact mode.
    Outside, the grid's result is what bilinear interpolation gives (it differs from exact)."""
    m, tr = _prepared(trimesh.creation.icosphere(subdivisions=3), tmp_path, "sph")
    rng = np.random.default_rng(5)
    env = (rng.random((32, 64, 3)) ** 8 * 50).astype(np.float32)  # a few bright pixels
    grid = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=32, cap_deg=25, sources=0)
    exact = ExactRelighter(tr, m.normals, m.albedo, env_height=32)
    a, b = grid.relight(env), exact.relight(env)
    cap = grid.cap
    assert cap.sum() > 10
    np.testing.assert_allclose(a[cap], b[cap], rtol=1e-5)
    assert np.abs(a[~cap] - b[~cap]).max() > 1e-3 * b.max()
    nocap = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=32, cap_deg=0, sources=0)
    c = nocap.relight(env)
    np.testing.assert_allclose(c[~cap], a[~cap], rtol=1e-6)
    assert not np.allclose(c[cap], a[cap], rtol=1e-3)


def test_rotating_the_environment_with_the_object_keeps_the_shading(tmp_path):
    """Turn the object by 90 degrees about +Z and roll the map by W/4 columns: the same light
    reaches the same vertices. The grid and the texels do not turn with them, so the result
    moves by the discretisation error, which this bounds: a wrong frame or map convention
    (a mirrored u, a swapped axis) moves it by the whole lighting contrast."""
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    other = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    other.apply_translation((0.7, 0.0, 0.2))
    both = trimesh.util.concatenate([mesh, other])
    turned = both.copy()
    turned.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (0, 0, 1)))
    m0, t0 = _prepared(both, tmp_path, "a")
    m1, t1 = _prepared(turned, tmp_path, "b")
    h = 32
    d = pixel_directions(h)
    env = (1.0 + 20.0 * np.clip(d @ _unit([1.0, 0.3, 0.4]), 0, 1) ** 4)[..., None] * \
        np.ones(3)
    env = env.astype(np.float32)
    rolled = np.roll(env, h // 2, axis=1)  # +90 degrees of azimuth
    for cls in (ExactRelighter, GridRelighter):
        kw = {"env_height": 32} if cls is ExactRelighter else {"env_height": 32, "grid": 16}
        a = cls(t0, m0.normals, m0.albedo, **kw).relight(env) @ LUM
        b = cls(t1, m1.normals, m1.albedo, **kw).relight(rolled) @ LUM
        contrast = a.max() - a.min()
        assert np.abs(a - b).max() < 0.05 * contrast
        assert np.sqrt(np.mean((a - b) ** 2)) < 0.01 * contrast


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def test_a_lighting_stays_valid_until_the_call_after_next(sphere):
    m, tr = sphere
    r = GridRelighter(tr, m.normals, m.albedo, grid=8, env_height=32)
    ones = np.ones((32, 64, 3), np.float32)
    a = r.lighting(ones)
    b = r.lighting(ones * 2)
    np.testing.assert_allclose(r.shade(a), 1.0, rtol=2e-4)  # not overwritten by b
    c = r.lighting(ones * 3)  # reuses a's buffer
    assert c.coefficients is a.coefficients and b.coefficients is not a.coefficients
    np.testing.assert_allclose(r.shade(b), 2.0, rtol=2e-4)
    np.testing.assert_allclose(r.shade(c), 3.0, rtol=2e-4)


def test_normals_on_the_poles_and_seams_shade_like_their_exact_lighting(tmp_path):
    """Vertices whose normals are exactly +-Z, on the equator (the chart switch) and on the
    octahedral map's folds (x = 0 or y = 0 below the equator): a plane of vertices per normal,
    unoccluded, under a smooth sky. Grid and exact agree there as well as elsewhere."""
    special = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0],
                        [0.6, 0, -0.8], [0, -0.6, -0.8], [-0.6, 0, -0.8], [0, 0.6, -0.8],
                        [0.6, 0.8, 0]], float)
    rng = np.random.default_rng(9)
    other = rng.normal(size=(200, 3))
    normals = np.concatenate([special, other / np.linalg.norm(other, axis=1, keepdims=True)])
    # One 1 cm triangle per normal, scattered over a kilometre, facing along it: the chance
    # that any texel ray meets another triangle is ~1e-10.
    tris, verts = [], []
    centres = rng.uniform(-500, 500, (len(normals), 3))
    for k, n in enumerate(normals):
        t = np.cross(n, [0.3, 0.5, 0.7])
        t /= np.linalg.norm(t)
        b = np.cross(n, t)
        c = centres[k]
        verts += [c, c + 0.01 * t, c + 0.01 * b]
        tris.append([3 * k, 3 * k + 1, 3 * k + 2])
    m, tr = _prepared(trimesh.Trimesh(verts, tris, process=False), tmp_path, "tris")
    assert tr.open.all()
    h = 32
    d = pixel_directions(h)
    env = (1.0 + 4.0 * np.clip(d @ _unit([0.2, -0.4, 0.9]), 0, 1) ** 3
           + 2.0 * np.clip(d @ _unit([0.5, 0.5, -0.7]), 0, 1) ** 2)[..., None] * np.ones(3)
    env = env.astype(np.float32)
    exact = ExactRelighter(tr, m.normals, m.albedo, env_height=32).relight(env)
    grid = GridRelighter(tr, m.normals, m.albedo, grid=32, env_height=32, sources=0).relight(env)
    assert np.all(np.isfinite(grid))
    rel = np.abs(grid - exact).max(axis=1) / exact.max()
    first = np.arange(len(m.normals)) < 3 * len(special)  # vertices of the special normals
    # Lighting this smooth varies by O(h^2) across a grid cell: the same small error at the
    # special normals as at random ones (a broken wrap or chart would be O(1)).
    assert rel[first].max() < max(2 * rel[~first].max(), 5e-3)

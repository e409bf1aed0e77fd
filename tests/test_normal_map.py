"""Normal maps: the tangents, the 9-term irradiance against a brute-force integral, and the
renderer's normal-mapped programs against their NumPy references."""

import numpy as np
import pytest

from ar_relight.core.equirect import pixel_directions, pixel_solid_angles
from ar_relight.core.normal_map import (
    NormalMap,
    diffuse_ratio,
    sh_basis,
    sh_irradiance,
    vertex_tangents,
)


def _grid(n=9, mirror=False):
    """A flat square (z = 0, facing +z) of n × n vertices with u along ±x and v along +y."""
    xs = np.linspace(-0.05, 0.05, n)
    x, y = np.meshgrid(xs, xs)
    v = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]
    uv = np.c_[(x.ravel() / 0.1 + 0.5) * (-1 if mirror else 1), y.ravel() / 0.1 + 0.5]
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            f += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return v, np.array(f), uv


@pytest.mark.parametrize("mirror", [False, True])
def test_tangents_follow_u_and_their_handedness_follows_v(mirror):
    v, f, uv = _grid(mirror=mirror)
    n = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    t = vertex_tangents(v, f, n, uv)
    np.testing.assert_allclose(t[:, :3], np.tile([-1.0 if mirror else 1.0, 0, 0], (len(v), 1)),
                               atol=1e-6)
    # cross(n, t) w is ∂P/∂v, +y, whichever way u runs.
    b = np.cross(n, t[:, :3]) * t[:, 3:]
    np.testing.assert_allclose(b, np.tile([0.0, 1.0, 0.0], (len(v), 1)), atol=1e-6)


def test_tangents_on_a_sphere_are_unit_and_orthogonal_to_the_normals():
    import trimesh

    s = trimesh.creation.uv_sphere(0.05, count=[16, 32])
    v = np.asarray(s.vertices)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    uv = np.c_[np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi) + 0.5, v[:, 2] / 0.1 + 0.5]
    t = vertex_tangents(v, s.faces, n, uv)
    assert np.all(np.isfinite(t))
    np.testing.assert_allclose(np.linalg.norm(t[:, :3], axis=1), 1.0, atol=1e-5)
    assert np.abs(np.sum(t[:, :3] * n, axis=1)).max() < 1e-5
    assert set(np.unique(t[:, 3])) <= {-1.0, 1.0}


def test_the_sh_irradiance_of_a_band_limited_map_is_its_integral():
    """A map made of bands 0-2 (positive): its 9-term irradiance is exact, so it matches the
    brute-force cosine integral to the map's discretisation (a 64-row map: 0.5 %)."""
    h = 64
    d = pixel_directions(h)
    coeffs = np.array([2.0, 0.3, 0.6, -0.2, 0.1, 0.2, 0.3, -0.1, 0.15])
    env = np.repeat((sh_basis(d) @ coeffs)[..., None], 3, axis=2).astype(np.float32)
    assert env.min() > 0
    sh = sh_irradiance(env)
    rng = np.random.default_rng(2)
    normals = rng.normal(size=(20, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    w = pixel_solid_angles(h)
    brute = np.array([np.sum(w * env[..., 0] * np.maximum(d @ n, 0)) for n in normals])
    np.testing.assert_allclose(sh_basis(normals) @ sh[:, 0], brute, rtol=5e-3)


def test_the_ratio_is_one_for_the_geometric_normal_and_finite_in_the_dark():
    env = np.zeros((32, 64, 3), np.float32)
    env[:4] = 10.0  # light from the zenith only
    sh = sh_irradiance(env)
    n = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    np.testing.assert_allclose(diffuse_ratio(sh, n, n), 1.0, rtol=1e-6, atol=0)
    r = diffuse_ratio(sh, n[[0]], n[[1]])  # lit normal over an unlit one: floored, finite
    assert np.all(np.isfinite(r)) and r[0] > 1


def _tilt_map(deg):
    """A 4 × 4 normal texture of one tangent-space vector, tilted ``deg`` towards +T."""
    a = np.radians(deg)
    return np.tile(np.array([np.sin(a), 0.0, np.cos(a)], np.float32), (4, 4, 1))


def _lamp_sh():
    env = np.full((32, 64, 3), 0.3, np.float32)
    d = pixel_directions(32)
    env[d @ np.array([0.8, 0.0, 0.6]) > 0.97] = 30.0
    return sh_irradiance(env)


def _draw(glossy, normal_texture, sh, light=(0.3, 0.25, 0.2)):
    """A textured quad (white texel) seen from straight above, 0.3 m, drawn diffuse or
    glossy (metal 0, roughness 0.5, a constant map), with ``normal_texture`` or none."""
    from ar_relight.render.normal_mapping import NormalInputs
    from ar_relight.render.renderer import Renderer
    from ar_relight.render.specular import GlossInputs

    v, f, uv = _grid()
    n = np.tile([0.0, 0.0, 1.0], (len(v), 1)).astype(np.float32)
    w, h, fpx = 120, 90, 300.0
    K = np.array([[fpx, 0, w / 2], [0, fpx, h / 2], [0, 0, 1.0]])
    T = np.diag([1.0, -1.0, -1.0, 1.0])  # looking down -z, image y along -y
    T[2, 3] = 0.3
    gloss = GlossInputs(n, np.ones((len(v), 3), np.float32), 0.0, 0.5) if glossy else None
    nm = None
    if normal_texture is not None:
        nm = NormalInputs(n, vertex_tangents(v, f, n, uv), normal_texture)
    with Renderer(w, h, K, None, samples=0) as r:
        r.set_mesh(v, f, False, uv, np.ones((2, 2, 3), np.float32), gloss=gloss,
                   normal_map=nm)
        r.set_radiance(np.tile(np.asarray(light, np.float32), (len(v), 1)))
        if glossy:
            r.set_specular_env(np.full((32, 64, 3), 0.5, np.float32))
        r.set_irradiance(sh)
        out = r.render(T)
    inside = out.alpha > 0.999
    ys, xs = np.nonzero(inside)
    view = np.c_[-(xs - w / 2) / fpx, (ys - h / 2) / fpx, np.ones(len(xs))]  # towards the eye
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    return out.radiance[inside], view


@pytest.mark.parametrize("glossy", [False, True])
def test_a_flat_normal_map_draws_as_none(glossy):
    flat, _ = _draw(glossy, _tilt_map(0.0), _lamp_sh())
    none, _ = _draw(glossy, None, _lamp_sh())
    np.testing.assert_allclose(flat, none, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("glossy", [False, True])
def test_the_normal_mapped_programs_are_their_numpy_references(glossy):
    """A constant tilt of 40° towards the tangent (+x): every pixel's normal is that tilt,
    its diffuse light turned by the 9-term ratio, its reflection by the tilted normal. The
    bound: 1 %, the split-sum table's interpolation (as for the untilted shader)."""
    from ar_relight.render.brdf import brdf_table, shade_reference

    sh, light = _lamp_sh(), np.array([0.3, 0.25, 0.2])
    got, view = _draw(glossy, _tilt_map(40.0), sh, light)
    k = len(got)
    assert k > 1000
    a = np.radians(40.0)
    n_p = np.tile([np.sin(a), 0.0, np.cos(a)], (k, 1))
    n_g = np.tile([0.0, 0.0, 1.0], (k, 1))
    np.testing.assert_allclose(NormalMap(_tilt_map(40.0)).normals(
        np.full((k, 2), 0.3), n_g, np.tile([1.0, 0, 0, 1], (k, 1))), n_p, atol=1e-6)
    lit = np.tile(light, (k, 1)) * diffuse_ratio(sh, n_p, n_g)[:, None]
    assert diffuse_ratio(sh, n_p[:1], n_g[:1])[0] > 1.1  # turned towards the lamp: brighter
    if not glossy:
        np.testing.assert_allclose(got, lit, rtol=1e-4)
        return
    want = shade_reference(lit, np.ones((k, 3)), n_p, view, np.zeros(k), np.full(k, 0.5),
                           np.ones(k), lambda r_, _: np.full((len(r_), 3), 0.5), brdf_table())
    assert np.all(np.abs(got - want) <= 0.01 * want)


def test_a_normal_mapped_asset_is_drawn_with_it_unless_turned_off(tmp_path, monkeypatch, caplog):
    """The pipeline's object: the file's normal texture read (and named in its report), its
    map's irradiance given to the renderer with each new map, and the drawing turned by it;
    ``normal_map="off"`` draws the surface's own normals, and says so."""
    import logging
    from types import SimpleNamespace

    from ar_relight.bench.normal_map import _glb
    from ar_relight.core.board import DEFAULT_BOARD
    from ar_relight.core.camera import look_at
    from ar_relight.pipeline.virtual_object import VirtualObject

    monkeypatch.setenv("AR_RELIGHT_CACHE", str(tmp_path / "cache"))
    path = _glb(tmp_path, "bumpy", 0.0, 0.5)
    env = np.full((32, 64, 3), 0.3, np.float32)
    env[pixel_directions(32) @ np.array([0.6, 0.0, 0.8]) > 0.97] = 30.0
    images = {}
    with caplog.at_level(logging.INFO):
        for k in ("on", "off"):
            o = VirtualObject(path, DEFAULT_BOARD, shadow=False, bounces=0, specular="off",
                              normal_map=k)
            assert (o.normal_map is not None) == (k == "on") and o.draws_the_map == (k == "on")
            assert o.mesh.report["normal_map"] == [128, 256]
            K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])
            r = o.renderer((160, 120), SimpleNamespace(camera_matrix=K,
                                                      dist_coeffs=np.zeros(5)), 0)
            radiance, _ = o.light(env)
            r.set_radiance(o.render_radiance(radiance))
            assert (o.set_reflections(r, env) is None) == (k == "off")
            T = look_at(o.centre_m + [0.25, -0.1, 0.1], o.centre_m)
            images[k] = r.render(T).radiance
            r.release()
    assert "normal map skipped: turned off" in caplog.text
    covered = images["off"].sum(axis=2) > 0
    diff = np.abs(images["on"] - images["off"]).sum(axis=2)[covered]
    assert np.mean(diff > 0.05 * images["off"].sum(axis=2)[covered]) > 0.2  # the bumps show

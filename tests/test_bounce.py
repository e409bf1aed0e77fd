"""Interreflection maps (prt.bounce) and their application (relight.bounce): Embree against a
per-ray NumPy reference, view factors and furnaces whose answers are known, the cache."""

import logging
import math

import numpy as np
import pytest

from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.errors import ParameterError
from ar_relight.prt.bounce import BOUNCE_RAYS, bounce_maps, compute_maps, cosine_pattern
from ar_relight.relight.bounce import Interreflection, check_table_albedo, reference_bounce


def _grid(n, half, z=0.0, centre=(0.0, 0.0)):
    """An n x n grid of vertices (x fastest) over a square of half-size ``half`` at height z,
    and its triangles counter-clockwise seen from +Z."""
    ax = np.linspace(-half, half, n)
    gx, gy = np.meshgrid(centre[0] + ax, centre[1] + ax)
    v = np.stack([gx.ravel(), gy.ravel(), np.full(n * n, z)], 1).astype(np.float32)
    i = np.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).ravel()
    f = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return v, f.astype(np.int32)


def _facing_walls():
    """Two vertical 3 x 3-vertex walls 4 cm apart facing each other, standing on z = 0
    (normals +-X), and an 8 x 8 plane grid under them."""
    v, f = _grid(3, 0.02)
    wall = np.stack([np.zeros(9), v[:, 0], v[:, 1] + 0.02], 1)  # x = 0, y, z in [0, 0.04]
    left, right = wall - [0.02, 0, 0], wall + [0.02, 0, 0]
    verts = np.concatenate([left, right]).astype(np.float32)
    faces = np.concatenate([f[:, ::-1], f + 9]).astype(np.int32)
    normals = np.concatenate([np.tile([1.0, 0, 0], (9, 1)), np.tile([-1.0, 0, 0], (9, 1))])
    plane, _ = _grid(8, 0.06)
    return verts, faces, normals.astype(np.float32), plane


def _dense(m):
    return None if m is None else m.toarray().astype(np.float64)


def test_embree_maps_equal_the_per_ray_reference():
    verts, faces, normals, plane = _facing_walls()
    maps = compute_maps(verts, faces, normals, plane, rays=64)
    ref = reference_bounce(verts, faces, normals, plane, 64)
    # The same rays: each entry counts rays x 1/64 (object hits at their triangle's nearest
    # vertex, bilinear plane weights); a ray classified otherwise would move an entry by
    # 1/64 ~ 0.016 (a bilinear weight by ~1e-3), float32 rounding by ~1e-8 per ray.
    for got, want in zip((_dense(maps.obj), _dense(maps.plane), maps.far, _dense(maps.env),
                          _dense(maps.onto_plane)), ref, strict=True):
        np.testing.assert_allclose(got, want, atol=2e-6)
    # The walls see each other and the table: every ray of a wall vertex is accounted for
    # once (object, plane grid, beyond it) or escapes upwards.
    total = maps.obj.sum(1).A1 + maps.plane.sum(1).A1 + maps.far
    assert np.all(total <= 1 + 1e-6) and np.all(maps.obj.sum(1).A1 > 0.05)
    np.testing.assert_allclose(maps.env.sum(1).A1, maps.plane.sum(1).A1 + maps.far, atol=1e-6)


def test_the_same_rays_give_the_same_bytes():
    verts, faces, normals, plane = _facing_walls()
    a, b = (compute_maps(verts, faces, normals, plane, rays=64) for _ in range(2))
    for x, y in zip((a.obj, a.plane, a.env, a.onto_plane), (b.obj, b.plane, b.env,
                                                             b.onto_plane), strict=True):
        assert x.data.tobytes() == y.data.tobytes() and np.array_equal(x.indices, y.indices)


def test_cosine_pattern_is_cosine_weighted():
    d = cosine_pattern(4096)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-12)
    # E[cos] = 2/3 and E[cos^2] = 1/2 under the pdf cos/pi; stratified, far below the
    # unstratified noise sqrt(var / N) ~ 0.004.
    assert abs(d[:, 2].mean() - 2 / 3) < 2e-3 and abs((d[:, 2] ** 2).mean() - 0.5) < 2e-3
    assert abs(d[:, 0].mean()) < 2e-3 and abs(d[:, 1].mean()) < 2e-3


def _view_factor_centred_square(half, h):
    """Cosine-weighted fraction of the hemisphere of a point under the centre of a parallel
    square (side 2 half) at distance h: four corner view factors (Howell, C-11)."""
    a = b = half / h
    corner = (a / math.sqrt(1 + a * a) * math.atan(b / math.sqrt(1 + a * a))
              + b / math.sqrt(1 + b * b) * math.atan(a / math.sqrt(1 + b * b))) / (2 * math.pi)
    return 4 * corner


# With N = k^2 stratified rays, only strata the square's edge crosses are in error (about 4k
# of them, each off by at most 1/N): the hit fraction is within ~sqrt(4k)/N ~ 0.002 at N =
# 4096 as a random sum, 3x that as the bound.
VF_TOL = 0.006


@pytest.mark.parametrize("half, h", [(0.05, 0.05), (0.02, 0.06)])
def test_parallel_plates_view_factor(half, h):
    recv, rf = _grid(3, 0.01)  # centre vertex 4 at the origin, facing +Z
    em, ef = _grid(2, half, z=h)
    verts = np.concatenate([recv, em])
    faces = np.concatenate([rf, ef[:, ::-1] + 9])
    normals = np.concatenate([np.tile([0, 0, 1.0], (9, 1)), np.tile([0, 0, -1.0], (4, 1))])
    maps = compute_maps(verts, faces, normals.astype(np.float32), None, rays=4096)
    f = _view_factor_centred_square(half, h)
    row = maps.obj.getrow(4).toarray().ravel()
    assert abs(row[9:].sum() - f) < VF_TOL and row[:9].sum() == 0
    # Uniform direct radiance 1 on the emitter, 0 on the receiver: L1 = albedo * F.
    direct = np.zeros((13, 3), np.float32)
    direct[9:] = 1
    albedo = np.full((13, 3), 0.6, np.float32)
    out, _ = Interreflection(maps, albedo, bounces=1).apply(direct, None)
    assert abs(out[4, 0] - 0.6 * f) < 0.6 * VF_TOL


def test_closed_box_furnace():
    """Inside a closed box every ray hits the box: with uniform direct radiance 1 and albedo
    a, bounce k adds a^k exactly (each ray's weight 1/N lands on one vertex)."""
    import trimesh

    box = trimesh.creation.box((0.1, 0.1, 0.1)).subdivide().subdivide()
    verts = (np.asarray(box.vertices) + [0, 0, 0.05]).astype(np.float32)
    faces = np.asarray(box.faces)[:, ::-1].astype(np.int32)  # facing in
    normals = -np.asarray(box.vertex_normals, np.float32)
    maps = compute_maps(verts, faces, normals, None, rays=64)
    np.testing.assert_allclose(maps.obj.sum(1).A1, 1, atol=1e-5)
    a = 0.5
    direct = np.ones((len(verts), 3), np.float32)
    albedo = np.full_like(direct, a)
    for k in range(4):
        out, _ = Interreflection(maps, albedo, bounces=k).apply(direct, None)
        np.testing.assert_allclose(out, sum(a ** j for j in range(k + 1)), rtol=1e-5)


def _uniform_map(value, h=32):
    return np.full((h, 2 * h, 3), value, np.float32)


def test_table_replaces_the_map_below():
    """A plate facing down 3 cm above the centre of the plane grid (half-size 5 cm): its
    rays all reach z = 0; under a uniform map L, with a table of albedo rho (ratio 1),
    L1 = albedo * (rho / pi * pi L - L) = albedo * L * (rho - 1), wherever the ray lands."""
    plate, pf = _grid(3, 0.01, z=0.03)
    plane, _ = _grid(11, 0.05)
    normals = np.tile([0, 0, -1.0], (9, 1)).astype(np.float32)
    maps = compute_maps(plate, pf[:, ::-1], normals, plane, rays=4096)
    f = _view_factor_centred_square(0.05, 0.03)
    assert abs(maps.plane.getrow(4).sum() - f) < VF_TOL
    assert abs(maps.far[4] - (1 - f)) < VF_TOL
    np.testing.assert_allclose(maps.env.sum(1).A1, 1, atol=1e-6)
    lam, rho, kd = 0.5, 0.3, 0.8
    ir = Interreflection(maps, np.full((9, 3), kd, np.float32), bounces=1)
    env = _uniform_map(lam)
    # E_up of a uniform map is pi L: 64 rows of pixel-centre cosines, 16 sources split
    # off and added back: within 1e-3 of it.
    np.testing.assert_allclose(ir.table_irradiance(env), math.pi * lam, rtol=1e-3)
    direct = np.ones((9, 3), np.float32)
    out, _ = ir.apply(direct, env, np.ones(len(plane), np.float32), table_albedo=rho)
    np.testing.assert_allclose(out, 1 + kd * lam * (rho - 1), rtol=2e-3)
    # Without a known table albedo the map's lower hemisphere stands in: no table term.
    out, _ = ir.apply(direct, env, None)
    np.testing.assert_allclose(out, 1, rtol=1e-6)


def test_object_light_onto_the_table():
    """A plane vertex under the centre of a downward plate of uniform radiance L receives
    E = pi F L from it: its ratio rises by Y(pi F L) / Y(E_up)."""
    plate, pf = _grid(2, 0.02, z=0.02)
    plane, _ = _grid(9, 0.04)  # vertex 40 at the centre
    normals = np.tile([0, 0, -1.0], (4, 1)).astype(np.float32)
    maps = compute_maps(plate, pf[:, ::-1], normals, plane, rays=4096)
    f = _view_factor_centred_square(0.02, 0.02)
    ir = Interreflection(maps, np.full((4, 3), 0.5, np.float32), bounces=1)
    env = _uniform_map(1.0)
    direct = np.full((4, 3), 0.2, np.float32)
    ratio = np.full(len(plane), 0.5, np.float32)
    out, r2 = ir.apply(direct, env, ratio, table_albedo=0.5)
    y = np.asarray(REC709_LUMINANCE)
    e_obj = math.pi * f * out[0]  # the plate's own radiance after its bounce, uniform
    want = 0.5 + (e_obj @ y) / (ir.table_irradiance(env) @ y)
    assert abs(r2[40] - want) < 0.5 * VF_TOL * math.pi * 0.2  # the view factor's error
    assert np.all(r2 >= ratio) and r2.max() <= 1.5


def test_bounces_zero_is_the_input_itself():
    verts, faces, normals, plane = _facing_walls()
    maps = compute_maps(verts, faces, normals, plane, rays=16)
    direct = np.random.default_rng(0).random((len(verts), 3)).astype(np.float32)
    ratio = np.ones(len(plane), np.float32)
    ir = Interreflection(maps, np.full_like(direct, 0.7), 0, plane, table_albedo=0.4)
    out, r = ir.apply(direct, _uniform_map(1.0), ratio)
    assert out is direct and r is ratio


def test_second_bounce_is_the_object_map_again():
    verts, faces, normals, plane = _facing_walls()
    maps = compute_maps(verts, faces, normals, plane, rays=64)
    rng = np.random.default_rng(1)
    direct = (1 + rng.random((len(verts), 3))).astype(np.float32)  # nothing clipped at 0
    kd = np.full_like(direct, 0.7)
    env, ratio = _uniform_map(0.3), np.ones(len(plane), np.float32)
    one, _ = Interreflection(maps, kd, 1, plane, 0.4).apply(direct, env, ratio)
    two, _ = Interreflection(maps, kd, 2, plane, 0.4).apply(direct, env, ratio)
    np.testing.assert_allclose(two - one, kd * (maps.obj @ (one - direct)), atol=1e-6)


def test_table_albedo_and_rays_are_checked():
    assert check_table_albedo(None) is None
    np.testing.assert_array_equal(check_table_albedo(0.5), [0.5, 0.5, 0.5])
    for bad in (0.0, 1.5, (0.2, 0.3), float("nan")):
        with pytest.raises(ParameterError, match="table_albedo"):
            check_table_albedo(bad)
    with pytest.raises(ParameterError, match="bounce_rays"):
        BOUNCE_RAYS.check(100 + 1)


def test_cache_reused_and_a_damaged_file_recomputed(tmp_path, monkeypatch, caplog):
    monkeypatch.setenv("AR_RELIGHT_CACHE", str(tmp_path))
    verts, faces, normals, plane = _facing_walls()
    a = bounce_maps(verts, faces, normals, plane, rays=16, name="walls")
    assert not a.stats["from_cache"]
    b = bounce_maps(verts, faces, normals, plane, rays=16, name="walls")
    assert b.stats["from_cache"] and (a.obj != b.obj).nnz == 0
    np.testing.assert_array_equal(a.far, b.far)
    path = next(tmp_path.glob("walls-bounce-*.npz"))
    good = path.read_bytes()
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["obj_data"][0] += 0.25  # an edited value under the old checksum
    np.savez(path, **arrays)
    for damaged in (None, good[: len(good) // 2]):  # edited, then cut short
        if damaged is not None:
            path.write_bytes(damaged)
        caplog.clear()
        with caplog.at_level(logging.WARNING, "ar_relight.prt.bounce"):
            c = bounce_maps(verts, faces, normals, plane, rays=16, name="walls")
        assert not c.stats["from_cache"] and "recomputing" in caplog.text
        assert (a.obj != c.obj).nnz == 0
    assert bounce_maps(verts, faces, normals, plane, rays=16, name="walls").stats[
        "from_cache"]  # rewritten good
    # Other rays are another file, not this one taken for them.
    d = bounce_maps(verts, faces, normals, plane, rays=64, name="walls")
    assert not d.stats["from_cache"] and len(list(tmp_path.glob("walls-bounce-*.npz"))) == 2

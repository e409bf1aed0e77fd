"""Visibility by Embree against analytic answers and a NumPy ray caster."""

import numpy as np
import pytest
import trimesh

from ar_relight.core.hemisphere import texel_directions, texel_solid_angles
from ar_relight.prt.mesh import PreparedMesh, area_weighted_normals
from ar_relight.prt.precompute import precompute
from ar_relight.prt.visibility import (
    EmbreeScene,
    origin_offset,
    visibility,
    visibility_reference,
)

RES = 16


def _vis(vertices, faces, points, normals, res=RES):
    scene = EmbreeScene(vertices, faces)
    off = origin_offset(vertices)
    return visibility(scene, np.asarray(points, np.float32), np.asarray(normals, np.float32),
                      res, off)


def _grid_plane(n=9, size=2.0):
    x, y = np.meshgrid(np.linspace(-size / 2, size / 2, n), np.linspace(-size / 2, size / 2, n))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(n * n)].astype(np.float32)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = i * n + j
    f = np.concatenate([np.stack([a, a + 1, a + n + 1], -1).reshape(-1, 3),
                        np.stack([a, a + n + 1, a + n], -1).reshape(-1, 3)])
    return v, f.astype(np.int32)


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_plane_is_fully_open_at_any_scale(scale):
    v, f = _grid_plane()
    v = v * scale
    vis = _vis(v, f, v, np.tile([0, 0, 1.0], (len(v), 1)), 64)
    assert vis.min() == 1  # no self-shadow acne


def test_inside_a_closed_sphere_everything_is_blocked():
    s = trimesh.creation.icosphere(3, radius=1.0)
    pts = np.array([[0, 0, 0], [0.3, -0.2, 0.5], [0, 0, 0.95]])
    nrm = np.array([[0, 0, 1.0], [1, 0, 0], [0, 0, 1]])
    assert _vis(s.vertices, s.faces, pts, nrm, 32).max() == 0


def test_thin_wall_does_not_leak():
    # Two faces 1e-4 of the mesh size apart: a vertex just under the upper one sees it.
    v, f = _grid_plane(3, 1.0)
    top = v + [0, 0, 1e-4]
    verts = np.concatenate([v, top])
    faces = np.concatenate([f, f[:, ::-1] + len(v)])
    vis = _vis(verts, faces, v[4:5], [[0, 0, 1.0]], 32)
    assert vis.max() == 0


def test_cube_floor_sees_the_opening_with_its_analytic_solid_angle():
    # An open box (no lid) of side 2, the vertex at the centre of its floor: what it sees is
    # the top opening, a 2x2 square at height 2: solid angle 4 asin(a b / sqrt((a^2 + 4d^2)
    # (b^2 + 4d^2))) with a = b = 2, d = 2.
    box = trimesh.creation.box(extents=(2, 2, 2))
    box.apply_translation([0, 0, 1])
    lid = box.triangles_center[:, 2] > 1.999
    faces = box.faces[~lid]
    v, f = _grid_plane(3, 2.0)  # a floor vertex at the centre, on its own floor
    verts = np.concatenate([box.vertices, v])
    faces = np.concatenate([faces, f + len(box.vertices)])
    res = 128
    vis = _vis(verts, faces, [[0, 0, 0]], [[0, 0, 1.0]], res)[0]
    seen = (vis * texel_solid_angles(res)).sum()
    a = b = d = 2.0
    exact = 4 * np.arcsin(a * b / np.sqrt((a * a + 4 * d * d) * (b * b + 4 * d * d)))
    # Texels straddling the rim are all-or-nothing by their centre: the error is bounded by
    # the solid angle of the rim's texels, about a perimeter's worth of texel widths.
    rim = 4 * 4 * texel_solid_angles(res).mean() * res / 4
    assert abs(seen - exact) < rim, (seen, exact, rim)
    assert abs(seen / exact - 1) < 0.02


def test_disc_shadows_exactly_the_texels_whose_rays_hit_it():
    h, r = 0.5, 0.3
    disc = trimesh.creation.cylinder(radius=r, height=1e-4, sections=256)
    disc.apply_translation([0, 0, h])
    v, f = _grid_plane(3, 0.2)
    verts = np.concatenate([disc.vertices, v])
    faces = np.concatenate([disc.faces, f + len(disc.vertices)])
    res = 64
    vis = _vis(verts, faces, [[0, 0, 0]], [[0, 0, 1.0]], res)[0]
    d = texel_directions(res)
    radial = np.hypot(d[..., 0], d[..., 1]) / d[..., 2] * (h - 5e-5)
    blocked = radial < r
    # The polygonal disc's rim lies between r cos(pi/256) and r: only texels there may differ.
    unsure = (radial > r * np.cos(np.pi / 256) * 0.999) & (radial < r * 1.001)
    assert np.array_equal((vis == 0)[~unsure], blocked[~unsure])
    assert blocked.sum() > 50


def test_embree_matches_numpy_reference_on_a_tiny_mesh():
    rng = np.random.default_rng(5)
    v, f = _grid_plane(4, 1.0)
    v[:, 2] = rng.uniform(0, 0.3, len(v)).astype(np.float32)
    bump = trimesh.creation.icosphere(1, radius=0.15)
    verts = np.concatenate([v, bump.vertices + [0.1, 0.1, 0.35]]).astype(np.float32)
    faces = np.concatenate([f, bump.faces + len(v)]).astype(np.int32)
    normals = area_weighted_normals(verts, faces).astype(np.float32)
    res = 16
    off = origin_offset(verts)
    emb = visibility(EmbreeScene(verts, faces), verts[: len(v)], normals[: len(v)], res, off)
    ref = visibility_reference(verts, faces, verts[: len(v)], normals[: len(v)], res, off)
    # Rays that graze an edge may fall either way in float32 vs float64: allow a handful.
    assert 0 < (emb == 0).sum()
    assert (emb != ref).sum() <= 3, (emb != ref).sum()


def _prepared(vertices, faces, name="t", watertight=False):
    v = np.asarray(vertices, np.float32)
    n = area_weighted_normals(v, faces).astype(np.float32)
    return PreparedMesh(name, v, np.asarray(faces, np.int32), n,
                        np.full((len(v), 3), 0.7, np.float32), {"watertight": watertight})


def test_convex_mesh_casts_no_rays(tmp_path):
    s = trimesh.creation.icosphere(2)
    r = precompute(_prepared(s.vertices, s.faces, watertight=True), res=16,
                   out=tmp_path / "t.npz")
    assert r.stats["rays"] == 0 and "convex" in r.stats["skipped"]
    assert r.transfer.open.all() and len(r.transfer.value) == 0


def test_a_mesh_off_centre_precomputes_and_saves(tmp_path):
    # Off the origin by a few of its sizes the float32-ulp term sets the ray offset; it must
    # come out a Python float, as the transfer file's JSON stats hold it.
    s = trimesh.creation.box((0.1, 0.1, 0.1))
    v = s.vertices + (0.5, 0.0, 0.05)
    off = origin_offset(v)
    assert type(off) is float
    # Not watertight: not taken for convex, so its rays are cast.
    r = precompute(_prepared(v, s.faces), res=16, out=tmp_path / "t.npz")
    assert r.path.is_file() and r.stats["rays"] > 0

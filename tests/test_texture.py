"""Albedo per pixel (``prt.texture``, ``prt.seams``, the renderer's textured program): the
texture's lookup against its definition, the mesh split at its UV seams after repair with
every corner's UV kept, and a textured surface drawn with the detail a per-vertex albedo
loses, against the exact image of an open plane in uniform light."""

import numpy as np
import pytest
import trimesh
from PIL import Image

from ar_relight.core.base_colour import BaseColour, srgb_to_linear
from ar_relight.core.mesh_frame import MeshImport
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.texture import ALBEDO_FLOOR, split_at_seams

# Sub-texel precision of texture filtering: 8 bits on current GPUs (llvmpipe filters in
# float). A lookup may be off by this fraction of the neighbouring texels' range.
FILTER_STEP = 2.0**-8


def _texture(h, w, seed=0):
    return np.random.default_rng(seed).uniform(0, 1, (h, w, 3)).astype(np.float32)


def test_lookups_hit_texel_centres_and_repeat():
    img = _texture(4, 8)
    t = BaseColour(img)
    i, j = np.meshgrid(np.arange(4), np.arange(8), indexing="ij")
    uv = np.c_[((j + 0.5) / 8).ravel(), (1 - (i + 0.5) / 4).ravel()]  # v up the image
    np.testing.assert_allclose(t.sample(uv), img.reshape(-1, 3), atol=1e-6)
    rng = np.random.default_rng(1)
    uv = rng.uniform(-1, 2, (100, 2))
    np.testing.assert_allclose(t.sample(uv + [1, -2]), t.sample(uv), atol=1e-5)
    # Halfway between two texel centres: their mean.
    mid = t.sample([[1 / 8, 1 - 0.5 / 4]])
    np.testing.assert_allclose(mid[0], (img[0, 0] + img[0, 1]) / 2, atol=1e-6)


def test_a_material_is_decoded_from_srgb_and_times_its_factor():
    class Material:  # trimesh's PBRMaterial's two fields read here
        baseColorTexture = Image.fromarray(np.full((2, 2, 3), 128, np.uint8))
        baseColorFactor = np.array([255, 128, 0, 255], np.uint8)

    t = BaseColour.from_material(Material)
    want = srgb_to_linear(128 / 255) * np.array([1, 128 / 255, 0])
    np.testing.assert_allclose(t.image[0, 0], want, rtol=1e-6)


def test_split_at_seams_keeps_each_corner_and_its_vertex():
    rng = np.random.default_rng(2)
    faces = rng.integers(0, 30, (200, 3))
    uv = rng.integers(0, 3, (200, 3, 2)) / 2.0  # few distinct UVs: many shared corners
    vertex, ruv, rfaces = split_at_seams(faces, uv, 30)
    np.testing.assert_array_equal(vertex[rfaces], faces)
    np.testing.assert_array_equal(ruv[rfaces], uv.astype(np.float32))
    pairs = {(int(v), tuple(u)) for v, u in zip(faces.ravel(), uv.reshape(-1, 2).tolist(),
                                                strict=True)}
    assert len(vertex) == len(pairs)


def _cube_glb(tmp_path, flip=()):
    """A unit cube as an exporter writes it: 24 vertices (four per side, each side its own
    patch of a 4x4 texture), some faces' winding flipped (repair turns them back)."""
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    verts, faces, uvs = [], [], []
    for k, f in enumerate(box.faces):  # every triangle its own three corners
        verts += list(box.vertices[f])
        corners = [3 * k, 3 * k + 1, 3 * k + 2]
        faces.append(corners[::-1] if k in flip else corners)
        cell = np.array([k % 4, k // 4 % 3]) / 4.0
        uvs += [cell + [0.05, 0.05], cell + [0.2, 0.05], cell + [0.05, 0.2]]
    img = Image.fromarray((_texture(4, 4, 3) * 255).astype(np.uint8))
    mesh = trimesh.Trimesh(np.array(verts), np.array(faces), process=False,
                           visual=trimesh.visual.TextureVisuals(uv=np.array(uvs), image=img))
    path = tmp_path / "cube.glb"
    mesh.export(path)
    return path, np.array(verts), np.array(faces), np.array(uvs)


@pytest.mark.parametrize("flip", [(), (0, 5, 7)])
def test_the_repaired_mesh_keeps_every_corners_uv(tmp_path, flip):
    path, verts, faces, _ = _cube_glb(tmp_path, flip)
    m = load_mesh(path, importing=MeshImport(up="z", keep_origin=True))
    s = m.surface
    assert len(m.vertices) == 8 and len(m.faces) == 12
    np.testing.assert_array_equal(s.vertex[s.faces], m.faces)
    # Each repaired corner has the UV its position had in that triangle as written.
    read = trimesh.load(path, force="mesh", process=False)  # trimesh's UVs (v up)
    by_corner = {}
    for f in range(len(faces)):
        key = frozenset(map(tuple, np.round(verts[faces[f]], 6)))
        for c in range(3):
            by_corner[key, tuple(np.round(verts[faces[f, c]], 6))] = read.visual.uv[
                faces[f, c]]
    for f in range(len(m.faces)):
        pos = np.round(m.vertices[m.faces[f]].astype(np.float64), 6)
        key = frozenset(map(tuple, pos))
        for c in range(3):
            np.testing.assert_allclose(s.uv[s.faces[f, c]], by_corner[key, tuple(pos[c])],
                                       atol=1e-6)
    # The transfer's albedo at each vertex is one of its texels, floored.
    texels = np.maximum(s.texture.sample(s.uv), ALBEDO_FLOOR)
    assert all(np.any(np.all(np.isclose(texels[s.vertex == v], m.albedo[v], atol=1e-6),
                             axis=1)) for v in range(8))


def _quad_glb(tmp_path, tex):
    """A 0.2 m square lying on the table (two triangles, four vertices), UVs over it once."""
    v = np.array([[-0.1, -0.1, 0], [0.1, -0.1, 0], [0.1, 0.1, 0], [-0.1, 0.1, 0]])
    img = Image.fromarray(tex)
    mesh = trimesh.Trimesh(v, [[0, 1, 2], [0, 2, 3]], process=False, visual=trimesh.visual.
                           TextureVisuals(uv=[[0, 0], [1, 0], [1, 1], [0, 1]], image=img))
    path = tmp_path / "quad.glb"
    mesh.export(path)
    return path


def _gradient_energy(img):
    return float(sum(np.sum(np.diff(img, axis=a) ** 2) for a in (0, 1)))


def test_a_texture_is_drawn_per_pixel_with_its_detail(tmp_path):
    """An open plane facing up under uniform radiance L from the upper hemisphere leaves
    each point at exactly albedo · L: the truth is the texture itself. Drawn per pixel, the
    image is that truth to the filtering's precision; drawn per vertex (the four corners'
    texels interpolated), the 16x16 texture's detail is gone."""
    from ar_relight.render.renderer import Renderer

    tex8 = (np.random.default_rng(4).uniform(0, 1, (16, 16, 3)) * 255).astype(np.uint8)
    m = load_mesh(_quad_glb(tmp_path, tex8), importing=MeshImport(up="z", keep_origin=True))
    s = m.surface
    L = 0.8
    radiance = m.albedo * L  # the exact radiance of the open plane at its vertices
    K = np.array([[600.0, 0, 160], [0, 600, 120], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking straight down from 0.6 m
    T[2, 3] = 0.6
    with Renderer(320, 240, K, None, samples=0) as r:
        r.set_mesh(m.vertices[s.vertex], s.faces, False, s.uv, s.texture.image)
        r.set_radiance(s.shading(radiance, m.albedo))
        per_pixel = r.render(T)
        r.set_mesh(m.vertices, m.faces, False)
        r.set_radiance(radiance)
        per_vertex = r.render(T)
    inside = per_pixel.alpha > 0.999
    ys, xs = np.nonzero(inside)

    def texel(dx):  # the texture under the point dx pixels right of each pixel's centre
        X, Y = (xs + dx - 160) / 1000.0, -(ys - 120) / 1000.0  # its point on the table
        return s.texture.sample(np.c_[(X + 0.1) / 0.2, (Y + 0.1) / 0.2])

    truth = np.zeros_like(per_pixel.radiance)
    truth[ys, xs] = L * texel(0.0)
    # The drawing's lookup as its shader defines it: two bilinear lookups a quarter pixel
    # either side along the footprint's longer axis (x: the view is square-on, the texture
    # magnified, so level 0 is read).
    drawn = np.zeros_like(truth)
    drawn[ys, xs] = L * (texel(-0.25) + texel(0.25)) / 2
    err = np.abs(per_pixel.radiance - drawn)[inside]
    assert err.max() <= FILTER_STEP * L + 1e-5
    # The figures the issue sets for a textured object (rel RMS <= 6 %, gradient energy
    # >= 0.9 of the truth's): met per pixel, missed per vertex.
    box = np.s_[ys.min() + 1:ys.max(), xs.min() + 1:xs.max()]

    def figures(out):
        rel = np.sqrt(np.mean((out.radiance - truth)[inside] ** 2) / np.mean(truth[inside] ** 2))
        return rel, _gradient_energy(out.radiance[box]) / _gradient_energy(truth[box])

    rel, energy = figures(per_pixel)
    assert rel <= 0.06 and energy >= 0.9, (rel, energy)
    rel_v, energy_v = figures(per_vertex)
    assert rel_v > 0.06 and energy_v < 0.9, (rel_v, energy_v)


def test_a_placed_textured_object_draws_its_split_surface(shared_data):
    """The Duck placed on the board: its renderer draws the split surface, and at each drawn
    vertex the attribute times the vertex's own texel is the welded vertex's radiance."""
    from ar_relight.core.board import DEFAULT_BOARD
    from ar_relight.pipeline.virtual_object import VirtualObject

    board = DEFAULT_BOARD
    obj = VirtualObject(shared_data / "meshes" / "Duck.glb", board, bounces=0, shadow=False,
                        importing=MeshImport(fit_m=0.12))
    s = obj.mesh.surface
    assert obj.render_vertices == len(s.vertex) > len(obj.vertices)
    radiance = np.random.default_rng(5).uniform(0, 1, (len(obj.vertices), 3)).astype(
        np.float32)
    attr = obj.render_radiance(radiance)
    own = np.all(np.isclose(np.maximum(s.texture.sample(s.uv), ALBEDO_FLOOR),
                            obj.mesh.albedo[s.vertex], atol=1e-6), axis=1)
    assert own.mean() > 0.5  # most drawn vertices are their welded vertex's first UV
    np.testing.assert_allclose((attr * np.maximum(s.texture.sample(s.uv), ALBEDO_FLOOR))[own],
                               radiance[s.vertex][own], rtol=1e-5, atol=1e-7)
    # Drawn per vertex (--texture vertex) and diffuse: the welded mesh and its radiance as
    # they are; glossy (the Duck's material: roughness 1), its light over π, times its albedo.
    flat = VirtualObject(shared_data / "meshes" / "Duck.glb", board, bounces=0, shadow=False,
                         importing=MeshImport(fit_m=0.12), texture="vertex", specular="off")
    assert flat.surface is None and flat.render_vertices == len(flat.vertices)
    assert flat.render_radiance(radiance) is radiance
    glossy = VirtualObject(shared_data / "meshes" / "Duck.glb", board, bounces=0,
                           shadow=False, importing=MeshImport(fit_m=0.12), texture="vertex")
    assert glossy.gloss is not None and glossy.surface is None
    np.testing.assert_allclose(glossy.render_radiance(radiance) * glossy.mesh.albedo,
                               radiance, rtol=1e-5, atol=1e-7)


def test_a_relit_textured_glb_keeps_its_texture_and_folds_back(tmp_path):
    """``relight --out x.glb`` of a textured mesh: written as drawn, with its texture, and
    the light as vertex colours (a viewer's texture × vertex colour is the relit asset); read
    back, the same N vertices as every other format; loaded again, the same mesh and
    albedo."""
    import json
    import struct

    from ar_relight.relight.result import display_colors, read_result, write_result

    path, *_ = _cube_glb(tmp_path)
    m = load_mesh(path)
    rng = np.random.default_rng(6)
    radiance = (m.albedo * rng.uniform(0.2, 1.0, (len(m.vertices), 1))).astype(np.float32)
    out = tmp_path / "relit.glb"
    write_result(out, m.vertices, m.normals, radiance, m.albedo, {"method": "test"}, m.faces,
                 surface=m.surface)
    arrays, meta = read_result(out)
    for k, want in (("vertices", m.vertices), ("radiance", radiance), ("albedo", m.albedo)):
        np.testing.assert_array_equal(arrays[k], want)
    np.testing.assert_array_equal(arrays["faces"], m.faces)
    back = load_mesh(out)
    np.testing.assert_array_equal(back.vertices, m.vertices)
    np.testing.assert_allclose(back.albedo, m.albedo, atol=1e-6)  # 8-bit sRGB both ways
    data = out.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + n])
    prim = tree["meshes"][0]["primitives"][0]
    assert {"TEXCOORD_0", "COLOR_0", "_VERTEX"} <= set(prim["attributes"])
    mat = tree["materials"][prim["material"]]
    assert "baseColorTexture" in mat["pbrMetallicRoughness"] and \
        "KHR_materials_unlit" in mat["extensions"] and len(tree["materials"]) == 1
    # What a viewer shows at a vertex whose texel is its own: texel × COLOR_0 = the radiance
    # by the display rule's scale.
    s = m.surface
    colour = _accessor_of(tree, data[20 + n + 8:], prim["attributes"]["COLOR_0"])
    own = np.all(np.isclose(np.maximum(s.texture.sample(s.uv), ALBEDO_FLOOR),
                            m.albedo[s.vertex], atol=1e-6), axis=1)
    scale = meta["display"]["exposure_scale"]
    shown = colour * s.texture.sample(s.uv)
    free = own & (colour < 1).all(axis=1)  # not clipped by the display rule
    assert free.any()
    np.testing.assert_allclose(shown[free], radiance[s.vertex][free] * scale, rtol=1e-4,
                               atol=1e-6)
    assert display_colors(radiance)[0].shape == (len(m.vertices), 3)


def _accessor_of(tree, binary, index):
    acc = tree["accessors"][index]
    view = tree["bufferViews"][acc["bufferView"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    return np.frombuffer(binary, "<f4", acc["count"] * 3, start).reshape(-1, 3)


def test_the_world_draws_a_textured_file_as_the_pipeline_does(tmp_path):
    """An independent renderer (Mitsuba, the stand-in world's) and ours draw the same
    textured plane under a uniform sky alike: both read the file's texture and UVs the same
    way round (a v turned over, or a texture read as sRGB twice, would be tens of per cent
    off). The bound: three times Mitsuba's noise, measured here from two seeds, plus 0.5 %
    for the two filters' difference at the bilinear texture's kinks (12 pixels per texel:
    about (1/12)²/8 of the contrast)."""
    from conftest import mitsuba_or_skip

    mitsuba_or_skip()
    from dataclasses import replace

    from ar_relight.render.renderer import Renderer
    from ar_relight.world.config import AR_CAMERA, WorldConfig
    from ar_relight.world.mitsuba_render import TabletopRenderer
    from ar_relight.world.scene import world_object

    tex8 = (np.random.default_rng(7).uniform(0, 1, (16, 16, 3)) * 255).astype(np.uint8)
    path = _quad_glb(tmp_path, tex8)
    config = replace(WorldConfig(), object_mesh=str(path), object_up="z", render_scale=1,
                     max_depth=2)
    # drawn diffuse on both sides (its material, as trimesh writes it, is a rough metal by
    # glTF's defaults: the specular term has tests of its own)
    mesh = replace(world_object(config), gloss=None)
    assert mesh.texture is not None
    cam = replace(AR_CAMERA, width=320, height=240, fx=600.0, fy=600.0, cx=159.5, cy=119.5,
                  dist=(0.0, 0.0, 0.0, 0.0, 0.0))
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # straight down from 0.6 m onto the origin
    T[2, 3] = 0.6
    L = 0.8
    env = np.full((32, 64, 3), L, np.float32)
    env[16:] = 0.0  # the lower hemisphere dark: the plane sees only the sky
    r = TabletopRenderer(env, config.board, config)
    try:
        r.set_object(mesh, np.zeros(3))
        a, b = (r.render(T, cam, seed, with_object=True, table=False, spp=64, max_depth=2)
                for seed in (1, 2))
    finally:
        r.close()
    m = load_mesh(path, importing=MeshImport(up="z"))
    s = m.surface
    with Renderer(cam.width, cam.height, cam.K, None, samples=4) as ours:
        ours.set_mesh(m.vertices[s.vertex], s.faces, False, s.uv, s.texture.image)
        ours.set_radiance(s.shading(m.albedo * L, m.albedo))
        out = ours.render(T)
    inside = out.alpha > 0.999
    inside[[0, -1]] = inside[:, [0, -1]] = False
    truth = (a + b) / 2
    noise = np.sqrt(np.mean((a - b)[inside] ** 2) / 2 / np.mean(truth[inside] ** 2)) / np.sqrt(2)
    err = np.sqrt(np.mean((out.radiance - truth)[inside] ** 2) / np.mean(truth[inside] ** 2))
    assert err <= 3 * noise + 0.005, (err, noise)


def test_relight_writes_a_textured_asset_with_its_texture(tmp_path):
    import json
    import os
    import struct
    import subprocess
    import sys

    from conftest import RECORDING, ROOT

    path, *_ = _cube_glb(tmp_path)
    out = tmp_path / "relit.glb"
    env = {**os.environ, "AR_RELIGHT_CACHE": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-m", "ar_relight", "relight", str(path),
                        str(RECORDING / "truth" / "env_lamp_left.exr"), "--out", str(out),
                        "--res", "16"], cwd=ROOT, capture_output=True, text=True, timeout=300,
                       env=env)
    assert r.returncode == 0, r.stderr
    assert "imported Y up turned to Z up" in r.stdout
    data = out.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    tree = json.loads(data[20:20 + n])
    prim = tree["meshes"][0]["primitives"][0]
    assert "TEXCOORD_0" in prim["attributes"] and tree["images"]
    assert tree["meshes"][0]["extras"]["import"]["up"] == "y"
    # The file's own material is kept beside the baked light (tests/test_asset_export.py).
    assert [s["name"] for s in tree["scenes"]] == ["relit", "asset"]

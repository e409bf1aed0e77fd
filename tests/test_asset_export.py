"""A relit ``.glb`` keeps the asset: the file's material, every texture and factor, on a scene
of its own beside the baked light, and read back as the asset it was."""

import io
import json
import struct

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.spatial import cKDTree
from trimesh.visual.material import PBRMaterial

from ar_relight.prt.gltf import asset_scene
from ar_relight.prt.mesh import load_mesh
from ar_relight.relight.result import read_result, write_result


def _image(h, w, seed):
    rng = np.random.default_rng(seed)
    return Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8))


def _asset_glb(path, textured=True):
    """A sphere with a glTF PBR material as artists make one: base colour, metallic-roughness,
    normal and occlusion textures (each its own random image), factors, an emissive factor."""
    m = trimesh.creation.icosphere(3, radius=0.05)
    kw = {"baseColorFactor": [0.9, 0.8, 0.7, 1.0], "metallicFactor": 0.6,
          "roughnessFactor": 0.35, "emissiveFactor": [0.1, 0.0, 0.05]}
    uv = None
    if textured:
        uv = m.vertices[:, :2] / 0.1 + 0.5
        kw.update(baseColorTexture=_image(8, 8, 1), metallicRoughnessTexture=_image(8, 8, 2),
                  normalTexture=_image(8, 8, 3), occlusionTexture=_image(8, 8, 4))
    else:
        kw.update(metallicRoughnessTexture=_image(8, 8, 2))
    m.visual = trimesh.visual.TextureVisuals(uv=uv, material=PBRMaterial(**kw))
    m.export(path)
    return path


def _tree(path):
    data = path.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    return json.loads(data[20:20 + n]), data[20 + n + 8:]


def _relit(tmp_path, source):
    m = load_mesh(source)
    radiance = (m.albedo * np.linspace(0.2, 1.0, len(m.vertices))[:, None]).astype(np.float32)
    out = tmp_path / "relit.glb"
    write_result(out, m.vertices, m.normals, radiance, m.albedo, {"method": "test"}, m.faces,
                 surface=m.surface, material=m.material)
    return m, radiance, out


def _image_of(tree, binary, texture_info):
    view = tree["bufferViews"][tree["images"][tree["textures"][texture_info["index"]][
        "source"]]["bufferView"]]
    start = view.get("byteOffset", 0)
    return np.asarray(Image.open(io.BytesIO(binary[start:start + view["byteLength"]]))
                      .convert("RGB"))


def test_the_asset_scene_keeps_every_texture_and_factor(tmp_path):
    source = _asset_glb(tmp_path / "in.glb")
    _, radiance, out = _relit(tmp_path, source)
    tree, binary = _tree(out)
    assert tree["scene"] == 0 and [s["name"] for s in tree["scenes"]] == ["relit", "asset"]
    mesh = {tree["meshes"][tree["nodes"][s["nodes"][0]]["mesh"]]["name"]: s["name"]
            for s in tree["scenes"]}
    assert mesh == {"relit": "relit", "asset": "asset"}  # each scene shows one mesh
    meshes = {x["name"]: x["primitives"][0] for x in tree["meshes"]}
    baked = tree["materials"][meshes["relit"]["material"]]
    assert "KHR_materials_unlit" in baked["extensions"]
    asset = tree["materials"][meshes["asset"]["material"]]
    assert "KHR_materials_unlit" not in asset.get("extensions", {})
    pbr = asset["pbrMetallicRoughness"]
    assert pbr["metallicFactor"] == pytest.approx(0.6)
    assert pbr["roughnessFactor"] == pytest.approx(0.35)
    assert asset["emissiveFactor"] == pytest.approx([0.1, 0.0, 0.05])
    for info, seed in ((pbr["baseColorTexture"], 1), (pbr["metallicRoughnessTexture"], 2),
                       (asset["normalTexture"], 3), (asset["occlusionTexture"], 4)):
        np.testing.assert_array_equal(_image_of(tree, binary, info),
                                      np.asarray(_image(8, 8, seed)))
    # glTF multiplies base colour by COLOR_0: the baked light is on the relit mesh only.
    assert "COLOR_0" in meshes["relit"]["attributes"]
    assert "COLOR_0" not in meshes["asset"]["attributes"]
    assert {"POSITION", "NORMAL", "TEXCOORD_0"} <= set(meshes["asset"]["attributes"])
    # The baked light's base colour is the asset's own image, written once.
    assert baked["pbrMetallicRoughness"]["baseColorTexture"] == pbr["baseColorTexture"]
    arrays, meta = read_result(out)
    np.testing.assert_array_equal(arrays["radiance"], radiance)
    assert meta["asset"] == {"scene": "asset", "left_out": []}


def test_a_viewer_shows_the_baked_light_and_we_read_the_asset_back(tmp_path):
    source = _asset_glb(tmp_path / "in.glb")
    m, _, out = _relit(tmp_path, source)
    shown = trimesh.load(out, force="mesh", process=False)  # the default scene
    assert "_ALBEDO" in shown.vertex_attributes
    back = load_mesh(out)  # the asset, as it came: placed again where it already stands
    assert len(back.vertices) == len(m.vertices)  # welded again (in another order)
    same = cKDTree(m.vertices).query(back.vertices)
    assert same[0].max() < 1e-6
    np.testing.assert_allclose(back.albedo, m.albedo[same[1]], atol=1e-6)
    assert (back.gloss.metallic, back.gloss.roughness) == pytest.approx(
        (m.gloss.metallic, m.gloss.roughness))
    np.testing.assert_array_equal(back.gloss.texture, m.gloss.texture)
    assert back.material is not None
    assert back.report["left_out"] == m.report["left_out"]  # what is not drawn, as before


def test_without_uvs_the_asset_keeps_its_factors_and_says_so(tmp_path):
    source = _asset_glb(tmp_path / "in.glb", textured=False)
    m, _, out = _relit(tmp_path, source)
    assert m.surface is None
    tree, _ = _tree(out)
    asset = next(x for x in tree["meshes"] if x["name"] == "asset")["primitives"][0]
    pbr = tree["materials"][asset["material"]]["pbrMetallicRoughness"]
    assert "metallicRoughnessTexture" not in pbr and pbr["metallicFactor"] == pytest.approx(0.6)
    assert read_result(out)[1]["asset"]["left_out"] == ["metallicRoughnessTexture"]


def test_only_our_own_files_load_their_asset_scene(tmp_path):
    source = _asset_glb(tmp_path / "in.glb")
    _, _, out = _relit(tmp_path, source)
    data = out.read_bytes()
    made = asset_scene(out, data)
    tree = json.loads(made[20:20 + struct.unpack_from("<I", made, 12)[0]])
    assert tree["scene"] == 1 and len(made) == struct.unpack_from("<I", made, 8)[0]
    assert "KHR_materials_unlit" not in tree.get("extensionsUsed", [])
    # The same scenes in a file that is not a relight result: read as any other file.
    foreign, binary = _tree(out)
    for mesh in foreign["meshes"]:
        mesh.pop("extras", None)
    text = json.dumps(foreign).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack(
        "<I4s", len(binary), b"BIN\x00") + binary
    glb = struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body
    assert asset_scene(out, glb) is None
    assert asset_scene(source, source.read_bytes()) is None

"""What a glTF holds beyond what is read (``prt.gltf``): named on loading, refused where it
cannot be read right (a required extension, an image too large to decode), on real GLB and
glTF files written by trimesh and edited as an exporter would write them."""

import json
import logging
import struct
import subprocess
import sys
import zlib

import numpy as np
import pytest
import trimesh

from ar_relight.core.errors import InputError
from ar_relight.prt.mesh import load_mesh

from conftest import ROOT, one_line_error


def _chunks(data):
    at, out = 12, []
    while at < len(data):
        length, kind = struct.unpack_from("<I4s", data, at)
        out.append([kind, bytearray(data[at + 8:at + 8 + length])])
        at += 8 + length
    return out


def _pack(doc, binary):
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary = bytes(binary) + bytes(-len(binary) % 4)
    body = struct.pack("<I4s", len(js), b"JSON") + js + struct.pack("<I4s", len(binary),
                                                                    b"BIN\x00") + binary
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def _glb(tmp_path, edit, name="m.glb"):
    """A box GLB (trimesh's export) with its JSON edited by ``edit(doc, binary)``."""
    data = trimesh.creation.box((0.1, 0.2, 0.05)).export(file_type="glb")
    (_, js), (_, binary) = _chunks(data)
    doc = json.loads(bytes(js))
    edit(doc, binary)
    doc["buffers"][0]["byteLength"] = len(binary) + (-len(binary) % 4)
    path = tmp_path / name
    path.write_bytes(_pack(doc, binary))
    return path


def _png_header(width, height):
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
            + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)))


def _loaded_notes(path, caplog):
    with caplog.at_level(logging.WARNING, logger="ar_relight.prt.mesh"):
        m = load_mesh(path)
    return m, " ".join(r.getMessage() for r in caplog.records)


def test_an_extension_used_is_named_as_left_out(tmp_path, caplog):
    def edit(doc, _):
        doc["extensionsUsed"] = ["KHR_materials_transmission", "EXT_texture_webp"]
    m, said = _loaded_notes(_glb(tmp_path, edit), caplog)
    assert "KHR_materials_transmission" in said and "EXT_texture_webp" not in said
    assert any("KHR_materials_transmission" in n for n in m.report["left_out"])


def test_a_required_extension_nothing_decodes_is_refused(tmp_path):
    def edit(doc, _):
        doc["extensionsUsed"] = doc["extensionsRequired"] = ["KHR_texture_basisu"]
    path = _glb(tmp_path, edit)
    with pytest.raises(InputError, match="KHR_texture_basisu"):
        load_mesh(path)
    r = subprocess.run([sys.executable, "-m", "ar_relight", "precompute", str(path), "--res",
                        "8"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    one_line_error(r, str(path), "KHR_texture_basisu")


def test_a_normal_scale_and_transparency_are_named_and_gloss_is_read(tmp_path, caplog):
    def edit(doc, _):
        doc["materials"] = [{"name": "visor", "alphaMode": "BLEND",
                             "pbrMetallicRoughness": {"metallicFactor": 1.0,
                                                      "roughnessFactor": 0.2},
                             "normalTexture": {"index": 0, "scale": 0.5}}]
        doc["meshes"][0]["primitives"][0]["material"] = 0
    m, said = _loaded_notes(_glb(tmp_path, edit), caplog)
    for word in ("normal texture's scale 0.5 (read as 1)", "transparency (BLEND)", "'visor'"):
        assert word in said, (word, said)
    assert "gloss" not in said and "metallic" not in said  # drawn: core.gloss
    assert (m.gloss.metallic, m.gloss.roughness) == (1.0, pytest.approx(0.2))
    assert len(m.faces) == 12  # the geometry is read whole


def test_a_diffuse_material_says_nothing(tmp_path, caplog):
    def edit(doc, _):
        doc["materials"] = [{"pbrMetallicRoughness": {"metallicFactor": 0.0}}]
        doc["meshes"][0]["primitives"][0]["material"] = 0
    m, said = _loaded_notes(_glb(tmp_path, edit), caplog)
    assert "left_out" not in m.report and said == ""


def test_lines_and_second_uv_sets_are_named(tmp_path, caplog):
    def edit(doc, _):
        prim = doc["meshes"][0]["primitives"][0]
        doc["meshes"][0]["primitives"].append({"mode": 1, "attributes": {
            "POSITION": prim["attributes"]["POSITION"]}})
        prim["attributes"]["TEXCOORD_1"] = prim["attributes"]["POSITION"]
    m, said = _loaded_notes(_glb(tmp_path, edit), caplog)
    assert "1 of its 2 primitives are not triangles" in said and "1 lines" in said
    assert "TEXCOORD_1" in said
    assert len(m.faces) == 12


def test_an_image_too_large_to_decode_is_refused_before_decoding(tmp_path):
    def edit(doc, binary):
        start = len(binary) + (-len(binary) % 4)
        binary.extend(bytes(start - len(binary)) + _png_header(60000, 60000))
        doc["bufferViews"].append({"buffer": 0, "byteOffset": start, "byteLength": 33})
        doc["images"] = [{"bufferView": len(doc["bufferViews"]) - 1, "mimeType": "image/png",
                          "name": "albedo"}]
    with pytest.raises(InputError, match=r"image 0 'albedo'.*60000x60000"):
        load_mesh(_glb(tmp_path, edit))


def test_a_gltf_with_its_files_beside_it_is_read_the_same(tmp_path, caplog):
    box = trimesh.creation.box((0.1, 0.2, 0.05))
    files = box.export(file_type="gltf")
    doc = json.loads(files["model.gltf"])
    doc["extensionsUsed"] = ["KHR_materials_sheen"]
    files["model.gltf"] = json.dumps(doc).encode()
    for name, data in files.items():
        (tmp_path / name).write_bytes(data)
    m, said = _loaded_notes(tmp_path / "model.gltf", caplog)
    assert "KHR_materials_sheen" in said
    glb = load_mesh(_glb(tmp_path, lambda doc, b: None))
    np.testing.assert_array_equal(np.sort(m.vertices, axis=0), np.sort(glb.vertices, axis=0))


def test_textures_are_decoded_by_the_header_checks_rule_alone(tmp_path, monkeypatch):
    """Pillow's own pixel limit (lowered here to 1,000 pixels, so that a 64x64 texture is a
    'bomb' to it) does not refuse a texture the header check has passed."""
    from PIL import Image

    img = Image.fromarray(np.full((64, 64, 3), 200, np.uint8))
    mesh = trimesh.creation.box((0.1, 0.1, 0.1))
    mesh = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False, visual=trimesh.visual.
                           TextureVisuals(uv=np.full((8, 2), 0.5), image=img))
    path = tmp_path / "tex.glb"
    mesh.export(path)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1000)
    m = load_mesh(path)
    assert m.surface is not None and m.report["albedo_source"] == "texture, per pixel"

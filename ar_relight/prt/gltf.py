"""What a glTF file holds beyond what this reader uses, read from its JSON before trimesh parses
it: the extensions it uses or requires, primitives that are not triangles, UV sets after the
first, material features that are not drawn, and the size of every image it holds (checked
against memory before any is decoded).

Convention
----------
:func:`inspect_gltf` returns the lines saying what is left out (logged once the model has
loaded, so a user knows a glass visor is drawn as chalk), or raises
:class:`~ar_relight.core.errors.InputError` naming the file: an extension the file requires
that nothing here decodes, JSON that is no glTF, an image too large to decode. Only the
geometry (``POSITION``, ``indices``, triangles and strips), the base colour (factor, texture
through ``TEXCOORD_0``, vertex colours), the metallic-roughness gloss (``core.gloss``) and the
normal texture (``core.normal_map``) are read; everything else is named.
"""

import base64
import binascii
import importlib.util
import json
import struct
from collections import Counter
from pathlib import Path

from ar_relight.core.errors import InputError
from ar_relight.core.image_header import HEADER_BYTES, check_image_file, pillow_limit_off

# Extensions whose effect reaches what is read here, decoded by trimesh: the specular-
# glossiness model's diffuse is its base colour, WebP images decode, Draco geometry decodes
# where its decoder (DracoPy) is installed.
HONOURED = {"KHR_materials_pbrSpecularGlossiness": None, "EXT_texture_webp": None,
            "KHR_draco_mesh_compression": "DracoPy"}
# glTF primitive modes (the specification's table) and which are read.
_MODES = {0: "points", 1: "lines", 2: "line loop", 3: "line strip", 4: "triangles",
          5: "triangle strip", 6: "triangle fan"}
_READ_MODES = {4, 5}
# A relight result (``relight.result`` writes it): its mesh's ``extras["format"]``, and the
# scene that holds the asset as it came.
RESULT_FORMAT = "ar-relight.relight"
ASSET_SCENE = "asset"


def _honoured(name):
    module = HONOURED.get(name, False)
    if module is False:
        return False
    return module is None or importlib.util.find_spec(module) is not None


def _glb_chunks(path, data):
    """(JSON document, BIN chunk bytes or None) of a GLB."""
    at, doc, binary = 12, None, None
    while at + 8 <= len(data):
        length, kind = struct.unpack_from("<I4s", data, at)
        chunk = data[at + 8:at + 8 + length]
        if kind == b"JSON" and doc is None:
            doc = _json(path, chunk)
        elif kind == b"BIN\x00" and binary is None:
            binary = chunk
        at += 8 + length + (-length % 4)
    if doc is None:
        raise InputError(path, "a GLB without a JSON chunk")
    return doc, binary


def _json(path, text):
    try:
        doc = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(path, f"its glTF JSON does not parse ({e})") from None
    if not isinstance(doc, dict):
        raise InputError(path, f"its glTF JSON is a {type(doc).__name__}, not an object")
    return doc


def _list(doc, key):
    v = doc.get(key, [])
    return [x for x in v if isinstance(x, dict)] if isinstance(v, list) else []


def _image_head(path, doc, image, binary):
    """The first bytes of a glTF image (bufferView of the BIN chunk, a data URI, or a file
    beside ``path``), or None where they cannot be found (the loader then says so)."""
    if "bufferView" in image:
        views = _list(doc, "bufferViews")
        k = image["bufferView"]
        if binary is None or not isinstance(k, int) or not 0 <= k < len(views):
            return None
        start = int(views[k].get("byteOffset", 0))
        return binary[start:start + min(int(views[k].get("byteLength", 0)), HEADER_BYTES)]
    uri = image.get("uri")
    if not isinstance(uri, str):
        return None
    if uri.startswith("data:"):
        try:
            return base64.b64decode(uri.split(",", 1)[1][:HEADER_BYTES * 4 // 3 + 4])
        except (binascii.Error, IndexError, ValueError):
            return None
    beside = path.parent / uri
    try:
        with open(beside, "rb") as f:
            return f.read(HEADER_BYTES)
    except OSError:
        return None


def _check_images(path, doc, binary):
    """Refuse an image whose header claims more than can be decoded (before trimesh
    decodes it), naming the file and the image; the rest are decoded by this check's rule
    alone (Pillow's own limit off)."""
    for k, image in enumerate(_list(doc, "images")):
        head = _image_head(path, doc, image, binary)
        if head:
            check_image_file(Path(f"{path} (image {k}"
                                  f"{' ' + repr(image['name']) if 'name' in image else ''})"),
                             head)
    pillow_limit_off()


def _primitives(doc):
    return [p for m in _list(doc, "meshes") for p in _list(m, "primitives")]


def _left_out_primitives(doc):
    notes = []
    modes = [p.get("mode", 4) for p in _primitives(doc)]
    skipped = Counter(_MODES.get(m, f"mode {m}") for m in modes if m not in _READ_MODES)
    if skipped:
        kinds = ", ".join(f"{n} {kind}" for kind, n in skipped.items())
        notes.append(f"{skipped.total()} of its {len(modes)} primitives are not triangles "
                     f"and are left out ({kinds})")
    sets = sorted({a for p in _primitives(doc) for a in p.get("attributes", {})
                   if a.startswith("TEXCOORD_") and a != "TEXCOORD_0"})
    if sets:
        notes.append(f"UV sets {', '.join(sets)} left out: textures are read through "
                     "TEXCOORD_0")
    if any("TANGENT" in p.get("attributes", {}) for p in _primitives(doc)):
        notes.append("its TANGENT attribute is left out: tangents are made from the UVs "
                     "(core.normal_map)")
    return notes


def _left_out_materials(doc):
    """What the materials ask for that is not drawn (the metallic-roughness gloss is:
    ``core.gloss``, and the normal texture: ``core.normal_map``, both through TEXCOORD_0)."""
    found = {}
    materials = _list(doc, "materials")
    used = {p["material"] for p in _primitives(doc) if isinstance(p.get("material"), int)}
    for mat in (m for k, m in enumerate(materials) if k in used):
        pbr = mat.get("pbrMetallicRoughness", {}) if isinstance(
            mat.get("pbrMetallicRoughness"), dict) else {}
        mr = pbr.get("metallicRoughnessTexture", {})
        if isinstance(mr, dict) and mr.get("texCoord", 0) != 0:
            found.setdefault("a metallic-roughness texture through another UV set (sampled "
                             "through TEXCOORD_0)", []).append(mat.get("name", "?"))
        nt = mat.get("normalTexture", {})
        if isinstance(nt, dict) and nt.get("scale", 1.0) != 1.0:
            found.setdefault(f"the normal texture's scale {nt['scale']!r} (read as 1)",
                             []).append(mat.get("name", "?"))
        if isinstance(nt, dict) and nt.get("texCoord", 0) != 0:
            found.setdefault("a normal texture through another UV set (sampled through "
                             "TEXCOORD_0)", []).append(mat.get("name", "?"))
        for key, what in (("occlusionTexture", "occlusion texture"),
                          ("emissiveTexture", "emission")):
            if key in mat:
                found.setdefault(what, []).append(mat.get("name", "?"))
        if any(mat.get("emissiveFactor", [0, 0, 0])) and "emissiveTexture" not in mat:
            found.setdefault("emission", []).append(mat.get("name", "?"))
        if mat.get("alphaMode", "OPAQUE") != "OPAQUE":
            found.setdefault(f"transparency ({mat['alphaMode']})", []).append(
                mat.get("name", "?"))
        tex = pbr.get("baseColorTexture", {})
        if isinstance(tex, dict) and tex.get("texCoord", 0) != 0:
            found.setdefault("a base colour through another UV set (sampled through "
                             "TEXCOORD_0)", []).append(mat.get("name", "?"))
    if not found:
        return []
    parts = [f"{what} of {', '.join(repr(n) for n in dict.fromkeys(names))}"
             for what, names in found.items()]
    return ["left out: " + "; ".join(parts)]


def asset_scene(path, data):
    """The GLB bytes ``data`` of a relight result with its asset scene made the default, so that
    it loads as the asset it was (materials, textures, gloss); None for any other GLB."""
    doc, binary = _glb_chunks(path, data)
    names = [s.get("name") for s in _list(doc, "scenes")]
    ours = any(isinstance(m.get("extras"), dict) and m["extras"].get("format") == RESULT_FORMAT
               for m in _list(doc, "meshes"))
    if not ours or ASSET_SCENE not in names or len(names) != len(doc["scenes"]):
        return None
    used = [e for e in doc.get("extensionsUsed", []) if e != "KHR_materials_unlit"]
    text = json.dumps({**doc, "scene": names.index(ASSET_SCENE), "extensionsUsed": used}
                      ).encode()  # the baked light's unlit material is not the asset's
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<I4s", len(text), b"JSON") + text
    if binary is not None:
        binary += b"\0" * (-len(binary) % 4)
        chunks += struct.pack("<I4s", len(binary), b"BIN\x00") + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


def inspect_gltf(path, data):
    """The lines saying what a glTF (``.glb`` bytes or ``.gltf`` JSON text ``data``) holds
    that is left out; refuses (InputError naming ``path``) a required extension nothing here
    decodes and an image too large to decode."""
    path = Path(path)
    if data[:4] == b"glTF":
        doc, binary = _glb_chunks(path, data)
    else:
        doc, binary = _json(path, data), None
    required = [e for e in doc.get("extensionsRequired", []) if isinstance(e, str)]
    missing = [e for e in required if not _honoured(e)]
    if missing:
        how = "; ".join(f"{e} needs {HONOURED[e]}" for e in missing if HONOURED.get(e))
        raise InputError(path, f"requires the glTF extension{'s' * (len(missing) > 1)} "
                               f"{', '.join(missing)}, which this reader does not decode"
                               + (f" ({how}, not installed)" if how else ""))
    _check_images(path, doc, binary)
    notes = _left_out_primitives(doc) + _left_out_materials(doc)
    used = [e for e in doc.get("extensionsUsed", []) if isinstance(e, str) and not _honoured(e)]
    if used:
        notes.append(f"glTF extensions left out: {', '.join(used)}")
    return notes

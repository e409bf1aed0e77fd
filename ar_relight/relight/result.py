"""The per-vertex result file of ``ar-relight relight``, in the format its suffix names.

Every format holds the same arrays, N vertices and M triangles:

- ``vertices`` (N, 3) float32: the mesh after the loader's cleaning, in its order, mesh units
  (metres for the demo objects), world frame (Z up);
- ``normals`` (N, 3) float32: unit, area-weighted, the normals the shading used;
- ``radiance`` (N, 3) float32: outgoing radiance per vertex, scene-linear Rec.709 RGB, in the
  environment map's units, albedo included (``albedo / pi * irradiance`` with shadowing);
  not clipped (SH can ring below zero);
- ``albedo`` (N, 3) float32: the linear diffuse reflectance used;
- ``faces`` (M, 3) int32: the triangles, indices into ``vertices``, counter-clockwise seen from
  outside (optional in ``.npz``);
- ``meta``: a JSON object: ``format`` ("ar-relight.relight"), ``version`` (1), the method and
  its settings, the environment map's path and size, timings; ``.ply`` and ``.glb`` add
  ``display``, the rule and scale of their viewer colours.

``.npz`` (``numpy.load(path, allow_pickle=False)`` reads it; nothing is pickled): one array per
name above, ``meta`` as a 0-d unicode array holding the JSON.

``.ply`` (binary little-endian; written by trimesh): vertex properties ``x y z``, ``nx ny nz``
(float), ``red green blue alpha`` (uchar: the display colour, sRGB-encoded), ``radiance_r
radiance_g radiance_b`` and ``albedo_r albedo_g albedo_b`` (float, linear, exact); faces as
``list uchar int vertex_indices``; the meta JSON on one header line ``comment ar-relight {...}``.

``.glb`` (glTF 2.0 binary; written by trimesh): one mesh whose ``POSITION`` and ``NORMAL`` are
the world-frame arrays; its node carries the rotation to glTF's Y-up frame,
(x, y, z) -> (x, z, -y), so viewers show it upright. The linear radiance and albedo are the
application-specific attributes ``_RADIANCE`` and ``_ALBEDO`` (VEC3 float, exact; glTF names
such attributes with a leading underscore). ``COLOR_0`` (VEC3 float) is the display colour
*before* sRGB encoding, since glTF vertex colours are linear and the viewer encodes them; the
material is ``KHR_materials_unlit`` (white), so viewers show the baked light instead of
shading the mesh again. The meta JSON is the mesh's ``extras``.

Textured meshes (``.glb``): the mesh is written as drawn, split at its UV seams, with
``TEXCOORD_0`` and the base colour texture (8-bit sRGB, what the file's texture was times its
factor); ``COLOR_0`` is then the display colour of the light each vertex receives (radiance /
albedo), so a viewer's base colour × vertex colour shows the relit asset, and ``_VERTEX``
(SCALAR float) names each written vertex's welded vertex: the reader folds them back, so every
format still holds the same N vertices.

The asset (``.glb`` of a mesh file with a material): the file's own material — base colour,
metallic-roughness, normal, occlusion and emissive textures and factors, as trimesh read them —
is kept on a second mesh ``asset`` (the same vertices, normals and ``TEXCOORD_0``, no
``COLOR_0``: glTF multiplies a material's base colour by it) in a second scene, also named
``asset``. The default scene (0, ``relit``) is the baked light, which every viewer shows; a
tool that lists scenes (Blender) gets the asset as it came, and ``ar-relight`` reading such a
file as a mesh takes the asset back (``asset_scene_bytes``), its gloss included. Without UVs
(a material with no base-colour texture drawn per pixel) the asset keeps the factors only,
which ``meta["asset"]`` says.

Display colour rule (``.ply`` and ``.glb``): negative radiance is clipped to 0; the radiance is
scaled so that the 99th percentile of the vertices' luminance (0.2126 R + 0.7152 G + 0.0722 B,
``numpy.percentile``, one sample per vertex) maps to 1 (scale 1 when that percentile is 0);
each channel is clipped to [0, 1]; for PLY it is sRGB-encoded (IEC 61966-2-1) and rounded to
8 bits, alpha 255. ``meta["display"]`` records the rule and the scale used.
"""

import json
import struct
from pathlib import Path

import numpy as np

from ar_relight.core.atomic import npz_bytes, write_bytes
from ar_relight.core.base_colour import linear_to_srgb
from ar_relight.core.errors import InputError, ParameterError, ShapeError
from ar_relight.core.mesh_frame import Y_UP_TO_Z_UP
from ar_relight.core.validate import check_array
from ar_relight.prt.gltf import ASSET_SCENE as ASSET
from ar_relight.prt.gltf import RESULT_FORMAT as FORMAT

VERSION = 1
RESULT_SUFFIXES = (".npz", ".ply", ".glb")
MESH_SUFFIXES = (".ply", ".glb")
DISPLAY_PERCENTILE = 99.0
LUMINANCE = (0.2126, 0.7152, 0.0722)  # Rec.709 / sRGB primaries
DISPLAY_RULE = ("max(radiance, 0) * exposure_scale, each channel clipped to [0, 1]; "
                "exposure_scale = 1 / (99th percentile over vertices of luminance "
                "0.2126 R + 0.7152 G + 0.0722 B), 1 if that is 0")
# World frame (Z up) to glTF's frame (Y up): (x, y, z) -> (x, z, -y), the inverse of the
# rotation a glTF file is read with (``core.mesh_frame``), so our files come back as written.
Z_UP_TO_Y_UP = np.eye(4)
Z_UP_TO_Y_UP[:3, :3] = Y_UP_TO_Z_UP.T
PLY_META_PREFIX = "comment ar-relight "
CHANNELS = "rgb"
ARRAY_NAMES = ("vertices", "normals", "radiance", "albedo")
RELIT = "relit"  # a .glb's mesh, node and scene of the baked light (ASSET: the asset's)


def check_result_path(path, what="out"):
    """Check, before any work, that ``path`` ends in a suffix of :data:`RESULT_SUFFIXES`.

    Returns the suffix, lower case. Raises :class:`ParameterError` naming ``what`` and the
    actual value: ``out: the result is written as .npz, .ply or .glb, got 'r.txt'``.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in RESULT_SUFFIXES:
        raise ParameterError(what, f"the result is written as {', '.join(RESULT_SUFFIXES[:-1])} "
                                   f"or {RESULT_SUFFIXES[-1]}, got {str(path)!r}")
    return suffix


def display_colors(radiance):
    """The viewer colours of ``radiance`` by the module's display rule.

    Parameters
    ----------
    radiance : (N, 3) float array, scene-linear RGB, any units.

    Returns
    -------
    linear : (N, 3) float32 in [0, 1], the exposed and clipped colour, not encoded.
    rgba8 : (N, 4) uint8, ``linear`` sRGB-encoded and rounded, alpha 255.
    exposure_scale : float, the factor applied to the radiance.
    """
    rad = np.maximum(check_array("radiance", radiance, (None, 3)).astype(np.float32), 0)
    lum = rad @ np.asarray(LUMINANCE, np.float32)
    top = float(np.percentile(lum, DISPLAY_PERCENTILE)) if lum.size else 0.0
    scale = 1.0 / top if top > 0 else 1.0
    linear = np.clip(rad * np.float32(scale), 0, 1)
    srgb = linear_to_srgb(linear)
    rgba8 = np.full((len(rad), 4), 255, np.uint8)
    rgba8[:, :3] = np.round(np.clip(srgb, 0, 1) * 255)
    return linear.astype(np.float32), rgba8, scale


def _check_arrays(vertices, normals, radiance, albedo, faces):
    """The arrays as a dict of C-contiguous float32 (N, 3) and, when given, int32 (M, 3)."""
    n = len(vertices)
    arrays = {k: np.ascontiguousarray(check_array(k, a, (n, 3)), np.float32)
              for k, a in zip(ARRAY_NAMES, (vertices, normals, radiance, albedo), strict=True)}
    if faces is not None:
        faces = check_array("faces", faces, (None, 3))
        if faces.dtype.kind not in "iu":
            raise ShapeError(f"faces: expected an integer dtype, got {faces.dtype}")
        if faces.size and (faces.min() < 0 or faces.max() >= n):
            raise ParameterError("faces", f"indices must be in 0..{n - 1}, got "
                                          f"{int(faces.min())}..{int(faces.max())}")
        arrays["faces"] = np.ascontiguousarray(faces, np.int32)
    return arrays


def write_result(path, vertices, normals, radiance, albedo, meta, faces=None, surface=None,
                 material=None):
    """Write the result atomically in the format of ``path``'s suffix (see the module).

    Parameters
    ----------
    path : str or Path, ending in ``.npz``, ``.ply`` or ``.glb``.
    vertices, normals, radiance, albedo : (N, 3) float arrays, as the module describes.
    meta : dict, JSON-serialisable; ``format`` and ``version`` are added.
    faces : (M, 3) integer array of vertex indices, or None (only for ``.npz``).
    surface : a textured mesh's :class:`~ar_relight.prt.texture.TexturedSurface`, or None:
        a ``.glb`` then keeps the texture (see the module's "Textured meshes").
    material : the mesh file's own trimesh material, or None: a ``.glb`` then keeps it on
        a second scene (see the module's "The asset").

    Raises
    ------
    ParameterError
        Unknown suffix (before anything else), ``faces`` missing for a mesh format or an index
        out of range.
    ShapeError
        An array of the wrong shape, or ``faces`` not integer.
    """
    suffix = check_result_path(path, "path")
    if faces is None and suffix in MESH_SUFFIXES:
        raise ParameterError("faces", f"a {suffix} result is a mesh: faces are required, "
                                      "got None")
    arrays = _check_arrays(vertices, normals, radiance, albedo, faces)
    meta = {"format": FORMAT, "version": VERSION, **meta}
    if suffix == ".npz":
        data = npz_bytes(arrays, meta)
    else:
        linear, rgba8, scale = display_colors(arrays["radiance"])
        meta["display"] = {"rule": DISPLAY_RULE, "exposure_scale": scale,
                           "percentile": DISPLAY_PERCENTILE,
                           "encoding": ("sRGB, 8 bits (red, green, blue, alpha)"
                                        if suffix == ".ply" else
                                        "linear float (COLOR_0); the viewer encodes it")}
        if suffix == ".glb" and surface is not None:
            arrays, linear = _textured_arrays(arrays, surface, meta)
        data = (_ply_bytes(arrays, rgba8, meta) if suffix == ".ply"
                else _glb_bytes(arrays, linear, meta, surface, material))
    write_bytes(path, data)


def _per_channel(arrays):
    """``radiance_r`` ... ``albedo_b``: (N,) float32 each, PLY's scalar properties."""
    return {f"{k}_{c}": np.ascontiguousarray(arrays[k][:, i])
            for k in ("radiance", "albedo") for i, c in enumerate(CHANNELS)}


def _ply_bytes(arrays, rgba8, meta):
    import trimesh
    from trimesh.exchange.ply import export_ply

    mesh = trimesh.Trimesh(arrays["vertices"], arrays["faces"], vertex_normals=arrays["normals"],
                           vertex_colors=rgba8, vertex_attributes=_per_channel(arrays),
                           process=False, validate=False)
    data = export_ply(mesh, encoding="binary", vertex_normal=True, include_attributes=True)
    # PLY keeps free text only in header comments: one line, after the format line.
    cut = data.index(b"\n", data.index(b"\nformat ") + 1) + 1
    comment = (PLY_META_PREFIX + json.dumps(meta) + "\n").encode("ascii")
    return data[:cut] + comment + data[cut:]


def _textured_arrays(arrays, surface, meta):
    """The arrays on the surface's render vertices (``_VERTEX``: each one's welded vertex)
    and the display colour of the light each receives (radiance over albedo), which the
    viewer multiplies by the texture; ``meta["display"]`` says so."""
    v = surface.vertex
    out = {k: np.ascontiguousarray(arrays[k][v]) for k in ARRAY_NAMES}
    out["faces"] = np.ascontiguousarray(surface.faces, np.int32)
    out["_VERTEX"] = v.astype(np.float32)
    light, _, scale = display_colors(arrays["radiance"] / np.maximum(arrays["albedo"], 1e-6))
    meta["display"].update(exposure_scale=scale, textured=(
        "COLOR_0 is the light each vertex receives (radiance / albedo) by the display rule; "
        "the viewer multiplies it by the base colour texture"))
    return out, np.ascontiguousarray(light[v])


def _texture_image(surface):
    """(8-bit sRGB image, linear factor (3,)) of the surface's texture, as a glTF's base colour
    holds them: the file's own image and factor where it came from a file."""
    from PIL import Image

    t = surface.texture
    if t.source is not None:
        return t.source, list(t.factor)
    srgb = linear_to_srgb(np.clip(t.image, 0, 1))
    return Image.fromarray(np.round(srgb * 255).astype(np.uint8)), [1.0, 1.0, 1.0]


def _glb_bytes(arrays, linear, meta, surface=None, material=None):
    import trimesh
    from trimesh.exchange.gltf import export_glb

    attributes = {"_RADIANCE": arrays["radiance"], "_ALBEDO": arrays["albedo"],
                  "_DISPLAY": linear}
    visual = asset = None
    if material is not None:
        kept, left_out = _asset_material(material, surface is not None)
        meta = {**meta, "asset": {"scene": ASSET, "left_out": left_out}}
        asset = trimesh.Trimesh(arrays["vertices"], arrays["faces"],
                                vertex_normals=arrays["normals"], process=False,
                                validate=False, visual=trimesh.visual.TextureVisuals(
                                    uv=None if surface is None else surface.uv,
                                    material=kept))
    if surface is not None:
        attributes["_VERTEX"] = arrays["_VERTEX"]
        image, factor = _texture_image(surface)
        # The asset's own material where it is kept: its base colour image written once.
        visual = (asset.visual if asset is not None else
                  trimesh.visual.TextureVisuals(uv=surface.uv, image=image))
        meta = {**meta, "base_colour_factor": factor}
    mesh = trimesh.Trimesh(arrays["vertices"], arrays["faces"], vertex_normals=arrays["normals"],
                           vertex_attributes=attributes, metadata=json.loads(json.dumps(meta)),
                           visual=visual, process=False, validate=False)
    scene = trimesh.Scene()
    scene.add_geometry(mesh, geom_name=RELIT, node_name=RELIT, transform=Z_UP_TO_Y_UP)
    if asset is not None:
        scene.add_geometry(asset, geom_name=ASSET, node_name=ASSET, transform=Z_UP_TO_Y_UP)
    return export_glb(scene, include_normals=True, unitize_normals=False,
                      tree_postprocessor=_gltf_postprocess)


def _asset_material(material, textured):
    """(the material to keep, what of it is left out): all of it with UVs to draw it by; its
    factors only without (``textured`` False)."""
    import copy

    kept = copy.copy(material)
    if textured:
        return kept, []
    left_out = []
    for name in ("baseColorTexture", "metallicRoughnessTexture", "normalTexture",
                 "occlusionTexture", "emissiveTexture", "image"):
        if getattr(kept, name, None) is not None:
            setattr(kept, name, None)
            left_out.append(name)
    return kept, left_out


def _gltf_postprocess(tree):
    """The baked light's colour and material on the ``relit`` mesh; the ``asset`` mesh, where
    there is one, in a scene of its own."""
    relit = _named(tree, "meshes", RELIT)
    _gltf_colour_and_material(tree, tree["meshes"][relit])
    if any(m.get("name") == ASSET for m in tree["meshes"]):
        extras = tree["scenes"][0].get("extras")
        tree["scenes"] = [{"name": name, "nodes": [_named(tree, "nodes", name)]}
                          for name in (RELIT, ASSET)]
        if extras is not None:
            tree["scenes"][0]["extras"] = extras
        tree["scene"] = 0


def _shared(tree, material, relit):
    """Whether a mesh other than ``relit`` draws with material index ``material``."""
    return any(p.get("material") == material for m in tree["meshes"] if m is not relit
               for p in m["primitives"])


def _named(tree, kind, name):
    """Index of the ``kind`` entry (``meshes``, ``nodes``) named ``name``."""
    return next(i for i, m in enumerate(tree[kind]) if m.get("name") == name)


def _gltf_colour_and_material(tree, relit):
    """Make ``_DISPLAY`` the ``relit`` mesh's ``COLOR_0`` and give it an unlit white material.

    trimesh writes vertex colours as 8-bit only, and 8-bit linear values band visibly in the
    darks; a float attribute renamed here keeps them exact."""
    primitive = relit["primitives"][0]
    primitive["attributes"]["COLOR_0"] = primitive["attributes"].pop("_DISPLAY")
    materials = tree.setdefault("materials", [])
    pbr = {"baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0,
           "roughnessFactor": 1.0}
    if "material" in primitive:  # the texture trimesh wrote: kept as the base colour
        texture = materials[primitive["material"]].get("pbrMetallicRoughness", {}).get(
            "baseColorTexture")
        if texture is not None:
            pbr["baseColorTexture"] = texture
            factor = relit.get("extras", {}).pop("base_colour_factor", None)
            pbr["baseColorFactor"] = [*(factor or (1.0, 1.0, 1.0)), 1.0]
    baked = {"name": "baked light", "pbrMetallicRoughness": pbr,
             "extensions": {"KHR_materials_unlit": {}}}
    if "material" in primitive and not _shared(tree, primitive["material"], relit):
        materials[primitive["material"]] = baked
    else:
        materials.append(baked)
        primitive["material"] = len(materials) - 1
    used = tree.setdefault("extensionsUsed", [])
    if "KHR_materials_unlit" not in used:
        used.append("KHR_materials_unlit")


def read_result(path):
    """(arrays dict, meta dict) of a result file in any of :data:`RESULT_SUFFIXES`.

    ``arrays`` holds ``vertices``, ``normals``, ``radiance``, ``albedo`` ((N, 3) float32) and
    ``faces`` ((M, 3) int32; absent from an ``.npz`` written without them). The readers are
    NumPy and the standard library only; they read the layouts this module writes.

    Raises
    ------
    InputError
        Naming the file: unknown suffix, unreadable, not a result, or a foreign or newer one.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in RESULT_SUFFIXES:
        raise InputError(path, f"unknown result type {suffix!r} (accepted: "
                               f"{', '.join(RESULT_SUFFIXES)})")
    if suffix == ".npz":
        arrays, meta = _read_npz(path)
    else:
        try:
            data = Path(path).read_bytes()
        except OSError as e:
            raise InputError(path, f"cannot read the result ({e.strerror})") from None
        try:
            arrays, meta = _read_ply(data) if suffix == ".ply" else _read_glb(data)
        except (ValueError, KeyError, IndexError, TypeError, struct.error) as e:
            raise InputError(path, f"not a readable {suffix} result ({e!r})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get(
            "version", 0) > VERSION:
        meta = meta if isinstance(meta, dict) else {}
        raise InputError(path, f"format {meta.get('format')!r} version "
                               f"{meta.get('version')!r}; expected {FORMAT!r} <= {VERSION}")
    return arrays, meta


def _read_npz(path):
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise InputError(path, f"not a readable .npz result ({e})") from None
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except (KeyError, ValueError):
        raise InputError(path, "has no 'meta' JSON: not an ar-relight result") from None
    return arrays, meta


_PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "<i2", "ushort": "<u2", "int": "<i4",
              "uint": "<u4", "float": "<f4", "double": "<f8", "int8": "i1", "uint8": "u1",
              "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4",
              "float32": "<f4", "float64": "<f8"}


def _ply_header(data):
    """(elements, meta, data offset): elements as [name, count, [(property, dtype)]]; a list
    property is stored as a triangle, ``(count dtype, (index dtype, 3))``."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    lines = data[:end].decode("ascii").splitlines()
    if lines[0] != "ply" or lines[1] != "format binary_little_endian 1.0":
        raise ValueError(f"expected a binary little-endian PLY, got {lines[:2]}")
    elements, meta = [], None
    for line in lines[2:-1]:
        words = line.split()
        if line.startswith(PLY_META_PREFIX):
            meta = json.loads(line[len(PLY_META_PREFIX):])
        elif words[0] == "element":
            elements.append([words[1], int(words[2]), []])
        elif words[0] == "property" and words[1] == "list":
            elements[-1][2].append((words[4], (_PLY_TYPES[words[2]], _PLY_TYPES[words[3]])))
        elif words[0] == "property":
            elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
    return elements, meta, end


def _read_ply(data):
    elements, meta, offset = _ply_header(data)
    tables = {}
    for name, count, props in elements:
        fields = []
        for prop, dtype in props:
            # A list property is read as a triangle; its counts are checked below.
            fields += ([(f"{prop}_count", dtype[0]), (prop, dtype[1], (3,))]
                       if isinstance(dtype, tuple) else [(prop, dtype)])
        table = np.frombuffer(data, np.dtype(fields), count, offset)
        offset += table.nbytes
        tables[name] = table
    v, f = tables["vertex"], tables["face"]
    if (f["vertex_indices_count"] != 3).any():
        raise ValueError("faces are not all triangles")
    arrays = {k: np.stack([v[n] for n in names], axis=1).astype(np.float32)
              for k, names in (("vertices", "xyz"), ("normals", ("nx", "ny", "nz")),
                               ("radiance", [f"radiance_{c}" for c in CHANNELS]),
                               ("albedo", [f"albedo_{c}" for c in CHANNELS]))}
    arrays["faces"] = f["vertex_indices"].astype(np.int32)
    return arrays, meta


_GLTF_TYPES = {5120: "i1", 5121: "u1", 5122: "<i2", 5123: "<u2", 5125: "<u4", 5126: "<f4"}
_GLTF_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


def _glb_chunks(data):
    """(JSON dict, binary chunk bytes) of a GLB file (glTF 2.0, binary container)."""
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != b"glTF" or version != 2 or length != len(data):
        raise ValueError(f"not a glTF 2.0 binary ({magic!r}, version {version}, "
                         f"{length} of {len(data)} bytes)")
    chunks, offset = {}, 12
    while offset < length:
        size, kind = struct.unpack_from("<I4s", data, offset)
        chunks[kind] = data[offset + 8:offset + 8 + size]
        offset += 8 + size
    return json.loads(chunks[b"JSON"]), chunks.get(b"BIN\x00", b"")


def _accessor(tree, binary, index):
    """Accessor ``index`` as a (count, width) or (count,) array; tightly packed views only."""
    acc = tree["accessors"][index]
    view = tree["bufferViews"][acc["bufferView"]]
    dtype, width = np.dtype(_GLTF_TYPES[acc["componentType"]]), _GLTF_WIDTH[acc["type"]]
    if view.get("byteStride", dtype.itemsize * width) != dtype.itemsize * width:
        raise ValueError(f"interleaved buffer view {acc['bufferView']}")
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    out = np.frombuffer(binary, dtype, acc["count"] * width, start)
    return out.reshape(-1, width) if width > 1 else out


def _read_glb(data):
    tree, binary = _glb_chunks(data)
    names = [m.get("name") for m in tree["meshes"]]
    mesh = tree["meshes"][names.index(RELIT) if RELIT in names else 0]
    primitive = mesh["primitives"][0]
    names = {"vertices": "POSITION", "normals": "NORMAL", "radiance": "_RADIANCE",
             "albedo": "_ALBEDO"}
    arrays = {k: _accessor(tree, binary, primitive["attributes"][a]).astype(np.float32)
              for k, a in names.items()}
    arrays["faces"] = _accessor(tree, binary, primitive["indices"]).reshape(-1, 3).astype(
        np.int32)
    if "_VERTEX" in primitive["attributes"]:  # a textured mesh's render vertices: folded
        welded = _accessor(tree, binary, primitive["attributes"]["_VERTEX"]).astype(np.int64)
        first = np.full(int(welded.max()) + 1, -1, np.int64)
        first[welded[::-1]] = np.arange(len(welded))[::-1]
        arrays = {k: (a[first] if k != "faces" else welded[a].astype(np.int32))
                  for k, a in arrays.items()}
    return arrays, mesh.get("extras")

"""ar_relight.relight.result: the .ply and .glb results, read back by trimesh (which wrote
them), by a reader written here from the formats' specifications, and by ``read_result``.

Tolerances: the float attributes (positions, normals, radiance, albedo) are float32 in every
file, so they must come back bit for bit. The display colour is recomputed here from the rule
the module states, in float64: 8-bit sRGB bytes are within half a step (0.5/255) of it plus a
float32 rounding margin; glTF's float COLOR_0 is within float32 rounding (1e-6) of it.
"""

import json
import struct

import numpy as np
import pytest
import trimesh

from ar_relight.core.errors import ParameterError, ShapeError
from ar_relight.relight.result import (
    RESULT_SUFFIXES,
    check_result_path,
    display_colors,
    read_result,
    write_result,
)

BYTE_TOL = 0.5 / 255 + 1e-6
FLOAT_TOL = 1e-6
PLY_VERTEX = ["x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha",
              "radiance_r", "radiance_g", "radiance_b", "albedo_r", "albedo_g", "albedo_b"]


@pytest.fixture(scope="module")
def result():
    """An icosphere (162 vertices) with radiance spanning 1e-4..1e4, some negative (ringing)."""
    sphere = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(7)
    n = len(sphere.vertices)
    radiance = (10.0 ** rng.uniform(-4, 1, (n, 3))).astype(np.float32)
    radiance[0] = [1e4, 9e3, 8e3]  # a sun glint: above the 99th percentile, clipped
    radiance[1] = [-0.05, 0.2, 0.1]  # SH ringing: clipped to 0 for display
    normals = sphere.vertex_normals.astype(np.float32)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return {"vertices": (sphere.vertices * 0.05 + [0.1, -0.1, 0.05]).astype(np.float32),
            "normals": normals, "radiance": radiance,
            "albedo": rng.uniform(0.05, 0.9, (n, 3)).astype(np.float32),
            "faces": sphere.faces.astype(np.int64), "meta": {"method": "paper", "res": 64}}


def _write(path, r, **changes):
    r = {**r, **changes}
    write_result(path, r["vertices"], r["normals"], r["radiance"], r["albedo"], r["meta"],
                 faces=r["faces"])


def _expected_display(radiance):
    """The module docstring's rule, in float64: (linear (N, 3), sRGB (N, 3), scale)."""
    rad = np.maximum(radiance.astype(np.float64), 0)
    lum = rad @ [0.2126, 0.7152, 0.0722]
    scale = 1 / np.percentile(lum, 99)
    linear = np.clip(rad * scale, 0, 1)
    srgb = np.where(linear <= 0.0031308, 12.92 * linear, 1.055 * linear ** (1 / 2.4) - 0.055)
    return linear, srgb, scale


def _assert_same_mesh(arrays, r):
    for k in ("vertices", "normals", "radiance", "albedo"):
        assert arrays[k].dtype == np.float32, k
        np.testing.assert_array_equal(arrays[k], r[k], err_msg=k)
    np.testing.assert_array_equal(arrays["faces"], r["faces"])


def test_check_result_path_names_value_and_suffixes(tmp_path):
    assert RESULT_SUFFIXES == (".npz", ".ply", ".glb")
    assert check_result_path("a/r.PLY") == ".ply"
    assert check_result_path(tmp_path / "r.glb") == ".glb"
    with pytest.raises(ParameterError, match=r"^out: .*\.npz, \.ply or \.glb, got 'r\.obj'$"):
        check_result_path("r.obj")
    # Checked before the arrays: a bad suffix wins over a bad array, and nothing is written.
    with pytest.raises(ParameterError, match=r"^path: .*got '.*r\.txt'"):
        write_result(tmp_path / "r.txt", np.zeros((2, 2)), None, None, None, {})
    assert not list(tmp_path.iterdir())


def test_mesh_formats_need_integer_faces_in_range(tmp_path, result):
    for suffix in (".ply", ".glb"):
        with pytest.raises(ParameterError, match=rf"^faces: a \{suffix} result is a mesh"):
            _write(tmp_path / f"r{suffix}", result, faces=None)
    with pytest.raises(ParameterError, match=r"^faces: indices must be in 0\.\.161, got 0\.\.162"):
        _write(tmp_path / "r.ply", result, faces=np.array([[0, 1, 162]]))
    with pytest.raises(ShapeError, match=r"faces: expected an integer dtype, got float64"):
        _write(tmp_path / "r.glb", result, faces=result["faces"].astype(float))
    assert not list(tmp_path.iterdir())


def test_npz_stays_compatible_and_may_hold_faces(tmp_path, result):
    _write(tmp_path / "old.npz", result, faces=None)
    with np.load(tmp_path / "old.npz", allow_pickle=False) as z:
        assert sorted(z.files) == ["albedo", "meta", "normals", "radiance", "vertices"]
    _write(tmp_path / "new.npz", result)
    with np.load(tmp_path / "new.npz", allow_pickle=False) as z:
        assert z["faces"].dtype == np.int32
    arrays, meta = read_result(tmp_path / "new.npz")
    _assert_same_mesh(arrays, result)
    assert meta == {"format": "ar-relight.relight", "version": 1, **result["meta"]}


def test_display_colors_follow_the_stated_rule(result):
    linear, rgba8, scale = display_colors(result["radiance"])
    want_linear, want_srgb, want_scale = _expected_display(result["radiance"])
    assert scale == pytest.approx(want_scale, rel=1e-6)
    np.testing.assert_allclose(linear, want_linear, atol=FLOAT_TOL)
    assert np.abs(rgba8[:, :3] / 255 - want_srgb).max() <= BYTE_TOL
    assert (rgba8[:, 3] == 255).all()
    assert (rgba8[0, :3] == 255).all() and rgba8[1, 0] == 0  # clipped glint, clipped ringing
    assert display_colors(np.zeros((3, 3)))[1][:, :3].max() == 0  # black stays black


def _parse_ply(data):
    """Header lines and (vertex, face) tables of a binary PLY with this module's layout."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    n_vertex = int(next(h for h in header if h.startswith("element vertex")).split()[2])
    n_face = int(next(h for h in header if h.startswith("element face")).split()[2])
    types = {"float": "<f4", "uchar": "u1"}
    props = [h.split()[1:] for h in header if h.startswith("property ") and "list" not in h]
    vertex_dtype = np.dtype([(name, types[t]) for t, name in props])
    vertex = np.frombuffer(data, vertex_dtype, n_vertex, end)
    face_dtype = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    face = np.frombuffer(data, face_dtype, n_face, end + vertex.nbytes)
    assert end + vertex.nbytes + face.nbytes == len(data)
    return header, vertex, face


def test_ply_round_trip(tmp_path, result):
    path = tmp_path / "r.ply"
    _write(path, result)
    _, want_srgb, want_scale = _expected_display(result["radiance"])

    # A reader written here from the PLY layout.
    header, vertex, face = _parse_ply(path.read_bytes())
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    assert [h.split()[-1] for h in header if h.startswith("property ")] == [
        *PLY_VERTEX, "vertex_indices"]
    assert "property list uchar int vertex_indices" in header
    comment = next(h for h in header if h.startswith("comment ar-relight "))
    meta = json.loads(comment[len("comment ar-relight "):])
    assert meta["method"] == "paper" and meta["display"]["exposure_scale"] == pytest.approx(
        want_scale, rel=1e-6)
    assert "99th percentile" in meta["display"]["rule"]
    np.testing.assert_array_equal(np.stack([vertex[c] for c in "xyz"], 1), result["vertices"])
    np.testing.assert_array_equal(np.stack([vertex[c] for c in ("nx", "ny", "nz")], 1),
                                  result["normals"])
    for i, c in enumerate("rgb"):
        np.testing.assert_array_equal(vertex[f"radiance_{c}"], result["radiance"][:, i])
        np.testing.assert_array_equal(vertex[f"albedo_{c}"], result["albedo"][:, i])
    rgb = np.stack([vertex[c] for c in ("red", "green", "blue")], 1)
    assert np.abs(rgb / 255 - want_srgb).max() <= BYTE_TOL
    assert (vertex["alpha"] == 255).all() and (face["n"] == 3).all()
    np.testing.assert_array_equal(face["i"], result["faces"])

    # trimesh, which wrote it; process=False keeps the vertex order.
    mesh = trimesh.load(path, process=False)
    np.testing.assert_array_equal(mesh.vertices, result["vertices"])
    np.testing.assert_array_equal(mesh.faces, result["faces"])
    np.testing.assert_array_equal(mesh.vertex_normals, result["normals"])
    assert np.abs(mesh.visual.vertex_colors[:, :3] / 255 - want_srgb).max() <= BYTE_TOL
    raw = mesh.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_array_equal(np.stack([raw[f"radiance_{c}"] for c in "rgb"], 1),
                                  result["radiance"])

    arrays, meta = read_result(path)
    _assert_same_mesh(arrays, result)
    assert meta["format"] == "ar-relight.relight" and meta["res"] == 64


def _parse_glb(data):
    """(JSON, accessor reader) of a GLB file, from the glTF 2.0 specification's layout."""
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    json_len, json_kind = struct.unpack_from("<I4s", data, 12)
    assert json_kind == b"JSON"
    tree = json.loads(data[20:20 + json_len])
    bin_len, bin_kind = struct.unpack_from("<I4s", data, 20 + json_len)
    assert bin_kind == b"BIN\x00"
    binary = data[28 + json_len:28 + json_len + bin_len]
    components = {5126: "<f4", 5125: "<u4"}
    widths = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}

    def accessor(i):
        a = tree["accessors"][i]
        view = tree["bufferViews"][a["bufferView"]]
        assert "byteStride" not in view
        dtype, width = np.dtype(components[a["componentType"]]), widths[a["type"]]
        start = view.get("byteOffset", 0) + a.get("byteOffset", 0)
        return a, np.frombuffer(binary, dtype, a["count"] * width, start).reshape(a["count"], -1)

    return tree, accessor


def test_glb_round_trip(tmp_path, result):
    path = tmp_path / "r.glb"
    _write(path, result)
    want_linear, _, want_scale = _expected_display(result["radiance"])

    # A reader written here from the glTF 2.0 binary layout.
    tree, accessor = _parse_glb(path.read_bytes())
    (mesh,) = tree["meshes"]
    (prim,) = mesh["primitives"]
    attr = prim["attributes"]
    assert sorted(attr) == ["COLOR_0", "NORMAL", "POSITION", "_ALBEDO", "_RADIANCE"]
    for name, want in (("POSITION", result["vertices"]), ("NORMAL", result["normals"]),
                       ("_RADIANCE", result["radiance"]), ("_ALBEDO", result["albedo"])):
        acc, got = accessor(attr[name])
        assert (acc["componentType"], acc["type"]) == (5126, "VEC3"), name
        np.testing.assert_array_equal(got, want, err_msg=name)
    acc, colour = accessor(attr["COLOR_0"])
    assert (acc["componentType"], acc["type"]) == (5126, "VEC3")
    np.testing.assert_allclose(colour, want_linear, atol=FLOAT_TOL)
    _, faces = accessor(prim["indices"])
    np.testing.assert_array_equal(faces.reshape(-1, 3), result["faces"])
    material = tree["materials"][prim["material"]]
    assert "KHR_materials_unlit" in material["extensions"]
    assert "KHR_materials_unlit" in tree["extensionsUsed"]
    assert material["pbrMetallicRoughness"]["baseColorFactor"] == [1, 1, 1, 1]
    # The node turns world Z (up) into glTF's +Y (up); glTF matrices are column-major.
    (node,) = tree["nodes"]
    matrix = np.array(node["matrix"]).reshape(4, 4).T
    np.testing.assert_array_equal(matrix @ [0, 0, 1, 0], [0, 1, 0, 0])
    np.testing.assert_array_equal(matrix @ [1, 0, 0, 0], [1, 0, 0, 0])
    assert mesh["extras"]["method"] == "paper"
    assert mesh["extras"]["display"]["exposure_scale"] == pytest.approx(want_scale, rel=1e-6)

    # trimesh, which wrote it.
    scene = trimesh.load(path, process=False)
    (geom,) = scene.geometry.values()
    np.testing.assert_array_equal(geom.vertices, result["vertices"])
    np.testing.assert_array_equal(geom.faces, result["faces"])
    np.testing.assert_array_equal(geom.vertex_normals, result["normals"])
    np.testing.assert_array_equal(geom.vertex_attributes["_RADIANCE"], result["radiance"])
    np.testing.assert_array_equal(geom.vertex_attributes["_ALBEDO"], result["albedo"])
    (node_name,) = scene.graph.nodes_geometry
    to_scene, _ = scene.graph.get(node_name)
    up = trimesh.transform_points(geom.vertices, to_scene)  # placed by the node: Y up
    np.testing.assert_allclose(up[:, 1], result["vertices"][:, 2], atol=1e-7)
    assert geom.metadata["format"] == "ar-relight.relight"

    arrays, meta = read_result(path)
    _assert_same_mesh(arrays, result)
    assert meta["res"] == 64 and meta["display"]["percentile"] == 99.0

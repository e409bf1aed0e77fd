"""Meshes a user feeds precompute, relight and replay: far from the origin, cut short, tiny or
huge, stored as triangle strips, or holding values float32 cannot: each is read right or
refused in one line that names the file and the actual value, never loaded in part."""

import logging
import os
import struct
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from ar_relight.core.errors import InputError
from ar_relight.core.mesh_frame import MeshImport
from ar_relight.objects import DEMO_OBJECTS, demo_object
from ar_relight.prt.mesh import SIZE_RANGE_M, load_mesh
from ar_relight.prt.meshfile import strip_triangles
from ar_relight.prt.precompute import precompute

from conftest import RECORDING, ROOT

ENV = RECORDING / "truth" / "env_lamp_left.exr"
FAR = np.array([1e6, -2e6, 3e5])  # a scan's map coordinates, metres


def _resting(name):
    """A demo object's vertices (N, 3) float64 with its bounding box's x/y centre and lowest
    z at the origin (where recentring puts a mesh), and its faces (M, 3)."""
    d = demo_object(name)
    v = d.vertices.astype(np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return v - [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], d.faces


def _ply(path, vertices, lists, fmt="ascii", element="face", vtype="float"):
    """Write a PLY by hand: vertices (N, 3) as ``vtype``, ``lists`` one index list per row of
    ``element`` (``face`` or ``tristrips``), stored as int32 after a uint8 (faces) or int32
    (strips) count."""
    ctype = "uchar" if element == "face" else "int"
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {len(vertices)}\n"
            + "".join(f"property {vtype} {c}\n" for c in "xyz")
            + f"element {element} {len(lists)}\nproperty list {ctype} int vertex_indices\n"
            "end_header\n").encode()
    if fmt == "ascii":
        body = "".join(" ".join(repr(float(c)) for c in p) + "\n" for p in vertices)
        body += "".join(f"{len(s)} " + " ".join(str(int(i)) for i in s) + "\n" for s in lists)
        path.write_bytes(head + body.encode())
        return path
    order = "<" if fmt == "binary_little_endian" else ">"
    body = np.asarray(vertices, order + ("f8" if vtype == "double" else "f4")).tobytes()
    count = order + ("B" if element == "face" else "i")
    body += b"".join(struct.pack(count, len(s)) + np.asarray(s, order + "i4").tobytes()
                     for s in lists)
    path.write_bytes(head + body)
    return path


def _faces_set(faces):
    """Faces as a set of oriented triangles, each rotated to start at its smallest index."""
    out = set()
    for f in np.asarray(faces).tolist():
        k = f.index(min(f))
        out.add(tuple(f[k:] + f[:k]))
    return out


def _same_transfer(a, b, tmp_path, max_flipped):
    """Assert two meshes precompute to the same visibility but for at most a ``max_flipped``
    fraction of texels (rays grazing an edge may go either way on a rounding)."""
    ta = precompute(a, res=16, use_cache=False, out=tmp_path / "a.npz", workers=1).transfer
    tb = precompute(b, res=16, use_cache=False, out=tmp_path / "b.npz", workers=1).transfer
    flipped = np.mean(ta.visibility() != tb.visibility())
    assert flipped <= max_flipped, flipped


# --- far from the origin, and what float32 cannot hold ----------------------------------------


@pytest.mark.parametrize("fmt", ["obj", "double_ply"])
def test_a_mesh_far_from_the_origin_is_recentred_and_gives_the_same_transfer(tmp_path, fmt):
    v, f = _resting("sphere_cluster")
    if fmt == "obj":  # text: trimesh writes 8 decimals
        trimesh.Trimesh(v, f, process=False).export(tmp_path / "near.obj")
        trimesh.Trimesh(v + FAR, f, process=False).export(tmp_path / "far.obj")
        paths = tmp_path / "near.obj", tmp_path / "far.obj"
        written = 1e-8
    else:
        paths = (_ply(tmp_path / "near.ply", v, f, "binary_little_endian", vtype="double"),
                 _ply(tmp_path / "far.ply", v + FAR, f, "binary_little_endian", vtype="double"))
        written = 0.0
    # Kept where the file has it, the far mesh is recentred; rested and centred (the default
    # import), both come to the same place, the far one without a recentring of its own.
    near, far = (load_mesh(p, importing=MeshImport(keep_origin=True)) for p in paths)
    near_c, far_c = (load_mesh(p) for p in paths)
    ulp32 = float(np.spacing(np.float32(np.abs(near_c.vertices).max())))
    np.testing.assert_allclose(far_c.vertices, near_c.vertices, rtol=0, atol=written + ulp32)
    assert "recentred_by_m" not in far_c.report
    # Recentred in float64: what is left is the file's rounding and float32's of the result.
    ulp32 = float(np.spacing(np.float32(np.abs(near.vertices).max())))
    np.testing.assert_allclose(far.vertices, near.vertices, rtol=0, atol=written + ulp32)
    np.testing.assert_allclose(far.report["recentred_by_m"], FAR, rtol=0, atol=1e-6)
    assert "recentred_by_m" not in near.report
    assert far.vertices[:, 2].min() == 0 and far.report["vertices"] == len(v)
    _same_transfer(near, far, tmp_path, max_flipped=1e-4)


@pytest.mark.parametrize("fmt", ["ply", "stl", "glb"])
def test_a_float32_file_far_from_the_origin_is_refused_with_its_step(tmp_path, fmt):
    # float32 at 2e6 m steps by 0.125 m: the 0.18 m object is gone before anything reads it.
    v, f = _resting("sphere_cluster")
    path = tmp_path / f"far.{fmt}"
    trimesh.Trimesh(v + FAR, f, process=False).export(path)
    with pytest.raises(InputError) as e:
        load_mesh(path)
    msg = str(e.value)
    assert msg.startswith(str(path)) and "2e+06 m" in msg and "float32 steps by 0.125 m" in msg


def _obj_text(v, f):
    return ("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in np.asarray(v).tolist())
            + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f))


def _too_big(tmp_path, case):
    """(path, words the refusal must hold) of a mesh whose coordinates float32 cannot
    hold."""
    v, f = _resting("sphere_cluster")
    path = tmp_path / f"{case}.obj"
    if case.startswith("scaled"):
        s = float(case[len("scaled"):])
        v = v * s
        diag = np.linalg.norm(np.ptp(v, axis=0))
        words = (f"{diag:.3g} m across", f"{SIZE_RANGE_M[0]:g}..{SIZE_RANGE_M[1]:g} m")
    elif case.startswith("moved"):  # float64 rounds the mesh, down to a point at 1e30
        v = v + float(case[len("moved"):])
        words = ((f"coordinates reach {np.abs(v).max():.3g} m", "float64 steps by")
                 if np.ptp(v) > 0 else ("all 528 vertices are at one point",
                                         f"({v[0, 0]:.6g}, "))
    else:  # a coordinate NaN or Inf in the text
        v = v.copy()
        v[7, 1] = float(case)
        words = ("1 of 528 vertices have NaN or Inf coordinates",)
    path.write_text(_obj_text(v, f))
    return path, words


TOO_BIG = ["scaled1e30", "scaled1e39", "scaled1e12", "scaled1e-12", "moved1e12", "moved1e15",
           "moved1e30", "moved1e39", "inf", "nan"]


@pytest.mark.parametrize("case", TOO_BIG)
def test_coordinates_float32_cannot_hold_are_refused_in_one_message(tmp_path, case, caplog):
    path, words = _too_big(tmp_path, case)
    with pytest.raises(InputError) as e:
        load_mesh(path)
    msg = str(e.value)
    assert msg.startswith(str(path)) and "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_sizes_inside_the_range_load(tmp_path):
    # The neighbours of the refused sizes: a thousandth above the least, below the most.
    v, f = _resting("sphere_cluster")
    diag = np.linalg.norm(np.ptp(v, axis=0))
    for size in (SIZE_RANGE_M[0] * 1.001, SIZE_RANGE_M[1] * 0.999):
        path = tmp_path / "sized.obj"
        path.write_text(_obj_text(v * (size / diag), f))
        m = load_mesh(path)
        assert m.report["vertices"] == len(v) and m.report["merged_vertices"] == 0


# --- cut short --------------------------------------------------------------------------------


def _counts(data):
    lines = data.splitlines()
    return (sum(1 for x in lines if x.startswith(b"v ")),
            sum(1 for x in lines if x.startswith(b"f ")))


def _obj_cuts(data):
    """Byte offsets cutting a real OBJ inside a line: mid-vertex-block, in the first face
    line, mid-face-block, and in the last face line (``f 519 511 51``: a valid face of the
    wrong vertex)."""
    first_f = data.index(b"\nf ") + 1
    mid_v, mid_f = first_f // 2, (first_f + len(data)) // 2
    return {"mid-vertex-block": data.index(b"\n", mid_v) - 3, "first-face-line": first_f + 4,
            "mid-face-block": data.index(b"\n", mid_f) - 2, "last-face-line": len(data) - 2}


def test_a_real_obj_cut_inside_a_line_is_refused_saying_how_much_it_holds(tmp_path):
    path = tmp_path / "cut.obj"
    data = demo_object("sphere_cluster").to_trimesh().export(file_type="obj").encode()
    for where, at in _obj_cuts(data).items():
        cut = data[:at]
        path.write_bytes(cut)
        n_v, n_f = _counts(cut[:cut.rindex(b"\n")])
        with pytest.raises(InputError) as e:
            load_mesh(path)
        msg = str(e.value)
        assert msg.startswith(str(path)) and "cut short" in msg, (where, msg)
        last = cut.splitlines()[-1].decode().strip()
        assert f"{last!r}" in msg and f"after {n_v} vertices and {n_f} faces" in msg, (where,
                                                                                       msg)


def test_a_real_obj_cut_at_a_line_end_says_how_much_it_read(tmp_path, caplog):
    path = tmp_path / "cut.obj"
    data = demo_object("sphere_cluster").to_trimesh().export(file_type="obj").encode()
    first_f = data.index(b"\nf ") + 1
    # In the vertex block: no face at all, and the message says what the file holds.
    path.write_bytes(data[:data.index(b"\n", first_f // 2) + 1])
    n_v, _ = _counts(path.read_bytes())
    with pytest.raises(InputError, match=rf"file holds no triangles .*the OBJ file holds "
                                         rf"{n_v} vertices and 0 faces"):
        load_mesh(path)
    # In the face block: a whole mesh by the file's own account; the report and the log
    # say how much of it there is.
    path.write_bytes(data[:data.index(b"\n", (first_f + len(data)) // 2) + 1])
    n_v, n_f = _counts(path.read_bytes())
    with caplog.at_level(logging.INFO, logger="ar_relight.prt.mesh"):
        m = load_mesh(path)
    assert (m.report["file_vertices"], m.report["file_faces"]) == (n_v, n_f) == (528, n_f)
    assert m.report["faces"] == n_f < 1040
    assert f"the OBJ file holds 528 vertices and {n_f} faces" in caplog.text


def _exports(t):
    return {"stl": t.export(file_type="stl"), "ascii.stl": t.export(file_type="stl_ascii"),
            "glb": t.export(file_type="glb"), "ply": t.export(file_type="ply"),
            "ascii.ply": trimesh.exchange.ply.export_ply(t, encoding="ascii"),
            "off": t.export(file_type="off"), "obj": t.export(file_type="obj")}


@pytest.mark.parametrize("fmt", ["stl", "ascii.stl", "glb", "ply", "ascii.ply", "off", "obj"])
def test_other_formats_cut_short_are_refused(tmp_path, fmt):
    data = _exports(demo_object("sphere_cluster").to_trimesh())[fmt]
    data = data.encode() if isinstance(data, str) else data
    path = tmp_path / f"whole.{fmt}"
    path.write_bytes(data)
    assert load_mesh(path).report["faces"] == 1040  # the whole file loads
    for fraction in (0.3, 0.6, 0.95, 0.999):
        path.write_bytes(data[:int(len(data) * fraction)])
        with pytest.raises(InputError) as e:
            load_mesh(path)
        msg = str(e.value)
        assert msg.startswith(str(path)) and "cut short" in msg, (fraction, msg)


@pytest.mark.parametrize(("text", "words"), [
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n", ("line 5", "vertex index 9", "holds 3")),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 -4\n", ("line 4", "vertex index -4", "3 vertices come")),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", ("line 4", "vertex index 0")),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2\n", ("line 5", "'f 1 2'", "3 vertices")),
    ("v 0 0 0\nv 1 0 0\nv 0 1\nf 1 2 3\n", ("line 3", "'v 0 1'", "3 coordinates")),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1/1 2/2 x/3\n", ("line 4", "must be integers")),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0,5\nf 1 2 3\n", ("line 3", "'v 0 1 0,5'", "must be numbers")),
])
def test_obj_records_trimesh_would_drop_or_misread_are_refused(tmp_path, text, words):
    path = tmp_path / "bad.obj"
    path.write_text(text)
    with pytest.raises(InputError) as e:
        load_mesh(path)
    assert str(e.value).startswith(str(path))
    for w in words:
        assert w in str(e.value), (w, str(e.value))


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian"])
def test_ply_faces_indexing_missing_vertices_are_refused(tmp_path, fmt):
    path = _ply(tmp_path / "bad.ply", [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2], [0, 1, 7]],
                fmt)
    with pytest.raises(InputError, match=r"bad\.ply: a face refers to vertex 7, the file "
                                         r"holds 3 vertices"):
        load_mesh(path)


# --- tiny and large meshes keep what they are -------------------------------------------------


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e3])
@pytest.mark.parametrize("name", list(DEMO_OBJECTS))
def test_demo_objects_keep_every_vertex_and_face_at_any_scale(tmp_path, name, scale):
    d = demo_object(name)
    path = tmp_path / f"{name}.ply"
    trimesh.Trimesh(d.vertices.astype(np.float64) * scale, d.faces, process=False).export(path)
    r = load_mesh(path).report
    assert (r["vertices"], r["faces"]) == (len(d.vertices), len(d.faces))
    assert r["merged_vertices"] == r["dropped_faces"] == r["dropped_isolated_vertices"] == 0


@pytest.mark.parametrize("scale", [1e-6, 1.0, 1e3])
def test_real_duplicates_still_merge_at_any_scale(tmp_path, scale):
    # A binary STL stores every face's own three corners: 3 x 1040 vertices that are copies.
    d = demo_object("sphere_cluster")
    path = tmp_path / "copies.stl"
    trimesh.Trimesh(d.vertices.astype(np.float64) * scale, d.faces, process=False).export(path)
    r = load_mesh(path).report
    assert r["input_vertices"] == 3 * len(d.faces)
    assert r["merged_vertices"] == 3 * len(d.faces) - len(d.vertices)
    assert (r["vertices"], r["faces"]) == (len(d.vertices), len(d.faces))


def test_the_repair_report_is_logged(tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="ar_relight.prt.mesh"):
        load_mesh("sphere_cluster")
    assert "528 vertices, 1040 faces after repair (merged vertices 0" in caplog.text


# --- triangle strips and mixed polygons -------------------------------------------------------


def test_strip_triangles_alternate_winding_restart_and_drop_degenerates():
    np.testing.assert_array_equal(strip_triangles([[0, 1, 2, 3, 4]]),
                                  [[0, 1, 2], [2, 1, 3], [2, 3, 4]])
    # -1 restarts (the alternation too); a repeated index joins strips with degenerates,
    # which count in the alternation and are dropped.
    np.testing.assert_array_equal(strip_triangles([[0, 1, 2, -1, 3, 4, 5, 6]]),
                                  [[0, 1, 2], [3, 4, 5], [5, 4, 6]])
    np.testing.assert_array_equal(strip_triangles([[0, 1, 2, 3, 3, 4, 4, 5, 6]]),
                                  [[0, 1, 2], [2, 1, 3], [4, 5, 6]])
    assert strip_triangles([[0, 1], [2]]).shape == (0, 3)


def _heightfield(n=6):
    """An open grid surface: vertices (n*n, 3), faces (2(n-1)^2, 3) counter-clockwise from
    +z, and the same triangles as strips (one per row, rows joined by degenerates)."""
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    v = np.stack([i, j, 0.1 * np.sin(i + 2 * j)], -1).reshape(-1, 3).astype(np.float64)
    at = lambda r, c: r * n + c  # noqa: E731
    faces, strips = [], []
    for r in range(n - 1):
        for c in range(n - 1):
            faces += [[at(r, c), at(r + 1, c), at(r, c + 1)],
                      [at(r, c + 1), at(r + 1, c), at(r + 1, c + 1)]]
        strips.append([x for c in range(n) for x in (at(r, c), at(r + 1, c))])
    return v, np.array(faces), strips


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_triangle_strips_load_as_the_same_mesh_as_faces(tmp_path, fmt):
    v, faces, strips = _heightfield()
    # Where the file has it: the two readers' rounding of ASCII is not the subject here.
    kept = MeshImport(keep_origin=True)
    as_faces = load_mesh(_ply(tmp_path / "faces.ply", v, faces, fmt), importing=kept)
    # One element row per strip; -1 restarting inside a row; one list of every row joined
    # by repeating a row's last and the next one's first index (degenerates that keep an
    # even row's alternation).
    restarted = [strips[0] + [-1] + strips[1], *strips[2:]]
    joined = list(strips[0])
    for s in strips[1:]:
        joined += [joined[-1], s[0], *s]
    for name, rows in (("rows", strips), ("restarted", restarted), ("joined", [joined])):
        m = load_mesh(_ply(tmp_path / f"{name}.ply", v, rows, fmt, element="tristrips"),
                      importing=kept)
        np.testing.assert_array_equal(m.vertices, as_faces.vertices)
        assert _faces_set(m.faces) == _faces_set(as_faces.faces) == _faces_set(faces)
        assert m.report["winding_consistent_before"] and m.report["faces"] == len(faces)


def test_a_binary_ply_of_mixed_polygons_loads(tmp_path):
    # trimesh reads one list length from a binary PLY; quads and triangles mixed are read.
    v = [[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0.5]]
    m = load_mesh(_ply(tmp_path / "mixed.ply", v, [[0, 1, 2, 3], [1, 4, 2]],
                       "binary_little_endian"))
    assert _faces_set(m.faces) == _faces_set([[0, 1, 2], [0, 2, 3], [1, 4, 2]])


# --- messages name the file; what libraries say stays in one line ----------------------------


def test_every_refusal_names_the_file_as_given(tmp_path):
    cases = {"nan_vertex.obj": "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
             "flat.obj": "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n",
             "point.obj": "v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n",
             "empty.obj": "# nothing\n", "cut.obj": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3"}
    for name, text in cases.items():
        (tmp_path / name).write_text(text)
        with pytest.raises(InputError) as e:
            load_mesh(tmp_path / name)
        assert e.value.what == str(tmp_path / name), (name, e.value)


def _textured_ply(path, first_vertex="0 0 0"):
    """An ascii PLY with texture coordinates and a texture image that is not there."""
    path.write_text("ply\nformat ascii 1.0\ncomment TextureFile missing.png\nelement vertex 3\n"
                    "property float x\nproperty float y\nproperty float z\n"
                    "property float texture_u\nproperty float texture_v\nelement face 1\n"
                    "property list uchar int vertex_indices\nend_header\n"
                    f"{first_vertex} 0 0\n1 0 0 1 0\n0 1 0 0 1\n3 0 1 2\n")
    return path


def test_a_missing_texture_is_said_once_on_one_line_and_not_taken_for_the_albedo(tmp_path,
                                                                                caplog):
    m = load_mesh(_textured_ply(tmp_path / "tex.ply"))
    # trimesh puts a grey stand-in for the image; it is not the mesh's colour.
    assert m.report["albedo_source"] == "constant"
    said = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert said and all(r.name == "ar_relight.prt.mesh" and not r.exc_info for r in said)
    assert any("missing.png" in r.getMessage() for r in said)
    assert all("\n" not in r.getMessage() for r in said) and "Traceback" not in caplog.text


def test_what_libraries_say_before_a_refusal_is_part_of_its_one_line(tmp_path, caplog):
    path = _textured_ply(tmp_path / "tex.ply", first_vertex="nan 0 0")
    with pytest.raises(InputError) as e:
        load_mesh(path)
    msg = str(e.value)
    assert "1 of 3 vertices have NaN or Inf" in msg and "missing.png" in msg
    assert "\n" not in msg and not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_bad_parameters_are_refused_by_name():
    with pytest.raises(InputError, match=r"^albedo: must be R, G, B in \[0, 1\], got \(1, 2\)"):
        load_mesh("sphere_cluster", albedo=(1, 2))
    with pytest.raises(InputError, match=r"^albedo: .*got \[0\.5, nan, 0\.5\]"):
        load_mesh("sphere_cluster", albedo=[0.5, float("nan"), 0.5])
    with pytest.raises(InputError, match=r"^res: must be an integer >= 1, got 0"):
        load_mesh("sphere_cluster", res=0)


# --- the commands -----------------------------------------------------------------------------


def _run(*args, cache):
    env = {**os.environ, "AR_RELIGHT_CACHE": str(cache)}
    return subprocess.run([sys.executable, "-m", "ar_relight", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300, env=env)


def _one_line_error(r, *words):
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


def _bad_mesh(tmp_path, case):
    """(path, words its refusal must hold) of a bad mesh file for the commands."""
    v, f = _resting("sphere_cluster")
    if case in TOO_BIG:
        path, words = _too_big(tmp_path, case)
        return path, words
    path = tmp_path / case
    if case == "far.ply":  # float32 far from the origin
        trimesh.Trimesh(v + FAR, f, process=False).export(path)
        return path, ("2e+06 m", "float32 steps by 0.125 m")
    if case == "tex_nan.ply":
        return _textured_ply(path, "nan 0 0"), ("1 of 3 vertices", "missing.png")
    fmt = case.split("_", 1)[1]
    data = _exports(trimesh.Trimesh(v, f, process=False))[fmt]
    data = data.encode() if isinstance(data, str) else data
    path = tmp_path / f"cut.{fmt}"
    path.write_bytes(data[:int(len(data) * 0.9)])
    return path, ("cut short",)


CLI_CASES = ["far.ply", "scaled1e30", "moved1e39", "scaled1e-12", "inf", "tex_nan.ply",
             "cut_obj", "cut_stl", "cut_ascii.stl", "cut_glb", "cut_ply", "cut_ascii.ply",
             "cut_off"]


@pytest.mark.parametrize("case", CLI_CASES)
def test_precompute_refuses_a_bad_mesh_in_one_line_and_writes_nothing(tmp_path, case):
    path, words = _bad_mesh(tmp_path, case)
    out = tmp_path / "out" / "t.npz"
    out.parent.mkdir()
    r = _run("precompute", str(path), "--res", "16", "--out", str(out), cache=tmp_path / "c")
    _one_line_error(r, str(path), *words)
    assert not list(out.parent.iterdir()) and not (tmp_path / "c").exists()


@pytest.mark.parametrize("case", ["far.ply", "scaled1e30", "moved1e30", "nan", "tex_nan.ply",
                                  "cut_obj", "cut_stl", "cut_glb", "cut_ascii.ply"])
def test_relight_refuses_a_bad_mesh_in_one_line_and_writes_nothing(tmp_path, case):
    path, words = _bad_mesh(tmp_path, case)
    out = tmp_path / "out" / "r.npz"
    out.parent.mkdir()
    r = _run("relight", str(path), str(ENV), "--out", str(out), cache=tmp_path / "c")
    _one_line_error(r, str(path), *words)
    assert not list(out.parent.iterdir()) and not (tmp_path / "c").exists()


def test_replay_refuses_a_bad_mesh_in_one_line(tmp_path):
    path, words = _bad_mesh(tmp_path, "cut_obj")
    out = tmp_path / "replay"
    r = _run("replay", str(RECORDING), "--mesh", str(path), "--out", str(out),
             cache=tmp_path / "c")
    _one_line_error(r, str(path), *words)
    assert not out.exists()


def test_precompute_and_relight_take_a_mesh_far_from_the_origin(tmp_path):
    v, f = _resting("sphere_cluster")
    path = tmp_path / "far.obj"
    trimesh.Trimesh(v + FAR, f, process=False).export(path)
    r = _run("precompute", str(path), "--res", "16", "--out", str(tmp_path / "t.npz"),
             cache=tmp_path / "c")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "528 vertices, 1,040 faces" in r.stdout
    out = tmp_path / "r.npz"
    r = _run("relight", str(path), str(ENV), "--res", "16", "--out", str(out),
             cache=tmp_path / "c")
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    with np.load(out, allow_pickle=False) as z:
        vertices, radiance = z["vertices"], z["radiance"]
    np.testing.assert_array_equal(vertices, load_mesh(path).vertices)
    assert vertices[:, 2].min() == 0 and np.all(np.isfinite(radiance))
    assert np.median(radiance @ [0.2126, 0.7152, 0.0722]) > 0.05  # lit, not all shadowed

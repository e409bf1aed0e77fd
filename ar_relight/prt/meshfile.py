"""Mesh files by their own account: what an OBJ, PLY, STL, OFF or GLB file says it holds,
read before trimesh parses it, so that a file cut short or indexing missing vertices is refused
saying how much it holds instead of loading as part of a mesh; and the PLY content trimesh
does not read (triangle strips, binary polygons of mixed sizes).

Convention
----------
:func:`inspect_file` returns a :class:`FileInfo` or raises :class:`InputError` naming the
file as given. A text file whose last record has no line end was cut inside it
(``f 519 511 51`` is a valid face of the wrong vertex), so it is refused.
"""

import io
import logging
import re
from dataclasses import dataclass

import numpy as np

from ar_relight.core.errors import InputError, one_line
from ar_relight.prt.gltf import asset_scene, inspect_gltf

log = logging.getLogger(__name__)


@dataclass
class FileInfo:
    """What a mesh file holds by its own account, read before trimesh parses it.

    format : str, for messages and the report (``OBJ``, ``binary PLY``, ...).
    stored : NumPy type its coordinates are stored in (float64 for text formats).
    vertices, faces : the records it holds or declares, None where the format does not say.
    mesh : a ``trimesh.Trimesh`` built here from what trimesh does not read (PLY triangle
        strips, binary PLY polygons of mixed sizes) or from the asset scene of our own relit
        GLB (:func:`~ar_relight.prt.gltf.asset_scene`), else None.
    left_out : lines saying what the file holds that is not read (a glTF's gloss, normal
        map, extensions, other primitives: :mod:`ar_relight.prt.gltf`).
    """

    format: str
    stored: type = np.float64
    vertices: int | None = None
    faces: int | None = None
    mesh: object = None
    left_out: tuple = ()


def _line_text(line, limit=60):
    """A file's line (bytes) as text for a message, shortened."""
    text = line.decode("utf-8", "replace").strip()
    return text if len(text) <= limit else text[:limit] + "..."


def _unended_line(data):
    """The last line (bytes) when the file ends inside it (no line end), else None."""
    if not data or data.endswith((b"\n", b"\r")):
        return None
    last = data.splitlines()[-1]
    return last if last.strip() and not last.lstrip().startswith(b"#") else None


def _cut_short(path, line, done):
    """The refusal of a file that ends inside a record: ``line`` (bytes), ``done`` what was
    complete before it."""
    return InputError(path, f"ends inside its last line {_line_text(line)!r} (no line end) "
                            f"after {done}: the file was cut short")


# First two bytes of an OBJ line (leading blanks stripped) that start a vertex or a face.
_OBJ_V, _OBJ_F = {b"v", b"v ", b"v\t"}, {b"f", b"f ", b"f\t"}


def _obj_indices(path, lines, f_at, faces, counts):
    """The vertex index of every corner of the OBJ faces (sum(counts),) int64, in file
    order: ``faces`` the text after each ``f`` (words ``v``, ``v/vt``, ``v//vn``,
    ``v/vt/vn``), ``counts`` their numbers of words. One parse for the file (no list per
    face: a scan holds millions)."""
    text = b" ".join(faces)
    if b"/" in text:
        text = re.sub(rb"/\S*", b"", text)
    try:
        idx = np.fromstring(text.decode("ascii", "replace"), dtype=np.int64, sep=" ")
        if idx.size == counts.sum():
            return idx
    except ValueError:  # a word that is not an integer: found below for the message
        pass
    for k, f in zip(f_at, faces, strict=True):
        try:
            [int(w.split(b"/", 1)[0]) for w in f.split()]
        except ValueError:
            raise InputError(path, f"line {k + 1} {_line_text(lines[k])!r}: vertex indices "
                                   "must be integers") from None
    raise InputError(path, "face vertex indices must be integers")


def _check_obj_numbers(path, lines, v_at):
    """Refuse an OBJ vertex line whose values are not numbers (one parse for the file)."""
    text = b" ".join(lines[k].lstrip()[1:] for k in v_at)
    try:  # NumPy refuses any word that is not a number
        np.fromstring(text.decode("ascii", "replace"), sep=" ")
        return
    except ValueError:  # found below for the message
        pass
    for k in v_at:
        try:
            [float(w) for w in lines[k].split()[1:]]
        except ValueError:
            raise InputError(path, f"line {k + 1} {_line_text(lines[k])!r}: coordinates must "
                                   "be numbers") from None


def _check_obj(path, data):
    """Count an OBJ's vertex and face records and refuse what trimesh would read wrongly
    without a word: a file cut inside its last record, a vertex of fewer than 3 coordinates,
    a face of fewer than 3 vertices or indexing a vertex the file does not hold (1-based;
    negative indices count back from the face's line, 0 is none).

    A face cut as ``f 519 511 51`` is a valid face of the wrong vertex: a last record with
    no line end is the only sign, so it is refused (a complete file ends its lines).
    """
    lines = data.splitlines()
    heads = [line.lstrip()[:2] for line in lines]
    v_at = [k for k, h in enumerate(heads) if h in _OBJ_V]
    f_at = [k for k, h in enumerate(heads) if h in _OBJ_F]
    if (cut := _unended_line(data)) is not None and heads[-1] in _OBJ_V | _OBJ_F | {b"vt",
                                                                                 b"vn"}:
        raise _cut_short(path, cut, f"{len(v_at) - (heads[-1] in _OBJ_V)} vertices and "
                                    f"{len(f_at) - (heads[-1] in _OBJ_F)} faces")
    short = next((k for k in v_at if len(lines[k].split()) < 4), None)
    if short is not None:
        raise InputError(path, f"line {short + 1} {_line_text(lines[short])!r}: a vertex "
                               "needs 3 coordinates")
    _check_obj_numbers(path, lines, v_at)
    faces = [lines[k].lstrip()[1:] for k in f_at]
    counts = np.array([len(f.split()) for f in faces], np.int64)
    if len(counts) and counts.min() < 3:
        k = f_at[np.argmax(counts < 3)]
        raise InputError(path, f"line {k + 1} {_line_text(lines[k])!r}: a face needs at "
                               "least 3 vertices")
    idx = _obj_indices(path, lines, f_at, faces, counts)
    face = np.repeat(np.arange(len(f_at)), counts)
    before = np.searchsorted(v_at, f_at)[face]  # vertices listed before each face's line
    bad = (idx == 0) | (idx < -before) | (idx > len(v_at))
    if bad.any():
        r = int(np.argmax(bad))
        k, i = f_at[face[r]], int(idx[r])
        held = (f"the file holds {len(v_at)} vertices: it was cut short or is damaged"
                if i > 0 else f"{before[r]} vertices come before this line")
        raise InputError(path, f"line {k + 1} {_line_text(lines[k])!r}: vertex index {i} "
                               f"refers to no vertex ({held})")
    return FileInfo("OBJ", np.float64, len(v_at), len(f_at))


_PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2",
              "int16": "i2", "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4",
              "uint": "u4", "uint32": "u4", "float": "f4", "float32": "f4", "double": "f8",
              "float64": "f8"}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


def _ply_property(words):
    """``property TYPE NAME`` → (NAME, TYPE); ``property list COUNT ITEM NAME`` → (NAME,
    COUNT, ITEM); NumPy type codes; None if not a property line PLY defines."""
    if len(words) == 3 and words[1] in _PLY_TYPES:
        return words[2], _PLY_TYPES[words[1]]
    if len(words) == 5 and words[1] == "list" and words[2] in _PLY_TYPES and \
            words[3] in _PLY_TYPES:
        return words[4], _PLY_TYPES[words[2]], _PLY_TYPES[words[3]]
    return None


def _ply_header(path, data):
    """(format, elements, body) of a PLY file: format a key of ``_PLY_FORMATS``, elements a
    list of (name, count, properties) in file order, body the bytes after the header."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise InputError(path, "not a PLY file (no 'ply' ... 'end_header' header)")
    fmt, elements = None, []
    for line in data[:end].splitlines()[1:]:
        words = line.decode("ascii", "replace").split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements and _ply_property(words):
            elements[-1][2].append(_ply_property(words))
        else:
            raise InputError(path, f"PLY header line {_line_text(line)!r} is not PLY")
    if fmt not in _PLY_FORMATS:
        raise InputError(path, f"PLY format {fmt!r} is none of {', '.join(_PLY_FORMATS)}")
    nl = data.find(b"\n", end)
    return fmt, elements, data[nl + 1:] if nl >= 0 else b""


def _ply_done(elements, name, done):
    """What a PLY holds when it ends after ``done`` rows of element ``name``, as text."""
    names = [el for el, _, _ in elements]
    held = [f"{count} {el}" for el, count, _ in elements[:names.index(name)]]
    return " and ".join([*held, f"{done} {name}"]) + " elements"


def _ply_short(path, elements, name, done):
    """The refusal of a PLY whose data ends after ``done`` rows of element ``name``."""
    declared = " and ".join(f"{count} {el}" for el, count, _ in elements)
    return InputError(path, f"the header declares {declared} elements; the file ends after "
                            f"{_ply_done(elements, name, done)}: it was cut short")


def _ply_ascii_row(props, words):
    """Values of one ascii PLY row: a float per scalar, an int array per list; None when the
    words do not fill the properties exactly."""
    out, at = [], 0
    try:
        for p in props:
            if len(p) == 2:
                out.append(float(words[at]))
                at += 1
            else:
                n = int(words[at])
                out.append(np.array(words[at + 1:at + 1 + n], np.int64))
                at += 1 + n
                if len(out[-1]) != n:
                    return None
    except (IndexError, ValueError):
        return None
    return out if at == len(words) else None


def _ply_ascii_uniform(props, rows):
    """{property: values} of ascii PLY rows parsed at once, when every row has the layout
    of the first (each list as long as there): scalars (count,) float64, lists (count, n)
    int64; None otherwise (then rows are read one by one)."""
    first = _ply_ascii_row(props, rows[0].split()) if rows else None
    if first is None:
        return None
    widths = [1 if len(p) == 2 else 1 + len(v) for p, v in zip(props, first, strict=True)]
    try:
        values = np.fromstring(b" ".join(rows).decode("ascii", "replace"), sep=" ")
    except ValueError:
        return None
    if values.size != len(rows) * sum(widths):
        return None
    values = values.reshape(len(rows), sum(widths))
    out, at = {}, 0
    for p, w in zip(props, widths, strict=True):
        items = values[:, at + 1:at + w]
        if len(p) == 2:
            out[p[0]] = values[:, at]
        elif np.all(values[:, at] == w - 1) and np.array_equal(items, np.floor(items)):
            out[p[0]] = items.astype(np.int64)
        else:  # lists of other lengths, or an index that is not an integer: row by row
            return None
        at += w
    return out


def _ply_ascii_element(path, props, rows, line_nos):
    """{property: values} of an ascii PLY element from its rows (bytes lines, at file lines
    ``line_nos``): scalars as (count,) float64, lists as a (count, n) array when all have n
    items, else a list of int64 arrays."""
    if (uniform := _ply_ascii_uniform(props, rows)) is not None:
        return uniform
    columns = [[] for _ in props]
    for k, row in enumerate(rows):
        values = _ply_ascii_row(props, row.split())
        if values is None:
            raise InputError(path, f"line {line_nos[k]} {_line_text(row)!r} does not hold "
                                   f"the properties {', '.join(p[0] for p in props)}")
        for column, v in zip(columns, values, strict=True):
            column.append(v)
    return {p[0]: np.asarray(c) if len(p) == 2 else c for p, c in zip(props, columns,
                                                                      strict=True)}


def _ply_ascii(path, elements, body, header_lines):
    """{element: {property: values}} of an ascii PLY body (one element per line; a last
    line with no line end is refused as cut, like an OBJ's)."""
    lines = body.splitlines()
    filled = [k for k, line in enumerate(lines) if line.strip()]
    if (cut := _unended_line(body)) is not None:
        filled = filled[:-1]
    at, out = 0, {}
    for name, count, props in elements:
        rows = filled[at:at + count]
        if len(rows) < count and cut is not None:
            raise _cut_short(path, cut, _ply_done(elements, name, len(rows)))
        if len(rows) < count:
            raise _ply_short(path, elements, name, len(rows))
        out[name] = _ply_ascii_element(path, props, [lines[k] for k in rows],
                                       [header_lines + k + 1 for k in rows])
        at += count
    if cut is not None:
        raise _cut_short(path, cut, "every element the header declares")
    return out


def _ply_uniform_dtype(props, body, at, order):
    """The row dtype of a binary PLY element whose lists all have the lengths of its first
    row's (a list of n items becomes a count field ``NAME#`` and an (n,) field), or None
    when the first row does not fit in ``body``."""
    fields, offset = [], at
    for p in props:
        if len(p) == 2:
            fields.append((p[0], order + p[1]))
            offset += np.dtype(p[1]).itemsize
            continue
        count_type = np.dtype(order + p[1])
        if offset + count_type.itemsize > len(body):
            return None
        n = int(np.frombuffer(body, count_type, 1, offset)[0])
        fields += [(p[0] + "#", count_type), (p[0], order + p[2], (n,))]
        offset += count_type.itemsize + n * np.dtype(p[2]).itemsize
    return np.dtype(fields)


def _ply_binary_row(props, body, at, order):
    """One row of a binary PLY element read field by field: (values, next offset), or None
    where the body ends inside it."""
    out = []
    for p in props:
        t = np.dtype(order + p[1])
        if at + t.itemsize > len(body):
            return None
        v = np.frombuffer(body, t, 1, at)[0]
        at += t.itemsize
        if len(p) == 3:
            item = np.dtype(order + p[2])
            if v < 0 or at + int(v) * item.itemsize > len(body):
                return None
            v = np.frombuffer(body, item, int(v), at).astype(np.int64)
            at += v.size * item.itemsize
        out.append(v)
    return out, at


def _ply_binary_element(path, elements, name, count, props, body, at, order):
    """({property: values}, next offset) of one binary PLY element: scalars (count,)
    arrays, lists a (count, n) array when all have n items, else a list of arrays."""
    if count == 0 or not props:
        return {p[0]: np.empty(0) for p in props}, at
    dtype = _ply_uniform_dtype(props, body, at, order)
    if dtype is not None and at + count * dtype.itemsize <= len(body):
        rows = np.frombuffer(body, dtype, count, at)
        lists = [p for p in props if len(p) == 3]
        if all(np.all(rows[p[0] + "#"] == rows.dtype[p[0]].shape[0]) for p in lists):
            return {p[0]: rows[p[0]] for p in props}, at + count * dtype.itemsize
    columns = [[] for _ in props]
    for k in range(count):
        row = _ply_binary_row(props, body, at, order)
        if row is None:
            raise _ply_short(path, elements, name, k)
        for column, v in zip(columns, row[0], strict=True):
            column.append(v)
        at = row[1]
    return {p[0]: np.asarray(c) if len(p) == 2 else c
            for p, c in zip(props, columns, strict=True)}, at


def _ply_binary(path, elements, body, order):
    """{element: {property: values}} of a binary PLY body."""
    out, at = {}, 0
    for name, count, props in elements:
        out[name], at = _ply_binary_element(path, elements, name, count, props, body, at,
                                            order)
    return out


def strip_triangles(strips):
    """Triangles (T, 3) int64 of triangle strips: ``strips`` a sequence of index lists, -1
    inside a list restarting the strip. Triangle k of a strip is (s_k, s_k+1, s_k+2), odd
    ones swapped to (s_k+1, s_k, s_k+2) so that all keep one winding; degenerate ones (a
    repeated index, how strips are joined) count in the alternation and are then dropped."""
    parts = [np.append(np.asarray(s, np.int64).reshape(-1), -1) for s in strips]
    idx = np.concatenate(parts) if parts else np.empty(0, np.int64)
    at = np.arange(len(idx))
    start = np.maximum.accumulate(np.where(idx == -1, at + 1, 0))
    k = np.flatnonzero((at - start >= 2) & (idx != -1))
    odd = (k - start[k]) % 2 == 1
    a, b, c = idx[k - 2], idx[k - 1], idx[k]
    tris = np.stack([np.where(odd, b, a), np.where(odd, a, b), c], axis=1)
    return tris[(a != b) & (b != c) & (a != c)]


def _fan_triangles(polygons):
    """Triangles (T, 3) int64 of polygons (index arrays): fans from each first vertex."""
    tris = [np.stack([np.full(len(p) - 2, p[0]), p[1:-1], p[2:]], axis=1)
            for p in polygons if len(p) >= 3]
    return np.concatenate(tris).astype(np.int64) if tris else np.empty((0, 3), np.int64)


def _ply_index_list(element):
    """The vertex index lists of a PLY face or strip element (either name PLY uses)."""
    for key in ("vertex_indices", "vertex_index"):
        if key in element:
            return element[key]
    return None


def _ply_trimesh(data, types):
    """A trimesh.Trimesh of PLY elements read here: positions, faces (fans of its polygons)
    or triangle strips, vertex colours when the file has them (``types`` the vertex
    properties' type codes: integer colours are 0..255, float ones 0..1)."""
    import trimesh

    vertex = data["vertex"]
    xyz = np.column_stack([np.asarray(vertex[k], np.float64) for k in "xyz"])
    faces = _ply_index_list(data.get("face", {}))
    if faces is not None and len(faces):
        tris = _fan_triangles(faces)
    else:
        tris = strip_triangles(_ply_index_list(data["tristrips"]))
    colours = None
    if all(k in vertex for k in ("red", "green", "blue")):
        rgb = np.column_stack([np.asarray(vertex[k], np.float64) for k in ("red", "green",
                                                                              "blue")])
        rgb = rgb * 255 if types.get("red", "u1").startswith("f") else rgb
        colours = np.c_[np.clip(rgb, 0, 255).astype(np.uint8), np.full(len(rgb), 255,
                                                                      np.uint8)]
    return trimesh.Trimesh(xyz, tris, vertex_colors=colours, process=False)


def _ragged(lists):
    """Whether a PLY list property's rows differ in length (trimesh reads only one length
    from a binary file, and splits only quads in an ascii one)."""
    return lists is not None and not isinstance(lists, np.ndarray) and \
        len({len(x) for x in lists}) > 1


def _check_ply(path, data):
    """Read a PLY in full (ascii or binary), refusing one cut short with how much it holds;
    returns its counts, its coordinates' type and, where trimesh would not read it (triangle
    strips, binary polygons of mixed sizes), the mesh."""
    fmt, elements, body = _ply_header(path, data)
    header_lines = data[:len(data) - len(body)].count(b"\n")
    if fmt == "ascii":
        read = _ply_ascii(path, elements, body, header_lines)
    else:
        read = _ply_binary(path, elements, body, _PLY_FORMATS[fmt])
    props = {name: dict((p[0], p[1]) for p in ps) for name, _, ps in elements}
    stored = np.dtype(props.get("vertex", {}).get("x", "f8")).type
    counts = {name: count for name, count, _ in elements}
    faces = _ply_index_list(read.get("face", {}))
    strips = "tristrips" in read and _ply_index_list(read["tristrips"]) is not None
    own = "vertex" in read and all(k in read["vertex"] for k in "xyz") and (
        (strips and not counts.get("face")) or _ragged(faces))
    return FileInfo(f"{'ascii' if fmt == 'ascii' else 'binary'} PLY", stored,
                     counts.get("vertex"), counts.get("face", counts.get("tristrips")),
                     _ply_trimesh(read, props.get("vertex", {})) if own else None)


def _check_stl(path, data):
    """Refuse an STL cut short: ascii without its closing ``endsolid``, binary whose size is
    not its header's triangle count's (84 + 50 bytes per triangle)."""
    if data[:5].lower() == b"solid" and b"\0" not in data[:1024]:
        facets = data.count(b"endfacet")
        last = data.rstrip().splitlines()[-1].split() if data.strip() else []
        if not last or last[0].lower() != b"endsolid":
            raise InputError(path, f"the ascii STL ends before 'endsolid', after {facets} "
                                   "complete facets: the file was cut short")
        return FileInfo("ascii STL", np.float64, None, facets)
    if len(data) < 84:
        raise InputError(path, f"{len(data)} bytes, shorter than a binary STL's 84-byte "
                               "header: the file was cut short")
    n = int.from_bytes(data[80:84], "little")
    if len(data) != 84 + 50 * n:
        raise InputError(path, f"the binary STL header declares {n} triangles "
                               f"({84 + 50 * n} bytes), the file has {len(data)} bytes "
                               f"({(len(data) - 84) // 50} whole triangles): it was cut short "
                               "or is damaged")
    return FileInfo("binary STL", np.float32, None, n)


def _check_off(path, data):
    """Refuse an OFF file cut short: fewer vertex and face lines than its header declares,
    or a last line with no line end."""
    lines = [w for w in (x.split(b"#", 1)[0].split() for x in data.splitlines()) if w]
    if not lines or not lines[0][0].endswith(b"OFF"):
        raise InputError(path, "not an OFF file (no 'OFF' header)")
    counts, rows = (lines[0][1:], lines[1:]) if len(lines[0]) > 1 else (
        lines[1] if len(lines) > 1 else [], lines[2:])
    try:
        n_v, n_f = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        raise InputError(path, f"OFF header {b' '.join(counts).decode(errors='replace')!r}: "
                               "expected the vertex and face counts") from None
    cut = _unended_line(data)
    n = len(rows) - (cut is not None)  # complete rows
    got = f"{n} vertices" if n < n_v else f"{n_v} vertices and {n - n_v} faces"
    if cut is not None:
        raise _cut_short(path, cut, got)
    if n < n_v + n_f:
        raise InputError(path, f"the header declares {n_v} vertices and {n_f} faces; the file "
                               f"ends after {got}: it was cut short")
    return FileInfo("OFF", np.float64, n_v, n_f)


def _check_glb(path, data):
    """Refuse a GLB whose size is not the one its header declares; what it holds beyond what
    is read (:func:`~ar_relight.prt.gltf.inspect_gltf`) in ``left_out``."""
    if len(data) < 12 or data[:4] != b"glTF":
        raise InputError(path, f"not a GLB file (no 'glTF' header in its {len(data)} bytes)")
    length = int.from_bytes(data[8:12], "little")
    if len(data) != length:
        raise InputError(path, f"the GLB header declares {length} bytes, the file has "
                               f"{len(data)}: it was cut short or is damaged")
    asset = asset_scene(path, data)
    info = FileInfo("GLB", np.float32, left_out=tuple(inspect_gltf(path, asset or data)))
    if asset is not None:  # our own relit file: the asset it was made from, as it came
        import trimesh

        log.info("%s: a relight result; its asset scene is read", path)
        try:
            info.mesh = trimesh.load(io.BytesIO(asset), file_type="glb", force="mesh",
                                     process=False)
        except Exception as e:  # trimesh raises many kinds for a bad file
            raise InputError(path, f"cannot read its asset scene ({type(e).__name__}: "
                                   f"{one_line(e)})") from None
    return info


def _check_gltf(path, data):
    """A glTF's JSON checked as a GLB's is (positions are float32 by its specification)."""
    return FileInfo("GLTF", np.float32, left_out=tuple(inspect_gltf(path, data)))


_CHECKS = {".obj": _check_obj, ".ply": _check_ply, ".stl": _check_stl, ".off": _check_off,
           ".glb": _check_glb, ".gltf": _check_gltf}


def inspect_file(path):
    """FileInfo of a mesh file: checked in full for the formats of ``_CHECKS``."""
    check = _CHECKS.get(path.suffix.lower())
    if check is None:
        return FileInfo(path.suffix.lstrip(".").upper() or "mesh", np.float64)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise InputError(path, f"cannot read the file ({e.strerror})") from None
    return check(path, data)

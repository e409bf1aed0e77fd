"""Meshes for precompute: load (trimesh), repair, normals, albedo, and what was done to them.

Convention
----------
Output arrays: vertices (N, 3) float32 in the file's units (metres for the demo objects),
faces (M, 3) int32, counter-clockwise seen from outside; normals (N, 3) float32, unit,
area-weighted means of the adjacent faces' normals; albedo (N, 3) float32, linear RGB
diffuse reflectance in [0, 1].

Files
-----
Before trimesh parses a file, what the file says about itself is checked
(:mod:`ar_relight.prt.meshfile`: OBJ, PLY, STL, OFF, GLB): a file cut short or whose faces
index missing vertices is refused, saying how much it holds, instead of loading as part of
a mesh (a text file whose last record has no line end was cut inside it: ``f 519 511 51``
is a valid face of the wrong vertex). PLY
triangle strips and binary PLY polygons of mixed sizes, which trimesh does not read, are
read here. Coordinates are read in float64 and checked before the float32 cast: a mesh far
from the origin is moved to it, one that float32 cannot hold is refused. Messages name the
file as given (the demo object's name for those); logs and the cache file name use
``PreparedMesh.name``, the stem.
"""

import contextlib
import hashlib
import logging
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ar_relight.core import memory
from ar_relight.core.base_colour import BaseColour, material_factor, srgb_to_linear
from ar_relight.core.errors import InputError, ParameterError, one_line
from ar_relight.core.gloss import Gloss
from ar_relight.core.memory import gib
from ar_relight.core.mesh_frame import MeshImport, apply, describe_text, is_identity
from ar_relight.core.normal_map import NormalMap
from ar_relight.core.validate import check_int
from ar_relight.prt.meshfile import FileInfo, inspect_file
from ar_relight.prt.seams import textured_surface
from ar_relight.prt.texture import ALBEDO_FLOOR

log = logging.getLogger(__name__)

DEFAULT_ALBEDO = (0.7, 0.7, 0.7)
# Every tolerance is a fraction of the mesh's bounding-box diagonal, so a mesh is repaired the
# same way at any scale (a model in micrometres keeps every vertex it keeps in metres).
# Faces whose area is below this fraction of the squared bounding-box diagonal are dropped.
DEGENERATE_AREA_REL = 1e-14
# Vertices closer than this fraction of the diagonal are one vertex: about float32's
# resolution of a coordinate near the origin (2^-23 = 1.2e-7), which the cast would merge.
MERGE_REL = 1e-7
# A mesh whose largest coordinate exceeds this many diagonals is moved to the origin before
# the float32 cast: beyond it the rays' origin offset (64 float32 ulps of the largest
# coordinate) grows past 1e-4 of the mesh's size, the thinnest wall visibility is tested on.
RECENTRE_DIAGONALS = 10.0
# A file whose number format steps more coarsely than this fraction of the diagonal at its
# largest coordinate has lost the mesh's shape already (float32 at 10^6 m steps by 0.06 m).
QUANTUM_REL = 1e-4
# Sizes (bounding-box diagonal, metres) the float32 ray tests hold with three decades to
# spare: they multiply three coordinates, which leaves float32's normal range near 1e-13 m
# and 7e12 m (measured: the demo objects' visibility is exact from 1e-12 m to 1e13 m).
SIZE_RANGE_M = (1e-9, 1e9)


@dataclass
class PreparedMesh:
    """A mesh as every stage after loading sees it: cleaned, with normals and albedo.

    Attributes
    ----------
    name : str, the file's stem or the demo object's name (what messages and the cache
        file name use).
    vertices : (V, 3) float32, the mesh's own frame, the file's units (metres for the demo
        objects and for anything placed on the board; Z up, resting on z = 0); a mesh far
        from its origin is moved to it (``report["recentred_by_m"]``).
    faces : (M, 3) int32 vertex indices, counter-clockwise seen from outside (made
        consistent and outward on closed meshes).
    normals : (V, 3) float32, unit, the area-weighted mean of the adjacent faces' normals,
        same frame as ``vertices``.
    albedo : (V, 3) float32, linear RGB diffuse reflectance in [0, 1].
    report : dict, what loading did (the file's format and what it holds, vertex and face
        counts, ``recentred_by_m`` when the mesh was moved to the origin, merged vertices,
        dropped faces, non-manifold edges, ``watertight``, the albedo's source), for logs
        and files.
    surface : :class:`~ar_relight.prt.texture.TexturedSurface` or None: for a textured mesh,
        what the renderer draws (split at the UV seams, albedo per pixel); ``albedo`` is then
        the texel at each vertex.
    gloss : :class:`~ar_relight.core.gloss.Gloss` or None: a glTF metallic-roughness
        material's (None: diffuse); its texture only where ``surface`` carries the UVs.
    material : the file's own material as trimesh read it (every texture and factor), kept
        for the asset a ``.glb`` result writes beside the baked light; None for a demo
        object, a file without one, or a relight result.
    normal_map : :class:`~ar_relight.core.normal_map.NormalMap` or None: the material's
        normal texture, where ``surface`` carries the UVs it is read through.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    report: dict = field(default_factory=dict)
    surface: object = None
    gloss: object = None
    material: object = None
    normal_map: object = None

    @property
    def diagonal(self):
        return float(np.linalg.norm(np.ptp(self.vertices, axis=0)))

    def content_hash(self):
        """SHA-256 of the cleaned geometry and albedo (what the transfer depends on)."""
        h = hashlib.sha256()
        for a in (self.vertices, self.faces, self.normals, self.albedo):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()


def area_weighted_normals(vertices, faces):
    """Unit vertex normals (N, 3) float64: sums of face cross products (area-weighted)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], cross)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(length > 0, length, 1.0)


def _check_albedo(albedo):
    """``albedo``: None, or R, G, B linear reflectances in [0, 1]; returns a (3,) float32
    array or None."""
    if albedo is None:
        return None
    try:
        a = np.asarray(albedo, np.float64)
    except (TypeError, ValueError):
        a = np.empty(0)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or a.min() < 0 or a.max() > 1:
        raise ParameterError("albedo", f"must be R, G, B in [0, 1], got {albedo!r}")
    return a.astype(np.float32)


def _placeholder_texture(visual):
    """Whether a texture visual holds trimesh's stand-in image, put there when the file's
    image could not be read: its grey would pass for the mesh's albedo."""
    from trimesh.visual.material import empty_material

    image = getattr(getattr(visual, "material", None), "image", None)
    return image is not None and np.array_equal(np.asarray(image),
                                                np.asarray(empty_material().image))


def _texture(visual):
    """(BaseColour, uv (V, 2) float64) of a texture visual, or None without an image."""
    uv = getattr(visual, "uv", None)
    texture = BaseColour.from_material(getattr(visual, "material", None))
    if texture is None or uv is None or len(uv) == 0:
        return None
    return texture, np.asarray(uv, np.float64)


def _base_factor(visual):
    """(3,) float32 linear: a PBR material's ``baseColorFactor`` (linear in glTF; trimesh
    keeps it in 8 bits), for a material with no base-colour texture; None for another."""
    from trimesh.visual.material import PBRMaterial

    material = getattr(visual, "material", None)
    if not isinstance(material, PBRMaterial) or material.baseColorTexture is not None:
        return None
    return np.clip(material_factor(material.baseColorFactor), 0, 1).astype(np.float32)


def _result_albedo(mesh):
    """(V, 3) float32 linear albedo a relight result file holds (``.glb``'s ``_ALBEDO``,
    ``.ply``'s ``albedo_r``, ``albedo_g``, ``albedo_b``: exact floats), or None."""
    attrs = dict(getattr(mesh, "vertex_attributes", {}) or {})
    raw = (getattr(mesh, "metadata", {}) or {}).get("_ply_raw", {}).get("vertex", {})
    data = raw.get("data") if isinstance(raw, dict) else None
    if getattr(data, "dtype", None) is not None and data.dtype.names:  # trimesh's PLY rows
        attrs.update({k: data[k] for k in data.dtype.names if k.startswith("albedo_")})
    n = len(mesh.vertices)
    a = attrs.get("_ALBEDO")
    if a is None and all(f"albedo_{c}" in attrs for c in "rgb"):
        a = np.stack([np.asarray(attrs[f"albedo_{c}"]).ravel() for c in "rgb"], axis=1)
    if a is None or np.shape(a) != (n, 3) or not np.all(np.isfinite(a)):
        return None
    return np.clip(np.asarray(a, np.float32), 0, 1)


def _vertex_albedo(mesh, albedo, notes):
    """(albedo (V, 3) float32 linear, its source, (texture, uv) or None): the given one, the
    vertex colours, the texture's texels at the vertices (drawn per pixel), or the constant
    ``DEFAULT_ALBEDO``; why a file's colours were not used is added to ``notes``."""
    n = len(mesh.vertices)
    if albedo is not None:
        return np.broadcast_to(np.asarray(albedo, np.float32), (n, 3)).copy(), "given", None
    visual = getattr(mesh, "visual", None)
    kept = _result_albedo(mesh)
    try:
        if visual is not None and visual.kind == "texture":
            if _placeholder_texture(visual):
                notes.append("its texture image could not be read; using a constant albedo")
                visual = None
            elif (textured := _texture(visual)) is not None:
                texture, uv = textured
                return (np.maximum(texture.sample(uv), ALBEDO_FLOOR),
                        "texture, per pixel", textured)
            elif kept is None and (factor := _base_factor(visual)) is not None:
                return np.tile(factor, (n, 1)), "base colour factor", None
            elif kept is None:
                visual = visual.to_color()
        if kept is not None:
            return kept, "the result file's albedo", None
        if visual is not None and visual.kind == "vertex":
            rgb = np.asarray(visual.vertex_colors)[:, :3] / 255.0
            return srgb_to_linear(rgb).astype(np.float32), "vertex colours", None
    except (AttributeError, ValueError, IndexError) as e:  # a texture trimesh cannot sample
        notes.append(f"cannot read the mesh's colours ({one_line(e)}); using a constant "
                     "albedo")
    return np.tile(np.asarray(DEFAULT_ALBEDO, np.float32), (n, 1)), "constant", None


def estimate_bytes(n_vertices, res):
    """Peak memory of precompute (bytes): dense visibility of one chunk per worker plus the
    worst case of the sparse result (every coefficient non-zero)."""
    return int(n_vertices * res * res * 6 + 2 * 256 * res * res * 16)


def check_memory(n_vertices, res, path):
    """Refuse a mesh whose precompute (:func:`estimate_bytes`) would not fit in memory: a
    ParameterError naming ``res`` (the setting to lower; the CLI names its flag) and the
    mesh ``path``, with the memory needed and available (:mod:`ar_relight.core.memory`).
    Returns the bytes needed."""
    need = estimate_bytes(n_vertices, res)
    return memory.refuse_if_too_big(
        need, "res", f"{path}: {n_vertices} vertices at {res}x{res} may need up to {gib(need)} "
                     "of memory", "use a lower resolution or a smaller mesh")


class _NoteHandler(logging.Handler):
    """Keeps the log records it is given as one-line notes."""

    def __init__(self, notes):
        super().__init__(logging.WARNING)
        self.notes = notes

    def emit(self, record):
        note = record.getMessage()
        if record.exc_info and record.exc_info[1] is not None:
            note += f" ({type(record.exc_info[1]).__name__}: {one_line(record.exc_info[1])})"
        self.notes.append(one_line(note))


@contextlib.contextmanager
def _held_back():
    """Hold back what libraries say while a mesh loads (Python warnings, trimesh's log
    records at WARNING and above, as one-line notes in the list this yields), so that a
    refusal stays one line: an :class:`InputError` raised inside gets the notes appended,
    and on success the caller logs them."""
    notes = []
    logger = logging.getLogger("trimesh")
    handler, propagate = _NoteHandler(notes), logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                yield notes
            finally:
                notes.extend(f"{w.category.__name__}: {one_line(w.message)}" for w in caught)
    except InputError as e:
        seen = list(dict.fromkeys(notes))[:3]
        raise type(e)(e.what, e.problem + (f" (while reading: {'; '.join(seen)})"
                                           if seen else "")) from None
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def _check_coordinates(what, v, stored):
    """The bounding-box diagonal (mesh units) of vertices ``v`` (N, 3) float64 as read,
    after refusing coordinates no float32 mesh can hold: NaN or Inf, all at one point, or
    stored (``stored``, the file's float type) too coarsely for the mesh's size."""
    bad = int(np.count_nonzero(~np.isfinite(v).all(axis=1)))
    if bad:
        raise InputError(what, f"{bad} of {len(v)} vertices have NaN or Inf coordinates")
    largest = float(np.abs(v).max())
    with np.errstate(over="ignore"):
        diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    if not math.isfinite(diag):
        raise InputError(what, f"coordinates reach {largest:.3g}: the mesh's size overflows")
    if diag == 0:
        raise InputError(what, f"all {len(v)} vertices are at one point "
                               f"({', '.join(f'{c:.6g}' for c in v[0])})")
    step = _step(stored, largest)
    if step > QUANTUM_REL * diag:
        raise InputError(what, f"coordinates reach {largest:.3g} m, where the file's "
                               f"{np.dtype(stored).name} steps by {step:.3g} m: too coarse for "
                               f"a mesh {diag:.3g} m across (store it near the origin, or as "
                               "float64)")
    return diag


def _step(stored, x):
    """The rounding step of float type ``stored`` at magnitude ``x`` (inf beyond its range;
    0 for an integer type: a grid in the file's units is taken as meant)."""
    if np.dtype(stored).kind in "iu":
        return 0.0
    return float(np.spacing(stored(x))) if x <= np.finfo(stored).max else math.inf


def _recentre_offset(v, diag):
    """The offset (3,) float64 to subtract from vertices ``v`` (N, 3) float64, or None.

    Rule: when the largest coordinate exceeds ``RECENTRE_DIAGONALS`` bounding-box diagonals,
    the bounding box's x/y centre and its lowest z move to the origin (in float64, before
    the float32 cast), so the mesh still rests on z = 0 where the pipeline places it.
    """
    if float(np.abs(v).max()) <= RECENTRE_DIAGONALS * diag:
        return None
    lo, hi = v.min(axis=0), v.max(axis=0)
    return np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])


def _check_size(what, diag):
    """Refuse a mesh whose size (bounding-box diagonal, metres) the float32 ray tests cannot
    hold (``SIZE_RANGE_M``)."""
    lo, hi = SIZE_RANGE_M
    if not lo <= diag <= hi:
        raise InputError(what, f"the mesh is {diag:.3g} m across (bounding-box diagonal), "
                               f"outside the {lo:g}..{hi:g} m that float32 ray tests hold; "
                               "meshes are read in metres")


def _merge_vertices(mesh, tol):
    """Merge vertices whose positions round to the same multiple of ``tol`` (mesh units)
    into the first of them, in file order; returns how many were merged. Vertex attributes
    and colours follow (trimesh's ``update_vertices``)."""
    key = np.round(np.asarray(mesh.vertices, np.float64) / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    n0 = len(mesh.vertices)
    mesh.update_vertices(first[order], rank[inverse.reshape(-1)])
    return n0 - len(mesh.vertices)


def _repair(mesh, what, diag):
    """Repair a trimesh.Trimesh in place (diag: its bounding-box diagonal, mesh units) and
    return what was done: duplicate vertices merged, zero-area and duplicate faces dropped,
    winding made consistent and outward where closed, non-manifold edges counted."""
    import trimesh

    report = {"merged_vertices": _merge_vertices(mesh, MERGE_REL * diag)}
    f0 = len(mesh.faces)
    keep = mesh.area_faces > DEGENERATE_AREA_REL * diag**2
    keep &= mesh.unique_faces() if hasattr(mesh, "unique_faces") else True
    mesh.update_faces(keep)
    report["dropped_faces"] = f0 - len(mesh.faces)
    if len(mesh.faces) == 0:
        raise InputError(what, f"every one of its {f0} faces is degenerate (zero area)")
    v0 = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()
    report["dropped_isolated_vertices"] = v0 - len(mesh.vertices)
    report["winding_consistent_before"] = bool(mesh.is_winding_consistent)
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_winding(mesh)
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
        report["inverted"] = True
    _, counts = np.unique(mesh.edges_sorted, axis=0, return_counts=True)
    report["non_manifold_edges"] = int(np.count_nonzero(counts > 2))
    report["watertight"] = bool(mesh.is_watertight)
    return report


def _open(source, albedo):
    """(trimesh.Trimesh as read, name, what messages name, FileInfo, albedo) of a demo
    object's name or a mesh file."""
    import trimesh

    from ar_relight.objects import DEMO_OBJECTS, demo_object

    name = str(source)
    if name in DEMO_OBJECTS:
        demo = demo_object(name)
        mesh = trimesh.Trimesh(demo.vertices, demo.faces, process=False)
        info = FileInfo("demo object", np.float32, len(demo.vertices), len(demo.faces))
        return mesh, name, name, info, demo.albedo if albedo is None else albedo
    path = Path(source)
    if not path.is_file():
        raise InputError(path, f"mesh file not found (nor a demo object: "
                               f"{', '.join(DEMO_OBJECTS)})")
    info = inspect_file(path)
    mesh = info.mesh
    if mesh is None:
        try:
            mesh = trimesh.load(str(path), force="mesh", process=False)
        except Exception as e:  # trimesh raises many kinds for a bad file
            raise InputError(path, f"cannot read mesh ({type(e).__name__}: "
                                   f"{one_line(e)})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(path, f"file holds no triangles ({_read_text(info, mesh)})")
    _check_indices(path, mesh)
    return mesh, path.stem, path, info, albedo


def _read_text(info, mesh):
    """How much was read from a file, against what it holds where it says."""
    text = (f"{len(getattr(mesh, 'vertices', ()))} vertices and "
            f"{len(getattr(mesh, 'faces', ()))} triangles read")
    held = [f"{n} {kind}" for n, kind in ((info.vertices, "vertices"), (info.faces, "faces"))
            if n is not None]
    source = "the demo object" if info.format == "demo object" else f"the {info.format} file"
    return text + (f"; {source} holds {' and '.join(held)}" if held else "")


def _check_indices(path, mesh):
    """Refuse faces indexing vertices the mesh does not have (any format)."""
    f = np.asarray(mesh.faces)
    if f.min() < 0 or f.max() >= len(mesh.vertices):
        bad = int(f.min()) if f.min() < 0 else int(f.max())
        raise InputError(path, f"a face refers to vertex {bad}, the file holds "
                               f"{len(mesh.vertices)} vertices (0-based): it was cut short or "
                               "is damaged")


def _report_text(report):
    """The repair report as one line for the log."""
    keys = ("merged_vertices", "dropped_faces", "dropped_isolated_vertices",
            "non_manifold_edges")
    done = ", ".join(f"{k.replace('_', ' ')} {report[k]}" for k in keys)
    winding = "" if report["winding_consistent_before"] else ", winding made consistent"
    return (f"{report['vertices']} vertices, {report['faces']} faces after repair ({done}"
            f"{winding}{', inverted' if report.get('inverted') else ''}; watertight "
            f"{report['watertight']}; albedo: {report['albedo_source']}{_gloss_text(report)})")


def _gloss_text(report):
    g = report.get("gloss")
    if g is None:
        return ""
    tex = " times its texture" if g["texture"] else ""
    nm = report.get("normal_map")
    nm = "" if nm is None else f"; normal map {nm[1]}x{nm[0]}"
    return f"; gloss: metallic {g['metallic']:.3g}, roughness {g['roughness']:.3g}{tex}{nm}"


def _place(mesh, name, what, info, report, importing):
    """Check a trimesh.Trimesh's coordinates (float64, as read), bring them into the table's
    frame (``importing``, :class:`~ar_relight.core.mesh_frame.MeshImport`; ``report["import"]``)
    and move it to the origin when still far from it (``recentred_by_m``, with
    ``keep_origin``); returns its diagonal (metres)."""
    v = np.asarray(mesh.vertices, np.float64)
    _check_coordinates(what, v, info.stored)
    authored = info.format == "demo object"
    importing.check_format(info.format, what)
    matrix = importing.matrix(v, info.format, authored)
    report["import"] = importing.describe(matrix, info.format, authored)
    if not is_identity(matrix):
        v = apply(matrix, v)
        mesh.vertices = v
        log.info("%s: imported: %s", name, describe_text(report["import"]))
    diag = float(np.linalg.norm(np.ptp(v, axis=0)))
    offset = _recentre_offset(v, diag)
    if offset is not None:
        mesh.vertices = v - offset
        report["recentred_by_m"] = [float(c) for c in offset]
        log.info("%s: recentred: (%s) m subtracted, so its bounding box's x/y centre and "
                 "lowest z are at the origin (its coordinates reached %.3g m, more than %g "
                 "times its %.3g m size)", name, ", ".join(f"{c:.9g}" for c in offset),
                 float(np.abs(v).max()), RECENTRE_DIAGONALS, diag)
    _check_size(what, diag)
    return diag


def _carry_albedo(mesh, albedo, notes):
    """Set the mesh's linear albedo (V, 3) float32 as a vertex attribute, which the repairs
    carry exactly (and as 8-bit vertex colours); returns its source and, for a texture drawn
    per pixel, (BaseColour, uv (V, 2)) of the vertices as they are now."""
    import trimesh

    colours, source, textured = _vertex_albedo(mesh, albedo, notes)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.c_[
        np.clip(colours * 255, 0, 255).astype(np.uint8), np.full(len(colours), 255, np.uint8)])
    mesh.vertex_attributes["albedo"] = colours
    return source, textured


def _prepare(mesh, name, what, info, albedo, res, notes, importing):
    """The PreparedMesh of a trimesh.Trimesh as read: coordinates checked and recentred,
    memory checked, albedo carried through the repairs, normals computed."""
    report = {"format": info.format, "file_vertices": info.vertices,
              "file_faces": info.faces, "input_vertices": len(mesh.vertices),
              "input_faces": len(mesh.faces)}
    log.info("%s: %s", name, _read_text(info, mesh))
    if info.left_out:
        report["left_out"] = list(info.left_out)
        notes.extend(info.left_out)
    v0 = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()  # what no face uses is neither checked nor kept
    isolated = v0 - len(mesh.vertices)
    diag = _place(mesh, name, what, info, report, importing)
    check_memory(len(mesh.vertices), res, what)
    gloss, material = _gloss(mesh), _material(mesh)
    report["albedo_source"], textured = _carry_albedo(mesh, albedo, notes)
    before = (np.asarray(mesh.vertices, np.float64).copy(), np.asarray(mesh.faces).copy())
    report.update(_repair(mesh, what, diag))
    report["dropped_isolated_vertices"] += isolated
    vertices = np.asarray(mesh.vertices, np.float32)
    faces = np.asarray(mesh.faces, np.int32)
    normals = area_weighted_normals(vertices, faces).astype(np.float32)
    alb = np.asarray(mesh.vertex_attributes["albedo"], np.float32)
    report["vertices"], report["faces"] = len(vertices), len(faces)
    surface = None
    if textured is not None:
        surface = textured_surface(textured, before, mesh, MERGE_REL * diag, notes)
        report["render_vertices"] = None if surface is None else len(surface.vertex)
    normal_map = NormalMap.from_material(material) if material is not None else None
    if normal_map is not None and surface is None:
        notes.append("its normal texture is left out (no base-colour texture drawn per pixel "
                     "to share its UVs)")
        normal_map = None
    report["normal_map"] = None if normal_map is None else list(normal_map.texture.shape[:2])
    if gloss is not None and gloss.texture is not None and surface is None:
        notes.append("its metallic-roughness texture is left out (no base-colour texture "
                     "drawn per pixel to share its UVs): its factors are used")
        gloss.texture = gloss.source = None
    report["gloss"] = None if gloss is None else {
        "metallic": gloss.metallic, "roughness": gloss.roughness,
        "texture": gloss.texture is not None}
    log.info("%s: %s", name, _report_text(report))
    return PreparedMesh(name, vertices, faces, normals, np.clip(alb, 0, 1), report, surface,
                        gloss, material, normal_map)


def _gloss(mesh):
    """The file's metallic-roughness material (:class:`Gloss`), or None: none, or a relight
    result (its albedo is the relit asset's, written diffuse)."""
    if _result_albedo(mesh) is not None:
        return None
    return Gloss.from_material(getattr(getattr(mesh, "visual", None), "material", None))


def _material(mesh):
    """The file's trimesh material (PBR or simple), or None: none, or a relight result (its
    asset, if it wrote one, is read back by ``relight.result``)."""
    if _result_albedo(mesh) is not None:
        return None
    return getattr(getattr(mesh, "visual", None), "material", None)


def load_mesh(source, albedo=None, res=64, importing=None):
    """Load a mesh file (OBJ, PLY, STL, OFF, GLB/glTF, ...) or a demo object by name, check
    it and repair it.

    Parameters
    ----------
    source : str or path, a demo object's name or a mesh file (read by ``importing``).
    albedo : None, or R, G, B linear reflectance in [0, 1] for every vertex (default: the
        file's vertex colours or texture, else ``DEFAULT_ALBEDO``).
    res : int, the hemisphere resolution precompute will use (for the memory estimate).
    importing : :class:`~ar_relight.core.mesh_frame.MeshImport` or None (its defaults): how
        the file's coordinates become the table's frame (up axis, units, scale or fit, rested
        and centred), applied in float64 and reported in ``report["import"]``.

    Refused (:class:`InputError` naming the file, one line): a file cut short or indexing
    missing vertices (see the module's "Files"), NaN/Inf coordinates, coordinates stored too
    coarsely for the mesh's size (``QUANTUM_REL``), a size outside ``SIZE_RANGE_M``. A mesh
    far from its origin is recentred (``_recentre_offset``), in ``report["recentred_by_m"]``.
    Repairs, each counted in ``report`` and logged (INFO), with tolerances relative to the
    bounding-box diagonal: duplicate vertices merged (``MERGE_REL``), zero-area
    (``DEGENERATE_AREA_REL``) and duplicate faces dropped, unreferenced vertices dropped,
    inconsistent winding made consistent (and outward where the mesh is closed).
    Non-manifold edges are kept and counted. What the libraries warn about while loading is
    logged once (WARNING) on success, and part of the message of a refusal.
    """
    res = check_int(res, "res", 1)
    albedo = _check_albedo(albedo)
    importing = MeshImport() if importing is None else importing
    with _held_back() as notes:
        mesh, name, what, info, albedo = _open(source, albedo)
        prepared = _prepare(mesh, name, what, info, albedo, res, notes, importing)
    for note in dict.fromkeys(notes):
        log.warning("%s: %s", name, note)
    return prepared

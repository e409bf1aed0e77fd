"""Meshes for precompute: load (trimesh), repair, normals, albedo, and what was done to them.

Convention
----------
Output arrays: vertices (N, 3) float32 in the file's units (metres for the demo objects),
faces (M, 3) int32, counter-clockwise seen from outside; normals (N, 3) float32, unit,
area-weighted means of the adjacent faces' normals; albedo (N, 3) float32, linear RGB
diffuse reflectance in [0, 1].
"""

import hashlib
import logging
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ar_relight.core.errors import InputError

log = logging.getLogger(__name__)

DEFAULT_ALBEDO = (0.7, 0.7, 0.7)
# Faces whose area is below this fraction of the squared bounding-box diagonal are dropped.
DEGENERATE_AREA_REL = 1e-14


@dataclass
class PreparedMesh:
    """A mesh as every stage after loading sees it: cleaned, with normals and albedo.

    Attributes
    ----------
    name : str, the file's stem or the demo object's name (what messages and the cache
        file name use).
    vertices : (V, 3) float32, the mesh's own frame, the file's units (metres for the demo
        objects and for anything placed on the board; Z up, resting on z = 0).
    faces : (M, 3) int32 vertex indices, counter-clockwise seen from outside (made
        consistent and outward on closed meshes).
    normals : (V, 3) float32, unit, the area-weighted mean of the adjacent faces' normals,
        same frame as ``vertices``.
    albedo : (V, 3) float32, linear RGB diffuse reflectance in [0, 1].
    report : dict, what loading did (vertex and face counts, merged vertices, dropped
        faces, non-manifold edges, ``watertight``, the albedo's source), for logs and files.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    report: dict = field(default_factory=dict)

    @property
    def diagonal(self):
        return float(np.linalg.norm(np.ptp(self.vertices, axis=0)))

    def content_hash(self):
        """SHA-256 of the cleaned geometry and albedo (what the transfer depends on)."""
        h = hashlib.sha256()
        for a in (self.vertices, self.faces, self.normals, self.albedo):
            h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()


def _srgb_to_linear(c):
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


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


def _vertex_albedo(mesh, albedo):
    n = len(mesh.vertices)
    if albedo is not None:
        return np.broadcast_to(np.asarray(albedo, np.float32), (n, 3)).copy(), "given"
    visual = getattr(mesh, "visual", None)
    source = "vertex colours"
    try:
        if visual is not None and visual.kind == "texture":
            visual, source = visual.to_color(), "texture, sampled at the vertices"
        if visual is not None and visual.kind == "vertex":
            rgb = np.asarray(visual.vertex_colors)[:, :3] / 255.0
            return _srgb_to_linear(rgb).astype(np.float32), source
    except (AttributeError, ValueError, IndexError) as e:  # a texture trimesh cannot sample
        log.warning("cannot read the mesh's colours (%s); using a constant albedo", e)
    return np.tile(np.asarray(DEFAULT_ALBEDO, np.float32), (n, 1)), "constant"


def estimate_bytes(n_vertices, res):
    """Peak memory of precompute (bytes): dense visibility of one chunk per worker plus the
    worst case of the sparse result (every coefficient non-zero)."""
    return int(n_vertices * res * res * 6 + 2 * 256 * res * res * 16)


def check_memory(n_vertices, res, path):
    need = estimate_bytes(n_vertices, res)
    try:
        avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError):
        return need
    if need > 0.8 * avail:
        raise InputError(path, f"{n_vertices} vertices at {res}x{res} may need up to "
                               f"{need / 2**30:.1f} GiB, more than the {avail / 2**30:.1f} GiB "
                               "free; use a lower --res or --topk on a smaller mesh")
    return need


def load_mesh(source, albedo=None, res=64):
    """Load a mesh file (OBJ, PLY, STL, GLB/glTF, ...) or a demo object by name, and repair it.

    Repairs, each counted in ``report``: duplicate vertices merged, degenerate, zero-area and
    duplicate faces dropped, unreferenced (isolated) vertices dropped, inconsistent winding
    made consistent (and outward where the mesh is closed). Non-manifold edges are kept and
    counted.
    """
    import trimesh

    from ar_relight.objects import DEMO_OBJECTS, demo_object

    name = str(source)
    if name in DEMO_OBJECTS:
        demo = demo_object(name)
        mesh = trimesh.Trimesh(demo.vertices, demo.faces, process=False)
        albedo = demo.albedo if albedo is None else albedo
    else:
        path = Path(source)
        if not path.is_file():
            raise InputError(path, f"mesh file not found (nor a demo object: "
                                   f"{', '.join(DEMO_OBJECTS)})")
        try:
            mesh = trimesh.load(str(path), force="mesh", process=False)
        except Exception as e:  # trimesh raises many kinds for a bad file
            raise InputError(path, f"cannot read mesh ({type(e).__name__}: {e})") from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise InputError(path, "file holds no triangles")
        name = path.stem
    report = {"input_vertices": len(mesh.vertices), "input_faces": len(mesh.faces)}
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError(name, f"{int((~np.isfinite(mesh.vertices)).any(1).sum())} vertices "
                               "have NaN or Inf coordinates")
    check_memory(len(mesh.vertices), res, name)
    colours, albedo_source = _vertex_albedo(mesh, albedo)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.c_[
        np.clip(colours * 255, 0, 255).astype(np.uint8), np.full(len(colours), 255, np.uint8)])
    # Keep the linear albedo exactly: carry it as a vertex attribute through the repairs.
    mesh.vertex_attributes["albedo"] = colours

    v0 = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()
    isolated = v0 - len(mesh.vertices)
    n0 = len(mesh.vertices)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    report["merged_vertices"] = n0 - len(mesh.vertices)
    diag = float(np.linalg.norm(np.ptp(mesh.vertices, axis=0)))
    f0 = len(mesh.faces)
    keep = mesh.area_faces > DEGENERATE_AREA_REL * diag**2
    keep &= mesh.unique_faces() if hasattr(mesh, "unique_faces") else True
    mesh.update_faces(keep)
    report["dropped_faces"] = f0 - len(mesh.faces)
    if len(mesh.faces) == 0:
        raise InputError(name, "every face is degenerate (zero area)")
    v0 = len(mesh.vertices)
    mesh.remove_unreferenced_vertices()
    report["dropped_isolated_vertices"] = isolated + v0 - len(mesh.vertices)
    report["winding_consistent_before"] = bool(mesh.is_winding_consistent)
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_winding(mesh)
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
        report["inverted"] = True
    edges = mesh.edges_sorted
    _, counts = np.unique(edges, axis=0, return_counts=True)
    report["non_manifold_edges"] = int(np.count_nonzero(counts > 2))
    report["watertight"] = bool(mesh.is_watertight)
    report["albedo_source"] = albedo_source
    vertices = np.asarray(mesh.vertices, np.float32)
    faces = np.asarray(mesh.faces, np.int32)
    normals = area_weighted_normals(vertices, faces).astype(np.float32)
    alb = np.asarray(mesh.vertex_attributes.get("albedo", colours[: len(vertices)]), np.float32)
    report["vertices"], report["faces"] = len(vertices), len(faces)
    repaired = {k: v for k, v in report.items()
                if k in ("merged_vertices", "dropped_faces", "dropped_isolated_vertices")
                and v}
    if repaired or not report["winding_consistent_before"]:
        log.info("%s: repaired %s%s", name, repaired,
                 "" if report["winding_consistent_before"] else ", winding made consistent")
    return PreparedMesh(name, vertices, faces, normals, np.clip(alb, 0, 1), report)

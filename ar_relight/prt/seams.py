"""The repaired mesh's corners given back their UVs: repair welds a textured mesh at its UV
seams (its vertices merged by position) and drops, flips and reorders faces, so each repaired
face is found again among the faces as read, by its three welded vertices, and each of its
corners takes the UV that corner had.

The join is exact: a repaired vertex is the first of the vertices that round to its multiple
of the merge tolerance, so a vertex as read maps to the repaired one of the same key, and a
repaired face is a face as read whose corners map to its three vertices (in some order:
winding repairs flip faces, never make them).
"""

import numpy as np

from ar_relight.prt.texture import TexturedSurface, split_at_seams


def _vertex_map(before, after, tol):
    """For each vertex as read (V0, 3) float64, the index of the repaired vertex (V, 3) it
    was merged into, or -1 where repair dropped it."""
    keys = np.round(np.concatenate([before, after]) / tol).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    slot = np.full(inverse.max() + 1, -1, np.int64)
    slot[inverse[len(before):]] = np.arange(len(after))
    return slot[inverse[:len(before)]]


def corner_uvs(uv, faces_read, vertex_map, faces):
    """(F, 3, 2) UVs of the repaired ``faces`` (F, 3) corners, or None when a face has no
    counterpart as read; ``uv`` (V0, 2) of the vertices as read, ``faces_read`` (F0, 3) their
    faces, ``vertex_map`` (V0,) from :func:`_vertex_map`."""
    mapped = vertex_map[faces_read]
    keep = (mapped >= 0).all(axis=1)
    mapped, src = mapped[keep], faces_read[keep]
    if len(mapped) == 0:
        return None
    key_read, key = np.sort(mapped, axis=1), np.sort(np.asarray(faces, np.int64), axis=1)
    both = np.concatenate([key_read, key])
    _, inverse = np.unique(both, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    first = np.full(inverse.max() + 1, -1, np.int64)
    first[inverse[:len(key_read)][::-1]] = np.arange(len(key_read))[::-1]
    match = first[inverse[len(key_read):]]
    if (match < 0).any():
        return None
    m, s = mapped[match], src[match]  # (F, 3) welded and read indices of each match
    out = np.empty((len(faces), 3, 2))
    faces = np.asarray(faces, np.int64)
    for k in range(3):  # the corner of the match that is this corner's vertex
        at = np.argmax(m == faces[:, k:k + 1], axis=1)
        out[:, k] = uv[s[np.arange(len(faces)), at]]
    return out


def textured_surface(textured, before, mesh, tol, notes):
    """The :class:`TexturedSurface` of a repaired trimesh ``mesh`` whose vertices and faces
    as read were ``before`` ((V0, 3) float64, (F0, 3) int) with ``textured`` = (BaseColour,
    uv (V0, 2)); ``tol`` the merge tolerance (mesh units). None, with a note, when a face
    cannot be found again (its texture is then drawn per vertex)."""
    texture, uv = textured
    v_read, f_read = before
    after = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    uvs = corner_uvs(uv, np.asarray(f_read, np.int64), _vertex_map(v_read, after, tol), faces)
    if uvs is None:
        notes.append("its repaired faces do not all match faces as read: the texture is "
                     "drawn per vertex")
        return None
    vertex, render_uv, render_faces = split_at_seams(faces, uvs, len(after))
    return TexturedSurface(vertex, render_uv, render_faces, texture)

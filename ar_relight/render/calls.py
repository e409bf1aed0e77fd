"""The renderers' GL calls: a method run with its renderer's context current, and arrays
cast once for GL at that boundary."""

import functools

import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_array


def gl_method(method):
    """Run a method with the renderer's context current, and release it after.

    Several renderers may coexist and GL calls go to whichever context is current; and an
    EGL context can be current on one thread at a time, so a renderer built on one thread and
    used on another (the pipeline's video thread) needs it released between calls. Entering
    and leaving ``with ctx:`` does both. Not reentrant: glcontext keeps one saved context, so
    decorated methods never call each other.
    """

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if self._ctx is None:
            raise InputError("renderer", "used after release()")
        with self._ctx:
            return method(self, *args, **kwargs)

    return wrapper


def float_array(name, a, shape):
    """A C-contiguous float32 copy for GL, checked finite (cast once, at the boundary)."""
    a = check_array(name, a, shape, finite=True)
    return np.ascontiguousarray(a, np.float32)


def mesh_arrays(vertices, faces):
    """(vertices (V, 3) float32, faces (F, 3) int32 contiguous) of a mesh given to GL,
    checked: integer indices inside the vertices, neither empty."""
    vertices = float_array("vertices", vertices, (None, 3))
    faces = check_array("faces", faces, (None, 3))
    if faces.dtype.kind not in "iu":
        raise InputError("faces", f"expected integer vertex indices, got dtype {faces.dtype}")
    if len(vertices) == 0 or len(faces) == 0:
        raise InputError("mesh", f"empty mesh: {len(vertices)} vertices, {len(faces)} faces")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError("faces", f"indices must lie in [0, {len(vertices)}), got "
                                  f"[{faces.min()}, {faces.max()}]")
    return vertices, np.ascontiguousarray(faces, np.int32)

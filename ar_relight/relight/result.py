"""The per-vertex result file of ``ar-relight relight``: a stable, documented ``.npz``.

Format (``numpy.load(path, allow_pickle=False)`` reads it; nothing is pickled):

- ``vertices`` (N, 3) float32: the mesh after the loader's cleaning, in its order, mesh units
  (metres for the demo objects), world frame;
- ``normals`` (N, 3) float32: unit, area-weighted, the normals the shading used;
- ``radiance`` (N, 3) float32: outgoing radiance per vertex, scene-linear Rec.709 RGB, in the
  environment map's units, albedo included (``albedo / pi * irradiance`` with shadowing);
  not clipped (SH can ring below zero);
- ``albedo`` (N, 3) float32: the linear diffuse reflectance used;
- ``meta``: a JSON string (0-d unicode array): ``format`` ("ar-relight.relight"),
  ``version`` (1), the method and its settings, the environment map's path and size, timings.
"""

import io
import json

import numpy as np

from ar_relight.core.atomic import write_bytes
from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_array

FORMAT = "ar-relight.relight"
VERSION = 1


def write_result(path, vertices, normals, radiance, albedo, meta):
    """Write the result atomically; every array is checked to be (N, 3) float32."""
    n = len(vertices)
    arrays = {k: np.ascontiguousarray(check_array(k, a, (n, 3)), np.float32)
              for k, a in (("vertices", vertices), ("normals", normals),
                           ("radiance", radiance), ("albedo", albedo))}
    buf = io.BytesIO()
    np.savez(buf, **arrays, meta=np.array(json.dumps({"format": FORMAT, "version": VERSION,
                                                      **meta})))
    write_bytes(path, buf.getvalue())


def read_result(path):
    """(arrays dict, meta dict) of a result file; refuses a foreign or newer file."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise InputError(path, f"not a readable .npz result ({e})") from None
    try:
        meta = json.loads(str(arrays.pop("meta")))
    except (KeyError, ValueError):
        raise InputError(path, "has no 'meta' JSON: not an ar-relight result") from None
    if meta.get("format") != FORMAT or meta.get("version", 0) > VERSION:
        raise InputError(path, f"format {meta.get('format')!r} version "
                               f"{meta.get('version')!r}; expected {FORMAT!r} <= {VERSION}")
    return arrays, meta

"""Transfer files: one ``.npz`` per (mesh content, parameters), versioned and checksummed.

Written atomically, read with ``allow_pickle=False``; a truncated or tampered file fails its
checks and is recomputed, never trusted. The checksum only proves that the arrays are those
it was computed from: a file rewritten with its checksum recomputed is caught by the checks
of its contents (every value finite, sizes and indices consistent).
"""

import hashlib
import json
import logging
import os
import zipfile
from pathlib import Path

import numpy as np

from ar_relight.core.atomic import atomic_path, check_folder, npz_bytes
from ar_relight.prt.sparse import SparseTransfer

log = logging.getLogger(__name__)

FORMAT = "ar-relight.transfer"
FORMAT_VERSION = 2  # 2: visibility in frame(n, charts), charts stored in params
_ARRAYS = ("offsets", "index", "value", "open", "vertices", "faces", "normals", "albedo")
_FLOAT_ARRAYS = ("value", "vertices", "normals", "albedo")
CACHE_ENV = "AR_RELIGHT_CACHE"


def default_cache_dir():
    """The transfer cache folder: ``$AR_RELIGHT_CACHE``, else ``~/.cache/ar-relight``.

    Raises
    ------
    InputError
        Named the folder, its message naming ``AR_RELIGHT_CACHE``, when a file is in its
        place (or in the place of a folder above it). Whether it is writable is checked only
        when a transfer is to be written (:func:`check_cache_dir`): a read-only cache still
        serves the transfers it holds.
    """
    folder = Path(os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "ar-relight")
    return check_folder(folder, _cache_what(), writable=False)


def check_cache_dir(folder):
    """Refuse, before any work, a cache folder no transfer can be written into (read-only,
    not writable, a file in the way); returns it."""
    return check_folder(folder, _cache_what(), writable=True)


def _cache_what():
    """The cache folder as its messages name it: by the variable that chose it, if one did."""
    if os.environ.get(CACHE_ENV):
        return CACHE_ENV
    return f"the default transfer cache ({CACHE_ENV} chooses another)"


def cache_key(mesh, params):
    h = hashlib.sha256(f"{FORMAT}/{FORMAT_VERSION}".encode())
    h.update(mesh.content_hash().encode())
    h.update(json.dumps(params, sort_keys=True).encode())
    return h.hexdigest()


def _checksum(arrays):
    h = hashlib.sha256()
    for name in _ARRAYS:
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def save_transfer(path, transfer, mesh, params, key, stats):
    arrays = {"offsets": transfer.offsets, "index": transfer.index, "value": transfer.value,
              "open": transfer.open, "vertices": mesh.vertices, "faces": mesh.faces,
              "normals": mesh.normals, "albedo": mesh.albedo}
    meta = {"format": FORMAT, "version": FORMAT_VERSION, "key": key, "params": params,
            "mesh": mesh.name, "report": mesh.report, "stats": stats,
            "checksum": _checksum(arrays)}
    with atomic_path(path, "the transfer file") as tmp:
        tmp.write_bytes(npz_bytes(arrays, meta))


class TransferFileError(Exception):
    """A transfer file is unreadable, stale or fails its checksum."""


def load_transfer(path, key=None):
    """Read a transfer file; returns (SparseTransfer, arrays dict, meta dict).

    Raises
    ------
    TransferFileError
        When the file is truncated, of another format or version, made for other inputs
        (``key``), its checksum does not match, or its contents are unusable (a value or a
        mesh coordinate NaN or Inf, sizes or indices inconsistent).
    """
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise TransferFileError(f"{path}: unreadable ({e})") from None
    try:
        meta = json.loads(str(data.pop("meta")))
    except (KeyError, json.JSONDecodeError) as e:
        raise TransferFileError(f"{path}: no valid metadata ({e})") from None
    if meta.get("format") != FORMAT or meta.get("version") != FORMAT_VERSION:
        raise TransferFileError(f"{path}: format {meta.get('format')!r} version "
                                f"{meta.get('version')!r}, expected {FORMAT!r} {FORMAT_VERSION}")
    if key is not None and meta.get("key") != key:
        raise TransferFileError(f"{path}: made for other inputs (key {meta.get('key')!r:.20})")
    missing = [n for n in _ARRAYS if n not in data]
    if missing:
        raise TransferFileError(f"{path}: arrays missing: {missing}")
    if _checksum(data) != meta.get("checksum"):
        raise TransferFileError(f"{path}: checksum mismatch (damaged or edited)")
    try:
        res, charts = int(meta["params"]["res"]), int(meta["params"]["charts"])
    except (KeyError, TypeError, ValueError) as e:
        raise TransferFileError(f"{path}: no valid parameters in its metadata ({e!r})") from None
    problem = _contents_problem(data, res)
    if problem is not None:
        raise TransferFileError(f"{path}: {problem}")
    t = SparseTransfer(res, data["offsets"], data["index"], data["value"], data["open"], charts)
    return t, data, meta


def _contents_problem(a, res):
    """What makes a transfer file's arrays unusable, or None. One pass over each array.

    ``a``: the arrays of ``_ARRAYS``; ``res``: the hemisphere map's resolution. Checked:
    shapes agree with the vertex count V (vertices, normals, albedo (V, 3); open (V,);
    offsets (V+1,)), the floating-point arrays hold only finite values, the CSR offsets
    index the coefficients, coefficient positions lie in the res x res map, faces index
    vertices."""
    n = len(a["vertices"]) if a["vertices"].ndim else 0
    shapes = {"vertices": (n, 3), "normals": (n, 3), "albedo": (n, 3), "open": (n,),
              "offsets": (n + 1,)}
    for name, shape in shapes.items():
        if a[name].shape != shape:
            return f"{name} has shape {a[name].shape}, expected {shape}"
    for name in _FLOAT_ARRAYS:
        x = a[name]
        if x.dtype.kind != "f":
            return f"{name} is {x.dtype}, expected floating point"
        bad = x.size - int(np.count_nonzero(np.isfinite(x)))
        if bad:
            return f"{bad} of {x.size} {name} entries are NaN or Inf"
    off, index, faces = a["offsets"], a["index"], a["faces"]
    if off.dtype.kind not in "iu" or off[0] != 0 or off[-1] != len(index) \
            or len(index) != len(a["value"]) or np.any(np.diff(off) < 0):
        return "its offsets do not index its coefficients"
    if index.size and int(index.max()) >= res * res:
        return f"coefficient position {int(index.max())} outside the {res}x{res} map"
    if faces.ndim != 2 or faces.shape[1:] != (3,) or faces.dtype.kind not in "iu" or (
            faces.size and (int(faces.min()) < 0 or int(faces.max()) >= n)):
        return f"faces ({faces.shape} {faces.dtype}) do not index its {n} vertices"
    return None


# Interreflection maps (prt.bounce): their own format, the same checksum and atomic write.
BOUNCE_FORMAT = "ar-relight.bounce"
BOUNCE_FORMAT_VERSION = 1


def _arrays_checksum(arrays):
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode() + str(a.dtype).encode() + str(a.shape).encode() + a.tobytes())
    return h.hexdigest()


def save_bounce(path, arrays, params, key, stats):
    """Write interreflection maps (name -> array) atomically with their checksum."""
    meta = {"format": BOUNCE_FORMAT, "version": BOUNCE_FORMAT_VERSION, "key": key,
            "params": params, "stats": stats, "checksum": _arrays_checksum(arrays)}
    with atomic_path(path, "the interreflection maps file") as tmp:
        tmp.write_bytes(npz_bytes(arrays, meta))


def load_bounce(path, key=None):
    """Read interreflection maps: (arrays dict, meta dict).

    Raises
    ------
    TransferFileError
        Unreadable, another format or version, made for other inputs (``key``), or its
        checksum does not match (the maps' structure is checked by ``prt.bounce``).
    """
    try:
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        meta = json.loads(str(data.pop("meta")))
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as e:
        raise TransferFileError(f"{path}: unreadable ({e})") from None
    if not isinstance(meta, dict) or meta.get("format") != BOUNCE_FORMAT or \
            meta.get("version") != BOUNCE_FORMAT_VERSION:
        raise TransferFileError(f"{path}: not {BOUNCE_FORMAT} version {BOUNCE_FORMAT_VERSION}")
    if key is not None and meta.get("key") != key:
        raise TransferFileError(f"{path}: made for other inputs (key {meta.get('key')!r:.20})")
    if _arrays_checksum(data) != meta.get("checksum"):
        raise TransferFileError(f"{path}: checksum mismatch (damaged or edited)")
    if "far" not in data or not isinstance(meta.get("params"), dict) or \
            "rays" not in meta["params"]:
        raise TransferFileError(f"{path}: arrays or parameters missing")
    return data, meta

"""Transfer files: one ``.npz`` per (mesh content, parameters), versioned and checksummed.

Written atomically, read with ``allow_pickle=False``; a truncated or tampered file fails its
checks and is recomputed, never trusted.
"""

import hashlib
import json
import logging
import os
import zipfile
from pathlib import Path

import numpy as np

from ar_relight.core.atomic import atomic_path
from ar_relight.prt.sparse import SparseTransfer

log = logging.getLogger(__name__)

FORMAT = "ar-relight.transfer"
FORMAT_VERSION = 2  # 2: visibility in frame(n, charts), charts stored in params
_ARRAYS = ("offsets", "index", "value", "open", "vertices", "faces", "normals", "albedo")


def default_cache_dir():
    return Path(os.environ.get("AR_RELIGHT_CACHE", Path.home() / ".cache" / "ar-relight"))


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
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, meta=np.array(json.dumps(meta)), **arrays)


class TransferFileError(Exception):
    """A transfer file is unreadable, stale or fails its checksum."""


def load_transfer(path, key=None):
    """Read a transfer file; returns (SparseTransfer, arrays dict, meta dict).

    Raises
    ------
    TransferFileError
        When the file is truncated, of another format or version, made for other inputs
        (``key``), or its checksum does not match.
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
    t = SparseTransfer(int(meta["params"]["res"]), data["offsets"], data["index"],
                       data["value"], data["open"], int(meta["params"]["charts"]))
    return t, data, meta

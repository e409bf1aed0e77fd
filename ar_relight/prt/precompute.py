"""Precompute: per-vertex visibility → 2D Haar → sparse coefficients, over a process pool or
a Dask cluster, cached on disk.

Where the transfer goes is checked before any ray is cast (a folder in its place, a read-only
cache: one line, not a traceback after the work); an interrupted run (Ctrl-C, SIGTERM) stops
its workers and leaves no temporary in the cache, whose stale ones it sweeps.
"""

import contextlib
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from ar_relight.core.atomic import check_target, sweep_stale
from ar_relight.core.cpus import usable_cpus
from ar_relight.core.errors import ParameterError
from ar_relight.core.frame import CHARTS, check_charts
from ar_relight.core.hemisphere import check_resolution
from ar_relight.core.pool import map_with_state
from ar_relight.core.progress import progress
from ar_relight.core.validate import check_int
from ar_relight.prt.cache import (
    TransferFileError,
    cache_key,
    check_cache_dir,
    default_cache_dir,
    load_transfer,
    save_transfer,
)
from ar_relight.prt.sparse import assemble, sparsify
from ar_relight.prt.visibility import (
    ORIGIN_OFFSET_REL,
    EmbreeScene,
    origin_offset,
    visibility,
)

log = logging.getLogger(__name__)

CHUNK_VERTICES = 64  # 64 x 4096 rays per Embree call: large enough to amortise the call

# Per-process Embree scenes, keyed by mesh content hash (each process builds its own: an
# Embree scene cannot cross a process boundary). Built at a process's first chunk and kept
# for the next, in local and Dask workers alike (Dask has no pool initializer to build it).
_SCENES = {}


def _scene(key, vertices, faces):
    if key not in _SCENES:
        _SCENES.clear()
        _SCENES[key] = EmbreeScene(vertices, faces)
    return _SCENES[key]


def _chunk_task(args):
    key, vertices, faces, chunk_v, chunk_n, res, offset, topk, charts = args
    vis = visibility(_scene(key, vertices, faces), chunk_v, chunk_n, res, offset, charts)
    return sparsify(vis, topk)


def _pool_mesh(key, vertices, faces):
    """A local process's state: the mesh, sent once per process instead of with each chunk."""
    return key, vertices, faces


def _pool_task(mesh, args):
    return _chunk_task((*mesh, *args))


def vertex_chunks(n):
    """Index arrays of consecutive chunks of ``CHUNK_VERTICES`` vertices covering 0..n-1."""
    return [np.arange(i, min(i + CHUNK_VERTICES, n)) for i in range(0, n, CHUNK_VERTICES)]


def _transfer_path(out, name, key):
    """The file a transfer is read from and written to: ``out``, else the cache's file for
    this content and these parameters (the cache's stale temporaries swept first)."""
    if out is not None:
        return Path(out)
    folder = default_cache_dir()
    sweep_stale(folder)
    return folder / f"{name}-{key[:16]}.npz"


@dataclass
class PrecomputeResult:
    transfer: object
    mesh: object
    stats: dict
    path: object
    from_cache: bool


def _run_local(mesh, key, chunks, res, offset, topk, charts, workers):
    tasks = [(mesh.vertices[c], mesh.normals[c], res, offset, topk, charts) for c in chunks]
    results = map_with_state(_pool_task, tasks, _pool_mesh, (key, mesh.vertices, mesh.faces),
                             workers)
    with contextlib.closing(results):  # an interrupt in the progress bar stops the pool too
        return list(progress(results, desc="visibility", total=len(tasks), unit="chunk"))


def _run_dask(mesh, key, chunks, res, offset, topk, charts, scheduler):
    try:
        from distributed import Client
    except ImportError:
        raise ParameterError("scheduler", "needs Dask distributed: pip install "
                                          "'ar-relight[cluster]'") from None
    client = scheduler if hasattr(scheduler, "map") else Client(scheduler, timeout="20s")
    try:
        v, f = client.scatter([mesh.vertices, mesh.faces], broadcast=True)
        futures = [client.submit(_chunk_task, (key, v, f, mesh.vertices[c], mesh.normals[c],
                                               res, offset, topk, charts), pure=False)
                   for c in chunks]
        try:
            return client.gather(futures)
        except BaseException:  # an interrupt: the cluster stops this run's chunks too
            client.cancel(futures)
            raise
    finally:
        if client is not scheduler:
            client.close()


def precompute(mesh, res=64, topk=None, out=None, use_cache=True, workers=None,
               scheduler=None, charts=CHARTS):
    """Visibility transfer of a :class:`~ar_relight.prt.mesh.PreparedMesh`.

    Parameters
    ----------
    res : hemisphere map resolution (power of two).
    topk : keep only the k largest coefficients per vertex (None: every non-zero one).
    out : transfer file to write (default: the cache folder, named by content hash).
    use_cache : reuse a valid file at ``out`` made for the same inputs.
    workers : local processes (default: all cores).
    scheduler : Dask scheduler address (``tcp://host:port``) or a ``distributed.Client``.
    charts : the ``frame(n, charts)`` the visibility is expressed in (``core.frame``); the
        lighting must use the same, which the transfer records.

    Raises
    ------
    InputError
        Before any ray is cast, when the transfer cannot be written where it goes (a folder
        in its place, a file for its folder, a read-only folder, the cache folder
        ``$AR_RELIGHT_CACHE`` a file or not writable); while writing, when the disk is full.
    """
    res = check_resolution(res)
    topk = check_int(topk, "topk", 1, res * res, allow_none=True)
    charts = check_charts(charts)
    params = {"res": res, "topk": topk, "origin_offset_rel": ORIGIN_OFFSET_REL,
              "charts": charts}
    key = cache_key(mesh, params)
    path = _transfer_path(out, mesh.name, key)
    if use_cache and path.is_file():
        try:
            transfer, _, meta = load_transfer(path, key)
            log.info("transfer from cache %s", path)
            return PrecomputeResult(transfer, mesh, meta["stats"], path, True)
        except TransferFileError as e:
            log.warning("%s; recomputing", e)
    if out is None:
        check_cache_dir(path.parent)
    check_target(path, "the transfer file")  # before the work, not after it

    t0 = time.perf_counter()
    n = len(mesh.vertices)
    stats = {"vertices": n, "faces": len(mesh.faces), "res": res, "topk": topk}
    convex = mesh.report.get("watertight", False) and trimesh.Trimesh(
        mesh.vertices, mesh.faces, process=False).is_convex
    if convex:
        log.info("%s is convex: every hemisphere is open, no rays cast", mesh.name)
        parts = [(np.zeros(n, np.int64), np.zeros(0, np.uint16), np.zeros(0, np.float32),
                  np.ones(n, bool))]
        stats.update(rays=0, skipped="convex mesh: no rays needed")
    else:
        offset = origin_offset(mesh.vertices)
        chunks = vertex_chunks(n)
        if scheduler is not None:
            parts = _run_dask(mesh, key, chunks, res, offset, topk, charts, scheduler)
            stats["backend"] = "dask"
        else:
            workers = workers or usable_cpus()
            parts = _run_local(mesh, key, chunks, res, offset, topk, charts,
                               min(workers, len(chunks)))
            stats["backend"] = f"local x{workers}"
        stats["rays"] = n * res * res
        stats["origin_offset"] = offset
    transfer = assemble(parts, res, charts)
    seconds = time.perf_counter() - t0
    stats.update(seconds=seconds, rays_per_s=stats["rays"] / seconds if seconds else 0.0,
                 open_vertices=int(transfer.open.sum()), coefficients=len(transfer.value),
                 bytes=int(transfer.nbytes), bytes_per_vertex=transfer.nbytes / max(n, 1))
    save_transfer(path, transfer, mesh, params, key, stats)
    return PrecomputeResult(transfer, mesh, stats, path, False)

"""Process pools whose workers start clean, and tasks that share per-process state.

Embree runs on oneTBB, and a process forked after any Embree call inherits TBB's locks in
whatever state they were in: a worker can hang forever at its first Embree call (observed
inside TBB within a hundred runs). Workers therefore come from a ``forkserver``: a server
process started fresh, with the modules that do the work preloaded (≈ 0.5 s to start; each
worker then starts with numpy and the task's module imported), forks each worker, so none
inherits the caller's threads. The server never runs Embree, so its forks are clean.
``ProcessPoolExecutor`` raises in the caller if a worker dies instead of waiting for it
forever. Callers' scripts need the usual ``if __name__ == "__main__":`` guard.

Per-process state (an Embree scene, the mesh arrays a task reads) cannot cross a process
boundary, or is too large to send with every task: :func:`map_with_state` builds it once per
worker process, by the pool's initializer, and hands it to every task that process runs.
"""

import functools
import multiprocessing
from concurrent.futures import ProcessPoolExecutor

# This worker process's state, set once by the pool initializer `_init_state`; never used in
# the calling process, whose in-process runs keep their state in a local.
_STATE = None


def clean_pool(workers, initializer=None, initargs=(), preload=()):
    """A ``ProcessPoolExecutor`` of ``workers`` processes forked from a clean server, with
    the modules named in ``preload`` already imported there. A worker that dies raises in
    the caller instead of hanging it.

    The server is started once per process, by its first pool: a later pool's ``preload``
    does not reach it, and its workers import their task's module themselves."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))
    return ProcessPoolExecutor(workers, mp_context=ctx, initializer=initializer,
                               initargs=initargs)


def _init_state(build, args):
    """Pool initializer: build this worker process's state."""
    global _STATE
    _STATE = build(*args)


def _call_with_state(task, item):
    return task(_STATE, item)


def map_with_state(task, items, build, args=(), workers=1, preload=None):
    """``task(state, item)`` for each of ``items``, in order, where ``state = build(*args)``
    is built once per process.

    With ``workers <= 1`` everything runs in this process (one ``build``, freed when the
    iterator is exhausted). Otherwise on a :func:`clean_pool` of ``workers`` processes whose
    initializer runs ``build``; ``task``, ``build``, ``args`` and the items must pickle
    (module-level functions, arrays), and ``args`` is sent once to each process.

    Parameters
    ----------
    task : callable ``(state, item) -> result``, defined at module level.
    items : iterable of task arguments.
    build : callable ``(*args) -> state``, defined at module level.
    preload : modules the fork server imports (default: ``task``'s module).

    Returns
    -------
    iterator of the results, in the order of ``items``: consume it fully (the pool is shut
    down when it is exhausted).
    """
    if workers <= 1:
        state = build(*args)
        for item in items:
            yield task(state, item)
        return
    preload = [task.__module__] if preload is None else preload
    with clean_pool(workers, _init_state, (build, args), preload) as pool:
        yield from pool.map(functools.partial(_call_with_state, task), items)

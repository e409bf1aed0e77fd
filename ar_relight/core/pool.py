"""Process pools whose workers start clean, and tasks that share per-process state.

Embree runs on oneTBB, and a process forked after any Embree call inherits TBB's locks in
whatever state they were in: a worker can hang forever at its first Embree call (observed
inside TBB within a hundred runs). Workers therefore come from a ``forkserver``: a server
process started fresh, with the modules that do the work preloaded (≈ 0.5 s to start; each
worker then starts with numpy and the task's module imported), forks each worker, so none
inherits the caller's threads. The server never runs Embree, so its forks are clean.
``ProcessPoolExecutor`` raises in the caller if a worker dies instead of waiting for it
forever. Callers' scripts need the usual ``if __name__ == "__main__":`` guard.

No worker outlives the caller's work: on any exception (Ctrl-C and SIGTERM, which the CLI
turns into ``KeyboardInterrupt``, included) the tasks not started are cancelled, each worker
finishes the one it runs (a chunk: a fraction of a second) and exits, and one still running
after ``GRACE_S`` is killed; all are joined. Not killed at once: a worker killed while it
writes its result leaves half a message in the result pipe, on which the pool's manager
thread then waits forever, and the interpreter with it at exit (seen once in seven SIGTERMs).
Workers ignore SIGINT and SIGTERM (a terminal's Ctrl-C and
``timeout`` signal the whole process group; the caller stops them, and their tracebacks
would only bury its one line), and end themselves when the caller has gone, killed or not:
each holds the fork server's and the resource tracker's pipes open, so nothing else would
end them, nor those two.

Per-process state (an Embree scene, the mesh arrays a task reads) cannot cross a process
boundary, or is too large to send with every task: :func:`map_with_state` builds it once per
worker process, by the pool's initializer, and hands it to every task that process runs.
"""

import functools
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor

log = logging.getLogger(__name__)

GRACE_S = 3.0  # how long a stopped pool's workers may take to finish the task they run
JOIN_S = 2.0  # how long a killed worker (or the pool's manager thread) may take to end

# This worker process's state, set once by the pool initializer `_init_state`; never used in
# the calling process, whose in-process runs keep their state in a local.
_STATE = None


def clean_pool(workers, initializer=None, initargs=(), preload=()):
    """A ``ProcessPoolExecutor`` of ``workers`` processes forked from a clean server, with
    the modules named in ``preload`` already imported there. A worker that dies raises in
    the caller instead of hanging it.

    The server is started once per process, by its first pool: a later pool's ``preload``
    does not reach it, and its workers import their task's module themselves. Stop the pool
    with :func:`stop_pool` on an error, not ``shutdown``, which waits for running tasks."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))
    return ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                               initargs=(initializer, initargs))


def _init_worker(initializer, initargs):
    """A worker's first act: leave stopping to the caller (see the module), then the pool's
    own initializer."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    parent = multiprocessing.parent_process()
    if parent is not None:
        threading.Thread(target=_exit_with, args=(parent.sentinel,), name="parent-watch",
                         daemon=True).start()
    if initializer is not None:
        initializer(*initargs)


def _exit_with(sentinel):
    """A worker's thread: end the worker once the caller has exited (the pipe end the caller
    keeps open for this worker, ``sentinel``, then reads as closed)."""
    multiprocessing.connection.wait([sentinel])
    os._exit(1)


def stop_pool(pool):
    """Stop ``pool``: cancel the tasks not started, let each worker finish the one it runs
    (``GRACE_S`` at most, then it is killed) and join the workers and the pool's manager
    thread. Safe on a pool already shut down."""
    # ProcessPoolExecutor has no public handle on its workers before Python 3.14.
    workers = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)  # the manager then ends the workers
    _join_all(workers, GRACE_S)
    late = [p for p in workers if p.exitcode is None]
    for p in late:
        log.warning("pool worker %d still running after %.0f s: killed", p.pid, GRACE_S)
        p.kill()  # SIGKILL: they ignore SIGTERM
    _join_all(late, JOIN_S)
    if manager is not None:
        manager.join(JOIN_S)


def _join_all(processes, timeout_s):
    """Join ``processes`` within ``timeout_s`` in all."""
    end = time.monotonic() + timeout_s
    for p in processes:
        p.join(max(0.0, end - time.monotonic()))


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
    down when it is exhausted), or close it (``contextlib.closing``): an exception here or a
    closed iterator stops the pool at once (:func:`stop_pool`).
    """
    if workers <= 1:
        state = build(*args)
        for item in items:
            yield task(state, item)
        return
    preload = [task.__module__] if preload is None else preload
    pool = clean_pool(workers, _init_state, (build, args), preload)
    try:
        yield from pool.map(functools.partial(_call_with_state, task), items)
    except BaseException:  # Ctrl-C, SIGTERM, a failed task, the caller closing the iterator
        stop_pool(pool)
        raise
    pool.shutdown(wait=True)

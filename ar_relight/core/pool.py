"""Process pools whose workers start clean.

Embree runs on oneTBB, and a process forked after any Embree call inherits TBB's locks in
whatever state they were in: a worker can hang forever (observed inside TBB within a hundred
runs). Workers therefore come from a ``forkserver``: a server process started fresh, with the
modules that do the work preloaded, forks each worker, so none inherits the caller's threads.
Callers' scripts need the usual ``if __name__ == "__main__":`` guard.
"""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor


def clean_pool(workers, initializer=None, initargs=(), preload=()):
    """A ``ProcessPoolExecutor`` of ``workers`` processes forked from a clean server, with
    the modules named in ``preload`` already imported there. A worker that dies raises in
    the caller instead of hanging it."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(list(preload))
    return ProcessPoolExecutor(workers, mp_context=ctx, initializer=initializer,
                               initargs=initargs)

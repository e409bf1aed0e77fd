"""How the pipeline's threads share the cores: scheduling priorities and BLAS's own threads.

The lighting worker runs at the default priority (nice 0): the light has to follow fast. The
video loop only has to keep up (:data:`VIDEO_NICE`), and a probe camera's thread yields to
both (:data:`PROBE_NICE`).
"""

import contextlib
import os
import threading

# Scheduling priority of the video loop relative to the lighting worker (replay and live).
VIDEO_NICE = 5
# The probe thread yields to the video loop (nice 5) and to the lighting worker (nice 0).
PROBE_NICE = 10


def one_blas_thread():
    """A context in which OpenBLAS (NumPy's and OpenCV's) runs on the calling thread only.

    The pipeline's threads already fill the cores; BLAS's own helper threads, which spin while
    waiting for work, then only take CPU from the video loop and the lighting worker.
    Measured by ``bench live`` on 2 cores: frame p95 71.6 → 60.5 ms, lighting change median
    301 → 231 ms.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(1, user_api="blas")


def lower_priority(nice=VIDEO_NICE):
    """Lower the calling thread's scheduling priority (Linux: per thread), where allowed."""
    with contextlib.suppress(OSError, AttributeError):  # not everywhere
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)

"""How many CPU cores this process may use: the one count every worker pool and warning reads.

``os.cpu_count()`` is the machine's cores. A process pinned to fewer (``taskset``, a job
scheduler's affinity) or given a share of them by its container (cgroup v2 ``cpu.max``, as
``docker --cpus`` sets) can run only that many threads at once, and a pool sized by the
machine's count then competes with itself. :func:`usable_cpus` is the smaller of the affinity
and the quota (rounded up: 1.5 cores run two threads, slower), at least 1.

Example
-------
>>> usable_cpus() >= 1
True
"""

import math
import os
from pathlib import Path

# cgroup v2's limit of this process's group: "QUOTA PERIOD" in microseconds, or "max PERIOD".
CGROUP_CPU_MAX = Path("/sys/fs/cgroup/cpu.max")


def _affinity():
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def cgroup_quota(text):
    """Cores allowed by a ``cpu.max`` line (e.g. ``"150000 100000"`` → 2), None for ``max``
    or a line that does not parse."""
    parts = text.split()
    if len(parts) != 2 or parts[0] == "max":
        return None
    try:
        quota, period = float(parts[0]), float(parts[1])
    except ValueError:
        return None
    return max(1, math.ceil(quota / period)) if quota > 0 and period > 0 else None


def usable_cpus():
    """Cores this process can run on at once (see the module), >= 1."""
    n = _affinity()
    try:
        quota = cgroup_quota(CGROUP_CPU_MAX.read_text())
    except OSError:
        quota = None
    return max(1, min(n, quota) if quota is not None else n)


def one_core_note(cpus=None):
    """The line a session says on a machine with one usable core, or None with more."""
    cpus = usable_cpus() if cpus is None else cpus
    if cpus > 1:
        return None
    return ("one CPU core usable (affinity or container quota): the lighting's rebuild and "
            "the video loop share it, so frames and changes of light come slower")

"""How much memory this process may still use, and the refusal of a plan that needs more.

Convention
----------
Available = the kernel's estimate of what can be allocated without swapping (``MemAvailable``
of ``/proc/meminfo``: free plus reclaimable cache; the free pages where it is missing), or
less where a cgroup (v2) limits the process (its ``memory.max`` less ``memory.current``).
Unknown (no such files, no ``sysconf``) is not a refusal. A stage plans to use at most
:data:`MEMORY_SHARE` of it (the rest is the interpreter, the libraries and what the estimates
leave out), estimates its need from its settings before allocating anything, and refuses with
:func:`refuse_if_too_big`: the message says what needs how much, and how much is available.
"""

import os

from ar_relight.core.errors import ParameterError

#: Share of the available memory a stage may plan to use.
MEMORY_SHARE = 0.8


def _meminfo_available():
    """MemAvailable in bytes, the free pages where the kernel does not say, or None."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _cgroup_room():
    """What the process's cgroup (v2) still allows, in bytes (>= 0), or None without a limit."""
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            limit = f.read().strip()
        with open("/sys/fs/cgroup/memory.current") as f:
            used = int(f.read())
        return None if limit == "max" else max(int(limit) - used, 0)
    except (OSError, ValueError):
        return None


def available_bytes():
    """Bytes this process can still allocate (see the module's convention), or None when
    unknown."""
    known = [v for v in (_meminfo_available(), _cgroup_room()) if v is not None]
    return min(known) if known else None


def gib(n):
    """``n`` bytes as text in GiB, one decimal: ``'1,234.5 GiB'``."""
    return f"{n / 2**30:,.1f} GiB"


def fits(needed_bytes, available=None, share=MEMORY_SHARE):
    """Whether ``needed_bytes`` is within ``share`` of ``available`` (default: measured now);
    True when the available memory is unknown."""
    available = available_bytes() if available is None else available
    return available is None or needed_bytes <= share * available


def refuse_if_too_big(needed_bytes, what, detail, advice=None, share=MEMORY_SHARE,
                      error=ParameterError, available=None):
    """Raise ``error(what, ...)`` when ``needed_bytes`` exceeds ``share`` of the available
    memory (``available`` bytes if given, else measured now); returns ``needed_bytes``.

    ``detail`` says what needs how much (the caller writes the need with :func:`gib`); the
    message adds ``, more than 80% of the X GiB available`` and ``; advice``. ``what`` is the
    parameter (``ParameterError``) or file (``InputError``) to name.
    """
    available = available_bytes() if available is None else available
    if available is None or fits(needed_bytes, available, share):
        return needed_bytes
    text = f"{detail}, more than {share:.0%} of the {gib(available)} available"
    raise error(what, f"{text}; {advice}" if advice else text)

"""Progress bars on a terminal, silence elsewhere (CI logs, pipes)."""

import sys


def progress(iterable=None, desc=None, total=None, unit="it"):
    """A tqdm bar on stderr when it is a terminal; the bare iterable otherwise."""
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, total=total, unit=unit, leave=False,
                disable=not sys.stderr.isatty(), dynamic_ncols=True)

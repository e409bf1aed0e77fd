"""Where the package's compiled numba kernels are cached: the user's cache, not the package.

numba's default for ``cache=True`` is the ``__pycache__`` beside the source, inside the
installed package (read-only for most users, shared by every user where it is not). This
module registers a cache locator, before any kernel is decorated, that puts every function
of the ``ar_relight`` package under the user's cache folder instead. The locator is chosen
when a kernel is decorated, so every stage takes numba from :func:`numba` (no other module
of the package imports numba itself: a test reads the source for it), and only where a
kernel is first needed: importing the package does not import numba.

Convention
----------
``$AR_RELIGHT_CACHE/numba`` or ``~/.cache/ar-relight/numba`` (the folder of the transfer
cache, ``prt.cache``), one sub-folder per source folder, named as numba names them (the
folder's name and a hash of its path, so two checkouts never share an index). A user's
``NUMBA_CACHE_DIR`` still wins (numba's own locator is asked first). When the folder cannot be
written, numba's own locators are used. numba writes each file to a temporary name and
renames it, so an interrupted run leaves no partial entry under the final name.

A cached kernel is found again only if its index key is the same in the next process: the
key hashes the function's closure, and a closure holding another jitted function (whose
pickle carries a fresh id each time) is a new key in every process, a new entry on every
run. Kernels that call each other are therefore module-level functions (of a module imported
when they are first needed), calling each other as globals; a kernel made inside a function
calls no other kernel.
"""

import os
from functools import cache
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parents[1]  # .../ar_relight
CACHE_ENV = "AR_RELIGHT_CACHE"  # the same variable as the transfer cache's


def cache_root():
    """The numba cache folder of this package (see the module's convention)."""
    base = os.environ.get(CACHE_ENV) or Path.home() / ".cache" / "ar-relight"
    return Path(base) / "numba"


def _in_package(py_file):
    try:
        Path(py_file).resolve().relative_to(PACKAGE_ROOT)
    except (ValueError, OSError):
        return False
    return True


@cache
def numba():
    """The numba module, with the package's cache locator registered (once per process)."""
    import numba
    from numba.core import caching

    class PackageCacheLocator(caching._SourceFileBackedLocatorMixin, caching._CacheLocator):
        """numba's locator for the package's own source files, in :func:`cache_root`."""

        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(cache_root() / self.get_suitable_cache_subpath(py_file))

        def get_cache_path(self):
            return self._cache_path

        @classmethod
        def from_function(cls, py_func, py_file):
            if not _in_package(py_file):
                return None
            return super().from_function(py_func, py_file)  # None where it is not writable

    classes = caching.CacheImpl._locator_classes
    if not any(c.__name__ == PackageCacheLocator.__name__ for c in classes):
        # After numba's NUMBA_CACHE_DIR locator, before its in-tree one.
        user = caching.UserProvidedCacheLocator
        classes.insert(classes.index(user) + 1 if user in classes else 0, PackageCacheLocator)
    return numba

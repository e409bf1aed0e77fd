"""ar-relight: virtual objects lit by the captured light of the real room.

Importing the package has no side effects: it pulls in neither OpenGL, a window, Embree nor
Mitsuba. Stages are imported from their own subpackages (``ar_relight.core``,
``ar_relight.world``, ``ar_relight.tracking``, ...).
"""

__version__ = "0.1.0"

__all__ = ["__version__"]

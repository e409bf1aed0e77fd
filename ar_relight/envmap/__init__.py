"""The environment-map stage: read and check captured maps, resample them, preview them, and
decide whether the light changed enough to relight, and move a map from where the probe
stood to where the object stands.

Every map is (H, 2H, 3) float32, scene-linear Rec.709 RGB, equirectangular in the world frame
(Z up), as ``docs/ARCHITECTURE.md`` fixes. This stage imports only :mod:`ar_relight.core`;
importing it pulls in neither OpenGL, Embree nor Mitsuba (colour-science is imported inside
:func:`tonemap`).
"""

from ar_relight.envmap.io import (
    ACCEPTED_SUFFIXES,
    check_envmap_path,
    read_envmap,
    repair_envmap,
    write_envmap,
)
from ar_relight.envmap.monitor import LightChange, LightMonitor, fibonacci_normals, irradiance
from ar_relight.envmap.parallax import ROOM_RADIUS, Parallax, parallax_for
from ar_relight.envmap.preview import tonemap, write_preview
from ar_relight.envmap.resample import downsample_area

__all__ = [
    "ACCEPTED_SUFFIXES",
    "ROOM_RADIUS",
    "LightChange",
    "LightMonitor",
    "Parallax",
    "check_envmap_path",
    "downsample_area",
    "fibonacci_normals",
    "irradiance",
    "parallax_for",
    "read_envmap",
    "repair_envmap",
    "tonemap",
    "write_envmap",
    "write_preview",
]

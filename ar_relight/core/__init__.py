"""Shared core: conventions, validation, file I/O. Every stage may import from here."""

from ar_relight.core.errors import ArRelightError, InputError, ShapeError
from ar_relight.core.frame import frame
from ar_relight.core.haar import haar2d, ihaar2d
from ar_relight.core.hemisphere import texel_directions, texel_solid_angles
from ar_relight.core.validate import check_array

__all__ = ["ArRelightError", "InputError", "ShapeError", "check_array", "frame", "haar2d",
           "ihaar2d",
           "texel_directions", "texel_solid_angles"]

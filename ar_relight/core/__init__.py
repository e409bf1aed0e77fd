"""Shared core: conventions, validation, file I/O. Every stage may import from here."""

from ar_relight.core.errors import ArRelightError, InputError, ParameterError, ShapeError
from ar_relight.core.frame import frame
from ar_relight.core.haar import haar2d, ihaar2d
from ar_relight.core.hemisphere import texel_directions, texel_solid_angles
from ar_relight.core.validate import check_array, check_int, check_number

__all__ = ["ArRelightError", "InputError", "ParameterError", "ShapeError", "check_array",
           "check_int", "check_number", "frame", "haar2d", "ihaar2d", "texel_directions",
           "texel_solid_angles"]

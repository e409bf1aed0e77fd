"""Shared core: conventions, validation, file I/O. Every stage may import from here."""

from ar_relight.core.errors import ArRelightError, InputError, ShapeError
from ar_relight.core.validate import check_array

__all__ = ["ArRelightError", "InputError", "ShapeError", "check_array"]

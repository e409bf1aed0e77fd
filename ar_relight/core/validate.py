"""The one helper that checks array arguments and names expected against actual, and the
checks of scalar parameters (integers that are not bools, finite numbers in a range)."""

import math
import numbers

import numpy as np

from ar_relight.core.errors import ParameterError, ShapeError


def check_array(name, a, shape, dtype=None, finite=False):
    """Check an array's shape (and optionally dtype and finiteness); return it as an array.

    Parameters
    ----------
    name : str
        Argument name, used in the error message.
    a : array_like
    shape : tuple
        Expected shape; ``None`` matches any length on that axis.
    dtype : numpy dtype, optional
        Expected dtype kind is enforced exactly when given.
    finite : bool
        Reject NaN and Inf, reporting how many there are.

    Returns
    -------
    numpy.ndarray
        ``a`` itself when already an array, no copy.

    Raises
    ------
    ShapeError
        With a message such as ``env: expected shape (H, W=2H, 3), got (10, 10)``.
    """
    a = np.asarray(a)
    want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
    if a.ndim != len(shape) or any(
            s is not None and s != n for s, n in zip(shape, a.shape, strict=True)):
        raise ShapeError(f"{name}: expected shape {want}, got {tuple(a.shape)}")
    if dtype is not None and a.dtype != np.dtype(dtype):
        raise ShapeError(f"{name}: expected dtype {np.dtype(dtype)}, got {a.dtype}")
    if finite:
        bad = int(np.count_nonzero(~np.isfinite(a)))
        if bad:
            raise ShapeError(f"{name}: {bad} of {a.size} values are NaN or Inf")
    return a


def _range_text(lo, hi, lo_open=False):
    if lo is not None and hi is not None and not lo_open:
        return f" in {lo}..{hi}"
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {lo}")
    if hi is not None:
        parts.append(f"<= {hi}")
    return (" " + " and ".join(parts)) if parts else ""


def is_integer(value):
    """True for Python and NumPy integers, False for bools (``True`` is not a count)."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def check_int(value, what, lo=None, hi=None, allow_none=False):
    """An integer parameter (not a bool) in ``lo..hi`` (either bound may be None); returns it
    as ``int``, or None when ``allow_none`` and it is None.

    Raises
    ------
    ParameterError
        ``grid: must be an integer >= 2, got 1.5``.
    """
    if value is None and allow_none:
        return None
    if not is_integer(value) or (lo is not None and value < lo) or (
            hi is not None and value > hi):
        none = " (or none)" if allow_none else ""
        raise ParameterError(what, f"must be an integer{_range_text(lo, hi)}{none}, "
                                   f"got {value!r}")
    return int(value)


def check_number(value, what, lo=None, hi=None, lo_open=False, hi_open=False,
                 allow_none=False):
    """A finite real parameter (not a bool, never NaN or Inf) with ``lo <= value <= hi``
    (``lo < value`` with ``lo_open``, ``value < hi`` with ``hi_open``); returns a float."""
    if value is None and allow_none:
        return None
    ok = isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)) and \
        math.isfinite(value)
    if ok:
        ok = (lo is None or (value > lo if lo_open else value >= lo)) and (
            hi is None or (value < hi if hi_open else value <= hi))
    if not ok:
        rng = []
        if lo is not None:
            rng.append(f"{'>' if lo_open else '>='} {lo}")
        if hi is not None:
            rng.append(f"{'<' if hi_open else '<='} {hi}")
        text = (" " + " and ".join(rng)) if rng else ""
        raise ParameterError(what, f"must be a finite number{text}, got {value!r}")
    return float(value)

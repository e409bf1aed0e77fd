"""The one helper that checks array arguments and names expected against actual."""

import numpy as np

from ar_relight.core.errors import ShapeError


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

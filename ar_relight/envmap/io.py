"""Reading and writing environment maps, with the checks every later stage relies on.

A map that leaves this module is (H, 2H, 3) float32, finite and non-negative: NaN, Inf or
negative radiance would poison every integral downstream (one NaN pixel makes every
irradiance NaN), so they are refused at the door, or replaced when the caller asks for it.
"""

import logging
from pathlib import Path

import numpy as np

from ar_relight.core.equirect import check_envmap, from_file, to_file
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.imageio import read_hdr_image, write_exr, write_hdr
from ar_relight.core.validate import check_array

log = logging.getLogger(__name__)

ACCEPTED_SUFFIXES = (".exr", ".hdr")
#: The one policy for a map file with pixels that are not light (NaN, Inf, negative): refused
#: naming their counts, unless the caller asks for them replaced (``repair``; the flag of
#: every command that reads a map file, ``--repair``, says this).
REPAIR_HELP = ("replace a map file's NaN, Inf and negative pixels (+Inf -> the largest finite "
               "value, the others -> 0, said with their counts) instead of refusing the file")


def _bad_pixels(env):
    """Boolean masks (H, W) of pixels with any NaN/Inf component and with any finite negative
    component. A pixel can be in both (NaN in red, negative in green)."""
    nonfinite = ~np.isfinite(env).all(axis=-1)
    # Compare only finite values: -Inf is counted as non-finite, NaN < 0 is False anyway.
    negative = (np.where(np.isfinite(env), env, 0.0) < 0).any(axis=-1)
    return nonfinite, negative


def repair_envmap(env):
    """Replace the values an environment map must not hold.

    +Inf becomes the largest finite value in the map (a saturated light stays the brightest
    thing in it rather than vanishing); NaN, -Inf and negative values become 0.

    Parameters
    ----------
    env : (H, 2H, 3) float array, scene-linear RGB, world frame.

    Returns
    -------
    repaired : (H, 2H, 3) float32, finite and non-negative; a new array (``env`` is not
        modified).
    counts : dict
        ``{"pixels": M, "nonfinite": N, "negative": K}``: the number of pixels, of pixels with
        any NaN/Inf component and of pixels with any finite negative component (before repair).
    """
    env = check_envmap(env)
    nonfinite, negative = _bad_pixels(env)
    counts = {"pixels": int(nonfinite.size), "nonfinite": int(nonfinite.sum()),
              "negative": int(negative.sum())}
    finite = np.isfinite(env)
    top = float(env[finite].max()) if finite.any() else 0.0
    out = np.where(np.isposinf(env), np.float32(max(top, 0.0)), env)
    out = np.where(np.isnan(out) | (out < 0), np.float32(0.0), out).astype(np.float32)
    return out, counts


def read_envmap(path, repair=False):
    """Read an equirectangular environment map from ``.exr`` or ``.hdr``.

    Parameters
    ----------
    path : str or Path
        An OpenEXR (``.exr``) or Radiance RGBE (``.hdr``) file.
    repair : bool
        Replace NaN/Inf/negative values (see :func:`repair_envmap`) and log a warning with
        the counts instead of refusing the file.

    Returns
    -------
    (H, 2H, 3) float32, scene-linear RGB, world frame (the array convention of
    ``core.equirect``); finite and non-negative. The file is read in the layout of
    ``core.equirect.FILE_CONVENTION`` (clockwise, as Blender's and 360 cameras' maps).

    Raises
    ------
    InputError
        Naming the file: unknown suffix, missing, empty, truncated or unreadable file (see
        :func:`ar_relight.core.imageio.read_hdr_image`: what other tools add, alpha, half
        floats, layers, is read or left out, not refused), W != 2H (with the actual shape),
        or NaN/Inf/negative pixels without ``repair`` (with their counts).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in ACCEPTED_SUFFIXES:
        raise InputError(path, f"unknown environment map type {suffix!r} (accepted: "
                               f"{', '.join(ACCEPTED_SUFFIXES)})")
    env = read_hdr_image(path)  # any EXR pixel type, alpha and layers left out (logged)
    h, w = env.shape[:2]
    if w != 2 * h:
        raise InputError(path, f"an equirectangular map must be twice as wide as high "
                               f"(W = 2H), got H x W = {h} x {w}")
    nonfinite, negative = _bad_pixels(env)
    n_bad, n_neg = int(nonfinite.sum()), int(negative.sum())
    if n_bad or n_neg:
        if not repair:
            raise InputError(path, f"{n_bad} of {nonfinite.size} pixels are NaN or Inf and "
                                   f"{n_neg} are negative; an environment map must be finite "
                                   "and non-negative (repair=True replaces them)",
                             options=[("repair", "repair=True")])
        env, counts = repair_envmap(env)
        log.warning("%s: repaired %d of %d pixels that were NaN or Inf and %d negative ones "
                    "(+Inf -> largest finite value, NaN/-Inf/negative -> 0)", path,
                    counts["nonfinite"], counts["pixels"], counts["negative"])
    return from_file(env)


def check_envmap_path(path, what="out"):
    """Check, before any work, that ``path`` names a format :func:`write_envmap` writes.

    Parameters
    ----------
    path : str or Path
        Must end in ``.exr`` (OpenEXR) or ``.hdr`` (Radiance RGBE), in any case.
    what : str
        The parameter's name in the error (``out`` for the capture tool's output).

    Returns
    -------
    str : the suffix, lower case.

    Raises
    ------
    ParameterError
        ``out: an environment map is written as .exr or .hdr, got 'map.png'``.
    """
    suffix = Path(path).suffix.lower()
    if suffix not in ACCEPTED_SUFFIXES:
        raise ParameterError(what, f"an environment map is written as "
                                   f"{' or '.join(ACCEPTED_SUFFIXES)}, got {str(path)!r}")
    return suffix


def write_envmap(path, env, half=False):
    """Write an environment map atomically, as OpenEXR or Radiance RGBE by the suffix.

    The file is laid out by ``core.equirect.FILE_CONVENTION`` (clockwise, +X at the centre
    column, as other tools expect); ``read_envmap`` reads it back into the same array. OpenEXR
    keeps float32 (or float16, see ``half``) exactly. RGBE keeps an 8-bit mantissa per channel
    and one exponent per pixel: each channel reads back truncated by less than 2^-7 (0.8 %) of
    the pixel's brightest channel, and a pixel under 1e-32 reads back black
    (:func:`ar_relight.core.imageio.write_hdr`).

    Parameters
    ----------
    path : str or Path
        Ends in ``.exr`` or ``.hdr``.
    env : (H, 2H, 3) float array, scene-linear RGB, world frame; finite and non-negative.
    half : bool
        For ``.exr``: store float16 when every value fits (|x| <= 65504); float32 otherwise.
        Not used for ``.hdr``, which has one precision.

    Raises
    ------
    ParameterError
        ``path`` ends in neither ``.exr`` nor ``.hdr`` (checked first).
    ShapeError
        ``env`` is not (H, 2H, 3) or holds NaN/Inf (with the count).
    InputError
        ``env`` has negative values (with the count).
    """
    suffix = check_envmap_path(path, "path")
    env = check_envmap(check_array("env", env, (None, None, 3), finite=True))
    negative = (env < 0).any(axis=-1)
    if negative.any():
        raise InputError("env", f"{int(negative.sum())} of {negative.size} pixels are negative "
                                f"(min {float(env.min()):g}); an environment map must be "
                                "non-negative")
    env = to_file(env)
    if suffix == ".exr":
        write_exr(path, env, half=half)
    else:
        write_hdr(path, env)

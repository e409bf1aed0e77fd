"""Headroom for float32 sums over extreme maps, and the range every relighter's output keeps.

The lighting, the dot products and the source shading accumulate in float32 (fast, and exact
enough: ~1e-7 relative). A map's pixels may be any finite float32, up to 3.4e38, but a sum of
many such terms overflows to Inf (and Inf - Inf to NaN) long before any one term does, and the
radiance a map can produce never exceeds albedo x its brightest pixel. So the shading is
linear in the map, and an exact power-of-two scale buys the sums their headroom.

Convention
----------
``scaled_map(env)`` → (``env * s``, ``s``) with ``s`` a power of two, 1 for every map whose
brightest pixel is at most ``F32_MAX / (4 pi HEADROOM)`` (≈ 2.6e31: all real ones, whose
results are then bit for bit those of the unscaled code), else the largest power of two that
brings it under that bound. Scaling by a power of two is exact for every normal float32; only
pixels below ~1e-30 x s⁻¹ lose bits, 1e-68 of the map's brightest one. A relighter shades the
scaled map and returns ``radiance / s`` (:func:`finish_radiance`).
"""

import math

import numpy as np

from ar_relight.core.errors import ParameterError

F32_MAX = float(np.finfo(np.float32).max)
# Sums of up to 2^20 terms of a map's full power (4 pi x its brightest pixel) stay finite.
HEADROOM = 2.0**20
_SAFE_MAX = F32_MAX / (4 * math.pi * HEADROOM)


def peak_radiance(env, what="env"):
    """The largest |pixel| of a float map (..., 3), refusing NaN and Inf with their count."""
    peak = float(np.max(np.abs(env))) if env.size else 0.0
    if not math.isfinite(peak):
        bad = int(np.count_nonzero(~np.isfinite(env)))
        raise ParameterError(what, f"{bad} of {env.size} values are NaN or Inf; radiance "
                                   f"must be finite")
    return peak


def headroom_scale(env, what="env"):
    """The power of two ``s`` <= 1 of the module's convention for this map."""
    peak = peak_radiance(env, what)
    if peak <= _SAFE_MAX:
        return 1.0
    return 2.0 ** -math.ceil(math.log2(peak / _SAFE_MAX))


def float32_operand(values):
    """``(values / s, s)``: lighting coefficients (any shape, float64) as the float32 operand
    of a transfer product, with ``s`` the power of two that brings their largest magnitude
    under the module's bound (the peers' sums: at most 6,144 terms of transfer coefficients
    below 32, far inside the 2^20 headroom). ``s`` is 1 for every ordinary light, whose sums
    are then those of a plain float32 product, at its speed (a float64 product copies the
    whole transfer on every call)."""
    peak = float(np.max(np.abs(values))) if np.size(values) else 0.0
    s = 1.0 if peak <= _SAFE_MAX else 2.0 ** math.ceil(math.log2(peak / _SAFE_MAX))
    return (np.asarray(values, np.float64) / s).astype(np.float32), s


def scaled_map(env, what="env"):
    """``(env * s, s)``: the float32 map (H, 2H, 3) scaled by :func:`headroom_scale` (the
    same array when ``s`` is 1)."""
    s = headroom_scale(env, what)
    if s == 1.0:
        return env, 1.0
    return env * np.float32(s), s


def finish_radiance(out, scale, clip_negative=True):
    """Radiance (V, 3) float32 of the scaled map back to the map's units, in place: divided
    by ``scale`` (a power of two, exact), negative values set to 0 when ``clip_negative``,
    and kept within float32's range.

    A method whose result is a sum of non-negative terms (the paper's grid, exact lighting,
    Ng 2003) is negative only by rounding of its float32 sums or by truncated coefficients,
    both below its error: 0 is then nearer the truth. SH PRT's ringing is its own behaviour,
    kept (``clip_negative=False``).
    """
    if scale != 1.0:
        with np.errstate(over="ignore"):  # beyond float32: clipped below
            out *= np.float32(1.0 / scale)
    np.clip(out, 0.0 if clip_negative else -F32_MAX, F32_MAX, out=out)
    return out

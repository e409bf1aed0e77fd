"""The exposure schedule of a live bracket: its step, start, limits and targets, and the
mains flicker rules every exposure time obeys.

Mains flicker (:func:`flicker_safe`, :func:`flicker_frames`): lamps on AC flicker at twice
the mains frequency. An exposure of a whole number of half periods integrates whole cycles
and sees none, so exposures above 10 ms are rounded to multiples of 1/(2 mains). Shorter
ones (and times a driver cannot make flicker-safe, DirectShow's powers of two) are averaged
over the fewest consecutive frames whose flicker phases cancel: at 30 fps and 50 Hz the
phase advances 1/3 cycle per frame, so 3 frames cancel the flicker's fundamental exactly;
at 30 fps and 60 Hz every frame sees the same phase and averaging cannot help (logged: such
exposures carry up to the lamps' modulation depth as a bias).
"""

import numpy as np

from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param


def _mains_rule(value, what):
    if value not in (50, 60):
        raise ParameterError(what, f"must be 50 or 60 (Hz), got {value}")
    return value


MAINS = Param("mains", 50, "mains frequency of the room's lamps in Hz (50 or 60): exposures "
                           "above 10 ms are whole half periods of it", kind=int,
              rule=_mains_rule, metavar="HZ")
BRACKET_BUDGET_S = Param("bracket_budget", 1.5, "time budget of one adaptive bracket, seconds",
                         kind=float, lo=0.05, metavar="S")

#: Bracket step: 2 stops. With the merge's full-weight window (levels 16..240, about 7 stops
#: of linear exposure through a gamma ~2 curve) every radiance is well exposed in two or
#: three frames, which the merge's time and motion checks need, and each change of exposure
#: is a factor 4, far from the stale frame for the settle test.
STEP = 4.0
#: First exposure of a first bracket: two half periods of 50 Hz mains (and 2.4 of 60 Hz).
START_S = 0.02
#: Longest exposure used unless asked: a 0.5 s frame already costs a third of the budget.
MAX_EXPOSURE_S = 0.5
#: "Darkest above the noise": this percentile of the luminance level in the longest frame
#: must reach the merge's full-weight level.
DARK_PERCENTILE = 1.0
DARK_TARGET = 16
_FLICKER_FLOOR_S = 0.01


def flicker_safe(t_s, mains_hz):
    """An exposure time that integrates whole flicker cycles: above 10 ms the nearest
    multiple of 1/(2 mains) (at least one), below it ``t_s`` unchanged (see
    :func:`flicker_frames`)."""
    if t_s <= _FLICKER_FLOOR_S:
        return float(t_s)
    half = 1.0 / (2.0 * mains_hz)
    return max(1, round(t_s / half)) * half


def is_flicker_safe(t_s, mains_hz, tol=0.02):
    """Whether ``t_s`` is within ``tol`` of a whole number (>= 1) of half mains periods."""
    n = t_s * 2.0 * mains_hz
    return n >= 1.0 - tol and abs(n - round(n)) <= tol * max(round(n), 1)


def flicker_frames(fps, mains_hz, max_frames=6):
    """Consecutive frames to average at a flicker-unsafe exposure: the fewest (>= 2) whose
    flicker phases cancel (residual of the fundamental <= 5 %), or 1 when the camera's frame
    rate is locked to the flicker (every frame at one phase: averaging cannot help)."""
    r = (2.0 * mains_hz / fps) % 1.0
    best, best_res = 1, 1.0
    for k in range(2, max_frames + 1):
        res = abs(np.exp(2j * np.pi * r * np.arange(k)).sum()) / k
        if res <= 0.05:
            return k
        if res < best_res - 1e-9:
            best, best_res = k, res
    return best if best_res <= 0.5 else 1

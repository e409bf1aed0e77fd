"""The "proved clipped" rule, and the noise model of a photo's levels it rests on.

*Clipping*: a sample that reads below the clip point is still clipped when a shorter
exposure of the same pixel-channel (not left out as a ghost) proves it: that exposure's
level, less its noise (the ghost test's K sigma, :data:`GHOST_K`), scaled by the ratio of
the times, is at or above the clip point (the sensor's signal grows with t). Such samples
are treated as clipped (no weight). This matters for JPEG: its 8x8 DCT quantisation rings at
a clipped plateau's sharp edge and reads clipped pixels of a small bright source as
228..250 (measured at quality 92 on a lamp 1-3 px wide: 3-5 % of its clipped samples),
inside the merge window; weighted by their long ``t`` (up to 4096 times the exposure that
sees the lamp unclipped) they outweighed it and lost 15-18 % of the lamp's power. PNG and
16-bit files read a clipped sample as clipped; for them the test only repeats what the
level says.

One rule for two users: the photo merge (``capture.photos.merge``) and the response recovery
(``capture.response``, which reads proved samples as clipped in its fit and its scale).
"""

import numpy as np

from ar_relight.capture.merge import CLIP_LEVEL, DARK_LEVEL, merge_window
from ar_relight.core.validate import check_array

# Ghost test noise model, ln radiance per sample: sqrt((slope(z) sigma_z)^2 + floor^2).
# 8-bit: 2 levels (quantisation 0.3, JPEG q92 ~1, sensor/film noise ~1); floor 5 %: the
# recovered response's error (~2.5 % max) and the 16-bit model's relative read error.
_SIGMA_LEVELS = 2.0
_SIGMA_FLOOR = 0.05
# 16-bit linear: shot noise of a ~10^4 electron full well (1 % at full scale), and read noise
# as a fraction of full scale: 2.5-3 e- of a 12,000 e- well is 2.1-2.5e-4 (14-16 levels of
# 65535; the stand-in probe sensor's 2.5 e- reads 13.7); a raw developer clips the negative
# half at 0, so black reads 0..~3 sigma.
_SHOT_AT_FULL = 0.01
_READ_AT_FULL = 2.5e-4
GHOST_K = 3.0
# 16-bit weights on normalised levels y = v / 65535. The window opens at 4 read sigmas: below
# it a level is mostly noise, and a weight that opens on the sample's own noisy level picks
# the photos whose noise came out positive. With the edge at 1e-4 (0.5 sigma) the black
# outside a fisheye's circle merged from whichever short photo's noise crossed it: ~1.5 % of
# those pixels read 0.5-4 relative units, 9 % more power than ict_grace through an upward
# fisheye has. A pixel left with no weight takes its longest unclipped photo's value.
_LIN_DARK, _LIN_RAMP, _LIN_HI, _LIN_CLIP = 4 * _READ_AT_FULL, 2e-3, 0.94, 0.98
_WELL8 = (16, 240)


def _window16(levels):
    y = np.asarray(levels, np.float64) / 65535.0
    up = np.clip((y - _LIN_DARK) / (_LIN_RAMP - _LIN_DARK), 0.0, 1.0)
    down = np.clip((_LIN_CLIP - y) / (_LIN_CLIP - _LIN_HI), 0.0, 1.0)
    return up * down


def level_tables(table, bits):
    """Per-level tables (L, 3): ln exposure, noise sigma (ln), window, well-exposed; and the
    clip and dark levels."""
    table = np.asarray(table, np.float64)
    n = table.shape[0]
    z = np.arange(n)
    ln = np.log(np.maximum(table, 1e-12))
    if bits == 8:
        slope = np.abs(np.gradient(ln, axis=0))
        sigma = np.sqrt((slope * _SIGMA_LEVELS) ** 2 + _SIGMA_FLOOR ** 2)
        win = merge_window(z)
        well = (z >= _WELL8[0]) & (z <= _WELL8[1])
        clip, dark = CLIP_LEVEL, DARK_LEVEL
    else:
        y = np.maximum(z / 65535.0, 1e-9)[:, None]
        sigma = np.sqrt(_SIGMA_FLOOR ** 2 + _SHOT_AT_FULL ** 2 / y
                        + (_READ_AT_FULL / y) ** 2) * np.ones((1, table.shape[1]))
        win = _window16(z)
        well = (z >= _LIN_RAMP * 65535) & (z <= _LIN_HI * 65535)
        clip, dark = int(np.ceil(_LIN_CLIP * 65535)), int(_LIN_DARK * 65535)
    return ln, sigma, win, well, clip, dark

def proved_clipped(levels, times, table, bits=8, ok=None, below=None):
    """(E, n, C) bool: samples read below ``below`` (default: the merge's clip level) that a
    shorter exposure of the same pixel-channel proves at or above the clip point (the merge's
    test, see the module doc).

    Parameters
    ----------
    levels : (E, n, C) int, E exposures sorted by ``times`` (shortest first), C channels.
    times : (E,) float, exposure times (any consistent unit).
    table : (L, C) inverse response, linear exposure per level (any scale: the test compares
        ratios); L = 256 for 8-bit, 65536 for 16-bit.
    ok : (E, n) bool, samples that count (default all).
    below : int or None; the response recovery asks about every unclipped level (255 for
        8-bit): JPEG reads clipped samples at 251..254 too, which the merge already treats as
        clipped.
    """
    levels = np.asarray(levels, np.int64)
    check_array("levels", levels, (None, None, None))
    table = np.asarray(table, np.float64)
    if ok is None:
        ok = np.ones(levels.shape[:2], bool)
    ln_t = np.log(np.asarray(times, np.float64))
    return clipped_by_shorter(levels, ok, ln_t, level_tables(table, bits), below)


def clipped_by_shorter(z, ok, ln_t, tabs, below=None):
    """(E, n, 3) bool: samples read below the clip point that a shorter exposure of the same
    pixel-channel proves clipped (see the module doc).

    z (E, n, 3) int levels; ok (E, n) bool, samples that count; ln_t (E,) ln relative
    exposure, sorted. A sample at level z bounds its exposure from below by
    ``ln f^-1(z) - K sigma(z)`` (the ghost test's noise model: JPEG's and the sensor's level
    error within K sigma); scaled to a longer exposure, a bound at or above the clip point
    means that photo was clipped there, whatever its level reads. Only samples at or above
    the well-exposed range give a bound: below it read noise dominates, and the model's read
    term is not every camera's."""
    ln, sigma, _, well_t, clip, _ = tabs
    c = np.arange(z.shape[-1])
    lit = np.maximum.accumulate(well_t)[z]                  # at or above the well range
    bound = np.where(ok[..., None] & lit,
                     ln[z, c] - GHOST_K * sigma[z, c] - ln_t[:, None, None],
                     -np.inf)                               # ln radiance, (E, n, 3)
    shorter = np.maximum.accumulate(bound, axis=0)          # over exposures <= e
    shorter = np.concatenate([np.full_like(bound[:1], -np.inf), shorter[:-1]])
    below = clip if below is None else below
    return ok[..., None] & (z < below) & (shorter + ln_t[:, None, None] >= ln[clip, c])

"""The AR camera's radiometry: 8-bit levels ↔ scene-linear radiance, as that camera maps them.

Convention
----------
``radiance = f⁻¹(z) / exposure_s`` with f⁻¹ the camera's inverse response
(``capture.response.InverseResponse``, scaled so the clip point is 1), and back:
``z = f(radiance · exposure_s)``, rounded to the nearest level, 255 at and above the clip
point. Both cameras' curves are scaled at their clip points, so the probe's environment map
and the AR camera's frames share one radiance unit when the two sensors clip at the same
exposure (the stand-in world's cameras do; for others the ratio of their sensitivities is the
one number this assumes, see ARCHITECTURE.md). Levels → radiance → levels is the identity.
"""

import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.core.params import Param
from ar_relight.core.validate import check_array

# A camera with no manifest reports no exposure: one frame period at 30 fps, the longest a
# 30 fps camera can expose and where webcams indoors usually sit; the object's brightness
# scales with it.
EXPOSURE_S = Param("exposure_s", 1 / 30, "the AR camera's exposure time in seconds, for a "
                   "device or a video file", kind=float, lo=0, lo_open=True, metavar="S")


class CameraRadiometry:
    """Level ↔ radiance conversion of one camera.

    Parameters
    ----------
    table : (256, 3) float32, f⁻¹ per level and channel, strictly increasing, table[255] = 1.
    """

    def __init__(self, table):
        self.table = check_array("response table", np.asarray(table, np.float32), (256, 3))
        if np.any(np.diff(self.table[1:], axis=0) <= 0):
            raise InputError("response table", "must increase strictly with the level")
        # Decision points between levels: z = number of midpoints below X (per channel).
        self._mid = np.ascontiguousarray(((self.table[1:] + self.table[:-1]) / 2).T)

    @property
    def unchanged_darkening(self):
        """The largest relative darkening (float) that leaves every level of this camera as
        it is: a frame pixel of level z ≥ 1 multiplied by r ≥ 1 − this still encodes to z,
        since r · f⁻¹(z) stays above the midpoint below z (level 0 stays 0). 4 × 10⁻⁷ (a
        few float32 roundings of the compositor's product) is kept in hand."""
        t = self.table[1:].astype(np.float64)
        below = self._mid.T.astype(np.float64)  # the midpoint under each level 1..255
        return max(float(np.min(1.0 - below / t)) - 4e-7, 0.0)

    def to_radiance(self, levels, exposure_s):
        """(..., 3) uint8 levels → (..., 3) float32 radiance (relative units)."""
        levels = np.asarray(levels)
        if levels.dtype != np.uint8 or levels.shape[-1:] != (3,):
            raise InputError("frame", f"expected (..., 3) uint8 levels, got {levels.shape} "
                                      f"{levels.dtype}")
        _check_exposure(exposure_s)
        out = np.empty(levels.shape, np.float32)
        for c in range(3):
            out[..., c] = self.table[:, c][levels[..., c]]
        out /= np.float32(exposure_s)
        return out

    def to_levels(self, radiance, exposure_s):
        """(..., 3) float radiance → (..., 3) uint8 levels (nearest; clipped at 0 and 255)."""
        radiance = np.asarray(radiance, np.float32)
        _check_exposure(exposure_s)
        x = radiance * np.float32(exposure_s)
        out = np.empty(x.shape, np.uint8)
        for c in range(3):
            out[..., c] = np.searchsorted(self._mid[c], x[..., c], side="right")
        return out


def _check_exposure(exposure_s):
    if not (isinstance(exposure_s, (int, float, np.floating)) and np.isfinite(exposure_s)
            and exposure_s > 0):
        raise InputError("exposure_s", f"expected a positive number of seconds, got "
                                       f"{exposure_s!r}")

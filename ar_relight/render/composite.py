"""Composite a rendered object and its shadow over an AR frame, in the camera's radiometry.

Convention
----------
Per pixel of the frame, in scene-linear radiance (``render.radiometry``):
``L = g * L_obj + (1 - alpha) * ratio * L_frame`` with ``L_obj`` the object's premultiplied
radiance (in the probe's units), ``g`` (3,) the scale from those to this camera's
(``pipeline.camera_scale``; 1 by default), ``alpha`` its coverage and ``ratio`` the shadow
ratio on the table (1 without a shadow), then encoded back to levels through the same
camera's response at the frame's exposure. Pixels with ``alpha == 0`` and a ratio no
darker than the camera's ``unchanged_darkening`` are the frame's own bytes, untouched (the
encoding would give those bytes back).
"""

import numpy as np

from ar_relight.core.validate import check_array
from ar_relight.render.radiometry import CameraRadiometry, _check_exposure

_LUT_SCALE = 4096.0  # bins per unit of sqrt(exposure); 2 * 4096 bins reach 4x the clip point


def _lut(mid):
    """(3, 8192) int64: per bin of sqrt(x), the number of midpoints below its lower edge."""
    edges = (np.arange(2 * int(_LUT_SCALE)) / _LUT_SCALE) ** 2
    return np.stack([np.searchsorted(m, edges, side="left") for m in mid.astype(np.float64)])


def _kernel():
    """The compositing kernel (numba is imported here, when a compositor is first made)."""
    from ar_relight.render.kernels import composite

    return composite


class Compositor:
    """Composites render outputs over frames of one camera.

    Parameters
    ----------
    radiometry : :class:`CameraRadiometry` of the AR camera.
    """

    def __init__(self, radiometry):
        if not isinstance(radiometry, CameraRadiometry):
            radiometry = CameraRadiometry(radiometry)
        self.radiometry = radiometry
        self._ones = None
        self._lut = _lut(radiometry._mid)
        self._keep = np.float32(1.0 - radiometry.unchanged_darkening)
        self._kernel = _kernel()  # numba imported at set-up, not in the first frame

    def composite(self, frame, exposure_s, radiance, alpha, shadow=None, bbox=None, out=None,
                  gain=None):
        """The composited frame.

        Parameters
        ----------
        frame : (H, W, 3) uint8 RGB, the camera's frame.
        exposure_s : float, its exposure time (s).
        radiance : (H, W, 3) float32, the object's premultiplied radiance (same units as the
            environment map), OpenCV orientation.
        alpha : (H, W) float32 coverage in [0, 1].
        shadow : (H, W) float32 shadow ratio in [0, 1], or None (no shadow pass).
        bbox : (x0, y0, x1, y1) the region outside of which nothing changes (None: all).
        out : (H, W, 3) uint8 to write into (may be ``frame`` itself); default a copy.
        gain : (3,) float, the object's radiance scale per channel (the probe → camera
            scale), or None (1).

        Returns
        -------
        out : (H, W, 3) uint8; changed : int, the number of pixels composited (covered,
            or darkened by more than the camera's :attr:`CameraRadiometry.unchanged_darkening`:
            every other pixel is the frame's own bytes).
        """
        h, w = frame.shape[:2]
        check_array("frame", frame, (None, None, 3), np.uint8)
        check_array("radiance", radiance, (h, w, 3), np.float32)
        check_array("alpha", alpha, (h, w), np.float32)
        _check_exposure(exposure_s)
        if shadow is None:
            if self._ones is None or self._ones.shape != (h, w):
                self._ones = np.ones((h, w), np.float32)
            shadow = self._ones
        else:
            check_array("shadow", shadow, (h, w), np.float32)
        g = np.ones(3, np.float32) if gain is None else check_array(
            "gain", np.asarray(gain, np.float32), (3,), finite=True)
        out = frame.copy() if out is None else out
        x0, y0, x1, y1 = (0, 0, w, h) if bbox is None else bbox
        box = np.array([max(y0, 0), min(y1, h), max(x0, 0), min(x1, w)], np.int64)
        rm = self.radiometry
        changed = self._kernel(frame, box, rm.table, rm._mid, self._lut, _LUT_SCALE,
                               np.float32(exposure_s), radiance, alpha, shadow, g,
                               self._keep, out)
        return out, int(changed)

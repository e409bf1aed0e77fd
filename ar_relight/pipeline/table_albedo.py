"""The table's albedo under the support plane, estimated from the AR frames (for the bounce,
:mod:`ar_relight.relight.bounce`)."""

import logging

import cv2
import numpy as np

log = logging.getLogger(__name__)

# The table's albedo is estimated from this many tracked frames, at least this far apart
# (seconds), so the samples see the table from a few places; a level this close to 0 or 255
# says too little about the radiance to use (quantisation, clipping).
TABLE_FRAMES = 4
TABLE_SPACING_S = 0.2
TABLE_LEVELS = (3, 250)
TABLE_ALBEDO_RANGE = (0.02, 1.0)


class TableAlbedoEstimate:
    """The table's albedo under the support plane's vertices, from the AR frames.

    On a tracked frame each plane vertex (world frame) is projected into it (calibration and
    pose), the frame's linear radiance read there (3 x 3 pixels, the compositor's radiometry
    divided by the exposure, then by the camera scale into the probe's units) and
    ``rho = pi L / E_up`` taken with ``E_up`` (3,) the unshadowed irradiance of the lighting
    shown. After the first frame, and again after ``TABLE_FRAMES``
    frames: the median per vertex; vertices never seen (out of view, a level clipped or near
    black) take the median of the others; clipped to ``TABLE_ALBEDO_RANGE``. :meth:`add`
    returns it, (M, 3) float32, at those two frames.
    """

    def __init__(self, plane_vertices, calibration, radiometry):
        self.points = np.asarray(plane_vertices, np.float64)
        self.calibration, self.radiometry = calibration, radiometry
        self.samples, self.last_s, self.done = [], None, False

    def add(self, rgb, exposure_s, timestamp_s, T_cam_world, e_up, scale=None):
        if self.done or (self.last_s is not None and
                         timestamp_s - self.last_s < TABLE_SPACING_S):
            return None
        e_up = np.asarray(e_up, np.float64)
        if not np.all(e_up > 0):
            return None
        self.last_s = timestamp_s
        s = np.ones(3) if scale is None else np.asarray(scale, np.float64)
        self.samples.append(self._sample(rgb, exposure_s, T_cam_world) * np.pi / (e_up * s))
        # A first estimate from the first frame (until then the table is missing from the
        # bounce: the object is ~4 % too dark), the final one from TABLE_FRAMES.
        if len(self.samples) not in (1, TABLE_FRAMES):
            return None
        self.done = len(self.samples) >= TABLE_FRAMES
        rho = _nanmedian(np.stack(self.samples), axis=0)
        seen = np.all(np.isfinite(rho), axis=1)
        if not seen.any():
            log.warning("table albedo: the table was not seen in %d frames; the map's lower "
                        "hemisphere stands in for it", len(self.samples))
            return None
        rho[~seen] = np.median(rho[seen], axis=0)
        rho = np.clip(rho, *TABLE_ALBEDO_RANGE).astype(np.float32)
        log.info("table albedo from %d frames: median %s (%d of %d plane vertices seen)",
                 len(self.samples), ", ".join(f"{v:.3f}" for v in np.median(rho, axis=0)),
                 int(seen.sum()), len(rho))
        return rho

    def _sample(self, rgb, exposure_s, T):
        """(M, 3) float64 radiance at the plane vertices, NaN where not read."""
        cal = self.calibration
        h, w = rgb.shape[:2]
        cam = self.points @ T[:3, :3].T + T[:3, 3]
        z = cam[:, 2]
        # Only points whose ray lies within the frame's pinhole extent (and a quarter more):
        # far beyond it a lens polynomial folds back and would put them inside the image.
        K = cal.camera_matrix
        with np.errstate(divide="ignore", invalid="ignore"):
            xn, yn = cam[:, 0] / z, cam[:, 1] / z
        lo_x, hi_x = -K[0, 2] / K[0, 0], (w - K[0, 2]) / K[0, 0]
        lo_y, hi_y = -K[1, 2] / K[1, 1], (h - K[1, 2]) / K[1, 1]
        mx, my = (hi_x - lo_x) / 8, (hi_y - lo_y) / 8
        near = (xn > lo_x - mx) & (xn < hi_x + mx) & (yn > lo_y - my) & (yn < hi_y + my)
        px, _ = cv2.projectPoints(self.points, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3],
                                  cal.camera_matrix, cal.dist_coeffs)
        px = px.reshape(-1, 2)
        # A point far outside the view (or behind it) may project to NaN, Inf or a number
        # past any integer through the lens's polynomial: it is not read, and never cast.
        finite = np.isfinite(px).all(axis=1) & (np.abs(px) < 4 * max(w, h)).all(axis=1)
        px = np.rint(np.where(finite[:, None], px, -1.0)).astype(np.int64)
        ok = finite & near & (z > 0) & (px[:, 0] >= 1) & (px[:, 0] < w - 1) & (px[:, 1] >= 1) & \
            (px[:, 1] < h - 1)
        out = np.full((len(self.points), 3), np.nan)
        if not ok.any():
            return out
        d = np.arange(-1, 2)
        ys = px[ok, 1, None, None] + d[None, :, None]
        xs = px[ok, 0, None, None] + d[None, None, :]
        levels = rgb[ys, xs]  # (K, 3, 3, 3)
        good = np.all((levels >= TABLE_LEVELS[0]) & (levels <= TABLE_LEVELS[1]),
                      axis=(1, 2, 3))
        rad = self.radiometry.to_radiance(levels, exposure_s).mean(axis=(1, 2))
        idx = np.flatnonzero(ok)[good]
        out[idx] = rad[good]
        return out


def _nanmedian(a, axis):
    """np.nanmedian without its all-NaN warning (NaN there)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(a, axis=axis)

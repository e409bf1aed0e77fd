"""A live probe camera's frames to the world-frame map, by its geometry (``capture.geometry``).

The mapping depends only on the geometry, its settings and the frame size, so it is built
once per frame size and every bracket after is one sparse product (milliseconds, not the
build's 0.1–2 s). An image circle the settings leave to be found (``circle`` or
``circle_back`` None) is found in the first bracket and kept: later brackets are judged for
clipping inside it (:meth:`FrameMapping.mask`) and mapped through it.
"""

import logging
import time

import numpy as np

log = logging.getLogger(__name__)

# The settings that name an image circle a geometry can find in a frame.
CIRCLES = ("circle", "circle_back")


class FrameMapping:
    """One probe camera's frames → maps.

    Parameters
    ----------
    geometry : a ``capture.geometry.Geometry`` (not the rig, whose views go through
        ``capture.ProbeCapture``).
    settings : dict, the geometry's checked settings (``Geometry.settings``).
    height : int, rows of the map (height, 2·height).
    where : str, the camera's name in messages.
    """

    def __init__(self, geometry, settings, height, where):
        self.geometry, self.settings = geometry, dict(settings)
        self.height, self.where = height, where
        self._mapper = self._shape = None

    def mask(self, shape):
        """(H, W) bool, the pixels of an (H, W) frame that see the room by the settings (an
        image circle), for the bracket to judge clipping and darkness on; None: all of them
        (or ``shape`` None: not known yet)."""
        if shape is None:
            return None
        ok = np.isfinite(self.geometry.rays(shape, **self.settings)[..., 0])
        return None if ok.all() else ok

    def map(self, merged):
        """The merged bracket's map (``GeometryResult``). ``merged``: a
        ``capture.MergeResult`` of (H, W, 3) float32 radiance and its clipped flags. Returns
        (GeometryResult, found): ``found`` the frame mask when an image circle was found in
        this bracket (to hand to the bracketer), else None."""
        lower = merged.clipped.max(axis=2) > 0
        shape = merged.radiance.shape
        found = None
        if self._mapper is None or self._shape != shape:
            names = [n for n in CIRCLES if n in self.settings]
            finding = any(self.settings[n] is None for n in names)
            self.settings = self.geometry.find_circles(merged.radiance, self.where,
                                                       **self.settings)
            if finding:
                found = self.mask(shape[:2])
                log.info("%s: image circle %s, kept", self.where, "; ".join(
                    f"({c[0]:.1f}, {c[1]:.1f}) r {c[2]:.1f} px"
                    for c in (self.settings[n] for n in names)))
            t = time.perf_counter()
            self._mapper = self.geometry.mapper(shape, self.height, **self.settings)
            self._shape = shape
            log.info("%s: %s mapper for %dx%d frames built in %.0f ms (%.1f MiB)", self.where,
                     self.geometry.name, shape[1], shape[0], 1e3 * (time.perf_counter() - t),
                     self._mapper.nbytes / 2**20)
        res = self._mapper.apply(merged.radiance, lower)
        for line in res.notes:
            log.debug("%s: %s", self.where, line)
        return res, found

"""The object's shadow on the support plane, as a ratio of shadings (differential rendering).

Convention
----------
For each plane vertex, ``ratio = Y<V_v, L(+Z)> / Y<1, L(+Z)>``: the luminance Y of the
irradiance the table receives with the object present over that without it (Debevec 1998,
for a diffuse table). The frame's table pixels are multiplied by it in linear radiance, so the
table's own albedo and texture, which the pipeline does not know, cancel. Values in [0, 1];
1 where the object occludes nothing. All plane vertices share the normal +Z, so its lighting is
integrated once, exactly (no grid), with the lighting stage's footprints.

*From a prepared map* (:class:`ar_relight.lighting.prepare.PreparedMap`, the one the object's
lighting was made from: the map is resampled once per rebuild): the rest of the map is
integrated as above and each split-off source adds ``power * max(0, cos at +Z)`` to both
sums, times the plane vertex's visibility of the source's texel in the numerator. That is how
the object's vertices shade the same sources (``GridRelighter.shade``), so the object and its
shadow see one lamp at one place, and it is exact for the split (map = rest + sources, pixel
by pixel). Putting a source back into the resampled pixel it falls in would instead spread it
over that pixel (2.8 degrees at 64 rows) and equal the raw map's resampling only when the
input's height is a multiple of ``env_height``. A raw map is prepared without sources: its
shadow ratio is the plain integral of the map.
"""

import numpy as np

from ar_relight.core.equirect import REC709_LUMINANCE
from ar_relight.core.frame import frame
from ar_relight.lighting.grid import (
    DEFAULT_ENV_HEIGHT,
    DEFAULT_SUBSAMPLES,
    build_footprints,
    integrate_footprints,
)
from ar_relight.lighting.prepare import as_prepared
from ar_relight.relight.paper import Reordered, visibility_bits

_UP = np.array([[0.0, 0.0, 1.0]])
_Y = np.asarray(REC709_LUMINANCE, np.float32)


class ShadowRatio:
    """Shadow ratios of a :class:`ar_relight.prt.plane.SupportPlane` under changing light.

    Only the vertices the object occludes are shaded; the others are 1 without any work.
    """

    def __init__(self, plane, env_height=DEFAULT_ENV_HEIGHT, subsamples=DEFAULT_SUBSAMPLES):
        tr = plane.transfer
        self.env_height, self.res = env_height, tr.res
        self.footprints = build_footprints(_UP, tr.res, env_height, subsamples, tr.charts)
        self.rows = np.flatnonzero(~tr.open)
        self._transfer = Reordered(tr, self.rows)
        self._coef = np.empty((1, tr.res * tr.res, 3), np.float32)
        self._ratio = np.ones(tr.n_vertices, np.float32)
        # For split-off sources: the +Z frame of every shaded vertex, their visibility bits.
        up = frame(_UP, tr.charts).astype(np.float32)
        self._frames = np.repeat(up, len(self.rows), axis=0)
        self._bits = visibility_bits(self._transfer) if len(self.rows) else None

    def ratio(self, env):
        """(M,) float32 shadow ratio per plane vertex, for ``env`` (H, 2H, 3) float32 or a
        :class:`ar_relight.lighting.prepare.PreparedMap` (its ``small`` and sources; one made
        at another ``env_height`` is resampled again from its ``env``)."""
        # A ratio is scale-free: a map near float32's limit is scaled (exactly, by a power of
        # two) so its integration cannot overflow.
        prep = as_prepared(env, self.env_height, 0)
        integrate_footprints(self.footprints, prep.small, self.res, self._coef)
        sources = self._source_irradiance(prep)
        open_y = float(self.res * self._coef[0, 0] @ _Y) + float(sources @ _Y)  # <1, L>
        out = self._ratio.copy()
        if open_y <= 0 or not len(self.rows):
            return out  # no light from above, or nothing occluded: nothing to darken
        from ar_relight.relight.kernels import one_row_kernel, source_kernel

        t = self._transfer
        dots = np.empty((len(self.rows), 3), np.float32)
        one_row_kernel()(t.offsets, t.index, t.value, t.open, self._coef[0], self.res, dots)
        if len(prep.source_dirs):

            source_kernel()(self._frames, self._bits, prep.source_dirs, prep.source_power,
                            self.res, dots)
        out[self.rows] = np.clip(dots @ _Y / np.float32(open_y), 0.0, 1.0)
        return out

    @staticmethod
    def _source_irradiance(prep):
        """(3,) float32: the sources' irradiance at an open +Z vertex, sum power * cos."""
        cos = np.clip(prep.source_dirs[:, 2], 0.0, None)
        return (prep.source_power * cos[:, None]).sum(axis=0, dtype=np.float32)

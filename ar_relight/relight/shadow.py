"""The object's shadow on the support plane, as a ratio of shadings (differential rendering).

Convention
----------
For each plane vertex, ``ratio = Y<V_v, L(+Z)> / Y<1, L(+Z)>``: the luminance Y of the
irradiance the table receives with the object present over that without it (Debevec 1998,
for a diffuse table). The frame's table pixels are multiplied by it in linear radiance, so the
table's own albedo and texture, which the pipeline does not know, cancel. Values in [0, 1];
1 where the object occludes nothing. All plane vertices share the normal +Z, so its lighting is
integrated once, exactly (no grid), with the lighting stage's footprints.
"""

import numpy as np

from ar_relight.core.equirect import REC709_LUMINANCE, check_envmap
from ar_relight.lighting.grid import (
    DEFAULT_ENV_HEIGHT,
    DEFAULT_SUBSAMPLES,
    build_footprints,
    integrate_footprints,
    resample_env,
)
from ar_relight.lighting.power import scaled_map
from ar_relight.relight.paper import Reordered, dot_products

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

    def ratio(self, env):
        """(M,) float32 shadow ratio per plane vertex, for ``env`` (H, 2H, 3) float32."""
        # A ratio is scale-free: a map near float32's limit is scaled (exactly, by a power of
        # two) so its integration cannot overflow.
        env, _ = scaled_map(check_envmap(env))
        integrate_footprints(self.footprints, resample_env(env, self.env_height), self.res,
                             self._coef)
        open_y = float(self.res * self._coef[0, 0] @ _Y)  # <1, L>: the DC term of an open sky
        out = self._ratio.copy()
        if open_y <= 0 or not len(self.rows):
            return out  # no light from above, or nothing occluded: nothing to darken
        k = len(self.rows)
        rows = np.zeros((k, 4), np.int32)
        weights = np.zeros((k, 4), np.float32)
        weights[:, 0] = 1.0
        dots = dot_products(self._transfer, rows, weights, self._coef)
        out[self.rows] = np.clip(dots @ _Y / np.float32(open_y), 0.0, 1.0)
        return out


"""Bright sources split off an environment map, to be shaded exactly per vertex.

A lamp or a sun is where the grid's interpolation hurts most: the lighting images of two grid
normals put a small source in different texels, and a blend of them shadows a vertex from
neither. The K pixels of most power (luminance x solid angle) give up their excess over the
(K+1)-th one's power as K point sources (pixel-centre direction), and the rest, now without
peaks, goes to the grid. Power, not radiance, ranks them: a pixel at a pole is tiny, and what a
source does to the shading is its power. The split is exact: map = rest + sources, pixel by
pixel, so no power is lost or counted twice.

Convention
----------
``split_sources(env, k)`` → (rest (H, 2H, 3) float32, directions (k, 3) float32 world frame,
power (k, 3) float32 = radiance x sr). Sources are ordered most powerful first; fewer than k come
back when fewer pixels are above the threshold (a map of equal-power pixels has none).
"""

from functools import lru_cache

import numpy as np

from ar_relight.core.equirect import (
    REC709_LUMINANCE,
    check_envmap,
    pixel_solid_angles,
    uv_to_direction,
)
from ar_relight.core.params import Param

# Measured (BENCHMARKS.md, bench accuracy): 16 sources lower the grid's error on every map with
# a lamp or a sun (outdoor sun: 11 % -> 0.7 %) for about 1 ms of shading; 0 is the paper's.
SOURCES = Param("sources", 16, "brightest pixels shaded exactly as point sources, the rest on "
                "the grid (0: the paper's scheme)", lo=0, metavar="K")
DEFAULT_SOURCES = SOURCES.default


@lru_cache(maxsize=8)
def _omega(h):
    om = pixel_solid_angles(h).reshape(-1)
    om.setflags(write=False)
    return om


def split_sources(env, k):
    """Take the k brightest pixels' excess out of ``env`` as point sources (see module)."""
    return split_checked(check_envmap(env), SOURCES.check(k))


def split_checked(env, k):
    """:func:`split_sources` for a map and a count already checked (by a relighter, once at
    its set-up, not on every change of light)."""
    h = env.shape[0]
    flat = env.reshape(-1, 3)
    if k == 0 or len(flat) <= k:
        return env, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    omega = _omega(h)
    lum = (flat @ REC709_LUMINANCE.astype(np.float32)) * omega  # each pixel's luminous power
    top = np.argpartition(-lum, k)[: k + 1]
    top = top[np.argsort(-lum[top], kind="stable")]
    threshold = lum[top[k]]
    chosen = top[:k][lum[top[:k]] > threshold]
    if len(chosen) == 0:
        return env, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    # Scale each chosen pixel down to the threshold's power, keeping its colour: the excess
    # is the source, the rest stays in the map.
    scale = (threshold / lum[chosen]).astype(np.float32)[:, None]
    rest = flat.copy()
    rest[chosen] = flat[chosen] * scale
    excess = flat[chosen] - rest[chosen]
    power = (excess * omega[chosen, None]).astype(np.float32)
    i, j = np.divmod(chosen, 2 * h)
    dirs = uv_to_direction((j + 0.5) / (2 * h), (i + 0.5) / h).astype(np.float32)
    return rest.reshape(env.shape), dirs, power

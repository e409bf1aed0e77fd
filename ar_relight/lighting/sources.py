"""Bright sources split off an environment map, to be shaded exactly per vertex.

A lamp or a sun is where the grid's interpolation hurts most: the lighting images of two grid
normals put a small source in different texels, and a blend of them shadows a vertex from
neither. Up to K pixels of most power (luminance x solid angle), those that carry more than
``MIN_SHARE`` of the map's power, give up their excess over the most powerful pixel left as
point sources (pixel-centre direction), and the rest, now without peaks, goes to the grid.
Power, not radiance, ranks them: a pixel at a pole is tiny, and what a source does to the
shading is its power. The split is exact: map = rest + sources, pixel by
pixel, so no power is lost or counted twice.

Convention
----------
``split_sources(env, k)`` → (rest (H, 2H, 3) float32, directions (k, 3) float32 world frame,
power (k, 3) float32 = radiance x sr). Sources are ordered most powerful first; fewer than k come
back when fewer pixels stand out: a pixel is split off only where its power is above the
(k+1)-th pixel's and above ``min_share`` of the map's total (the relighters' split:
``MIN_SHARE``), and each gives up its excess over the most powerful pixel left in the map (a map
of equal-power pixels has none).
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

# At most this many sources; fewer where fewer pixels carry MIN_SHARE of the map's power. 16
# lowered the grid's error on every map with a lamp or a sun (outdoor sun: 11 % -> 0.7 %), but
# two lamps, a lamp near a normal's horizon or a large one hold 30-50 such pixels (BENCHMARKS.md,
# "Low lamps"); a source costs each vertex one visibility lookup. 0 is the paper's scheme.
SOURCES = Param("sources", 64, "at most this many of the brightest pixels shaded exactly as "
                "point sources, the rest on the grid (0: the paper's scheme)", lo=0, metavar="K")
DEFAULT_SOURCES = SOURCES.default
# A pixel is split off only where it carries more than this share of the map's power: the rest
# then has no pixel above 0.1 % of it, so a pixel the grid places wrongly moves a vertex's light
# (at most the half of the map above its horizon) by at most 0.2 %, within the 1 % the method is
# held to. A map with no such pixel (an overcast sky) keeps everything on the grid.
MIN_SHARE = 1e-3


@lru_cache(maxsize=8)
def _omega(h):
    om = pixel_solid_angles(h).reshape(-1)
    om.setflags(write=False)
    return om


def split_sources(env, k, min_share=MIN_SHARE):
    """Take the excess of at most the k brightest pixels out of ``env`` as point sources (see
    module)."""
    return split_checked(check_envmap(env), SOURCES.check(k), min_share)


def split_checked(env, k, min_share=0.0):
    """:func:`split_sources` for a map and a count already checked (by a relighter, once at
    its set-up, not on every change of light). ``min_share``: the threshold is at least this
    share of the map's luminous power for a pixel to be split off (0: above the (k+1)-th
    pixel's power is enough)."""
    h = env.shape[0]
    flat = env.reshape(-1, 3)
    if k == 0 or len(flat) <= k:
        return env, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    omega = _omega(h)
    lum = (flat @ REC709_LUMINANCE.astype(np.float32)) * omega  # each pixel's luminous power
    top = np.argpartition(-lum, k)[: k + 1]
    top = top[np.argsort(-lum[top], kind="stable")]
    floor = max(float(lum[top[k]]), min_share * float(lum.sum(dtype=np.float64)))
    n = int(np.count_nonzero(lum[top[:k]] > floor))  # a prefix: ``top`` is sorted
    if n == 0:
        return env, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    # The most powerful pixel left in the map: the chosen ones keep its power.
    chosen, threshold = top[:n], lum[top[n]]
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

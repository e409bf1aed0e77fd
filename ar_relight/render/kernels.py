"""numba kernels of the compositor: radiance over the frame, encoded back to 8-bit levels.

Importing this module imports numba: a compositor imports it when it is made. The
kernels are module-level functions, compiled once and cached in the user's cache folder
(:mod:`ar_relight.core.numba_cache`, which says why no kernel may close over another).
"""

import math

from ar_relight.core.numba_cache import numba

nb = numba()  # before any decorator: the cache locator is chosen when a kernel is made


@nb.njit(nogil=True, cache=True)
def encode(x, mid_c, lut_c, lut_scale):
    """The 8-bit level nearest to exposure ``x`` of one channel: the number of level
    midpoints ``mid_c`` (255,) at or below it. ``lut_c`` (bins,) int64, per bin of
    sqrt(x) * lut_scale, counts the midpoints below the bin's lower edge: a lower bound
    (exactly) that a short walk finishes."""
    q = min(int(math.sqrt(max(x, 0.0)) * lut_scale), lut_c.shape[0] - 1)
    lo = lut_c[q]
    while lo < mid_c.shape[0] and mid_c[lo] <= x:
        lo += 1
    return lo


@nb.njit(nogil=True, cache=True)
def encode_near(x, mid_c, z):
    """:func:`encode` by a walk from level ``z``: the same level, in a step or two when
    ``x`` lies near level ``z`` (a frame pixel only darkened by a shadow)."""
    n = mid_c.shape[0]
    while z > 0 and mid_c[z - 1] > x:
        z -= 1
    while z < n and mid_c[z] <= x:
        z += 1
    return z


@nb.njit(nogil=True, cache=True)
def composite(frame, box, table, mid, lut, lut_scale, t, obj, alpha, ratio, gain, keep,
              out):
    """Composite inside ``box`` (y0, y1, x0, x1) int64; returns the pixels composited.

    frame, out (H, W, 3) uint8; table (256, 3) the inverse response; mid (3, 255) and lut
    (3, bins) the encoder's tables (:func:`encode`); t float32 exposure (s); obj (H, W, 3)
    float32 premultiplied radiance; alpha, ratio (H, W) float32; gain (3,) float32 the
    object's radiance scale per channel; keep float32, the ratio at and above which a
    pixel with no coverage keeps its bytes (1 − the camera's unchanged darkening: the
    encoding would give them back). A pixel with a shadow only is encoded by a walk from its
    own level.
    """
    y0, y1, x0, x1 = box
    changed = 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            a = alpha[y, x]
            r = ratio[y, x]
            if a <= 0.0 and r >= keep:
                continue
            changed += 1
            for c in range(3):
                z = frame[y, x, c]
                bg = table[z, c] / t
                v = (gain[c] * obj[y, x, c] + (1.0 - a) * r * bg) * t
                out[y, x, c] = encode_near(v, mid[c], z) if a <= 0.0 else \
                    encode(v, mid[c], lut[c], lut_scale)
    return changed

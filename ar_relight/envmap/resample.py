"""Area-weighted (solid-angle) resampling of equirectangular maps to a smaller height.

Each target pixel is the solid-angle-weighted mean of the source radiance over its footprint:

    L_t = sum_s L_s * Omega(s ∩ t) / Omega(t)

An equirect pixel is a product of a u interval and a v interval, and the solid angle of a
product is (length in phi) x (integral of sin(theta) d theta), so the overlap factors into a
column matrix and a row matrix; the map is resampled by two matrix products. The weights of
each source pixel sum to its own solid angle, so the power sum_p L_p Omega_p is kept to float
rounding at any ratio, integer or not, and a lamp smaller than a pixel keeps its power
(point sampling would keep it or drop it depending on where it falls).
"""

from functools import lru_cache

import numpy as np

from ar_relight.core.equirect import check_envmap
from ar_relight.core.errors import ParameterError
from ar_relight.core.validate import check_array, is_integer


def _column_weights(w_src, w_dst):
    """(w_dst, w_src) float64: overlap length of the u intervals / target pixel width.

    Interval ends are integers in units of 1 / (w_src * w_dst), so overlaps are exact and
    coinciding edges give exactly zero (no slivers of rounding)."""
    j = np.arange(w_src)
    k = np.arange(w_dst)[:, None]
    lo = np.maximum(j * w_dst, k * w_src)
    hi = np.minimum((j + 1) * w_dst, (k + 1) * w_src)
    return np.clip(hi - lo, 0, None) / float(w_src)


def _row_weights(h_src, h_dst):
    """(h_dst, h_src) float64: overlap of integral sin(theta) d theta over the row intervals
    / the target row's integral."""
    i = np.arange(h_src)
    k = np.arange(h_dst)[:, None]
    lo = np.maximum(i * h_dst, k * h_src)
    hi = np.minimum((i + 1) * h_dst, (k + 1) * h_src)
    scale = np.pi / (h_src * h_dst)
    a, b = lo * scale, np.maximum(hi, lo) * scale
    # cos a - cos b written as a product: no cancellation for thin bands near the poles.
    overlap = 2.0 * np.sin(0.5 * (a + b)) * np.sin(0.5 * (b - a))
    # The same integer ends and scale as the overlaps, so height == H gives weights of exactly 1.
    t0, t1 = (k * h_src) * scale, ((k + 1) * h_src) * scale
    band = 2.0 * np.sin(0.5 * (t0 + t1)) * np.sin(0.5 * (t1 - t0))
    return overlap / band


def downsample_area(env, height, checked=False):
    """Resample an environment map to ``height`` rows, conserving power.

    Parameters
    ----------
    env : (H, 2H, 3) float array, scene-linear RGB, world frame; finite.
    height : int
        Target height, 1 <= height <= H; any ratio H / height, not only integers.
    checked : the map has been through ``check_envmap`` and its finite check already (a
        lighting rebuild checks it once, ``lighting.prepare``): not scanned again.

    Returns
    -------
    (height, 2 height, 3) float32, scene-linear RGB, world frame: each pixel the
    solid-angle-weighted mean radiance over its footprint. ``height == H`` returns a copy
    equal to ``env``. Computed in float64, so sum L * pixel_solid_angles agrees with the
    source's to float32 rounding of the output.

    Raises
    ------
    InputError
        Naming ``height`` when it is not an integer in [1, H].
    ShapeError
        ``env`` is not (H, 2H, 3) or holds NaN/Inf.
    """
    if not checked:
        env = check_envmap(check_array("env", env, (None, None, 3), finite=True))
    h = env.shape[0]
    if not is_integer(height) or not 1 <= height <= h:
        raise ParameterError("height", f"must be an integer from 1 to the source height {h}, "
                                       f"got {height!r}")
    height = int(height)
    rows = _weights(h, height)[0]  # (height, h)
    if h % height == 0:
        # Whole source columns per target column, all of equal width: the column weights are a
        # box mean, computed as one (the dense product costs 10x more at 512 -> 128).
        tmp = env.reshape(h, 2 * height, h // height, 3).mean(axis=2, dtype=np.float64)
        out = (rows @ tmp.reshape(h, -1)).reshape(height, 2 * height, 3)
        return out.astype(np.float32)
    cols = _weights(h, height)[1]  # (2 height, w)
    # Columns first on (h, 3, w) @ (w, 2 height), then rows on the flattened rest.
    tmp = np.matmul(env.astype(np.float64).transpose(0, 2, 1), cols.T)  # (h, 3, 2 height)
    out = (rows @ tmp.reshape(h, -1)).reshape(height, 3, 2 * height)
    return np.ascontiguousarray(out.transpose(0, 2, 1), dtype=np.float32)


@lru_cache(maxsize=16)
def _weights(h, height):
    """Row and column weight matrices (read-only), cached: a live pipeline resamples every
    captured map from the same size to the same size."""
    rows, cols = _row_weights(h, height), _column_weights(2 * h, 2 * height)
    rows.setflags(write=False)
    cols.setflags(write=False)
    return rows, cols

"""numba kernel of the per-vertex dot products (sparse visibility x interpolated lighting)."""

from functools import cache

import numpy as np


@cache
def dot_kernel():
    """shade(offsets, index, value, open_, rows, weights, lighting, res, order, out).

    For entry v: out[order[v]] = sum_j w_vj * <V_v, L[rows[v, j]]>, j over its 4 lighting rows,
    with V_v the sparse Haar coefficients ``index/value[offsets[v]:offsets[v+1]]``; an open
    vertex's only coefficient is the DC term ``res`` at index 0. float32 products, float64
    accumulation per vertex (a few hundred terms of mixed sign). Entries sorted by grid cell
    (``order`` maps them back to vertices) read the same four 48 KB rows in turn, from cache:
    twice as fast as mesh order on the torus knot.
    """
    import numba as nb

    @nb.njit(parallel=True, cache=True)
    def shade(offsets, index, value, open_, rows, weights, lighting, res, order, out):
        for v in nb.prange(out.shape[0]):
            r0, r1, r2, r3 = rows[v, 0], rows[v, 1], rows[v, 2], rows[v, 3]
            w0, w1, w2, w3 = weights[v, 0], weights[v, 1], weights[v, 2], weights[v, 3]
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            if open_[v]:
                c = np.float32(res)
                for ch in range(3):
                    s = (w0 * lighting[r0, 0, ch] + w1 * lighting[r1, 0, ch]
                         + w2 * lighting[r2, 0, ch] + w3 * lighting[r3, 0, ch])
                    out[order[v], ch] = c * s
                continue
            for e in range(offsets[v], offsets[v + 1]):
                i = index[e]
                c = value[e]
                a0 += c * (w0 * lighting[r0, i, 0] + w1 * lighting[r1, i, 0]
                           + w2 * lighting[r2, i, 0] + w3 * lighting[r3, i, 0])
                a1 += c * (w0 * lighting[r0, i, 1] + w1 * lighting[r1, i, 1]
                           + w2 * lighting[r2, i, 1] + w3 * lighting[r3, i, 1])
                a2 += c * (w0 * lighting[r0, i, 2] + w1 * lighting[r1, i, 2]
                           + w2 * lighting[r2, i, 2] + w3 * lighting[r3, i, 2])
            o = order[v]
            out[o, 0] = a0
            out[o, 1] = a1
            out[o, 2] = a2

    return shade

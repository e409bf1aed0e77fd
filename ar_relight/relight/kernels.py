"""numba kernels of the per-vertex dot products (sparse visibility x interpolated lighting)
and of the split-off point sources.

Importing this module imports numba: the relighters import it when they first shade. The
kernels are module-level functions, compiled once and cached in the user's cache folder
(:mod:`ar_relight.core.numba_cache`).
"""

import numpy as np

from ar_relight.core.numba_cache import numba

nb = numba()  # before any decorator: the cache locator is chosen when a kernel is made


@nb.njit(parallel=True, fastmath=True, nogil=True, cache=True)
def shade(offsets, index, value, open_, rows, weights, lighting, res, order, out):
    for v in nb.prange(out.shape[0]):
        l0, l1 = lighting[rows[v, 0]], lighting[rows[v, 1]]
        l2, l3 = lighting[rows[v, 2]], lighting[rows[v, 3]]
        w0, w1, w2, w3 = weights[v, 0], weights[v, 1], weights[v, 2], weights[v, 3]
        o = order[v]
        if open_[v]:
            for ch in range(3):
                out[o, ch] = res * (w0 * l0[0, ch] + w1 * l1[0, ch] + w2 * l2[0, ch]
                                    + w3 * l3[0, ch])
            continue
        z = np.float32(0.0)
        a00, a01, a02, a10, a11, a12 = z, z, z, z, z, z
        a20, a21, a22, a30, a31, a32 = z, z, z, z, z, z
        for e in range(offsets[v], offsets[v + 1]):
            i, c = index[e], value[e]
            a00 += c * l0[i, 0]
            a01 += c * l0[i, 1]
            a02 += c * l0[i, 2]
            a10 += c * l1[i, 0]
            a11 += c * l1[i, 1]
            a12 += c * l1[i, 2]
            a20 += c * l2[i, 0]
            a21 += c * l2[i, 1]
            a22 += c * l2[i, 2]
            a30 += c * l3[i, 0]
            a31 += c * l3[i, 1]
            a32 += c * l3[i, 2]
        out[o, 0] = w0 * a00 + w1 * a10 + w2 * a20 + w3 * a30
        out[o, 1] = w0 * a01 + w1 * a11 + w2 * a21 + w3 * a31
        out[o, 2] = w0 * a02 + w1 * a12 + w2 * a22 + w3 * a32


def dot_kernel():
    """shade(offsets, index, value, open_, rows, weights, lighting, res, order, out).

    For entry v: out[order[v]] = sum_j w_vj * <V_v, L[rows[v, j]]>, j over its 4 lighting rows,
    with V_v the sparse Haar coefficients ``index/value[offsets[v]:offsets[v+1]]``; an open
    vertex's only coefficient is the DC term ``res`` at index 0. The four dot products are
    accumulated apart in float32 and blended at the end: a few hundred terms, relative
    rounding ~ sqrt(terms) * 6e-8 < 1e-5. Entries sorted by grid cell (``order`` maps them
    back to vertices) read the same four 48 KB rows in turn, from cache: twice as fast as
    mesh order on the torus knot.
    """
    return shade


@nb.njit(parallel=True, fastmath=True, nogil=True, cache=True)
def shade_sources(frames, bits, dirs, power, res, out):
    for v in nb.prange(out.shape[0]):
        r = frames[v]
        a0 = np.float32(0.0)
        a1 = np.float32(0.0)
        a2 = np.float32(0.0)
        for s in range(dirs.shape[0]):
            d0, d1, d2 = dirs[s, 0], dirs[s, 1], dirs[s, 2]
            z = r[2, 0] * d0 + r[2, 1] * d1 + r[2, 2] * d2
            if z <= 0.0:
                continue
            x = r[0, 0] * d0 + r[0, 1] * d1 + r[0, 2] * d2
            y = r[1, 0] * d0 + r[1, 1] * d1 + r[1, 2] * d2
            q = abs(x) + abs(y) + z
            col = min(max(int(((x + y) / q + 1.0) * 0.5 * res), 0), res - 1)
            row = min(max(int(((x - y) / q + 1.0) * 0.5 * res), 0), res - 1)
            t = row * res + col
            if (bits[v, t >> 3] >> (t & 7)) & 1:
                a0 += power[s, 0] * z
                a1 += power[s, 1] * z
                a2 += power[s, 2] * z
        out[v, 0] += a0
        out[v, 1] += a1
        out[v, 2] += a2


def source_kernel():
    """shade_sources(frames, bits, dirs, power, res, out): out[v] += sum over sources s of
    power_s * max(0, n_v . d_s) * V_v(texel of frame_v d_s).

    frames (V, 3, 3) float32 rows (t, b, n); bits (V, N*N/8) uint8, the vertex's visibility
    image bit-packed little-endian (texel t is bit t & 7 of byte t >> 3); dirs (S, 3) and
    power (S, 3) float32; out (V, 3) float32, vertex order.
    """
    return shade_sources

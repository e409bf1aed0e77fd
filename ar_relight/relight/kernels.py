"""numba kernels of the per-vertex dot products (sparse visibility x interpolated lighting)
and of the split-off point sources.

Importing this module imports numba: the relighters import it when they first shade. The
kernels are module-level functions, compiled once and cached in the user's cache folder
(:mod:`ar_relight.core.numba_cache`).
"""

import numpy as np

from ar_relight.core.numba_cache import numba
from ar_relight.lighting.kernels import v_fma, v_lane, v_load3, v_mul, v_zero

nb = numba()  # before any decorator: the cache locator is chosen when a kernel is made


@nb.njit(inline="always")
def _blend(a0, a1, a2, a3, b0, b1, b2, b3, w0, w1, w2, w3):
    """sum_j w_j (a_j + b_j)."""
    acc = v_fma(v_fma(v_mul(a0, w0), w0, b0), w1, a1)
    acc = v_fma(v_fma(acc, w1, b1), w2, a2)
    return v_fma(v_fma(v_fma(acc, w2, b2), w3, a3), w3, b3)


@nb.njit(inline="always")
def _dots(lo, hi, index, value, l0, l1, l2, l3, w0, w1, w2, w3):
    """sum_j w_j <V, L_j> over entries lo:hi. Two sets of accumulators (even and odd
    entries) halve the chain of dependent FMAs."""
    a0, a1, a2, a3 = v_zero(), v_zero(), v_zero(), v_zero()
    b0, b1, b2, b3 = v_zero(), v_zero(), v_zero(), v_zero()
    # Unsigned entry indices: numba adds no negative-index wrap-around to each access.
    lo, hi = np.uint64(lo), np.uint64(hi)
    mid = lo + (hi - lo) // np.uint64(2) * np.uint64(2)
    for e in range(lo, mid, np.uint64(2)):
        i, j = index[e], index[e + np.uint64(1)]
        c = value[e]
        d = value[e + np.uint64(1)]
        a0 = v_fma(a0, c, v_load3(l0, i))
        b0 = v_fma(b0, d, v_load3(l0, j))
        a1 = v_fma(a1, c, v_load3(l1, i))
        b1 = v_fma(b1, d, v_load3(l1, j))
        a2 = v_fma(a2, c, v_load3(l2, i))
        b2 = v_fma(b2, d, v_load3(l2, j))
        a3 = v_fma(a3, c, v_load3(l3, i))
        b3 = v_fma(b3, d, v_load3(l3, j))
    for e in range(mid, hi):
        i = index[e]
        c = value[e]
        a0 = v_fma(a0, c, v_load3(l0, i))
        a1 = v_fma(a1, c, v_load3(l1, i))
        a2 = v_fma(a2, c, v_load3(l2, i))
        a3 = v_fma(a3, c, v_load3(l3, i))
    return _blend(a0, a1, a2, a3, b0, b1, b2, b3, w0, w1, w2, w3)


@nb.njit(inline="always")
def _dots_coarse(lo, hi, index, value, l0, l1, l2, l3, w0, w1, w2, w3, shift, cshift):
    """:func:`_dots` with each position i of the N x N layout (N = 2^shift) read at its
    place in the n x n corner's own layout (n = 2^cshift)."""
    shift, cshift = np.uint64(shift), np.uint64(cshift)
    mask = (np.uint64(1) << cshift) - np.uint64(1)
    a0, a1, a2, a3 = v_zero(), v_zero(), v_zero(), v_zero()
    b0, b1, b2, b3 = v_zero(), v_zero(), v_zero(), v_zero()
    # Unsigned entry indices: numba adds no negative-index wrap-around to each access.
    lo, hi = np.uint64(lo), np.uint64(hi)
    mid = lo + (hi - lo) // np.uint64(2) * np.uint64(2)
    for e in range(lo, mid, np.uint64(2)):
        i, j = np.uint64(index[e]), np.uint64(index[e + np.uint64(1)])
        c = value[e]
        d = value[e + np.uint64(1)]
        i = ((i >> shift) << cshift) | (i & mask)
        j = ((j >> shift) << cshift) | (j & mask)
        a0 = v_fma(a0, c, v_load3(l0, i))
        b0 = v_fma(b0, d, v_load3(l0, j))
        a1 = v_fma(a1, c, v_load3(l1, i))
        b1 = v_fma(b1, d, v_load3(l1, j))
        a2 = v_fma(a2, c, v_load3(l2, i))
        b2 = v_fma(b2, d, v_load3(l2, j))
        a3 = v_fma(a3, c, v_load3(l3, i))
        b3 = v_fma(b3, d, v_load3(l3, j))
    for e in range(mid, hi):
        i = np.uint64(index[e])
        c = value[e]
        i = ((i >> shift) << cshift) | (i & mask)
        a0 = v_fma(a0, c, v_load3(l0, i))
        a1 = v_fma(a1, c, v_load3(l1, i))
        a2 = v_fma(a2, c, v_load3(l2, i))
        a3 = v_fma(a3, c, v_load3(l3, i))
    return _blend(a0, a1, a2, a3, b0, b1, b2, b3, w0, w1, w2, w3)


@nb.njit(inline="always")
def _open_dc(l0, l1, l2, l3, w0, w1, w2, w3, res):
    """An open vertex's only coefficient, the DC term N, against the four rows."""
    dc = np.float32(res)
    acc = v_mul(v_load3(l0, 0), w0 * dc)
    acc = v_fma(acc, w1 * dc, v_load3(l1, 0))
    acc = v_fma(acc, w2 * dc, v_load3(l2, 0))
    return v_fma(acc, w3 * dc, v_load3(l3, 0))


@nb.njit(parallel=True, nogil=True, cache=True)
def shade(offsets, index, value, open_, rows, weights, lighting, res, order, out):
    for v in nb.prange(out.shape[0]):
        l0, l1 = lighting[rows[v, 0]], lighting[rows[v, 1]]
        l2, l3 = lighting[rows[v, 2]], lighting[rows[v, 3]]
        w0, w1, w2, w3 = weights[v, 0], weights[v, 1], weights[v, 2], weights[v, 3]
        if open_[v]:
            acc = _open_dc(l0, l1, l2, l3, w0, w1, w2, w3, res)
        else:
            acc = _dots(offsets[v], offsets[v + 1], index, value, l0, l1, l2, l3, w0, w1,
                        w2, w3)
        o = order[v]
        out[o, 0] = v_lane(acc, 0)
        out[o, 1] = v_lane(acc, 1)
        out[o, 2] = v_lane(acc, 2)


@nb.njit(inline="always")
def _dots_one(lo, hi, index, value, light):
    """<V, L> over entries lo:hi against one lighting row (two accumulators, as _dots)."""
    a, b = v_zero(), v_zero()
    lo, hi = np.uint64(lo), np.uint64(hi)
    mid = lo + (hi - lo) // np.uint64(2) * np.uint64(2)
    for e in range(lo, mid, np.uint64(2)):
        a = v_fma(a, value[e], v_load3(light, index[e]))
        b = v_fma(b, value[e + np.uint64(1)], v_load3(light, index[e + np.uint64(1)]))
    for e in range(mid, hi):
        a = v_fma(a, value[e], v_load3(light, index[e]))
    return v_fma(a, np.float32(1.0), b)


@nb.njit(parallel=True, nogil=True, cache=True)
def shade_one(offsets, index, value, open_, light, res, out):
    for v in nb.prange(out.shape[0]):
        if open_[v]:
            acc = v_mul(v_load3(light, 0), np.float32(res))
        else:
            acc = _dots_one(offsets[v], offsets[v + 1], index, value, light)
        out[v, 0] = v_lane(acc, 0)
        out[v, 1] = v_lane(acc, 1)
        out[v, 2] = v_lane(acc, 2)


def one_row_kernel():
    """``shade_one(offsets, index, value, open_, light, res, out)``: out[v] = <V_v, L> for
    every entry v against one lighting row ``light`` (N*N, 3) float32 (the shadow plane's
    vertices, which share the normal +Z): :func:`dot_kernel`'s ``shade`` with one row instead
    of four blended, a quarter of its loads."""
    return shade_one


@nb.njit(parallel=True, nogil=True, cache=True)
def shade_coarse(offsets, count, index, value, open_, rows, weights, lighting, res, shift,
                 cshift, order, out):
    for v in nb.prange(out.shape[0]):
        l0, l1 = lighting[rows[v, 0]], lighting[rows[v, 1]]
        l2, l3 = lighting[rows[v, 2]], lighting[rows[v, 3]]
        w0, w1, w2, w3 = weights[v, 0], weights[v, 1], weights[v, 2], weights[v, 3]
        if open_[v]:
            acc = _open_dc(l0, l1, l2, l3, w0, w1, w2, w3, res)
        else:
            acc = _dots_coarse(offsets[v], offsets[v] + count[v], index, value, l0, l1, l2,
                               l3, w0, w1, w2, w3, shift, cshift)
        o = order[v]
        out[o, 0] = v_lane(acc, 0)
        out[o, 1] = v_lane(acc, 1)
        out[o, 2] = v_lane(acc, 2)


def dot_kernel():
    """(shade, shade_coarse): the per-vertex dot products.

    ``shade(offsets, index, value, open_, rows, weights, lighting, res, order, out)``: for
    entry v, out[order[v]] = sum_j w_vj * <V_v, L[rows[v, j]]>, j over its 4 lighting rows
    (lighting (K, N*N, 3) float32), with V_v the sparse Haar coefficients
    ``index/value[offsets[v]:offsets[v+1]]``; an open vertex's only coefficient is the DC
    term ``res`` (N) at index 0.

    ``shade_coarse(offsets, count, index, value, open_, rows, weights, lighting, res, shift,
    cshift, order, out)``: the same over only each vertex's first ``count[v]`` entries (its
    coarse ones), position i of the N x N layout (N = 2^shift) read at row
    ``((i >> shift) << cshift) | (i & (2^cshift - 1))`` of a coarse lighting (K, n*n, 3),
    n = 2^cshift.

    The four dot products are accumulated apart in float32, each as one four-lane FMA per
    coefficient (RGB and an unused lane), and blended at the end: a few hundred terms,
    relative rounding ~ sqrt(terms) * 6e-8 < 1e-5. Entries sorted by grid cell (``order``
    maps them back to vertices) read the same four rows in turn, from cache.
    """
    return shade, shade_coarse


@nb.njit(parallel=True, nogil=True, cache=True)
def coarse_first(offsets, index, res_shift, coarse_res, perm, n_coarse):
    for v in nb.prange(len(offsets) - 1):
        lo, hi = offsets[v], offsets[v + 1]
        k = lo
        for e in range(lo, hi):
            i = np.int64(index[e])
            if (i >> res_shift) < coarse_res and (i & ((1 << res_shift) - 1)) < coarse_res:
                perm[k] = e
                k += 1
        n_coarse[v] = k - lo
        for e in range(lo, hi):
            i = np.int64(index[e])
            if not ((i >> res_shift) < coarse_res and
                    (i & ((1 << res_shift) - 1)) < coarse_res):
                perm[k] = e
                k += 1


def coarse_first_kernel():
    """coarse_first(offsets, index, res_shift, coarse_res, perm, n_coarse): per vertex v of a
    CSR transfer (N = 2^res_shift), perm[offsets[v]:offsets[v+1]] lists its entries whose
    position (row, col) lies in the coarse_res x coarse_res corner first, then the rest, each
    group in its stored order; n_coarse[v] counts the first group."""
    return coarse_first


@nb.njit(inline="always")
def _texel_open(bits, v, x, y, z, res):
    """1 where the local direction (x, y, z), z > 0, falls on an open texel of vertex v's
    bit-packed octahedral visibility image (``core.hemisphere``'s texels), else 0."""
    q = abs(x) + abs(y) + z
    col = min(max(int(((x + y) / q + 1.0) * 0.5 * res), 0), res - 1)
    row = min(max(int(((x - y) / q + 1.0) * 0.5 * res), 0), res - 1)
    t = row * res + col
    return (bits[v, t >> 3] >> (t & 7)) & 1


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
            if _texel_open(bits, v, x, y, z, res):
                a0 += power[s, 0] * z
                a1 += power[s, 1] * z
                a2 += power[s, 2] * z
        out[v, 0] += a0
        out[v, 1] += a1
        out[v, 2] += a2


@nb.njit(parallel=True, fastmath=True, nogil=True, cache=True)
def source_visibility(frames, bits, dirs, res, out):
    for v in nb.prange(out.shape[0]):
        r = frames[v]
        for s in range(dirs.shape[0]):
            d0, d1, d2 = dirs[s, 0], dirs[s, 1], dirs[s, 2]
            z = r[2, 0] * d0 + r[2, 1] * d1 + r[2, 2] * d2
            if z <= 0.0:
                out[v, s] = 0.0
                continue
            x = r[0, 0] * d0 + r[0, 1] * d1 + r[0, 2] * d2
            y = r[1, 0] * d0 + r[1, 1] * d1 + r[1, 2] * d2
            out[v, s] = np.float32(_texel_open(bits, v, x, y, z, res))


@nb.njit(parallel=True, fastmath=True, nogil=True, cache=True)
def lobe_visibility(frames, bits, positions, eye, xi, alpha, res, out):
    a2 = alpha * alpha
    for v in nb.prange(out.shape[0]):
        r = frames[v]
        w0 = eye[0] - positions[v, 0]
        w1 = eye[1] - positions[v, 1]
        w2 = eye[2] - positions[v, 2]
        norm = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
        if norm <= 0.0:
            out[v] = 1.0
            continue
        vx = (r[0, 0] * w0 + r[0, 1] * w1 + r[0, 2] * w2) / norm
        vy = (r[1, 0] * w0 + r[1, 1] * w1 + r[1, 2] * w2) / norm
        vz = (r[2, 0] * w0 + r[2, 1] * w1 + r[2, 2] * w2) / norm
        if vz <= 0.0:  # seen from behind: not drawn from here
            out[v] = 1.0
            continue
        seen = 0
        total = 0
        for k in range(xi.shape[0]):
            c = np.sqrt((1.0 - xi[k, 0]) / (1.0 + (a2 - 1.0) * xi[k, 0]))
            s = np.sqrt(max(0.0, 1.0 - c * c))
            phi = 2.0 * np.pi * xi[k, 1]
            hx, hy, hz = s * np.cos(phi), s * np.sin(phi), c
            vh = vx * hx + vy * hy + vz * hz
            x, y, z = 2.0 * vh * hx - vx, 2.0 * vh * hy - vy, 2.0 * vh * hz - vz
            if z <= 0.0:
                continue
            total += 1
            seen += _texel_open(bits, v, x, y, z, res)
        out[v] = seen / total if total > 0 else 1.0


def lobe_kernel():
    """lobe_visibility(frames, bits, positions, eye, xi, alpha, res, out): out[v] = the share
    of vertex v's reflection lobe, seen from ``eye``, that its visibility image leaves open:
    half vectors drawn by GGX of width ``alpha`` about its normal at the points ``xi`` (S, 2),
    each reflecting the view into a direction l; of those above the horizon, the share whose
    texel is open (1 where none is, or the vertex faces away). positions (V, 3), eye (3,)
    float32 world frame; the rest as :func:`source_kernel`. out (V,) float32."""
    return lobe_visibility


def visibility_kernel():
    """source_visibility(frames, bits, dirs, res, out): out[v, s] = 1 where vertex v sees
    direction s (above its horizon, its visibility image's texel open; the lookup of
    :func:`source_kernel`), else 0. out (V, S) float32."""
    return source_visibility


def source_kernel():
    """shade_sources(frames, bits, dirs, power, res, out): out[v] += sum over sources s of
    power_s * max(0, n_v . d_s) * V_v(texel of frame_v d_s).

    frames (V, 3, 3) float32 rows (t, b, n); bits (V, N*N/8) uint8, the vertex's visibility
    image bit-packed little-endian (texel t is bit t & 7 of byte t >> 3); dirs (S, 3) and
    power (S, 3) float32; out (V, 3) float32, vertex order.
    """
    return shade_sources

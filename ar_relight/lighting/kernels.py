"""numba kernels of the lighting stage: texel footprints, their integration, 2D Haar.

Every kernel runs over normals in parallel; the arrays crossing into them are float32 (radiance,
weights) and int32/uint16 (indices), cast once by the callers.

Importing this module imports numba (about half a second): the lighting stage imports it when
a kernel is first needed. The kernels are module-level functions, compiled once and cached in
the user's cache folder (:mod:`ar_relight.core.numba_cache`, which says why no kernel may
close over another).
"""

import numpy as np

from ar_relight.core.numba_cache import numba

nb = numba()  # before any decorator: the cache locator is chosen when a kernel is made


@nb.njit(inline="always")
def _texel(r, d0, d1, d2, res):
    x = r[0, 0] * d0 + r[0, 1] * d1 + r[0, 2] * d2
    y = r[1, 0] * d0 + r[1, 1] * d1 + r[1, 2] * d2
    z = r[2, 0] * d0 + r[2, 1] * d1 + r[2, 2] * d2
    s = abs(x) + abs(y) + z
    u = (x + y) / s
    v = (x - y) / s
    col = min(max(int((u + 1.0) * 0.5 * res), 0), res - 1)
    row = min(max(int((v + 1.0) * 0.5 * res), 0), res - 1)
    return z, row * res + col


@nb.njit(parallel=True, nogil=True, cache=True)
def count(frames, centre, reach, sub_dir, res):
    k_n, p_n, s_n = frames.shape[0], sub_dir.shape[0], sub_dir.shape[1]
    counts = np.zeros(k_n, np.int64)
    for k in nb.prange(k_n):
        r = frames[k]
        seen = np.empty(s_n, np.int64)
        c = 0
        for p in range(p_n):
            nz = r[2, 0] * centre[p, 0] + r[2, 1] * centre[p, 1] + r[2, 2] * centre[p, 2]
            if nz < -reach[p]:
                continue  # the whole pixel is below this horizon
            m = 0
            for s in range(s_n):
                z, t = _texel(r, sub_dir[p, s, 0], sub_dir[p, s, 1], sub_dir[p, s, 2], res)
                if z <= 0.0:
                    continue
                new = True
                for q in range(m):
                    if seen[q] == t:
                        new = False
                        break
                if new:
                    seen[m] = t
                    m += 1
            c += m
        counts[k] = c
    return counts


@nb.njit(parallel=True, nogil=True, cache=True)
def fill(frames, centre, reach, sub_dir, sub_omega, res, offsets, pix, tex, wgt):
    k_n, p_n, s_n = frames.shape[0], sub_dir.shape[0], sub_dir.shape[1]
    for k in nb.prange(k_n):
        r = frames[k]
        seen = np.empty(s_n, np.int64)
        acc = np.empty(s_n, np.float64)
        e = offsets[k]
        for p in range(p_n):
            nz = r[2, 0] * centre[p, 0] + r[2, 1] * centre[p, 1] + r[2, 2] * centre[p, 2]
            if nz < -reach[p]:
                continue
            m = 0
            for s in range(s_n):
                z, t = _texel(r, sub_dir[p, s, 0], sub_dir[p, s, 1], sub_dir[p, s, 2], res)
                if z <= 0.0:
                    continue
                w = sub_omega[p, s] * z
                q = 0
                while q < m and seen[q] != t:
                    q += 1
                if q == m:
                    seen[m] = t
                    acc[m] = 0.0
                    m += 1
                acc[q] += w
            for q in range(m):
                pix[e] = p
                tex[e] = seen[q]
                wgt[e] = acc[q]
                e += 1


def footprint_kernels():
    """(count, fill) kernels that build the per-normal texel footprint lists.

    For normal k, every sub-sample s of environment pixel p with direction d (world frame)
    above the horizon of n_k lands in the hemisphere texel of R_k d; its weight is its solid
    angle times cos = n_k . d. Sub-samples of one pixel landing in one texel are merged, so the
    list holds one entry (pixel, texel, weight) per overlap.
    """
    return count, fill


_HALF = np.float32(0.5)  # a float32 constant: the Haar sums stay float32


@nb.njit(inline="always")
def _integrate(a_buf, lo, hi, pix, tex, wgt, env):
    a_buf[:] = 0.0  # planar (3, N*N): the Haar passes below then run on unit strides
    for e in range(lo, hi):
        p, t, w = pix[e], tex[e], wgt[e]
        a_buf[0, t] += w * env[p, 0]
        a_buf[1, t] += w * env[p, 1]
        a_buf[2, t] += w * env[p, 2]


@nb.njit(inline="always")
def _haar(a_buf, b_buf, dst, res):
    """One pass per level: each 2x2 block of the current averages (a b / c d) gives
    its average (a+b+c+d)/2 and the details (a-b+c-d)/2, (a+b-c-d)/2, (a-b-c+d)/2 at
    their Mallat positions: the row step then the column step of haar2d, fused. Reads
    a_buf (3, N*N) (compact s x s blocks), writes dst (N*N, 3) interleaved."""
    s = res
    src, nxt = a_buf, b_buf
    while s > 1:
        h = s // 2
        for ch in range(3):
            for r in range(h):
                top, bot = (2 * r) * s, (2 * r + 1) * s
                for c in range(h):
                    a = src[ch, top + 2 * c]
                    b = src[ch, top + 2 * c + 1]
                    cc = src[ch, bot + 2 * c]
                    d = src[ch, bot + 2 * c + 1]
                    nxt[ch, r * h + c] = (a + b + cc + d) * _HALF
                    dst[r * res + h + c, ch] = (a - b + cc - d) * _HALF
                    dst[(h + r) * res + c, ch] = (a + b - cc - d) * _HALF
                    dst[(h + r) * res + h + c, ch] = (a - b - cc + d) * _HALF
        src, nxt = nxt, src
        s = h
    for ch in range(3):
        dst[0, ch] = src[ch, 0]


@nb.njit(parallel=True, nogil=True, cache=True)
def integrate(offsets, pix, tex, wgt, env, out):
    for k in nb.prange(out.shape[0]):
        a_buf = np.empty((3, out.shape[1]), np.float32)
        _integrate(a_buf, offsets[k], offsets[k + 1], pix, tex, wgt, env)
        o = out[k]
        for t in range(out.shape[1]):
            for ch in range(3):
                o[t, ch] = a_buf[ch, t]


@nb.njit(parallel=True, nogil=True, cache=True)
def haar(out, res):
    for k in nb.prange(out.shape[0]):
        o = out[k]
        a_buf = np.empty((3, res * res), np.float32)
        for t in range(res * res):
            for ch in range(3):
                a_buf[ch, t] = o[t, ch]
        _haar(a_buf, np.empty_like(a_buf), o, res)


@nb.njit(parallel=True, nogil=True, cache=True)
def fused(offsets, pix, tex, wgt, env, out, res):
    for k in nb.prange(out.shape[0]):
        a_buf = np.empty((3, res * res), np.float32)
        b_buf = np.empty((3, res * res), np.float32)
        _integrate(a_buf, offsets[k], offsets[k + 1], pix, tex, wgt, env)
        _haar(a_buf, b_buf, out[k], res)


def lighting_kernels():
    """(integrate, haar, fused) kernels over out (K, N*N, 3) float32.

    ``integrate``: out[k, t] = sum of weight * env[pixel] over normal k's entries in texel t.
    ``haar``: in place, the orthonormal non-standard 2D Haar of each row, with the layout and
    steps of :func:`ar_relight.core.haar.haar2d` (row-major texels, Mallat layout).
    ``fused``: both per normal while its 48 KB image is still in cache (the fast path; the
    separate kernels exist to time the two stages apart).
    """
    return integrate, haar, fused


@nb.njit(parallel=True, nogil=True, cache=True)
def truncate(out, keep, lum):
    m = out.shape[1]
    for k in nb.prange(out.shape[0]):
        o = out[k]
        mag = np.abs(o[:, 0] * lum[0] + o[:, 1] * lum[1] + o[:, 2] * lum[2])
        thr = np.partition(mag, m - keep)[m - keep]
        above = 0
        for i in range(m):
            if mag[i] > thr:
                above += 1
        ties = keep - above
        for i in range(m):
            if mag[i] > thr:
                continue
            if mag[i] == thr and ties > 0:
                ties -= 1
                continue
            o[i, 0] = 0.0
            o[i, 1] = 0.0
            o[i, 2] = 0.0


def truncate_kernel():
    """truncate(out (K, M, 3), keep, luminance (3,)): per row, zero all but the ``keep``
    coefficients of largest |luminance| (ties at the threshold kept in index order)."""
    return truncate

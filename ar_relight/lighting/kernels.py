"""numba kernels of the lighting stage: texel footprints, their integration, 2D Haar.

Every kernel runs over normals in parallel; the arrays crossing into them are float32 (radiance,
weights) and int32/uint16 (indices), cast once by the callers.
"""

import math
from functools import cache

import numpy as np


@cache
def _numba():
    import numba

    return numba


@cache
def footprint_kernels():
    """(count, fill) kernels that build the per-normal texel footprint lists.

    For normal k, every sub-sample s of environment pixel p with direction d (world frame)
    above the horizon of n_k lands in the hemisphere texel of R_k d; its weight is its solid
    angle times cos = n_k . d. Sub-samples of one pixel landing in one texel are merged, so the
    list holds one entry (pixel, texel, weight) per overlap.
    """
    nb = _numba()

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

    @nb.njit(parallel=True, cache=True)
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

    @nb.njit(parallel=True, cache=True)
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

    return count, fill


@cache
def lighting_kernels():
    """(integrate, haar, fused) kernels over out (K, N*N, 3) float32.

    ``integrate``: out[k, t] = sum of weight * env[pixel] over normal k's entries in texel t.
    ``haar``: in place, the orthonormal non-standard 2D Haar of each row, with the layout and
    steps of :func:`ar_relight.core.haar.haar2d` (row-major texels, Mallat layout).
    ``fused``: both per normal while its 48 KB image is still in cache (the fast path; the
    separate kernels exist to time the two stages apart).
    """
    nb = _numba()
    inv = np.float32(1.0 / math.sqrt(2.0))

    @nb.njit(inline="always")
    def _integrate(o, a, b, pix, tex, wgt, env):
        o[:] = 0.0
        for e in range(a, b):
            p, t, w = pix[e], tex[e], wgt[e]
            o[t, 0] += w * env[p, 0]
            o[t, 1] += w * env[p, 1]
            o[t, 2] += w * env[p, 2]

    @nb.njit(inline="always")
    def _haar(x, tmp, res):
        s = res
        while s > 1:
            h = s // 2
            for r in range(s):  # along rows: pairs of columns
                base = r * res
                for c in range(h):
                    for ch in range(3):
                        a = x[base + 2 * c, ch]
                        b = x[base + 2 * c + 1, ch]
                        tmp[c, ch] = (a + b) * inv
                        tmp[h + c, ch] = (a - b) * inv
                for c in range(s):
                    for ch in range(3):
                        x[base + c, ch] = tmp[c, ch]
            for r in range(h):  # along columns: pairs of rows, a row at a time
                lo, hi = (2 * r) * res, (2 * r + 1) * res
                for c in range(s):
                    for ch in range(3):
                        a = x[lo + c, ch]
                        b = x[hi + c, ch]
                        tmp[r * s + c, ch] = (a + b) * inv
                        tmp[(h + r) * s + c, ch] = (a - b) * inv
            for r in range(s):
                for c in range(s):
                    for ch in range(3):
                        x[r * res + c, ch] = tmp[r * s + c, ch]
            s = h

    @nb.njit(parallel=True, cache=True)
    def integrate(offsets, pix, tex, wgt, env, out):
        for k in nb.prange(out.shape[0]):
            _integrate(out[k], offsets[k], offsets[k + 1], pix, tex, wgt, env)

    @nb.njit(parallel=True, cache=True)
    def haar(out, res):
        for k in nb.prange(out.shape[0]):
            _haar(out[k], np.empty((res * res, 3), np.float32), res)

    @nb.njit(parallel=True, cache=True)
    def fused(offsets, pix, tex, wgt, env, out, res):
        for k in nb.prange(out.shape[0]):
            buf = np.empty((res * res, 3), np.float32)
            tmp = np.empty((res * res, 3), np.float32)
            _integrate(buf, offsets[k], offsets[k + 1], pix, tex, wgt, env)
            _haar(buf, tmp, res)
            out[k] = buf

    return integrate, haar, fused

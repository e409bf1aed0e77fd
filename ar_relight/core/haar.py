"""Orthonormal 2D Haar wavelets, non-standard decomposition, batched.

Convention
----------
Stollnitz, DeRose and Salesin's non-standard construction: at each level one averaging and
differencing step along rows, then one along columns, on the top-left s x s block, s = N,
N/2, ..., 2; coefficients stay in place (Mallat layout of the N x N array). Steps use
(a + b)/sqrt(2), (a - b)/sqrt(2), so the transform is orthonormal: Parseval holds and the
inverse is the transpose.
"""

import numpy as np

from ar_relight.core.validate import check_array

_S = np.sqrt(0.5)


def _check(x):
    x = np.asarray(x)
    check_array("x", x, (*x.shape[:-2], x.shape[-1], x.shape[-1]))
    n = x.shape[-1]
    if n < 1 or n & (n - 1):
        check_array("x", x, (*x.shape[:-2], "power of two", "power of two"))
    return x


def haar2d(x):
    """Forward transform of (..., N, N) arrays (N a power of two); float32 stays float32."""
    out = np.array(_check(x), dtype=np.result_type(x, np.float32), copy=True)
    s = out.shape[-1]
    while s > 1:
        h = s // 2
        blk = out[..., :s, :s].copy()
        a, b = blk[..., :, 0::2], blk[..., :, 1::2]
        np.add(a, b, out=out[..., :s, :h])
        np.subtract(a, b, out=out[..., :s, h:s])
        blk = out[..., :s, :s].copy()
        a, b = blk[..., 0::2, :], blk[..., 1::2, :]
        np.add(a, b, out=out[..., :h, :s])
        np.subtract(a, b, out=out[..., h:s, :s])
        out[..., :s, :s] *= 0.5  # two steps of 1/sqrt(2)
        s = h
    return out


def ihaar2d(c):
    """Inverse of :func:`haar2d`."""
    out = np.array(_check(c), dtype=np.result_type(c, np.float32), copy=True)
    n = out.shape[-1]
    s = 2
    while s <= n:
        h = s // 2
        blk = out[..., :s, :s]
        lo, hi = blk[..., :h, :].copy(), blk[..., h:, :].copy()
        blk[..., 0::2, :], blk[..., 1::2, :] = (lo + hi) * _S, (lo - hi) * _S
        lo, hi = blk[..., :, :h].copy(), blk[..., :, h:].copy()
        blk[..., :, 0::2], blk[..., :, 1::2] = (lo + hi) * _S, (lo - hi) * _S
        s *= 2
    return out

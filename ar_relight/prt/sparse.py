"""Sparse per-vertex Haar coefficients: exactly the non-zero ones, or the k largest.

Layout (CSR): vertex i owns ``index[offsets[i]:offsets[i+1]]`` (uint16 positions in the
flattened res x res Mallat layout) and the matching ``value`` (float32). ``open[i]`` marks a
fully open hemisphere: it stores no coefficients, its transform being known (one DC term,
value res, with the orthonormal transform).
"""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.frame import CHARTS
from ar_relight.core.haar import haar2d, ihaar2d

# A binary image's Haar coefficients are exact sums of +-1 * 2^(-level) terms; anything below
# this is float32 rounding of what is exactly zero.
ZERO_TOL = 1e-5


@dataclass
class SparseTransfer:
    """Every vertex's visibility transfer: its binary hemisphere image (N x N texels of the
    octahedral map in ``frame(n_v, charts)``, 1 = open) as orthonormal 2D Haar coefficients,
    kept sparse (module docstring for the layout).

    Attributes
    ----------
    res : int, N (a power of two; 64 by default).
    offsets : (V + 1,) int64, vertex i's entries are ``offsets[i]:offsets[i + 1]``.
    index : (nnz,) uint16, each entry's position in the flattened N x N Mallat layout.
    value : (nnz,) float32, the coefficient (dimensionless: the images are 0/1).
    open : (V,) bool, a fully open hemisphere: no entries, its transform is one DC term N.
    charts : int, 1 or 2, the ``core.frame.frame(n, charts)`` the images are in; the lighting
        must be computed in the same frames.
    """

    res: int
    offsets: np.ndarray
    index: np.ndarray
    value: np.ndarray
    open: np.ndarray
    charts: int = CHARTS

    @property
    def n_vertices(self):
        return len(self.open)

    @property
    def nbytes(self):
        return sum(a.nbytes for a in (self.offsets, self.index, self.value, self.open))

    def dense(self, rows=None):
        """Coefficients (V, res, res) float32 (open vertices: their DC term)."""
        rows = np.arange(self.n_vertices) if rows is None else np.asarray(rows)
        out = np.zeros((len(rows), self.res * self.res), np.float32)
        for k, i in enumerate(rows):
            a, b = self.offsets[i], self.offsets[i + 1]
            out[k, self.index[a:b]] = self.value[a:b]
        out[self.open[rows], 0] = self.res
        return out.reshape(len(rows), self.res, self.res)

    def truncated(self, k):
        """The same transfer keeping only each vertex's k largest-magnitude coefficients (the
        ones ``precompute(topk=k)`` would have kept), in their stored order."""
        counts = np.diff(self.offsets)
        owner = np.repeat(np.arange(self.n_vertices), counts)
        order = np.lexsort((-np.abs(self.value), owner))  # by vertex, then largest first
        rank = np.empty(len(order), np.int64)
        rank[order] = np.arange(len(order)) - np.repeat(self.offsets[:-1], counts)
        keep = rank < k
        offsets = np.zeros_like(self.offsets)
        np.cumsum(np.minimum(counts, k), out=offsets[1:])
        return SparseTransfer(self.res, offsets, self.index[keep], self.value[keep],
                              self.open, self.charts)

    def visibility(self, rows=None):
        """Reconstructed visibility images (V, res, res) float32."""
        return ihaar2d(self.dense(rows))


def sparsify(vis, topk=None):
    """Visibility images (B, res, res) uint8 → per-vertex sparse coefficient lists.

    Returns (counts (B,) int64, index (nnz,) uint16, value (nnz,) float32, open (B,) bool).
    """
    b, res, _ = vis.shape
    is_open = vis.reshape(b, -1).min(axis=1) == 1
    coef = haar2d(vis[~is_open].astype(np.float32)).reshape(-1, res * res)
    mask = np.abs(coef) > ZERO_TOL
    if topk is not None and topk < res * res:
        order = np.argsort(-np.abs(coef), axis=1, kind="stable")[:, :topk]
        top = np.zeros_like(mask)
        np.put_along_axis(top, order, True, axis=1)
        mask &= top
    counts = np.zeros(b, np.int64)
    counts[~is_open] = mask.sum(axis=1)
    rows, cols = np.nonzero(mask)
    return counts, cols.astype(np.uint16), coef[rows, cols].astype(np.float32), is_open


def assemble(parts, res, charts=CHARTS):
    """Join per-chunk results of :func:`sparsify`, in order."""
    counts = np.concatenate([p[0] for p in parts])
    offsets = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    return SparseTransfer(res, offsets, np.concatenate([p[1] for p in parts]),
                          np.concatenate([p[2] for p in parts]),
                          np.concatenate([p[3] for p in parts]), charts)

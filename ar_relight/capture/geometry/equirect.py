"""``equirect``: the file of a level 360 camera, or any full panorama.

Orientation: the file's forward (its centre column) is azimuth yaw, its columns run clockwise
(``core.equirect.from_file``); the map is the file turned by yaw. The inverse mapping is an
exact area resampling (row and column weights), not the sub-sampled reads of
``geometry.mapper``: a panorama already is a map.
"""

import copy
from dataclasses import dataclass

import numpy as np

from ar_relight.capture.geometry.base import YAW, Geometry, GeometryResult, level_frame
from ar_relight.capture.geometry.mapper import GeometryMapper
from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.equirect import file_columns, pixel_solid_angles
from ar_relight.core.errors import InputError


@dataclass(frozen=True, eq=False)
class EquirectMapper:
    """The equirect geometry's area resampling for one file size: row and column weight
    matrices (float32 CSR, rows sum to 1) and their patterns for the lower bounds; the same
    ``apply`` / ``apply_photos`` / ``nbytes`` as :class:`GeometryMapper`."""

    geometry: str
    height: int
    shapes: tuple
    rows: object
    cols: object
    rows_read: object
    cols_read: object
    omega: np.ndarray
    stats: dict
    notes: tuple

    @property
    def nbytes(self):
        return int(sum(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
                       for m in (self.rows, self.cols, self.rows_read, self.cols_read))
                   + self.omega.nbytes)

    apply = GeometryMapper.apply
    apply_photos = GeometryMapper.apply_photos

    def _apply(self, photos):
        (radiance, lower), = photos
        h_src, w_src = self.shapes[0]
        height = self.height
        tmp = np.asarray(self.rows @ radiance.reshape(h_src, -1)).reshape(height, w_src, 3)
        env = np.stack([np.asarray(self.cols @ tmp[..., c].T).T for c in range(3)], axis=-1)
        lw = np.asarray(self.cols_read @ np.asarray(
            self.rows_read @ lower.astype(np.float32)).T).T > 0
        stats = copy.deepcopy(self.stats)
        stats["lower_fraction"] = float(self.omega[lw].sum() / (4 * np.pi))
        return GeometryResult(np.ascontiguousarray(env, np.float32), lw,
                              np.zeros((height, 2 * height), bool), stats, list(self.notes))

def _column_overlaps(w_src, w_dst, shift):
    """(w_dst, w_src) float64: share of target column k (u_world in [k, k+1] / w_dst) that
    source column j covers, the source turned by ``shift`` of a turn (u_world = u_src +
    shift); rows sum to 1."""
    lo = ((np.arange(w_dst) / w_dst - shift) % 1.0)[:, None]
    hi = lo + 1.0 / w_dst
    s0 = np.arange(w_src)[None, :] / w_src
    s1 = s0 + 1.0 / w_src
    ov = sum(np.clip(np.minimum(hi, s1 + p) - np.maximum(lo, s0 + p), 0.0, None)
             for p in (0.0, 1.0))
    ov[ov < 1e-9 / max(w_src, w_dst)] = 0.0  # rounding slivers where edges coincide
    return ov / ov.sum(axis=1, keepdims=True)


def _row_overlaps(h_src, h_dst):
    """(h_dst, h_src) float64: the integral of sin(theta) over the overlap of the rows /
    the target row's integral (an equirect pixel's solid angle factors into its u length
    and this)."""
    i = np.arange(h_src)[None, :]
    k = np.arange(h_dst)[:, None]
    lo = np.maximum(i * h_dst, k * h_src)
    hi = np.maximum(np.minimum((i + 1) * h_dst, (k + 1) * h_src), lo)
    scale = np.pi / (h_src * h_dst)
    a, b = lo * scale, hi * scale
    ov = 2.0 * np.sin(0.5 * (a + b)) * np.sin(0.5 * (b - a))  # cos a - cos b, no cancellation
    return ov / ov.sum(axis=1, keepdims=True)


class Equirect(Geometry):
    name = "equirect"
    help = ("a 360 camera's equirect file or any full panorama (2:1, clockwise, forward at "
            "the centre column)")
    params = (YAW,)

    def rays(self, shape, **settings):
        s = self.settings(settings)
        h, w = int(shape[0]), int(shape[1])
        fwd, right, _ = level_frame(s["yaw_deg"])
        a = 2 * np.pi * (0.5 - (np.arange(w) + 0.5) / w)[None, :, None]  # ccw from forward
        theta = (np.pi * (np.arange(h) + 0.5) / h)[:, None, None]
        return (np.sin(theta) * (np.cos(a) * fwd - np.sin(a) * right)
                + np.cos(theta) * np.array([0.0, 0.0, 1.0]))

    def _weights(self, shape, height, s, where):
        """Row and column weights (float32 CSR) of the area resampling: exact (power kept to
        float32 rounding at any ratio, up or down), the turn by ``yaw_deg`` inside the
        column weights."""
        h_src, w_src = shape
        if w_src != 2 * h_src:
            raise InputError(where, f"an equirect panorama is 2:1 (width = 2 x height), got "
                                    f"{w_src}x{h_src}")
        import scipy.sparse as sp

        # Each target row or column overlaps a few source ones: sparse products (a camera's
        # 5.4k file in a fraction of a second). The file's column order (from_file's
        # permutation, its own inverse) goes into the column weights, not the image.
        rows = sp.csr_matrix(_row_overlaps(h_src, height).astype(np.float32))
        over = _column_overlaps(w_src, 2 * height, s["yaw_deg"] / 360.0)
        cols = sp.csr_matrix(over[:, file_columns(w_src)].astype(np.float32))
        return rows, cols

    def _stats(self, shape, height, s):
        h_src, w_src = shape
        notes = []
        if h_src != height:
            notes.append(f"{self.name}: {w_src}x{h_src} resampled by area to "
                         f"{2 * height}x{height}")
        return {"geometry": self.name, "settings": dict(s), "filled_fraction": 0.0,
                "filled": {}, "lower_fraction": None, "box_px": []}, notes

    def _mapper(self, shape, height, s, where="shape"):
        rows, cols = self._weights(shape, height, s, where)
        ones = [m.copy() for m in (rows, cols)]
        for m in ones:
            m.data[:] = 1.0
        stats, notes = self._stats(shape, height, s)
        return EquirectMapper(self.name, height, (tuple(shape),), rows, cols, *ones,
                              pixel_solid_angles(height), stats, tuple(notes))

    def to_envmap_reference(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                            **settings):
        s = self.settings(settings)
        radiance, lower, height = self._check(radiance, lower, height)
        h_src, w_src = radiance.shape[:2]
        rows, cols = self._weights((h_src, w_src), height, s, where)
        tmp = np.asarray(rows @ radiance.reshape(h_src, -1)).reshape(height, w_src, 3)
        env = np.stack([np.asarray(cols @ tmp[..., c].T).T for c in range(3)], axis=-1)
        rows.data[:], cols.data[:] = 1.0, 1.0
        lw = np.asarray(cols @ np.asarray(rows @ lower.astype(np.float32)).T).T > 0
        omega = pixel_solid_angles(height)
        stats, notes = self._stats((h_src, w_src), height, s)
        stats["lower_fraction"] = float(omega[lw].sum() / (4 * np.pi))
        return GeometryResult(np.ascontiguousarray(env, np.float32), lw,
                              np.zeros((height, 2 * height), bool), stats, notes)

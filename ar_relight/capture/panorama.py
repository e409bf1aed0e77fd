"""Panorama assembly: merged probe views → equirectangular environment map.

Convention
----------
The map follows ``core.equirect`` (H x 2H, world frame, Z up). A view at rig angles
(yaw, pitch) sees the world through ``R_world_cam = core.camera.rig_rotation(yaw, pitch)``
and the probe camera's OpenCV intrinsics and distortion.

Inverse mapping with a box filter over each output pixel: every map pixel is split into
s x s sub-samples (solid-angle weighted), each sub-sample is projected into every view that
sees it and read bilinearly from the view's merged radiance (already box-averaged to about
half a map pixel, see :func:`choose_reduce`), weighted by a feather that falls smoothly to 0
at the image border, so seams between views blend. Since the geometry does not change
between captures, all of this, including the filling of holes (directions no view saw) by
averaging their neighbours, is one sparse matrix built once per (camera, rig, map size):
assembling a capture is then a single sparse product. The product is linear in the views, so
it also splits into one share per view (that view's columns, :class:`ViewShare`): a live
session adds each view's share as soon as that view is merged (:func:`add_view`), and at the
sequence's end only the last view's share remains.
"""

import functools
import logging
from dataclasses import dataclass

import numpy as np

from ar_relight.core.camera import project_rays, rig_rotation
from ar_relight.core.equirect import pixel_solid_angles, uv_to_direction
from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_number

log = logging.getLogger(__name__)

#: Sub-samples per map pixel side: 4 x 4 at 256 x 128 puts them 0.35 deg apart, closer than
#: the 0.5 deg of the reduced probe pixels they read, so every probe pixel is visited.
SUBSAMPLES = 4
#: The feather ramps over this fraction of the image size at each border.
FEATHER = 0.15
# Rays further than this from the optical axis are not projected: OpenCV's distortion
# polynomial is only trusted inside the calibrated field (the probe's corners are ~65 deg).
_MAX_OFF_AXIS_DEG = 75.0
#: Unseen share of the sphere above which a capture is refused rather than filled.
MAX_HOLE_FRACTION = 0.02
# Peak memory of build_operator, measured with tracemalloc on the stand-in's 12-view rig at
# heights 32..256 (872 B per sub-sample, coverage 2.87) and on 4- and 24-view rigs: about
# 50 B per sub-sample (directions, weights, rows) plus about 290 B per view that sees it
# (its four bilinear COO entries, their concatenation and the CSR conversion), and some
# 8-12 MB whatever the size (small tables, SciPy's own). Rounded up.
_BUILD_BYTES_PER_SUBSAMPLE = 64
_BUILD_BYTES_PER_SEEN = 300
_BUILD_BYTES_FIXED = 16 * 2**20
# Height of the coarse grid on which the views' coverage is counted for the estimate.
_COVERAGE_HEIGHT = 8


def check_max_hole_fraction(value):
    """``max_hole_fraction``: a share of the sphere, 0..1 (ParameterError otherwise)."""
    return check_number(value, "max_hole_fraction", 0.0, 1.0)


def choose_reduce(fx, frame_shape, height):
    """Box-average factor for the merged views: the largest power of two that divides the
    frame size and keeps a reduced probe pixel at most half a map pixel (so the bilinear read
    of the inverse mapping is not the low-pass that sets the map's resolution)."""
    pixel_rad = 1.0 / fx
    map_rad = np.pi / height
    r = 1
    while (2 * r * pixel_rad <= 0.5 * map_rad and frame_shape[0] % (2 * r) == 0
           and frame_shape[1] % (2 * r) == 0):
        r *= 2
    return r


def _feather(t):
    """Smoothstep of t clipped to [0, 1] (t = distance to the border / ramp width)."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True)
class PanoramaOperator:
    """The sparse map from merged views to an environment map.

    Attributes
    ----------
    matrix : scipy.sparse.csr_matrix (H * 2H, V * h * w) float32, rows sum to 1.
    height : int, map height H.
    view_shape : (h, w), the reduced views' size.
    reduce : int, the box-average factor applied to the views.
    n_views : int
    filled : (H, 2H) bool, pixels no view saw, filled from their neighbours.
    hole_fraction : float, share of the sphere (solid angle) that is filled.
    """

    matrix: object
    height: int
    view_shape: tuple
    reduce: int
    n_views: int
    filled: np.ndarray
    hole_fraction: float

    @functools.cached_property
    def view_shares(self):
        """Each view's share of :attr:`matrix`: a list of :class:`ViewShare` in rig order,
        made on first use (tens of ms) and kept; a second copy of the matrix's entries
        (:func:`view_shares_bytes`)."""
        n = self.view_shape[0] * self.view_shape[1]
        shares = []
        for k in range(self.n_views):
            block = self.matrix[:, k * n:(k + 1) * n]
            rows = np.flatnonzero(np.diff(block.indptr))
            shares.append(ViewShare(rows, block[rows]))
        return shares


@dataclass(frozen=True)
class ViewShare:
    """One view's columns of a :class:`PanoramaOperator`, on the map pixels the view reaches.

    Attributes
    ----------
    rows : (R,) int64, flat map pixels (row-major over H x 2H) whose operator row has an entry
        in this view's columns; each once, ascending.
    matrix : scipy.sparse.csr_matrix (R, h * w) float32, those rows' entries in this view's
        columns, in the full row's column order.
    """

    rows: np.ndarray
    matrix: object


def view_shares_bytes(operator):
    """Bytes :attr:`PanoramaOperator.view_shares` takes: one value and one column index
    (float32, int32) per entry, a row start and a map pixel index per row reached."""
    n_rows = operator.matrix.shape[0]
    return int(operator.matrix.nnz * 8 + operator.n_views * n_rows * 16)


def _view_entries(k, d_world, weight, rot, K, dist, frame_shape, r, view_shape):
    """COO entries (sub-sample index, column, value) of one view."""
    h, w = frame_shape
    d_cam = d_world @ rot
    sees = d_cam[:, 2] > np.cos(np.radians(_MAX_OFF_AXIS_DEG))
    idx = np.flatnonzero(sees)
    px = project_rays(d_cam[idx], K, dist)
    inside = (px[:, 0] >= -0.5) & (px[:, 0] <= w - 0.5) & (px[:, 1] >= -0.5) & (
        px[:, 1] <= h - 0.5)
    idx, px = idx[inside], px[inside]
    fe = (_feather(np.minimum(px[:, 0] + 0.5, w - 0.5 - px[:, 0]) / (FEATHER * w))
          * _feather(np.minimum(px[:, 1] + 0.5, h - 0.5 - px[:, 1]) / (FEATHER * h)))
    keep = fe > 0
    idx, px, fe = idx[keep], px[keep], fe[keep]
    hr, wr = view_shape
    xr = np.clip((px[:, 0] + 0.5) / r - 0.5, 0.0, wr - 1.0)
    yr = np.clip((px[:, 1] + 0.5) / r - 0.5, 0.0, hr - 1.0)
    x0 = np.minimum(np.floor(xr).astype(np.int64), wr - 2)
    y0 = np.minimum(np.floor(yr).astype(np.int64), hr - 2)
    fx, fy = xr - x0, yr - y0
    base = k * hr * wr
    rows, cols, vals = [], [], []
    for dy, dx, b in ((0, 0, (1 - fx) * (1 - fy)), (0, 1, fx * (1 - fy)),
                      (1, 0, (1 - fx) * fy), (1, 1, fx * fy)):
        rows.append(idx)
        cols.append(base + (y0 + dy) * wr + (x0 + dx))
        vals.append(weight[idx] * fe * b)
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


def map_neighbours(height):
    """(n, n) float64 CSR, n = 2 H^2: 1 for each map pixel's 8-neighbours (wrapping in u, none
    past the poles): the holes' fill here and in ``capture.geometry``."""
    import scipy.sparse as sp

    w = 2 * height
    i, j = np.meshgrid(np.arange(height), np.arange(w), indexing="ij")
    rows, cols = [], []
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di == dj == 0:
                continue
            ii = i + di
            ok = (ii >= 0) & (ii < height)
            rows.append((i * w + j)[ok])
            cols.append((ii * w + (j + dj) % w)[ok])
    r, c = np.concatenate(rows), np.concatenate(cols)
    return sp.csr_matrix((np.ones(r.size), (r, c)), shape=(height * w, height * w))


def _fill_holes(a, holes, height):
    """Give each hole row the mean of its filled neighbours' rows, growing inwards."""
    import scipy.sparse as sp

    nbr = map_neighbours(height)
    valid = ~holes
    while not valid.all():
        m = nbr[~valid] @ sp.diags(valid.astype(np.float64))
        counts = np.asarray(m.sum(axis=1)).ravel()
        front = counts > 0
        if not front.any():
            break
        targets = np.flatnonzero(~valid)[front]
        new = sp.diags(1.0 / counts[front]) @ m[front] @ a
        scatter = sp.csr_matrix((np.ones(targets.size), (targets, np.arange(targets.size))),
                                shape=(a.shape[0], targets.size))
        a = (a + scatter @ new).tocsr()
        valid[targets] = True
    return a


def _subsamples(height):
    """Sub-samples of every map pixel: directions (n, 3) float64, solid-angle weights (n,)
    float64 (~ sin theta) and the map pixel each belongs to (n,) int64, n = 2 H^2 s^2."""
    w_map = 2 * height
    s = SUBSAMPLES
    offsets = (np.arange(s) + 0.5) / s
    u = (np.arange(w_map)[:, None] + offsets[None, :]).ravel() / w_map
    v = (np.arange(height)[:, None] + offsets[None, :]).ravel() / height
    d = uv_to_direction(u[None, :], v[:, None]).reshape(-1, 3)  # (H s, W s) sub-samples
    weight = np.repeat(np.sin(np.pi * v), w_map * s)  # solid angle within a pixel ~ sin(theta)
    sub_row = (np.arange(height * s)[:, None] // s * w_map
               + np.arange(w_map * s)[None, :] // s).ravel()
    return d, weight, sub_row


def view_coverage(K, dist, frame_shape, rig_deg):
    """How many views see a sub-sample, on average over the sphere's sub-samples (float):
    what the operator's size scales with. Counted on a coarse map (milliseconds)."""
    K = np.asarray(K, np.float64)
    d, weight, _ = _subsamples(_COVERAGE_HEIGHT)
    seen = 0
    for k, (yaw, pitch) in enumerate(rig_deg):
        rows, _, _ = _view_entries(k, d, weight, rig_rotation(yaw, pitch), K, dist,
                                   frame_shape, 1, frame_shape)
        seen += rows.size // 4  # four bilinear entries per sub-sample seen
    return seen / len(d)


def operator_bytes(K, dist, frame_shape, rig_deg, height):
    """Memory :func:`build_operator` needs, from the geometry alone (no map-sized array is
    made, so any ``height`` is estimated in milliseconds).

    Returns
    -------
    peak : int, bytes at the peak of the build.
    kept : int, bytes of the finished operator (an upper bound: every bilinear entry kept).
    """
    n_sub = 2 * int(height) ** 2 * SUBSAMPLES ** 2
    seen = view_coverage(K, dist, frame_shape, rig_deg) * n_sub
    peak = _BUILD_BYTES_FIXED + n_sub * _BUILD_BYTES_PER_SUBSAMPLE + seen * _BUILD_BYTES_PER_SEEN
    kept = 4 * seen * 8 + 2 * int(height) ** 2 * 8  # float32 + int32 per entry, row starts
    return int(peak), int(kept)


def build_operator(K, dist, frame_shape, rig_deg, height, reduce=None,
                   max_hole_fraction=MAX_HOLE_FRACTION, where="probe sequence"):
    """Build the sparse reprojection operator for one camera, rig and map size.

    Parameters
    ----------
    K : (3, 3) float, the probe camera's matrix (pixels); dist : OpenCV distortion.
    frame_shape : (h, w) of the full-resolution frames.
    rig_deg : sequence of (yaw_deg, pitch_deg), one per view.
    height : int, map height H (width 2H).
    reduce : int, optional, box-average factor of the merged views (default
        :func:`choose_reduce`).
    max_hole_fraction : float in 0..1, unseen share of the sphere above which to refuse.
    where : str, named in errors (the sequence or manifest).

    Memory: see :func:`operator_bytes` (the caller checks it against what is available,
    ``capture.probe.check_memory``, before anything map-sized is made).

    Raises
    ------
    ParameterError
        ``max_hole_fraction`` outside 0..1.
    InputError
        When the rig leaves more than ``max_hole_fraction`` of the sphere unseen.
    """
    import scipy.sparse as sp

    max_hole_fraction = check_max_hole_fraction(max_hole_fraction)
    K = np.asarray(K, np.float64)
    if reduce is None:
        reduce = choose_reduce(K[0, 0], frame_shape, height)
    view_shape = (frame_shape[0] // reduce, frame_shape[1] // reduce)
    w_map = 2 * height
    d, weight, sub_row = _subsamples(height)
    rows, cols, vals = [], [], []
    for k, (yaw, pitch) in enumerate(rig_deg):
        r_, c_, v_ = _view_entries(k, d, weight, rig_rotation(yaw, pitch), K, dist,
                                   frame_shape, reduce, view_shape)
        rows.append(sub_row[r_])
        cols.append(c_)
        vals.append(v_)
    n_env, n_src = height * w_map, len(rig_deg) * view_shape[0] * view_shape[1]
    a = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n_env, n_src))
    a.sum_duplicates()
    sums = np.asarray(a.sum(axis=1)).ravel()
    holes = sums <= 0
    omega = pixel_solid_angles(height).ravel()
    hole_fraction = float(omega[holes].sum() / (4 * np.pi))
    if hole_fraction > max_hole_fraction:
        raise InputError(where, f"the rig's {len(rig_deg)} views leave {hole_fraction:.1%} of "
                                f"the sphere unseen (limit {max_hole_fraction:.1%}); add "
                                "views or pitch rows")
    a = sp.diags(np.where(holes, 0.0, 1.0 / np.where(holes, 1.0, sums))) @ a
    if holes.any():
        log.warning("panorama: %.2f%% of the sphere unseen (%d pixels), filled from "
                    "neighbours", 100 * hole_fraction, int(holes.sum()))
        a = _fill_holes(a.tocsr(), holes, height)
    return PanoramaOperator(a.tocsr().astype(np.float32), height, view_shape, reduce,
                            len(rig_deg), holes.reshape(height, w_map), hole_fraction)


def assemble(operator, views):
    """Apply the operator to merged views.

    Parameters
    ----------
    operator : PanoramaOperator
    views : sequence of (h, w, 3) float32 arrays, scene-linear radiance of each view in rig
        order, box-averaged by ``operator.reduce``.

    Returns
    -------
    (H, 2H, 3) float32, scene-linear, world frame.
    """
    if len(views) != operator.n_views:
        raise InputError("views", f"operator built for {operator.n_views} views, got "
                                  f"{len(views)}")
    for i, v in enumerate(views):
        _check_view(operator, i, v)
    src = np.concatenate([np.asarray(v, np.float32).reshape(-1, v.shape[-1]) for v in views])
    out = operator.matrix @ src
    return out.reshape(operator.height, 2 * operator.height, -1).astype(np.float32, copy=False)


def _check_view(operator, index, view):
    """Refuse a view that is not the operator's reduced view size (InputError naming it)."""
    h, w = operator.view_shape
    if view.shape[:2] != (h, w):
        raise InputError(f"views[{index}]", f"expected {w}x{h} reduced radiance, got "
                                            f"{view.shape[1]}x{view.shape[0]}")


def add_view(operator, out, index, view):
    """Add one view's share of the map to a running sum, in place.

    Parameters
    ----------
    operator : PanoramaOperator
    out : (H * 2H, C) float32, the running sum (map pixels row-major), written in place.
    index : int, the view's place in the rig, 0 <= index < ``operator.n_views``.
    view : (h, w, C) float array, that view as :func:`assemble` takes it.

    Adding every view's share once, in any order, to zeros gives :func:`assemble`'s map up to
    float32 rounding: both sum the same float32 products (every entry and every radiance is
    >= 0), grouped differently. A sum of m non-negative terms, however grouped, is within
    gamma_m = m u / (1 - m u) of the exact sum (u = 2^-24), so the two differ per pixel by
    at most 2 gamma_(m + V) of the value, m the row's entries and V the views.
    """
    _check_view(operator, index, view)
    share = operator.view_shares[index]
    part = share.matrix @ np.asarray(view, np.float32).reshape(-1, view.shape[-1])
    out[share.rows] += part

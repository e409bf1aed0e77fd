"""The paper's shading: radiance = Kd / pi * <L(n_v), V_v>, on the normal grid or exact.

Convention
----------
Outgoing radiance per vertex, (V, 3) float32, scene-linear, same units as the environment map:
``albedo / pi * sum_t V_v[t] L(n_v)[t]`` where ``L(n)[t]`` is the cosine- and solid-angle-weighted
integral of the map over hemisphere texel t of ``frame(n)`` (:mod:`ar_relight.lighting.grid`)
and ``V_v`` the vertex's visibility from precompute, both as orthonormal Haar coefficients.

*Grid* (:class:`GridRelighter`): ``L(n_v)`` is interpolated bilinearly between the four
grid normals around n_v on the octahedral sphere map, wrapped across its folded border.
*Where frame(n) fails*: a single frame field twists without bound towards its singular point
(-Z for ``frame(n, charts=1)``), so neighbouring grid normals' lighting is expressed in frames
rotated away from n_v's own and interpolating it there is wrong. By default the transfer and
the lighting use two charts (``core.frame``): each vertex interpolates only rows of its own
chart, which is smooth wherever that chart is used, so there is no such region left. For a
one-chart transfer (the paper's scheme), vertices within ``cap_deg`` of -Z can instead get
their own lighting, integrated exactly at their normal, as extra rows of the same pass.
*Exact* (:class:`ExactRelighter`): every vertex's own lighting, in chunks, the reference for
the grid's error.

*Range*: both are sums of non-negative terms, finite for any finite map (an extreme one is
shaded scaled by a power of two, :mod:`ar_relight.lighting.power`), and clipped at 0: a
negative value is only float32 rounding or truncated coefficients, below the method's error.
A set-up that cannot fit in memory is refused from its settings before anything is built.
"""

import logging
import time
from dataclasses import dataclass

import numpy as np

from ar_relight.core.equirect import check_envmap
from ar_relight.core.frame import chart, frame
from ar_relight.core.params import Param
from ar_relight.core.sphere_map import bilinear
from ar_relight.core.validate import check_array, check_int
from ar_relight.lighting.grid import (
    DEFAULT_ENV_HEIGHT,
    DEFAULT_GRID,
    DEFAULT_SUBSAMPLES,
    ENV_HEIGHT,
    SUBSAMPLES,
    LightingGrid,
    build_footprints,
    check_grid_memory,
    check_normals_memory,
    integrate_footprints,
    resample_env,
)
from ar_relight.lighting.power import finish_radiance, scaled_map
from ar_relight.lighting.sources import SOURCES, split_checked

log = logging.getLogger(__name__)

# With one chart (frame singular at -Z), measured on the torus knot under a lamp below the
# horizon: beyond ~20 degrees from -Z the grid's error is that of its spacing, inside it the
# frame's twist dominates; 20 is the radius to use there. Two charts need no cap.
CAP_DEG = Param("cap_deg", 0.0, "radius of an exactly lit cap around -Z, degrees (0: none; "
                "the two-chart frame needs none)", kind=float, lo=0, hi=90, hi_open=True,
                metavar="DEG")
DEFAULT_CAP_DEG = CAP_DEG.default
ONE_CHART_CAP_DEG = 20.0


def visibility_bits(transfer, chunk=2048):
    """Each vertex's visibility image from its Haar coefficients, bit-packed: (V, N*N/8) uint8,
    texel t = bit t & 7 of byte t >> 3 (the images are binary: > 0.5 is open)."""
    v, res = transfer.n_vertices, transfer.res
    bits = np.empty((v, res * res // 8), np.uint8)
    for a in range(0, v, chunk):
        rows = np.arange(a, min(a + chunk, v))
        img = transfer.visibility(rows).reshape(len(rows), -1) > 0.5
        bits[a:a + len(rows)] = np.packbits(img, axis=1, bitorder="little")
    return bits


def _check_inputs(transfer, normals, albedo):
    v = transfer.n_vertices
    normals = check_array("normals", np.asarray(normals, np.float64), (v, 3))
    albedo = check_array("albedo", np.asarray(albedo, np.float32), (v, 3))
    return normals, albedo


def dot_products(transfer, rows, weights, coefficients, order=None, out=None):
    """Interpolated dot products <V_v, L> (V, 3) float32, without the albedo. ``transfer``,
    ``rows`` and ``weights`` may be in a shading order; ``order[i]`` is then the vertex of
    entry i."""
    v = transfer.n_vertices
    out = np.empty((v, 3), np.float32) if out is None else out
    order = np.arange(v, dtype=np.int64) if order is None else order
    from ar_relight.relight.kernels import dot_kernel  # numba, when first needed

    dot_kernel()(transfer.offsets, transfer.index, transfer.value, transfer.open, rows,
                 weights, coefficients, transfer.res, order, out)
    return out


def _mesh_bytes(transfer, sources):
    """Bytes a GridRelighter holds per mesh: the transfer reordered, the interpolation
    tables and, with sources, each vertex's frame and bit-packed visibility."""
    v, n2 = transfer.n_vertices, transfer.res ** 2
    return int(transfer.nbytes + v * 40 + (v * (n2 // 8 + 36) if sources else 0))


class Reordered:
    """A sparse transfer's vertices in another order (the arrays the dot kernel reads)."""

    def __init__(self, tr, order):
        counts = np.diff(tr.offsets)[order]
        self.offsets = np.zeros(len(order) + 1, np.int64)
        np.cumsum(counts, out=self.offsets[1:])
        take = np.repeat(tr.offsets[:-1][order] - self.offsets[:-1], counts) + np.arange(
            self.offsets[-1])
        self.index, self.value = tr.index[take], tr.value[take]
        self.open, self.res, self.n_vertices = tr.open[order], tr.res, len(order)
        self.charts = tr.charts
        self.nbytes = sum(a.nbytes for a in (self.offsets, self.index, self.value, self.open))


class GridRelighter:
    """The paper's method: lighting on a G x G normal grid, in the transfer's chart(s).

    Parameters
    ----------
    transfer : :class:`ar_relight.prt.SparseTransfer` of the mesh (V vertices, N x N).
    normals : (V, 3) unit vertex normals, world frame (the ones precompute used).
    albedo : (V, 3) float32 linear diffuse reflectance.
    grid : G. cap_deg : radius of an exactly lit cap around -Z (0: none; for one chart,
        ``ONE_CHART_CAP_DEG``).
    env_height, subsamples, keep : see :class:`ar_relight.lighting.LightingGrid`.
    """

    name = "paper"

    def __init__(self, transfer, normals, albedo, grid=DEFAULT_GRID, cap_deg=DEFAULT_CAP_DEG,
                 env_height=DEFAULT_ENV_HEIGHT, subsamples=DEFAULT_SUBSAMPLES, keep=None,
                 sources=SOURCES.default):
        normals, self.albedo = _check_inputs(transfer, normals, albedo)
        self.sources = SOURCES.check(sources)
        cap_deg = CAP_DEG.check(cap_deg)
        self.cap = normals[:, 2] < -np.cos(np.radians(cap_deg)) if cap_deg > 0 else \
            np.zeros(len(normals), bool)
        check_grid_memory(grid, transfer.res, env_height, subsamples, transfer.charts,
                          int(self.cap.sum()), lightings=2,
                          extra_bytes=_mesh_bytes(transfer, self.sources))
        if self.sources:
            # What the split-off sources need: each vertex's frame and visibility image.
            self.frames = frame(normals, transfer.charts).astype(np.float32)
            self.bits = visibility_bits(transfer)
        t0 = time.perf_counter()
        self.grid = LightingGrid(grid, transfer.res, env_height, subsamples,
                                 extra_normals=normals[self.cap], keep=keep,
                                 charts=transfer.charts)
        cells, weights = bilinear(normals, self.grid.grid)
        rows = self.grid.row_of[chart(normals, transfer.charts)[:, None], cells]
        if np.any(rows < 0):  # the chart margins of LightingGrid make this impossible
            raise RuntimeError("a vertex's grid neighbour has no lighting row in its chart")
        rows[self.cap] = (self.grid.n_grid_rows + np.arange(self.cap.sum()))[:, None]
        weights[self.cap] = (1.0, 0.0, 0.0, 0.0)
        # Shade in grid-cell order, so consecutive vertices read the same lighting rows.
        self.order = np.lexsort((rows[:, 3], rows[:, 0])).astype(np.int64)
        self.transfer, self.transfer_coeffs = transfer, None
        self.sorted = Reordered(transfer, self.order)
        self.rows = np.ascontiguousarray(rows[self.order], np.int32)
        self.weights = np.ascontiguousarray(weights[self.order], np.float32)
        self._recent = []  # the last two lightings, oldest first (see lighting())
        self._kd_over_pi = self.albedo / np.float32(np.pi)
        self.setup_s = time.perf_counter() - t0
        if cap_deg > 0:
            log.info("paper relighting: %d of %d vertices in the %.0f-degree cap around -Z "
                     "get their own lighting", self.cap.sum(), len(normals), cap_deg)

    @property
    def nbytes(self):
        """Bytes that grow with the mesh: transfer and interpolation tables."""
        return self.sorted.nbytes + self.rows.nbytes + self.weights.nbytes + self.order.nbytes

    @property
    def state_bytes(self):
        """Bytes of the lighting state, whatever the mesh: footprints and one lighting."""
        return self.grid.footprints.nbytes + self.grid.n_normals * self.grid.res**2 * 12

    def lighting(self, env, out=None, stages=False):
        """:class:`ar_relight.lighting.Lighting` of this map, into ``out`` when given, else
        into the older of two buffers this relighter keeps: a result stays valid until the
        call after next, so one lighting can be shaded while the next is built. With
        ``sources``, the brightest pixels are split off first (``lighting.sources``)."""
        dirs = power = None
        env, scale = scaled_map(check_envmap(env))  # before the split: its sums too
        if self.sources:
            t0 = time.perf_counter()
            env, dirs, power = split_checked(env, self.sources)
            split_ms = (time.perf_counter() - t0) * 1e3
        if out is None and len(self._recent) == 2:
            out = self._recent[0]  # the older of the two: the newer may still be in use
        lit = self.grid.compute(env, out=out, stages=stages, scale=scale)
        self._recent = [b for b in self._recent
                        if b.coefficients is not lit.coefficients][-1:] + [lit]
        if self.sources:
            lit.source_dirs, lit.source_power = dirs, power
            lit.timings_ms["sources"] = split_ms
        return lit

    def shade(self, lighting, out=None):
        """Per-vertex radiance (V, 3) float32 for a :meth:`lighting` result, >= 0."""
        out = dot_products(self.sorted, self.rows, self.weights, lighting.coefficients,
                            self.order, out)
        if self.sources and len(lighting.source_dirs):
            from ar_relight.relight.kernels import source_kernel

            source_kernel()(self.frames, self.bits, lighting.source_dirs,
                            lighting.source_power, self.sorted.res, out)
        out *= self._kd_over_pi
        return finish_radiance(out, lighting.scale)

    def relight(self, env):
        return self.shade(self.lighting(env))

    def set_transfer_coeffs(self, k):
        """Shade with only each vertex's ``k`` largest-magnitude transfer coefficients (None:
        every stored one). This truncates the per-vertex visibility (the paper's sparse vertex
        coefficients), not the lighting (``keep``). Lightings stay valid; the split-off
        sources keep the full visibility."""
        k = check_int(k, "transfer_coeffs", 1, self.transfer.res ** 2, allow_none=True)
        tr = self.transfer if k is None else self.transfer.truncated(k)
        self.sorted, self.transfer_coeffs = Reordered(tr, self.order), k


@dataclass
class ExactLighting:
    """What :class:`ExactRelighter` shades: the map resampled for the integration,
    (env_height * 2 env_height, 3) float32, times ``scale`` (a power of two, see
    :mod:`ar_relight.lighting.power`)."""

    pixels: np.ndarray
    scale: float = 1.0


class ExactRelighter:
    """Every vertex's own hemisphere lighting (no grid): the reference for the grid's error.

    Same integration and dot products as :class:`GridRelighter`, in chunks of ``chunk``
    vertices (footprints are built per chunk and dropped: ~ 0.1 MB per vertex). ``rows``
    shades only those vertices (an int array), in that order: (len(rows), 3).
    :meth:`lighting` gives an :class:`ExactLighting`.
    """

    name = "exact"

    def __init__(self, transfer, normals, albedo, env_height=DEFAULT_ENV_HEIGHT,
                 subsamples=DEFAULT_SUBSAMPLES, chunk=512, rows=None):
        self.normals, self.albedo = _check_inputs(transfer, normals, albedo)
        if rows is not None:
            rows = np.asarray(rows, np.int64)
            transfer = Reordered(transfer, rows)
            self.normals, self.albedo = self.normals[rows], self.albedo[rows]
        self.env_height, self.subsamples = ENV_HEIGHT.check(env_height), \
            SUBSAMPLES.check(subsamples)
        self.transfer, self.chunk = transfer, check_int(chunk, "chunk", 1)
        check_normals_memory(min(self.chunk, transfer.n_vertices), transfer.res,
                             self.env_height, self.subsamples, extra_bytes=transfer.nbytes)
        self.setup_s = 0.0

    @property
    def nbytes(self):
        return self.transfer.nbytes

    def lighting(self, env, out=None, stages=False):
        # The lighting of every vertex does not fit in memory: keep the map, shade in chunks.
        env, scale = scaled_map(check_envmap(env))
        return ExactLighting(resample_env(env, self.env_height), scale)

    def shade(self, lighting, out=None):
        """Per-vertex radiance (V, 3) float32, >= 0, for a :meth:`lighting` result (or a
        map already resampled by ``resample_env``, unscaled)."""
        if not isinstance(lighting, ExactLighting):
            lighting = ExactLighting(lighting, 1.0)
        env_small = lighting.pixels
        tr, res = self.transfer, self.transfer.res
        v = tr.n_vertices
        out = np.empty((v, 3), np.float32) if out is None else out
        coef = np.empty((min(self.chunk, v), res * res, 3), np.float32)
        for a in range(0, v, self.chunk):
            b = min(a + self.chunk, v)
            fp = build_footprints(self.normals[a:b], res, self.env_height, self.subsamples,
                                  charts=tr.charts)
            integrate_footprints(fp, env_small, res, coef[: b - a])
            rows = np.zeros((b - a, 4), np.int32)
            rows[:, 0] = np.arange(b - a)
            weights = np.zeros((b - a, 4), np.float32)
            weights[:, 0] = 1.0
            dot_products(Reordered(tr, np.arange(a, b)), rows, weights, coef, out=out[a:b])
            out[a:b] *= self.albedo[a:b] / np.float32(np.pi)
        return finish_radiance(out, lighting.scale)

    def relight(self, env):
        return self.shade(self.lighting(env))

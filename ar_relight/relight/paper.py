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
*Exact* (:class:`ar_relight.relight.exact.ExactRelighter`): every vertex's own lighting, in
chunks, the reference for the grid's error.

*Range*: both are sums of non-negative terms, finite for any finite map (an extreme one is
shaded scaled by a power of two, :mod:`ar_relight.lighting.power`), and clipped at 0: a
negative value is only float32 rounding or truncated coefficients, below the method's error.
A set-up that cannot fit in memory is refused from its settings before anything is built.

*Progressive*: one change of light gives two versions (``GridRelighter.fidelities``). The
``"coarse"`` one keeps only the coarsest Haar levels of both factors: the grid's lighting
integrated into an n x n hemisphere (n = N / 2^COARSE_LEVELS, its own footprints, the map at
``env_height * n / N`` rows) and each vertex's coefficients in the n x n corner of the Mallat
layout (stored first, ``Reordered.n_coarse``). That corner is the Haar transform of the image
averaged over n x n blocks, which is (1/4 per dropped level) the transform of the n x n
hemisphere's texel integrals: the coarse shading is <P V, P L> for P the projection onto the
coarse levels, computed exactly from the coarse lighting. ``"full"`` is the method itself.
The split-off sources are shaded exactly in both.
"""

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ar_relight.core.errors import ParameterError
from ar_relight.core.frame import chart, frame
from ar_relight.core.params import Param
from ar_relight.core.sphere_map import bilinear
from ar_relight.core.validate import check_array, check_int
from ar_relight.lighting.grid import (
    DEFAULT_ENV_HEIGHT,
    DEFAULT_GRID,
    DEFAULT_SUBSAMPLES,
    ENV_HEIGHT,
    LightingGrid,
    check_grid_memory,
    check_rows,
    lighting_bytes,
    padded,
    resample_env,
)
from ar_relight.lighting.power import finish_radiance
from ar_relight.lighting.prepare import as_prepared, blas_on_caller, prepare_map
from ar_relight.lighting.sources import SOURCES
from ar_relight.relight.base import Relighter

log = logging.getLogger(__name__)

# With one chart (frame singular at -Z), measured on the torus knot under a lamp below the
# horizon: beyond ~20 degrees from -Z the grid's error is that of its spacing, inside it the
# frame's twist dominates; 20 is the radius to use there. Two charts need no cap.
CAP_DEG = Param("cap_deg", 0.0, "radius of an exactly lit cap around -Z, degrees (0: none; "
                "the two-chart frame needs none)", kind=float, lo=0, hi=90, hi_open=True,
                metavar="DEG")
DEFAULT_CAP_DEG = CAP_DEG.default
ONE_CHART_CAP_DEG = 20.0
# Where the per-vertex dot products run. "gl": OpenGL 4.3 compute shaders (relight/gl.py).
SHADING = Param("shading", "cpu", "where the lighting grid and the per-vertex dot products "
                "run", kind=str, choices=("cpu", "gl"))
# The coarse version drops the two finest Haar levels: 16 x 16 of the 64 x 64 layout, the map
# at 16 rows (one pixel per texel, as the full version's 64). Measured on the torus knot with
# 16 sources (bench relight's first map, 2 cores): that corner holds 31 % of the transfer's
# coefficients; prepare + coarse lighting + shading 6.9 ms median, 7.8 p95, at 1.9 % error
# (full: 0.85 %). One level fewer dropped (32 x 32): 64 % of the coefficients, 10.8 / 15.7 ms,
# 1.1 %; one more (8 x 8): 12 %, 5.1 / 5.9 ms, 5.3 %.
COARSE_LEVELS = 2


def visibility_bits(transfer, chunk=2048):
    """Each vertex's visibility image from its Haar coefficients, bit-packed: (V, N*N/8) uint8,
    texel t = bit t & 7 of byte t >> 3 (the images are binary: > 0.5 is open). ``transfer``:
    a :class:`ar_relight.prt.SparseTransfer` or a :class:`Reordered` one."""
    from ar_relight.core.haar import ihaar2d

    v, res = transfer.n_vertices, transfer.res
    bits = np.empty((v, res * res // 8), np.uint8)
    for a in range(0, v, chunk):
        b = min(a + chunk, v)
        lo, hi = transfer.offsets[a], transfer.offsets[b]
        dense = np.zeros((b - a, res * res), np.float32)
        owner = np.repeat(np.arange(b - a), np.diff(transfer.offsets[a:b + 1]))
        dense[owner, transfer.index[lo:hi]] = transfer.value[lo:hi]
        dense[transfer.open[a:b], 0] = res
        img = ihaar2d(dense.reshape(-1, res, res)).reshape(b - a, -1) > 0.5
        bits[a:b] = np.packbits(img, axis=1, bitorder="little")
    return bits


def check_inputs(transfer, normals, albedo):
    """``normals`` (V, 3) float64 and ``albedo`` (V, 3) float32, checked against the
    transfer's V vertices."""
    v = transfer.n_vertices
    normals = check_array("normals", np.asarray(normals, np.float64), (v, 3))
    albedo = check_array("albedo", np.asarray(albedo, np.float32), (v, 3))
    return normals, albedo


def _shift(n):
    return int(n).bit_length() - 1


def dot_products(transfer, rows, weights, coefficients, order=None, out=None,
                 coarse_res=None):
    """Interpolated dot products <V_v, L> (V, 3) float32, without the albedo. ``transfer``,
    ``rows`` and ``weights`` may be in a shading order; ``order[i]`` is then the vertex of
    entry i. ``coarse_res``: n, shade only each vertex's coefficients in the n x n corner
    (a :class:`Reordered` made with that ``coarse_res``) against ``coefficients`` (K, n * n, 3)
    of a coarse lighting."""
    v = transfer.n_vertices
    out = np.empty((v, 3), np.float32) if out is None else out
    order = np.arange(v, dtype=np.int64) if order is None else order
    from ar_relight.relight.kernels import dot_kernel  # numba, when first needed

    full, coarse = dot_kernel()
    n = transfer.res if coarse_res is None else coarse_res
    check_rows("coefficients", coefficients, (None, n * n, 3))
    rows = np.ascontiguousarray(rows, np.int32)
    weights = np.ascontiguousarray(weights, np.float32)
    if coarse_res is None:
        full(transfer.offsets, transfer.index, transfer.value, transfer.open, rows, weights,
             coefficients, transfer.res, order, out)
        return out
    if getattr(transfer, "coarse_res", None) != coarse_res:
        raise ParameterError("coarse_res", f"the transfer's entries are not sorted "
                                           f"coarse-first for {coarse_res!r}")
    coarse(transfer.offsets, transfer.n_coarse, transfer.index, transfer.value, transfer.open,
           rows, weights, coefficients, transfer.res, _shift(transfer.res),
           _shift(coarse_res), order, out)
    return out


def dot_reference(transfer, rows, weights, coefficients, order=None, coarse_res=None):
    """NumPy reference of :func:`dot_products` (float64): the same sums, entry by entry."""
    v, res = transfer.n_vertices, transfer.res
    order = np.arange(v) if order is None else order
    counts = np.diff(transfer.offsets)
    owner = np.repeat(np.arange(v), counts)
    idx = transfer.index.astype(np.int64)
    use = np.ones(len(idx), bool)
    if coarse_res is not None:
        rank = np.arange(len(idx)) - np.repeat(transfer.offsets[:-1], counts)
        use = rank < np.repeat(transfer.n_coarse, counts)
        idx = (idx // res) * coarse_res + idx % res
    coef = coefficients.astype(np.float64)
    out = np.zeros((v, 3))
    for j in range(4):
        lit = coef[rows[owner[use], j], idx[use]] * transfer.value[use, None]
        np.add.at(out, owner[use], lit * weights[owner[use], j, None])
    dc = res * np.einsum("vj,vjc->vc", weights[transfer.open], coef[rows[transfer.open], 0])
    out[transfer.open] = dc
    back = np.empty_like(out)
    back[order] = out
    return back


def _mesh_bytes(transfer, sources):
    """Bytes a GridRelighter holds per mesh: the transfer reordered, the interpolation
    tables, the coarse counts and, with sources, each vertex's frame and bit-packed
    visibility."""
    v, n2 = transfer.n_vertices, transfer.res ** 2
    return int(transfer.nbytes + v * 44 + (v * (n2 // 8 + 36) if sources else 0))


class Reordered:
    """A sparse transfer's vertices in another order (the arrays the dot kernel reads).

    ``offsets``, ``index``, ``value``, ``open``, ``res`` as in
    :class:`ar_relight.prt.SparseTransfer`, entry v being vertex ``order[v]``. With
    ``coarse_res`` n, each vertex's entries in the n x n corner of the layout come first
    (each group in its stored order) and ``n_coarse`` (V,) int32 counts them; else
    ``n_coarse`` is None.
    """

    def __init__(self, tr, order, coarse_res=None):
        counts = np.diff(tr.offsets)[order]
        self.offsets = np.zeros(len(order) + 1, np.int64)
        np.cumsum(counts, out=self.offsets[1:])
        take = np.repeat(tr.offsets[:-1][order] - self.offsets[:-1], counts) + np.arange(
            self.offsets[-1])
        self.coarse_res, self.n_coarse = coarse_res, None
        if coarse_res is not None:
            take, self.n_coarse = _coarse_first(self.offsets, tr.index[take], take, tr.res,
                                                coarse_res)
        self.index, self.value = tr.index[take], tr.value[take]
        self.open, self.res, self.n_vertices = tr.open[order], tr.res, len(order)
        self.charts = tr.charts
        self.nbytes = sum(a.nbytes for a in (self.offsets, self.index, self.value, self.open,
                                            self.n_coarse) if a is not None)


def _coarse_first(offsets, index, take, res, coarse_res):
    """``take`` permuted so each vertex's entries in the coarse corner come first, and the
    count of those per vertex."""
    from ar_relight.relight.kernels import coarse_first_kernel

    perm = np.empty(len(take), np.int64)
    n_coarse = np.empty(len(offsets) - 1, np.int32)
    coarse_first_kernel()(offsets, index, _shift(res), int(coarse_res), perm, n_coarse)
    return take[perm], n_coarse


@dataclass
class GLGridLighting:
    """The full version's lighting when ``shading="gl"``: its coefficients stay on the GPU
    (``gl``, a :class:`ar_relight.relight.gl.GLLighting`, valid until the call after next),
    with what :meth:`GridRelighter.shade` needs besides, as a
    :class:`ar_relight.lighting.Lighting` has it."""

    gl: object
    scale: float
    version: int
    timings_ms: dict
    fidelity: str = "full"
    source_dirs: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    source_power: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))


class GridRelighter(Relighter):
    """The paper's method: lighting on a G x G normal grid, in the transfer's chart(s).

    Parameters
    ----------
    transfer : :class:`ar_relight.prt.SparseTransfer` of the mesh (V vertices, N x N).
    normals : (V, 3) unit vertex normals, world frame (the ones precompute used).
    albedo : (V, 3) float32 linear diffuse reflectance.
    grid : G. cap_deg : radius of an exactly lit cap around -Z (0: none; for one chart,
        ``ONE_CHART_CAP_DEG``).
    env_height, subsamples, keep : see :class:`ar_relight.lighting.LightingGrid`.
    shading : :data:`SHADING`, "cpu" (numba) or "gl": the full version's lighting and dot
        products as OpenGL compute shaders (falls back to "cpu" with one log line where no
        GL 4.3 context can be had; :attr:`shading` says which runs).

    Only the grid rows some vertex interpolates are made (``used_cells`` of the grid); the
    shadow plane has its own exact +Z lighting (``relight.shadow``).
    """

    name = "paper"
    fidelities = ("coarse", "full")
    budget_keeps_lighting = True  # a new transfer budget shades the last lighting again

    def __init__(self, transfer, normals, albedo, grid=DEFAULT_GRID, cap_deg=DEFAULT_CAP_DEG,
                 env_height=DEFAULT_ENV_HEIGHT, subsamples=DEFAULT_SUBSAMPLES, keep=None,
                 sources=SOURCES.default, shading=SHADING.default):
        self.shading = SHADING.check(shading)
        normals, self.albedo = check_inputs(transfer, normals, albedo)
        self.sources = SOURCES.check(sources)
        cap_deg = CAP_DEG.check(cap_deg)
        self.cap = normals[:, 2] < -np.cos(np.radians(cap_deg)) if cap_deg > 0 else \
            np.zeros(len(normals), bool)
        self.coarse_res = max(transfer.res >> COARSE_LEVELS, 1)
        env_height = ENV_HEIGHT.check(env_height)
        self.coarse_env_height = max(env_height * self.coarse_res // transfer.res, 2)
        check_grid_memory(grid, transfer.res, env_height, subsamples, transfer.charts,
                          int(self.cap.sum()), lightings=2,
                          extra_bytes=_mesh_bytes(transfer, self.sources) + lighting_bytes(
                              grid * grid * 2, self.coarse_res, self.coarse_env_height,
                              subsamples, lightings=2)["total"])
        if self.sources:
            # What the split-off sources need: each vertex's frame and visibility image.
            self.frames = frame(normals, transfer.charts).astype(np.float32)
            self.bits = visibility_bits(transfer)
        t0 = time.perf_counter()
        cells, weights = bilinear(normals, grid)
        charts = chart(normals, transfer.charts)
        used = np.zeros((transfer.charts, grid * grid), bool)
        used[np.repeat(charts, 4)[~np.repeat(self.cap, 4)],
             cells[~self.cap].ravel()] = True
        self.grid = LightingGrid(grid, transfer.res, env_height, subsamples,
                                 extra_normals=normals[self.cap], keep=keep,
                                 charts=transfer.charts, used_cells=used)
        g = self.grid
        log.info("lighting grid: %d of %d rows used by the mesh's vertices, %d skipped",
                 g.n_grid_rows, g.n_reach_rows, g.n_reach_rows - g.n_grid_rows)
        ckeep = None if keep is None else min(keep, self.coarse_res ** 2)
        self.coarse_grid = LightingGrid(grid, self.coarse_res, self.coarse_env_height,
                                        subsamples, extra_normals=normals[self.cap],
                                        keep=ckeep, charts=transfer.charts, used_cells=used)
        rows = g.row_of[charts[:, None], cells]
        rows[self.cap] = 0  # replaced below; their own rows
        if np.any(rows < 0):  # the chart margins of LightingGrid make this impossible
            raise RuntimeError("a vertex's grid neighbour has no lighting row in its chart")
        rows[self.cap] = (g.n_grid_rows + np.arange(self.cap.sum()))[:, None]
        weights[self.cap] = (1.0, 0.0, 0.0, 0.0)
        # Shade in grid-cell order, so consecutive vertices read the same lighting rows.
        self.order = np.lexsort((rows[:, 3], rows[:, 0])).astype(np.int64)
        self.transfer, self.transfer_coeffs = transfer, None
        self.sorted = Reordered(transfer, self.order, self.coarse_res)
        self.rows = np.ascontiguousarray(rows[self.order], np.int32)
        self.weights = np.ascontiguousarray(weights[self.order], np.float32)
        self._recent = {f: [] for f in self.fidelities}  # the last two lightings of each
        self._kd_over_pi = self.albedo / np.float32(np.pi)
        self._gl = self._gl_shader(keep) if self.shading == "gl" else None
        self.setup_s = time.perf_counter() - t0
        if cap_deg > 0:
            log.info("paper relighting: %d of %d vertices in the %.0f-degree cap around -Z "
                     "get their own lighting", self.cap.sum(), len(normals), cap_deg)

    @classmethod
    def build(cls, mesh, transfer=None, prt=None, **settings):
        """The grid relighter of a :class:`~ar_relight.prt.PreparedMesh` and its transfer."""
        return cls(transfer, mesh.normals, mesh.albedo, **settings)

    def _gl_shader(self, keep):
        """The full version's lighting and dot products on OpenGL compute shaders
        (:mod:`ar_relight.relight.gl`), or None with one log line saying why the CPU does them
        instead (no GL 4.3 context with compute shaders; ``keep``, which the shaders do not
        truncate). The coarse version stays on the CPU: a few ms, whatever the device."""
        from ar_relight.core.gl import GLUnavailable

        if keep is not None:
            log.warning("shading gl: the lighting truncation keep=%d runs on the CPU only; "
                        "shading on the CPU", keep)
        else:
            from ar_relight.relight.gl import GLGridShader

            try:
                shader = GLGridShader.from_relighter(self)
                log.info("shading gl: lighting grid and dot products on %s", shader.device)
                return shader
            except GLUnavailable as e:
                log.warning("shading gl: %s; shading on the CPU", e.reason)
        self.shading = "cpu"
        return None

    @property
    def nbytes(self):
        """Bytes that grow with the mesh: transfer and interpolation tables."""
        return self.sorted.nbytes + self.rows.nbytes + self.weights.nbytes + self.order.nbytes

    @property
    def state_bytes(self):
        """Bytes of the lighting state, whatever the mesh: footprints and one lighting of
        each fidelity."""
        return sum(g.footprints.nbytes + g.n_normals * g.res ** 2 * 12
                   for g in (self.grid, self.coarse_grid))

    def prepare(self, env):
        """The :class:`ar_relight.lighting.prepare.PreparedMap` of ``env`` (H, 2H, 3) at this
        relighter's ``env_height`` with its ``sources`` split off: checked, scaled and
        resampled once for every fidelity and the shadow."""
        return prepare_map(env, self.grid.env_height, self.sources)

    def _prepared(self, x, timings):
        """``x`` as a PreparedMap this relighter can use (without split-off sources when it
        has no visibility bits to shade them); its preparation's times go into ``timings``."""
        t0 = time.perf_counter()
        prep = as_prepared(x, self.grid.env_height, self.sources, bool(self.sources), timings)
        if prep is not x:
            timings["prepare"] = (time.perf_counter() - t0) * 1e3
        return prep

    def lighting(self, env, fidelity=None, out=None, stages=False):
        """:class:`ar_relight.lighting.Lighting` of a map (H, 2H, 3) or of what
        :meth:`prepare` returned, in version ``fidelity`` (one of :attr:`fidelities`; None:
        ``"full"``). Into ``out`` when given, else into the older of two buffers this
        relighter keeps per fidelity: a result stays valid until the call after next of the
        same fidelity, so one lighting can be shaded while the next is built. ``stages``
        times integration and Haar apart (slower)."""
        fidelity = self.fidelities[-1] if fidelity is None else fidelity
        if fidelity not in self.fidelities:
            raise ParameterError("fidelity", f"must be one of {', '.join(self.fidelities)}, "
                                             f"got {fidelity!r}")
        t = {}
        prep = self._prepared(env, t)
        recent = self._recent[fidelity]
        if out is None and len(recent) == 2:
            out = recent[0]  # the older of the two: the newer may still be in use
        if fidelity == "full" and self._gl is not None:
            gl = self._gl.lighting(prep.small, wait=stages)
            lit = GLGridLighting(gl, prep.scale, gl.version, gl.timings_ms)
        elif fidelity == "full":
            lit = self.grid.compute_resampled(prep.small, out, stages, prep.scale)
        else:
            t0 = time.perf_counter()
            h = prep.env_height
            with blas_on_caller():
                small = resample_env(prep.small.reshape(h, 2 * h, 3), self.coarse_env_height,
                                     checked=True)
            # The coarse corner of the N x N transform is (n / N) x the n x n one's.
            small = padded(small, self.coarse_res / self.transfer.res)
            t["resample coarse"] = (time.perf_counter() - t0) * 1e3
            lit = self.coarse_grid.compute_resampled(small, out, stages, prep.scale,
                                                     fidelity="coarse")
        lit.timings_ms.update(t)
        if not isinstance(lit, GLGridLighting):  # the GL shader keeps its own two buffers
            self._recent[fidelity] = [b for b in recent
                                      if b.coefficients is not lit.coefficients][-1:] + [lit]
        lit.source_dirs, lit.source_power = prep.source_dirs, prep.source_power
        return lit

    def shade(self, lighting, out=None):
        """Per-vertex radiance (V, 3) float32 for a :meth:`lighting` result, >= 0 (the
        coarse version from each vertex's coarse coefficients only)."""
        if isinstance(lighting, GLGridLighting):
            out = self._gl.shade(lighting.gl, out)
        else:
            coarse = self.coarse_res if lighting.fidelity == "coarse" else None
            out = dot_products(self.sorted, self.rows, self.weights, lighting.coefficients,
                               self.order, out, coarse_res=coarse)
        if len(lighting.source_dirs):
            from ar_relight.relight.kernels import source_kernel

            source_kernel()(self.frames, self.bits, lighting.source_dirs,
                            lighting.source_power, self.sorted.res, out)
        out *= self._kd_over_pi
        return finish_radiance(out, lighting.scale)

    def set_transfer_coeffs(self, k):
        """Shade with only each vertex's ``k`` largest-magnitude transfer coefficients (None:
        every stored one). This truncates the per-vertex visibility (the paper's sparse vertex
        coefficients), not the lighting (``keep``). Lightings stay valid; the split-off
        sources keep the full visibility."""
        k = check_int(k, "transfer_coeffs", 1, self.transfer.res ** 2, allow_none=True)
        tr = self.transfer if k is None else self.transfer.truncated(k)
        self.sorted, self.transfer_coeffs = Reordered(tr, self.order, self.coarse_res), k
        if self._gl is not None:
            self._gl.set_transfer(self.sorted)

    @property
    def budget(self):
        """The viewer's budget control: transfer coefficients per vertex (None: all)."""
        return self.transfer_coeffs

    def set_budget(self, value):
        """:meth:`set_transfer_coeffs` (the paper's budget); the last lighting stays valid."""
        self.set_transfer_coeffs(value)

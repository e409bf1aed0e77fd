"""Per-normal hemisphere lighting in Haar coefficients: the online half of the paper's method.

For each normal n_k (the G x G octahedral grid, plus any extra normals a caller asks for), the
lighting image in ``frame(n_k)`` on the N x N hemisphere map holds, per texel t::

    L_k[t] = integral over texel t of L_env(w) (n_k . w) dw          (cosine and solid angle in)

so a vertex's shading is ``Kd / pi * sum_t V[t] L_k[t]`` = ``Kd / pi * <haar(V), haar(L_k)>``
(the transform is orthonormal).

Convention
----------
*Energy-conserving integration*: the environment map is resampled to ``env_height`` rows by
exact solid-angle weights (:func:`ar_relight.envmap.downsample_area`), each of its pixels is
split into ``subsamples``² sub-pixels with their exact solid angles, and every sub-pixel above
n_k's horizon deposits ``L_p * Omega_sub * cos`` into the texel its direction falls in. Each
sub-pixel's power lands in exactly one texel, wherever it is: a lamp smaller than a texel keeps
its power, and a sun moving across texel borders moves its power, it does not flicker.
The footprints (pixel, texel, weight) depend only on the geometry; they are built once per
:class:`LightingGrid` and each change of light is one pass over them.

*Sizes*: footprints and lighting grow with the G² rows times the N² texels (and the footprints
with env_height² too). The memory a set-up needs is estimated from its settings alone
(:func:`check_grid_memory`, microseconds) and a set-up that cannot fit is refused, naming the
setting with the memory needed and available, before any normal or array exists.
*Range*: any finite map is integrated; one bright enough to overflow float32 sums is scaled
by a power of two first (:mod:`ar_relight.lighting.power`, :attr:`Lighting.scale`).
"""

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from ar_relight.core import memory
from ar_relight.core.equirect import (
    REC709_LUMINANCE,
    check_envmap,
    pixel_directions,
    pixel_solid_angles,
)
from ar_relight.core.errors import ParameterError
from ar_relight.core.frame import CHARTS, chart_frame, check_charts, frame
from ar_relight.core.hemisphere import RES, check_resolution
from ar_relight.core.memory import gib
from ar_relight.core.params import Param
from ar_relight.core.sphere_map import MIN_GRID, encode, grid_normals
from ar_relight.core.validate import check_array
from ar_relight.envmap.resample import downsample_area
from ar_relight.lighting.power import scaled_map

log = logging.getLogger(__name__)

# The lighting grid's settings, declared once (the relighting methods, the CLI and the
# benchmarks read them from here). G = 32: 1,320 rows in two charts, 0.85 % from exact on the
# bench's maps with the split-off sources (BENCHMARKS.md).
GRID = Param("grid", 32, "lighting normal grid G (G x G octahedral normals)", lo=MIN_GRID,
             metavar="G")
# 128 x 64 pixels: about one pixel per texel (both ~1.5e-3 sr).
ENV_HEIGHT = Param("env_height", 64, "rows of the map the lighting integrates", lo=2,
                   metavar="H")
SUBSAMPLES = Param("subsamples", 4, "sub-pixels per map pixel edge in the integration", lo=1,
                   hi=8)
KEEP = Param("keep", None, "lighting coefficients kept per grid normal, largest by "
             "luminance (none: all N x N)", lo=1, metavar="K")
DEFAULT_GRID = GRID.default
DEFAULT_RES = RES.default
DEFAULT_ENV_HEIGHT = ENV_HEIGHT.default
DEFAULT_SUBSAMPLES = SUBSAMPLES.default

# Memory is estimated from the settings alone, before anything is allocated, and a set-up that
# cannot fit is refused at once (as ``prt.mesh`` and ``capture.probe`` do, ``core.memory``).


def footprint_entries(res, env_height, subsamples):
    """Upper estimate of one normal's footprint entries: about one per pixel above its horizon
    (h² of the 2h²) times the texels a pixel's sub-pixels reach, (1 + N/h)², at most
    subsamples², plus 10 % for the pixels across the horizon. Measured: 0.68..0.93 of it over
    N 2..256, h 2..128, subsamples 1..8 (at most 14,161 of 18,022 at the defaults)."""
    return 1.1 * env_height**2 * min(subsamples**2, (1 + res / env_height) ** 2)


def grid_rows(grid, charts=CHARTS):
    """Upper bound of a :class:`LightingGrid`'s rows without building its normals: G² in one
    chart; in two, the cells that reach each chart, G² + 8G plus rounding (at most G² + 10G,
    counted for G = 2..1000) and never more than 2G²."""
    return grid * grid if charts == 1 else min(2 * grid * grid, grid * grid + 10 * grid)


def lighting_bytes(n_normals, res, env_height, subsamples, lightings=1):
    """Peak bytes of the lighting of ``n_normals`` normals, by part (and ``total``).

    ``tables``: the sub-pixel directions and solid angles; ``setup``: normals, frames and
    offsets per normal; ``footprints``: the lists kept (16-bit indices where they fit);
    ``lighting``: ``lightings`` coefficient arrays (K, N², 3) float32. The footprints are
    built as int32 lists and then copied, so the peak is the larger of that build and the
    footprints kept with their lightings.
    """
    entries = n_normals * footprint_entries(res, env_height, subsamples)
    index_bytes = (2 if 2 * env_height**2 <= 1 << 16 else 4) + (2 if res * res <= 1 << 16
                                                                else 4)
    parts = {"tables": 2 * (env_height * subsamples) ** 2 * 96,  # float64 twice, float32 once
             "setup": n_normals * 192,
             "footprints": entries * (index_bytes + 4),
             "lighting": n_normals * res * res * 12 * lightings}
    build = entries * 12 + parts["footprints"]
    parts["total"] = parts["tables"] + parts["setup"] + max(
        build, parts["footprints"] + parts["lighting"])
    return parts


def _refuse_if_too_big(given, defaults, need, label):
    """Raise ParameterError when ``need(given)`` bytes exceed the share of the available memory
    a stage may plan with (:mod:`ar_relight.core.memory`). It names the first setting of
    ``given`` (in order) that alone, at its default, would make it fit, else the first; returns
    the bytes needed."""
    total, avail = need(given), memory.available_bytes()
    if avail is None or memory.fits(total, avail):
        return total
    alone = [k for k in given if given[k] > defaults[k] and
             memory.fits(need({**given, k: defaults[k]}), avail)]
    what = alone[0] if alone else next(iter(given))
    settings = ", ".join(f"{k} {v}" for k, v in given.items())
    return memory.refuse_if_too_big(
        total, what, f"{given[what]} would need about {gib(total)} of memory for the {label} "
                     f"({settings})", f"use a smaller {what} (default {defaults[what]})",
        available=avail)


def check_grid_memory(grid, res=DEFAULT_RES, env_height=DEFAULT_ENV_HEIGHT,
                      subsamples=DEFAULT_SUBSAMPLES, charts=CHARTS, n_extra=0, lightings=2,
                      extra_bytes=0):
    """Refuse a :class:`LightingGrid` that cannot fit in memory, from its settings alone: no
    normal, footprint or array is made (microseconds; callable before any file is read).

    ``lightings``: coefficient arrays alive at once (a ``GridRelighter`` keeps two);
    ``extra_bytes``: what the caller holds besides (its transfer, say). Returns the bytes
    needed; raises :class:`ParameterError` naming ``grid`` (or ``env_height``,
    ``subsamples``, ``res`` when that one alone is what does not fit) with the memory needed
    and available.
    """
    given = {"grid": GRID.check(grid), "env_height": ENV_HEIGHT.check(env_height),
             "subsamples": SUBSAMPLES.check(subsamples), "res": check_resolution(res)}
    charts = check_charts(charts)
    defaults = {"grid": DEFAULT_GRID, "env_height": DEFAULT_ENV_HEIGHT,
                "subsamples": DEFAULT_SUBSAMPLES, "res": DEFAULT_RES}

    def need(v):
        rows = grid_rows(v["grid"], charts) + n_extra
        return lighting_bytes(rows, v["res"], v["env_height"], v["subsamples"],
                              lightings)["total"] + extra_bytes

    return _refuse_if_too_big(given, defaults, need, f"{charts}-chart lighting grid")


def check_normals_memory(n_normals, res=DEFAULT_RES, env_height=DEFAULT_ENV_HEIGHT,
                         subsamples=DEFAULT_SUBSAMPLES, extra_bytes=0):
    """:func:`check_grid_memory` for the lighting of ``n_normals`` given normals (one chunk
    of exact per-vertex lighting); names ``env_height``, ``subsamples`` or ``res``."""
    given = {"env_height": ENV_HEIGHT.check(env_height),
             "subsamples": SUBSAMPLES.check(subsamples), "res": check_resolution(res)}
    defaults = {"env_height": DEFAULT_ENV_HEIGHT, "subsamples": DEFAULT_SUBSAMPLES,
                "res": DEFAULT_RES}

    def need(v):
        return lighting_bytes(n_normals, v["res"], v["env_height"], v["subsamples"])[
            "total"] + extra_bytes

    return _refuse_if_too_big(given, defaults, need, f"lighting of {n_normals} normals")


@dataclass
class Footprints:
    """Texel footprints of K normals (CSR): normal k owns entries offsets[k]:offsets[k+1]."""

    offsets: np.ndarray  # (K + 1,) int64
    pixel: np.ndarray  # (E,) uint16 (int32 above 65,536 pixels), flattened (h, 2h) map index
    texel: np.ndarray  # (E,) uint16 (N <= 256), row * N + col on the hemisphere map
    weight: np.ndarray  # (E,) float32, solid angle * cos, sr

    @property
    def nbytes(self):
        return sum(a.nbytes for a in (self.offsets, self.pixel, self.texel, self.weight))


def _subsamples(env_height, subsamples):
    """Per pixel of the (h, 2h) map: sub-pixel directions (P, S, 3) float32 (world frame),
    their solid angles (P, S) float32, the pixel centres (P, 3) float32 and how far below a
    horizon a pixel's centre may be while a sub-pixel is still above it (P,) float32."""
    h, s = env_height, subsamples
    d = pixel_directions(h * s).reshape(h, s, 2 * h, s, 3).transpose(0, 2, 1, 3, 4)
    om = pixel_solid_angles(h * s).reshape(h, s, 2 * h, s).transpose(0, 2, 1, 3)
    d = d.reshape(h * 2 * h, s * s, 3)
    centre = pixel_directions(h).reshape(-1, 3)
    # cos of the largest angle from the centre to a sub-pixel; the sine bounds how far the
    # centre can sit below a horizon with part of the pixel above it (margin for the corners).
    cos_max = np.clip(np.einsum("psi,pi->ps", d, centre).min(axis=1), -1, 1)
    reach = np.sqrt(1 - cos_max**2) * 1.5 + 1e-6
    return (d.astype(np.float32), om.reshape(-1, s * s).astype(np.float32),
            centre.astype(np.float32), reach.astype(np.float32))


def build_footprints(normals, res, env_height, subsamples, charts=CHARTS, frames=None):
    """Texel footprints of unit normals (K, 3) (world frame) on the N x N hemisphere map, in
    ``frame(normals, charts)`` or the given (K, 3, 3) ``frames``."""
    normals = check_array("normals", np.asarray(normals, np.float64), (None, 3))
    sub_dir, sub_omega, centre, reach = _subsamples(env_height, subsamples)
    frames = frame(normals, charts) if frames is None else frames
    frames = np.ascontiguousarray(check_array("frames", frames, (len(normals), 3, 3)),
                                  np.float32)
    from ar_relight.lighting.kernels import footprint_kernels  # numba, when first needed

    count, fill = footprint_kernels()
    counts = count(frames, centre, reach, sub_dir, res)
    offsets = np.zeros(len(normals) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    e = int(offsets[-1])
    pix, tex = np.empty(e, np.int32), np.empty(e, np.int32)
    wgt = np.empty(e, np.float32)
    fill(frames, centre, reach, sub_dir, sub_omega, res, offsets, pix, tex, wgt)
    # The pass over these lists is most of a relight's memory traffic: 16-bit where they fit.
    pix_t = np.uint16 if len(centre) <= 1 << 16 else np.int32
    tex_t = np.uint16 if res * res <= 1 << 16 else np.int32
    return Footprints(offsets, pix.astype(pix_t), tex.astype(tex_t), wgt)


@dataclass
class Lighting:
    """Haar coefficients of the hemisphere lighting of every normal of a :class:`LightingGrid`.

    ``coefficients`` is (K, N * N, 3) float32, row k the flattened Mallat layout of normal k's
    lighting (units: radiance x sr): the grid's rows first, then the extra normals in the order
    given. ``row_of[c, g]`` is the row of grid normal g (= row * G + col) in chart c (-1 where
    that chart does not reach, or that no vertex interpolates: see ``used_cells``).
    ``timings_ms`` per stage of :meth:`LightingGrid.compute`. ``fidelity`` names the version
    of the light this is (``"full"``; a relighter's coarser versions name themselves).
    """

    coefficients: np.ndarray
    row_of: np.ndarray
    grid: int
    res: int
    n_extra: int
    version: int = 0
    timings_ms: dict = field(default_factory=dict)
    # Point sources split off the map (``lighting.sources``), shaded apart: (S, 3) each.
    source_dirs: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    source_power: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    # Everything above is the lighting of the map times this power of two (1 but for maps
    # bright enough to overflow float32 sums: ``lighting.power``); shading divides by it.
    scale: float = 1.0
    fidelity: str = "full"

    @property
    def extra(self):
        """(E, N * N, 3) the extra normals' rows."""
        return self.coefficients[len(self.coefficients) - self.n_extra:]


class LightingGrid:
    """Lighting of the G x G normal grid (and extra normals) from environment maps.

    Parameters
    ----------
    grid : G, normals on the octahedral sphere map (``core.sphere_map``).
    res : N, hemisphere map resolution (power of two).
    env_height : rows of the map the integration works on (the input is resampled to it).
    subsamples : sub-pixels per pixel edge in the integration.
    extra_normals : (E, 3) unit normals (world frame) computed exactly besides the grid, e.g. the
        vertices where interpolating on the grid is wrong.
    keep : keep only the ``keep`` largest coefficients per normal (by luminance), None: all.
    charts : the ``frame(n, charts)`` of the transfer the lighting will meet. With 2 charts,
        grid normals whose bilinear footprint reaches a chart get a row in it: the upper
        chart's cells satisfy |u| + |v| <= 1 + 4/G, the lower's |u| + |v| >= 1 - 4/G (a point's
        four neighbours lie within one cell, 2/G, in u and v), about 8 G cells in both.
    used_cells : (charts, G * G) bool, the cells some caller interpolates in each chart (a
        mesh's vertices: a relighter knows them); only those get a row, footprints and work
        (``row_of`` -1 elsewhere). None: every cell its chart reaches. ``n_reach_rows`` counts
        the rows the charts reach, ``n_grid_rows`` those made.
    """

    def __init__(self, grid=DEFAULT_GRID, res=DEFAULT_RES, env_height=DEFAULT_ENV_HEIGHT,
                 subsamples=DEFAULT_SUBSAMPLES, extra_normals=None, keep=None, charts=CHARTS,
                 used_cells=None):
        self.grid = GRID.check(grid)
        self.charts = check_charts(charts)
        self.res = check_resolution(res)
        self.env_height, self.subsamples = ENV_HEIGHT.check(env_height), \
            SUBSAMPLES.check(subsamples)
        self.keep = check_keep(keep, self.res)
        extra = np.zeros((0, 3)) if extra_normals is None else extra_normals
        self.extra_normals = check_array("extra_normals", np.asarray(extra, np.float64),
                                         (None, 3))
        # Before the G² normals exist: a grid that cannot fit is refused in microseconds.
        check_grid_memory(self.grid, self.res, self.env_height, self.subsamples, self.charts,
                          len(self.extra_normals), lightings=1)
        gn = grid_normals(self.grid)
        u, v = encode(gn)
        l1 = np.abs(u) + np.abs(v)
        reach = [l1 <= 1 + 4 / self.grid, l1 >= 1 - 4 / self.grid] if self.charts == 2 else \
            [np.ones(len(gn), bool)]
        self.n_reach_rows = int(sum(c.sum() for c in reach))
        if used_cells is not None:
            used = check_array("used_cells", np.asarray(used_cells), (self.charts, len(gn)))
            reach = [c & u.astype(bool) for c, u in zip(reach, used, strict=True)]
        self.row_of = np.full((self.charts, len(gn)), -1, np.int32)
        normals, frames, k = [], [], 0
        for c, cells in enumerate(reach):
            self.row_of[c, cells] = k + np.arange(cells.sum())
            k += int(cells.sum())
            normals.append(gn[cells])
            frames.append(chart_frame(gn[cells], c))
        self.n_grid_rows = k
        normals.append(self.extra_normals)
        frames.append(frame(self.extra_normals, self.charts))
        normals = np.concatenate(normals)
        t0 = time.perf_counter()
        self.footprints = build_footprints(normals, self.res, self.env_height, self.subsamples,
                                           frames=np.concatenate(frames))
        self.build_s = time.perf_counter() - t0
        self.n_normals = len(normals)
        self._version = 0
        log.info("lighting grid %dx%d in %d chart(s) (%d rows) + %d extra normals, %dx%d "
                 "texels: %d footprint entries (%.0f MB) built in %.2f s", self.grid, self.grid,
                 self.charts, self.n_grid_rows, len(self.extra_normals),
                 self.res, self.res, len(self.footprints.weight),
                 self.footprints.nbytes / 1e6, self.build_s)

    def compute(self, env, out=None, stages=False, scale=None):
        """Lighting coefficients for an environment map.

        Parameters
        ----------
        env : (H, 2H, 3) float32, scene-linear, world frame; any H (resampled, power kept);
            any finite values (scaled for headroom, see :attr:`Lighting.scale`).
        out : a previous :class:`Lighting` of this grid whose array is reused (a fresh 50 MB
            array costs more in page faults than the integration itself).
        stages : run integration and Haar as two passes, to time them apart (slower).
        scale : the power of two a caller has already checked and scaled ``env`` by
            (``lighting.power.scaled_map``), so the map is not checked and scanned again;
            None: done here.

        Returns
        -------
        :class:`Lighting`, coefficients (K, N * N, 3) float32.
        """
        t0 = time.perf_counter()
        if scale is None:
            env, scale = scaled_map(check_envmap(env))
        small = resample_env(env, self.env_height)
        resample_ms = (time.perf_counter() - t0) * 1e3
        lit = self.compute_resampled(small, out, stages, scale)
        lit.timings_ms["resample"] = resample_ms
        return lit

    def compute_resampled(self, small, out=None, stages=False, scale=1.0, fidelity="full"):
        """:meth:`compute` for a map already resampled to this grid's ``env_height``: ``small``
        (env_height * 2 env_height, 3) float32 (``resample_env``, or a
        :class:`ar_relight.lighting.prepare.PreparedMap`'s ``small``) or that map
        :func:`padded`, times ``scale``; the result says ``fidelity``."""
        want = 2 * self.env_height ** 2
        if small.ndim != 2 or len(small) != want or small.shape[1] not in (3, 4):
            raise ParameterError("small", f"expected ({want}, 3) pixels at env_height "
                                          f"{self.env_height}, got shape {small.shape}")
        t = {}
        shape = (self.n_normals, self.res * self.res, 3)
        coef = out.coefficients if out is not None and out.coefficients.shape == shape else \
            np.empty(shape, np.float32)
        integrate_footprints(self.footprints, small, self.res, coef, stages, t)
        t3 = time.perf_counter()
        if self.keep is not None:
            truncate(coef, self.keep)
            t["truncate"] = (time.perf_counter() - t3) * 1e3
        self._version += 1
        return Lighting(coef, self.row_of, self.grid, self.res, len(self.extra_normals),
                        self._version, t, scale=scale, fidelity=fidelity)


def check_keep(keep, res, what="keep"):
    """Lighting coefficients kept per normal: None (all) or 1..N*N (:data:`KEEP`, bounded by
    the hemisphere's N * N)."""
    keep = KEEP.check(keep, what)
    if keep is not None and keep > res * res:
        raise ParameterError(what, f"must be in 1..{res * res} (coefficients per normal), "
                                   f"got {keep!r}")
    return keep


def resample_env(env, env_height, checked=False):
    """The map at the integration's resolution, flattened: (env_height * 2 env_height, 3)
    float32, scene-linear, world frame; power kept (exact solid-angle weights). ``checked``:
    the map has already been through ``check_envmap`` and its finite check
    (``lighting.prepare``), so it is not scanned again."""
    env = env if checked else check_envmap(env)
    if env.shape[0] < env_height:
        reps = -(-env_height // env.shape[0])
        # Nearest up-sampling by an integer factor keeps every pixel's radiance over its own
        # area, so power is kept; then the exact resampling to the target height.
        env = np.repeat(np.repeat(env, reps, axis=0), reps, axis=1)
    if env.shape[0] != env_height:
        env = downsample_area(env, env_height, checked=checked)  # finite: checked before
    return np.ascontiguousarray(env.reshape(-1, 3), np.float32)


def padded(env, gain=1.0):
    """A flattened map (P, 3) as the kernels read it: (P, 4) float32, RGB times ``gain`` and a
    fourth lane 0 (one 16-byte load per pixel)."""
    out = np.zeros((len(env), 4), np.float32)
    out[:, :3] = env
    if gain != 1.0:
        out *= np.float32(gain)
    return out


def check_rows(name, a, shape):
    """``a`` as the vector kernels address it: a C-contiguous float32 array of ``shape``
    (they step through rows of 3 or 4 floats by a constant stride)."""
    a = check_array(name, a, shape)
    if a.dtype != np.float32 or not a.flags.c_contiguous:
        raise ParameterError(name, f"must be a C-contiguous float32 array, got {a.dtype}"
                                   f"{'' if a.flags.c_contiguous else ' (not contiguous)'}")
    return a


def integrate_footprints(footprints, env, res, out, stages=False, timings=None):
    """Integrate a map over footprints and Haar-transform: out (K, N * N, 3) float32.

    ``env`` is the flattened (env_height * 2 env_height, 3) float32 map the footprints were built
    for, or that map already :func:`padded` (P, 4). ``stages`` runs the two steps as separate
    passes and records their times (ms) in ``timings``; otherwise one fused pass, recorded as
    ``integrate+haar``.
    """
    fp, timings = footprints, {} if timings is None else timings
    from ar_relight.lighting.kernels import lighting_kernels

    integrate, haar, fused = lighting_kernels()
    t0 = time.perf_counter()
    check_rows("out", out, (len(fp.offsets) - 1, res * res, 3))
    env = padded(check_array("env", env, (None, 3))) if env.shape[-1] == 3 else \
        check_rows("env", env, (None, 4))
    if stages:
        integrate(fp.offsets, fp.pixel, fp.texel, fp.weight, env, out)
        t1 = time.perf_counter()
        haar(out, res)
        timings.update(integrate=(t1 - t0) * 1e3, haar=(time.perf_counter() - t1) * 1e3)
    else:
        fused(fp.offsets, fp.pixel, fp.texel, fp.weight, env, out, res)
        timings["integrate+haar"] = (time.perf_counter() - t0) * 1e3
    return out


def integrate_reference(footprints, env, res):
    """NumPy reference of :func:`integrate_footprints`: (K, N * N, 3) float64 Haar
    coefficients of ``env`` (P, 3) integrated over the footprints (every entry's
    weight * radiance added into its texel, then :func:`ar_relight.core.haar.haar2d`)."""
    from ar_relight.core.haar import haar2d

    fp = footprints
    k = len(fp.offsets) - 1
    normal = np.repeat(np.arange(k), np.diff(fp.offsets))
    img = np.zeros((k, res * res, 3))
    np.add.at(img, (normal, fp.texel.astype(np.int64)),
              fp.weight[:, None].astype(np.float64) * env[fp.pixel.astype(np.int64)])
    planes = img.reshape(k, res, res, 3).transpose(0, 3, 1, 2).reshape(-1, res, res)
    return haar2d(planes).reshape(k, 3, res * res).transpose(0, 2, 1)


def truncate(coef, keep):
    """Zero all but the ``keep`` largest coefficients (by luminance magnitude) of each row of
    (K, M, 3) coefficients, in place."""
    from ar_relight.lighting.kernels import truncate_kernel

    truncate_kernel()(coef, int(keep), REC709_LUMINANCE.astype(np.float32))

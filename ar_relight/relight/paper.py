"""The paper's shading: radiance = Kd / pi * <L(n_v), V_v>, on the normal grid or exact.

Convention
----------
Outgoing radiance per vertex, (V, 3) float32, scene-linear, same units as the environment map:
``albedo / pi * sum_t V_v[t] L(n_v)[t]`` where ``L(n)[t]`` is the cosine- and solid-angle-weighted
integral of the map over hemisphere texel t of ``frame(n)`` (:mod:`ar_relight.lighting.grid`)
and ``V_v`` the vertex's visibility from precompute, both as orthonormal Haar coefficients.

*Grid* (:class:`GridRelighter`): ``L(n_v)`` is interpolated bilinearly between the four
grid normals around n_v on the octahedral sphere map. *The -Z cap*: ``frame(n)`` turns by twice
the azimuth of n around -Z (its one singular point), so neighbouring grid normals' lighting is
expressed in frames rotated far from n_v's own and interpolating them is wrong there. Vertices
within ``cap_deg`` of -Z get their own lighting, integrated exactly at their normal, as extra
rows of the same lighting pass. *Exact* (:class:`ExactRelighter`): every vertex's own lighting,
in chunks, the reference for the grid's error.
"""

import logging
import time

import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.core.sphere_map import bilinear
from ar_relight.core.validate import check_array
from ar_relight.lighting.grid import (
    DEFAULT_ENV_HEIGHT,
    DEFAULT_GRID,
    DEFAULT_SUBSAMPLES,
    LightingGrid,
    build_footprints,
    integrate_footprints,
    resample_env,
)
from ar_relight.relight.kernels import dot_kernel

log = logging.getLogger(__name__)

# Measured (bench accuracy, torus knot, docs/ARCHITECTURE.md): beyond ~20 degrees from -Z the
# grid's error is that of its spacing; inside, the frame's twist dominates.
DEFAULT_CAP_DEG = 20.0


def _check_inputs(transfer, normals, albedo):
    v = transfer.n_vertices
    normals = check_array("normals", np.asarray(normals, np.float64), (v, 3))
    albedo = check_array("albedo", np.asarray(albedo, np.float32), (v, 3))
    return normals, albedo


def _shade(transfer, rows, weights, coefficients, albedo, out=None):
    """albedo / pi * interpolated dot products: (V, 3) float32."""
    out = np.empty((transfer.n_vertices, 3), np.float32) if out is None else out
    dot_kernel()(transfer.offsets, transfer.index, transfer.value, transfer.open, rows,
                 weights, coefficients, transfer.res, out)
    out *= albedo / np.float32(np.pi)
    return out


class GridRelighter:
    """The paper's method: lighting on a G x G normal grid, the -Z cap exact.

    Parameters
    ----------
    transfer : :class:`ar_relight.prt.SparseTransfer` of the mesh (V vertices, N x N).
    normals : (V, 3) unit vertex normals, world frame (the ones precompute used).
    albedo : (V, 3) float32 linear diffuse reflectance.
    grid : G. cap_deg : radius of the exact cap around -Z (0: interpolate everywhere).
    env_height, subsamples, keep : see :class:`ar_relight.lighting.LightingGrid`.
    """

    name = "paper"

    def __init__(self, transfer, normals, albedo, grid=DEFAULT_GRID, cap_deg=DEFAULT_CAP_DEG,
                 env_height=DEFAULT_ENV_HEIGHT, subsamples=DEFAULT_SUBSAMPLES, keep=None):
        normals, self.albedo = _check_inputs(transfer, normals, albedo)
        if not 0 <= cap_deg < 90:
            raise InputError("cap_deg", f"must be in [0, 90), got {cap_deg!r}")
        t0 = time.perf_counter()
        self.transfer = transfer
        self.cap = normals[:, 2] < -np.cos(np.radians(cap_deg)) if cap_deg > 0 else \
            np.zeros(len(normals), bool)
        self.grid = LightingGrid(grid, transfer.res, env_height, subsamples,
                                 extra_normals=normals[self.cap], keep=keep)
        rows, weights = bilinear(normals, self.grid.grid)
        g2 = self.grid.grid ** 2
        rows[self.cap] = (g2 + np.arange(self.cap.sum()))[:, None]
        weights[self.cap] = (1.0, 0.0, 0.0, 0.0)
        self.rows, self.weights = rows.astype(np.int32), weights.astype(np.float32)
        self.setup_s = time.perf_counter() - t0
        log.info("paper relighting: %d of %d vertices in the %.0f-degree cap around -Z get "
                 "their own lighting", self.cap.sum(), len(normals), cap_deg)

    @property
    def nbytes(self):
        """Bytes held per relight: transfer, footprints, interpolation tables."""
        return (self.transfer.nbytes + self.grid.footprints.nbytes + self.rows.nbytes
                + self.weights.nbytes)

    def lighting(self, env, out=None, stages=False):
        """:class:`ar_relight.lighting.Lighting` of this map (``out`` reused when given)."""
        return self.grid.compute(env, out=out, stages=stages)

    def shade(self, lighting, out=None):
        """Per-vertex radiance (V, 3) float32 for a :meth:`lighting` result."""
        return _shade(self.transfer, self.rows, self.weights, lighting.coefficients,
                      self.albedo, out)

    def relight(self, env):
        return self.shade(self.lighting(env))


class ExactRelighter:
    """Every vertex's own hemisphere lighting (no grid): the reference for the grid's error.

    Same integration and dot products as :class:`GridRelighter`, in chunks of ``chunk``
    vertices (footprints are built per chunk and dropped: ~ 0.1 MB per vertex).
    """

    name = "exact"

    def __init__(self, transfer, normals, albedo, env_height=DEFAULT_ENV_HEIGHT,
                 subsamples=DEFAULT_SUBSAMPLES, chunk=512):
        self.normals, self.albedo = _check_inputs(transfer, normals, albedo)
        self.transfer, self.env_height, self.subsamples = transfer, env_height, subsamples
        self.chunk = int(chunk)
        self.setup_s = 0.0

    @property
    def nbytes(self):
        return self.transfer.nbytes

    def lighting(self, env, out=None, stages=False):
        # The lighting of every vertex does not fit in memory: keep the map, shade in chunks.
        return resample_env(env, self.env_height)

    def shade(self, env_small, out=None):
        tr, res = self.transfer, self.transfer.res
        v = tr.n_vertices
        out = np.empty((v, 3), np.float32) if out is None else out
        coef = np.empty((min(self.chunk, v), res * res, 3), np.float32)
        for a in range(0, v, self.chunk):
            b = min(a + self.chunk, v)
            fp = build_footprints(self.normals[a:b], res, self.env_height, self.subsamples)
            integrate_footprints(fp, env_small, res, coef[: b - a])
            rows = np.zeros((b - a, 4), np.int32)
            rows[:, 0] = np.arange(b - a)
            weights = np.zeros((b - a, 4), np.float32)
            weights[:, 0] = 1.0
            out[a:b] = _shade(_Rows(tr, a, b), rows, weights, coef, self.albedo[a:b])
        return out

    def relight(self, env):
        return self.shade(self.lighting(env))


class _Rows:
    """Vertices a..b of a sparse transfer, as the dot kernel reads it."""

    def __init__(self, tr, a, b):
        self.offsets = tr.offsets[a:b + 1]
        self.index, self.value, self.res = tr.index, tr.value, tr.res
        self.open = tr.open[a:b]
        self.n_vertices = b - a

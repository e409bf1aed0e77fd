"""The paper's shading without the grid: every vertex's own Haar lighting, integrated at its
normal (``exact``), the reference for the grid's error.

Radiance = Kd / pi * <L(n_v), V_v> as in :mod:`ar_relight.relight.paper` (its convention and
range), with ``L(n_v)`` integrated exactly at each vertex's normal. The lighting of every
vertex does not fit in memory, so the map is kept and the vertices are shaded in chunks.
"""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.errors import ParameterError
from ar_relight.core.validate import check_int
from ar_relight.lighting.grid import (
    DEFAULT_ENV_HEIGHT,
    DEFAULT_SUBSAMPLES,
    ENV_HEIGHT,
    SUBSAMPLES,
    build_footprints,
    check_normals_memory,
    integrate_footprints,
)
from ar_relight.lighting.power import finish_radiance
from ar_relight.lighting.prepare import as_prepared, prepare_map
from ar_relight.relight.base import Relighter
from ar_relight.relight.paper import Reordered, check_inputs, dot_products


@dataclass
class ExactLighting:
    """What :class:`ExactRelighter` shades: the map resampled for the integration,
    (env_height * 2 env_height, 3) float32, times ``scale`` (a power of two, see
    :mod:`ar_relight.lighting.power`), in its one version ``fidelity``."""

    pixels: np.ndarray
    scale: float = 1.0
    fidelity: str = "full"


class ExactRelighter(Relighter):
    """Every vertex's own hemisphere lighting (no grid): the reference for the grid's error.

    Same integration and dot products as :class:`~ar_relight.relight.paper.GridRelighter`,
    in chunks of ``chunk`` vertices (footprints are built per chunk and dropped: ~ 0.1 MB per
    vertex). ``rows`` shades only those vertices (an int array), in that order:
    (len(rows), 3).
    :meth:`lighting` gives an :class:`ExactLighting`.
    """

    name = "exact"
    fidelities = ("full",)

    def __init__(self, transfer, normals, albedo, env_height=DEFAULT_ENV_HEIGHT,
                 subsamples=DEFAULT_SUBSAMPLES, chunk=512, rows=None):
        self.normals, self.albedo = check_inputs(transfer, normals, albedo)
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

    @classmethod
    def build(cls, mesh, transfer=None, prt=None, **settings):
        """The exact relighter of a :class:`~ar_relight.prt.PreparedMesh` and its transfer."""
        return cls(transfer, mesh.normals, mesh.albedo, **settings)

    @property
    def nbytes(self):
        return self.transfer.nbytes

    def prepare(self, env):
        """The map checked, scaled and resampled once (no sources: each vertex integrates
        the whole map)."""
        return prepare_map(env, self.env_height, 0)

    def lighting(self, env, fidelity=None, out=None, stages=False):
        """An :class:`ExactLighting` of a map or of what :meth:`prepare` returned."""
        if fidelity not in (None, "full"):
            raise ParameterError("fidelity", f"must be full, got {fidelity!r}")
        # The lighting of every vertex does not fit in memory: keep the map, shade in chunks.
        prep = as_prepared(env, self.env_height, 0, keep_sources=False)
        return ExactLighting(prep.small, prep.scale)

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

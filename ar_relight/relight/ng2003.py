"""All-frequency wavelet PRT (Ng, Ramamoorthy, Hanrahan 2003): diffuse, direct light only.

Transfer and lighting live on the same world-frame cube map
(:mod:`ar_relight.relight.worldvis`), each face 2D-Haar transformed with
:func:`ar_relight.core.haar.haar2d` (orthonormal, non-standard, Mallat layout), so
radiance = albedo / pi * sum over texels of T_v L' equals the same sum over coefficients
(Parseval), and a non-linear approximation keeps only the k largest lighting coefficients.

- Transfer T_v(omega) = V(omega) max(0, n . omega) at the texel centres (the cosine inside,
  the solid angle not: it is in the lighting), per face Haar, stored sparse.
- Lighting L'_texel = integral of L over the texel
  (:func:`~ar_relight.relight.worldvis.cube_lighting_operator`), per face Haar. The texel
  solid angle inside L' is Ng's area weighting: coefficients are ranked by the light they
  carry, not by radiance.
- Coefficient index = face * res^2 + (row, col) position in that face's Mallat layout.
- Range: the lighting is float64 (a float32 map's power can exceed float32); the shading
  sums are float32, of the lighting divided by a power of two when it is extreme
  (``lighting.power.float32_operand``; 1 for every ordinary light, so no float64 copy of
  the transfer per call), and the radiance, a sum of non-negative terms but for the
  light's truncation and the transfer's rounding, is clipped at 0.
"""

import time
from dataclasses import dataclass
from math import pi

import numpy as np
import scipy.sparse

from ar_relight.core.equirect import REC709_LUMINANCE, check_envmap
from ar_relight.core.errors import InputError
from ar_relight.core.haar import haar2d
from ar_relight.core.params import Param
from ar_relight.core.validate import check_array, check_int
from ar_relight.lighting.power import F32_MAX, float32_operand, peak_radiance
from ar_relight.relight.peer import PeerRelighter, into
from ar_relight.relight.worldvis import (
    CUBE_RES,
    check_cube_res,
    check_visibility,
    clamped_cosine,
    cube_lighting_operator,
    cube_visibility,
)

# Transfer coefficients at or below this magnitude are not stored. T is in [0, 1]; a face's
# coefficients are sums of +-2^-level T differences, so exact zeros (blocks of constant
# visibility x cosine, the whole region below the horizon) come out as exact zeros and
# float32 rounding of the others is ~1e-7. Dropping |c| <= 1e-6 changes a vertex's
# radiance by at most 1e-6 * sum |L'| over the dropped coefficients.
TINY = 1e-6
CHUNK_VERTICES = 512  # one chunk's dense float32 transform at res 32: 512 x 6144 x 4 B = 12 MB

# The method's setting: 100 of the 6,144 coefficients of a 32^2 cube map (Ng et al. used
# 100..200). More than a cube map holds is refused: it would only repeat "all".
K = Param("k", 100, "largest cube-map Haar coefficients of the light kept", lo=1,
          hi=6 * CUBE_RES ** 2)


def _sparsify_rows(coeffs, keep):
    """(B, K) float32 → (counts (B,), cols int32, vals float32) of the stored coefficients."""
    mag = np.abs(coeffs)
    mask = mag > TINY
    if keep is not None and keep < coeffs.shape[1]:
        top = np.argpartition(-mag, keep - 1, axis=1)[:, :keep]
        chosen = np.zeros_like(mask)
        np.put_along_axis(chosen, top, True, axis=1)
        mask &= chosen
    rows, cols = np.nonzero(mask)
    return mask.sum(axis=1), cols.astype(np.int32), coeffs[rows, cols]


@dataclass
class NgPRT:
    """Precomputed wavelet transfer of one mesh.

    Attributes
    ----------
    transfer : scipy.sparse.csc_matrix (V, 6 res^2) float32, int32 indices: per vertex the
        stored Haar coefficients of V max(0, n . omega) (dimensionless).
    albedo : (V, 3) float32 linear diffuse reflectance.
    cube_res : cube-map resolution.
    transfer_keep : largest coefficients kept per vertex (None: every |c| > TINY).
    precompute_s : wall seconds of :meth:`precompute` (visibility included when it was
        computed there, not when passed in).
    """

    transfer: scipy.sparse.csc_matrix
    albedo: np.ndarray
    cube_res: int
    transfer_keep: int | None = None
    precompute_s: float = 0.0

    @classmethod
    def precompute(cls, mesh, cube_res=CUBE_RES, transfer_keep=None, visibility=None, workers=None):
        """Sparse Haar transfer of a :class:`~ar_relight.prt.mesh.PreparedMesh`.

        Parameters
        ----------
        cube_res : cube-map resolution, a power of two (the Haar transform needs it).
        transfer_keep : keep only this many largest-magnitude coefficients per vertex;
            None (the default) keeps every one above TINY, so that shading with all
            lighting coefficients is exactly the texel sum and the only approximation is
            the one under study, the lighting's. At res 32 that is about half the 6,144
            coefficients of a vertex (those of the region below its horizon are zero),
            8 bytes each (float32 value, int32 row index) in the CSC matrix.
        visibility : (V, 6 cube_res^2) uint8 from
            :func:`~ar_relight.relight.worldvis.cube_visibility`, or None to compute it.
        workers : processes for the visibility rays (default: all cores).
        """
        t0 = time.perf_counter()
        res = check_cube_res(cube_res, power_of_two=True)
        k_all = 6 * res * res
        transfer_keep = check_int(transfer_keep, "transfer_keep", 1, k_all, allow_none=True)
        n = len(mesh.vertices)
        if visibility is None:
            visibility = cube_visibility(mesh, res, workers)
        vis = check_visibility(visibility, n, res)
        counts, cols, vals = [], [], []
        for i in range(0, n, CHUNK_VERTICES):
            sl = slice(i, i + CHUNK_VERTICES)
            t = clamped_cosine(mesh.normals[sl], res) * vis[sl]
            c = haar2d(t.reshape(-1, 6, res, res)).reshape(-1, k_all)
            parts = _sparsify_rows(c, transfer_keep)
            for acc, p in zip((counts, cols, vals), parts, strict=True):
                acc.append(p)
        indptr = np.zeros(n + 1, np.int64)
        np.cumsum(np.concatenate(counts) if counts else [], out=indptr[1:])
        csr = scipy.sparse.csr_matrix(
            (np.concatenate(vals) if vals else np.zeros(0, np.float32),
             np.concatenate(cols) if cols else np.zeros(0, np.int32), indptr),
            shape=(n, k_all))
        transfer = csr.tocsc()  # columns gather fast: shading reads k lighting columns
        transfer.indices = transfer.indices.astype(np.int32, copy=False)
        albedo = np.asarray(mesh.albedo, np.float32)
        return cls(transfer, albedo, res, transfer_keep, time.perf_counter() - t0)

    @property
    def nbytes(self):
        """Bytes of the sparse transfer (values, row indices, column pointers)."""
        t = self.transfer
        return int(t.data.nbytes + t.indices.nbytes + t.indptr.nbytes)

    def lighting_coefficients(self, env, subsamples=None):
        """Every Haar coefficient of the texel-integrated lighting: (6 res^2, 3) float64.

        Parameters
        ----------
        env : (H, 2H, 3) float32 equirect map, scene-linear, world frame.
        subsamples : sub-pixels per pixel edge of the integration into texels; default
            max(4, ceil(8 res / H)), small enough for every texel to get its share (see
            :func:`~ar_relight.relight.worldvis.cube_lighting_operator`).
        """
        env = check_envmap(env)
        peak_radiance(env)  # NaN and Inf refused
        res = self.cube_res
        if subsamples is None:
            subsamples = max(4, -(-8 * res // env.shape[0]))
        op = cube_lighting_operator(env.shape[0], res, subsamples)
        texel = op @ env.reshape(-1, 3).astype(np.float64)  # (6 res^2, 3)
        faces = np.moveaxis(texel.reshape(6, res, res, 3), -1, 0)  # (3, 6, res, res)
        return np.moveaxis(haar2d(faces), 0, -1).reshape(-1, 3)

    def lighting(self, env, k=100, subsamples=None):
        """Non-linear approximation of the lighting: its k largest Haar coefficients.

        Parameters
        ----------
        env : (H, 2H, 3) float32 equirect map, scene-linear, world frame.
        k : coefficients kept, ranked by |luminance| (Rec.709 weights) of the coefficient;
            k above 6 res^2 keeps all.
        subsamples : sub-pixels per pixel edge (default: see :meth:`lighting_coefficients`).

        Returns
        -------
        indices (k,) int64 coefficient indices, largest first (ties by index); values
        (k, 3) float64, relative radiance x steradians.
        """
        k = check_int(k, "k", K.lo)
        c = self.lighting_coefficients(env, subsamples)
        mag = np.abs(c @ REC709_LUMINANCE)
        idx = np.argsort(-mag, kind="stable")[: min(int(k), len(c))]
        return idx.astype(np.int64), c[idx]

    def shade(self, lighting):
        """Outgoing radiance per vertex: (V, 3) float32, albedo / pi * sum_j T_v[j] L'_j,
        clipped at 0 (see the module's range).

        Parameters
        ----------
        lighting : (indices (k,), values (k, 3)) from :meth:`lighting`.
        """
        try:
            idx, vals = lighting
        except (TypeError, ValueError):
            raise InputError("lighting", "expected (indices, values) from NgPRT.lighting, "
                                         f"got {type(lighting).__name__}") from None
        idx = check_array("lighting indices", idx, (None,))
        vals = check_array("lighting values", vals, (len(idx), 3))
        k_all = self.transfer.shape[1]
        if len(idx) and (idx.min() < 0 or idx.max() >= k_all):
            raise InputError("lighting indices", f"must lie in 0..{k_all - 1}, got "
                                                 f"{idx.min()}..{idx.max()}")
        light, s = float32_operand(vals)
        rad = np.asarray(self.transfer[:, idx] @ light, np.float32)
        rad *= self.albedo / np.float32(pi)
        if s != 1.0:  # an extreme light: the product scaled back in float64
            rad = (rad.astype(np.float64) * s).clip(-F32_MAX, F32_MAX).astype(np.float32)
        return np.clip(rad, 0.0, None, out=rad)


class NgRelighter(PeerRelighter):
    """Ng et al. 2003: the k largest cube-map Haar coefficients of the light. Its budget is k:
    a new one needs the lighting's coefficients ranked again."""

    name = "ng2003"

    def __init__(self, mesh, k, prt=None):
        self.prt = prt or NgPRT.precompute(mesh)
        self.set_budget(k)
        self.precompute_s = self.prt.precompute_s

    @classmethod
    def build(cls, mesh, transfer=None, prt=None, *, k):
        return cls(mesh, k, prt)

    @property
    def k(self):
        return self._budget

    @property
    def nbytes(self):
        return self.prt.nbytes

    def set_budget(self, k):
        """Keep the ``k`` largest coefficients from the next lighting on (1..all of them)."""
        self._budget = check_int(k, "k", K.lo, self.prt.transfer.shape[1])

    def _light(self, env):
        return self.prt.lighting(env, k=self.k)

    def shade(self, lighting, out=None):
        return into(out, self.prt.shade(lighting.data))

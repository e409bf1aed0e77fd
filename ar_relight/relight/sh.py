"""Spherical-harmonic PRT, diffuse and shadowed (Sloan, Kautz, Snyder 2002), world frame.

Per vertex, the transfer vector T_i = sum over cube texels of V(omega) max(0, n . omega)
Omega_texel Y_i(omega) (visibility from :func:`~ar_relight.relight.worldvis.cube_visibility`);
the lighting vector L_i = sum over env pixels of L_p Omega_p Y_i(omega_p); outgoing radiance
= albedo / pi * T . L. A band-limited projection rings: radiance may come out negative, and
is returned as it is (not clipped); :func:`negative_count` counts the vertices where it does.
The lighting is float64; the dot products are float32, of the lighting divided by a power of
two when it is extreme (``lighting.power.float32_operand``), so any finite map gives finite
radiance (only beyond float32's range, which no map's ringing reaches in practice, is it
clipped to it) at a plain float32 product's speed.

SH convention
-------------
Real, orthonormal over the sphere, ``order`` bands l = 0 .. order - 1, order^2 coefficients,
index i = l^2 + l + m, m = -l .. l. With the Condon-Shortley phase left out (as in Sloan's
"Stupid spherical harmonics tricks") and theta, phi the world-frame polar angle from +Z and
azimuth from +X towards +Y::

    Y_l^0  = K_l^0 P_l^0(cos theta)
    Y_l^m  = sqrt(2) K_l^m cos(m phi) P_l^m(cos theta)        m > 0
    Y_l^-m = sqrt(2) K_l^m sin(m phi) P_l^m(cos theta)        m > 0
    K_l^m  = sqrt((2l + 1) / (4 pi) * (l - m)! / (l + m)!)

P_l^m without the (-1)^m factor, so Y_1^-1, Y_1^0, Y_1^1 = sqrt(3 / (4 pi)) * (y, z, x).
"""

import functools
import time
from dataclasses import dataclass
from math import factorial, pi, sqrt

import numpy as np

from ar_relight.core.equirect import check_envmap, pixel_directions, pixel_solid_angles
from ar_relight.core.errors import InputError
from ar_relight.core.params import Param
from ar_relight.core.validate import check_array, check_int
from ar_relight.lighting.power import F32_MAX, float32_operand, peak_radiance
from ar_relight.relight.peer import PeerRelighter, into
from ar_relight.relight.worldvis import (
    CUBE_RES,
    check_cube_res,
    check_visibility,
    clamped_cosine,
    cube_visibility,
    texel_directions,
    texel_solid_angles,
)

MAX_ORDER = 8
CHUNK_VERTICES = 1024  # one chunk's float64 integrand at res 32: 1024 x 6144 x 8 B = 50 MB


# The method's setting: 4 bands (16 coefficients) is the classic choice for diffuse PRT.
ORDER = Param("order", 4, "SH bands (order^2 coefficients per channel)", lo=1, hi=MAX_ORDER)


def check_order(order, name="order", limit=MAX_ORDER):
    """Validate an SH order (number of bands) in 1..limit; return it as int."""
    return check_int(order, name, ORDER.lo, limit)


def sh_basis(d, order):
    """Real orthonormal SH at unit directions (convention in the module docstring).

    Parameters
    ----------
    d : (..., 3) float, unit directions, world frame.
    order : number of bands, 1..8.

    Returns
    -------
    (..., order^2) float64.
    """
    order = check_order(order)
    d = np.asarray(d, np.float64)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    out = np.empty((*d.shape[:-1], order * order))
    # sin^m(theta) cos(m phi) and sin^m(theta) sin(m phi) are Re, Im of (x + i y)^m, and
    # P_l^m = sin^m(theta) Q_l^m(z) with Q a polynomial: no division by sin(theta) at poles.
    c, s = np.ones_like(x), np.zeros_like(x)
    q_mm = np.ones_like(z)
    for m in range(order):
        if m:
            c, s = x * c - y * s, x * s + y * c
            q_mm = q_mm * (2 * m - 1)
        q_prev, q = np.zeros_like(z), q_mm
        for band in range(m, order):
            if band == m + 1:
                q_prev, q = q, (2 * m + 1) * z * q_mm
            elif band > m + 1:
                q_prev, q = q, ((2 * band - 1) * z * q - (band + m - 1) * q_prev) / (band - m)
            k = sqrt((2 * band + 1) / (4 * pi) * factorial(band - m) / factorial(band + m))
            if m == 0:
                out[..., band * band + band] = k * q
            else:
                out[..., band * band + band + m] = sqrt(2) * k * q * c
                out[..., band * band + band - m] = sqrt(2) * k * q * s
    return out


@functools.lru_cache(maxsize=4)
def _env_projection(env_height, order):
    """(H * 2H, order^2) float64: Omega_p Y_i(omega_p) at the pixel centres."""
    w = sh_basis(pixel_directions(env_height).reshape(-1, 3), order)
    w *= pixel_solid_angles(env_height).reshape(-1, 1)
    w.flags.writeable = False
    return w


def negative_count(radiance):
    """Number of vertices with any channel of ``radiance`` (V, 3) below zero (SH ringing)."""
    r = check_array("radiance", radiance, (None, 3))
    return int(np.count_nonzero((r < 0).any(axis=1)))


@dataclass
class SHPRT:
    """Precomputed SH transfer of one mesh.

    Attributes
    ----------
    transfer : (V, order^2) float32, steradians; world-frame SH coefficients of
        V(omega) max(0, n . omega).
    albedo : (V, 3) float32 linear diffuse reflectance.
    order : number of SH bands stored.
    cube_res : cube-map resolution the transfer was integrated on.
    precompute_s : wall seconds of :meth:`precompute` (visibility included when it was
        computed there, not when passed in).
    """

    transfer: np.ndarray
    albedo: np.ndarray
    order: int
    cube_res: int
    precompute_s: float = 0.0

    @classmethod
    def precompute(cls, mesh, order=ORDER.default, cube_res=CUBE_RES, visibility=None,
                   workers=None):
        """Transfer vectors of a :class:`~ar_relight.prt.mesh.PreparedMesh`.

        Parameters
        ----------
        order : SH bands, 1..8 (8 lets :meth:`shade` sweep every lower order).
        cube_res : cube-map resolution of the integration.
        visibility : (V, 6 cube_res^2) uint8 from
            :func:`~ar_relight.relight.worldvis.cube_visibility`, or None to compute it.
        workers : processes for the visibility rays (default: all cores).
        """
        t0 = time.perf_counter()
        order = check_order(order)
        res = check_cube_res(cube_res)
        n = len(mesh.vertices)
        if visibility is None:
            visibility = cube_visibility(mesh, res, workers)
        vis = check_visibility(visibility, n, res)
        basis = sh_basis(texel_directions(res), order) * texel_solid_angles(res)[:, None]
        transfer = np.empty((n, order * order), np.float32)
        for i in range(0, n, CHUNK_VERTICES):
            sl = slice(i, i + CHUNK_VERTICES)
            integrand = clamped_cosine(mesh.normals[sl], res).astype(np.float64) * vis[sl]
            transfer[sl] = integrand @ basis
        albedo = np.asarray(mesh.albedo, np.float32)
        return cls(transfer, albedo, order, res, time.perf_counter() - t0)

    @property
    def nbytes(self):
        """Bytes of the transfer vectors."""
        return int(self.transfer.nbytes)

    def lighting(self, env, order=None):
        """SH coefficients of an environment map: (order^2, 3) float64 (a float32 map's
        power can exceed float32: 4 pi x 3.4e38).

        Parameters
        ----------
        env : (H, 2H, 3) float32 equirect map, scene-linear, world frame.
        order : bands to project (default: the stored order; at most 8).

        The sum runs over pixel centres with exact pixel solid angles.
        """
        env = check_envmap(env)
        peak_radiance(env)  # NaN and Inf refused
        order = self.order if order is None else check_order(order)
        w = _env_projection(env.shape[0], order)
        return w.T @ env.reshape(-1, 3).astype(np.float64)

    def shade(self, lighting, order=None):
        """Outgoing radiance per vertex: (V, 3) float32, albedo / pi * T . L, not clipped.

        Parameters
        ----------
        lighting : (>= order^2, 3) float from :meth:`lighting`.
        order : bands to use (default: the stored order), 1..self.order: the transfer and
            the lighting are truncated to their first order^2 coefficients.
        """
        order = self.order if order is None else check_order(order, limit=self.order)
        lighting = check_array("lighting", lighting, (None, 3))
        if len(lighting) < order * order:
            raise InputError("lighting", f"needs at least {order * order} coefficients for "
                                         f"order {order}, got {len(lighting)}")
        k = order * order
        t = self.transfer[:, :k]
        light, s = float32_operand(lighting[:k])
        rad = (t @ light) * (self.albedo / np.float32(pi))
        if s != 1.0:  # an extreme light: the product scaled back in float64, then clipped
            rad = np.clip(rad.astype(np.float64) * s, -F32_MAX, F32_MAX).astype(np.float32)
        return rad  # ringing kept


class SHRelighter(PeerRelighter):
    """Sloan et al. 2002 at a given order (the precompute holds up to its own order). Its
    budget is the order: a new one needs the lighting projected again."""

    name = "sh"

    def __init__(self, mesh, order, prt=None):
        self.prt = prt or SHPRT.precompute(mesh, order=order)
        self.set_budget(order)
        self.precompute_s = self.prt.precompute_s

    @classmethod
    def build(cls, mesh, transfer=None, prt=None, *, order):
        return cls(mesh, order, prt)

    @classmethod
    def budget_prt(cls, mesh):
        """Every order up to the highest, so the viewer can raise it."""
        return SHPRT.precompute(mesh, order=ORDER.hi)

    @property
    def order(self):
        return self._budget

    @property
    def nbytes(self):
        return self.prt.transfer[:, : self.order**2].nbytes

    def set_budget(self, order):
        """Shade with ``order`` bands from the next lighting on (1..the precompute's)."""
        self._budget = check_int(order, "order", ORDER.lo, self.prt.order)

    def _light(self, env):
        return self.prt.lighting(env, order=self.order)

    def shade(self, lighting, out=None):
        return into(out, self.prt.shade(lighting.data, order=lighting.budget))

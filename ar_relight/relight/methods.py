"""The relighting methods: one registry whose entries declare their own parameters.

Every method is a class built once per mesh (its precompute) with

- ``lighting(env)``: the light's representation for this method (Haar grid, SH vector, the k
  largest cube-map wavelet coefficients), from an (H, 2H, 3) float32 map, world frame;
- ``shade(lighting)``: per-vertex outgoing radiance (V, 3) float32, scene-linear, albedo
  included, not clipped;
- ``nbytes`` (what shading holds per mesh) and ``precompute_s``.

``METHODS`` maps each name to its :class:`Method`: what it needs (the mesh's transfer or not),
its settings as :class:`~ar_relight.core.params.Param` declarations (default, domain, help), and
what a count of *lighting coefficients* means for it (:class:`LightCoeffs`). The CLI builds its
flags and help from these, the benchmarks name settings by them, and
:func:`make_relighter` checks every setting against them once.

Convention
----------
"Lighting coefficients" (``light_coeffs``) always counts coefficients of the *light*: per
grid normal for ``paper``, SH coefficients per channel for ``sh``, cube-map wavelet terms for
``ng2003``. Truncating a vertex's *transfer* is another setting
(``GridRelighter.set_transfer_coeffs``), never called by this name.
"""

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from ar_relight.core.errors import ParameterError
from ar_relight.core.params import resolve
from ar_relight.lighting.grid import ENV_HEIGHT, GRID, KEEP, SUBSAMPLES
from ar_relight.lighting.sources import SOURCES
from ar_relight.relight.ng2003 import K as NG_K
from ar_relight.relight.paper import CAP_DEG, ExactRelighter, GridRelighter
from ar_relight.relight.sh import ORDER


@dataclass(frozen=True)
class LightCoeffs:
    """How a count of lighting coefficients sets one of a method's parameters.

    ``to_param(k, what)`` turns a count into the parameter's value (raising
    :class:`ParameterError` naming ``what`` when no value gives that count);
    ``from_param(v)`` the other way; ``meaning`` is one line for ``--help``.
    """

    param: str
    meaning: str
    to_param: Callable
    from_param: Callable


def _same(k, what):
    return k


def _sh_order(k, what):
    order = math.isqrt(k) if isinstance(k, int) and k > 0 else 0
    if order * order != k or not ORDER.lo <= order <= ORDER.hi:
        raise ParameterError(what, f"sh takes a square number of coefficients from "
                                   f"{ORDER.lo ** 2} to {ORDER.hi ** 2} (orders "
                                   f"{ORDER.lo}..{ORDER.hi}), got {k!r}")
    return order


@dataclass(frozen=True)
class Method:
    """One relighting method's declaration.

    Attributes
    ----------
    name, summary : its name and one line saying what it is.
    make : ``make(mesh, transfer, prt, **settings)`` → relighter; settings already checked.
    needs_transfer : it shades from the mesh's precomputed Haar transfer (``prt.precompute``).
    params : its settings, declared with their defaults and domains.
    light_coeffs : what a count of lighting coefficients sets, or None (no such setting).
    """

    name: str
    summary: str
    make: Callable
    needs_transfer: bool
    params: tuple = ()
    light_coeffs: LightCoeffs | None = None

    def param(self, name):
        return next(p for p in self.params if p.name == name)

    def settings(self, light_coeffs=None, **given):
        """Every setting of this method, checked, defaults filled in. ``light_coeffs`` (a
        count) sets the parameter it maps to; giving both is refused."""
        if light_coeffs is not None:
            if self.light_coeffs is None:
                raise ParameterError("light_coeffs", f"method {self.name} has no lighting "
                                                     f"coefficient count, got {light_coeffs!r}")
            lc = self.light_coeffs
            if given.get(lc.param) is not None:
                raise ParameterError("light_coeffs", f"sets {lc.param}, which is also given")
            value = lc.to_param(light_coeffs, "light_coeffs")
            given = {**given, lc.param: self.param(lc.param).check(value, "light_coeffs")}
        return resolve(self.params, given, f"method {self.name}")

    def light_coeffs_of(self, settings):
        """The lighting coefficient count these settings mean (None: all, or not counted)."""
        if self.light_coeffs is None:
            return None
        v = settings.get(self.light_coeffs.param)
        return None if v is None else self.light_coeffs.from_param(v)


def _make_paper(mesh, transfer, prt, **s):
    return GridRelighter(transfer, mesh.normals, mesh.albedo, **s)


def _make_exact(mesh, transfer, prt, **s):
    return ExactRelighter(transfer, mesh.normals, mesh.albedo, **s)


class _SH:
    """Sloan et al. 2002 at a given order (the precompute holds up to its own order)."""

    name = "sh"

    def __init__(self, mesh, order, prt=None):
        from ar_relight.relight.sh import SHPRT

        self.order = order
        self.prt = prt or SHPRT.precompute(mesh, order=order)
        self.precompute_s = self.prt.precompute_s

    @property
    def nbytes(self):
        return self.prt.transfer[:, : self.order**2].nbytes

    def lighting(self, env):
        return self.prt.lighting(env, order=self.order)

    def shade(self, lighting):
        return self.prt.shade(lighting, order=self.order)


class _Ng:
    """Ng et al. 2003: the k largest cube-map Haar coefficients of the light."""

    name = "ng2003"

    def __init__(self, mesh, k, prt=None):
        from ar_relight.relight.ng2003 import NgPRT

        self.k = k
        self.prt = prt or NgPRT.precompute(mesh)
        self.precompute_s = self.prt.precompute_s

    @property
    def nbytes(self):
        return self.prt.nbytes

    def lighting(self, env):
        return self.prt.lighting(env, k=self.k)

    def shade(self, lighting):
        return self.prt.shade(lighting)


def _make_sh(mesh, transfer, prt, order):
    return _SH(mesh, order, prt)


def _make_ng(mesh, transfer, prt, k):
    return _Ng(mesh, k, prt)


METHODS = {m.name: m for m in (
    Method("paper", "the paper's Haar lighting grid, interpolated per vertex, bright pixels "
           "shaded exactly as point sources", _make_paper, True,
           (GRID, SOURCES, CAP_DEG, KEEP, ENV_HEIGHT, SUBSAMPLES),
           LightCoeffs("keep", "lighting coefficients kept per grid normal (default: all "
                       "N x N)", _same, lambda v: v)),
    Method("exact", "every vertex's own Haar lighting, integrated at its normal (the grid's "
           "reference)", _make_exact, True, (ENV_HEIGHT, SUBSAMPLES)),
    Method("sh", "spherical-harmonic PRT (Sloan et al. 2002) on world-frame visibility",
           _make_sh, False, (ORDER,),
           LightCoeffs("order", f"SH coefficients per channel, order^2: a square "
                       f"{ORDER.lo ** 2}..{ORDER.hi ** 2} (default {ORDER.default ** 2})",
                       _sh_order, lambda n: n * n)),
    Method("ng2003", "Ng et al. 2003 wavelet PRT: the k largest cube-map Haar coefficients "
           "of the light", _make_ng, False, (NG_K,),
           LightCoeffs("k", f"largest cube-map wavelet coefficients of the light kept "
                       f"(default {NG_K.default})", _same, lambda k: k)),
)}


def method(name):
    """The :class:`Method` called ``name``; an unknown name is refused with the valid ones."""
    if name not in METHODS:
        raise ParameterError("method", f"unknown method {name!r}; valid names: "
                                       f"{', '.join(METHODS)}")
    return METHODS[name]


def make_relighter(name, mesh, transfer=None, prt=None, light_coeffs=None, **settings):
    """Build the relighter ``name`` for a :class:`~ar_relight.prt.PreparedMesh`.

    ``transfer`` is the mesh's :class:`~ar_relight.prt.SparseTransfer` (paper and exact need
    it); ``prt`` the peers' precomputed data (``SHPRT``, ``NgPRT``) to reuse, else computed;
    ``light_coeffs`` a count of lighting coefficients (see the module's convention);
    ``settings`` the method's declared parameters (unknown ones refused, defaults filled).
    """
    m = method(name)
    resolved = m.settings(light_coeffs, **settings)
    if m.needs_transfer and transfer is None:
        raise ParameterError("transfer", f"method {name!r} needs the mesh's precomputed "
                                         f"transfer")
    t0 = time.perf_counter()
    r = m.make(mesh, transfer, prt, **resolved)
    if not hasattr(r, "precompute_s"):
        r.precompute_s = time.perf_counter() - t0
    return r

"""The relighting methods: one registry whose entries declare their own parameters.

Every method is a class built once per mesh (its precompute) with

- ``prepare(env)``: the (H, 2H, 3) float32 map, world frame, checked once per change of light,
  with the work every later step shares (the paper's ``PreparedMap``; the peers' checked map);
- ``fidelities``: the lighting versions one change of light produces, coarse first, the last
  one exact for the method;
- ``lighting(prepared, fidelity=None)``: the light's representation for this method (Haar
  grid, SH vector, the k largest cube-map wavelet coefficients), with its ``fidelity``; a raw
  map is prepared on the spot;
- ``shade(lighting)``: per-vertex outgoing radiance (V, 3) float32, scene-linear, albedo
  included, not clipped;
- the *budget* the viewer changes at run time: ``budget``, ``set_budget(value)`` and
  ``budget_keeps_lighting`` (the last lighting can be shaded again after a change, or must be
  recomputed from the last prepared map);
- ``nbytes`` (what shading holds per mesh) and ``precompute_s``.

``METHODS`` maps each name to its :class:`Method`: what it needs (the mesh's transfer or not),
its settings as :class:`~ar_relight.core.params.Param` declarations (default, domain, help),
what a count of *lighting coefficients* means for it (:class:`LightCoeffs`) and its budget (a
``Param``). The CLI builds its flags and help from these, the viewer its budget control, the
benchmarks name settings by them, and :func:`make_relighter` checks every setting against them
once.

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

from ar_relight.core.equirect import check_envmap
from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param, resolve
from ar_relight.core.validate import check_int
from ar_relight.lighting.grid import ENV_HEIGHT, GRID, KEEP, SUBSAMPLES
from ar_relight.lighting.power import peak_radiance
from ar_relight.lighting.sources import SOURCES
from ar_relight.relight.ng2003 import K as NG_K
from ar_relight.relight.paper import CAP_DEG, SHADING, ExactRelighter, GridRelighter
from ar_relight.relight.sh import ORDER

# The paper's budget: each vertex's largest transfer coefficients shaded with (the Haar
# visibility truncated, ``GridRelighter.set_transfer_coeffs``); at most N * N.
TRANSFER_COEFFS = Param("transfer_coeffs", None, "transfer coefficients per vertex", lo=1,
                        allow_none=True, metavar="K")
# A budget with more values than this offers every power of two in its range, not each value.
_EVERY_VALUE_UP_TO = 16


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
    budget : what the viewer's budget control changes at run time (``relighter.set_budget``),
        or None; its name, default, domain and help are the control's.
    budget_limit : ``budget_limit(relighter)`` → the largest budget that relighter takes (what
        its precompute holds), or None for the declaration's own bound.
    not_live : why the method cannot follow a changing light in replay and live ("" if it
        can).
    """

    name: str
    summary: str
    make: Callable
    needs_transfer: bool
    params: tuple = ()
    light_coeffs: LightCoeffs | None = None
    budget: Param | None = None
    budget_limit: Callable | None = None
    not_live: str = ""

    def param(self, name):
        return next(p for p in self.params if p.name == name)

    def check_budget(self, relighter, value):
        """``value`` as a budget of ``relighter`` (built by this method), checked against the
        declaration and what the relighter holds; a ParameterError names the budget."""
        b = self.budget
        if b is None:
            raise ParameterError("budget", f"method {self.name} has no budget, got {value!r}")
        value = b.check(value)
        hi = self._budget_hi(relighter)
        if value is not None and value > hi:
            raise ParameterError(b.name, f"must be at most {hi} for this object "
                                         f"({b.help}), got {value!r}")
        return value

    def budget_choices(self, relighter):
        """What the viewer offers as ``relighter``'s budget: ((value, label), ...), "all"
        (None) first where the budget allows it, then from the largest value down: every one
        of a short range, else the powers of two in it, the largest and the default."""
        b = self.budget
        hi, lo = self._budget_hi(relighter), int(b.lo or 1)
        if hi - lo < _EVERY_VALUE_UP_TO:
            values = range(hi, lo - 1, -1)
        else:
            twos = {1 << i for i in range(hi.bit_length()) if lo <= 1 << i <= hi}
            values = sorted(twos | {hi} | ({b.default} if b.default else set()), reverse=True)
        none = [(None, "all")] if b.allow_none or b.default is None else []
        return tuple(none + [(v, str(v)) for v in values])

    def _budget_hi(self, relighter):
        hi = self.budget_limit(relighter) if self.budget_limit is not None else None
        return int(min(v for v in (hi, self.budget.hi) if v is not None))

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


@dataclass(frozen=True)
class PeerLighting:
    """A peer method's lighting: ``data`` as its PRT class gives it (sh: (order^2, 3) float64
    coefficients; ng2003: (indices (k,), values (k, 3))), the ``budget`` (order, k) it was
    built with and its ``fidelity``."""

    data: object
    budget: int
    fidelity: str = "full"


def _into(out, radiance):
    """``radiance`` (V, 3) float32, written into ``out`` when given."""
    if out is None:
        return radiance
    out[...] = radiance
    return out


class _Peer:
    """What the peers share of the relighter protocol: one version (``full``), a budget that
    changes the lighting (``budget_keeps_lighting`` False: a new one needs the lighting built
    again from the last prepared map) and a prepared map that is the checked map itself.
    Subclasses set ``name`` and ``_budget`` and define ``set_budget``, ``_light(env)`` (the
    lighting's data at the current budget) and ``shade``."""

    fidelities = ("full",)
    budget_keeps_lighting = False

    @property
    def budget(self):
        return self._budget

    def prepare(self, env):
        """The (H, 2H, 3) float32 map checked once (shape, dtype, NaN and Inf) per change of
        light."""
        env = check_envmap(env)
        peak_radiance(env)
        return env

    def lighting(self, prepared, fidelity=None, out=None):
        if fidelity is not None and fidelity not in self.fidelities:
            raise ParameterError("fidelity", f"{self.name} builds "
                                             f"{', '.join(self.fidelities)}, got {fidelity!r}")
        return PeerLighting(self._light(prepared), self._budget)


class _SH(_Peer):
    """Sloan et al. 2002 at a given order (the precompute holds up to its own order). Its
    budget is the order: a new one needs the lighting projected again."""

    name = "sh"

    def __init__(self, mesh, order, prt=None):
        from ar_relight.relight.sh import SHPRT

        self.prt = prt or SHPRT.precompute(mesh, order=order)
        self.set_budget(order)
        self.precompute_s = self.prt.precompute_s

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
        return _into(out, self.prt.shade(lighting.data, order=lighting.budget))


class _Ng(_Peer):
    """Ng et al. 2003: the k largest cube-map Haar coefficients of the light. Its budget is k:
    a new one needs the lighting's coefficients ranked again."""

    name = "ng2003"

    def __init__(self, mesh, k, prt=None):
        from ar_relight.relight.ng2003 import NgPRT

        self.prt = prt or NgPRT.precompute(mesh)
        self.set_budget(k)
        self.precompute_s = self.prt.precompute_s

    @property
    def k(self):
        return self._budget

    @property
    def nbytes(self):
        return self.prt.nbytes

    def set_budget(self, k):
        """Keep the ``k`` largest coefficients from the next lighting on (1..all of them)."""
        self._budget = check_int(k, "k", NG_K.lo, self.prt.transfer.shape[1])

    def _light(self, env):
        return self.prt.lighting(env, k=self.k)

    def shade(self, lighting, out=None):
        return _into(out, self.prt.shade(lighting.data))


def _make_sh(mesh, transfer, prt, order):
    return _SH(mesh, order, prt)


def _make_ng(mesh, transfer, prt, k):
    return _Ng(mesh, k, prt)


METHODS = {m.name: m for m in (
    Method("paper", "the paper's Haar lighting grid, interpolated per vertex, bright pixels "
           "shaded exactly as point sources", _make_paper, True,
           (GRID, SOURCES, CAP_DEG, KEEP, ENV_HEIGHT, SUBSAMPLES, SHADING),
           LightCoeffs("keep", "lighting coefficients kept per grid normal (default: all "
                       "N x N)", _same, lambda v: v),
           budget=TRANSFER_COEFFS, budget_limit=lambda r: r.transfer.res ** 2),
    # Measured on the 20,000-vertex torus knot, 2 cores: 29 s for one map (128 rows).
    Method("exact", "every vertex's own Haar lighting, integrated at its normal (the grid's "
           "reference)", _make_exact, True, (ENV_HEIGHT, SUBSAMPLES),
           not_live="it integrates every vertex's own lighting, about 30 s per change of "
                    "light for a 20,000-vertex mesh"),
    Method("sh", "spherical-harmonic PRT (Sloan et al. 2002) on world-frame visibility",
           _make_sh, False, (ORDER,),
           LightCoeffs("order", f"SH coefficients per channel, order^2: a square "
                       f"{ORDER.lo ** 2}..{ORDER.hi ** 2} (default {ORDER.default ** 2})",
                       _sh_order, lambda n: n * n),
           budget=ORDER, budget_limit=lambda r: r.prt.order),
    Method("ng2003", "Ng et al. 2003 wavelet PRT: the k largest cube-map Haar coefficients "
           "of the light", _make_ng, False, (NG_K,),
           LightCoeffs("k", f"largest cube-map wavelet coefficients of the light kept "
                       f"(default {NG_K.default})", _same, lambda k: k),
           budget=NG_K, budget_limit=lambda r: r.prt.transfer.shape[1]),
)}


def method(name):
    """The :class:`Method` called ``name``; an unknown name is refused with the valid ones."""
    if name not in METHODS:
        raise ParameterError("method", f"unknown method {name!r}; valid names: "
                                       f"{', '.join(METHODS)}")
    return METHODS[name]


def live_method(name):
    """The :class:`Method` called ``name`` for replay and live, which follow a changing light:
    a method too slow for that is refused, saying why."""
    m = method(name)
    if m.not_live:
        usable = ", ".join(n for n, x in METHODS.items() if not x.not_live)
        raise ParameterError("method", f"{name} is too slow for replay and live: "
                                       f"{m.not_live}; use {usable}")
    return m


def budget_prt(name, mesh):
    """The peers' precompute for ``mesh`` holding every budget the method declares (sh: up to
    its highest order, so the viewer can raise it), or None (the method makes its own).
    Computed each time: nothing caches the peers' cube-map visibility (Embree rays, about
    20 s for a 20,000-vertex mesh on 2 cores)."""
    if name == "sh":
        from ar_relight.relight.sh import SHPRT

        return SHPRT.precompute(mesh, order=ORDER.hi)
    return None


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

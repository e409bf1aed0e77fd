"""The relighting methods: one registry whose entries declare their own parameters.

Every method is a :class:`~ar_relight.relight.base.Relighter` subclass in its own module
(``paper``, ``exact``, ``sh``, ``ng2003``); the contract (what it is built from, what
``prepare``, ``lighting`` and ``shade`` take and give, the budget) is stated there once.

``METHODS`` maps each name to its :class:`Method`: its relighter class, what it needs (the
mesh's transfer or not), whether it follows a changing light (replay and live),
its settings as :class:`~ar_relight.core.params.Param` declarations (default, domain,
help), what a count of *lighting coefficients* means for it (:class:`LightCoeffs`) and its
budget (a ``Param``). The CLI builds its flags and help from these, the viewer its budget
control, the benchmarks name settings by them, and :func:`make_relighter` checks every setting
against them once.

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
from ar_relight.core.params import Param, resolve
from ar_relight.lighting.grid import ENV_HEIGHT, GRID, KEEP, SUBSAMPLES
from ar_relight.lighting.sources import SOURCES
from ar_relight.relight.exact import ExactRelighter
from ar_relight.relight.ng2003 import K as NG_K
from ar_relight.relight.ng2003 import NgRelighter
from ar_relight.relight.paper import CAP_DEG, SHADING, GridRelighter
from ar_relight.relight.sh import ORDER, SHRelighter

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
    relighter : its :class:`~ar_relight.relight.base.Relighter` subclass.
    needs_transfer : it shades from the mesh's precomputed Haar transfer (``prt.precompute``).
    params : its settings, declared with their defaults and domains.
    light_coeffs : what a count of lighting coefficients sets, or None (no such setting).
    budget : what the viewer's budget control changes at run time (``relighter.set_budget``),
        or None; its name, default, domain and help are the control's.
    budget_limit : ``budget_limit(relighter)`` → the largest budget that relighter takes (what
        its precompute holds), or None for the declaration's own bound.
    not_live : why the method cannot follow a changing light in replay and live ("" if it
        can); :attr:`live` says whether it can.
    """

    name: str
    summary: str
    relighter: type
    needs_transfer: bool
    params: tuple = ()
    light_coeffs: LightCoeffs | None = None
    budget: Param | None = None
    budget_limit: Callable | None = None
    not_live: str = ""

    @property
    def live(self):
        """It follows a changing light: replay and live can use it."""
        return not self.not_live

    def make(self, mesh, transfer, prt, **settings):
        """The relighter of ``mesh`` (``Relighter.build``); ``settings`` already checked."""
        return self.relighter.build(mesh, transfer, prt, **settings)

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


METHODS = {m.name: m for m in (
    Method("paper", "the paper's Haar lighting grid, interpolated per vertex, bright pixels "
           "shaded exactly as point sources", GridRelighter, True,
           (GRID, SOURCES, CAP_DEG, KEEP, ENV_HEIGHT, SUBSAMPLES, SHADING),
           LightCoeffs("keep", "lighting coefficients kept per grid normal (default: all "
                       "N x N)", _same, lambda v: v),
           budget=TRANSFER_COEFFS, budget_limit=lambda r: r.transfer.res ** 2),
    # Measured on the 20,000-vertex torus knot, 2 cores: 29 s for one map (128 rows).
    Method("exact", "every vertex's own Haar lighting, integrated at its normal (the grid's "
           "reference)", ExactRelighter, True, (ENV_HEIGHT, SUBSAMPLES),
           not_live="it integrates every vertex's own lighting, about 30 s per change of "
                    "light for a 20,000-vertex mesh"),
    Method("sh", "spherical-harmonic PRT (Sloan et al. 2002) on world-frame visibility",
           SHRelighter, False, (ORDER,),
           LightCoeffs("order", f"SH coefficients per channel, order^2: a square "
                       f"{ORDER.lo ** 2}..{ORDER.hi ** 2} (default {ORDER.default ** 2})",
                       _sh_order, lambda n: n * n),
           budget=ORDER, budget_limit=lambda r: r.prt.order),
    Method("ng2003", "Ng et al. 2003 wavelet PRT: the k largest cube-map Haar coefficients "
           "of the light", NgRelighter, False, (NG_K,),
           LightCoeffs("k", f"largest cube-map wavelet coefficients of the light kept "
                       f"(default {NG_K.default})", _same, lambda k: k),
           budget=NG_K, budget_limit=lambda r: r.prt.transfer.shape[1]),
)}
# The method replay, live and relight use when none is named.
DEFAULT_METHOD = "paper"


def method(name):
    """The :class:`Method` called ``name``; an unknown name is refused with the valid ones."""
    if name not in METHODS:
        raise ParameterError("method", f"unknown method {name!r}; valid names: "
                                       f"{', '.join(METHODS)}")
    return METHODS[name]


def live_methods():
    """The names of the methods that follow a changing light (replay and live), in the
    registry's order: what their ``--method`` offers."""
    return tuple(n for n, m in METHODS.items() if m.live)


def live_method(name):
    """The :class:`Method` called ``name`` for replay and live, which follow a changing light:
    a method too slow for that is refused, saying why."""
    m = method(name)
    if not m.live:
        usable = ", ".join(live_methods())
        raise ParameterError("method", f"{name} is too slow for replay and live: "
                                       f"{m.not_live}; use {usable}")
    return m


def budget_prt(name, mesh):
    """The peers' precompute for ``mesh`` holding every budget the method declares (sh: up to
    its highest order, so the viewer can raise it), or None (the method makes its own).
    Computed each time: nothing caches the peers' cube-map visibility (Embree rays, about
    20 s for a 20,000-vertex mesh on 2 cores)."""
    return method(name).relighter.budget_prt(mesh)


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

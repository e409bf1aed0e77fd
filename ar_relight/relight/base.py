"""The relighter contract: what every relighting method is built from and what it gives back.

Each method (``paper``, ``exact``, ``sh``, ``ng2003``) is one subclass of :class:`Relighter`
in its own module, declared once in :data:`ar_relight.relight.methods.METHODS`, and built
by :func:`ar_relight.relight.methods.make_relighter`, which checks its settings against the
declaration before calling :meth:`Relighter.build`. Everything the pipeline, the viewer and
the benchmarks do with a relighter goes through the members below.

One change of light runs ``prepare`` once, then ``lighting`` and ``shade`` once per entry of
``fidelities`` (coarse first):

    prepared = r.prepare(env)
    for fidelity in r.fidelities:
        radiance = r.shade(r.lighting(prepared, fidelity))

Units and frames
----------------
- An environment map ``env`` is (H, 2H, 3) float32, equirectangular, scene-linear, world
  frame (``core.equirect``).
- Radiance is per vertex, (V, 3) float32, scene-linear in the map's units, outgoing towards
  any direction (the surface is diffuse), albedo included, in the mesh's vertex order. It is
  finite for any finite map: an extreme map is shaded scaled by a power of two and scaled
  back (``lighting.power``). It is not clipped above; below zero only where the method
  rings (``sh``), the others clip at 0.

Logging
-------
A relighter logs with :mod:`logging` under its module's name, never prints: at INFO what
its set-up leaves out (the paper's unused grid rows, the vertices lit exactly in a cap), at
WARNING a setting it cannot honour and what it does instead (``shading="gl"`` without a GL
4.3 context runs on the CPU). A bad map or setting is refused with a
:class:`~ar_relight.core.errors.ParameterError` or ``InputError`` naming it.
"""

from abc import ABC, abstractmethod

from ar_relight.core.errors import ParameterError


class Relighter(ABC):
    """One mesh's relighting by one method: its precompute, held, and the shading of any light.

    Class attributes
    ----------------
    name : the method's name in ``METHODS``.
    fidelities : the lighting versions one change of light produces, coarse first; the last
        one is the method itself (``"full"``).
    budget_keeps_lighting : whether a lighting stays valid after :meth:`set_budget` (it can
        be shaded again at the new budget) or must be rebuilt from the last prepared map.

    Instance attributes
    -------------------
    precompute_s : wall seconds the build took (the peers' precompute; set by
        ``make_relighter`` for the others).
    """

    name: str
    fidelities: tuple = ("full",)
    budget_keeps_lighting: bool = False

    @classmethod
    @abstractmethod
    def build(cls, mesh, transfer=None, prt=None, **settings):
        """The relighter of ``mesh``.

        Parameters
        ----------
        mesh : :class:`~ar_relight.prt.PreparedMesh` (V vertices: world-frame positions and
            unit normals, (V, 3) float32 linear albedo).
        transfer : the mesh's :class:`~ar_relight.prt.SparseTransfer`, for the methods that
            declare ``needs_transfer``; else ignored.
        prt : the peers' precompute (``SHPRT``, ``NgPRT``) to reuse, or None to compute it.
        settings : the method's declared parameters, already checked, defaults filled in.
        """

    @classmethod
    def budget_prt(cls, mesh):
        """The precompute of ``mesh`` (``prt`` of :meth:`build`) holding every budget the
        method declares, so the viewer can raise the budget, or None: :meth:`build` makes
        what it needs."""
        return None

    @abstractmethod
    def prepare(self, env):
        """``env`` (H, 2H, 3) float32, world frame, checked (shape, dtype, NaN and Inf) once
        per change of light, with the work every fidelity shares; what :meth:`lighting`
        takes."""

    @abstractmethod
    def lighting(self, prepared, fidelity=None, out=None):
        """The light's representation for this method in version ``fidelity`` (one of
        :attr:`fidelities`; None: the last, ``"full"``), with a ``fidelity`` attribute.

        ``prepared`` is what :meth:`prepare` returned, or a raw map, prepared on the spot.
        ``out`` is a buffer of a previous lighting to build into, where the method keeps
        them. A fidelity the method does not build is refused (``ParameterError``).
        """

    @abstractmethod
    def shade(self, lighting, out=None):
        """Per-vertex outgoing radiance for a :meth:`lighting` result: (V, 3) float32 (see
        the module's units), written into ``out`` (V, 3) float32 when given and returned.
        A lighting is shaded at the budget it was built with."""

    @property
    @abstractmethod
    def nbytes(self):
        """Bytes the shading holds that grow with the mesh."""

    @property
    def budget(self):
        """The value the viewer's budget control sets (the method's ``budget`` declaration),
        or None: all, or no budget."""
        return None

    def set_budget(self, value):
        """Shade at budget ``value`` from the next lighting (or, where
        :attr:`budget_keeps_lighting`, the next shade) on; checked by the method's
        declaration (``Method.check_budget``) before it gets here."""
        raise ParameterError("budget", f"method {self.name} has no budget, got {value!r}")

    def relight(self, env):
        """Radiance (V, 3) float32 of one map, in the last fidelity."""
        return self.shade(self.lighting(env))

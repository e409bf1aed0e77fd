"""What the classic peers (``sh``, ``ng2003``) share of the relighter contract: one version
(``full``), a budget that changes the lighting, and a prepared map that is the checked map
itself."""

from dataclasses import dataclass

from ar_relight.core.equirect import check_envmap
from ar_relight.core.errors import ParameterError
from ar_relight.lighting.power import peak_radiance
from ar_relight.relight.base import Relighter


@dataclass(frozen=True)
class PeerLighting:
    """A peer method's lighting: ``data`` as its PRT class gives it (sh: (order^2, 3) float64
    coefficients; ng2003: (indices (k,), values (k, 3))), the ``budget`` (order, k) it was
    built with and its ``fidelity``."""

    data: object
    budget: int
    fidelity: str = "full"


def into(out, radiance):
    """``radiance`` (V, 3) float32, written into ``out`` (V, 3) float32 when given."""
    if out is None:
        return radiance
    out[...] = radiance
    return out


class PeerRelighter(Relighter):
    """A peer's relighter over its precompute ``prt`` (``budget_keeps_lighting`` False: a new
    budget needs the lighting built again from the last prepared map). Subclasses set
    ``name`` and ``_budget`` and define ``build``, ``set_budget``, ``nbytes``, ``_light(env)``
    (the lighting's data at the current budget) and ``shade``."""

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

"""The relighting methods behind one interface, and the dispatcher that names them.

Every method is a class built once per mesh (its precompute) with

- ``lighting(env)``: the light's representation for this method (Haar grid, SH vector, the k
  largest cube-map wavelet coefficients), from an (H, 2H, 3) float32 map, world frame;
- ``shade(lighting)``: per-vertex outgoing radiance (V, 3) float32, scene-linear, albedo
  included, not clipped;
- ``nbytes`` (what shading holds per mesh) and ``precompute_s``.

``METHODS`` maps each name to its maker; :func:`make_relighter` refuses an unknown name with the
list of valid ones.
"""

import time

from ar_relight.core.errors import InputError
from ar_relight.relight.paper import DEFAULT_CAP_DEG, ExactRelighter, GridRelighter


def _paper(mesh, transfer, coeffs, grid=32, cap_deg=DEFAULT_CAP_DEG, **kw):
    return GridRelighter(transfer, mesh.normals, mesh.albedo, grid=grid, cap_deg=cap_deg,
                         keep=coeffs, **kw)  # sources, env_height, subsamples: see GridRelighter


def _exact(mesh, transfer, coeffs, **kw):
    return ExactRelighter(transfer, mesh.normals, mesh.albedo, **kw)


class _SH:
    """Sloan et al. 2002 at a given order (the precompute holds up to ``max_order``)."""

    name = "sh"

    def __init__(self, mesh, order=4, cube_res=32, visibility=None, prt=None):
        from ar_relight.relight.sh import SHPRT, check_order

        self.order = check_order(order)
        self.prt = prt or SHPRT.precompute(mesh, order=self.order, cube_res=cube_res,
                                           visibility=visibility)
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

    def __init__(self, mesh, k=100, cube_res=32, visibility=None, prt=None):
        from ar_relight.relight.ng2003 import NgPRT

        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise InputError("--coeffs", f"ng2003 keeps k >= 1 lighting coefficients, got {k!r}")
        self.k = k
        self.prt = prt or NgPRT.precompute(mesh, cube_res=cube_res, visibility=visibility)
        self.precompute_s = self.prt.precompute_s

    @property
    def nbytes(self):
        return self.prt.nbytes

    def lighting(self, env):
        return self.prt.lighting(env, k=self.k)

    def shade(self, lighting):
        return self.prt.shade(lighting)


def _sh(mesh, transfer, coeffs, **kw):
    k = 16 if coeffs is None else coeffs
    order = round(k**0.5)
    if order * order != k or not 2 <= order <= 8:
        raise InputError("--coeffs", f"sh needs a square number of coefficients from 4 to "
                                     f"64 (orders 2..8), got {k}")
    return _SH(mesh, order=order, **kw)


def _ng(mesh, transfer, coeffs, **kw):
    return _Ng(mesh, k=100 if coeffs is None else coeffs, **kw)


# Each maker takes (mesh, transfer, coeffs, **settings).
METHODS = {"paper": _paper, "exact": _exact, "sh": _sh, "ng2003": _ng}
NEEDS_TRANSFER = ("paper", "exact")

# What ``--coeffs K`` means for each method.
COEFFS_MEANING = {
    "paper": "lighting coefficients kept per grid normal (default: all N x N)",
    "exact": "not used",
    "sh": "SH coefficients per channel, a square 4..64 (order^2; default 16)",
    "ng2003": "largest cube-map wavelet coefficients of the light kept (default 100)",
}


def make_relighter(method, mesh, transfer=None, coeffs=None, **params):
    """Build the relighter ``method`` for a :class:`~ar_relight.prt.PreparedMesh`.

    ``transfer`` is the mesh's :class:`~ar_relight.prt.SparseTransfer` (paper and exact need
    it); ``coeffs`` is the method's coefficient budget (see ``COEFFS_MEANING``).
    """
    if method not in METHODS:
        raise InputError("--method", f"unknown method {method!r}; valid names: "
                                     f"{', '.join(METHODS)}")
    if method in NEEDS_TRANSFER and transfer is None:
        raise InputError("transfer", f"method {method!r} needs the mesh's precomputed transfer")
    t0 = time.perf_counter()
    r = METHODS[method](mesh, transfer, coeffs, **params)
    if not hasattr(r, "precompute_s"):
        r.precompute_s = time.perf_counter() - t0
    return r

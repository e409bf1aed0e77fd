"""Light-probe geometries: one probe photo's radiance → an equirectangular environment map.

:data:`GEOMETRIES` is the one list of them (name → geometry); every list of geometry names
(the CLI's, the probe device's, the benchmarks') is read from it. The contract every geometry
keeps (what :meth:`~base.Geometry.rays` and :meth:`~base.Geometry.to_envmap` take and give,
the orientation rule, how settings are declared) is stated once, in :class:`base.Geometry`.

Modules: ``base`` (the contract), ``mapper`` (the inverse mapping and its sparse mappers),
``holes`` (what no photo pixel sees: fills and the table), one module per geometry
(``equirect``, ``dual_fisheye``, ``mirror_ball``, ``fisheye_up``, ``rig``) and the optics they
use (``fisheye_lens``, ``ball_optics``).
"""

from ar_relight.capture.geometry import ball_optics, fisheye_lens
from ar_relight.capture.geometry.base import Geometry, GeometryResult
from ar_relight.capture.geometry.dual_fisheye import DualFisheye
from ar_relight.capture.geometry.equirect import Equirect
from ar_relight.capture.geometry.fisheye_up import FisheyeUp
from ar_relight.capture.geometry.holes import fill_from_neighbours
from ar_relight.capture.geometry.mapper import GeometryMapper
from ar_relight.capture.geometry.mirror_ball import MirrorBall
from ar_relight.capture.geometry.rig import Rig
from ar_relight.core.errors import ParameterError

GEOMETRIES = {g.name: g for g in (Equirect(), DualFisheye(), MirrorBall(), FisheyeUp(), Rig())}


def find_circle(radiance, where, kind="ball"):
    """A ball's outline (``kind="ball"``) or a fisheye's image circle (``"fisheye"``) in a
    photo ((H, W, 3) float, scene-linear): (cx, cy, r) pixels; InputError naming ``where``
    when there is none."""
    if kind == "ball":
        return ball_optics.find_ball(radiance, where)
    if kind == "fisheye":
        return fisheye_lens.find_image_circle(radiance, where)
    raise ParameterError("kind", f"must be ball or fisheye, got {kind!r}")


__all__ = [
    "GEOMETRIES",
    "DualFisheye",
    "Equirect",
    "FisheyeUp",
    "Geometry",
    "GeometryMapper",
    "GeometryResult",
    "MirrorBall",
    "Rig",
    "fill_from_neighbours",
    "find_circle",
]

"""``rig``: the scanning rig of calibrated views at known angles (``capture.probe``).

It maps no single photo: its views need the probe camera's calibration and each view's rig
angles, which a recording folder holds, so every mapping here refuses, naming what to do.
"""

from ar_relight.capture.geometry.base import Geometry
from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.errors import ParameterError


class Rig(Geometry):
    name = "rig"
    help = ("the scanning rig: calibrated views at known angles, captured through "
            "capture.probe.ProbeCapture (a recording folder)")
    one_photo = False

    def _refuse(self):
        raise ParameterError("geometry", "rig needs the probe camera's calibration and each "
                                         "view's rig angles: capture a recording folder "
                                         "(capture.probe.ProbeCapture)")

    def rays(self, shape, **settings):
        self._refuse()

    def mapper(self, shape, height=MAP_HEIGHT, **settings):
        self._refuse()

    def _mapper(self, shape, height, s, where="shape"):
        self._refuse()

    def to_envmap(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                  **settings):
        self._refuse()

    to_envmap_reference = to_envmap

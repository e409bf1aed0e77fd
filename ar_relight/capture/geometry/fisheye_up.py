"""``fisheye-up``: an equidistant circular fisheye on the table looking up.

Orientation: forward = +Z, the image's top (-y) points to F = (cos yaw, sin yaw, 0), so
down = -F and right = down x forward = (-sin yaw, cos yaw, 0): at yaw 0 the image's right is
+Y. The lower hemisphere is the table, modelled as a diffuse surface lit by the captured upper
hemisphere: L = table_albedo / pi * E_up (``holes.add_table``).
"""

import numpy as np

from ar_relight.capture.geometry import fisheye_lens
from ar_relight.capture.geometry.base import CIRCLE, YAW, Geometry, level_frame
from ar_relight.capture.geometry.holes import add_table, table_weights
from ar_relight.capture.geometry.mapper import Source, build_mapper, inverse_map
from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.equirect import pixel_directions, pixel_solid_angles
from ar_relight.core.params import Param

UP_FOV = Param("fov_deg", 180.0, "field of view of the lens, degrees", kind=float, lo=60.0,
               hi=270.0, metavar="DEG")
TABLE_ALBEDO = Param("table_albedo", 0.3, "albedo of the table, modelling the lower "
                                          "hemisphere as albedo / pi x the irradiance from "
                                          "above", kind=float, lo=0.0, hi=1.0)


class FisheyeUp(Geometry):
    name = "fisheye-up"
    help = ("an equidistant circular fisheye on the table looking up (image top towards the "
            "yaw); the lower hemisphere modelled as the table")
    params = (YAW, UP_FOV, CIRCLE, TABLE_ALBEDO)
    circle_params = ("circle",)

    @staticmethod
    def rotation(yaw_deg):
        """R_world_cam: right = (-sin yaw, cos yaw, 0), down = -F, forward = +Z."""
        fwd, _, _ = level_frame(yaw_deg)
        down, axis = -fwd, np.array([0.0, 0.0, 1.0])
        return np.stack([np.cross(down, axis), down, axis], axis=1)

    def rays(self, shape, **settings):
        s = self.settings(settings)
        h, w = int(shape[0]), int(shape[1])
        circle = s["circle"] or ((w - 1) / 2, (h - 1) / 2, min(h, w) / 2)
        return fisheye_lens.lens_rays(shape, [(self.rotation(s["yaw_deg"]), circle)],
                                      np.radians(s["fov_deg"]))

    def find_circles(self, radiance, where="radiance", **settings):
        s = self.settings(settings)
        if s["circle"] is None:
            s["circle"] = fisheye_lens.find_image_circle(radiance, where)
        return s

    def _source(self, shape, s):
        circle = s["circle"]
        fov = np.radians(s["fov_deg"])
        lenses = [(self.rotation(s["yaw_deg"]), circle)]

        def views(d):
            x, y, wt, gain = fisheye_lens.lens_views(d, lenses, fov, shape)[0]
            wt = np.where(d[:, 2] > 0, np.where(wt > 0, 1.0, 0.0), 0.0)  # the sky only
            return [(x, y, wt, gain)]

        return Source(shape, views, 1.0 / fisheye_lens.focal(circle[2], fov))

    @staticmethod
    def _below(height):
        return np.broadcast_to((pixel_directions(height)[..., 2] < 0), (height, 2 * height))

    def _mapper(self, shape, height, s, where="shape"):
        return build_mapper(self.name, s, height, [self._source(shape, s)],
                            exclude=np.array(self._below(height)),
                            extra={"circles": [s["circle"]]},
                            table_albedo=s["table_albedo"])

    def to_envmap_reference(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                            **settings):
        s = self.settings(settings)
        radiance, lower, height = self._check(radiance, lower, height)
        self.check_circles(radiance.shape, s, where)
        found = self.find_circles(radiance, where, **s)
        src = self._source(radiance.shape[:2], found)
        sums = inverse_map(radiance, lower, height, src.views, src.pixel_rad)
        below = self._below(height)
        res = self._finish(sums, s, [], [], exclude=below, extra={"circles": [found["circle"]]})
        add_table(res, self.name, below, table_weights(height), pixel_solid_angles(height),
                  s["table_albedo"])
        return res

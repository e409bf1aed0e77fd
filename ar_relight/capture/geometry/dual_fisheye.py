"""``dual-fisheye``: two back-to-back equidistant circular fisheyes side by side in one image.

Orientation: the left circle is the front lens (axis F, right = F x Z, down = -Z), the right
circle the back lens (axis -F, right = -(F x Z), down = -Z), F = (cos yaw, sin yaw, 0). Where
the lenses overlap (fields of view over 180 deg) they blend (``fisheye_lens.lens_views``).
"""

import numpy as np

from ar_relight.capture.geometry import fisheye_lens
from ar_relight.capture.geometry.base import CIRCLE, YAW, CircleParam, Geometry, level_frame
from ar_relight.capture.geometry.mapper import Source, build_mapper, inverse_map
from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.params import Param

CIRCLE_BACK = CircleParam("circle_back", None, "the back lens's circle in pixels; none: found")
DUAL_FOV = Param("fov_deg", 190.0, "field of view of each lens, degrees", kind=float,
                 lo=90.0, hi=270.0, metavar="DEG")


class DualFisheye(Geometry):
    name = "dual-fisheye"
    help = ("two back-to-back equidistant circular fisheyes side by side (left: front lens "
            "along the yaw, right: back lens)")
    params = (YAW, DUAL_FOV, CIRCLE, CIRCLE_BACK)
    circle_params = ("circle", "circle_back")

    def _lenses(self, s, circles):
        fwd, right, down = level_frame(s["yaw_deg"])
        return [(np.stack([right, down, fwd], axis=1), circles[0]),
                (np.stack([-right, down, -fwd], axis=1), circles[1])]

    def circle_bounds(self, name, shape):
        """Each lens reads only its half (``fisheye_lens.lens_views``): ``circle`` the left,
        ``circle_back`` the right."""
        h, w = int(shape[0]), int(shape[1])
        k = 1 if name == "circle_back" else 0
        side = ("left half (the front lens's)", "right half (the back lens's)")[k]
        return (k * w / 2 - 0.5, (k + 1) * w / 2 - 0.5, -0.5, h - 0.5), \
            f"the {side} of the {w}x{h} photo"

    @staticmethod
    def default_circles(shape):
        """The circles inscribed in each half of the image."""
        h, w = int(shape[0]), int(shape[1])
        r = min(h, w / 2) / 2
        return [((w / 2 - 1) / 2, (h - 1) / 2, r), (w / 2 + (w / 2 - 1) / 2, (h - 1) / 2, r)]

    def rays(self, shape, **settings):
        s = self.settings(settings)
        default = self.default_circles(shape)
        circles = [s["circle"] or default[0], s["circle_back"] or default[1]]
        return fisheye_lens.lens_rays(shape, self._lenses(s, circles), np.radians(s["fov_deg"]),
                                      True)

    def find_circles(self, radiance, where="radiance", **settings):
        s = self.settings(settings)
        w = radiance.shape[1]
        for k, (name, what) in enumerate((("circle", "front"), ("circle_back", "back"))):
            if s[name] is None:
                part = radiance[:, k * (w // 2):(k + 1) * (w // 2)]
                cx, cy, r = fisheye_lens.find_image_circle(part, where, f"{what} lens circle")
                s[name] = (cx + k * (w // 2), cy, r)
        return s

    def _source(self, shape, s):
        circles = [s["circle"], s["circle_back"]]
        fov = np.radians(s["fov_deg"])
        lenses = self._lenses(s, circles)
        return Source(shape, lambda d: fisheye_lens.lens_views(d, lenses, fov, shape, True),
                      1.0 / fisheye_lens.focal(min(c[2] for c in circles), fov)), circles

    def _mapper(self, shape, height, s, where="shape"):
        src, circles = self._source(shape, s)
        return build_mapper(self.name, s, height, [src], extra={"circles": circles})

    def to_envmap_reference(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                            **settings):
        s = self.settings(settings)
        radiance, lower, height = self._check(radiance, lower, height)
        self.check_circles(radiance.shape, s, where)
        src, circles = self._source(radiance.shape[:2], self.find_circles(radiance, where, **s))
        sums = inverse_map(radiance, lower, height, src.views, src.pixel_rad)
        return self._finish(sums, s, [], [], extra={"circles": circles})

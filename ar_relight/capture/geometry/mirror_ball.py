"""``mirror-ball``: a chrome ball photographed by a level camera, one photo or a pair.

Orientation: the camera looks along F = (cos yaw, sin yaw, 0) at the ball (right = F x Z,
down = -Z): the camera's own reflection is at the ball image's centre (azimuth yaw + 180), the
blind spot behind the ball at its rim (azimuth yaw). Both are filled (``geometry.holes``), or
seen by a second photo from further round (:meth:`MirrorBall.to_envmap_pair`).
``ball_optics`` holds the optics.
"""

from dataclasses import replace

import numpy as np

from ar_relight.capture.geometry import ball_optics
from ar_relight.capture.geometry.base import (
    CIRCLE,
    YAW,
    Geometry,
    check_circle,
    level_frame,
    parse_circle,
)
from ar_relight.capture.geometry.mapper import Source, build_mapper, inverse_map, smoothstep
from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.equirect import pixel_directions
from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param
from ar_relight.core.validate import check_int

# Width of the soft edges of a mirror ball's usable zone: a share of the ball's radius at the
# rim, degrees around the camera's reflection.
_RIM_RAMP = 0.05
_CAMERA_RAMP_DEG = 5.0

LENS_FOV = Param("lens_fov_deg", 40.0, "horizontal field of view of the camera that "
                                       "photographed the ball, degrees (0: orthographic)",
                 kind=float, lo=0.0, hi=150.0, metavar="DEG")
REFLECTANCE = Param("reflectance", 0.7, "the ball's reflectance at normal incidence (chrome "
                                        "0.6..0.75)", kind=float, lo=0.0, hi=1.0,
                    lo_open=True)
FRESNEL = Param("fresnel", "schlick", "how the reflectance grows towards grazing angles",
                kind=str, choices=("schlick", "constant"))
CAMERA_RADIUS = Param("camera_radius_deg", 10.0, "radius of the camera's (and photographer's) "
                                                 "reflection left out, degrees", kind=float,
                      lo=0.0, hi=60.0, metavar="DEG")
RIM = Param("rim", 0.03, "share of the ball's radius at its outline left out (too grazing: "
                         "the blind spot behind the ball)", kind=float, lo=0.0, hi=0.5)


class MirrorBall(Geometry):
    name = "mirror-ball"
    help = ("a chrome ball photographed by a level camera looking along the yaw; the camera's "
            "reflection and the blind spot behind the ball are filled")
    params = (YAW, CIRCLE, LENS_FOV, REFLECTANCE, FRESNEL, CAMERA_RADIUS, RIM)
    circle_params = ("circle",)

    @staticmethod
    def rotation(yaw_deg):
        fwd, right, down = level_frame(yaw_deg)
        return np.stack([right, down, fwd], axis=1)

    @staticmethod
    def focal_px(shape, s):
        """The photographing camera's focal length in pixels from its horizontal field of
        view; None for the orthographic limit (``lens_fov_deg`` 0)."""
        if s["lens_fov_deg"] == 0:
            return None
        return 0.5 * int(shape[1]) / np.tan(np.radians(s["lens_fov_deg"]) / 2)

    def rays(self, shape, **settings):
        """Reflected world directions of the ball's pixels (NaN off the ball); the circle
        defaults to the one inscribed in the image."""
        s = self.settings(settings)
        h, w = int(shape[0]), int(shape[1])
        cx, cy, r = s["circle"] or ((w - 1) / 2, (h - 1) / 2, min(h, w) / 2)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
        d, _, _ = ball_optics.reflect_pixels(xx - cx, yy - cy, r, self.focal_px(shape, s))
        return d @ self.rotation(s["yaw_deg"]).T

    def find_circles(self, radiance, where="radiance", **settings):
        s = self.settings(settings)
        if s["circle"] is None:
            s["circle"] = ball_optics.find_ball(radiance, where)
        return s

    def _found_notes(self, s, found, where):
        if s["circle"] is not None:
            return []
        cx, cy, r = found["circle"]
        return [f"{self.name}: ball found in {where} at ({cx:.1f}, {cy:.1f}), radius "
                f"{r:.1f} px"]

    def _views(self, s, circle, shape):
        """The inverse mapping's reader of one photo."""
        cx, cy, rad = circle
        rot = self.rotation(s["yaw_deg"])
        f = self.focal_px(shape, s)
        h, w = shape
        toward_camera = -rot[:, 2]
        cos_cam = np.cos(np.radians(s["camera_radius_deg"]))

        def views(d):
            dx, dy, rho, cos_i = ball_optics.pixel_of_direction(d @ rot, rad, f)
            x, y = cx + dx, cy + dy
            ang = np.degrees(np.arccos(np.clip(d @ toward_camera, -1, 1)))
            wt = (np.clip(cos_i, 0, None) ** 2
                  * smoothstep((1 - s["rim"] - rho) / _RIM_RAMP + 1e-3)
                  * smoothstep((ang - s["camera_radius_deg"]) / _CAMERA_RAMP_DEG + 1e-3))
            wt[(rho > 1 - s["rim"]) | (cos_i <= 0) | (d @ toward_camera > cos_cam)
               | (x < -0.5) | (x > w - 0.5) | (y < -0.5) | (y > h - 0.5)] = 0
            f0 = s["reflectance"]
            refl = ball_optics.schlick(cos_i, f0) if s["fresnel"] == "schlick" else \
                np.full(cos_i.shape, f0)
            return [(x, y, wt, 1.0 / refl)]

        return views, toward_camera

    def _source(self, shape, s, circle):
        """One photo of the ball (``s`` its settings, ``circle`` its outline): the
        :class:`Source` and its blind spot (direction towards the camera, cap radius)."""
        views, toward = self._views(s, circle, shape)
        # The blind spot: directions closer to straight behind the ball than what the ball
        # reflects at 1 - rim of its radius.
        r, _, _ = ball_optics.reflect_pixels((1 - s["rim"]) * circle[2], 0.0, circle[2],
                                            self.focal_px(shape, s))
        blind = (toward, float(np.arccos(np.clip(r[2], -1, 1))))
        # Finest angular step: at the ball's centre a pixel turns the reflection 2 / R rad.
        return Source(tuple(shape), views, 2.0 / circle[2]), blind

    def _sums(self, radiance, lower, height, s, circle, where, name="circle"):
        radiance, lower, height = self._check(radiance, lower, height)
        self.check_circles(radiance.shape, {"circle": circle}, where, name)
        if circle is None:
            circle = ball_optics.find_ball(radiance, where)
        src, blind = self._source(radiance.shape[:2], s, circle)
        return (inverse_map(radiance, lower, height, src.views, src.pixel_rad), circle,
                blind)

    def check_circles(self, shape, settings, where=None, name="circle"):
        """As :meth:`Geometry.check_circles`; ``name``: the setting the message names (a
        pair's second outline is ``circle_b``)."""
        circle = settings.get("circle")
        if circle is not None:
            bounds, image = self.circle_bounds("circle", shape)
            check_circle(circle, name, bounds, image, where)

    def _zones(self, height, s, blinds):
        """(label, zone) of the fills: each photo's camera reflection (within its radius +
        the ramp) and its blind spot (within its cap), each widened by a map pixel and a
        half (pixels they cut in part); holes elsewhere (a ball cut by the photo's edge)
        are "unseen"."""
        d = pixel_directions(height)
        margin = 1.5 * np.pi / height
        cos_cam = np.cos(np.radians(s["camera_radius_deg"] + _CAMERA_RAMP_DEG) + margin)
        cam = np.zeros(d.shape[:2], bool)
        behind = np.zeros(d.shape[:2], bool)
        for toward, cap in blinds:
            cam |= d @ toward > cos_cam
            behind |= d @ -toward > np.cos(min(np.pi, cap + margin))
        return [("the camera's reflection", cam), ("the blind spot behind the ball", behind)]

    def _mapper(self, shape, height, s, where="shape"):
        src, blind = self._source(shape, s, s["circle"])
        return build_mapper(self.name, s, height, [src],
                            reasons=self._zones(height, s, [blind]),
                            extra={"circles": [s["circle"]]})

    def to_envmap_reference(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                            **settings):
        s = self.settings(settings)
        sums, circle, blind = self._sums(radiance, lower, height, s, s["circle"], where)
        notes = self._found_notes(s, {"circle": circle}, where)
        return self._finish(sums, s, notes, self._zones(sums.height, s, [blind]),
                            extra={"circles": [circle]})

    def pair_mapper(self, shape_a, shape_b, height=MAP_HEIGHT, turn_deg=90.0, circle_b=None,
                    **settings):
        """The mapper of :meth:`to_envmap_pair` for photos of ``shape_a`` and ``shape_b``,
        both outlines given (``circle``, ``circle_b``); ``apply_photos([(radiance_a,
        lower_a), (radiance_b, lower_b)])`` gives the pair's map."""
        s = self.settings(settings)
        if s["circle"] is None or circle_b is None:
            raise ParameterError("circle" if s["circle"] is None else "circle_b",
                                 "a mirror-ball pair mapper needs both outlines: give them "
                                 "or find them once in the photos (find_circle)")
        cb = parse_circle(circle_b, "circle_b")
        shapes = [tuple(int(v) for v in tuple(x)[:2]) for x in (shape_a, shape_b)]
        self.check_circles(shapes[0], s)
        self.check_circles(shapes[1], {"circle": cb}, name="circle_b")
        return self._pair_mapper(shapes, check_int(height, "height", lo=8), s, cb,
                                 float(turn_deg))

    def _pair_mapper(self, shapes, height, s, circle_b, turn_deg):
        sa, ta = self._source(shapes[0], s, s["circle"])
        s_b = dict(s, yaw_deg=s["yaw_deg"] + turn_deg)
        sb, tb = self._source(shapes[1], s_b, circle_b)
        m = build_mapper(self.name, s, height, [sa, sb],
                         reasons=self._zones(height, s, [ta, tb]),
                         extra={"circles": [s["circle"], circle_b], "turn_deg": turn_deg})
        if not m.filled.any():
            m = replace(m, notes=m.notes + (f"{self.name}: two photos {turn_deg:g} deg apart "
                                            "cover the whole sphere",))
        return m

    def to_envmap_pair(self, radiance_a, lower_a, radiance_b, lower_b, height=MAP_HEIGHT,
                       turn_deg=90.0, where_a="radiance_a", where_b="radiance_b",
                       circle_b=None, **settings):
        """Two photos of the ball, the second taken from ``turn_deg`` further round
        (its camera looking along yaw + turn): each sees the other's blind spot and camera
        reflection, and where both see a direction they are blended by how squarely each
        sees it (the incidence cosine squared: a pixel's footprint stretches radially as
        1 / cos i, and an outline off by a fraction of a pixel moves the reflection as
        much). ``circle`` is the first photo's outline, ``circle_b`` the second's (None:
        found)."""
        s = self.settings(settings)
        a = self._check(radiance_a, lower_a, height)
        b = self._check(radiance_b, lower_b, height)
        self.check_circles(a[0].shape, s, where_a)
        cb = None if circle_b is None else parse_circle(circle_b, "circle_b")
        self.check_circles(b[0].shape, {"circle": cb}, where_b, "circle_b")
        found = self.find_circles(a[0], where_a, **s)
        cb = ball_optics.find_ball(b[0], where_b) if cb is None else cb
        m = self._pair_mapper([a[0].shape[:2], b[0].shape[:2]], a[2], found, cb,
                              float(turn_deg))
        res = m._apply([a[:2], b[:2]])
        res.stats["settings"] = dict(s)
        return res

    def to_envmap_pair_reference(self, radiance_a, lower_a, radiance_b, lower_b,
                                 height=MAP_HEIGHT, turn_deg=90.0, where_a="radiance_a",
                                 where_b="radiance_b", circle_b=None, **settings):
        """:meth:`to_envmap_pair` in plain NumPy."""
        s = self.settings(settings)
        sa, ca, ta = self._sums(radiance_a, lower_a, height, s, s["circle"], where_a)
        s_b = dict(s, yaw_deg=s["yaw_deg"] + float(turn_deg))
        cb = None if circle_b is None else parse_circle(circle_b, "circle_b")
        sb, cb, tb = self._sums(radiance_b, lower_b, height, s_b, cb, where_b, "circle_b")
        sa += sb
        res = self._finish(sa, s, [], self._zones(sa.height, s, [ta, tb]),
                           extra={"circles": [ca, cb], "turn_deg": float(turn_deg)})
        if not res.filled.any():
            res.notes.append(f"{self.name}: two photos {turn_deg:g} deg apart cover the whole "
                             "sphere")
        return res

"""The probe geometry contract: what every entry of ``GEOMETRIES`` declares and offers.

A probe geometry turns one probe photo's radiance into an equirectangular environment map.
:class:`Geometry` states the contract once; each geometry is one module of this package
(``equirect``, ``dual_fisheye``, ``mirror_ball``, ``fisheye_up``, ``rig``) and overrides only
what its optics change.

Convention
----------
Maps follow ``core.equirect`` (H x 2H, world frame, Z up, u = atan2(y, x) / 2 pi); photos are
(H, W, 3) float32 scene-linear RGB (relative units), row 0 on top, pixel centres at integers.
Camera frames are OpenCV's (x right, y down, z forward), written as R_world_cam = [right,
down, forward].
"""

import abc
from dataclasses import dataclass, field

import numpy as np

from ar_relight.capture.geometry.holes import fill_from_neighbours, fill_report
from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.equirect import pixel_solid_angles
from ar_relight.core.errors import ParameterError
from ar_relight.core.params import Param, resolve
from ar_relight.core.validate import check_array, check_int


def parse_circle(value, what):
    """A circle ``"CX,CY,R"`` (pixels) or a 3-sequence → (cx, cy, r) floats, r > 0."""
    if isinstance(value, str):
        parts = value.replace(" ", "").split(",")
    else:
        parts = list(np.ravel(value)) if np.ndim(value) else [value]
    try:
        cx, cy, r = (float(p) for p in parts)
    except (TypeError, ValueError):
        raise ParameterError(what, f"must be CX,CY,R in pixels, got {value!r}") from None
    if not (np.isfinite([cx, cy, r]).all() and r > 0):
        raise ParameterError(what, f"must be CX,CY,R with a finite radius > 0, got {value!r}")
    return cx, cy, r


def check_circle(circle, what, bounds, image, where=None):
    """Refuse an image circle that does not describe the image it is given for.

    The rule: the circle's centre lies in the image, and its radius is at least 1 px and at
    most the distance from that centre to the image's farthest corner. So part of the
    outline is in the photo and so is the circle's middle (a ball's reflection of the
    camera, a fisheye's optical axis), and a circle cut by the photo's edge (a ball partly
    out of frame, a diagonal fisheye) is taken, its missing part reported as unseen. A centre
    outside the image leaves less than half the disc in it, so most of what the circle would
    show is filled from its neighbours; a radius beyond the farthest corner puts the whole
    outline outside the photo; one under a pixel holds no image.

    Parameters
    ----------
    circle : (cx, cy, r) float pixels (``parse_circle``'s), pixel centres at integers.
    what : str, the setting's name (``circle``, ``circle_back``): the ParameterError's.
    bounds : (x0, x1, y0, y1) float pixels, the image's edges (-0.5 .. w - 0.5 for a whole
        photo of width w).
    image : str, the image in words for the message (``the 128x64 photo``, ``the left half
        (front lens) of the 128x64 photo``).
    where : str or None, the file named in the message (after ``image``).

    Raises
    ------
    ParameterError
        Naming ``what``, the circle as CX,CY,R, the image and the allowed range.
    """
    cx, cy, r = (float(v) for v in circle)
    x0, x1, y0, y1 = bounds
    value = f"{cx:g},{cy:g},{r:g}"
    image = f"{image} {where}" if where else image
    if not (x0 <= cx <= x1 and y0 <= cy <= y1):
        raise ParameterError(what, f"{value} is not on {image}: its centre must lie in it "
                                   f"(x {x0:g}..{x1:g}, y {y0:g}..{y1:g} px)")
    reach = max(np.hypot(cx - x, cy - y) for x in (x0, x1) for y in (y0, y1))
    if r > reach:
        raise ParameterError(what, f"{value}: a radius of {r:g} px puts the whole outline "
                                   f"outside {image}; from that centre it can be at most "
                                   f"{reach:.1f} px (the farthest corner)")
    if r < 1:
        raise ParameterError(what, f"{value}: a radius under 1 px covers less than a pixel of "
                                   f"{image}; it must be at least 1 px")


@dataclass(frozen=True)
class CircleParam(Param):
    """A circle setting (``CX,CY,R`` in pixels; None: found in the photo)."""

    kind: type = tuple
    metavar: str = "CX,CY,R"

    def check(self, value, what=None):
        return None if value is None else parse_circle(value, what or self.name)


# Settings several geometries share: one declaration each, so that the CLI offers one flag.
YAW = Param("yaw_deg", 0.0, "azimuth of the probe's forward (from +X towards +Y), degrees",
            kind=float, lo=-360.0, hi=360.0, metavar="DEG")
CIRCLE = CircleParam("circle", None, "image circle (ball outline, lens circle) in pixels; "
                                     "none: found in the photo")


@dataclass
class GeometryResult:
    """A probe photo as an environment map.

    Attributes
    ----------
    env : (h, 2h, 3) float32, scene-linear radiance, world frame (``core.equirect``).
    lower : (h, 2h) bool, a lower bound (it read a pixel clipped in every exposure).
    filled : (h, 2h) bool, no data: filled from neighbours or modelled (the table).
    stats : dict: ``geometry``, ``settings``, ``filled_fraction`` (share of the sphere),
        ``filled`` ({reason: share of the sphere}), ``lower_fraction``, ``box_px``,
        ``circles`` where the geometry has any.
    notes : list of str, one line each for the log.
    """

    env: np.ndarray
    lower: np.ndarray
    filled: np.ndarray
    stats: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def level_frame(yaw_deg):
    """forward, right (F x Z), down (-Z) of a level camera looking along azimuth yaw: three
    (3,) float64 world unit vectors, F = (cos yaw, sin yaw, 0) (see :class:`Geometry`)."""
    y = np.radians(yaw_deg)
    fwd = np.array([np.cos(y), np.sin(y), 0.0])
    return fwd, np.array([np.sin(y), -np.cos(y), 0.0]), np.array([0.0, 0.0, -1.0])


def check_photo(radiance, lower, what="radiance"):
    """(H, W, 3) finite radiance as C-contiguous float32 and its (H, W) bool lower-bound
    mask (None: none)."""
    radiance = check_array(what, radiance, (None, None, 3), finite=True)
    radiance = np.ascontiguousarray(radiance, np.float32)
    if lower is None:
        return radiance, np.zeros(radiance.shape[:2], bool)
    return radiance, check_array("lower", lower, radiance.shape[:2]).astype(bool)


class Geometry(abc.ABC):
    """A probe geometry: its settings, forward model (:meth:`rays`) and inverse mapping
    (:meth:`to_envmap`, :meth:`mapper`).

    Declaring a geometry
    --------------------
    A subclass sets, as class attributes:

    * ``name``: its key in ``GEOMETRIES`` and its value of the CLI's ``--geometry``;
    * ``help``: one line for the CLI;
    * ``params``: its settings, a tuple of ``core.params.Param`` (a setting several geometries
      share is one object, :data:`YAW`, :data:`CIRCLE`, so the CLI offers one flag). Every
      method takes them as keyword arguments by their names, checked and completed by
      :meth:`settings` (ParameterError naming the setting);
    * ``circle_params``: the names of its settings holding image circles (``CX,CY,R``
      pixels; None: found in the photo by :meth:`find_circles`);
    * ``one_photo``: whether it maps one photo on its own (the rig does not: its views need
      the probe camera's calibration, ``capture.probe``).

    It implements :meth:`rays`, :meth:`_mapper` and :meth:`to_envmap_reference`; the rest
    follows from them.

    Orientation
    -----------
    ``yaw_deg`` (the first setting of every geometry that maps one photo) turns the result
    about world +Z, from +X towards +Y: a geometry's camera looks along (or, looking up, has
    its image's top towards) F = (cos yaw, sin yaw, 0), and a level camera's frame is
    :func:`level_frame`'s (right = F x Z, down = -Z). Each geometry's module says where its
    image's axes point.
    """

    name = ""
    help = ""
    params = ()
    circle_params = ()
    one_photo = True

    def settings(self, given):
        """``given`` (name → value, None = default) checked and completed (ParameterError)."""
        return resolve(self.params, given, f"geometry {self.name}")

    @abc.abstractmethod
    def rays(self, shape, **settings):
        """The forward model: what each pixel of a photo sees.

        Parameters
        ----------
        shape : (H, W) or (H, W, 3), the photo's size in pixels.
        **settings : this geometry's ``params`` by name; an image circle left None is the
            one inscribed in the image (or in each half, side by side).

        Returns
        -------
        (H, W, 3) float64 world unit directions (world frame, Z up) of the light each pixel
        receives, NaN where the pixel sees no part of the scene (outside an image circle,
        off the ball).
        """

    def circle_bounds(self, name, shape):
        """The image circle ``name`` describes in a photo of ``shape`` (h, w[, 3]): its
        edges (x0, x1, y0, y1) in pixels and the words for it; the whole photo unless the
        geometry puts each circle in a part of it."""
        h, w = int(shape[0]), int(shape[1])
        return (-0.5, w - 0.5, -0.5, h - 0.5), f"the {w}x{h} photo"

    def check_circles(self, shape, settings, where=None):
        """Refuse each given image circle of ``settings`` that does not lie on the photo of
        ``shape`` (h, w[, 3]) it describes (:func:`check_circle`'s rule; ParameterError
        naming the setting): before any merge or mapping, so a circle off the photo is never
        a map filled from nothing. Circles left None (to be found) are not checked."""
        for name in self.circle_params:
            if settings.get(name) is not None:
                bounds, image = self.circle_bounds(name, shape)
                check_circle(settings[name], name, bounds, image, where)

    def find_circles(self, radiance, where="radiance", **settings):
        """The settings completed with every image circle left None found in ``radiance``
        ((H, W, 3) float, scene-linear; InputError naming ``where`` when there is none): what
        :meth:`mapper` needs. A fixed camera finds them once, in its first photo, and keeps
        them."""
        return self.settings(settings)

    def mapper(self, shape, height=MAP_HEIGHT, **settings):
        """The inverse mapping for photos of ``shape`` (h, w[, 3]) made once
        (``mapper.GeometryMapper``; tens of ms to a few s): its ``apply(radiance, lower)``
        equals :meth:`to_envmap` with these settings. Image circles must be given
        (:meth:`find_circles`), ParameterError naming the first one left None."""
        s = self.settings(settings)
        for p in self.circle_params:
            if s[p] is None:
                raise ParameterError(p, f"a {self.name} mapper needs the image circle: give "
                                        f"{p} CX,CY,R or find it once in a photo "
                                        f"(find_circles)")
        shape = tuple(int(v) for v in tuple(shape)[:2])
        if len(shape) != 2 or min(shape) < 2:
            raise ParameterError("shape", f"must be a photo's (height, width), got {shape}")
        self.check_circles(shape, s)
        return self._mapper(shape, check_int(height, "height", lo=8), s)

    @abc.abstractmethod
    def _mapper(self, shape, height, s, where="shape"):
        """The mapper of checked arguments: ``shape`` (h, w) ints, ``height`` int >= 8,
        ``s`` the completed settings with every image circle known."""

    def to_envmap(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                  **settings):
        """The photo as an environment map, through a mapper made for it (a fixed camera
        makes the mapper once instead: :meth:`mapper`).

        Parameters
        ----------
        radiance : (H, W, 3) float array, scene-linear RGB (relative units), finite.
        lower : (H, W) bool or None, pixels clipped in every exposure (lower bounds).
        height : int >= 8, the map's rows (width 2 height).
        where : str, the file or source named in errors.
        **settings : this geometry's ``params`` by name; a given image circle must lie on
            the photo (:meth:`check_circles`).

        Returns
        -------
        GeometryResult: the (height, 2 height, 3) float32 map in the same relative units,
        world frame, with its lower-bound and filled masks, stats and notes.
        """
        s = self.settings(settings)
        radiance, lower, height = self._check(radiance, lower, height)
        self.check_circles(radiance.shape, s, where)
        found = self.find_circles(radiance, where, **s)
        res = self._mapper(radiance.shape[:2], height, found, where)._apply(
            [(radiance, lower)])
        res.stats["settings"] = dict(s)
        res.notes[:0] = self._found_notes(s, found, where)
        return res

    @abc.abstractmethod
    def to_envmap_reference(self, radiance, lower=None, height=MAP_HEIGHT,
                            where="radiance", **settings):
        """:meth:`to_envmap` in plain NumPy, the photo read sub-sample by sub-sample (the
        mappers are tested against it); same arguments and result."""

    def _found_notes(self, s, found, where):
        return []

    def _check(self, radiance, lower, height):
        radiance, lower = check_photo(radiance, lower)
        return radiance, lower, check_int(height, "height", lo=8)

    def _finish(self, sums, s, notes, reasons, exclude=None, extra=None):
        """Sums (``mapper.Sums``) → GeometryResult: normalise, fill what no sub-sample saw,
        stats and notes. ``reasons``: list of (label, (H, 2H) bool zone) naming why pixels
        in a zone are holes; holes outside every zone are "unseen"."""
        h = sums.height
        shape = (h, 2 * h)
        holes = (sums.den <= 0).reshape(shape)
        env = (sums.num / np.where(sums.den > 0, sums.den, 1.0)[:, None]).reshape(h, 2 * h, 3)
        if exclude is not None:
            holes &= ~exclude
        env = fill_from_neighbours(env, holes, exclude)
        omega = pixel_solid_angles(h)
        filled, stats = fill_report(self.name, s, holes, exclude, reasons, notes, sums.box_px,
                                    extra, omega)
        lower = sums.lower.reshape(shape) & ~holes
        stats["lower_fraction"] = float(omega[lower].sum() / (4 * np.pi))
        return GeometryResult(env, lower, filled, stats, notes)

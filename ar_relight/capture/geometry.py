"""Light-probe geometries: one probe photo's radiance → an equirectangular environment map.

Each entry of :data:`GEOMETRIES` declares its settings (``core.params.Param``) and offers the
forward model :meth:`Geometry.rays` (the world direction each pixel sees) and the inverse
mapping :meth:`Geometry.to_envmap` (radiance and its lower-bound mask → map, lower-bound mask,
what was filled and why).

Convention
----------
Maps follow ``core.equirect`` (H x 2H, world frame, Z up, u = atan2(y, x) / 2 pi); photos are
(H, W, 3) float32 scene-linear RGB, row 0 on top, pixel centres at integers. Orientation
(``yaw_deg`` turns the result about +Z, from +X towards +Y); camera frames are OpenCV's
(x right, y down, z forward), written as R_world_cam = [right, down, forward] with
F = (cos yaw, sin yaw, 0):

* ``equirect``: the file of a level 360 camera whose forward (the centre column) is azimuth
  yaw, clockwise (``core.equirect.from_file``), then turned by yaw.
* ``dual-fisheye``: two equidistant circular fisheyes side by side; the left circle is the
  front lens (axis F, right = F x Z, down = -Z), the right circle the back lens (axis -F,
  right = -(F x Z), down = -Z).
* ``mirror-ball``: a level camera looking along F at the ball (right = F x Z, down = -Z): the
  camera's own reflection is at the ball image's centre (azimuth yaw + 180), the blind spot
  behind the ball at its rim (azimuth yaw). ``capture.mirrorball`` holds the optics.
* ``fisheye-up``: a fisheye on the table looking up: forward = +Z, the image's top (-y) points
  to F, so down = -F and right = down x forward = (-sin yaw, cos yaw, 0): at yaw 0 the
  image's right is +Y. The lower hemisphere is the table, modelled as a diffuse surface lit by
  the captured upper hemisphere: L = table_albedo / pi * E_up.
* ``rig``: the scanning rig of calibrated views at known angles (``capture.probe``).

Inverse mapping
---------------
Each map pixel is split into 4 x 4 sub-samples (solid-angle weighted); each is projected into
the photo and read bilinearly from the radiance box-averaged over about half a map pixel at
the photo's finest angular resolution (as ``capture.panorama`` does for the rig), weighted by
where the photo sees it best (lens overlaps blend). A map pixel is a lower bound if any pixel
it read was. Pixels no sub-sample saw (a mirror ball's blind spot and the camera's reflection,
the ring a fisheye under 180 deg misses) get the mean of their neighbours over the sphere,
growing inwards, and are reported (``GeometryResult.filled`` and ``stats["filled"]``).

Mappers
-------
None of this depends on the photo's values, only on its size, the map's height and the
settings, image circles included. :meth:`Geometry.mapper` does it once (as
``capture.panorama.build_operator`` does for the rig): the bilinear reads of every
sub-sample, divided by each map pixel's weight, are one float32 sparse matrix; the hole
filling a second one on the map; the lower bounds the matrix's pattern as booleans.
``mapper.apply(radiance, lower)`` is then the box filter, two sparse products and the
table's sum (1..12 ms for photos up to 640 x 480 or a 512 px ball at 32..128 rows, against
0.01..2 s for the mapping itself). :meth:`Geometry.to_envmap` makes a mapper and applies it;
``to_envmap_reference`` keeps the sub-sample by sub-sample NumPy version the mappers are
tested against (equal to float32 rounding, masks identical). Circles must be known to make
a mapper: a fixed camera finds them in its first photo (:meth:`Geometry.find_circles`) and
keeps them.
"""

import copy
import logging
from dataclasses import dataclass, field, replace

import numpy as np

from ar_relight.capture import fisheye, mirrorball
from ar_relight.capture.panorama import map_neighbours
from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.equirect import (
    REC709_LUMINANCE,
    file_columns,
    pixel_directions,
    pixel_solid_angles,
    uv_to_direction,
)
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.params import Param, resolve
from ar_relight.core.validate import check_array, check_int

log = logging.getLogger(__name__)

#: Sub-samples per map pixel side (as the rig's panorama).
SUBSAMPLES = 4
# Width of the soft edges of a mirror ball's usable zone: a share of the ball's radius at the
# rim, degrees around the camera's reflection.
_RIM_RAMP = 0.05
_CAMERA_RAMP_DEG = 5.0
# A lens's image circle is not read within this many pixels of its edge: those pixels are
# partly outside the circle (and vignetted, on a real lens).
_LENS_EDGE_PX = 1.0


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


@dataclass(frozen=True)
class CircleParam(Param):
    """A circle setting (``CX,CY,R`` in pixels; None: found in the photo)."""

    kind: type = tuple
    metavar: str = "CX,CY,R"

    def check(self, value, what=None):
        return None if value is None else parse_circle(value, what or self.name)


YAW = Param("yaw_deg", 0.0, "azimuth of the probe's forward (from +X towards +Y), degrees",
            kind=float, lo=-360.0, hi=360.0, metavar="DEG")
CIRCLE = CircleParam("circle", None, "image circle (ball outline, lens circle) in pixels; "
                                     "none: found in the photo")
CIRCLE_BACK = CircleParam("circle_back", None, "the back lens's circle in pixels; none: found")
DUAL_FOV = Param("fov_deg", 190.0, "field of view of each lens, degrees", kind=float,
                 lo=90.0, hi=270.0, metavar="DEG")
UP_FOV = Param("fov_deg", 180.0, "field of view of the lens, degrees", kind=float, lo=60.0,
               hi=270.0, metavar="DEG")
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
TABLE_ALBEDO = Param("table_albedo", 0.3, "albedo of the table, modelling the lower "
                                          "hemisphere as albedo / pi x the irradiance from "
                                          "above", kind=float, lo=0.0, hi=1.0)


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


def _smoothstep(t):
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _level_frame(yaw_deg):
    """forward, right (F x Z), down (-Z) of a level camera looking along azimuth yaw."""
    y = np.radians(yaw_deg)
    fwd = np.array([np.cos(y), np.sin(y), 0.0])
    return fwd, np.array([np.sin(y), -np.cos(y), 0.0]), np.array([0.0, 0.0, -1.0])


def _subsamples(height, s=SUBSAMPLES):
    """Sub-samples of every map pixel: directions (n, 3), solid-angle weights (n,) (~ sin
    theta) and their map pixel (n,) int64, n = 2 H^2 s^2."""
    w = 2 * height
    o = (np.arange(s) + 0.5) / s
    u = (np.arange(w)[:, None] + o).ravel() / w
    v = (np.arange(height)[:, None] + o).ravel() / height
    d = uv_to_direction(u[None, :], v[:, None]).reshape(-1, 3)
    weight = np.repeat(np.sin(np.pi * v), w * s)
    pix = (np.arange(height * s)[:, None] // s * w + np.arange(w * s)[None, :] // s).ravel()
    return d, weight, pix


def box_size(pixel_rad, height):
    """Box-average width (photo pixels) that keeps a box at most half a map pixel wide where
    the photo is finest (``pixel_rad`` radians per photo pixel); odd, so that the box is
    centred on its pixel (an even box shifts the photo by half a pixel)."""
    k = max(1, int(0.5 * (np.pi / height) / pixel_rad))
    return k if k % 2 else k - 1


def _corners(h, w, x, y):
    """Bilinear read positions in an (h, w) image, clamped: x0, y0, x1, y1 (int64) and the
    fractions fx, fy (float64) of x1, y1."""
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(np.floor(y).astype(np.int64), max(h - 2, 0))
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    return x0, y0, x1, y1, x - x0, y - y0


def _read(img, low, x, y):
    """Bilinear read of img (H, W, C) at float positions, clamped; and whether any of the four
    pixels read is flagged in ``low`` (H, W) bool."""
    x0, y0, x1, y1, fx, fy = _corners(*img.shape[:2], x, y)
    fx, fy = fx[:, None], fy[:, None]
    val = ((img[y0, x0] * (1 - fx) + img[y0, x1] * fx) * (1 - fy)
           + (img[y1, x0] * (1 - fx) + img[y1, x1] * fx) * fy)
    flag = low[y0, x0] | low[y0, x1] | low[y1, x0] | low[y1, x1]
    return val, flag


def _box(radiance, lower, k):
    """The photo box-averaged over k x k pixels (edges replicated) and its lower-bound mask
    grown by the same box."""
    if k == 1:
        return radiance, lower
    import cv2

    img = cv2.blur(radiance, (k, k), borderType=cv2.BORDER_REPLICATE)
    low = cv2.dilate(lower.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    return img, low


@dataclass(frozen=True)
class _Source:
    """One photo as the inverse mapping reads it: its (h, w), ``views(d)`` (see
    :func:`_inverse_map`) and its finest angular step (radians per pixel)."""

    shape: tuple
    views: object
    pixel_rad: float


@dataclass
class _Sums:
    """Weighted sums of one or more photos over map pixels (flattened H x 2H)."""

    height: int
    num: np.ndarray
    den: np.ndarray
    lower: np.ndarray
    box_px: list

    def __iadd__(self, other):
        self.num += other.num
        self.den += other.den
        self.lower |= other.lower
        self.box_px += other.box_px
        return self


def _inverse_map(radiance, lower, height, views, pixel_rad):
    """Sum the photo into map pixels. ``views(d)`` gives, for sub-sample directions d (n, 3),
    a list of (x, y, weight, gain) arrays (n,): photo positions, how much the photo is
    trusted there (0: not seen) and a factor on the value read (1 / reflectance). The
    reference (pure NumPy) of :func:`_build`."""
    k = box_size(pixel_rad, height)
    img, low = _box(radiance, lower, k)
    d, wt, pix = _subsamples(height)
    n = 2 * height * height
    num, den = np.zeros((n, 3)), np.zeros(n)
    flagged = np.zeros(n, bool)
    for x, y, w, gain in views(d):
        ok = np.flatnonzero((w > 0) & np.isfinite(x) & np.isfinite(y))
        val, flag = _read(img, low, x[ok], y[ok])
        ww = wt[ok] * w[ok]
        for c in range(3):
            num[:, c] += np.bincount(pix[ok], ww * gain[ok] * val[:, c], minlength=n)
        den += np.bincount(pix[ok], ww, minlength=n)
        flagged |= np.bincount(pix[ok], flag, minlength=n) > 0
    return _Sums(height, num, den, flagged, [k])


def fill_from_neighbours(env, holes, exclude=None):
    """Give each hole pixel the mean of its seen 8-neighbours (wrapping in u), growing
    inwards until every hole that touches seen pixels is filled.

    Parameters
    ----------
    env : (H, 2H, C) float array; holes : (H, 2H) bool; exclude : (H, 2H) bool or None,
        pixels neither filled nor used as neighbours.

    Returns
    -------
    (H, 2H, C) float32 copy.
    """
    out = np.asarray(env, np.float64).copy()
    exclude = np.zeros(holes.shape, bool) if exclude is None else exclude
    valid = ~holes & ~exclude
    todo = holes & ~exclude
    h = out.shape[0]
    while todo.any():
        s = np.zeros_like(out)
        c = np.zeros(holes.shape)
        for di in (-1, 0, 1):
            lo, hi = max(0, -di), min(h, h - di)  # rows i whose neighbour i + di exists
            for dj in (-1, 0, 1):
                if di == dj == 0:
                    continue
                v = np.roll(valid[lo + di:hi + di], -dj, axis=1)
                s[lo:hi] += np.roll(out[lo + di:hi + di], -dj, axis=1) * v[..., None]
                c[lo:hi] += v
        front = todo & (c > 0)
        if not front.any():
            break
        out[front] = s[front] / c[front][:, None]
        valid |= front
        todo &= ~front
    return out.astype(np.float32)


def _region_note(name, what, mask, omega):
    """One log line: what was filled, its share of the sphere and where (its mean
    direction)."""
    share = float(omega[mask].sum() / (4 * np.pi))
    d = (pixel_directions(mask.shape[0])[mask] * omega[mask][:, None]).sum(axis=0)
    az = round(float(np.degrees(np.arctan2(d[1], d[0])))) % 360
    el = np.degrees(np.arctan2(d[2], np.hypot(d[0], d[1])))
    return share, (f"{name}: {what}: {share:.1%} of the sphere around azimuth {az:.0f} deg, "
                   f"elevation {el:.0f} deg")


def _report(name, s, holes, exclude, reasons, notes, box_px, extra, omega):
    """What the fills of a geometry cover (it depends on the geometry alone): the filled mask
    (H, 2H) bool and the result's stats (``lower_fraction`` None, set per photo); notes
    appended to ``notes``. ``reasons``: list of (label, (H, 2H) bool zone) naming why pixels
    in a zone are holes; holes outside every zone are "unseen"."""
    filled_by = {}
    left = holes.copy()
    for label, zone in reasons:
        part = left & zone
        left &= ~zone
        if part.any():
            share, line = _region_note(name, f"{label}, filled from its neighbours", part,
                                       omega)
            filled_by[label] = share
            notes.append(line)
    if left.any():
        share, line = _region_note(name, "unseen, filled from its neighbours", left, omega)
        filled_by["unseen"] = share
        notes.append(line)
    filled = holes if exclude is None else holes | exclude
    stats = {"geometry": name, "settings": dict(s),
             "filled_fraction": float(omega[filled].sum() / (4 * np.pi)),
             "filled": filled_by, "lower_fraction": None, "box_px": list(box_px)}
    stats.update(extra or {})
    return filled, stats


def _table_weights(height):
    """(H, 2H) float64: each map pixel's share of the irradiance from above at +Z
    (cos theta x solid angle, 0 below the horizon)."""
    z = pixel_directions(height)[..., 2]
    return np.where(z > 0, z, 0.0) * pixel_solid_angles(height)


def _add_table(res, name, below, cos, omega, albedo):
    """Model the lower hemisphere (``below``, (H, 2H) bool) of ``res`` as a diffuse table of
    ``albedo`` lit by the map above (``cos``: :func:`_table_weights`), in place."""
    e_up = np.tensordot(cos, res.env.astype(np.float64), axes=([0, 1], [0, 1]))
    table = albedo / np.pi * e_up
    res.env[below] = table.astype(np.float32)
    if res.lower[~below].any():  # the table's light is a lower bound where the sky's is
        res.lower[below] = True
    share = float(omega[below].sum() / (4 * np.pi))
    res.stats["filled"]["table"] = share
    res.stats["table_radiance"] = table.tolist()
    res.notes.append(f"{name}: lower hemisphere ({share:.0%} of the sphere) modelled "
                     f"as the table: albedo {albedo:.2f} / pi x the irradiance "
                     f"from above = {float(table @ REC709_LUMINANCE):.4g} (luminance)")


def _fill_operator(holes, exclude):
    """:func:`fill_from_neighbours` as a sparse operator on the map.

    Returns
    -------
    rows : (F,) int64, the flat map pixels it fills (holes it reaches), ascending.
    matrix : (F, 2 H^2) float32 CSR, their values as weights (>= 0, rows sum to 1) of the
        seen pixels: each front's mean of its known neighbours, composed front by front.
    """
    import scipy.sparse as sp

    h = holes.shape[0]
    n = holes.size
    exclude = np.zeros(holes.shape, bool) if exclude is None else exclude
    valid = (~holes & ~exclude).ravel()
    todo = (holes & ~exclude).ravel()
    done = [np.zeros(0, np.int64)]
    rep = sp.diags(valid.astype(np.float64)).tocsr()  # known pixels in terms of seen ones
    nbr = map_neighbours(h) if todo.any() else None
    while todo.any():
        idx = np.flatnonzero(todo)
        m = nbr[idx] @ sp.diags(valid.astype(np.float64))
        count = np.asarray(m.sum(axis=1)).ravel()
        front = count > 0
        if not front.any():
            break
        t = idx[front]
        new = sp.diags(1.0 / count[front]) @ m[front] @ rep
        rep = (rep + sp.csr_matrix((np.ones(t.size), (t, np.arange(t.size))),
                                   shape=(n, t.size)) @ new).tocsr()
        valid[t] = True
        todo[t] = False
        done.append(t)
    rows = np.sort(np.concatenate(done))
    return rows, rep[rows].astype(np.float32)


def _build(name, s, height, sources, notes=(), reasons=(), exclude=None, extra=None,
           table_albedo=None):
    """The :class:`GeometryMapper` of photos read as ``sources`` (list of :class:`_Source`):
    the entries of :func:`_inverse_map`'s bilinear reads as one sparse matrix (photo pixels
    side by side in columns), each row divided by its weight, and the fills of
    :meth:`Geometry._finish` as operators."""
    import scipy.sparse as sp

    d, wt, pix = _subsamples(height)
    n = 2 * height * height
    rows, cols, vals = [], [], []
    den = np.zeros(n)
    boxes, offset = [], 0
    for src in sources:
        h, w = src.shape
        boxes.append(box_size(src.pixel_rad, height))
        for x, y, wv, gain in src.views(d):
            ok = np.flatnonzero((wv > 0) & np.isfinite(x) & np.isfinite(y))
            x0, y0, x1, y1, fx, fy = _corners(h, w, x[ok], y[ok])
            ww = wt[ok] * wv[ok]
            g = ww * gain[ok]
            # Every corner is kept, with weight 0 too: a lower bound spreads through any
            # pixel read, as in _read.
            for yy, xx, b in ((y0, x0, (1 - fx) * (1 - fy)), (y0, x1, fx * (1 - fy)),
                              (y1, x0, (1 - fx) * fy), (y1, x1, fx * fy)):
                rows.append(pix[ok])
                cols.append(offset + yy * w + xx)
                vals.append(g * b)
            den += np.bincount(pix[ok], ww, minlength=n)
        offset += h * w
    a = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, offset)).tocsr()  # sums duplicates, keeps explicit zeros
    del rows, cols, vals
    holes = den <= 0
    a.data *= np.repeat(np.where(holes, 0.0, 1.0 / np.where(holes, 1.0, den)), np.diff(a.indptr))
    a = a.astype(np.float32)
    reads = sp.csr_matrix((np.ones(a.nnz, bool), a.indices, a.indptr), shape=a.shape,
                          copy=False)
    holes = holes.reshape(height, 2 * height)
    if exclude is not None:
        holes &= ~exclude
    fill_rows, fill = _fill_operator(holes, exclude)
    omega = pixel_solid_angles(height)
    notes = list(notes)
    filled, stats = _report(name, s, holes, exclude, reasons, notes, boxes, extra, omega)
    table = None if table_albedo is None else (float(table_albedo), exclude,
                                               _table_weights(height))
    return GeometryMapper(name, height, tuple(tuple(x.shape) for x in sources), tuple(boxes),
                          a, reads, fill_rows, fill, holes, filled, omega, stats,
                          tuple(notes), table)


def _check_photo(radiance, lower, what="radiance"):
    """(H, W, 3) finite radiance as C-contiguous float32 and its (H, W) bool lower-bound
    mask (None: none)."""
    radiance = check_array(what, radiance, (None, None, 3), finite=True)
    radiance = np.ascontiguousarray(radiance, np.float32)
    if lower is None:
        return radiance, np.zeros(radiance.shape[:2], bool)
    return radiance, check_array("lower", lower, radiance.shape[:2]).astype(bool)


def _check_shape(mapper, index, radiance):
    h, w = mapper.shapes[index]
    if radiance.shape[:2] != (h, w):
        what = "radiance" if len(mapper.shapes) == 1 else f"photos[{index}]"
        raise InputError(what, f"the {mapper.geometry} mapper was made for {w}x{h} photos, "
                               f"got {radiance.shape[1]}x{radiance.shape[0]}")


@dataclass(frozen=True, eq=False)
class GeometryMapper:
    """A geometry's inverse mapping for photos of one size, made once
    (:meth:`Geometry.mapper`) and applied to every photo of a fixed probe camera: a box
    filter, a sparse matrix product, the hole filling as a second small product and the
    lower bounds as a boolean sparse product. :meth:`Geometry.to_envmap` goes through it.

    Attributes
    ----------
    geometry : str; height : int, the map's rows H.
    shapes : tuple of (h, w), the photos' sizes (two for a mirror-ball pair).
    boxes : tuple of int, each photo's box-average width (pixels).
    matrix : (2 H^2, sum h w) float32 CSR, map pixel ← box-averaged photo pixels (photos side
        by side); rows sum to 1, empty for holes.
    reads : the same pattern as bool (it shares ``matrix``'s index arrays): which photo pixels
        each map pixel reads, zero weights included.
    fill_rows : (F,) int64 flat map pixels filled; fill : (F, 2 H^2) float32 CSR.
    holes, filled : (H, 2H) bool (see :class:`GeometryResult`).
    omega : (H, 2H) float64 pixel solid angles.
    stats : dict, the results' stats but ``lower_fraction`` (and the table's radiance).
    notes : tuple of str; table : None or (albedo, below (H, 2H) bool, cos weights (H, 2H)).
    """

    geometry: str
    height: int
    shapes: tuple
    boxes: tuple
    matrix: object
    reads: object
    fill_rows: np.ndarray
    fill: object
    holes: np.ndarray
    filled: np.ndarray
    omega: np.ndarray
    stats: dict
    notes: tuple
    table: object = None

    @property
    def nbytes(self):
        """Bytes held: the matrices (``reads`` adds only its bool values), masks and tables."""
        m, f = self.matrix, self.fill
        return int(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes + self.reads.data.nbytes
                   + f.data.nbytes + f.indices.nbytes + f.indptr.nbytes
                   + self.fill_rows.nbytes + self.holes.nbytes + self.filled.nbytes
                   + self.omega.nbytes + (0 if self.table is None else
                                          self.table[1].nbytes + self.table[2].nbytes))

    def apply(self, radiance, lower=None):
        """One photo → GeometryResult (as :meth:`Geometry.to_envmap`).

        Parameters
        ----------
        radiance : (h, w, 3) float array, scene-linear RGB (relative units), finite, of the
            size the mapper was made for (InputError otherwise).
        lower : (h, w) bool or None, pixels clipped in every exposure.
        """
        return self.apply_photos([(radiance, lower)])

    def apply_photos(self, photos):
        """Photos [(radiance, lower), ...], one per ``shapes`` entry, → GeometryResult."""
        if len(photos) != len(self.shapes):
            raise InputError("photos", f"the {self.geometry} mapper takes {len(self.shapes)} "
                                       f"photo(s), got {len(photos)}")
        checked = []
        for i, (radiance, lower) in enumerate(photos):
            radiance, lower = _check_photo(radiance, lower)
            _check_shape(self, i, radiance)
            checked.append((radiance, lower))
        return self._apply(checked)

    def _apply(self, photos):
        """Checked photos → GeometryResult."""
        imgs, lows = [], []
        for (radiance, lower), k in zip(photos, self.boxes, strict=True):
            img, low = _box(radiance, lower, k)
            imgs.append(img.reshape(-1, 3))
            lows.append(low.ravel())
        src = imgs[0] if len(imgs) == 1 else np.concatenate(imgs)
        low = lows[0] if len(lows) == 1 else np.concatenate(lows)
        env = np.asarray(self.matrix @ src, np.float32)
        if self.fill_rows.size:
            env[self.fill_rows] = self.fill @ env
        h = self.height
        env = env.reshape(h, 2 * h, 3)
        lw = np.asarray(self.reads @ low, bool).reshape(h, 2 * h) & ~self.holes
        stats = copy.deepcopy(self.stats)  # each result its own (callers may edit theirs)
        stats["lower_fraction"] = float(self.omega[lw].sum() / (4 * np.pi))
        res = GeometryResult(env, lw, self.filled.copy(), stats, list(self.notes))
        if self.table is not None:
            albedo, below, cos = self.table
            _add_table(res, self.geometry, below, cos, self.omega, albedo)
        return res


@dataclass(frozen=True, eq=False)
class EquirectMapper:
    """The equirect geometry's area resampling for one file size: row and column weight
    matrices (float32 CSR, rows sum to 1) and their patterns for the lower bounds; the same
    ``apply`` / ``apply_photos`` / ``nbytes`` as :class:`GeometryMapper`."""

    geometry: str
    height: int
    shapes: tuple
    rows: object
    cols: object
    rows_read: object
    cols_read: object
    omega: np.ndarray
    stats: dict
    notes: tuple

    @property
    def nbytes(self):
        return int(sum(m.data.nbytes + m.indices.nbytes + m.indptr.nbytes
                       for m in (self.rows, self.cols, self.rows_read, self.cols_read))
                   + self.omega.nbytes)

    apply = GeometryMapper.apply
    apply_photos = GeometryMapper.apply_photos

    def _apply(self, photos):
        (radiance, lower), = photos
        h_src, w_src = self.shapes[0]
        height = self.height
        tmp = np.asarray(self.rows @ radiance.reshape(h_src, -1)).reshape(height, w_src, 3)
        env = np.stack([np.asarray(self.cols @ tmp[..., c].T).T for c in range(3)], axis=-1)
        lw = np.asarray(self.cols_read @ np.asarray(
            self.rows_read @ lower.astype(np.float32)).T).T > 0
        stats = copy.deepcopy(self.stats)
        stats["lower_fraction"] = float(self.omega[lw].sum() / (4 * np.pi))
        return GeometryResult(np.ascontiguousarray(env, np.float32), lw,
                              np.zeros((height, 2 * height), bool), stats, list(self.notes))


class Geometry:
    """A probe geometry: its settings, forward model and inverse mapping (see the module)."""

    name = ""
    help = ""
    params = ()
    #: Settings holding image circles found in the photo when None.
    circle_params = ()

    def settings(self, given):
        """``given`` (name → value, None = default) checked and completed (ParameterError)."""
        return resolve(self.params, given, f"geometry {self.name}")

    def rays(self, shape, **settings):
        """World unit directions seen by each pixel of a photo of ``shape`` (H, W[, 3]):
        (H, W, 3) float64, NaN where the pixel sees no part of the scene (outside an image
        circle, off the ball)."""
        raise NotImplementedError

    def find_circles(self, radiance, where="radiance", **settings):
        """The settings completed with every image circle left None found in ``radiance``
        (InputError naming ``where`` when there is none): what :meth:`mapper` needs. A fixed
        camera finds them once, in its first photo, and keeps them."""
        return self.settings(settings)

    def mapper(self, shape, height=MAP_HEIGHT, **settings):
        """The inverse mapping for photos of ``shape`` (h, w[, 3]) made once
        (:class:`GeometryMapper`; tens of ms to a few s, see the module): its ``apply(radiance,
        lower)`` equals :meth:`to_envmap` with these settings. Image circles must be given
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
        return self._mapper(shape, check_int(height, "height", lo=8), s)

    def _mapper(self, shape, height, s, where="shape"):
        raise NotImplementedError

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
        **settings : this geometry's ``params`` by name.

        Returns
        -------
        GeometryResult
        """
        s = self.settings(settings)
        radiance, lower, height = self._check(radiance, lower, height)
        found = self.find_circles(radiance, where, **s)
        res = self._mapper(radiance.shape[:2], height, found, where)._apply(
            [(radiance, lower)])
        res.stats["settings"] = dict(s)
        res.notes[:0] = self._found_notes(s, found, where)
        return res

    def to_envmap_reference(self, radiance, lower=None, height=MAP_HEIGHT,
                            where="radiance", **settings):
        """:meth:`to_envmap` in plain NumPy, the photo read sub-sample by sub-sample (the
        mappers are tested against it)."""
        raise NotImplementedError

    def _found_notes(self, s, found, where):
        return []

    def _check(self, radiance, lower, height):
        radiance, lower = _check_photo(radiance, lower)
        return radiance, lower, check_int(height, "height", lo=8)

    def _finish(self, sums, s, notes, reasons, exclude=None, extra=None):
        """Sums → GeometryResult: normalise, fill what no sub-sample saw, stats and notes.
        ``reasons``: list of (label, (H, 2H) bool zone) naming why pixels in a zone are
        holes; holes outside every zone are "unseen"."""
        h = sums.height
        shape = (h, 2 * h)
        holes = (sums.den <= 0).reshape(shape)
        env = (sums.num / np.where(sums.den > 0, sums.den, 1.0)[:, None]).reshape(h, 2 * h, 3)
        if exclude is not None:
            holes &= ~exclude
        env = fill_from_neighbours(env, holes, exclude)
        omega = pixel_solid_angles(h)
        filled, stats = _report(self.name, s, holes, exclude, reasons, notes, sums.box_px,
                                extra, omega)
        lower = sums.lower.reshape(shape) & ~holes
        stats["lower_fraction"] = float(omega[lower].sum() / (4 * np.pi))
        return GeometryResult(env, lower, filled, stats, notes)


# --- equirect -----------------------------------------------------------------------------

def _column_overlaps(w_src, w_dst, shift):
    """(w_dst, w_src) float64: share of target column k (u_world in [k, k+1] / w_dst) that
    source column j covers, the source turned by ``shift`` of a turn (u_world = u_src +
    shift); rows sum to 1."""
    lo = ((np.arange(w_dst) / w_dst - shift) % 1.0)[:, None]
    hi = lo + 1.0 / w_dst
    s0 = np.arange(w_src)[None, :] / w_src
    s1 = s0 + 1.0 / w_src
    ov = sum(np.clip(np.minimum(hi, s1 + p) - np.maximum(lo, s0 + p), 0.0, None)
             for p in (0.0, 1.0))
    ov[ov < 1e-9 / max(w_src, w_dst)] = 0.0  # rounding slivers where edges coincide
    return ov / ov.sum(axis=1, keepdims=True)


def _row_overlaps(h_src, h_dst):
    """(h_dst, h_src) float64: the integral of sin(theta) over the overlap of the rows /
    the target row's integral (an equirect pixel's solid angle factors into its u length
    and this)."""
    i = np.arange(h_src)[None, :]
    k = np.arange(h_dst)[:, None]
    lo = np.maximum(i * h_dst, k * h_src)
    hi = np.maximum(np.minimum((i + 1) * h_dst, (k + 1) * h_src), lo)
    scale = np.pi / (h_src * h_dst)
    a, b = lo * scale, hi * scale
    ov = 2.0 * np.sin(0.5 * (a + b)) * np.sin(0.5 * (b - a))  # cos a - cos b, no cancellation
    return ov / ov.sum(axis=1, keepdims=True)


class Equirect(Geometry):
    name = "equirect"
    help = ("a 360 camera's equirect file or any full panorama (2:1, clockwise, forward at "
            "the centre column)")
    params = (YAW,)

    def rays(self, shape, **settings):
        s = self.settings(settings)
        h, w = int(shape[0]), int(shape[1])
        fwd, right, _ = _level_frame(s["yaw_deg"])
        a = 2 * np.pi * (0.5 - (np.arange(w) + 0.5) / w)[None, :, None]  # ccw from forward
        theta = (np.pi * (np.arange(h) + 0.5) / h)[:, None, None]
        return (np.sin(theta) * (np.cos(a) * fwd - np.sin(a) * right)
                + np.cos(theta) * np.array([0.0, 0.0, 1.0]))

    def _weights(self, shape, height, s, where):
        """Row and column weights (float32 CSR) of the area resampling: exact (power kept to
        float32 rounding at any ratio, up or down), the turn by ``yaw_deg`` inside the
        column weights."""
        h_src, w_src = shape
        if w_src != 2 * h_src:
            raise InputError(where, f"an equirect panorama is 2:1 (width = 2 x height), got "
                                    f"{w_src}x{h_src}")
        import scipy.sparse as sp

        # Each target row or column overlaps a few source ones: sparse products (a camera's
        # 5.4k file in a fraction of a second). The file's column order (from_file's
        # permutation, its own inverse) goes into the column weights, not the image.
        rows = sp.csr_matrix(_row_overlaps(h_src, height).astype(np.float32))
        over = _column_overlaps(w_src, 2 * height, s["yaw_deg"] / 360.0)
        cols = sp.csr_matrix(over[:, file_columns(w_src)].astype(np.float32))
        return rows, cols

    def _stats(self, shape, height, s):
        h_src, w_src = shape
        notes = []
        if h_src != height:
            notes.append(f"{self.name}: {w_src}x{h_src} resampled by area to "
                         f"{2 * height}x{height}")
        return {"geometry": self.name, "settings": dict(s), "filled_fraction": 0.0,
                "filled": {}, "lower_fraction": None, "box_px": []}, notes

    def _mapper(self, shape, height, s, where="shape"):
        rows, cols = self._weights(shape, height, s, where)
        ones = [m.copy() for m in (rows, cols)]
        for m in ones:
            m.data[:] = 1.0
        stats, notes = self._stats(shape, height, s)
        return EquirectMapper(self.name, height, (tuple(shape),), rows, cols, *ones,
                              pixel_solid_angles(height), stats, tuple(notes))

    def to_envmap_reference(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                            **settings):
        s = self.settings(settings)
        radiance, lower, height = self._check(radiance, lower, height)
        h_src, w_src = radiance.shape[:2]
        rows, cols = self._weights((h_src, w_src), height, s, where)
        tmp = np.asarray(rows @ radiance.reshape(h_src, -1)).reshape(height, w_src, 3)
        env = np.stack([np.asarray(cols @ tmp[..., c].T).T for c in range(3)], axis=-1)
        rows.data[:], cols.data[:] = 1.0, 1.0
        lw = np.asarray(cols @ np.asarray(rows @ lower.astype(np.float32)).T).T > 0
        omega = pixel_solid_angles(height)
        stats, notes = self._stats((h_src, w_src), height, s)
        stats["lower_fraction"] = float(omega[lw].sum() / (4 * np.pi))
        return GeometryResult(np.ascontiguousarray(env, np.float32), lw,
                              np.zeros((height, 2 * height), bool), stats, notes)


# --- circular fisheyes ----------------------------------------------------------------------

def _lens_views(d, lenses, fov, shape, halves=False):
    """(x, y, weight, gain) per lens for world directions d. ``lenses``: (R_world_cam,
    circle). Weight 1 within 90 deg - (fov/2 - 90 deg) of the axis, falling smoothly to 0 at
    the circle's edge, so back-to-back lenses blend over their overlap; ``halves``: lens k
    reads only its half of the image (side by side)."""
    h, w = shape
    half_fov = fov / 2
    ramp = max(half_fov - np.pi / 2, np.radians(2.0))
    out = []
    for k, (rot, (cx, cy, rad)) in enumerate(lenses):
        dx, dy, theta = fisheye.camera_to_pixel(d @ rot, rad, fov)
        x, y = cx + dx, cy + dy
        wt = _smoothstep((half_fov - theta) / (2 * ramp))
        edge = theta > half_fov * (1 - _LENS_EDGE_PX / rad)  # the circle's vignetted edge
        wt[edge | (x < -0.5) | (x > w - 0.5) | (y < -0.5) | (y > h - 0.5)] = 0
        if halves:
            wt[(x < k * w / 2 - 0.5) | (x > (k + 1) * w / 2 - 0.5)] = 0
        out.append((x, y, wt, np.ones_like(wt)))
    return out


def _lens_rays(shape, lenses, fov, halves=False):
    h, w = int(shape[0]), int(shape[1])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    out = np.full((h, w, 3), np.nan)
    for k, (rot, (cx, cy, rad)) in enumerate(lenses):
        d = fisheye.pixel_to_camera(xx - cx, yy - cy, rad, fov) @ rot.T
        mine = np.isfinite(d[..., 0])
        if halves:
            mine &= (xx >= k * w / 2 - 0.5) & (xx < (k + 1) * w / 2 - 0.5)
        out[mine] = d[mine]
    return out


class DualFisheye(Geometry):
    name = "dual-fisheye"
    help = ("two back-to-back equidistant circular fisheyes side by side (left: front lens "
            "along the yaw, right: back lens)")
    params = (YAW, DUAL_FOV, CIRCLE, CIRCLE_BACK)
    circle_params = ("circle", "circle_back")

    def _lenses(self, s, circles):
        fwd, right, down = _level_frame(s["yaw_deg"])
        return [(np.stack([right, down, fwd], axis=1), circles[0]),
                (np.stack([-right, down, -fwd], axis=1), circles[1])]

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
        return _lens_rays(shape, self._lenses(s, circles), np.radians(s["fov_deg"]), True)

    def find_circles(self, radiance, where="radiance", **settings):
        s = self.settings(settings)
        w = radiance.shape[1]
        for k, (name, what) in enumerate((("circle", "front"), ("circle_back", "back"))):
            if s[name] is None:
                part = radiance[:, k * (w // 2):(k + 1) * (w // 2)]
                cx, cy, r = fisheye.find_image_circle(part, where, f"{what} lens circle")
                s[name] = (cx + k * (w // 2), cy, r)
        return s

    def _source(self, shape, s):
        circles = [s["circle"], s["circle_back"]]
        fov = np.radians(s["fov_deg"])
        lenses = self._lenses(s, circles)
        return _Source(shape, lambda d: _lens_views(d, lenses, fov, shape, True),
                       1.0 / fisheye.focal(min(c[2] for c in circles), fov)), circles

    def _mapper(self, shape, height, s, where="shape"):
        src, circles = self._source(shape, s)
        return _build(self.name, s, height, [src], extra={"circles": circles})

    def to_envmap_reference(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                            **settings):
        s = self.settings(settings)
        radiance, lower, height = self._check(radiance, lower, height)
        src, circles = self._source(radiance.shape[:2], self.find_circles(radiance, where, **s))
        sums = _inverse_map(radiance, lower, height, src.views, src.pixel_rad)
        return self._finish(sums, s, [], [], extra={"circles": circles})


class FisheyeUp(Geometry):
    name = "fisheye-up"
    help = ("an equidistant circular fisheye on the table looking up (image top towards the "
            "yaw); the lower hemisphere modelled as the table")
    params = (YAW, UP_FOV, CIRCLE, TABLE_ALBEDO)
    circle_params = ("circle",)

    @staticmethod
    def rotation(yaw_deg):
        """R_world_cam: right = (-sin yaw, cos yaw, 0), down = -F, forward = +Z."""
        fwd, _, _ = _level_frame(yaw_deg)
        down, axis = -fwd, np.array([0.0, 0.0, 1.0])
        return np.stack([np.cross(down, axis), down, axis], axis=1)

    def rays(self, shape, **settings):
        s = self.settings(settings)
        h, w = int(shape[0]), int(shape[1])
        circle = s["circle"] or ((w - 1) / 2, (h - 1) / 2, min(h, w) / 2)
        return _lens_rays(shape, [(self.rotation(s["yaw_deg"]), circle)],
                          np.radians(s["fov_deg"]))

    def find_circles(self, radiance, where="radiance", **settings):
        s = self.settings(settings)
        if s["circle"] is None:
            s["circle"] = fisheye.find_image_circle(radiance, where)
        return s

    def _source(self, shape, s):
        circle = s["circle"]
        fov = np.radians(s["fov_deg"])
        lenses = [(self.rotation(s["yaw_deg"]), circle)]

        def views(d):
            x, y, wt, gain = _lens_views(d, lenses, fov, shape)[0]
            wt = np.where(d[:, 2] > 0, np.where(wt > 0, 1.0, 0.0), 0.0)  # the sky only
            return [(x, y, wt, gain)]

        return _Source(shape, views, 1.0 / fisheye.focal(circle[2], fov))

    @staticmethod
    def _below(height):
        return np.broadcast_to((pixel_directions(height)[..., 2] < 0), (height, 2 * height))

    def _mapper(self, shape, height, s, where="shape"):
        return _build(self.name, s, height, [self._source(shape, s)],
                      exclude=np.array(self._below(height)), extra={"circles": [s["circle"]]},
                      table_albedo=s["table_albedo"])

    def to_envmap_reference(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                            **settings):
        s = self.settings(settings)
        radiance, lower, height = self._check(radiance, lower, height)
        found = self.find_circles(radiance, where, **s)
        src = self._source(radiance.shape[:2], found)
        sums = _inverse_map(radiance, lower, height, src.views, src.pixel_rad)
        below = self._below(height)
        res = self._finish(sums, s, [], [], exclude=below, extra={"circles": [found["circle"]]})
        _add_table(res, self.name, below, _table_weights(height), pixel_solid_angles(height),
                   s["table_albedo"])
        return res


# --- mirror ball ----------------------------------------------------------------------------

class MirrorBall(Geometry):
    name = "mirror-ball"
    help = ("a chrome ball photographed by a level camera looking along the yaw; the camera's "
            "reflection and the blind spot behind the ball are filled")
    params = (YAW, CIRCLE, LENS_FOV, REFLECTANCE, FRESNEL, CAMERA_RADIUS, RIM)
    circle_params = ("circle",)

    @staticmethod
    def rotation(yaw_deg):
        fwd, right, down = _level_frame(yaw_deg)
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
        d, _, _ = mirrorball.reflect_pixels(xx - cx, yy - cy, r, self.focal_px(shape, s))
        return d @ self.rotation(s["yaw_deg"]).T

    def find_circles(self, radiance, where="radiance", **settings):
        s = self.settings(settings)
        if s["circle"] is None:
            s["circle"] = mirrorball.find_ball(radiance, where)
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
            dx, dy, rho, cos_i = mirrorball.pixel_of_direction(d @ rot, rad, f)
            x, y = cx + dx, cy + dy
            ang = np.degrees(np.arccos(np.clip(d @ toward_camera, -1, 1)))
            wt = (np.clip(cos_i, 0, None) ** 2
                  * _smoothstep((1 - s["rim"] - rho) / _RIM_RAMP + 1e-3)
                  * _smoothstep((ang - s["camera_radius_deg"]) / _CAMERA_RAMP_DEG + 1e-3))
            wt[(rho > 1 - s["rim"]) | (cos_i <= 0) | (d @ toward_camera > cos_cam)
               | (x < -0.5) | (x > w - 0.5) | (y < -0.5) | (y > h - 0.5)] = 0
            f0 = s["reflectance"]
            refl = mirrorball.schlick(cos_i, f0) if s["fresnel"] == "schlick" else \
                np.full(cos_i.shape, f0)
            return [(x, y, wt, 1.0 / refl)]

        return views, toward_camera

    def _source(self, shape, s, circle):
        """One photo of the ball (``s`` its settings, ``circle`` its outline): the
        :class:`_Source` and its blind spot (direction towards the camera, cap radius)."""
        views, toward = self._views(s, circle, shape)
        # The blind spot: directions closer to straight behind the ball than what the ball
        # reflects at 1 - rim of its radius.
        r, _, _ = mirrorball.reflect_pixels((1 - s["rim"]) * circle[2], 0.0, circle[2],
                                            self.focal_px(shape, s))
        blind = (toward, float(np.arccos(np.clip(r[2], -1, 1))))
        # Finest angular step: at the ball's centre a pixel turns the reflection 2 / R rad.
        return _Source(tuple(shape), views, 2.0 / circle[2]), blind

    def _sums(self, radiance, lower, height, s, circle, where):
        radiance, lower, height = self._check(radiance, lower, height)
        if circle is None:
            circle = mirrorball.find_ball(radiance, where)
        src, blind = self._source(radiance.shape[:2], s, circle)
        return (_inverse_map(radiance, lower, height, src.views, src.pixel_rad), circle,
                blind)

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
        return _build(self.name, s, height, [src], reasons=self._zones(height, s, [blind]),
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
        return self._pair_mapper(shapes, check_int(height, "height", lo=8), s, cb,
                                 float(turn_deg))

    def _pair_mapper(self, shapes, height, s, circle_b, turn_deg):
        sa, ta = self._source(shapes[0], s, s["circle"])
        s_b = dict(s, yaw_deg=s["yaw_deg"] + turn_deg)
        sb, tb = self._source(shapes[1], s_b, circle_b)
        m = _build(self.name, s, height, [sa, sb], reasons=self._zones(height, s, [ta, tb]),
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
        found = self.find_circles(a[0], where_a, **s)
        cb = mirrorball.find_ball(b[0], where_b) if circle_b is None else \
            parse_circle(circle_b, "circle_b")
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
        sb, cb, tb = self._sums(radiance_b, lower_b, height, s_b, cb, where_b)
        sa += sb
        res = self._finish(sa, s, [], self._zones(sa.height, s, [ta, tb]),
                           extra={"circles": [ca, cb], "turn_deg": float(turn_deg)})
        if not res.filled.any():
            res.notes.append(f"{self.name}: two photos {turn_deg:g} deg apart cover the whole "
                             "sphere")
        return res


class Rig(Geometry):
    name = "rig"
    help = ("the scanning rig: calibrated views at known angles, captured through "
            "capture.probe.ProbeCapture (a recording folder)")

    def _refuse(self):
        raise ParameterError("geometry", "rig needs the probe camera's calibration and each "
                                         "view's rig angles: capture a recording folder "
                                         "(capture.probe.ProbeCapture)")

    def rays(self, shape, **settings):
        self._refuse()

    def mapper(self, shape, height=MAP_HEIGHT, **settings):
        self._refuse()

    def to_envmap(self, radiance, lower=None, height=MAP_HEIGHT, where="radiance",
                  **settings):
        self._refuse()

    to_envmap_reference = to_envmap


GEOMETRIES = {g.name: g for g in (Equirect(), DualFisheye(), MirrorBall(), FisheyeUp(), Rig())}


def find_circle(radiance, where, kind="ball"):
    """A ball's outline (``kind="ball"``) or a fisheye's image circle (``"fisheye"``) in a
    photo: (cx, cy, r) pixels; InputError naming ``where`` when there is none."""
    if kind == "ball":
        return mirrorball.find_ball(radiance, where)
    if kind == "fisheye":
        return fisheye.find_image_circle(radiance, where)
    raise ParameterError("kind", f"must be ball or fisheye, got {kind!r}")
